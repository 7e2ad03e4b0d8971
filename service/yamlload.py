"""YAML as engineers write numbers: `3.25e7`, `1e10` and `1.0e5` are floats.

PyYAML follows YAML 1.1, whose float rule needs a dot and a signed exponent, so it reads `1e10` and `2.87e9` as
strings. The model is validated strictly (a string is never coerced to a number), so the loaders here add the
YAML 1.2 core schema's float rule for exponent forms through PyYAML's own resolver API.
"""

from __future__ import annotations

import re
from typing import Any

import yaml

# YAML 1.2 core schema float with an exponent (the forms YAML 1.1 misses; the others it resolves already).
EXPONENT_FLOAT = re.compile(r"^[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)[eE][-+]?[0-9]+$")
FLOAT_TAG = "tag:yaml.org,2002:float"


def _with_exponent_floats(loader: type) -> type:
    # add_implicit_resolver copies the inherited resolver table into this class first: yaml.SafeLoader is untouched.
    loader.add_implicit_resolver(FLOAT_TAG, EXPONENT_FLOAT, list("-+.0123456789"))
    return loader


@_with_exponent_floats
class NumberSafeLoader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):  # type: ignore[misc]
    """yaml.SafeLoader (libyaml's when available) that also reads exponent forms such as 1e10 as floats."""


def load_yaml(text: str | bytes) -> Any:
    """The data of one YAML document, numbers in exponent form as floats."""
    return yaml.load(text, Loader=NumberSafeLoader)  # noqa: S506 - a safe loader
