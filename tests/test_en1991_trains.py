"""EN 1991-2 HSLM-A trains (6.4.6.1.1, Table 6.3, Figure 6.12) and EN 1991-2 Table 6.6 damping: schema, geometry, loads."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from solver import Model, simulate
from solver.model import HSLM_A_TRAINS, HslmTrain, en1991_damping_ratio
from solver.structure import build_structure
from solver.vehicle import build_train

# Last axle behind the first, m: 2 × (17 + 3.525/2) + (N + 2)·D, written out per train so that a wrong N or D in
# the table fails here (the same figures as the axle files of CALDINTAV, UPM, a published EN 1991-2 HSLM tool).
LAST_AXLE = {1: 397.525, 2: 398.525, 3: 397.525, 4: 394.525, 5: 389.525, 6: 382.525, 7: 397.525, 8: 387.525,
             9: 375.525, 10: 388.525}
AXLES = {1: 50, 2: 48, 3: 46, 4: 44, 5: 42, 6: 40, 7: 40, 8: 38, 9: 36, 10: 36}
POINT_FORCE_KN = {1: 170, 2: 200, 3: 180, 4: 190, 5: 170, 6: 180, 7: 190, 8: 190, 9: 210, 10: 210}


@pytest.mark.parametrize("number", range(1, 11))
def test_hslm_train_axle_count_length_and_total_load(number: int) -> None:
    train = HslmTrain(number=number)
    positions = np.array(train.axle_positions)
    assert positions.size == AXLES[number] == 2 * train.coaches + 14
    assert positions[0] == 0.0 and positions[-1] == pytest.approx(LAST_AXLE[number], abs=1e-9)
    assert np.all(np.diff(positions) > 0)
    # Symmetric front to rear (the rear half is the front half mirrored).
    assert positions == pytest.approx(positions[-1] - positions[::-1], abs=1e-9)
    model = Model.model_validate({"track": None, "train": {"vehicle": {"kind": "hslm_a", "number": number}}})
    built = build_train(model)
    assert built.weight == pytest.approx(AXLES[number] * POINT_FORCE_KN[number] * 1e3, rel=1e-12)
    assert built.moving_offsets == pytest.approx(positions)


def test_hslm_a1_and_a2_axles_follow_figure_e8() -> None:
    # Power car 0, 3, 14, 17 m; end coach bogie 3.525 m behind; articulation bogies every D; d within bogies.
    a1 = HslmTrain(number=1).axle_positions
    assert a1[:10] == pytest.approx([0, 3, 14, 17, 20.525, 22.525, 35.7625, 37.7625, 53.7625, 55.7625])
    a2 = HslmTrain(number=2).axle_positions  # D = 19 m, d = 3.5 m
    assert a2[:8] == pytest.approx([0, 3, 14, 17, 20.525, 24.025, 36.0125, 39.5125])
    # N + 1 articulation bogies, their centres D apart.
    N, D, d, _ = HSLM_A_TRAINS[1]
    centres = (np.array(a1[6:6 + 2 * (N + 1):2]) + np.array(a1[7:7 + 2 * (N + 1):2])) / 2
    assert np.diff(centres) == pytest.approx(np.full(N, D))


def test_hslm_train_is_one_car() -> None:
    model = Model.model_validate({"train": {"vehicle": {"kind": "hslm_a", "number": 4}}})
    assert model.train.cars == 1
    assert Model.model_validate({"train": {"cars": 1, "vehicle": {"kind": "hslm_a"}}}).train.cars == 1
    with pytest.raises(ValidationError, match="train.cars must be 1"):
        Model.model_validate({"train": {"cars": 5, "vehicle": {"kind": "hslm_a"}}})
    for bad in (0, 11):
        with pytest.raises(ValidationError, match="number"):
            Model.model_validate({"train": {"vehicle": {"kind": "hslm_a", "number": bad}}})


def test_hslm_runs_as_moving_forces_on_the_bridge_and_on_the_track() -> None:
    # At a crawl the mid-span deflection is the static one whether the point forces sit on the deck or on the rails
    # (the rails only spread each force over a few pads): the two models agree to 3 %.
    base = {"bridge": {"start": 0.0, "spans": [20.0]}, "train": {"speed": 10.0, "vehicle": {"kind": "hslm_a",
                                                                                          "number": 9}},
            "solver": {"time_step": 2e-3}, "output": {"keep_series": False}}
    deck = simulate(Model.model_validate({**base, "track": None}))
    rails = simulate(Model.model_validate({**base, "track": {"length": 20.0, "lead_in": 10.0, "lead_out": 10.0},
                                           "output": {"keep_series": False, "points": {"A": 10.0}}}))
    assert deck.meta["train_weight"] == rails.meta["train_weight"] == pytest.approx(36 * 210e3)
    d_deck, d_rails = (r.peaks["bridge_displacement_vertical_span1"] for r in (deck, rails))
    assert d_deck > 0 and d_rails == pytest.approx(d_deck, rel=0.03)


@pytest.mark.parametrize(("construction", "span", "percent"), [
    ("steel", 10.0, 0.5 + 0.125 * 10), ("composite", 20.0, 0.5), ("steel", 40.0, 0.5),
    ("prestressed_concrete", 5.0, 1.0 + 0.07 * 15), ("prestressed_concrete", 32.0, 1.0),
    ("filler_beam", 12.0, 1.5 + 0.07 * 8), ("reinforced_concrete", 25.0, 1.5),
])
def test_en1991_damping_follows_table_6_6(construction: str, span: float, percent: float) -> None:
    assert en1991_damping_ratio(construction, span) == pytest.approx(percent / 100, rel=1e-12)
    model = Model.model_validate({"bridge": {"spans": [span], "damping_ratio": "en1991",
                                             "construction": construction}})
    assert model.bridge.zeta == pytest.approx(percent / 100, rel=1e-12)
    # The Rayleigh damping equals that ratio at its two fit frequencies (f1 and f_max for 'en1991').
    s = build_structure(model)
    alpha, beta = s.rayleigh
    for f in s.rayleigh_frequencies:
        w = 2 * np.pi * f
        assert alpha / (2 * w) + beta * w / 2 == pytest.approx(percent / 100, rel=1e-9)


def test_en1991_damping_needs_a_construction_and_uses_the_longest_span() -> None:
    with pytest.raises(ValidationError, match="needs bridge.construction"):
        Model.model_validate({"bridge": {"damping_ratio": "en1991"}})
    with pytest.raises(ValidationError, match="0 ≤ ζ < 1 or 'en1991'"):
        Model.model_validate({"bridge": {"damping_ratio": "en1990"}})
    with pytest.raises(ValidationError, match="0 ≤ ζ < 1 or 'en1991'"):
        Model.model_validate({"bridge": {"damping_ratio": 1.2}})
    two = Model.model_validate({"bridge": {"spans": [10.0, 30.0], "damping_ratio": "en1991", "construction": "steel"}})
    assert two.bridge.zeta == pytest.approx(0.005)
    assert Model.model_validate({"bridge": {"damping_ratio": 0.03}}).bridge.zeta == 0.03


def _rayleigh_ratio(structure, frequency: float) -> float:
    alpha, beta = structure.rayleigh
    w = 2 * np.pi * frequency
    return alpha / (2 * w) + beta * w / 2


def test_en1991_damping_is_fitted_at_f1_and_f_max_so_no_mode_of_the_band_is_more_damped() -> None:
    # Rayleigh ζ(f) = α/(2ω) + βω/2 is below its fit value between the two fit frequencies. Fitted at f1 and
    # f_max = max(30 Hz, 1.5·f0, f3) no mode the EN deck acceleration counts is more damped than Table 6.6 gives;
    # the paper's fit at f1 and f2 gave the 32 m span's third mode ζ = 1.89 % instead of 1 %.
    bridge = {"damping_ratio": "en1991", "construction": "prestressed_concrete"}
    model = Model.model_validate({"bridge": bridge, "track": None})
    f1, f2, f3 = model.bridge.bending_frequencies(32.0, (1, 2, 3))
    assert model.bridge.rayleigh_fit_frequencies() == pytest.approx((f1, max(30.0, 1.5 * f1, f3)))
    s = build_structure(model)
    assert [_rayleigh_ratio(s, f) for f in (f1, f2, f3)] == pytest.approx([0.01, 0.00625, 0.01])
    assert all(_rayleigh_ratio(s, f) <= 0.01 * (1 + 1e-12) for f in np.linspace(f1, f3, 50))
    paper = build_structure(Model.model_validate({"bridge": {**bridge, "rayleigh_frequencies": "f1_f2"},
                                                  "track": None}))
    assert _rayleigh_ratio(paper, f3) == pytest.approx(0.01 * (f1 * f2 / f3 + f3) / (f1 + f2))  # 1.89 %
    assert _rayleigh_ratio(paper, f3) == pytest.approx(0.0189, abs=1e-4)
    # Several spans: the lowest f1 and the highest f_max of the spans, so every span's band is covered.
    two = Model.model_validate({"bridge": {**bridge, "spans": [20.0, 40.0]}, "track": None})
    f1_long = two.bridge.bending_frequencies(40.0, (1,))[0]
    f0_short, f3_short = two.bridge.bending_frequencies(20.0, (1, 3))
    assert two.bridge.rayleigh_fit_frequencies() == pytest.approx((f1_long, max(30.0, 1.5 * f0_short, f3_short)))


def test_rayleigh_frequencies_default_given_and_refused() -> None:
    # A numeric ζ (the defect studies, the paper's 0.02) keeps the fit at f1 and f2 of the first span by default.
    default = Model().bridge
    assert default.rayleigh_frequencies is None
    assert default.rayleigh_fit_frequencies() == pytest.approx(tuple(default.bending_frequencies(32.0, (1, 2))))
    f_max = Model.model_validate({"bridge": {"rayleigh_frequencies": "f1_f_max"}}).bridge
    assert f_max.rayleigh_fit_frequencies() == pytest.approx((default.bending_frequencies(32.0, (1,))[0],
                                                              default.en1991_band(32.0)[2]))
    given = Model.model_validate({"bridge": {"rayleigh_frequencies": [3, 50.5]}})
    assert given.bridge.rayleigh_fit_frequencies() == (3.0, 50.5)
    s = build_structure(given)
    assert s.rayleigh_frequencies == (3.0, 50.5)
    assert [_rayleigh_ratio(s, f) for f in (3.0, 50.5)] == pytest.approx([0.02, 0.02])
    for bad in ([50.0, 3.0], [0.0, 10.0], [-1.0, 10.0], [5.0, 5.0], [5.0], [1.0, 2.0, 3.0], "f1_f3", [1.0, "x"],
                [1.0, float("inf")], 5.0):
        with pytest.raises(ValidationError) as error:
            Model.model_validate({"bridge": {"rayleigh_frequencies": bad}})
        (detail,) = error.value.errors()
        assert detail["loc"] == ("bridge", "rayleigh_frequencies")
        assert ("give 'f1_f2', 'f1_f_max' or a list of two frequencies f_a < f_b in Hz, both above 0"
                in detail["msg"])


def test_a_fit_that_damps_a_mode_of_the_band_above_table_6_6_warns_naming_the_field() -> None:
    # damping_ratio 'en1991' with the fit at f1 and f2 puts mode 3 of the 32 m span at 1.89 %: the case runs, and
    # its meta.warnings say which field, which mode and what to set; the default fit and one around the band do not.
    bridge = {"damping_ratio": "en1991", "construction": "prestressed_concrete"}
    base = {"track": None, "train": {"speed": 60.0, "vehicle": {"kind": "hslm_a", "number": 1}},
            "output": {"keep_series": False}}
    paper = simulate(Model.model_validate({**base, "bridge": {**bridge, "rayleigh_frequencies": "f1_f2"}}))
    (warning,) = paper.meta["warnings"]
    assert warning["code"] == "rayleigh_damping_above_en1991" and warning["field"] == "bridge.rayleigh_frequencies"
    assert warning["recommended"] == "f1_f_max" and warning["metrics"] == ["bridge_deck_acceleration_*"]
    assert "mode 3 of span 1 (40.9 Hz) at ζ = 1.89 %, more than the 1.00 % of EN 1991-2 Table 6.6" in warning["message"]
    modes = paper.meta["deck_acceleration_modes"][0]["modes"]
    assert modes[2]["damping_ratio"] == pytest.approx(0.0189, abs=1e-4)
    for quiet in (None, "f1_f_max", [4.0, 45.0]):
        model = Model.model_validate({**base, "bridge": {**bridge, "rayleigh_frequencies": quiet}})
        assert model.bridge.damping_warnings() == []
    assert Model.model_validate({"bridge": {"rayleigh_frequencies": "f1_f2"}}).bridge.damping_warnings() == []
