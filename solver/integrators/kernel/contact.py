"""The contact solve: dense Cholesky of the contacts' system and the state iteration of solver.contact_law."""

from __future__ import annotations

import numpy as np
from numba import njit

from ... import contact_law
from .codes import GRAZING, ITERATIONS_MAX, LIMIT_HITS
from .flags import _U1, _U2, _U3, FAST_MATH


@njit(cache=True, nogil=True, fastmath=FAST_MATH, error_model="numpy")
def _cholesky_solve(S, g, out):
    """out = S⁻¹ g for SPD S (not modified; only its upper triangle j ≥ i is read); returns False if S is not
    positive definite.

    Row-oriented (Cholesky–Crout): L[i, j] is a dot product along the contiguous rows i and j. The diagonal is
    kept apart, so that L[j, j:] = 0 and every dot product can run to a multiple of 8 columns (no scalar
    remainder loop). Two columns j, j + 1 at a time against four rows i: eight sums share the loads of six rows
    (measured 1.2× faster than one column against four rows, which was 1.3× faster than one row at a time). The
    solve with Lᵀ runs along the rows of L (column-oriented substitution), not down its columns. L is flat with
    unsigned offsets (no wraparound checks or per-row slices: measured 1.08× faster alone)."""
    n = g.size
    if n == 0:
        return True
    stride = np.uint64(((n + 7) // 8) * 8)
    L = np.zeros(n * ((n + 7) // 8) * 8)  # L[i, k] = L[i·stride + k] for k < i; zero elsewhere
    diag = np.empty(n)
    for j in range(0, n, 2):
        pair = j + 1 < n
        width = np.uint64(((j + 7) // 8) * 8)  # the columns < j of rows ≥ j are done; the others are still zero
        uj = np.uint64(j)
        lj = uj * stride
        lk = (uj + _U1) * stride if pair else lj
        s00, s10, s11 = S[j, j], 0.0, 0.0
        if pair:
            s10, s11 = S[j, j + 1], S[j + 1, j + 1]
        for k in range(width):
            x, y = L[lj + k], L[lk + k]
            s00 -= x * x
            s10 -= y * x
            s11 -= y * y
        if not s00 > 0.0:
            return False
        diag[j] = np.sqrt(s00)
        inv0, l10, inv1 = 1.0 / diag[j], 0.0, 0.0
        if pair:
            l10 = s10 * inv0
            s11 -= l10 * l10
            if not s11 > 0.0:
                return False
            diag[j + 1] = np.sqrt(s11)
            inv1 = 1.0 / diag[j + 1]
            L[lk + uj] = l10
        i = j + 2  # (no rows below the last column: then j + 1 = n − 1 or j = n − 1)
        while i + 4 <= n:
            r0 = np.uint64(i) * stride
            r1, r2, r3 = r0 + stride, r0 + _U2 * stride, r0 + _U3 * stride
            p0, p1, p2, p3 = S[j, i], S[j, i + 1], S[j, i + 2], S[j, i + 3]
            q0, q1, q2, q3 = S[j + 1, i], S[j + 1, i + 1], S[j + 1, i + 2], S[j + 1, i + 3]
            for k in range(width):
                x, y = L[lj + k], L[lk + k]
                a0, a1, a2, a3 = L[r0 + k], L[r1 + k], L[r2 + k], L[r3 + k]
                p0 -= a0 * x
                p1 -= a1 * x
                p2 -= a2 * x
                p3 -= a3 * x
                q0 -= a0 * y
                q1 -= a1 * y
                q2 -= a2 * y
                q3 -= a3 * y
            p0, p1, p2, p3 = p0 * inv0, p1 * inv0, p2 * inv0, p3 * inv0
            L[r0 + uj], L[r1 + uj], L[r2 + uj], L[r3 + uj] = p0, p1, p2, p3
            uj1 = uj + _U1
            L[r0 + uj1] = (q0 - p0 * l10) * inv1
            L[r1 + uj1] = (q1 - p1 * l10) * inv1
            L[r2 + uj1] = (q2 - p2 * l10) * inv1
            L[r3 + uj1] = (q3 - p3 * l10) * inv1
            i += 4
        while i < n:
            r0 = np.uint64(i) * stride
            p0, q0 = S[j, i], S[j + 1, i]
            for k in range(width):
                a0 = L[r0 + k]
                p0 -= a0 * L[lj + k]
                q0 -= a0 * L[lk + k]
            p0 *= inv0
            L[r0 + uj] = p0
            L[r0 + uj + _U1] = (q0 - p0 * l10) * inv1
            i += 1
    _cholesky_substitute(L, diag, stride, g, out)
    return True


@njit(cache=True, nogil=True, fastmath=FAST_MATH, error_model="numpy", inline="always")
def _cholesky_substitute(L, diag, stride, g, out):
    """out = (L Lᵀ)⁻¹ g with _cholesky_solve's flat factor: forward along the rows of L, then the solve with Lᵀ
    along the rows of L too (column-oriented substitution)."""
    n = g.size
    for i in range(n):
        ri = np.uint64(i) * stride
        s = g[i]
        for k in range(np.uint64(i)):
            s -= L[ri + k] * out[k]
        out[i] = s / diag[i]
    for i in range(n - 1, -1, -1):
        x = out[i] / diag[i]
        out[i] = x
        ri = np.uint64(i) * stride
        for k in range(np.uint64(i)):
            out[k] -= x * L[ri + k]


@njit(cache=True, nogil=True, error_model="numpy")
def _copy(source, target):
    """target[:] = source for 1-D arrays of one size. An explicit loop: numba's array-to-array assignment compiles
    its broadcasting checks with their string-formatted error messages, 4 s of the kernel's cold compile."""
    for i in range(source.size):
        target[i] = source[i]


@njit(cache=True, nogil=True, fastmath=FAST_MATH, error_model="numpy")
def solve_state(S, g0, compliance, active, lam, gap):
    """λ and the gaps for a given contact state: S_aa λ_a = g0_a, λ = 0 elsewhere, gap = g0 − (S − D⁻¹) λ.
    Returns False when the system is not positive definite."""
    m = g0.size
    count = 0
    for i in range(m):
        if active[i]:
            count += 1
    lam[:] = 0.0
    if count == m:
        if not _cholesky_solve(S, g0, lam):
            return False
        for i in range(m):
            gap[i] = compliance[i] * lam[i]  # with every contact closed the gaps are D⁻¹ λ
        return True
    if count > 0:
        index = np.empty(count, np.int64)
        c = 0
        for i in range(m):
            if active[i]:
                index[c] = i
                c += 1
        sub = np.empty((count, count))
        rhs = np.empty(count)
        for a in range(count):
            rhs[a] = g0[index[a]]
            for b in range(count):
                sub[a, b] = S[index[a], index[b]]
        part = np.empty(count)
        if not _cholesky_solve(sub, rhs, part):
            return False
        for a in range(count):
            lam[index[a]] = part[a]
    for i in range(m):
        s = g0[i] + compliance[i] * lam[i]
        for j in range(m):
            s -= S[i, j] * lam[j]
        gap[i] = s
    return True


@njit(cache=True, nogil=True, fastmath=FAST_MATH, error_model="numpy")
def settle(S, g0, compliance, active, may_lift, bonded, is_vertical, vertical_of, max_iterations, lam, counters):
    """Iterate the contact state to a fixed point (Eq. 4), `active` updated in place; λ in `lam`: the loop of
    contact_law (its `step` decides, solve_state solves). Returns False if a solve failed."""
    m = g0.size
    gap = np.empty(m)
    new = np.empty(m, np.bool_)
    wheel = np.empty(m, np.bool_)
    seen = np.empty((max_iterations, m), np.bool_)
    n_seen = 0
    iteration = 0
    settled = False
    while iteration < max_iterations:
        iteration += 1
        if not solve_state(S, g0, compliance, active, lam, gap):
            return False
        code, n_seen = contact_law.step(gap, active, may_lift, bonded, is_vertical, vertical_of, seen, n_seen, new,
                                        wheel)
        if code == contact_law.SETTLED:
            settled = True
            break
        if code == contact_law.CYCLE:
            if not solve_state(S, g0, compliance, active, lam, gap):
                return False
            if contact_law.release_tension(wheel, gap, active) and not solve_state(S, g0, compliance, active, lam,
                                                                                     gap):
                return False
            counters[GRAZING] += 1
            settled = True
            break
    if not settled:
        counters[LIMIT_HITS] += 1
    if iteration > counters[ITERATIONS_MAX]:
        counters[ITERATIONS_MAX] = iteration
    return True


