"""Void metrics have an amplification: a defect case's intact baseline records the same rail seats, and an
amplification that is not there says why."""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from service.study import StudyDefinition, expand
from solver import Model
from solver.registry import metric_names, same_seat_metric

from .conftest import IN_PROCESS, ttbi_in_process

ROOT = Path(__file__).resolve().parents[1]
BASE = {"train": {"cars": 1}, "track": {"lead_in": 20.0, "lead_out": 10.0}, "solver": {"time_step": 1e-3},
        "output": {"keep_series": False}}
DEFECTS = {"A1": [{"x": 6.0}], "B1_left": [{"x": 28.0, "side": "left"}]}
STUDY = {"name": "seats", "base": BASE, "axes": {"train.speed": [100], "unsupported_sleepers": DEFECTS}}
pytestmark = pytest.mark.timeout(600)


def _baselines(study: dict) -> list:
    return [s for s in expand(StudyDefinition.model_validate(study), 100, 10**7) if s.is_baseline]


def test_a_baseline_records_the_union_of_its_defect_cases_seats() -> None:
    (baseline,) = _baselines(STUDY)
    assert baseline.model["output"]["sleepers"] == [{"x": 6.0, "index": None, "side": "both"},
                                                    {"x": 28.0, "index": None, "side": "left"}]
    model = Model.model_validate(baseline.model)
    names = metric_names(model)
    assert "rail_seat_force_left_void1" in names and "rail_seat_force_left_void2_next" in names
    assert "rail_seat_force_right_void2" not in names  # only the seats a defect case voids
    # Each defect case's void{n} is paired with the baseline's name of the same seat, neighbours included.
    defect_b = Model.model_validate({**BASE, "unsupported_sleepers": DEFECTS["B1_left"]})
    assert same_seat_metric("rail_seat_force_left_void1", defect_b, model) == "rail_seat_force_left_void2"
    assert same_seat_metric("rail_seat_force_left_void1_prev", defect_b, model) == "rail_seat_force_left_void2_prev"
    # The same defects give the same baseline (reused across studies); other defects, or none, another one.
    (again,) = _baselines({**STUDY, "name": "again"})
    assert again.model_hash == baseline.model_hash
    (plain,) = _baselines({"name": "speeds", "base": BASE, "axes": {"train.speed": [100]}})
    assert plain.model["output"]["sleepers"] == [] and plain.model_hash != baseline.model_hash
    # A given intact entry is the baseline, and records the seats too.
    given = {**STUDY, "axes": {**STUDY["axes"], "unsupported_sleepers": {"intact": [], **DEFECTS}}}
    (labelled,) = _baselines(given)
    assert labelled.defect == "intact" and labelled.model_hash == baseline.model_hash


