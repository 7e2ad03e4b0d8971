"""Newmark-β constants and the state update shared by the fast and the reference integrators."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Newmark:
    """Integration constants for M a + C v + K(t) u = f(t) solved for u_{n+1} (total formulation)."""

    dt: float
    beta: float = 0.25
    gamma: float = 0.5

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

    def history_weights(self) -> np.ndarray:
        """W (2 × 3): [p; q] = W [u; v; a], the vectors that multiply M and C in the effective load
        (p = a0 u + a2 v + a3 a, q = a1 u + a4 v + a5 a)."""
        return np.array([[self.a0, self.a2, self.a3], [self.a1, self.a4, self.a5]])

    def update_weights(self) -> np.ndarray:
        """Q (3 × 4): [u; v; a] at t_{n+1} = Q [u; v; a; u_new] (the Newmark update as one small product)."""
        c1, c2 = self.dt * (1.0 - self.gamma), self.dt * self.gamma
        a_row = np.array([-self.a0, -self.a2, -self.a3, self.a0])  # a_new = a0 (u_new - u) - a2 v - a3 a
        v_row = np.array([0.0, 1.0, c1, 0.0]) + c2 * a_row  # v_new = v + c1 a + c2 a_new
        return np.array([[0.0, 0.0, 0.0, 1.0], v_row, a_row])
