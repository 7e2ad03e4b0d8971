"""Where the CLI writes: output files and figure directories are checked before any work, and a write that fails
all the same is one line naming the path (never a traceback after a long run)."""

from __future__ import annotations

import os
import re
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


# Windows device names: a file or directory called so (with any extension) is the device, not a file.
RESERVED_NAMES = frozenset({"con", "prn", "aux", "nul", *(f"com{i}" for i in range(1, 10)),
                            *(f"lpt{i}" for i in range(1, 10))})
MAX_SLUG = 80  # characters of a name used in a file or directory name


def name_slug(name: str) -> str | None:
    """A study name as one file-name component that cannot leave the folder it is put in: letters, digits, '.', '_'
    and '-' kept, every other run of characters (separators, NUL, spaces, '..' as a path) one '-', no leading or
    trailing dots or dashes, at most MAX_SLUG characters. None when nothing usable is left (a name of only dots or
    separators, an absolute path's root, a reserved device name such as 'NUL' or 'con.txt'): use the study's id."""
    slug = re.sub(r"[^A-Za-z0-9._-]+", "-", name)
    slug = re.sub(r"\.{2,}", "-", slug)  # no '..' anywhere, so no part of it reads as the parent directory
    slug = re.sub(r"-{2,}", "-", slug).strip(".-")[:MAX_SLUG].strip(".-")
    if not slug or slug.split(".", 1)[0].lower() in RESERVED_NAMES:
        return None
    return slug


def study_dir_name(name: str, study_id: str) -> str:
    """The directory (or file stem) of a study's outputs: its name's slug, else its id's first 8 characters."""
    return name_slug(name) or study_id[:8]
