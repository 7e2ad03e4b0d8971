"""Banded Cholesky of a sparse SPD matrix (reverse Cuthill-McKee ordering, LAPACK pbtrf, BLAS tbsv/tbtrs).

The structure's effective Newmark matrix is symmetric positive definite and, once its DOFs are
reordered, narrow-banded: a banded solve costs a fraction of a general sparse LU solve. Vectors are
handled in band order (position p holds DOF perm[p]) so that the solves need no gathers, and the two
triangular passes are exposed separately: a right-hand side that is zero before row s needs only the
trailing rows s: in the forward pass, and the unknowns of rows s: need only those rows in the backward
pass (both use the trailing block of the factor, itself banded).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.linalg import blas, lapack
from scipy.sparse.csgraph import breadth_first_order, reverse_cuthill_mckee


class BandedCholesky:
    """A = Uᵀ U in band order; factorize once, then forward (Uᵀ) and backward (U) passes in place."""

    def __init__(self, A: sp.spmatrix, last: np.ndarray | None = None):
        """`last`: DOFs to end the band order with. The order is then a breadth-first search from them,
        reversed, so that band position falls with the distance from them (along a track: monotone in x);
        without them, reverse Cuthill-McKee."""
        A = sp.csr_matrix(A)
        self.n = A.shape[0]
        if last is None or last.size == 0:
            perm = reverse_cuthill_mckee(A, symmetric_mode=True)
        else:
            perm = _breadth_first(A, last)[::-1]
        self.perm = np.ascontiguousarray(perm, dtype=np.intp)  # band position -> DOF
        self.position = np.empty_like(self.perm)  # DOF -> band position
        self.position[self.perm] = np.arange(self.n)
        P = A[self.perm][:, self.perm].tocoo()
        upper = P.row <= P.col
        rows, cols, vals = P.row[upper], P.col[upper], P.data[upper]
        self.bandwidth = int(np.max(cols - rows)) if rows.size else 0
        bands = np.zeros((self.bandwidth + 1, self.n))
        np.add.at(bands, (self.bandwidth + rows - cols, cols), vals)
        factor, info = lapack.dpbtrf(bands, lower=0)
        if info != 0:
            raise np.linalg.LinAlgError(f"matrix is not positive definite (LAPACK dpbtrf info = {info})")
        # Column slices of Fortran-ordered bands stay contiguous: the passes copy nothing. The forward pass
        # uses the lower-band copy L = Uᵀ: BLAS tbsv without transposition is about twice as fast.
        self.factor = np.asfortranarray(factor)
        self.lower = np.zeros_like(self.factor)
        kd = self.bandwidth
        for d in range(kd + 1):  # L[i + d, i] = U[i, i + d]
            self.lower[d, : self.n - d] = self.factor[kd - d, d:]

    def forward(self, b: np.ndarray, start: int = 0) -> None:
        """b ← U⁻ᵀ b in place, for b (band order, contiguous) that is zero before row `start`."""
        if start < self.n:
            blas.dtbsv(self.bandwidth, self.lower[:, start:], b[start:], lower=1, overwrite_x=1)

    def backward(self, y: np.ndarray, start: int = 0) -> None:
        """y[start:] ← (U⁻¹ y)[start:] in place (rows before `start` are left as they are)."""
        if start < self.n:
            blas.dtbsv(self.bandwidth, self.factor[:, start:], y[start:], overwrite_x=1)

    def solve(self, b: np.ndarray) -> np.ndarray:
        """x = A⁻¹ b for b in the original DOF order (the plain interface)."""
        x = np.ascontiguousarray(b[self.perm], dtype=float)
        self.forward(x)
        self.backward(x)
        return x[self.position]

    def inverse_block(self, dofs: np.ndarray) -> np.ndarray:
        """(A⁻¹)[dofs][:, dofs], C-ordered.

        The unit right-hand sides are sorted by band position and solved in groups, the forward pass of
        each group starting at its first nonzero row (about half the forward work is on zeros otherwise);
        the rows at `dofs` are then gathered in cache-sized column blocks (one big gather of a
        Fortran-ordered array costs as much as the solves).
        """
        where = self.position[dofs]
        order = np.argsort(where, kind="stable")
        k = dofs.size
        G = np.zeros((self.n, k), order="F")  # column c: the unit vector of dofs[order[c]]
        G[where[order], np.arange(k)] = 1.0
        for group in np.array_split(np.arange(k), min(32, k)):
            start, stop = int(where[order[group[0]]]), group[-1] + 1
            solved, info = lapack.dtbtrs(self.lower[:, start:], G[start:, group[0] : stop], uplo="L", overwrite_b=1)
            _check(info)
            G[start:, group[0] : stop] = solved  # a no-op when LAPACK worked in place
        G, info = lapack.dtbtrs(self.factor, G, overwrite_b=1)
        _check(info)
        block = np.empty((k, k))
        for c in range(0, k, 64):
            block[order[c : c + 64]] = G[where, c : c + 64].T  # symmetric: column c is row order[c]
        return block


def _check(info: int) -> None:
    if info != 0:
        raise np.linalg.LinAlgError(f"banded solve failed (LAPACK dtbtrs info = {info})")


def _breadth_first(A: sp.csr_matrix, sources: np.ndarray) -> np.ndarray:
    """Breadth-first order of all DOFs from all `sources` at once (a virtual node joined to them), then of
    each further connected component."""
    n = A.shape[0]
    link = sp.csr_matrix((np.ones(sources.size), (np.full(sources.size, n), sources)), shape=(n + 1, n + 1))
    graph = sp.bmat([[A, None], [None, sp.csr_matrix((1, 1))]], format="csr") + link
    first = breadth_first_order(graph, n, directed=False, return_predecessors=False)[1:]
    parts, seen = [first], np.zeros(n, bool)
    seen[first] = True
    while not seen.all():
        part = breadth_first_order(A, int(np.argmin(seen)), directed=False, return_predecessors=False)
        seen[part] = True
        parts.append(part)
    return np.concatenate(parts)
