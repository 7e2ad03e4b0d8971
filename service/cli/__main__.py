"""python -m service.cli: the ttbi command."""

import os

from . import main

os.environ.setdefault("PYTHONUNBUFFERED", "1")
main()
