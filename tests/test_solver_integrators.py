"""The time integrators on a single-DOF oscillator, against its closed form: accuracy order and numerical damping.

The same constants (solver.newmark.Newmark) drive both paths of the solver; here they advance m ü + k u = 0 from
u = 1, u̇ = 0 with the incremental update the integrators use (effective matrix, history weights with the
−(1 + c) k u_n of generalized-α's carry, the solve for Δu).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from solver.newmark import Newmark


def _oscillate(nm: Newmark, omega: float, steps: int) -> np.ndarray:
    """u at every step of m ü + k u = 0 (m = 1, k = ω²), u(0) = 1, u̇(0) = 0."""
    k, m = omega**2, 1.0
    state = np.array([1.0, 0.0, -k * 1.0])  # u, v, a (a from the equation of motion at t = 0)
    weights, update = nm.history_weights(), nm.update_weights()
    effective = k + nm.mass_coefficient * m
    out = [state[0]]
    for _ in range(steps):
        history = weights @ state
        load = m * history[0] + k * history[2]
        state = update @ np.append(state, load / effective)
        out.append(state[0])
    return np.array(out)


@pytest.mark.parametrize("nm_of", [lambda dt: Newmark(dt), lambda dt: Newmark.generalized_alpha(dt, 0.8)])
def test_second_order_accuracy(nm_of) -> None:
    omega, T = 2 * math.pi, 1.0
    errors = []
    for steps_per_period in (40, 80, 160):
        dt = T / steps_per_period
        u = _oscillate(nm_of(dt), omega, 4 * steps_per_period)
        errors.append(abs(u[-1] - math.cos(omega * 4 * T)))
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(orders > 1.9), (errors, orders)


def _amplification(nm: Newmark, omega: float) -> np.ndarray:
    """The linear map of one step on (u, v, a) of m ü + k u = 0 (m = 1, k = ω²)."""
    k = omega**2
    weights, update = nm.history_weights(), nm.update_weights()
    columns = []
    for state in np.eye(3):
        history = weights @ state
        load = history[0] + k * history[2]
        columns.append(update @ np.append(state, load / (k + nm.mass_coefficient)))
    return np.array(columns).T


@pytest.mark.parametrize("rho", [0.0, 0.5, 0.8, 1.0])
def test_generalized_alpha_damps_unresolved_frequencies_to_its_spectral_radius(rho: float) -> None:
    # ω Δt = 1e6: an unresolved mode. The spectral radius of one step → ρ∞ (Chung & Hulbert 1993); Newmark's
    # average acceleration keeps every mode at 1 (no numerical damping); resolved modes are barely damped.
    radius = np.abs(np.linalg.eigvals(_amplification(Newmark.generalized_alpha(1.0, rho), 1e6))).max()
    assert radius == pytest.approx(rho, abs=1e-3)
    assert np.abs(np.linalg.eigvals(_amplification(Newmark(1.0), 1e6))).max() == pytest.approx(1.0, abs=1e-9)
    resolved = np.abs(np.linalg.eigvals(_amplification(Newmark.generalized_alpha(1.0, rho), 2 * math.pi / 40))).max()
    assert resolved > 0.999  # 40 steps per period: < 0.1 % amplitude loss per step
