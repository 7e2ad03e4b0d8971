"""Forward and backward passes of the structure's band Cholesky factor (layouts: kernel.layout)."""

from __future__ import annotations

import numpy as np
from numba import njit

from .flags import _U1, _U2, _U3, _U4, FAST_MATH
from .layout import _NEAR

# The band passes are bound by the latency of one row's result feeding the next row. The rows are pre-scaled by
# 1/diag, so that a row's result is b_j/d_j minus a dot product, and the last `_NEAR` results stay in registers:
# the vector part of the dot product reads only values stored `_NEAR` rows earlier and can run ahead, leaving a
# short chain from row to row (measured 1.9-2.8× faster than a plain row dot product). The dot products run over
# contiguous stretches of flat arrays at unsigned offsets (see _U1): with `b[j - d]` numba adds a wraparound check
# per element, which keeps LLVM from vectorizing (measured 3× slower).
#
# The factor's rows are stored in segments of consecutive rows, each with the width its widest row needs, rounded
# up by pass_width (band_segments): the band order runs along the track, and the rows of the bridge, where rails
# and deck couple, are two to four times wider than those of the plain track (0.6 m sleepers: 35 against 9). A
# segment's width is constant over its rows, so that the inner loops keep a trip count the branch predictor knows.
# Each segment runs in a function of its own: with the row loops inline in the loop over segments the passes
# measured 10-20 % slower per row.


@njit(cache=True, nogil=True, fastmath={"contract"}, error_model="numpy")
def _chain_end(partial, weight, previous):
    """partial − weight·previous as one fused multiply-add, the only link from one row's result to the next's.
    Compiled without reassociation (and not inlined by numba, which would give it the caller's flags): with it
    LLVM folded the product into the partial sum, two dependent FMAs between rows (measured 1.1× slower)."""
    return partial - weight * previous


@njit(cache=True, nogil=True, fastmath=FAST_MATH, error_model="numpy")
def forward(table, data, inv_diag, b, start):
    """b[start:] ← L⁻¹ b[start:]; b before `start` is treated as zero (not read).

    Segment s (band_segments) holds rows table[s, 0] to table[s + 1, 0] of width kd = table[s, 1] from
    data[table[s, 2]:], row-major: element k of row j is L[j, j − kd + k] / L[j, j]; inv_diag[j] = 1 / L[j, j]."""
    t1 = t2 = t3 = t4 = 0.0  # the results of the last four rows (zero before `start`)
    for s in range(table.shape[0] - 1):
        r0, kd, offset = table[s, 0], table[s, 1], table[s, 2]
        r1 = table[s + 1, 0]
        if r1 <= start:
            continue
        t1, t2, t3, t4 = _forward_segment(data, offset, kd, r0, r1, inv_diag, b, start, t1, t2, t3, t4)


@njit(cache=True, nogil=True, fastmath=FAST_MATH, error_model="numpy")
def _forward_segment(data, offset, kd, r0, r1, inv_diag, b, start, t1, t2, t3, t4):
    """Rows max(r0, start) ≤ j < r1 of `forward`, of width kd ≥ _NEAR from data[offset:]; entries of b before
    `start` are zero (not read). Returns the last four results."""
    far = kd - _NEAR
    j0 = max(r0, start)
    head = min(r1, max(j0, start + kd))
    for j in range(j0, head):  # rows whose band reaches before `start` (signed: few rows)
        o = offset + (j - r0) * kd
        lo = j - kd
        x = 0.0
        for k in range(start - lo, far):
            x += data[o + k] * b[lo + k]
        n = o + far
        x = _chain_end(b[j] * inv_diag[j] - x - data[n] * t4 - data[n + 1] * t3 - data[n + 2] * t2, data[n + 3], t1)
        b[j] = x
        t1, t2, t3, t4 = x, t1, t2, t3
    if head >= r1:
        return t1, t2, t3, t4
    width, span = np.uint64(kd), np.uint64(far)
    o = np.uint64(offset + (head - r0) * kd)  # row j's elements data[o : o + kd] read b[j − kd : j]
    for jj in range(head, r1):
        j = np.uint64(jj)
        lo = j - width
        x = 0.0
        for k in range(span):
            x += data[o + k] * b[lo + k]
        n = o + span
        x = _chain_end(b[j] * inv_diag[j] - x - data[n] * t4 - data[n + _U1] * t3 - data[n + _U2] * t2,
                       data[n + _U3], t1)
        b[j] = x
        t1, t2, t3, t4 = x, t1, t2, t3
        o += width
    return t1, t2, t3, t4


