"""Physics validation of the solver against closed-form and independently computed solutions.

Each tolerance is stated with the reason it is the right one.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse.linalg as spla
from scipy.integrate import quad

from solver import Model, simulate
from solver.errors import SolverError
from solver.irregularity import GERMAN, build_profile, fra_vertical, german_vertical, sample
from solver.loads import MovingLoads
from solver.static import static_state
from solver.structure import build_structure, vertical_bending_frequencies
from solver.vehicle import build_train

from .analytic import fryba_midspan_peak, sprung_mass_modal, winkler_deflection

# A 25 m beam whose critical speed (2 L f1 = 150 m/s) lies inside the allowed speed range.
FRYBA_BEAM = {"start": 0.0, "spans": [25.0], "youngs_modulus": 2.87e9, "inertia_vertical": 1.144, "area": 1.0,
              "mass_per_length": 2303.0, "damping_ratio": 0.0, "element_length": 0.5}


@pytest.mark.parametrize("speed", [30.0, 75.0, 135.0])
def test_moving_force_midspan_deflection_matches_fryba_series(speed: float) -> None:
    # 135 m/s is α = v / v_cr = 0.9, near resonance. Tolerance 0.5 %: 50 elements and Δt = 0.2 ms resolve the
    # first modes (which carry the deflection) to well under 0.1 %.
    P = 1.0e5
    model = Model.model_validate({
        "bridge": FRYBA_BEAM, "track": None,
        "train": {"speed": speed, "cars": 1, "vehicle": {"kind": "moving_force", "length": 1.0,
                                                       "axle_positions": [0.0], "axle_loads": [P]}},
        "solver": {"time_step": 2e-4},
    })
    result = simulate(model)
    EI = FRYBA_BEAM["youngs_modulus"] * FRYBA_BEAM["inertia_vertical"]
    expected = fryba_midspan_peak(P, 25.0, EI, FRYBA_BEAM["mass_per_length"], speed)
    assert result.peaks["bridge_displacement_vertical_span1"] == pytest.approx(expected, rel=5e-3)


@pytest.mark.parametrize("integrator", [{}, {"integrator": "generalized_alpha", "spectral_radius": 0.8}])
def test_example1_sprung_mass_matches_converged_modal_solution(integrator: dict) -> None:
    # The paper's Example 1 (Yang & Yau). The modal reference keeps 25 modes and is integrated to 1e-10,
    # so it is converged; 1 % on deflection and 3 % on the (high-frequency-sensitive) acceleration.
    beam = {"start": 0.0, "spans": [25.0], "youngs_modulus": 2.87e9, "inertia_vertical": 2.9, "area": 1.0,
            "mass_per_length": 2303.0, "damping_ratio": 0.0, "element_length": 0.5}
    model = Model.model_validate({
        "bridge": beam, "track": None,
        "train": {"speed": 27.78, "cars": 1, "vehicle": {"kind": "sprung_mass", "mass": 5757.0, "stiffness": 1.595e6}},
        "solver": {"time_step": 2e-4, **integrator},
    })
    result = simulate(model)
    deflection, acceleration = sprung_mass_modal(25.0, 2.87e9 * 2.9, 2303.0, 5757.0, 1.595e6, 27.78)
    assert deflection == pytest.approx(2.40e-3, rel=0.02)  # the paper's 2.395 mm, as a sanity check of the test
    assert result.peaks["bridge_displacement_vertical_span1"] == pytest.approx(deflection, rel=0.01)
    assert result.peaks["sprung_mass_acceleration"] == pytest.approx(acceleration, rel=0.03)


def test_static_rail_deflection_matches_winkler_beam() -> None:
    # Sleepers 0.2 m apart are much closer than the characteristic length 1/β ≈ 0.55 m, so the discrete
    # supports act as a continuous foundation k = k_s / s; 3 % covers the remaining discreteness.
    spacing, P = 0.2, 1.0e5
    model = Model.model_validate({"bridge": None, "track": {"length": 20.0, "lead_in": 0.0, "lead_out": 0.0,
                                                            "sleeper_spacing": spacing},
                                  "output": {"points": {"A": 6.0}}, "solver": {"time_step": 5e-4}})
    s = build_structure(model)
    dofs, coefs = s.rail_point("left", np.array([10.0]), "v")
    f = np.zeros(s.n)
    f[dofs[0]] = -P * coefs[0]
    u = spla.spsolve(s.K.tocsc(), f)
    deflection = -(coefs[0] @ u[dofs[0]])
    rail = model.track.rail
    expected = winkler_deflection(P, rail.youngs_modulus * rail.inertia_vertical,
                                  model.track.support.vertical_stiffness / spacing)
    assert deflection == pytest.approx(expected, rel=0.03)


def test_static_wheel_loads_sum_to_train_weight() -> None:
    # Equilibrium of the static start, with the train standing on the flexible track and bridge.
    model = Model.model_validate({"track": {"lead_in": 10.0, "lead_out": 10.0}, "train": {"cars": 2}})
    s, train = build_structure(model), build_train(model)
    loads = MovingLoads(model, s, train)
    inp = loads.at(0.7)  # leading axle at x = 60 m, last axle at 15.4 m: all wheels on the flexible track
    assert np.all(inp.coefs[train.contacts.direction == 0].any(axis=1))
    _, _, lam, active = static_state(s, train, inp)
    vertical = train.contacts.direction == 0
    assert active[vertical].all()
    assert -lam[vertical].sum() == pytest.approx(train.weight, rel=1e-9)


def test_static_start_raises_when_its_contact_state_does_not_settle() -> None:
    # A voided sleeper whose 5 mm gap stays open under the static train: the first solve (every contact closed)
    # finds its support in tension, so the state must change once. Allowed one iteration, the static start
    # raises instead of returning that unsettled iterate; allowed the default, it settles with the support open.
    model = Model.model_validate({"track": {"lead_in": 10.0, "lead_out": 10.0}, "train": {"cars": 1},
                                  "unsupported_sleepers": [{"x": 40.0, "gap": 5e-3}]})
    s, train = build_structure(model), build_train(model)
    loads = MovingLoads(model, s, train)  # appends the gap supports to the contacts
    inp = loads.at(0.0)
    with pytest.raises(SolverError, match="no consistent contact state in 1 iterations"):
        static_state(s, train, inp, max_iterations=1)
    _, _, lam, active = static_state(s, train, inp)
    supports = slice(train.contacts.wheels, train.contacts.size)
    assert not active[supports].any() and np.all(lam[supports] == 0.0)


_SMALL = {"train": {"cars": 1, "speed": 40.0}, "track": {"lead_in": 20.0, "lead_out": 10.0},
          "solver": {"time_step": 1e-3}, "output": {"keep_series": False}}


def test_a_singular_car_raises_a_solver_error_naming_the_vehicle_fields() -> None:
    # A primary stiffness of 1e300 N/m makes the car's effective matrix singular to working precision; LAPACK then
    # fails on some machines and returns garbage on others, so the fast path checks its condition number first.
    model = Model.model_validate({**_SMALL, "train": {**_SMALL["train"],
                                                      "vehicle": {"primary_vertical_stiffness": 1e300}}})
    with pytest.raises(SolverError, match=r"singular .*train\.vehicle stiffness, damping or mass"):
        simulate(model)
    assert simulate(Model.model_validate(_SMALL)).meta["steps"] > 0  # physical parameters pass the check


def test_a_non_finite_state_stops_the_kernel_with_the_time_it_happened() -> None:
    # The kernel returns a status instead of raising; the fast integrator turns it into a SolverError naming the
    # time (an unstable integration shows as this). A NaN put into the state after the static start stands in.
    from solver.integrators import FastIntegrator
    from solver.newmark import Newmark
    from solver.recorder import Recorder

    model = Model.model_validate(_SMALL)
    s, train = build_structure(model), build_train(model)
    loads = MovingLoads(model, s, train)
    integrator = FastIntegrator(s, train, Newmark(model.time_step), 30, loads.surface)
    inp = loads.at(0.0)
    u_s, u_v, lam, active = static_state(s, train, inp)
    integrator.start(u_s, u_v, active, inp, lam)
    integrator.state.array[0, 3] = np.nan
    recorder = Recorder(model, s, train, 40, integrator.state.storage)
    times = np.arange(1, 41) * model.time_step
    with pytest.raises(SolverError, match=r"non-finite displacement at t = 0\.0010 s \(step 1\)"):
        integrator.run(next(loads.chunks(times, size=40)), recorder, 1, model.time_step)


def test_bridge_first_vertical_frequency_matches_beam_theory() -> None:
    # Consistent-mass beam elements of 1 m on a 32 m span give the first bending mode to ≪ 1 %.
    model = Model.model_validate({"track": None, "train": {"vehicle": {"kind": "moving_force"}}})
    s = build_structure(model)
    eigenvalues = spla.eigsh(s.K, k=4, M=s.M, sigma=0.0, which="LM", return_eigenvectors=False)
    frequencies = np.sort(np.sqrt(eigenvalues)) / (2 * np.pi)
    f1 = vertical_bending_frequencies(model, 1)[0]
    assert f1 == pytest.approx(4.54, abs=0.05)
    assert frequencies[0] == pytest.approx(f1, rel=0.01)


@pytest.mark.parametrize("level", list(GERMAN))
def test_irregularity_sample_rms_matches_spectrum_integral(level: str) -> None:
    # 1500 bands over 1–120 m sampled over 4 km (longer than 2π/ΔΩ) average out cross terms: 2 %.
    x = np.arange(0.0, 4000.0, 0.25)
    profile = sample(lambda w: german_vertical(w, level), x, 1.0, 120.0, 1500, np.random.default_rng(3))
    expected = np.sqrt(quad(lambda w: german_vertical(np.array(w), level), 2 * np.pi / 120, 2 * np.pi, limit=200)[0])
    assert np.sqrt(np.mean(profile**2)) == pytest.approx(expected, rel=0.02)
    if level == "german_low":
        assert expected == pytest.approx(2.57e-3, rel=0.02)  # irregularity.md's figure


def test_fra_spectrum_sample_rms() -> None:
    # Kind 'fra' samples the FRA's own band by default (1.524–304.8 m). The rms check runs up to 120 m: the FRA
    # variance sits at the longest wavelengths, and a 4 km sample holds only ~13 independent 300 m waves, so its rms
    # scatters by ~20 % around the ensemble value whatever the sampler.
    assert Model.model_validate({"irregularity": {"kind": "fra"}}).irregularity.band() == (1.524, 304.8)
    x = np.arange(0.0, 4000.0, 0.25)
    profile = sample(lambda w: fra_vertical(w, 5), x, 1.524, 120.0, 1500, np.random.default_rng(1))
    expected = np.sqrt(quad(lambda w: fra_vertical(np.array(w), 5), 2 * np.pi / 120, 2 * np.pi / 1.524, limit=200)[0])
    assert np.sqrt(np.mean(profile**2)) == pytest.approx(expected, rel=0.02)


def test_irregularity_is_reproducible_from_its_seed() -> None:
    a = build_profile(Model.model_validate({"irregularity": {"kind": "german_high", "seed": 7}}), 0.7465)
    b = build_profile(Model.model_validate({"irregularity": {"kind": "german_high", "seed": 7}}), 0.7465)
    c = build_profile(Model.model_validate({"irregularity": {"kind": "german_high", "seed": 8}}), 0.7465)
    assert np.array_equal(a.vertical["left"], b.vertical["left"])
    assert not np.array_equal(a.vertical["left"], c.vertical["left"])
