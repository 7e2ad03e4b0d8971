"""docs/model-reference.md is the model schema: every field with type, unit, default, range and meaning; `ttbi
schema` and `ttbi metrics` print the same text; a multi-span ballasted study written from it validates."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from service.study import StudyDefinition, expand
from service.yamlload import load_yaml
from solver import Model
from solver.layout import layout_lines
from solver.model_doc import all_fields, field_reference, render_model_reference, sections, unit_of
from solver.registry import metric_reference

from .conftest import IN_PROCESS, ttbi_in_process

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "docs" / "model-reference.md"


def _ttbi(*args: str) -> subprocess.CompletedProcess:
    if args[0] in IN_PROCESS:
        return ttbi_in_process(*args, cwd=ROOT)
    environment = {k: v for k, v in os.environ.items() if not k.startswith("TTBI_")}
    return subprocess.run([sys.executable, "-m", "service.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=120, env=environment)


def test_model_reference_is_generated_from_the_schema() -> None:
    assert REFERENCE.read_text() == render_model_reference()


def _leaf_paths(cls, prefix: str = "") -> set[str]:
    """Every field path of the schema, found independently of the generator (lists of objects as name[])."""
    from pydantic import BaseModel

    out = set()
    for name, field in cls.model_fields.items():
        path = f"{prefix}{name}"
        members = [a for a in re.findall(r"solver\.model\.(?:\w+\.)*(\w+)", str(field.annotation))]
        nested = [getattr(sys.modules["solver.model"], m) for m in members]
        nested = [n for n in nested if isinstance(n, type) and issubclass(n, BaseModel)]
        if nested and str(field.annotation).startswith("list["):
            path += "[]"
        out.add(path)
        for child in nested:
            out |= _leaf_paths(child, path + ".")
    return out


def test_every_field_has_a_row_with_a_meaning_and_numbers_have_units() -> None:
    documented = {f.path for f in all_fields()}
    assert _leaf_paths(Model) == documented
    text = REFERENCE.read_text()
    for f in all_fields():
        assert f"| `{f.path}` |" in text
        assert f.meaning, f.path
        if f.type in ("float", "float \\| null", "list of float") and not f.path.endswith(".kind"):
            assert f.unit, f"{f.path}: a number without a unit in its description"
    rows = {f.path: f for f in all_fields()}
    assert (rows["track.length"].unit, rows["track.length"].default, rows["track.length"].range) == (
        "m", "null", "> 0, ≤ 2000")
    assert rows["bridge.spans"].range == "at least 1 entries, at most 50 entries, each > 0"
    assert rows["track.support.vertical_damping"].unit == "N·s/m"
    assert rows["contact.hertz_coefficient"].unit == "m/N^(2/3)"
    assert rows["bridge.damping_ratio"].type == "float \\| 'en1991'"
    assert "replace A and B" in rows["output.points"].meaning
    assert "multiple of track.sleeper_spacing" in rows["unsupported_sleepers[].x"].meaning
    assert {s.title for s in sections() if s.path == "train.vehicle"} == {
        "`train.vehicle` (kind 'car27'): RailCar", "`train.vehicle` (kind 'sprung_mass'): SprungMassVehicle",
        "`train.vehicle` (kind 'moving_force'): MovingForceVehicle", "`train.vehicle` (kind 'hslm_a'): HslmTrain"}
    assert unit_of("Young's modulus E_b, Pa") == "Pa" and unit_of("Sleeper length, m (for the roll inertia)") == "m"
    assert unit_of("Which rail loses its support") == ""


def test_schema_and_metrics_commands_print_the_reference_text() -> None:
    one = _ttbi("schema", "track.length")
    assert one.returncode == 0, one.stderr
    assert one.stdout.strip() == field_reference("track.length").strip()
    row = next(line for line in REFERENCE.read_text().splitlines() if line.startswith("| `track.length` |"))
    assert row in one.stdout.splitlines()
    section = _ttbi("schema", "train.vehicle")
    assert section.stdout.count("## `train.vehicle` (kind ") == 4
    assert _ttbi("schema").stdout == REFERENCE.read_text()
    typo = _ttbi("schema", "track.lenght")
    assert typo.returncode == 2 and "did you mean 'track.length'" in typo.stderr and "Traceback" not in typo.stderr
    metrics = _ttbi("metrics", "rail_seat_*")
    assert metrics.returncode == 0 and metrics.stdout == metric_reference("rail_seat_*")
    lines = metrics.stdout.splitlines()
    assert len(lines) == 3 and lines[2] in (ROOT / "docs" / "metrics.md").read_text().splitlines()
    concrete = _ttbi("metrics", "rail_seat_force_left_void1")
    assert "Rail seat support force, left rail, void 1" in concrete.stdout
    unknown = _ttbi("metrics", "rail_sped")
    assert unknown.returncode == 2 and "unknown metric 'rail_sped'" in unknown.stderr


def test_a_multi_span_ballasted_study_from_the_reference_validates() -> None:
    path = ROOT / "examples" / "three_span_ballasted.yaml"
    data = load_yaml(path.read_text())
    documented = {f.path.replace("[]", "") for f in all_fields()}

    def paths(node: object, prefix: str) -> set[str]:
        if not isinstance(node, dict):
            return set()
        found = set()
        for key, value in node.items():
            here = f"{prefix}{key}"
            found.add(here)
            if here != "output.points":  # a mapping name -> x: its keys are the user's names
                found |= paths(value, here + ".")
        return found

    used = paths(data["base"], "") | set(data["axes"])
    used |= {f"unsupported_sleepers.{k}" for v in data["axes"]["unsupported_sleepers"].values() for s in v for k in s}
    assert used <= documented, used - documented  # written from the reference: every field it sets is there
    specs = expand(StudyDefinition.model_validate(data), 100, 10**7)
    assert len(specs) == 6 and sum(s.is_baseline for s in specs) == 2
    model = Model.model_validate(specs[0].model)
    assert len(model.bridge.spans) == 3 and model.track.kind == "ballasted" and model.bridge.deck_type == "ballasted"
    assert model.track.section_length == 57.0 and model.bridge.end == 51.0
    lines = layout_lines(model, given={"output.points"})
    assert "point P1 (output.points): x = 21 m, over the pier between spans 1 and 2" in lines
    assert "point M2 (output.points): x = 28.5 m, at mid-span of span 2" in lines
    # The intact baselines record the voided sleeper, so its metrics amplify.
    assert specs[0].model["output"]["sleepers"] == [{"x": 28.2, "index": None, "side": "both"}]


@pytest.mark.slow
def test_the_multi_span_ballasted_example_runs_and_its_void_metrics_amplify(tmp_path: Path) -> None:
    environment = {k: v for k, v in os.environ.items() if not k.startswith("TTBI_")}

    def ttbi(*args: str) -> str:
        if args[0] in IN_PROCESS:
            done = ttbi_in_process(*args, cwd=tmp_path)
            assert done.returncode == 0 and "Traceback" not in done.stderr, (done.stdout, done.stderr)
            return done.stdout
        done = subprocess.run([sys.executable, "-m", "service.cli", *args], cwd=tmp_path, capture_output=True,
                              text=True, timeout=900, env={**environment, "PYTHONPATH": str(ROOT)})
        assert done.returncode == 0 and "Traceback" not in done.stderr, (done.stdout, done.stderr)
        return done.stdout

    # The example as written, at its faster speed and with its larger gap only, on one rail element per bay at a
    # 0.1 ms step (the converged defaults cost 40 s a case; they are checked by tests/test_convergence.py): it runs
    # end to end on the user's own bridge and its void metrics amplify. Every one of its 6 cases is expanded and
    # validated above.
    study = load_yaml((ROOT / "examples" / "three_span_ballasted.yaml").read_text())
    study["axes"]["train.speed"] = [90]
    study["axes"]["unsupported_sleepers"].pop("gap_1mm")
    study["base"]["track"]["elements_per_sleeper_bay"] = 1
    study["base"]["solver"] = {"time_step": 1e-4}
    (tmp_path / "three_span_ballasted.yaml").write_text(json.dumps(study))
    out = ttbi("run", "three_span_ballasted.yaml", "--workers", "2", "--plots", "")
    assert "2 succeeded" in out
    study_id = out.split("(", 1)[1].split(")", 1)[0]
    for metric in ("ballast_pressure_left_void1_next", "sleeper_ballast_force_left_void1",
                   "rail_acceleration_vertical_left_M2"):
        rows = json.loads(ttbi("amplification", study_id, "--metric", metric, "--json"))["items"]
        assert len(rows) == 1 and all(r["amplification"] is not None for r in rows), metric
    # The voided sleeper's neighbour carries more than intact; the void itself less (its gap opens).
    rows = json.loads(ttbi("amplification", study_id, "--metric", "ballast_pressure_left_void1_next", "--json"))
    assert all(r["amplification"] > 1.2 for r in rows["items"])
