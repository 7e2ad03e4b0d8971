"""Strict input: a value of the wrong type is refused at any depth of a study (never coerced), NaN is 'not a finite
number', and numbers in exponent form (3.25e7, 1e10) are numbers in every file and body."""

from __future__ import annotations

import copy
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from service.api.bodies import parse_body
from service.cli import app as cli_app
from service.yamlload import load_yaml

from .conftest import ROOT, SMALL_STUDY, one_line_error
from .test_service_api import client  # noqa: F401 - the fixture

# (where in the study, the value put there, the field the error names, what the message says)
HOSTILE = [
    ("base.train.speed", True, "train.speed", "valid number, got a boolean"),
    ("base.train.speed", "100", "train.speed", "valid number, got a string '100'"),
    ("base.train.speed", math.nan, "train.speed", "nan is not a finite number"),
    ("base.train.speed", math.inf, "train.speed", "inf is not a finite number"),
    ("base.train.cars", "1", "train.cars", "valid integer, got a string '1'"),
    ("base.train.cars", 1.5, "train.cars", "valid integer, got a number 1.5"),
    ("base.train.cars", True, "train.cars", "valid integer, got a boolean"),
    ("base.track.support.vertical_stiffness", "6e7", "track.support.vertical_stiffness", "valid number"),
    ("base.bridge.spans", ["32"], "bridge.spans.0", "valid number, got a string '32'"),
    ("base.output.points", {"A": "6"}, "output.points.A", "valid number"),
    ("base.output.keep_series", "yes", "output.keep_series", "valid boolean, got a string 'yes'"),
    ("base.output.keep_series", 1, "output.keep_series", "valid boolean, got an integer 1"),
    ("base.bridge.damping_ratio", True, "bridge.damping_ratio", "a boolean"),
    ("base.bridge.damping_ratio", math.nan, "bridge.damping_ratio", "not a finite number"),
    ("axes.train.speed", [True], "train.speed", "valid number, got a boolean"),
    ("axes.train.speed", {"slow": "40"}, "train.speed", "valid number, got a string '40'"),
    ("axes.train.speed", [math.nan], "train.speed", "nan is not a finite number"),
    ("axes.train.speed", {"from": True, "to": 60, "step": 10}, "axes", "'from' must be a number, got a boolean"),
    ("axes.train.speed", {"from": math.nan, "to": 60, "step": 10}, "axes", "'from' = nan is not a finite number"),
    ("axes.unsupported_sleepers", {"A": [{"x": "6"}]}, "unsupported_sleepers.0.x", "valid number"),
    ("seeds", ["1"], "seeds.0", "valid integer, got a string '1'"),
    ("seeds", [True], "seeds.0", "valid integer, got a boolean"),
    ("force", "yes", "force", "valid boolean"),
    ("name", 5, "name", "valid string, got an integer 5"),
]


def _study_with(where: str, value) -> dict:
    study = copy.deepcopy(SMALL_STUDY)
    section, _, path = where.partition(".")
    if section == "axes":
        study["axes"][path] = value
    elif section == "base":
        study["axes"].pop(path, None)  # an axis over the same path would replace the base's value
        node = study["base"]
        keys = path.split(".")
        for key in keys[:-1]:
            node = node.setdefault(key, {})
        node[keys[-1]] = value
    else:
        study[section] = value
    return study


def _as_yaml(study: dict) -> str:
    # JSON is YAML with every string quoted; YAML also carries NaN and infinity (.nan, .inf), which JSON cannot.
    return json.dumps(study).replace("NaN", ".nan").replace("-Infinity", "-.inf").replace("Infinity", ".inf")


def _finite(study: dict) -> bool:
    try:
        json.dumps(study, allow_nan=False)
    except ValueError:
        return False
    return True


@pytest.mark.parametrize(("where", "value", "field", "says"), HOSTILE, ids=[f"{w}={v!r}" for w, v, _, _ in HOSTILE])
def test_a_value_of_the_wrong_type_is_refused_everywhere(client, tmp_path: Path, where, value, field,  # noqa: F811
                                                         says) -> None:
    study = _study_with(where, value)
    body = _as_yaml(study)
    response = client.post("/api/v1/studies", content=body, headers={"content-type": "application/yaml"})
    assert response.status_code == 422, response.text
    errors = response.json()["errors"]
    assert errors[0]["field"].endswith(field) and says in errors[0]["message"], errors
    if _finite(study):
        as_json = client.post("/api/v1/studies", json=study)  # the same refusal when sent as JSON
        assert as_json.status_code == 422 and as_json.json()["errors"][0]["message"] == errors[0]["message"]
    path = tmp_path / "study.yaml"
    path.write_text(body)
    for command in ("validate", "run"):
        done = CliRunner().invoke(cli_app, [command, str(path), "--database", str(tmp_path / "ttbi.db")])
        assert done.exit_code == 2, (command, done.output)
        assert f"{field}: " in done.output and says in " ".join(done.output.split()), (command, done.output)
    assert not (tmp_path / "plots").exists()


