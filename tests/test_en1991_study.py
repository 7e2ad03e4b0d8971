"""Range axes (speed sweeps) of a study: expansion, units, labels and limits."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from service.study import StudyDefinition, expand

BASE = {"track": None, "bridge": {"start": 0.0, "spans": [20.0]}, "train": {"vehicle": {"kind": "hslm_a"}}}


def _cases(axes: dict, **extra):
    definition = StudyDefinition.model_validate({"name": "sweep", "base": BASE, "axes": axes, **extra})
    return expand(definition, max_cases=10_000, max_steps=10**8)


def test_km_h_range_stores_m_s_and_keeps_readable_labels() -> None:
    cases = _cases({"train.speed": {"from": 140, "to": 420, "step": 10, "unit": "km/h"}})
    assert len(cases) == 29
    assert [c.params["train.speed"] for c in cases[:3]] == ["140 km/h", "150 km/h", "160 km/h"]
    assert cases[-1].params["train.speed"] == "420 km/h"
    assert [c.speed for c in cases] == pytest.approx([(140 + 10 * k) / 3.6 for k in range(29)], rel=1e-12)
    assert cases[0].model["train"]["speed"] == pytest.approx(140 / 3.6, rel=1e-12)


def test_m_s_range_matches_the_same_list_axis() -> None:
    ranged = _cases({"train.speed": {"from": 40, "to": 60, "step": 5, "unit": "m/s"}})
    listed = _cases({"train.speed": [40, 45, 50, 55, 60]})
    assert [c.params for c in ranged] == [c.params for c in listed]
    assert [c.model_hash for c in ranged] == [c.model_hash for c in listed]
    # Without a unit: SI values, and a step that does not land on 'to' stops below it.
    assert [c.speed for c in _cases({"train.speed": {"from": 40, "to": 52, "step": 5}})] == [40, 45, 50]


def test_range_axes_combine_with_other_axes_in_a_grid() -> None:
    cases = _cases({"train.vehicle.number": [1, 2, 3], "train.speed": {"from": 200, "to": 300, "step": 50,
                                                                        "unit": "km/h"}})
    assert len(cases) == 9
    assert {(c.params["train.vehicle.number"], c.params["train.speed"]) for c in cases} == {
        (str(n), f"{v} km/h") for n in (1, 2, 3) for v in (200, 250, 300)}


@pytest.mark.parametrize(("spec", "message"), [
    ({"from": 140, "to": 800, "step": 10, "unit": "km/h"}, "800 km/h = 222.222 m/s is outside what the model allows: "
                                                           "train.speed > 0 and ≤ 200 m/s"),
    ({"from": 0, "to": 100, "step": 10}, "0 is outside what the model allows"),
    ({"from": 10, "to": 100, "step": 0}, "'step' must be > 0"),
    ({"from": 100, "to": 10, "step": 5}, "'to' \\(10\\) must not be below 'from' \\(100\\)"),
    ({"from": 10, "to": 100, "step": 5, "unit": "mph"}, "unit 'mph' is not allowed; allowed: m/s, km/h"),
    ({"from": 10, "to": 20, "step": "1"}, "'step' must be a number"),
    ({"from": 1, "to": 100, "step": 1e-4}, "the range has 990001 values; at most 100000"),
    ({"from": 1, "to": 100, "step": 1e-323}, "the range from 1 to 100 in steps of 9.88131e-324 has more than 100000 "
                                             "values; at most 100000"),
])
def test_bad_ranges_are_refused_naming_the_axis(spec: dict, message: str) -> None:
    with pytest.raises(ValidationError, match="axis 'train.speed': " + message):
        StudyDefinition.model_validate({"name": "bad", "axes": {"train.speed": spec}})


def test_unit_only_on_speed_and_other_ranges_in_si() -> None:
    with pytest.raises(ValidationError, match="'unit' is only for train.speed"):
        StudyDefinition.model_validate({"name": "bad", "axes": {"bridge.element_length": {
            "from": 0.5, "to": 1.0, "step": 0.25, "unit": "km/h"}}})
    cases = _cases({"bridge.element_length": {"from": 0.5, "to": 1.0, "step": 0.25}})
    assert [c.model["bridge"]["element_length"] for c in cases] == [0.5, 0.75, 1.0]
    assert [c.params["bridge.element_length"] for c in cases] == ["0.5", "0.75", "1"]
    with pytest.raises(ValidationError, match=r"axis 'bridge.element_length': 0 is outside .*> 0 and ≤ 10"):
        StudyDefinition.model_validate({"name": "bad", "axes": {"bridge.element_length": {
            "from": 0, "to": 1.0, "step": 0.25}}})
