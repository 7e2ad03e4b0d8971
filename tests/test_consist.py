"""Trains of different cars (train.consist) and the library of published trains (train.preset)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from pydantic import ValidationError

from service.en1991 import is_en1991_study
from service.study import StudyDefinition, StudyError, expand
from solver import Model, simulate
from solver.metrics import EN_PASSBAND_GAIN, regular_car_length, static_axle_loads, zero_phase_lowpass
from solver.model.trains import TRAINS
from solver.registry import metric_names
from solver.vehicle import build_train

from .analytic import ballasted_track_over_modal_beam, cars_on_modal_beam
from .conftest import ttbi_in_process

DOCS = Path(__file__).resolve().parents[1] / "docs" / "trains.md"

# Short runs: one rail element per bay, a coarse step, short lead-in and lead-out (the equivalences below are exact
# whatever the mesh and step).
FAST = {"track": {"lead_in": 20.0, "lead_out": 10.0, "elements_per_sleeper_bay": 1,
                  "section_elements_per_sleeper_bay": 1},
        "solver": {"time_step": 2e-4}, "output": {"keep_series": False}}


def _model(train: dict, **extra) -> Model:
    return Model.model_validate({**FAST, **extra, "train": {"speed": 80.0, **train}})


def _largest_difference(a: dict[str, float], b: dict[str, float]) -> float:
    assert set(a) == set(b)
    return max(abs(a[k] - b[k]) / max(abs(a[k]), 1e-300) for k in a if a[k] or b[k])


@pytest.mark.parametrize("vehicle", [{"kind": "car27"}, {"kind": "sprung_mass"},
                                     {"kind": "moving_force"}], ids=["car27", "sprung_mass", "moving_force"])
def test_a_consist_of_identical_cars_is_the_train_of_identical_cars(vehicle: dict) -> None:
    extra = {"unsupported_sleepers": [{"x": 6.0}, {"x": 7.0}]}
    identical = simulate(_model({"cars": 3, "vehicle": vehicle}, **extra))
    consist = _model({"consist": [vehicle] * 3}, **extra)
    consist = consist.model_copy(update={"output": consist.output.model_copy(update={"per_car_metrics": False})})
    assert _largest_difference(identical.peaks, simulate(consist).peaks) <= 1e-10


def test_a_consist_of_moving_force_cars_is_their_axles_as_one_moving_force_train() -> None:
    cars = [{"kind": "moving_force", "length": 20.0, "axle_positions": [3.0, 5.5], "axle_loads": [160e3, 150e3]},
            {"kind": "moving_force", "length": 26.0, "axle_positions": [2.0, 4.0, 22.0, 24.0],
             "axle_loads": [100e3, 110e3, 120e3, 130e3]}]
    as_one = {"kind": "moving_force", "length": 46.0, "axle_positions": [3.0, 5.5, 22.0, 24.0, 42.0, 44.0],
              "axle_loads": [160e3, 150e3, 100e3, 110e3, 120e3, 130e3]}
    consist, train = _model({"consist": cars}), _model({"cars": 1, "vehicle": as_one})
    assert consist.axle_offsets() == pytest.approx(train.axle_offsets(), abs=1e-12)
    assert _largest_difference(simulate(train).peaks, simulate(consist).peaks) <= 1e-10


def test_the_resonance_speed_of_a_regular_coach_length_is_f0_d_over_i() -> None:
    # Ten coaches of D = 25 m between two longer power cars, as constant forces on the default 32 m girder (the EN
    # practice): the reported resonance speeds use D, and the deck acceleration peaks at v1 = f0·D.
    power = {"kind": "moving_force", "length": 20.0, "axle_positions": [3.0, 6.0, 14.0, 17.0],
             "axle_loads": [170e3] * 4}
    coach = {"kind": "moving_force", "length": 25.0, "axle_positions": [4.0, 6.5, 18.5, 21.0],
             "axle_loads": [150e3] * 4}
    base = {"track": None, "bridge": {"construction": "prestressed_concrete", "damping_ratio": "en1991"},
            "output": {"keep_series": False}}
    model = Model.model_validate({**base, "train": {"consist": [power] + [coach] * 10 + [power]}})
    assert regular_car_length(model) == 25.0
    first = simulate(model).meta["resonance_speeds"][0]
    v1 = first["f0"] * 25.0
    assert first["spacing"] == 25.0 and first["speeds"] == pytest.approx([v1 / i for i in (1, 2, 3, 4)])
    speeds = np.linspace(0.85 * v1, min(1.15 * v1, 200.0), 13)
    deck = [simulate(Model.model_validate({**base, "train": {"speed": float(v), "consist": model.train.consist}})
                     ).peaks["bridge_deck_acceleration_en_span1"] for v in speeds]
    step = speeds[1] - speeds[0]
    assert abs(speeds[int(np.argmax(deck))] - v1) <= step, (v1, list(zip(speeds, deck, strict=True)))


def test_each_car_has_its_own_contact_springs_static_loads_and_metrics() -> None:
    light, heavy = {"car_body_mass": 30000.0}, {"car_body_mass": 55000.0}
    model = _model({"consist": [light, heavy]}, contact={"kind": "hertz"})
    train = build_train(model)
    vertical = train.contacts.direction == 0
    stiffness = {car: set(train.contacts.stiffness[vertical & (train.contacts.car == car)]) for car in (0, 1)}
    assert len(stiffness[0]) == len(stiffness[1]) == 1 and stiffness[1].pop() > stiffness[0].pop()  # Hertz
    loads = train.wheel_loads[train.contacts.car == 1]
    assert loads == pytest.approx(np.full(loads.size, (55000.0 + 2 * 2400 + 4 * 2400) * 9.81 / 8))
    result = simulate(model)
    assert list(result.peaks) == metric_names(model)
    for side in ("left", "right"):
        name = f"wheel_rail_force_vertical_{side}"
        assert result.peaks[f"{name}_car2"] > result.peaks[f"{name}_car1"]
        assert result.peaks[name] == max(result.peaks[f"{name}_car1"], result.peaks[f"{name}_car2"])
    cars = [result.peaks[f"car_body_acceleration_vertical_car{c}"] for c in (1, 2)]
    assert result.peaks["car_body_acceleration_vertical"] == max(cars)


def test_wheel_unloading_is_measured_from_each_wheels_own_static_load() -> None:
    # Cars of 47.8 t and 41.2 t (the AVE S103's) at a slow speed on smooth track: no wheel unloads by more than a few
    # per cent of its own static load (against the train's mean load the light cars would read about 5 %).
    model = Model.model_validate({**FAST, "train": {"speed": 20.0, "consist": [
        {"car_body_mass": 47800.0}, {"car_body_mass": 41200.0}]}})
    assert simulate(model).peaks["wheel_unloading_ratio"] < 0.02


@pytest.mark.parametrize("name", sorted(TRAINS))
def test_every_library_train_validates_runs_and_is_documented_with_its_values_and_source(name: str) -> None:
    published = TRAINS[name]
    model = _model({"preset": name})
    assert model.train.preset == name and len(model.train.consist) == len(published.cars)
    axles = sum(len(car.get("axle_positions", [0] * 4)) for car in published.cars)
    assert len(model.axle_offsets()) == axles
    assert Model.model_validate(model.model_dump(mode="json")) == model  # a stored case validates again
    result = simulate(model)
    assert result.meta["train_weight"] == pytest.approx(build_train(model).weight) and result.peaks
    text = " ".join(DOCS.read_text().split())  # as read, not as wrapped
    assert f"`{name}`" in text and published.title in text
    section = text.split(f"### `{name}`", 1)[1].split("### ", 1)[0]  # the train's own section
    # The docs give the values: the axle count and every distinct axle load (kN) or car body mass (kg).
    assert f"{axles} axles" in section or published.form == "car27"
    for car in published.cars:
        for load in car.get("axle_loads", []):
            assert f"{load / 1e3:g} kN" in section, (name, load)
        if "car_body_mass" in car:
            assert f"{car['car_body_mass']:,.0f} kg".replace(",", " ") in section, (name, car["car_body_mass"])
            for key in ("bogie_mass", "wheelset_mass"):
                assert f"{car[key]:,.0f} kg".replace(",", " ") in section, (name, key)
    section = text.split(f"### `{name}`", 1)[1]  # a train may refer to the sources of the one before
    for words in (published.source, published.read_at):
        # the docs quote the source: every reference (a document, a repository) appears in the train's section
        for reference in re.findall(r"https?://\S+|github\.com/\S+|doi \S+|commit [0-9a-f]{40}", words):
            assert reference.rstrip(",;:.)") in section, (name, reference)


def test_ave_s103_in_its_real_order_has_two_lighter_cars_in_the_middle_and_end_cars_overhanging() -> None:
    model = _model({"preset": "ave_s103"})
    masses = [car.car_body_mass for car in model.train.consist]
    assert masses == [47800.0, 47800.0, 47800.0, 41200.0, 41200.0, 47800.0, 47800.0, 47800.0]
    offsets = np.array(model.axle_offsets())
    assert offsets.size == 32 and np.all(np.diff(offsets) > 0)
    # Bogie centres 17.375 m apart in every car, cars 24.775 m apart (coupler to coupler) in the middle.
    assert offsets[3] - offsets[0] == pytest.approx(17.375 + 2.5)
    assert offsets[8] - offsets[4] == pytest.approx(24.775)
    assert offsets[-1] == pytest.approx(2 * 25.835 + 6 * 24.775 - 2 * (4.76 - 1.25))


@pytest.mark.parametrize(("train", "field"), [
    ({"cars": 3, "consist": [{}]}, "train.cars is not used with train.consist"),
    ({"vehicle": {"kind": "car27"}, "preset": "ave_s103"}, "train.vehicle is not used with train.preset"),
    ({"consist": [{}, {"kind": "moving_force"}]}, r"train.consist.1.kind 'moving_force' differs"),
    ({"consist": [{"kind": "hslm_a"}]}, r"train.consist.0.kind 'hslm_a' is a whole train"),
    ({"consist": [{}, {"contact_half_distance": 0.75}]}, r"train.consist.1.contact_half_distance"),
    ({"preset": "ave_s103", "consist": [{}]}, "train.consist differs from the cars of train.preset 'ave_s103'"),
    ({"consist": [{"front_overhang": 1.0}]}, "front_overhang = 1.0 m puts an axle outside the car"),
    ({"preset": "tgv"}, "'ave_s103'"),
])
def test_a_train_that_cannot_be_built_is_refused_naming_the_field(train: dict, field: str) -> None:
    with pytest.raises(ValidationError, match=field):
        Model.model_validate({"train": train})


def test_a_point_cannot_take_a_per_car_metric_name() -> None:
    with pytest.raises(ValidationError, match="point name 'car2' is taken by the per-car metrics"):
        Model.model_validate({"output": {"points": {"car2": 10.0}}})


def test_real_trains_beside_hslm_in_the_en1991_check_one_envelope_over_every_train(tmp_path: Path) -> None:
    base = {"track": None, "bridge": {"construction": "prestressed_concrete", "damping_ratio": "en1991",
                                      "deck_type": "direct_fastening"}, "output": {"keep_series": False}}
    trains = {"HSLM-A1": {"vehicle": {"kind": "hslm_a", "number": 1}}, "ICE2": {"preset": "ice2_iapf"},
              "Talgo 350": {"preset": "talgo_350_iapf"}}
    # The speed axis first: the whole train is still set before its speed.
    study = {"name": "en-real", "base": base, "axes": {"train.speed": {"from": 290, "to": 300, "step": 10,
                                                                       "unit": "km/h"}, "train": trains}}
    (tmp_path / "study.yaml").write_text(yaml.safe_dump(study, allow_unicode=True))
    done = subprocess.run([sys.executable, "-m", "service.cli", "run", "study.yaml", "--workers", "1"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "EN 1991-2: governing HSLM-A1" in done.stdout and "Worst amplification" not in done.stdout
    study_id = re.search(r"\(([0-9a-f]{32})\)", done.stdout).group(1)
    summary = json.loads(ttbi_in_process("en1991", study_id, "--json", cwd=tmp_path).stdout)
    (variant,) = summary["variants"]  # the train axis is what the envelope spans, not another variant
    assert [t["train"] for t in variant["trains"]] == ["HSLM-A1", "ICE2", "Talgo 350"]
    for train in variant["trains"]:
        assert len(train["points"]) == 2 and train["max_acceleration"] > 0
    # The axle layout of its trains: one figure, each train by name (the CLI and the API draw the same).
    drawn = ttbi_in_process("plot", study_id, "trains", "-o", "trains.png", cwd=tmp_path)
    assert drawn.returncode == 0, drawn.stderr
    assert (tmp_path / "trains.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    envelope = {round(p["speed_kmh"]): p["acceleration"] for p in variant["envelope"]}
    for speed in (290, 300):
        assert envelope[speed] == max(p["acceleration"] for t in variant["trains"] for p in t["points"]
                                      if round(p["speed_kmh"]) == speed)


@pytest.mark.slow
def test_ave_s103_in_its_real_order_equals_an_independent_vehicle_bridge_model() -> None:
    # The AVE S103 (27-DOF cars, vehicle–bridge interaction) at 300 km/h on the default 32 m girder with the EN
    # damping, bridge alone, against an independent 2-D model of the same cars on the girder's modes 1-9 with the
    # same Rayleigh ratios per mode (tests/analytic.py: cars_on_modal_beam), its axles from the published
    # geometry: mid-span deflection within 0.2 % and deck acceleration (modes up to f_max = f3) within 1.5 %
    # (measured: 0.001 % and 0.5 %); eight heavy middle cars give 5.5 % more deflection, so the check sees the cars.
    speed = 300 / 3.6
    base = {"track": None, "bridge": {"construction": "prestressed_concrete", "damping_ratio": "en1991"},
            "output": {"keep_series": False}}
    model = Model.model_validate({**base, "train": {"speed": speed, "preset": "ave_s103"}})
    result = simulate(model)
    bridge = model.bridge
    span = bridge.spans[0]
    EI, m = bridge.youngs_modulus * bridge.inertia_vertical, bridge.mass_per_length
    f1 = np.pi / (2 * span**2) * np.sqrt(EI / m)
    alpha, beta = result.meta["rayleigh_alpha"], result.meta["rayleigh_beta"]
    damping = {n: alpha / (4 * np.pi * n**2 * f1) + beta * np.pi * n**2 * f1 for n in range(1, 10)}
    band = [mode["n"] for mode in result.meta["deck_acceleration_modes"][0]["modes"]]
    assert band == [1, 2, 3]

    # The axles from the published geometry (docs/trains.md), not from ttbi: bogie centres 17.375 m apart, 2.5 m
    # wheelbase, 4.76 m from a free end and 3.70 m from a coupled end to the nearest bogie centre.
    fronts, bogies = [], []
    for car in range(8):
        front = 0.0 if car == 0 else fronts[-1] + (25.835 if car == 1 else 24.775)
        lead_overhang = 4.76 if car == 0 else 3.70
        fronts.append(front)
        bogies += [front + lead_overhang, front + lead_overhang + 17.375]
    published = np.array([c + s for c in bogies for s in (-1.25, 1.25)])
    published -= published[0]

    def reference(cars, offsets: np.ndarray) -> tuple[float, float]:
        _, deflection, acceleration = cars_on_modal_beam(span, EI, m, damping, cars, offsets, speed,
                                                         (span + offsets[-1]) / speed + 0.01,
                                                         model.contact.vertical_stiffness, band)
        return float(np.max(np.abs(deflection))), float(np.max(np.abs(acceleration)))

    assert np.array(model.axle_offsets()) == pytest.approx(published, abs=1e-9)
    real = reference([car.model_dump() for car in model.train.consist], published)
    ttbi = (result.peaks["bridge_displacement_vertical_span1"], result.peaks["bridge_deck_acceleration_en_span1"])
    assert ttbi[0] == pytest.approx(real[0], rel=2e-3) and ttbi[1] == pytest.approx(real[1], rel=1.5e-2), (ttbi, real)
    middle = model.train.consist[1].model_dump()  # eight heavy middle cars at the same axles
    alike = reference([middle] * 8, published)
    assert abs(ttbi[0] / alike[0] - 1) > 0.03  # 5.5 % more deflection


@pytest.mark.slow
def test_ave_s103_on_ballasted_track_equals_a_modal_superposition_with_the_track_as_mass() -> None:
    # The AVE S103 in its real order at 300 km/h over the default 32 m girder, now on ballasted track (0.6 m
    # sleepers: rails, pads, sleepers, ballast blocks, deck springs), against the independent modal model of the
    # cars on the girder (tests/analytic.py: cars_on_modal_beam) with the track's mass per metre added to the
    # girder's and the girder's own Rayleigh damping (C = α M_girder + β K_girder, so ζ_n = (α m_girder + β EI
    # (nπ/L)⁴) / (2 ω_n m)). Below f_max = f3 ≈ 41 Hz the track moves with the deck (its bounce on the deck springs
    # is near 80 Hz), so it is mass to the girder. The ballast blocks' shear coupling is off: the smeared model
    # has no blocks to couple (the next test checks the coupling against a model of the layered track). Measured:
    # deflection +0.03 %, deck acceleration +0.23 % (at the default time step 1.7e-5 s the same to 1e-4: the
    # bridge's band is far below what the coarser step resolves).
    speed = 300 / 3.6
    track = {"kind": "ballasted", "sleeper_spacing": 0.6,
             "ballast": {"ballast_shear_stiffness": 0.0, "ballast_shear_damping": 0.0}}
    model = Model.model_validate({"track": track, "train": {"speed": speed, "preset": "ave_s103"},
                                  "bridge": {"construction": "prestressed_concrete", "damping_ratio": "en1991"},
                                  "output": {"keep_series": False}, "solver": {"time_step": 1e-4}})
    result = simulate(model)
    bridge, rails, layers = model.bridge, model.track.rail, model.track.ballast
    span = bridge.spans[0]
    EI = bridge.youngs_modulus * bridge.inertia_vertical
    track_mass = 2 * rails.mass_per_length + (layers.sleeper_mass + 2 * layers.ballast_mass) / 0.6  # kg/m
    m = bridge.mass_per_length + track_mass
    alpha, beta = result.meta["rayleigh_alpha"], result.meta["rayleigh_beta"]
    damping = {}
    for n in range(1, 10):
        k4 = (n * np.pi / span) ** 4
        damping[n] = (alpha * bridge.mass_per_length + beta * EI * k4) / (2 * np.sqrt(EI * k4 / m) * m)
    band = [mode["n"] for mode in result.meta["deck_acceleration_modes"][0]["modes"]]
    offsets = np.array(model.axle_offsets())

    def reference(cars: list[dict]) -> tuple[float, float]:
        _, deflection, acceleration = cars_on_modal_beam(span, EI, m, damping, cars, offsets, speed,
                                                         (span + offsets[-1]) / speed + 0.01,
                                                         model.contact.vertical_stiffness, band)
        return float(np.max(np.abs(deflection))), float(np.max(np.abs(acceleration)))

    real = reference([car.model_dump() for car in model.train.consist])
    ttbi = (result.peaks["bridge_displacement_vertical_span1"], result.peaks["bridge_deck_acceleration_en_span1"])
    assert ttbi[0] == pytest.approx(real[0], rel=5e-3) and ttbi[1] == pytest.approx(real[1], rel=1.5e-2), (ttbi, real)
    alike = reference([model.train.consist[1].model_dump()] * 8)  # eight heavy middle cars: the check sees the cars
    print(f"ballasted AVE S103: deflection {ttbi[0] / real[0] - 1:+.2%}, deck acceleration {ttbi[1] / real[1] - 1:+.2%}"
          f" against the modal model; eight middle cars {alike[0] / ttbi[0] - 1:+.2%} deflection")
    assert abs(ttbi[0] / alike[0] - 1) > 0.03


@pytest.mark.slow
def test_ave_s103_on_ballasted_track_with_its_shear_coupling_equals_a_2d_layered_track_model() -> None:
    # The same train and girder on the default ballasted track, its blocks' shear coupling on, against an
    # independent 2-D model of the whole layered track (tests/analytic.py: ballasted_track_over_modal_beam: rail
    # beam, pads, sleepers, ballast blocks in shear, subgrade and deck springs, the girder in 12 modes, 2-D cars on
    # linear contact springs). The smeared model above cannot follow the coupling: with the cars it lowers the deck
    # acceleration by 7.7 % (with moving forces by 0.8 %), because the blocks' shear springs spread the step in
    # support stiffness at the bridge ends (deck springs 1.38e8 N/m, subgrade 7.75e7 N/m) over several sleepers, and
    # it is that step's wheel-force transient that the cars add to the deck (+8 % over the moving forces with the
    # coupling off, −4 % when the subgrade is given the deck's stiffness). Measured (lead-in and -out 30 m):
    # deflection +0.001 %, deck acceleration −0.03 % against the 2-D model; with the coupling off +0.00 %, −0.05 %.
    speed, dt = 300 / 3.6, 1e-4
    model = Model.model_validate({"track": {"kind": "ballasted", "sleeper_spacing": 0.6, "lead_in": 30.0,
                                            "lead_out": 30.0},
                                  "train": {"speed": speed, "preset": "ave_s103"},
                                  "bridge": {"construction": "prestressed_concrete", "damping_ratio": "en1991"},
                                  "output": {"keep_series": False}, "solver": {"time_step": dt}})
    result = simulate(model)
    bridge, track = model.bridge, model.track
    span = {"start": bridge.start, "length": bridge.spans[0], "EI": bridge.youngs_modulus * bridge.inertia_vertical,
            "mass_per_length": bridge.mass_per_length, "alpha": result.meta["rayleigh_alpha"],
            "beta": result.meta["rayleigh_beta"]}
    rail = {"EI": track.rail.youngs_modulus * track.rail.inertia_vertical,
            "mass_per_length": track.rail.mass_per_length}
    _, deflection, acceleration = ballasted_track_over_modal_beam(
        span, track.ballast.model_dump(), rail, 0.6, (track.x_min, track.x_max), speed, dt, model.duration(),
        np.array(model.axle_offsets()), cars=[car.model_dump() for car in model.train.consist],
        contact_stiffness=model.contact.vertical_stiffness, start=model.start_position())
    f_max = bridge.en1991_band(bridge.spans[0])[2]
    reference = (float(np.max(np.abs(deflection))),
                 float(np.max(np.abs(zero_phase_lowpass(acceleration, dt, f_max, EN_PASSBAND_GAIN)))))
    ttbi = (result.peaks["bridge_displacement_vertical_span1"], result.peaks["bridge_deck_acceleration_en_span1"])
    print(f"ballasted AVE S103 with shear coupling: deflection {ttbi[0] / reference[0] - 1:+.3%}, deck acceleration "
          f"{ttbi[1] / reference[1] - 1:+.3%} against the 2-D layered track model")
    assert ttbi[0] == pytest.approx(reference[0], rel=2e-3) and ttbi[1] == pytest.approx(reference[1], rel=5e-3)


def test_the_quasi_static_reference_of_phi_dyn_carries_each_cars_own_axle_loads() -> None:
    light, heavy = {"car_body_mass": 30000.0}, {"car_body_mass": 55000.0}
    model = _model({"consist": [light, heavy]})
    offsets, loads = static_axle_loads(model, build_train(model))
    assert offsets.size == loads.size == 8
    assert loads == pytest.approx([(30000.0 + 4800 + 9600) * 9.81 / 4] * 4 + [(55000.0 + 4800 + 9600) * 9.81 / 4] * 4)
    assert loads.sum() == pytest.approx(build_train(model).weight)



def test_an_axis_reaches_one_car_of_a_consist_and_a_numbered_path_without_the_list_is_refused() -> None:
    cars = [{"car_body_mass": 40000.0}, {"car_body_mass": 40000.0}]
    study = StudyDefinition.model_validate({"name": "one-car", "base": {**FAST, "train": {"consist": cars}},
                                            "axes": {"train.consist.1.car_body_mass": [30000.0, 50000.0]}})
    masses = [[car["car_body_mass"] for car in spec.model["train"]["consist"]] for spec in expand(study, 100, 10**7)]
    assert masses == [[40000.0, 30000.0], [40000.0, 50000.0]]
    for path, words in (("train.consist.2.car_body_mass", "train.consist has 2 entries"),):
        bad = StudyDefinition.model_validate({"name": "bad", "base": {"train": {"consist": cars}},
                                              "axes": {path: [1.0]}})
        with pytest.raises(StudyError, match=words):
            expand(bad, 100, 10**7)
    preset = StudyDefinition.model_validate({"name": "bad", "base": {"train": {"preset": "ave_s103"}},
                                             "axes": {"train.consist.1.car_body_mass": [1.0]}})
    with pytest.raises(StudyError, match="train.consist is not a list in the base"):
        expand(preset, 100, 10**7)


def test_the_en1991_rule_one_predicate_for_the_run_and_the_figures() -> None:
    hslm, real = {"train": {"vehicle": {"kind": "hslm_a", "number": 1}}}, {"train": {"preset": "ice2_iapf"}}
    void = {**real, "unsupported_sleepers": [{"x": 6.0}]}
    assert is_en1991_study([hslm, real]) and is_en1991_study([real])
    assert not is_en1991_study([real, void])  # real trains over a defect: a defect study
    assert not is_en1991_study([hslm, {"train": {"cars": 2}}]) and not is_en1991_study([])
