"""The fast path's data layouts, planned in numpy before a run: the band factor's segments and stored widths, the
history product's padded rows, aligned buffers. The compiled kernel (the other modules of this package) reads them.

The tuning constants here are timings of one machine (named with each); a wrong value on other hardware costs speed,
never correctness: every layout is tested against dense solves and the sparse product.
"""

from __future__ import annotations

import numpy as np

# The kernel's band passes keep the last _NEAR results of a pass in registers (band.py: t1..t4 and the
# data[n + 3] offsets are written for 4; this is not a free parameter): a stored row is at least this wide.
_NEAR = 4
# Segment boundaries fall on multiples of this many rows; a new segment costs about as much as this many row
# elements (the loop set-up), which keeps the segments few (5 for the default model, 26 for 0.6 m sleepers).
_SEGMENT_GRID = 8
_SEGMENT_COST = 64
# In the kernel the uniform full backward pass (backward_band) costs less per row than the segmented one (the
# default model's: 8.5 against 12.3 kcycles, the ballasted track's 13.4 against 20.9), so the segments pay only
# where they save more than this factor of the work (0.6 m sleepers: 2.8, 35.6 against 23.0 kcycles; measured in
# the kernel with cycle counters, 2026-12-16). Only that pass chooses: a choice at all four passes gained ~3 % more
# per step but cost 5.7 s more cold compile (26.1 against 20.4 s), both variants being inlined at every call.
UNIFORM_BAND_UP_TO = 2.0

# ns per row of the forward pass alone by the length of its vector part (width − _NEAR = 0, 1, …, 40), measured on
# a Zen 2 VM (2026-12-17). Lengths that are multiples of 4, and most of all of 16, run without the scalar or the
# short-vector remainder of LLVM's vectorized dot product (16 elements a main-loop iteration).
_PASS_ROW_NS = (4.93, 5.31, 5.31, 5.33, 5.33, 5.41, 5.76, 6.47, 5.55, 5.91, 6.59, 7.1, 5.84, 6.71, 7.18, 7.77, 6.39,
                7.42, 7.8, 8.36, 8.64, 9.89, 10.59, 11.06, 9.72, 10.66, 11.23, 11.82, 10.66, 11.44, 12.04, 12.58, 8.72,
                9.7, 10.3, 10.91, 11.14, 12.27, 12.69, 13.08, 11.52)


def band_upper_rows(lower: np.ndarray) -> np.ndarray:
    """backward_band's uniform layout of a band Cholesky factor in LAPACK lower storage (lower[d, i] = L[i + d, i],
    d = 0..kd): upper_right[i, d − 1] = U[i, i + d] / U[i, i] with U = Lᵀ."""
    kd = lower.shape[0] - 1
    n = lower.shape[1]
    inv_diag = 1.0 / lower[0]
    upper_right = np.zeros((n, kd))
    for d in range(1, min(kd, n - 1) + 1):  # a band wider than the matrix has no entries past its last row
        upper_right[: n - d, d - 1] = lower[d, : n - d] * inv_diag[: n - d]
    return upper_right


BandLayout = tuple[np.ndarray, np.ndarray]  # (segment table, data) of one triangle, as forward/backward read it


def band_segments(lower: np.ndarray) -> tuple[BandLayout, BandLayout, np.ndarray]:
    """The passes' layouts of a band Cholesky factor in LAPACK lower storage (lower[d, i] = L[i + d, i]): the rows
    of L left of the diagonal for `forward`, the rows of U = Lᵀ right of it for `backward`, each divided by its
    diagonal and cut into segments of equal width, and 1 / diagonal."""
    kd = lower.shape[0] - 1
    n = lower.shape[1]
    inv_diag = 1.0 / lower[0]
    left, right = _row_reach(lower)
    layouts = []
    for width, is_left in ((left, True), (right, False)):
        table, row_width, row_base = _segment_table(*_segments(width, round_width=pass_width), n)
        data = np.zeros(table[-1, 2])
        for d in range(1, min(kd, n - 1) + 1):
            i = np.flatnonzero(lower[d, : n - d] != 0.0)  # L[i + d, i]
            if is_left:
                j = i + d  # element kd_j − d of row j
                data[row_base[j] + row_width[j] - d] = lower[d, i] * inv_diag[j]
            else:
                data[row_base[i] + d - 1] = lower[d, i] * inv_diag[i]
        layouts.append((table, data))
    return layouts[0], layouts[1], inv_diag


