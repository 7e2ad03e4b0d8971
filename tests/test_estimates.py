"""`ttbi validate` estimates a study's run time from stored cases of the same vehicle kind and DOF count (their
measured seconds per step), else from the default rate; cases identical to stored successes cost nothing."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from sqlalchemy import select, update

import migrations
from service.db.models import Case, Study
from service.db.queries import create_study
from service.db.session import session_scope
from service.estimate import DEFAULT_SECONDS_PER_STEP, Kind, Rate, estimate, kinds_of
from service.study import StudyDefinition, expand
from solver import Model
from solver.fingerprint import solver_fingerprint
from solver.structure import build_structure
from solver.vehicle import build_train

ROOT = Path(__file__).resolve().parents[1]
BASE = {"train": {"cars": 1}, "track": {"lead_in": 20.0, "lead_out": 10.0}, "solver": {"time_step": 1e-3}}
STUDY = {"name": "like", "base": BASE,
         "axes": {"train.speed": [60, 80], "unsupported_sleepers": {"A2": [{"x": 6.0}, {"x": 7.0}]}}}


def _specs(study: dict) -> tuple[StudyDefinition, list, list[int]]:
    definition = StudyDefinition.model_validate(study)
    specs = expand(definition, 1000, 10**7)
    return definition, specs, [Model.model_validate(s.model).step_count() for s in specs]


def _store(url: str, study: dict, seconds_per_step: float, dofs: int | None = None) -> list[str]:
    """Store a study whose cases succeeded at `seconds_per_step` (their meta as the solver writes it; no run)."""
    definition, specs, steps = _specs(study)
    kinds = kinds_of([s.model for s in specs])
    with session_scope(url) as session:
        study_id = create_study(session, definition, specs, None).id
        ids = list(session.execute(select(Case.id).where(Case.study_id == study_id).order_by(Case.position))
                   .scalars())
        for case_id, n, kind in zip(ids, steps, kinds, strict=True):
            session.execute(update(Case).where(Case.id == case_id).values(
                state="succeeded", result_case_id=case_id, solver_fingerprint=solver_fingerprint(),
                meta={"dofs": dofs or kind.dofs, "method": "fast", "steps": n, "wall_time": n * seconds_per_step}))
    return ids


def test_speed_seed_solver_and_kept_series_leave_the_dof_count_alone_and_defects_do_not() -> None:
    variants = [
        {**BASE, "train": {"cars": 1, "speed": 40}},
        {**BASE, "train": {"cars": 1, "speed": 90}, "solver": {"time_step": 1e-4}},
        {**BASE, "irregularity": {"kind": "german_low", "seed": 7}, "output": {"keep_series": False}},
        # The rail mesh is refined around every unsupported sleeper: a defect away from A and B adds DOFs.
        {**BASE, "train": {"cars": 1}, "unsupported_sleepers": [{"x": 17.0}, {"x": 18.0, "side": "left"}]},
        {**BASE, "track": {"kind": "ballasted", "lead_in": 20.0, "lead_out": 10.0}},
        {**BASE, "train": {"cars": 2}},
        {**BASE, "train": {"cars": 1, "vehicle": {"kind": "moving_force"}}},
    ]
    models = [Model.model_validate(v) for v in variants]
    expected = [build_structure(m).n + build_train(m).n for m in models]
    assert [k.dofs for k in kinds_of([m.model_dump(mode="json") for m in models])] == expected
    assert len(set(expected[:3])) == 1 and len(set(expected)) == 5  # the cache is keyed by what changes them


def test_rates_come_from_like_cases_and_identical_cases_cost_nothing(sqlite_url) -> None:
    migrations.upgrade(sqlite_url)
    _store(sqlite_url, STUDY, 3e-4)  # like cases: same vehicle kind and DOF count
    _store(sqlite_url, {**STUDY, "name": "other dofs", "base": {**BASE, "train": {"cars": 2}}}, 5e-2)
    _store(sqlite_url, {**STUDY, "name": "other kind",
                        "base": {**BASE, "train": {"cars": 1, "vehicle": {"kind": "moving_force"}}}}, 1e-1)
    definition, specs, steps = _specs({**STUDY, "axes": {**STUDY["axes"], "train.speed": [60, 70]}})
    with session_scope(sqlite_url) as session:
        found = estimate(specs, steps, session)
        assert found.reused == 2 and found.computed == 2  # speed 60: its baseline and defect case are stored
        (kind,) = found.rates
        assert kind.vehicle == "car27" and found.rates[kind].measured_cases == 4
        assert found.rates[kind].seconds_per_step == pytest.approx(3e-4)
        computed = [n for s, n in zip(specs, steps, strict=True) if s.params["train.speed"] == "70"]
        assert found.seconds == pytest.approx(sum(computed) * 3e-4)
        assert found.wall_seconds(2) == pytest.approx(max(sum(computed) * 3e-4 / 2, max(computed) * 3e-4))
        # force: true computes every case; a kind with no stored case takes the default rate.
        assert estimate(specs, steps, session, force=True).computed == 4
        _, others, other_steps = _specs({**STUDY, "base": {**BASE, "train": {"cars": 3}}})
        fresh = estimate(others, other_steps, session)
        assert [r.measured_cases for r in fresh.rates.values()] == [0]
        assert fresh.seconds == pytest.approx(sum(other_steps) * DEFAULT_SECONDS_PER_STEP)
    without_store = estimate(specs, steps, None)
    assert without_store.reused == 0 and without_store.rates == {Kind("car27", kind.dofs): Rate(DEFAULT_SECONDS_PER_STEP, 0)}


def test_validate_prints_the_like_rate_and_no_time_for_a_stored_study(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'ttbi.db'}"
    migrations.upgrade(url)
    _store(url, STUDY, 3e-4)
    (tmp_path / "same.yaml").write_text(yaml.safe_dump(STUDY))
    (tmp_path / "more.yaml").write_text(yaml.safe_dump({**STUDY, "axes": {**STUDY["axes"], "train.speed": [70]}}))
    environment = {k: v for k, v in os.environ.items() if not k.startswith("TTBI_")}

    def validate(name: str) -> str:
        done = subprocess.run([sys.executable, "-m", "service.cli", "validate", name], cwd=tmp_path,
                              capture_output=True, text=True, timeout=120,
                              env={**environment, "PYTHONPATH": str(ROOT), "COLUMNS": "250"})
        assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr
        return done.stdout

    assert "estimated time: none: all 4 cases are identical to stored ones and are reused" in validate("same.yaml")
    out = validate("more.yaml")
    assert "for 2 case(s); no case is identical to a stored one" in out
    assert "car27, " in out and "2 case(s) at 0.300 ms per step, the median of 4 stored case(s) of this kind" in out
    with session_scope(url) as session:
        assert len(session.execute(select(Study.id)).scalars().all()) == 1  # validate stored nothing
