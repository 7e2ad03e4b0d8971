"""Banded Cholesky of a sparse SPD matrix (reverse Cuthill-McKee ordering, LAPACK pbtrf/pbtrs).

The structure's effective Newmark matrix is symmetric positive definite and, once its DOFs are
reordered, narrow-banded: a banded solve costs a fraction of a general sparse LU solve.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.linalg import lapack
from scipy.sparse.csgraph import reverse_cuthill_mckee


class BandedCholesky:
    """Factorize once, solve many times: x = A⁻¹ b for b of shape (n,) or (n, k)."""

    def __init__(self, A: sp.spmatrix):
        A = sp.csr_matrix(A)
        self.n = A.shape[0]
        self.perm = reverse_cuthill_mckee(A, symmetric_mode=True)
        self.inverse = np.empty_like(self.perm)
        self.inverse[self.perm] = np.arange(self.n)
        P = A[self.perm][:, self.perm].tocoo()
        upper = P.row <= P.col
        rows, cols, vals = P.row[upper], P.col[upper], P.data[upper]
        self.bandwidth = int(np.max(cols - rows)) if rows.size else 0
        bands = np.zeros((self.bandwidth + 1, self.n))
        np.add.at(bands, (self.bandwidth + rows - cols, cols), vals)
        self.factor, info = lapack.dpbtrf(bands, lower=0)
        if info != 0:
            raise np.linalg.LinAlgError(f"matrix is not positive definite (LAPACK dpbtrf info = {info})")

    def inverse_block(self, dofs: np.ndarray) -> np.ndarray:
        """(A⁻¹)[dofs][:, dofs], solving for the unit vectors directly in the band ordering (no big gathers)."""
        where = self.inverse[dofs]
        unit = np.zeros((self.n, dofs.size), order="F")
        unit[where, np.arange(dofs.size)] = 1.0
        x, info = lapack.dpbtrs(self.factor, unit, lower=0, overwrite_b=1)
        if info != 0:
            raise np.linalg.LinAlgError(f"banded solve failed (LAPACK dpbtrs info = {info})")
        return np.ascontiguousarray(x[where])

    def solve(self, b: np.ndarray) -> np.ndarray:
        x, info = lapack.dpbtrs(self.factor, b[self.perm], lower=0)
        if info != 0:
            raise np.linalg.LinAlgError(f"banded solve failed (LAPACK dpbtrs info = {info})")
        return x[self.inverse]