def _row_reach(lower: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """How far each row of L reaches left of the diagonal and each row of U = Lᵀ right of it: row j of L reaches d
    where L[j, j − d] ≠ 0, column i of L (row i of U) d below where L[i + d, i] ≠ 0. Outside this envelope the factor
    is exactly zero (no fill-in before a row's first non-zero)."""
    kd, n = lower.shape[0] - 1, lower.shape[1]
    left, right = np.zeros(n, np.int64), np.zeros(n, np.int64)
    for d in range(1, min(kd, n - 1) + 1):
        hit = lower[d, : n - d] != 0.0
        left[d:][hit] = d
        right[: n - d][hit] = d
    return left, right


def backward_runs_uniform(lower: np.ndarray) -> bool:
    """Whether the full backward pass takes the uniform layout (band_upper_rows): unless that does more than
    UNIFORM_BAND_UP_TO times the work of segments at their rows' own widths, the measure the factor was calibrated
    on (before pass_width's padding, which would move the choice: two elements per sleeper bay 2.1 → 1.9)."""
    kd, n = lower.shape[0] - 1, lower.shape[1]
    firsts, widths = _segments(_row_reach(lower)[1])
    segmented = int(np.sum(np.diff(np.r_[firsts, n]) * widths))
    return n * kd <= UNIFORM_BAND_UP_TO * segmented


def pass_cost(width: np.ndarray) -> np.ndarray:
    """The measured cost (_PASS_ROW_NS, ns) of a band-pass row stored `width` (≥ _NEAR) columns wide; past the
    table periodic in 16 columns, plus a main-loop iteration per 16 columns."""
    table = np.asarray(_PASS_ROW_NS)
    last = table.size - 1
    far = np.asarray(width, np.int64) - _NEAR
    extra = np.maximum(0, far - last + 15) // 16
    return table[far - 16 * extra] + extra * (table[32] - table[16])


def pass_width(width: np.ndarray) -> np.ndarray:
    """The width a band pass stores for rows that reach `width` (≥ _NEAR) columns: the cheapest by pass_cost
    within 15 more columns (zeros in the added ones), the narrowest of equal costs. The 0.6 m sleepers' bridge rows
    reach 35 columns (12.6 ns a row), stored as 36 (8.7 ns); the plain track's 9 stay 9."""
    candidates = np.asarray(width, np.int64)[..., None] + np.arange(16)
    best = np.argmin(pass_cost(candidates), axis=-1)  # the first of equal costs: the narrowest
    return np.take_along_axis(candidates, best[..., None], axis=-1)[..., 0]


def _segments(width: np.ndarray, narrowest: int = _NEAR, cost_per_segment: int = _SEGMENT_COST,
              round_width=None) -> tuple[np.ndarray, np.ndarray]:
    """First rows and widths (≥ narrowest, rounded up by `round_width` if given) of the segments that minimise
    Σ rows × width + cost_per_segment, boundaries on multiples of _SEGMENT_GRID (dynamic programming over the
    boundaries)."""
    n = width.size
    if n == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    points = np.r_[np.arange(0, n, _SEGMENT_GRID), n]
    block = np.maximum(narrowest, np.maximum.reduceat(width, points[:-1]))
    if round_width is not None:
        block = round_width(block)  # monotonic: the widest of rounded blocks is the rounded widest
    cost = np.full(points.size, np.inf)
    cost[0] = 0.0
    previous = np.zeros(points.size, np.int64)
    for b in range(1, points.size):
        widest = np.maximum.accumulate(block[:b][::-1])[::-1]  # widest row of points[a]:points[b], for each a < b
        total = cost[:b] + (points[b] - points[:b]) * widest + cost_per_segment
        previous[b] = np.argmin(total)
        cost[b] = total[previous[b]]
    cuts = [points.size - 1]
    while cuts[-1] > 0:
        cuts.append(int(previous[cuts[-1]]))
    cuts.reverse()
    widths = [int(block[a:b].max()) for a, b in zip(cuts[:-1], cuts[1:], strict=True)]
    return points[cuts[:-1]].astype(np.int64), np.array(widths, np.int64)


def _segment_table(firsts: np.ndarray, widths: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The table (first row, width, data offset; a last row (n, 0, size)) of segments of n rows, and each row's width
    and the data index of its first element (rows stored row-major within their segment)."""
    counts = np.diff(np.r_[firsts, n])
    offsets = np.r_[0, np.cumsum(counts * widths)]
    table = np.ascontiguousarray(np.stack([np.r_[firsts, n], np.r_[widths, 0], offsets], axis=1), np.int64)
    row_width = np.repeat(widths, counts)
    row_base = np.repeat(offsets[:-1] - firsts * widths, counts) + np.arange(n) * row_width
    return table, row_width, row_base


def history_segments(indptr: np.ndarray, indices: np.ndarray, values: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The history product's CSR matrix (values (nnz, 3): the weights of u, v, a) as segments of consecutive rows
    padded to a common number of entries (`history_product`): (table, columns, packed weights). Entry k's weights
    are packed[4k : 4k + 3] with a zero fourth, to meet the state packed as (u, v, a, 0) per DOF (`pack_state`).
    Padding entries point at the row's own column with weight zero. Rows of one segment share their trip count,
    so the row loop's exit is predicted (measured 1.3-1.5× faster than the plain CSR loop, whose rows hold 2 to 43
    entries)."""
    n = indptr.size - 1
    count = np.diff(indptr)
    table, row_width, row_base = _segment_table(*_segments(count, narrowest=1, cost_per_segment=16), n)
    columns = np.repeat(np.arange(n, dtype=np.uint32), row_width)  # padding: the row's own column, weight 0
    packed = aligned_zeros(4 * int(table[-1, 2])).reshape(-1, 4)
    row_of = np.repeat(np.arange(n), count)
    slot = row_base[row_of] + np.arange(indices.size) - indptr[row_of]
    columns[slot] = indices
    packed[slot, :3] = values
    return table, columns, packed.ravel()


def aligned_zeros(size: int) -> np.ndarray:
    """Zeros on a 64-byte boundary: the history product's 32-byte loads then never straddle a cache line."""
    buffer = np.zeros(size + 8)
    first = (-buffer.ctypes.data % 64) // 8
    return buffer[first : first + size]