def test_a_refused_type_is_one_line_from_the_cli(tmp_path: Path) -> None:
    (tmp_path / "study.yaml").write_text(_as_yaml(_study_with("base.train.speed", True)))
    done = subprocess.run([sys.executable, "-m", "service.cli", "validate", "study.yaml"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    line = one_line_error(done)
    assert line.startswith("error: study.yaml: train.speed: Input should be a valid number, got a boolean True"), line


def test_integers_where_numbers_are_meant_still_load(client) -> None:  # noqa: F811
    study = _study_with("base.train.speed", 60)  # an integer for a float field: a number, as JSON has it
    study["axes"] = {"train.cars": {"from": 1, "to": 2, "step": 1}}  # a range of integers gives integers
    assert client.post("/api/v1/studies", json=study).status_code == 202
    # A whole number is an integer, as JSON Schema counts it: 2.0 cars are 2 cars, and 1.0 a seed.
    study = {**SMALL_STUDY, "base": {**SMALL_STUDY["base"], "train": {"cars": 2.0}}, "seeds": [1.0]}
    created = client.post("/api/v1/studies", json=study).json()["id"]
    cases = client.get(f"/api/v1/studies/{created}/cases").json()["items"]
    model = client.get(f"/api/v1/cases/{cases[0]['id']}").json()["model"]
    assert model["train"]["cars"] == 2 and isinstance(model["train"]["cars"], int)


EXPONENT = re.compile(r"[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+")
# A number in exponent form written as a whole YAML value (after 'key: ', '[', ', ' or '- '), not inside text.
WRITTEN = re.compile(r"(?:(?<=: )|(?<=\[)|(?<=, )|(?<=- )|(?<=\{))(" + EXPONENT.pattern + r")(?=\s*(?:[,\]}]|$))")


def _scalars(data) -> list:
    if isinstance(data, dict):
        return [x for k, v in data.items() for x in (*_scalars(k), *_scalars(v))]
    if isinstance(data, list):
        return [x for v in data for x in _scalars(v)]
    return [data]


@pytest.mark.parametrize("path", sorted(p.name for p in (ROOT / "examples").glob("*.yaml")))
def test_exponent_forms_in_every_example_are_numbers(path: str) -> None:
    text = (ROOT / "examples" / path).read_text()
    written = [match for line in text.splitlines() for match in WRITTEN.findall(line.split("#", 1)[0].rstrip())]
    for data in (load_yaml(text), parse_body(text.encode(), "application/yaml")):  # the CLI's and the API's
        values = _scalars(data)
        assert not [v for v in values if isinstance(v, str) and EXPONENT.fullmatch(v)], path
        numbers = [v for v in values if isinstance(v, float)]
        for token in written:
            assert float(token) in numbers, (path, token)


def test_every_exponent_form_reads_as_a_float() -> None:
    forms = ["1e10", "3.25e7", "1.0e5", "2.87e9", "-2E-3", "+1e+3", ".5e1", "5.e2", "1.5e-05"]
    data = load_yaml(json.dumps(forms).replace('"', ""))
    assert data == [float(f) for f in forms] and all(isinstance(v, float) for v in data)
    # Not numbers: a word, a bare exponent, a quoted number, an exponent without digits.
    assert load_yaml("[e5, 1e, '1e5', 1e5x, 0x1e5]") == ["e5", "1e", "1e5", "1e5x", 0x1E5]
    assert yaml.safe_load("1e10") == "1e10"  # PyYAML alone (YAML 1.1), unchanged


def test_a_study_stored_before_strict_types_can_still_be_read(client) -> None:  # noqa: F811
    from sqlalchemy import update

    from service.db.models import Study
    from service.db.session import session_scope

    from .test_service_api import _fake_results

    study_id = client.post("/api/v1/studies", json=SMALL_STUDY).json()["id"]
    _fake_results(client.url, study_id)
    with session_scope(client.url) as session:  # as the old coercion stored it
        old = {**SMALL_STUDY, "base": {**SMALL_STUDY["base"], "train": {"cars": "1"}}}
        session.execute(update(Study).where(Study.id == study_id).values(definition=old))
    for args in (["results", study_id, "--csv"], ["export", study_id, "-o", "-"]):
        done = CliRunner().invoke(cli_app, [*args, "--database", client.url])
        assert done.exit_code == 0, done.output
        assert "rail_acceleration_vertical_left_A" in done.stdout
