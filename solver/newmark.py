"""Newmark-β constants and the state update shared by the fast and the reference integrators."""

from __future__ import annotations

from dataclasses import dataclass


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

    def history(self, u, v, a):
        """The two vectors that multiply M and C in the effective load: (a0 u + a2 v + a3 a, a1 u + a4 v + a5 a)."""
        return self.a0 * u + self.a2 * v + self.a3 * a, self.a1 * u + self.a4 * v + self.a5 * a

    def update(self, u_new, u, v, a):
        """Velocity and acceleration at t_{n+1} from the new displacement."""
        a_new = self.a0 * (u_new - u) - self.a2 * v - self.a3 * a
        v_new = v + self.dt * ((1.0 - self.gamma) * a + self.gamma * a_new)
        return v_new, a_new
