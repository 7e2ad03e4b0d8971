"""Time integration constants shared by the fast and the reference integrators: Newmark-β and generalized-α.

Both solve M a + C v + K(t) u = f(t). Generalized-α (Chung & Hulbert 1993) balances the equation at
intermediate times, M a_{n+1−αm} + C v_{n+1−αf} + K u_{n+1−αf} = f_{n+1−αf} with x_{n+1−α} = (1 − α) x_{n+1} +
α x_n and Newmark's relations for u, v, a; divided by (1 − αf) it reads

    A u_{n+1} = f_{n+1} − B λ_{n+1} + M p' + C q' − c K u_n + c (f_n − B_n λ_n),   A = K + m a0 M + a1 C,

m = (1−αm)/(1−αf), c = αf/(1 − αf), with the total-form history vectors p' = m (a0 u + a2 v + a3 a) − αm/(1−αf) a
and q' = a1 u + (a4 − c) v + a5 a of the state; αm = αf = 0 is Newmark's method. Both integrators solve it in
incremental form, for Δu = u_{n+1} − u_n:

    A Δu = f_{n+1} − B λ_{n+1} + M (p' − m a0 u_n) + C (q' − a1 u_n) − (1 + c) K u_n + c (f_n − B_n λ_n),

whose history weights on u_n vanish for M and C (history_weights); the contact forces λ_{n+1} = D (Bᵀ (u_n + Δu)
− ρ) enter through the gaps of u_n + Δu. The acceleration a_{n+1} = a0 Δu − a2 v_n − a3 a_n then
carries the rounding of Δu, not that of u_{n+1} − u_n with u_{n+1} from a total-form solve: with a0 = 4/Δt²
(1.7e9 at Δt = 48 µs) the latter put a floor of about 1e-7 m/s² under a car body's acceleration, measured as a
difference of 8e-6 of its peak between the two integrators.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Newmark:
    """Integration constants (αm = αf = 0: Newmark-β; see generalized_alpha)."""

    dt: float
    beta: float = 0.25
    gamma: float = 0.5
    alpha_m: float = 0.0
    alpha_f: float = 0.0

    @classmethod
    def generalized_alpha(cls, dt: float, spectral_radius: float) -> Newmark:
        """Chung & Hulbert's parameters for a high-frequency spectral radius ρ∞ (1: no numerical damping, 0:
        annihilation in one step); second-order accurate for every ρ∞."""
        rho = spectral_radius
        alpha_m = (2.0 * rho - 1.0) / (rho + 1.0)
        alpha_f = rho / (rho + 1.0)
        gamma = 0.5 - alpha_m + alpha_f
        beta = 0.25 * (1.0 - alpha_m + alpha_f) ** 2
        return cls(dt, beta, gamma, alpha_m, alpha_f)

    @property
    def a0(self) -> float:
        return 1.0 / (self.beta * self.dt**2)

    @property
    def a1(self) -> float:
        return self.gamma / (self.beta * self.dt)

    @property
    def a2(self) -> float:
        return 1.0 / (self.beta * self.dt)

    @property
    def a3(self) -> float:
        return 1.0 / (2.0 * self.beta) - 1.0

    @property
    def a4(self) -> float:
        return self.gamma / self.beta - 1.0

    @property
    def a5(self) -> float:
        return self.dt / 2.0 * (self.gamma / self.beta - 2.0)

    @property
    def mass_coefficient(self) -> float:
        """The factor of M in the effective matrix K + mass_coefficient·M + damping_coefficient·C."""
        return (1.0 - self.alpha_m) / (1.0 - self.alpha_f) * self.a0

    @property
    def damping_coefficient(self) -> float:
        return self.a1

    @property
    def carry(self) -> float:
        """c = αf/(1 − αf): the weight of the previous step's forces in the effective load (whose K term is
        −(1 + c) K u_n in incremental form)."""
        return self.alpha_f / (1.0 - self.alpha_f)

    def history_weights(self) -> np.ndarray:
        """W (3 × 3): the vectors that multiply M, C and K in the incremental effective load, W [u; v; a].

        Newmark: a2 v + a3 a for M, a4 v + a5 a for C, −u for K. Generalized-α: p' − m a0 u = m (a2 v + a3 a) −
        αm/(1−αf) a with m = (1−αm)/(1−αf), q' − a1 u = (a4 − c) v + a5 a, and −(1 + c) u."""
        m, c = (1.0 - self.alpha_m) / (1.0 - self.alpha_f), self.carry
        p = [0.0, m * self.a2, m * self.a3 - self.alpha_m / (1.0 - self.alpha_f)]
        q = [0.0, self.a4 - c, self.a5]
        return np.array([p, q, [-(1.0 + c), 0.0, 0.0]])

    def dashpot_weights(self) -> np.ndarray:
        """The total-form q' (3,): q'·[u; v; a] is the history part of the velocity, v_{n+1} = a1 u_{n+1} − q'
        for Newmark (for generalized-α the left side is v_{n+1} + c v_n; gap supports, which use it for their
        dashpots' force in contact.ContactSet.effective, are refused with generalized-α, model.py)."""
        return np.array([self.a1, self.a4 - self.carry, self.a5])

    def update_weights(self) -> np.ndarray:
        """Q (3 × 4): [u; v; a] at t_{n+1} = Q [u; v; a; Δu] (the Newmark update as one small product)."""
        c1, c2 = self.dt * (1.0 - self.gamma), self.dt * self.gamma
        a_row = np.array([0.0, -self.a2, -self.a3, self.a0])  # a_new = a0 Δu − a2 v − a3 a
        v_row = np.array([0.0, 1.0, c1, 0.0]) + c2 * a_row  # v_new = v + c1 a + c2 a_new
        return np.array([[1.0, 0.0, 0.0, 1.0], v_row, a_row])
