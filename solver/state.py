"""The integrators' state: [u; v; a] of structure and vehicles and the incremental effective load."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .newmark import Newmark
from .structure import Structure
from .system import block_diag
from .vehicle import TrainModel


class NewmarkState:
    """[u; v; a] of structure and vehicles as the rows of one array, and the effective load of the incremental
    Newmark formulation, f + M p + C q − K u with p = a2 v + a3 a and q = a4 v + a5 a (Newmark; generalized-α's
    weights: newmark.py).

    The structural DOFs are held in the order `order` (storage index -> structural DOF); `storage` maps a DOF
    to its index. The fast path keeps them in its band order so that its solves need no gathers.
    """

    def __init__(self, structure: Structure, train: TrainModel, newmark: Newmark, order: np.ndarray | None = None):
        self.n_s, self.n_v = structure.n, train.n
        n = self.n = self.n_s + self.n_v
        self.order = np.arange(self.n_s) if order is None else order
        self.storage = np.empty_like(self.order)
        self.storage[self.order] = np.arange(self.n_s)
        # Rows u, v, a and a scratch row for the increment Δu: history and update are one small product each.
        self.array = np.zeros((4, n))
        self.u, self.v, self.a = self.array[0], self.array[1], self.array[2]
        self.u_s, self.a_s = self.u[: self.n_s], self.a[: self.n_s]
        self.u_v, self.a_v = self.u[self.n_s :], self.a[self.n_s :]
        self.history_weights = newmark.history_weights()
        self.dashpot_weights = newmark.dashpot_weights()
        self.update_weights = newmark.update_weights()
        self._next = np.zeros((3, n))
        M_s, C_s, K_s = structure.M, structure.C, structure.K
        if order is not None:
            M_s, C_s, K_s = M_s[order][:, order], C_s[order][:, order], K_s[order][:, order]
        blocks = [block_diag(M_s, train.M), block_diag(C_s, train.C), block_diag(K_s, train.K)]
        self.history_matrix = sp.hstack(blocks).tocsr()  # [M C K], times the history vectors
        self.pq = np.zeros(len(blocks) * n)

    def start(self, u_s: np.ndarray, u_v: np.ndarray) -> None:
        """Static equilibrium: displacements given (structure in DOF order), velocities and accelerations zero."""
        self.array[:] = 0.0
        self.u_s[:], self.u_v[:] = u_s[self.order], u_v

    def history_vectors(self) -> np.ndarray:
        """[p; q; −(1 + c) u] of the current state (in a reused buffer)."""
        np.dot(self.history_weights, self.array[:3], out=self.pq.reshape(-1, self.n))
        return self.pq

    def dashpot_history(self) -> np.ndarray:
        """q'·[u; v; a] of the structure: v_{n+1} = a1 u_{n+1} − q' (the gap supports' dashpots)."""
        return self.dashpot_weights @ self.array[:3, : self.n_s]

    def advance(self, du: np.ndarray) -> None:
        """Newmark update of the state by the displacement increments du (in storage order)."""
        self.array[3] = du
        np.dot(self.update_weights, self.array, out=self._next)
        self.array[:3] = self._next
