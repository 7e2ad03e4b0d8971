"""A study's case count comes from its axes by arithmetic, before any case is built: a body of a few hundred bytes
that names 10⁶ or 10¹² cases is refused at once, by the API and by `ttbi validate`.

Time and memory are loose sanity bounds, far above what a refusal costs and far below what building the cases
would (minutes and gigabytes); they are not speed targets.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import pytest
import yaml

import service.study as study_module
from service.study import StudyDefinition, StudyError, case_count, expand

from .test_service_api import client  # noqa: F401 - the fixture

ROOT = Path(__file__).resolve().parents[1]
SANITY_BYTES = 50_000_000
SANITY_SECONDS = 5.0

# Two ranges of 1000 values: 10⁶ cases in a 200-byte body.
MILLION = {"train.speed": {"from": 10, "to": 109.9, "step": 0.1},
           "bridge.element_length": {"from": 0.001, "to": 1.0, "step": 0.001}}
# Three ranges of 10⁴ values: 10¹² cases, impossible to build in any time or memory.
TRILLION = {"train.speed": {"from": 1, "to": 100.99, "step": 0.01},
            "bridge.element_length": {"from": 0.0001, "to": 1.0, "step": 0.0001},
            "bridge.damping_ratio": {"from": 0.00001, "to": 0.1, "step": 0.00001}}


def _definition(axes: dict, mode: str = "grid", seeds: list[int] | None = None) -> StudyDefinition:
    return StudyDefinition.model_validate({"name": "wide", "mode": mode, "axes": axes, "seeds": seeds or []})


def test_counts_are_arithmetic_for_grids_zips_ranges_and_seeds() -> None:
    assert case_count(_definition(MILLION))[0] == 10**6
    assert case_count(_definition(TRILLION))[0] == 10**12
    grid = _definition({"train.speed": {"from": 140, "to": 420, "step": 10, "unit": "km/h"},
                        "unsupported_sleepers": {"A1": [{"x": 6.0}], "A2": [{"x": 6.0}, {"x": 6.6}]}}, seeds=[1, 2])
    assert case_count(grid) == (29 * 2 * 2, {"train.speed": 29, "unsupported_sleepers": 2, "irregularity.seed": 2})
    zipped = _definition({"train.speed": {"from": 40, "to": 52, "step": 4}, "train.cars": [1, 2, 3, 4]}, "zip")
    assert case_count(zipped)[0] == 4
    assert case_count(_definition({}))[0] == 1


def test_zip_of_unequal_lengths_is_refused_before_expansion() -> None:
    definition = _definition({"train.speed": {"from": 40, "to": 52, "step": 4}, "train.cars": [1, 2]}, "zip")
    with pytest.raises(StudyError, match=r"mode 'zip' needs axes of equal length, got train.speed: 4, train.cars: 2"):
        case_count(definition)


def test_count_over_the_limit_is_refused_without_listing_a_value(monkeypatch) -> None:
    def never(*_args, **_kwargs):
        raise AssertionError("an axis was expanded before the count was checked")

    monkeypatch.setattr(study_module, "range_items", never)
    monkeypatch.setattr(study_module, "_axis_items", never)
    tracemalloc.start()
    started = time.perf_counter()
    try:
        with pytest.raises(StudyError) as refused:
            expand(_definition(TRILLION), max_cases=5000, max_steps=10**7)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert time.perf_counter() - started < SANITY_SECONDS
    assert peak < SANITY_BYTES, peak
    assert refused.value.field == "axes"
    assert refused.value.message.startswith("the grid has 1000000000000 cases; the limit is 5000 cases per study")
    assert "train.speed: 10000 values" in refused.value.message


def test_range_axes_body_is_422_at_once_from_the_api(client) -> None:  # noqa: F811
    body = json.dumps({"name": "ranges", "axes": MILLION}, separators=(",", ":"))
    assert len(body) < 300
    tracemalloc.start()
    started = time.perf_counter()
    try:
        r = client.post("/api/v1/studies", content=body, headers={"content-type": "application/json"})
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert time.perf_counter() - started < SANITY_SECONDS
    assert peak < SANITY_BYTES, peak
    assert r.status_code == 422, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    assert r.json()["errors"] == [{"field": "axes", "message": "the grid has 1000000 cases; the limit is 50 cases "
                                   "per study (train.speed: 1000 values × bridge.element_length: 1000 values)"}]


def test_validate_refuses_a_range_study_at_once_naming_the_field_and_limit(tmp_path: Path) -> None:
    (tmp_path / "wide.yaml").write_text(yaml.safe_dump({"name": "wide", "axes": TRILLION}, sort_keys=False))
    started = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "service.cli", "validate", "wide.yaml"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120,
                          env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(ROOT), "COLUMNS": "200"})
    assert time.perf_counter() - started < 60  # a process start and imports; building the cases never ends
    assert done.returncode == 2, (done.stdout, done.stderr)
    assert "Traceback" not in done.stderr
    assert done.stderr.strip() == ("error: wide.yaml: axes: the grid has 1000000000000 cases; the limit is 5000 cases "
                                   "per study (train.speed: 10000 values × bridge.element_length: 10000 values × "
                                   "bridge.damping_ratio: 10000 values)")
