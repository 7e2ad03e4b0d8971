"""Where the CLI writes: output files and figure directories are checked before any work, and a write that fails
all the same is one line naming the path (never a traceback after a long run)."""

from __future__ import annotations

import os
from pathlib import Path


class OutputPathError(ValueError):
    """A path the CLI cannot write to; the message names the path and what to give instead."""


def _existing_ancestor(path: Path) -> Path:
    """The nearest level of `path` that exists (named as the user gave it: '.' ends a relative path)."""
    return next((parent for parent in path.parents if parent.exists()), Path(path.anchor or "."))


def check_output_file(path: Path) -> None:
    """A file that can be created or replaced: not a directory, in a directory that exists and can be written."""
    if path.is_dir():
        raise OutputPathError(f"{path}: is a directory; give a file name (e.g. {path / 'out.csv'})")
    parent = path.parent
    if not parent.exists():
        ancestor = _existing_ancestor(path)
        if not ancestor.is_dir():
            raise OutputPathError(f"{path}: {ancestor} is a file, not a directory")
        raise OutputPathError(f"{path}: the directory {parent} does not exist; create it first (mkdir -p {parent}) "
                              "or give another path")
    if not parent.is_dir():
        raise OutputPathError(f"{path}: {parent} is a file, not a directory")
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputPathError(f"{path}: permission denied (the file cannot be replaced)")
    if not path.exists() and not os.access(parent, os.W_OK | os.X_OK):
        raise OutputPathError(f"{path}: permission denied (cannot create files in {parent})")


def check_output_dir(path: Path) -> None:
    """A directory for figures: one that exists and can be written, or one that can be created (missing levels are
    made when the figures are written)."""
    if path.exists():
        if not path.is_dir():
            raise OutputPathError(f"{path}: is a file; give a directory for the figures (it is created if missing)")
        if not os.access(path, os.W_OK | os.X_OK):
            raise OutputPathError(f"{path}: permission denied (cannot create files in it)")
        return
    ancestor = _existing_ancestor(path)
    if not ancestor.is_dir():
        raise OutputPathError(f"{path}: {ancestor} is a file, not a directory")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise OutputPathError(f"{path}: permission denied (cannot create {path} in {ancestor})")


def write_error(path: Path, error: OSError) -> OutputPathError:
    """One line for a write that failed although the path was checked (a full disk, a directory removed since)."""
    return OutputPathError(f"{path}: cannot be written ({error.strerror or error})")
