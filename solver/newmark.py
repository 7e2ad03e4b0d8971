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

    def history(self, u, v, a, p, q) -> None:
        """Into p and q, the vectors that multiply M and C in the effective load: a0 u + a2 v + a3 a, a1 u + a4 v + a5 a."""
        np.multiply(u, self.a0, out=p)
        p += self.a2 * v
        p += self.a3 * a
        np.multiply(u, self.a1, out=q)
        q += self.a4 * v
        q += self.a5 * a

    def update(self, u_new, u, v, a) -> None:
        """Move the state (u, v, a) to t_{n+1} in place, given the new displacement."""
        a_new = u_new - u
        a_new *= self.a0
        a_new -= self.a2 * v
        a_new -= self.a3 * a
        v += self.dt * (1.0 - self.gamma) * a
        v += self.dt * self.gamma * a_new
        a[:] = a_new
        u[:] = u_new