def _ttbi(*args: str, cwd: Path) -> str:
    if args[0] in IN_PROCESS:
        done = ttbi_in_process(*args, cwd=cwd)
        assert done.returncode == 0 and "Traceback" not in done.stderr, (done.stdout, done.stderr)
        return done.stdout
    environment = {k: v for k, v in os.environ.items() if not k.startswith("TTBI_")}
    done = subprocess.run([sys.executable, "-m", "service.cli", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=300, env={**environment, "PYTHONPATH": str(ROOT)})
    assert done.returncode == 0, (done.stdout, done.stderr)
    assert "Traceback" not in done.stderr
    return done.stdout


def test_void_metrics_amplify_against_the_same_seat_intact(tmp_path: Path) -> None:
    (tmp_path / "study.yaml").write_text(yaml.safe_dump(STUDY))
    _ttbi("run", "study.yaml", "--workers", "1", "--plots", "", cwd=tmp_path)
    by_defect: dict[str, dict[str, float]] = {}
    with sqlite3.connect(tmp_path / "ttbi.db") as db:
        (study_id,) = db.execute("SELECT id FROM studies").fetchone()
        for defect, metric, value in db.execute(
                "SELECT c.defect, p.metric, p.value FROM peaks p JOIN cases c ON p.case_id = c.result_case_id"):
            by_defect.setdefault(defect, {})[metric] = value
    intact = by_defect["intact"]
    rows = {r["defect"]: r for r in json.loads(_ttbi("amplification", study_id, "--metric",
                                                     "rail_seat_force_left_void1_next", "--json", cwd=tmp_path))["items"]}
    assert set(rows) == {"A1", "B1_left"}
    # void1_next is x = 7 m for A1 and x = 29 m for B1_left: each compared with that sleeper of the intact track.
    assert rows["A1"]["baseline_peak"] == intact["rail_seat_force_left_void1_next"]
    assert rows["B1_left"]["baseline_peak"] == intact["rail_seat_force_left_void2_next"]
    for defect, row in rows.items():
        assert row["peak"] == by_defect[defect]["rail_seat_force_left_void1_next"]
        assert row["amplification"] == pytest.approx(row["peak"] / row["baseline_peak"], rel=1e-12)
        assert row["amplification"] > 1.05  # the neighbour of a removed support carries more
    removed = json.loads(_ttbi("amplification", study_id, "--metric", "rail_seat_force_left_void1", "--json",
                               cwd=tmp_path))["items"]
    assert len(removed) == 2 and all(r["amplification"] < 0.05 for r in removed)  # the removed support carries ~0
    # The right rail of B1_left has no void: a metric no case yields is refused; one only A1 yields has A1's row.
    right = json.loads(_ttbi("amplification", study_id, "--metric", "rail_seat_force_right_void1", "--json",
                             cwd=tmp_path))["items"]
    assert [r["defect"] for r in right] == ["A1"]


def test_an_unavailable_amplification_says_why(tmp_path: Path) -> None:
    import migrations
    from service.db.queries import amplification_unavailable, create_study
    from service.db.session import session_scope

    url = f"sqlite:///{tmp_path / 'ttbi.db'}"
    migrations.upgrade(url)
    metric = "rail_acceleration_vertical_left_A"
    reasons, ids = {}, {}
    for name, study in (("speeds", {"name": "speeds", "base": BASE, "axes": {"train.speed": [100]}}),
                        ("queued", STUDY), ("none", {**STUDY, "name": "none", "baseline": "none"})):
        definition = StudyDefinition.model_validate(study)
        with session_scope(url) as session:
            created = create_study(session, definition, expand(definition, 100, 10**7), None)
            reasons[name] = amplification_unavailable(session, created.id, metric)
            ids[name] = created.id
    assert reasons["speeds"].startswith("the study has no defect cases (unsupported_sleepers)")
    assert reasons["queued"].startswith("none of the 2 defect cases has a result yet (2 queued)")
    assert reasons["none"].startswith("none of the 2 defect cases has an intact baseline")
    # The CLI prints the same reason (not "have not succeeded").
    shown = _ttbi("amplification", ids["queued"], "--metric", metric, "--database", url, cwd=tmp_path)
    assert f"no amplification factors of {metric}: none of the 2 defect cases has a result yet (2 queued)" in " ".join(
        shown.split())


def test_a_baseline_without_the_seat_says_so(tmp_path: Path) -> None:
    import migrations
    from service.db.models import Case, Peak
    from service.db.queries import amplification, amplification_unavailable, create_study
    from service.db.session import session_scope

    url = f"sqlite:///{tmp_path / 'ttbi.db'}"
    migrations.upgrade(url)
    study = {**STUDY, "axes": {"train.speed": [100], "unsupported_sleepers": {"A1": DEFECTS["A1"]}}}
    definition = StudyDefinition.model_validate(study)
    metric = "rail_seat_force_left_void1"
    with session_scope(url) as session:
        created = create_study(session, definition, expand(definition, 100, 10**7), None)
        cases = session.query(Case).filter(Case.study_id == created.id).all()
        for case in cases:  # finished, as a store written before baselines recorded seats holds them
            case.state, case.result_case_id = "succeeded", case.id
            session.add(Peak(case_id=case.id, metric="rail_acceleration_vertical_left_A", value=1.0))
        (defect,) = [c for c in cases if not c.is_baseline]
        session.add(Peak(case_id=defect.id, metric=metric, value=2.0))
        session.flush()
        assert amplification(session, created.id, metric) == []
        reason = amplification_unavailable(session, created.id, metric)
        assert reason.startswith(f"the intact baselines do not record the rail seat of {metric}")
        (baseline,) = [c for c in cases if c.is_baseline]
        session.add(Peak(case_id=baseline.id, metric=metric, value=4.0))
        session.flush()
        (row,) = amplification(session, created.id, metric)
        assert row["amplification"] == 0.5 and row["baseline_case_id"] == baseline.id
