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


@pytest.mark.parametrize("nm", [Newmark(1e-3), Newmark.generalized_alpha(1e-3, 0.8)])
def test_incremental_weights_are_the_total_form_less_the_effective_matrix(nm: Newmark) -> None:
    # Total form: A u_{n+1} = M p' + C q' − c K u_n with p' = m (a0 u + a2 v + a3 a) − αm/(1−αf) a, q' = a1 u + (a4 −
    # c) v + a5 a. Solved for Δu the load loses A u_n = (K + m a0 M + a1 C) u_n: the u-weights of M and C vanish and
    # K's becomes −(1 + c). The gap dashpots keep the total-form q' (v_{n+1} = a1 u_{n+1} − q').
    m, c = (1 - nm.alpha_m) / (1 - nm.alpha_f), nm.carry
    total = np.array([[m * nm.a0, m * nm.a2, m * nm.a3 - nm.alpha_m / (1 - nm.alpha_f)],
                      [nm.a1, nm.a4 - c, nm.a5], [-c, 0.0, 0.0]])
    effective = np.array([[nm.mass_coefficient, 0, 0], [nm.damping_coefficient, 0, 0], [1.0, 0, 0]])
    np.testing.assert_allclose(nm.history_weights(), total - effective, rtol=1e-14, atol=1e-9)
    np.testing.assert_allclose(nm.dashpot_weights(), total[1], rtol=1e-14)
    # The update takes Δu: u_{n+1} = u_n + Δu, and a, v as Newmark's relations with u_{n+1} − u_n = Δu.
    update = nm.update_weights()
    np.testing.assert_array_equal(update[0], [1.0, 0.0, 0.0, 1.0])
    assert update[1, 0] == update[2, 0] == 0.0
