"""The EN 1991-2 deck acceleration against an independent modal superposition: the default 32 m span under HSLM-A
trains, every mode up to f_max = max(30 Hz, 1.5·f0, f3) counted in full with the damping ratio of Table 6.6."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from solver import Model, simulate
from solver.model import HslmTrain

from .analytic import moving_forces_midspan

SPAN = 32.0
EN_DAMPING = 0.010  # EN 1991-2 Table 6.6, prestressed concrete, L ≥ 20 m
KMH = 1 / 3.6


def _en_model(number: int, speed: float) -> Model:
    return Model.model_validate({
        "track": None, "bridge": {"construction": "prestressed_concrete", "damping_ratio": "en1991"},
        "train": {"speed": speed, "vehicle": {"kind": "hslm_a", "number": number}}, "output": {"keep_series": False}})


def _girder(model: Model) -> tuple[float, float, float]:
    """EI (N·m²), m (kg/m) and f1 (Hz) of the default girder, from the model's inputs."""
    bridge = model.bridge
    EI, m = bridge.youngs_modulus * bridge.inertia_vertical, bridge.mass_per_length
    return EI, m, math.pi / (2 * SPAN**2) * math.sqrt(EI / m)


def test_closed_form_modal_response_equals_the_integrated_modal_equations() -> None:
    # The reference itself: three forces, modes 1 and 3 with different ζ, against DOP853 on the modal equations
    # (1e-11): the same deflection and acceleration to 1e-6 of their peaks, during the crossing and after it.
    L, EI, m, v = 20.0, 2.0e11, 2.0e4, 60.0
    offsets, loads = np.array([0.0, 3.0, 17.0]), np.array([1.0e5, 2.0e5, 1.5e5])
    damping = {1: 0.01, 3: 0.03}
    t = np.linspace(0.0, (L + offsets[-1]) / v + 0.5, 4001)
    deflection, acceleration = moving_forces_midspan(L, EI, m, damping, offsets, loads, v, t)
    n = np.array(sorted(damping))
    zeta = np.array([damping[k] for k in n])
    omega = (n * np.pi / L) ** 2 * np.sqrt(EI / m)

    def force(time: float) -> np.ndarray:
        x = v * time - offsets
        on = (x >= 0) & (x <= L)
        return 2.0 / (m * L) * (np.sin(np.outer(n, x[on]) * np.pi / L) @ loads[on])

    def rhs(time: float, y: np.ndarray) -> np.ndarray:
        q, qd = y[: n.size], y[n.size :]
        return np.concatenate([qd, force(time) - 2 * zeta * omega * qd - omega**2 * q])

    sol = solve_ivp(rhs, (0.0, t[-1]), np.zeros(2 * n.size), method="DOP853", t_eval=t, rtol=1e-11, atol=1e-15,
                    max_step=1e-3)
    shape = np.sin(n * np.pi / 2)
    expected_deflection = shape @ sol.y[: n.size]
    expected_acceleration = shape @ np.array([rhs(time, y)[n.size :] for time, y in zip(t, sol.y.T, strict=True)]).T
    assert np.max(np.abs(deflection - expected_deflection)) < 1e-6 * np.max(np.abs(expected_deflection))
    assert np.max(np.abs(acceleration - expected_acceleration)) < 1e-6 * np.max(np.abs(expected_acceleration))


# At resonance: A1 and A5 at their v1 = f0·D (294 and 360 km/h), A9 at 420 km/h (the governing case of the sweep,
# below its v1 = 426 km/h). Off resonance: A1 at 140 km/h, A5 at 300 km/h and A9 at 190 km/h; at 300 km/h the
# largest deck acceleration of A5 comes in the free vibration after the train has left (7.6 % above the largest
# during the crossing).
CASES = [(1, None), (5, None), (9, 420.0 * KMH), (1, 140.0 * KMH), (5, 300.0 * KMH), (9, 190.0 * KMH)]


@pytest.mark.parametrize(("number", "speed"), CASES)
def test_en_deck_acceleration_counts_every_mode_up_to_f_max_with_the_en_damping(number: int,
                                                                                speed: float | None) -> None:
    # ttbi (finite elements, Rayleigh damping, Newmark at the recommended step, the EN low-pass) against the exact
    # modal superposition of modes 1 ... f_max with ζ = 1 % each and nothing above f_max, sampled every 0.2 ms
    # (3e-4 off a crest of mode 3 at most) until 3 s after the last axle has left (the free vibration has decayed
    # by then: e^(−2π·0.01·4.54·3) = 0.42 of mode 1, and the peak of every HSLM-A case on this span came within
    # 0.42 periods of f0 after the exit): within 3 % either way (measured over 140–420 km/h in 10 km/h steps for
    # A1, A5, A9: −1.8 % to +3.2 %, the extremes near a resonance of mode 3 with a harmonic of the coach passing,
    # where Newmark's period error at 40 steps per period of f3 moves the peak; at half the step within 1 %).
    probe = _en_model(number, 100.0)
    EI, m, f1 = _girder(probe)
    train = HslmTrain(number=number)
    speed = speed if speed is not None else f1 * train.coach_length
    model = _en_model(number, speed)
    result = simulate(model)

    f_max = max(30.0, 1.5 * f1, 9 * f1)  # EN 1991-2 6.4.6.5(3): f3 = 9·f1 on a simply supported span
    band = [n for n in range(1, 20) if n**2 * f1 <= f_max * (1 + 1e-12)]
    assert band == [1, 2, 3]
    offsets, loads = np.array(train.axle_positions), np.array(train.axle_loads)
    t = np.arange(0.0, (SPAN + offsets[-1]) / speed + 3.0, 2e-4)
    _, acceleration = moving_forces_midspan(SPAN, EI, m, dict.fromkeys(band, EN_DAMPING), offsets, loads, speed, t)
    reference = float(np.max(np.abs(acceleration)))
    ttbi = result.peaks["bridge_deck_acceleration_en_span1"]
    assert 0.97 * reference <= ttbi <= 1.03 * reference, f"ttbi {ttbi:.4f} m/s², reference {reference:.4f} m/s²"

    # meta: every mode of the band, none damped more than Table 6.6 gives, none attenuated by more than 1 %.
    (span_modes,) = result.meta["deck_acceleration_modes"]
    modes = span_modes["modes"]
    assert [mode["n"] for mode in modes] == band
    assert [mode["frequency"] for mode in modes] == pytest.approx([n**2 * f1 for n in band], rel=1e-9)
    assert all(mode["damping_ratio"] <= EN_DAMPING * (1 + 1e-9) for mode in modes)
    assert modes[0]["damping_ratio"] == pytest.approx(EN_DAMPING) and modes[-1]["damping_ratio"] == pytest.approx(
        EN_DAMPING)
    assert all(mode["filter_gain"] >= 0.99 - 1e-9 for mode in modes)
    # The damping ratios are those of the model's own Rayleigh damping.
    alpha, beta = result.meta["rayleigh_alpha"], result.meta["rayleigh_beta"]
    for mode in modes:
        w = 2 * np.pi * mode["frequency"]
        assert mode["damping_ratio"] == pytest.approx(alpha / (2 * w) + beta * w / 2, rel=1e-12)
