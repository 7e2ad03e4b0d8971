"""The contacts' flexibility: renewal of the rows of contacts that moved, and the contraction to the contact system S."""

from __future__ import annotations

from numba import njit

from .flags import FAST_MATH


@njit(cache=True, nogil=True, error_model="numpy")
def _renew(flex, row_offset, local, dofs, moved, lo, hi, R):
    """R[i, a, b, j] = A_s⁻¹[DOF a of contact i, DOF b of contact j] for the contacts i that moved onto other DOFs,
    on the half the contraction reads (j ≥ i): their row from the diagonal block on and, by symmetry, their column
    in the rows above, so that every pair i ≤ j of lo:hi holds current values (contacts outside lo:hi have zero
    coefficients; one that enters has moved). The other half is not kept."""
    w = dofs.shape[1]
    for i in range(lo, hi):
        if moved[i]:
            for a in range(w):
                base = row_offset[dofs[i, a]]
                for b in range(w):
                    row = R[i, a, b]
                    for j in range(i, hi):  # the row, from the diagonal block on
                        row[j] = flex[base + local[dofs[j, b]]]
                    for j in range(lo, i):  # the column above it
                        R[j, b, a, i] = flex[base + local[dofs[j, b]]]


@njit(cache=True, nogil=True, fastmath=FAST_MATH, error_model="numpy")
def _contract(R, c, S0, S, lo, hi, cT):
    """The upper triangle (j ≥ i) of S = S0 + the structural flexibility of the contacts lo ≤ i, j < hi: S[i, j] =
    S0[i, j] + Σ_ab c[i, a] A⁻¹[i a, j b] c[j, b] (S0 outside the block). The lower triangle is not written: the
    Cholesky reads the upper one, and `_mirror` completes S for the state iteration.

    The loops run along the contiguous rows R[i, a, b, i:hi] over j and store into the row S[i, i:hi], with
    nothing to reduce, on views indexed from 0 (with range(i, hi) numba's negative-index checks keep LLVM from
    vectorizing, measured 3× slower). The pass reads about half of R (410 kB for the default model): for the usual
    width of 4 (two Hermite nodes × displacement and rotation) all sixteen rows of a contact are read in one sweep
    over j (measured 1.1× faster than a sweep per b, which was 3.7× faster than w × w dot products per pair).
    Writing S's rows in that sweep, instead of mirroring every pair into both triangles afterwards with strided
    column stores, measured 1.5× faster. `cT` (w, m) is scratch."""
    w = c.shape[1]
    m = c.shape[0]
    for i in range(m):  # S0 outside the block lo:hi × lo:hi
        target, source = S[i], S0[i]
        for j in range(max(i, hi) if lo <= i < hi else i, m):
            target[j] = source[j]
    for j in range(lo, hi):  # c read transposed, cT[b, j]
        for b in range(w):
            cT[b, j] = c[j, b]
    for i in range(lo, hi):
        n = hi - i
        out, base = S[i, i:hi], S0[i, i:hi]
        if w == 4:
            c0, c1, c2, c3 = c[i, 0], c[i, 1], c[i, 2], c[i, 3]
            Ri = R[i]
            r00, r10, r20, r30 = Ri[0, 0, i:hi], Ri[1, 0, i:hi], Ri[2, 0, i:hi], Ri[3, 0, i:hi]
            r01, r11, r21, r31 = Ri[0, 1, i:hi], Ri[1, 1, i:hi], Ri[2, 1, i:hi], Ri[3, 1, i:hi]
            r02, r12, r22, r32 = Ri[0, 2, i:hi], Ri[1, 2, i:hi], Ri[2, 2, i:hi], Ri[3, 2, i:hi]
            r03, r13, r23, r33 = Ri[0, 3, i:hi], Ri[1, 3, i:hi], Ri[2, 3, i:hi], Ri[3, 3, i:hi]
            w0, w1, w2, w3 = cT[0, i:hi], cT[1, i:hi], cT[2, i:hi], cT[3, i:hi]
            for j in range(n):
                out[j] = base[j] + ((c0 * r00[j] + c1 * r10[j] + c2 * r20[j] + c3 * r30[j]) * w0[j]
                                    + (c0 * r01[j] + c1 * r11[j] + c2 * r21[j] + c3 * r31[j]) * w1[j]
                                    + (c0 * r02[j] + c1 * r12[j] + c2 * r22[j] + c3 * r32[j]) * w2[j]
                                    + (c0 * r03[j] + c1 * r13[j] + c2 * r23[j] + c3 * r33[j]) * w3[j])
        else:
            for j in range(n):
                out[j] = base[j]
            for a in range(w):
                f = c[i, a]
                if f != 0.0:
                    for b in range(w):
                        row = R[i, a, b, i:hi]
                        weight = cT[b, i:hi]
                        for j in range(n):
                            out[j] += f * row[j] * weight[j]


@njit(cache=True, nogil=True, error_model="numpy")
def _mirror(S):
    """S[i, j] = S[j, i] for j < i: the full symmetric matrix from its upper triangle (`_contract`)."""
    for i in range(S.shape[0]):
        for j in range(i):
            S[i, j] = S[j, i]


