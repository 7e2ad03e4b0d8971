"""Closed-form and independently computed reference solutions used by the physics tests."""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp


def fryba_midspan_peak(P: float, L: float, EI: float, m: float, v: float, modes: int = 60,
                       samples: int = 20001) -> float:
    """Peak mid-span deflection (m) of an undamped simply supported beam under a force P crossing at speed v.

    Fryba's series: w(x,t) = Σ 2P/(mL) /(ω_n² − (nπv/L)²) [sin(nπvt/L) − (nπv/L)/ω_n sin(ω_n t)] sin(nπx/L),
    evaluated while the force is on the beam (0 ≤ t ≤ L/v).
    """
    t = np.linspace(0.0, L / v, samples)
    w = np.zeros_like(t)
    for n in range(1, modes + 1):
        omega_n = (n * np.pi / L) ** 2 * np.sqrt(EI / m)
        Omega = n * np.pi * v / L
        q = 2 * P / (m * L) / (omega_n**2 - Omega**2) * (np.sin(Omega * t) - Omega / omega_n * np.sin(omega_n * t))
        w += q * np.sin(n * np.pi / 2)
    return float(np.max(np.abs(w)))


def sprung_mass_modal(L: float, EI: float, m: float, M: float, k: float, v: float, modes: int = 25,
                      g: float = 9.81):
    """Converged modal solution of a sprung mass crossing a simply supported beam (Yang & Yau / Biggs, all modes).

    Returns (peak mid-span deflection, peak sprung-mass acceleration). The mass starts in static
    equilibrium over the left support; the spring is bonded to the beam.
    """
    n = np.arange(1, modes + 1)
    omega = (n * np.pi / L) ** 2 * np.sqrt(EI / m)

    def rhs(t, y):
        q, qd, z, zd = y[:modes], y[modes : 2 * modes], y[-2], y[-1]
        phi = np.sin(n * np.pi * v * t / L)
        w_c = phi @ q
        spring = k * (z - w_c)  # > 0: spring stretched; pulls the mass down and the beam up
        qdd = -(omega**2) * q + 2.0 / (m * L) * phi * spring
        zdd = -spring / M - g
        return np.concatenate([qd, qdd, [zd, zdd]])

    y0 = np.zeros(2 * modes + 2)
    y0[-2] = -M * g / k
    t_end = L / v
    t_eval = np.linspace(0, t_end, 20001)
    sol = solve_ivp(rhs, (0, t_end), y0, method="DOP853", rtol=1e-10, atol=1e-13, t_eval=t_eval)
    mid = np.sin(n * np.pi / 2) @ sol.y[:modes]
    zdd = np.array([rhs(t, y)[-1] for t, y in zip(sol.t, sol.y.T, strict=True)])
    return float(np.max(np.abs(mid))), float(np.max(np.abs(zdd)))


def winkler_deflection(P: float, EI: float, k_foundation: float) -> float:
    """Deflection under a point load on an infinite beam on a Winkler foundation: P·β/(2k), β = (k/4EI)^¼."""
    beta = (k_foundation / (4 * EI)) ** 0.25
    return P * beta / (2 * k_foundation)
