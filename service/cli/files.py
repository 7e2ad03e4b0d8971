"""The user's files: YAML models and studies read with one line per problem, output files checked before any work
and written."""

from __future__ import annotations

import sys
from pathlib import Path

import yaml
from pydantic import ValidationError

from ..yamlload import load_yaml
from .backend import embedded_settings
from .format import err, fail


def load_yaml_file(path: Path | None, what: str = "file") -> dict:
    """A YAML/JSON mapping from `path`; every way a file can be wrong is one line naming it and what to give."""
    if path is None:
        return {}
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        fail(f"{path}: no such file")
    except IsADirectoryError:
        fail(f"{path}: is a directory; give a YAML {what} (e.g. {EXAMPLE[what]})")
    except PermissionError:
        fail(f"{path}: permission denied")
    except OSError as error:
        fail(f"{path}: cannot be read ({error.strerror or error})")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        fail(f"{path}: not a text file (not UTF-8: binary?); give a YAML {what} (e.g. {EXAMPLE[what]})")
    if "\x00" in text:
        fail(f"{path}: not a text file (binary); give a YAML {what} (e.g. {EXAMPLE[what]})")
    try:
        data = load_yaml(text)
    except yaml.YAMLError as error:
        fail(f"{path}: not valid YAML ({' '.join(str(error).split())})")
    if data is None:
        fail(f"{path}: the file is empty; give a YAML {what} (e.g. {EXAMPLE[what]})")
    if not isinstance(data, dict):
        fail(f"{path}: expected a mapping (key: value lines) at the top level, got a {type(data).__name__}")
    return data


EXAMPLE = {"model": "examples/sleepers_2_both_A.yaml", "study": "examples/paper_section4.yaml", "file": "a .yaml file"}
STUDY_ONLY_KEYS = {"name", "axes", "base", "mode", "seeds", "baseline", "channels", "force", "description"}


def looks_like_study(data: dict) -> bool:
    from solver import Model

    return bool(set(data) & {"axes", "base"}) or ("name" in data and "name" not in Model.model_fields)


def looks_like_case(data: dict) -> bool:
    from solver import Model

    return bool(data) and set(data) <= set(Model.model_fields)


def first_error(error: ValidationError) -> str:
    from solver.model import error_message

    e = error.errors()[0]
    where = ".".join(str(p) for p in e["loc"])
    return f"{where}: {error_message(e)}" if where else error_message(e)


def load_study(path: Path):
    from ..study import StudyDefinition

    data = load_yaml_file(path, "study")
    if "name" not in data and looks_like_case(data):
        fail(f"{path} is a single case (a model file), not a study: run it with 'ttbi case {path}', or make it a "
             "study with name, base and axes (docs/study.md)")
    try:
        return StudyDefinition.model_validate(data)
    except ValidationError as error:
        fail(f"{path}: {first_error(error)}")


def expand_file(study_file: Path, database: str | None, workers: int | None):
    """(settings, definition, cases) of a study file, or one error line naming the file."""
    from ..study import StudyError, expand

    settings = embedded_settings(database, workers)
    definition = load_study(study_file)
    try:
        return settings, definition, expand(definition, settings.max_cases_per_study, settings.max_steps_per_case)
    except StudyError as error:
        fail(f"{study_file}: {error}")


def check_out_file(out: Path | None, option: str = "--out") -> None:
    """An output file that cannot be written is refused before any work (service/paths.py); '-' is the terminal."""
    from ..paths import OutputPathError, check_output_file

    if out is not None and str(out) != "-":
        try:
            check_output_file(out)
        except OutputPathError as error:
            fail(f"{option}: {error}")


def check_out_dir(directory: Path, option: str = "--plots") -> None:
    """A directory for figures that cannot be made or written is refused before any work."""
    from ..paths import OutputPathError, check_output_dir

    try:
        check_output_dir(directory)
    except OutputPathError as error:
        fail(f"{option}: {error}")


def write_out(path: Path, data: bytes | str) -> None:
    """Write an output file; a failure all the same (disk full) is one line naming the path."""
    from ..paths import write_error

    try:
        if isinstance(data, str):
            path.write_text(data, encoding="utf-8", newline="")
        else:
            path.write_bytes(data)
    except OSError as error:
        fail(str(write_error(path, error)))


def emit(text: str, out: Path | None) -> None:
    if out is None:
        sys.stdout.write(text)
        return
    write_out(out, text)
    err.print(f"wrote {out}", highlight=False)