@njit(cache=True, nogil=True, fastmath=FAST_MATH, error_model="numpy")
def backward(table, data, inv_diag, y, start):
    """y[start:] ← (U⁻¹ y)[start:] in place (U = Lᵀ; y before `start` not read).

    Segments as in `forward`; element k of row i is U[i, i + 1 + k] / U[i, i] (the column of L below the diagonal)."""
    t1 = t2 = t3 = t4 = 0.0  # the results of the last four rows (zero past the end)
    for s in range(table.shape[0] - 2, -1, -1):
        r0, kd, offset = table[s, 0], table[s, 1], table[s, 2]
        r1 = table[s + 1, 0]
        if r1 <= start:
            break
        t1, t2, t3, t4 = _backward_rows(data, offset, kd, r0, r1, inv_diag, y, start, t1, t2, t3, t4)


@njit(cache=True, nogil=True, fastmath=FAST_MATH, error_model="numpy")
def _backward_rows(data, offset, kd, r0, r1, inv_diag, y, start, t1, t2, t3, t4):
    """Rows r1 − 1 down to max(r0, start) of a backward pass, of width kd ≥ _NEAR from data[offset:] (row i's
    elements data[o : o + kd] multiply y[i + 1 : i + 1 + kd]). Returns the last four results."""
    n = y.size
    i0 = max(r0, start)
    tail = max(i0, min(r1, n - kd))
    for i in range(r1 - 1, tail - 1, -1):  # rows whose band reaches past the end (signed: few rows)
        o = offset + (i - r0) * kd
        x = 0.0
        for k in range(_NEAR, min(kd, n - 1 - i)):
            x += data[o + k] * y[i + 1 + k]
        x = _chain_end(y[i] * inv_diag[i] - x - data[o + 3] * t4 - data[o + 2] * t3 - data[o + 1] * t2, data[o], t1)
        y[i] = x
        t1, t2, t3, t4 = x, t1, t2, t3
    if tail <= i0:
        return t1, t2, t3, t4
    width, span = np.uint64(kd), np.uint64(kd - _NEAR)
    o = np.uint64(offset + (tail - r0) * kd)  # one row past; stepped back before each row (never below `offset`)
    for ii in range(tail - 1, i0 - 1, -1):
        i = np.uint64(ii)
        o -= width
        far, seg = o + _U4, i + _U1 + _U4
        x = 0.0
        for k in range(span):
            x += data[far + k] * y[seg + k]
        x = _chain_end(y[i] * inv_diag[i] - x - data[o + _U3] * t4 - data[o + _U2] * t3 - data[o + _U1] * t2,
                       data[o], t1)
        y[i] = x
        t1, t2, t3, t4 = x, t1, t2, t3
    return t1, t2, t3, t4


@njit(cache=True, nogil=True, fastmath=FAST_MATH, error_model="numpy")
def backward_band(upper_right, inv_diag, y, start):
    """y[start:] ← (U⁻¹ y)[start:] in place on the uniform layout (U = Lᵀ; y before `start` not read).
    upper_right[i, k] = U[i, i + 1 + k] / U[i, i] (k = 0..kd−1): the row's band right of the diagonal, divided by
    the diagonal (see UNIFORM_BAND_UP_TO).

    The rows of a band narrower than the register chain take a plain loop; the others run as one segment of
    `backward`, called from here and not from a loop over segments (which measured 1.7× slower in the kernel)."""
    n, kd = upper_right.shape
    if kd >= _NEAR:
        zero = np.int64(0)  # not a literal 0, which would compile _backward_rows once more (see run_chunk's `top`)
        _backward_rows(upper_right.ravel(), zero, kd, zero, n, inv_diag, y, start, 0.0, 0.0, 0.0, 0.0)
        return
    for i in range(n - 1, start - 1, -1):
        s = y[i] * inv_diag[i]
        row = upper_right[i]
        for k in range(min(kd, n - 1 - i)):
            s -= row[k] * y[i + 1 + k]
        y[i] = s


@njit(cache=True, nogil=True, fastmath=FAST_MATH, error_model="numpy")
def _backward_pass(upper_right, table, data, inv_diag, y, start):
    """backward_band on the uniform layout when it is given (upper_right with rows), else backward on segments."""
    if upper_right.shape[0] > 0:
        backward_band(upper_right, inv_diag, y, start)
    else:
        backward(table, data, inv_diag, y, start)

