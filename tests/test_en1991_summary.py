"""The EN 1991-2 study summary (service/en1991.py) and `ttbi en1991`: envelopes, pass/fail, governing train."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

import migrations
from service.db.models import Case, Peak, Study
from service.db.queries import create_study
from service.db.session import session_scope
from service.en1991 import En1991Error, en1991_summary
from service.study import StudyDefinition, expand

from .conftest import IN_PROCESS, ttbi_in_process

ROOT = Path(__file__).resolve().parents[1]
BASE = {"track": None, "bridge": {"start": 0.0, "spans": [20.0], "mass_per_length": 15000.0, "inertia_vertical": 1.2,
                                  "construction": "prestressed_concrete", "damping_ratio": "en1991",
                                  "deck_type": "ballasted"},
        "train": {"vehicle": {"kind": "hslm_a"}}, "solver": {"time_step": 1e-3}, "output": {"keep_series": False}}


def _ttbi(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    if args[0] in IN_PROCESS:
        return ttbi_in_process(*args, cwd=cwd)
    return subprocess.run([sys.executable, "-m", "service.cli", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=600)


def _stored(url: str, definition: dict) -> str:
    migrations.upgrade(url)
    study = StudyDefinition.model_validate(definition)
    with session_scope(url) as session:
        return create_study(session, study, expand(study, 1000, 10**7), None).id


def test_ttbi_en1991_envelope_governing_train_and_pass_fail(tmp_path: Path) -> None:
    study = {"name": "en-small", "base": BASE, "axes": {
        "train.vehicle.number": [1, 9], "train.speed": {"from": 200, "to": 300, "step": 50, "unit": "km/h"}}}
    (tmp_path / "study.yaml").write_text(yaml.safe_dump(study, allow_unicode=True))
    done = _ttbi("run", "study.yaml", "--plots", "figures-run", "--workers", "1", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    # Its standard figures are the EN ones only: no unfiltered deck acceleration beside the EN-filtered envelope.
    assert sorted(p.name for p in (tmp_path / "figures-run" / "en-small").iterdir()) == [
        "en1991_envelope.png", "en1991_factor.png"]
    study_id = re.search(r"\(([0-9a-f]{32})\)", done.stdout).group(1)
    # `ttbi run` of an HSLM-A study ends with the EN verdict, not with amplification factors (it has no defects).
    assert "EN 1991-2: governing HSLM-A" in done.stdout and "ttbi en1991 " in done.stdout
    assert "Worst amplification" not in done.stdout
    shown = _ttbi("en1991", study_id, "--json", cwd=tmp_path)
    assert shown.returncode == 0, shown.stderr
    summary = json.loads(shown.stdout)
    (variant,) = summary["variants"]
    assert variant["limit"] == 3.5 and variant["deck_type"] == "ballasted"
    # The same numbers straight from the store: the largest EN deck acceleration of each case.
    url = f"sqlite:///{tmp_path / 'ttbi.db'}"
    with session_scope(url) as session:
        cases = session.query(Case).filter(Case.study_id == study_id).all()
        stored = {(c.model["train"]["vehicle"]["number"], round(c.speed * 3.6)): session.get(
            Peak, (c.result_case_id, "bridge_deck_acceleration_en_span1")).value for c in cases}
        factors, moments = ({(c.model["train"]["vehicle"]["number"], round(c.speed * 3.6)): session.get(
            Peak, (c.result_case_id, name)).value for c in cases}
            for name in ("bridge_dynamic_factor_span1", "bridge_moment_dynamic_factor_span1"))
    assert len(stored) == 6
    trains = {t["train"]: t for t in variant["trains"]}
    assert list(trains) == ["HSLM-A1", "HSLM-A9"]
    for number in (1, 9):
        t = trains[f"HSLM-A{number}"]
        assert [round(p["speed_kmh"]) for p in t["points"]] == [200, 250, 300]
        assert [p["acceleration"] for p in t["points"]] == [stored[(number, v)] for v in (200, 250, 300)]
        assert t["max_acceleration"] == max(stored[(number, v)] for v in (200, 250, 300))
        assert t["ok"] == (t["max_acceleration"] <= 3.5)
        assert t["max_dynamic_factor"] == max(factors[(number, v)] for v in (200, 250, 300))
        assert [p["dynamic_factor_moment"] for p in t["points"]] == [moments[(number, v)] for v in (200, 250, 300)]
        assert t["max_dynamic_factor_moment"] == max(moments[(number, v)] for v in (200, 250, 300))
        assert moments[(number, round(t["max_dynamic_factor_moment_speed"] * 3.6))] == t["max_dynamic_factor_moment"]
        assert t["resonance_speeds"][0]["spacing"] == {1: 18.0, 9: 26.0}[number]
    for point in variant["envelope"]:
        v = round(point["speed_kmh"])
        assert point["acceleration"] == max(stored[(1, v)], stored[(9, v)])
        assert point["train"] == ("HSLM-A1" if stored[(1, v)] >= stored[(9, v)] else "HSLM-A9")
    worst = max(stored, key=stored.get)
    assert variant["governing"]["train"] == f"HSLM-A{worst[0]}"
    assert round(variant["governing"]["speed_kmh"]) == worst[1]
    assert variant["ok"] == (max(stored.values()) <= 3.5)
    top = max(moments, key=moments.get)
    assert variant["max_dynamic_factor_moment"]["value"] == moments[top] > 1.0
    assert (variant["max_dynamic_factor_moment"]["train"], round(variant["max_dynamic_factor_moment"]["speed_kmh"])) \
        == (f"HSLM-A{top[0]}", top[1])
    # The coarse step of this test is reported, naming the field.
    assert any("solver.time_step" in w for w in summary["warnings"])
    table = _ttbi("en1991", study_id, "--envelope", "--plots", "figures", cwd=tmp_path)
    assert table.returncode == 0, table.stderr
    for kind in ("en1991_envelope", "en1991_factor"):
        assert (tmp_path / "figures" / f"{kind}.png").read_bytes().startswith(b"\x89PNG")
    assert f"governing: HSLM-A{worst[0]} at {worst[1]} km/h" in table.stdout
    assert "limit 3.5 m/s² (ballasted)" in table.stdout and "envelope over all trains" in table.stdout
    assert f"max φ'_dyn (moment/stress): {moments[top]:.3f} (-) (HSLM-A{top[0]} at {top[1]} km/h)" in table.stdout


def test_summary_errors_name_the_reason(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'store.db'}"
    no_hslm = _stored(url, {"name": "cars", "base": {"track": None, "train": {"cars": 1}}, "axes": {
        "train.speed": [50, 60]}})
    pending = _stored(url, {"name": "pending", "base": BASE, "axes": {"train.speed": [50, 60]}})
    with session_scope(url) as session:
        with pytest.raises(En1991Error, match="no cases with train.vehicle.kind 'hslm_a'"):
            en1991_summary(session, session.get(Study, no_hslm))
        with pytest.raises(En1991Error, match="no HSLM-A case has a result yet"):
            en1991_summary(session, session.get(Study, pending))
    done = _ttbi("en1991", "0" * 32, "--database", str(tmp_path / "store.db"), cwd=tmp_path)
    assert done.returncode == 2 and "no study 000" in done.stderr and "Traceback" not in done.stderr


def test_other_axes_make_variants_with_their_own_limit(tmp_path: Path) -> None:
    # The deck type changes the limit, not the dynamics: two variants with the same accelerations, 3.5 and 5 m/s².
    study = {"name": "en-variants", "base": BASE, "axes": {
        "bridge.deck_type": ["ballasted", "direct_fastening"], "train.vehicle.number": [5],
        "train.speed": {"from": 300, "to": 330, "step": 30, "unit": "km/h"}}}
    (tmp_path / "study.yaml").write_text(yaml.safe_dump(study, allow_unicode=True))
    done = _ttbi("run", "study.yaml", "--plots", "", "--workers", "1", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    study_id = re.search(r"\(([0-9a-f]{32})\)", done.stdout).group(1)
    url = f"sqlite:///{tmp_path / 'ttbi.db'}"
    with session_scope(url) as session:
        summary = en1991_summary(session, session.get(Study, study_id))
    by_deck = {v["params"]["bridge.deck_type"]: v for v in summary["variants"]}
    assert set(by_deck) == {"ballasted", "direct_fastening"}
    assert by_deck["ballasted"]["limit"] == 3.5 and by_deck["direct_fastening"]["limit"] == 5.0
    ballasted, direct = (by_deck[k]["trains"][0] for k in ("ballasted", "direct_fastening"))
    assert ballasted["max_acceleration"] == pytest.approx(direct["max_acceleration"], rel=1e-12)
    assert ballasted["utilisation"] == pytest.approx(direct["utilisation"] * 5.0 / 3.5, rel=1e-12)
