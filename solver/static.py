"""The static start: the whole train in equilibrium under gravity (and moving forces) at its first position."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .contact_law import ContactLaw
from .errors import SolverError
from .loads import StepInput
from .structure import Structure
from .system import block_diag, contact_vectors
from .vehicle import TrainModel


def static_state(structure: Structure, train: TrainModel, inp: StepInput, max_iterations: int = 50):
    """(u_s, u_v, λ, active) of the static equilibrium; raises SolverError if the contact state does not settle."""
    K = block_diag(structure.K, train.K).tocsc()
    r = np.concatenate([inp.load(structure.n), train.gravity])
    active = np.ones(train.contacts.size, bool)
    if train.contacts.size == 0:
        return spla.spsolve(K, r), np.zeros(0), np.zeros(0), active
    B = contact_vectors(inp, train, structure.n)
    k = train.contacts.stiffness

    def solve(state: np.ndarray) -> tuple:
        D = sp.diags(np.where(state, k, 0.0))
        x = spla.spsolve((K + B @ D @ B.T).tocsc(), r + B @ (D @ inp.irregularity))
        gap = B.T @ x - inp.irregularity
        return np.where(state, k * gap, 0.0), gap, x

    # The same law as every time step (contact_law), from every contact closed.
    law = ContactLaw(train.contacts, max_iterations)
    lam, active, x = law.settle(solve, active)
    if law.iteration_limit_hits:
        raise SolverError(f"the static start found no consistent contact state in {max_iterations} iterations "
                          "(wheels at the start position alternate between lifted and loaded)")
    return x[: structure.n], x[structure.n :], lam, active
