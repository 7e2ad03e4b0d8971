"""The reference path: assemble and factorize the full coupled system at every step and contact iteration.

Plain, obviously right and slow: the check on the fast path.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..contact_law import ContactLaw
from ..errors import SolverError
from ..loads import LoadChunk
from ..newmark import Newmark
from ..state import NewmarkState
from ..structure import Structure
from ..surface import ContactSet
from ..system import block_diag, contact_vectors, vehicle_block
from ..vehicle import TrainModel


class ReferenceIntegrator:
    def __init__(self, structure: Structure, train: TrainModel, newmark: Newmark, max_iterations: int):
        self.train = train
        self.state = NewmarkState(structure, train, newmark)
        self.law = ContactLaw(train.contacts, max_iterations)
        self.n_s = structure.n
        self.k = train.contacts.stiffness
        self.c = newmark.carry
        # Gap supports carry a dashpot: their spring and dashpot act as one stiffness k + a1 c on the step's
        # displacement with a history part in the gap offset (ContactSet.effective); wheels have none.
        self.damped = isinstance(train.contacts, ContactSet)
        if self.damped:
            self.k, self.rho_scale, self.q_share = train.contacts.effective(newmark.a1)
        # Gravity is constant: f_{n+1} + c f_n = (1 + c) f.
        self.gravity = (1.0 + self.c) * np.concatenate([np.zeros(self.n_s), train.gravity])
        self.previous = np.zeros(self.state.n)  # generalized-α: c (f_n − B_n λ_n) of the moving load
        A_s = structure.K + newmark.mass_coefficient * structure.M + newmark.damping_coefficient * structure.C
        self.A = block_diag(A_s, vehicle_block(train, newmark.mass_coefficient, newmark.damping_coefficient)).tocsc()
        self.active = np.ones(train.contacts.size, bool)
        self.openings = 0

    def start(self, u_s: np.ndarray, u_v: np.ndarray, active: np.ndarray, inp, lam: np.ndarray) -> None:
        """Start from the static state; `inp` and `lam` (its contact forces) at t = 0 for generalized-α's carry."""
        self.state.start(u_s, u_v)
        self.active = active
        self._carry(inp, contact_vectors(inp, self.train, self.n_s), lam)

    def _carry(self, inp, B, lam: np.ndarray) -> None:
        if self.c:
            self.previous[:] = -(B @ lam)
            self.previous[: self.n_s] += inp.load(self.n_s)
            self.previous *= self.c

    def run(self, chunk: LoadChunk, recorder, first_step: int, dt: float) -> None:
        """Advance the steps of `chunk`, recording each; the first is step number `first_step`."""
        for j in range(chunk.size):
            step = first_step + j
            inp = chunk.step(j)
            lam = self.step(inp)
            if not np.isfinite(self.state.u.sum()):
                raise SolverError(f"non-finite displacement at t = {step * dt:.4f} s (step {step}): "
                                  "the integration is unstable")
            recorder.record(step, step * dt, self.state, inp, lam)

    def step(self, inp) -> np.ndarray:
        state = self.state
        r = state.history_matrix @ state.history_vectors()  # incremental effective load: the system is solved for Δu
        r += self.gravity
        r[: self.n_s] += inp.load(self.n_s)
        if self.c:
            r += self.previous
        B = contact_vectors(inp, self.train, self.n_s)
        rho = inp.irregularity
        if self.damped:
            q = state.dashpot_history()
            rho = self.rho_scale * rho - self.q_share * np.einsum("mw,mw->m", inp.coefs, q[inp.dofs])
        current = B.T @ state.u  # the gaps' part from u_n: gap = Bᵀ (u_n + Δu) − ρ

        def solve(active: np.ndarray):
            D = sp.diags(np.where(active, self.k, 0.0))
            du = spla.splu((self.A + B @ D @ B.T).tocsc()).solve(r + B @ (D @ (rho - current)))
            gap = B.T @ du + current - rho
            return np.where(active, self.k * gap, 0.0), gap, du

        lam, active, du = self.law.settle(solve, self.active)
        if active is not self.active:
            self.openings += int(np.count_nonzero(self.active & ~active & self.law.is_vertical))
            self.active = active
        state.advance(du)
        self._carry(inp, B, lam)
        return lam

    def counters_meta(self) -> dict:
        law = self.law
        return {"contact_openings": self.openings, "max_contact_iterations_used": law.iterations_max,
                "contact_iteration_limit_hits": law.iteration_limit_hits,
                "contact_grazing_resolutions": law.grazing_resolutions}
