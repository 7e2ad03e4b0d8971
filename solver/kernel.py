"""The fast path's compiled per-step work (numba): one call advances a chunk of time steps.

The kernel holds no model logic: it takes the arrays the fast integrator built (band factor, flexibility,
history matrix, vehicle blocks, contact tables) and the per-step inputs of the moving load (DOFs and
coefficients under every wheel, irregularity, moving forces), and does what `FastIntegrator` describes:
triangular passes, flexibility renewal and contraction, the contact solve with the no-tension state
iteration (the rules of `contact_law`, called from here as from the reference path and the static start), the
Newmark update and the recording of the probes. `NUMBA_DISABLE_JIT=1` runs the same code as Python.

Error codes returned in `counters[STATUS]`: 0 ok, 1 contact system not positive definite, 2 non-finite state.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from llvmlite import ir
from numba import config, njit, types
from numba.core import cgutils
from numba.extending import intrinsic

from . import contact_law
from .band_layout import _NEAR

# Slots of the int64 counters array shared with the integrator.
ITERATIONS_MAX, LIMIT_HITS, GRAZING, LIFT_OFFS, STATUS, FAILED_STEP = range(6)
COUNTERS = 6
OK, NOT_POSITIVE_DEFINITE, NOT_FINITE = 0, 1, 2
# Reassociation lets LLVM vectorize the dot products (band passes, Cholesky, contraction); the flags that assume
# no NaN or infinity stay off, so that the kernel's non-finite check still works.
FAST_MATH = {"reassoc", "contract", "nsz", "arcp"}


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


# Index arithmetic in the row loops is unsigned (uint64 constants below; numba would type int64 + uint64 as a float):
# signed indices into flat arrays get a wraparound check each, and slicing a row or a stretch of the vector per row
# compiled to clamping code and a dispatch on the dot product's length: about 75 instructions a row, which bound
# the passes more than the chain between rows did (in-loop unsigned indexing measured 1.2-1.4× faster alone).
_U1, _U2, _U3, _U4 = np.uint64(1), np.uint64(2), np.uint64(3), np.uint64(4)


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


@intrinsic
def _packed_dot_compiled(typingctx, weights, state, columns, first, count):
    """Σ_{p < count} Σ_l weights[4k + l] · state[4 columns[k] + l], k = first + p, as one 4-wide load of each and
    a fused multiply-add per entry (two accumulators, alternate entries). LLVM does not find this on its own: it
    vectorizes over the entries instead, and gathers u, v and a one element at a time (seven loads an entry
    against three here; the product measured 1.65× faster alone on the default model, 1.75× on 0.6 m sleepers)."""
    flat = types.Array(types.float64, 1, "C")
    if not (weights == flat and state == flat and isinstance(columns, types.Array) and columns.ndim == 1
            and columns.layout == "C" and columns.dtype == types.uint32 and first == types.int64
            and count == types.int64):
        return None  # it reads raw data pointers: only contiguous float64 data, uint32 columns, int64 bounds
    signature = types.float64(weights, state, columns, first, count)

    def codegen(context, builder, sig, args):
        w_data = context.make_array(sig.args[0])(context, builder, args[0]).data
        x_data = context.make_array(sig.args[1])(context, builder, args[1]).data
        c_data = context.make_array(sig.args[2])(context, builder, args[2]).data
        first, count = args[3], args[4]
        i64, v4 = ir.IntType(64), ir.VectorType(ir.DoubleType(), 4)
        fma = cgutils.get_or_insert_function(builder.module, ir.FunctionType(v4, [v4, v4, v4]), "llvm.fma.v4f64")
        one, four = ir.Constant(i64, 1), ir.Constant(i64, 4)
        zero = ir.Constant(v4, [0.0] * 4)
        accumulators = [cgutils.alloca_once_value(builder, zero) for _ in range(2)]

        def entry(k, accumulator):
            column = builder.zext(builder.load(builder.gep(c_data, [k])), i64)
            w = builder.load(builder.bitcast(builder.gep(w_data, [builder.mul(k, four)]), v4.as_pointer()),
                             align=8, typ=v4)
            x = builder.load(builder.bitcast(builder.gep(x_data, [builder.mul(column, four)]), v4.as_pointer()),
                             align=8, typ=v4)
            builder.store(builder.call(fma, [w, x, builder.load(accumulator, typ=v4)]), accumulator)

        with cgutils.for_range(builder, builder.lshr(count, one)) as loop:
            k = builder.add(first, builder.shl(loop.index, one))
            entry(k, accumulators[0])
            entry(builder.add(k, one), accumulators[1])
        with builder.if_then(builder.icmp_unsigned("!=", builder.and_(count, one), ir.Constant(i64, 0))):
            entry(builder.add(first, builder.sub(count, one)), accumulators[0])
        total = builder.fadd(builder.load(accumulators[0], typ=v4), builder.load(accumulators[1], typ=v4))
        lanes = [builder.extract_element(total, ir.Constant(ir.IntType(32), lane)) for lane in range(4)]
        return builder.fadd(builder.fadd(lanes[0], lanes[1]), builder.fadd(lanes[2], lanes[3]))

    return signature, codegen


def _packed_dot_python(weights, state, columns, first, count):
    """The same sum in plain Python, for NUMBA_DISABLE_JIT=1 (an intrinsic has no Python body)."""
    total = 0.0
    for k in range(first, first + count):
        j = 4 * int(columns[k])
        total += float(np.dot(weights[4 * k : 4 * k + 4], state[j : j + 4]))
    return total


_packed_dot = _packed_dot_python if config.DISABLE_JIT else _packed_dot_compiled


@njit(cache=True, nogil=True, error_model="numpy")
def pack_state(u, v, a, packed):
    """packed[4i : 4i + 4] = (u[i], v[i], a[i], 0): the state as the history product reads it."""
    for i in range(u.size):
        packed[4 * i] = u[i]
        packed[4 * i + 1] = v[i]
        packed[4 * i + 2] = a[i]
        packed[4 * i + 3] = 0.0


@njit(cache=True, nogil=True, fastmath=FAST_MATH, error_model="numpy")
def history_product(table, columns, weights, r_const, carry, packed_state, r):
    """r = r_const + carry + Σ_c H_c x_c over x = u, v, a (history_segments' layout; the state packed by
    `pack_state`), one segment at a time. Column indices are unsigned: with signed ones numba checks every
    gathered index for wraparound (measured 1.7× slower)."""
    for s in range(table.shape[0] - 1):
        r0, width, offset = table[s, 0], table[s, 1], table[s, 2]
        r1 = table[s + 1, 0]
        k = offset
        for q in range(r0, r1):
            r[q] = r_const[q] + carry[q] + _packed_dot(weights, packed_state, columns, k, width)
            k += width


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


@njit(cache=True, nogil=True, fastmath=FAST_MATH, error_model="numpy")
def _dashpot_offsets(g0, damping_share, coefs, rows, q_weights, u, v, a):
    """g0[i] += (c/(k + a1 c))_i · coefs_i·q for contacts with a dashpot on their structural side (gap supports):
    with v_{n+1} = a1 u_{n+1} − q_n, spring and dashpot act as one stiffness k + a1 c whose gap offset holds the
    dashpot's history part (contact.ContactSet.effective). q = q_weights·[u; v; a] in band order."""
    for i in range(g0.size):
        share = damping_share[i]
        if share != 0.0:
            s = 0.0
            for b in range(rows.shape[1]):
                j = rows[i, b]
                s += coefs[i, b] * (q_weights[0] * u[j] + q_weights[1] * v[j] + q_weights[2] * a[j])
            g0[i] += share * s


@njit(cache=True, nogil=True, fastmath=FAST_MATH, error_model="numpy")
def _row_dot(indptr, indices, data, i, x):
    """Row i of a CSR matrix times x (indices unsigned: see run_chunk)."""
    s = 0.0
    begin, end = indptr[i], indptr[i + 1]
    cols = indices[begin:end]
    values = data[begin:end]
    for p in range(cols.size):
        s += values[p] * x[cols[p]]
    return s


class ChunkInputs(NamedTuple):
    """Per-step inputs of a chunk of k steps (loads.LoadChunk): the DOFs and coefficients under every contact, the
    irregularity, the flexible range lo:hi and the contacts that moved onto other DOFs, the moving forces."""

    dofs: np.ndarray  # (k, m, w) structural DOFs under each contact
    coefs: np.ndarray  # (k, m, w) their interpolation coefficients
    irregularity: np.ndarray  # (k, m) m
    lo: np.ndarray  # (k,) first contact on the flexible structure
    hi: np.ndarray  # (k,) one past the last
    moved: np.ndarray  # (k, m) the contact moved onto other DOFs at this step
    force_dofs: np.ndarray  # (k, forces, w)
    force_weights: np.ndarray  # (k, forces, w) N


class Band(NamedTuple):
    """The structure's Cholesky factor in band order and its pass layouts (band_layout)."""

    storage: np.ndarray  # structural DOF -> band row
    upper_right: np.ndarray  # the uniform layout of the full backward pass, or (0, 0) for segments
    lower_table: np.ndarray
    lower_data: np.ndarray
    upper_table: np.ndarray
    upper_data: np.ndarray
    inv_diag: np.ndarray


class History(NamedTuple):
    """The incremental effective load r = Σ_c H_c x_c + r_const + carry over x = u, v, a, and the update weights."""

    table: np.ndarray
    columns: np.ndarray
    values: np.ndarray
    r_const: np.ndarray
    q_weights: np.ndarray  # q' weights of the gap dashpots
    update: np.ndarray  # (3, 4): [u; v; a] ← update [u; v; a; Δu]
    carry_weight: float  # generalized-α's c (0 for Newmark)
    carry: np.ndarray  # c (f − B λ) of the previous step, updated in place


class ContactSystem(NamedTuple):
    """The contacts: flexibility, compliance, the vehicles' side, and the law's masks."""

    flex: np.ndarray
    row_offset: np.ndarray
    local: np.ndarray
    S0: np.ndarray
    compliance: np.ndarray
    damping_share: np.ndarray
    gv_indptr: np.ndarray
    gv_indices: np.ndarray
    gv_data: np.ndarray
    vehicle_dofs: np.ndarray
    vehicle_coefs: np.ndarray
    may_lift: np.ndarray
    bonded: np.ndarray
    is_vertical: np.ndarray
    vertical_of: np.ndarray
    max_iterations: int


class Work(NamedTuple):
    """The state [u; v; a] and the contact state, updated in place, and scratch kept between chunks."""

    state: np.ndarray
    active: np.ndarray
    R: np.ndarray
    x0: np.ndarray
    load: np.ndarray
    r: np.ndarray
    packed_state: np.ndarray


class Recording(NamedTuple):
    """Where the chunk's steps are written: rows record_from.. of the recorder's arrays."""

    record_from: int
    probe_rows: np.ndarray
    u_probe: np.ndarray
    a_probe: np.ndarray
    lam: np.ndarray  # contact-major (m, steps)
    car_body_index: np.ndarray
    car_acc: np.ndarray
    sprung_acc: np.ndarray


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _effective_load(step, chunk, band, history, work):
    """r = the incremental effective load (history product) plus the moving forces, in band order."""
    r = work.r
    history_product(history.table, history.columns, history.values, history.r_const, history.carry,
                    work.packed_state, r)
    storage = band.storage
    for f in range(chunk.force_dofs.shape[1]):
        for b in range(chunk.force_dofs.shape[2]):
            r[storage[chunk.force_dofs[step, f, b]]] += chunk.force_weights[step, f, b]
    return r


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _free_motion(step, chunk, band, contacts, history, work, rows, g0):
    """The gaps of the contact-free motion g0 and the band rows under the contacts; returns `first`, the lowest
    band row a contact acts on (the passes of the contact part start there)."""
    n_s = band.storage.size
    m, w = rows.shape
    u = work.state[0]
    y, x0v = work.r[:n_s], work.r[n_s:]
    first = n_s
    for i in range(m):
        for b in range(w):
            rows[i, b] = band.storage[chunk.dofs[step, i, b]]
            if chunk.coefs[step, i, b] != 0.0 and rows[i, b] < first:
                first = rows[i, b]
    # Free increment under the wheels: the backward pass of rows first: only. The gaps of the free motion take the
    # displacement u_n + Δu_free.
    x0 = work.x0
    _copy(y[first:], x0[first:])
    backward(band.upper_table, band.upper_data, band.inv_diag, x0, first)
    for i in range(m):
        s = -chunk.irregularity[step, i]
        for b in range(contacts.vehicle_dofs.shape[1]):
            j = contacts.vehicle_dofs[i, b]
            s += contacts.vehicle_coefs[i, b] * (x0v[j] + u[n_s + j])
        for b in range(w):
            j = rows[i, b]
            s -= chunk.coefs[step, i, b] * (x0[j] + u[j])
        g0[i] = s
    _dashpot_offsets(g0, contacts.damping_share, chunk.coefs[step], rows, history.q_weights, u, work.state[1],
                     work.state[2])
    return first


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _contact_forces(step, chunk, contacts, work, g0, S, cT, lam, counters):
    """λ for this step: the flexibility between the contacts renewed and contracted, then the usual step (all
    closed, all compressed: one solve, the law's own test) or the law's iteration. Returns False if the contact
    system is not positive definite."""
    active, may_lift = work.active, contacts.may_lift
    m = lam.size
    # Structural flexibility between the contacts lo:hi: renew the rows of contacts that moved onto other DOFs, then
    # contract with the interpolation coefficients (symmetric: one triangle).
    l0, l1 = chunk.lo[step], chunk.hi[step]
    _renew(contacts.flex, contacts.row_offset, contacts.local, chunk.dofs[step], chunk.moved[step], l0, l1, work.R)
    _contract(work.R, chunk.coefs[step], contacts.S0, S, l0, l1, cT)
    all_active = True
    for i in range(m):
        if not active[i]:
            all_active = False
            break
    if all_active:
        if not _cholesky_solve(S, g0, lam):
            return False
        if counters[ITERATIONS_MAX] < 1:
            counters[ITERATIONS_MAX] = 1
        if contact_law.all_compressed(lam, may_lift):
            return True
    _mirror(S)  # the state iteration's solves read all of S
    before = active.copy()
    if not settle(S, g0, contacts.compliance, active, may_lift, contacts.bonded, contacts.is_vertical,
                  contacts.vertical_of, contacts.max_iterations, lam, counters):
        return False
    for i in range(m):
        if before[i] and not active[i] and contacts.is_vertical[i]:
            counters[LIFT_OFFS] += 1
    return True


@njit(cache=True, nogil=True, fastmath=FAST_MATH, error_model="numpy", inline="always")
def _apply_contact_forces(step, chunk, band, contacts, work, rows, lam, first):
    """The contact forces' response added to the free one: their load is zero before band row `first`."""
    n_s = band.storage.size
    m, w = rows.shape
    y, x0v = work.r[:n_s], work.r[n_s:]
    load = work.load
    load[first:] = 0.0
    for i in range(m):
        for b in range(w):
            load[rows[i, b]] += chunk.coefs[step, i, b] * lam[i]
    forward(band.lower_table, band.lower_data, band.inv_diag, load, first)
    y_tail, load_tail = y[first:], load[first:]  # views indexed from 0: no wraparound checks
    for i in range(y_tail.size):
        y_tail[i] += load_tail[i]
    for i in range(x0v.size):
        x0v[i] -= _row_dot(contacts.gv_indptr, contacts.gv_indices, contacts.gv_data, i, lam)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _carry_forces(step, chunk, band, contacts, history, rows, lam):
    """Generalized-α: c (f − B λ) of this step enters the next step's load (structure rows, vehicles A_v⁻¹)."""
    carry, weight = history.carry, history.carry_weight
    storage = band.storage
    n_s, n = storage.size, carry.size
    carry[:] = 0.0
    for f in range(chunk.force_dofs.shape[1]):
        for b in range(chunk.force_dofs.shape[2]):
            carry[storage[chunk.force_dofs[step, f, b]]] += weight * chunk.force_weights[step, f, b]
    for i in range(rows.shape[0]):
        for b in range(rows.shape[1]):
            carry[rows[i, b]] += weight * chunk.coefs[step, i, b] * lam[i]
    for i in range(n - n_s):
        carry[n_s + i] = -weight * _row_dot(contacts.gv_indptr, contacts.gv_indices, contacts.gv_data, i, lam)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _newmark_update(history, work):
    """[u; v; a] ← w_update [u; v; a; Δu] with Δu in work.r, and the packed copy; returns whether Δu is finite."""
    u, v, a = work.state[0], work.state[1], work.state[2]
    r, packed_state, w_update = work.r, work.packed_state, history.update
    finite = True
    for i in range(u.size):
        du = r[i]
        x = (u[i], v[i], a[i], du)
        u[i] = w_update[0, 0] * x[0] + w_update[0, 1] * x[1] + w_update[0, 2] * x[2] + w_update[0, 3] * du
        v[i] = w_update[1, 0] * x[0] + w_update[1, 1] * x[1] + w_update[1, 2] * x[2] + w_update[1, 3] * du
        a[i] = w_update[2, 0] * x[0] + w_update[2, 1] * x[1] + w_update[2, 2] * x[2] + w_update[2, 3] * du
        packed_state[4 * i], packed_state[4 * i + 1], packed_state[4 * i + 2] = u[i], v[i], a[i]
        if not np.isfinite(du):
            finite = False
    return finite


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _record(row, recording, work, lam, n_s):
    u, a = work.state[0], work.state[2]
    for p in range(recording.probe_rows.size):
        recording.u_probe[row, p] = u[recording.probe_rows[p]]
        recording.a_probe[row, p] = a[recording.probe_rows[p]]
    for i in range(lam.size):
        recording.lam[i, row] = lam[i]
    car_body_index = recording.car_body_index
    for c in range(car_body_index.shape[0]):
        for d in range(car_body_index.shape[1]):
            recording.car_acc[row, c, d] = a[n_s + car_body_index[c, d]]
    for c in range(recording.sprung_acc.shape[1]):
        recording.sprung_acc[row, c] = a[n_s + c]


@njit(cache=True, nogil=True, error_model="numpy")
def run_chunk(chunk, band, history, contacts, work, recording, counters):
    """Advance len(chunk.lo) steps: per step, load → free motion → contact forces → apply them → Newmark update →
    record. Returns the number of steps done (fewer when counters[STATUS] != OK)."""
    k = chunk.lo.size
    n_s = band.storage.size
    m = contacts.compliance.size
    w = chunk.dofs.shape[2] if m else 0
    pack_state(work.state[0], work.state[1], work.state[2], work.packed_state)  # kept by the Newmark update
    rows = np.empty((m, w), np.int64)
    lam = np.empty(m)
    g0 = np.empty(m)
    S = np.empty((m, m))
    cT = np.empty((w, m))
    # The full passes start at row `top`, an int64 like the partial passes' `first`: a literal 0 would compile each
    # pass once more, specialized to it (1.2 s of cold compile, no faster).
    top = np.int64(0)
    for step in range(k):
        y = _effective_load(step, chunk, band, history, work)[:n_s]
        forward(band.lower_table, band.lower_data, band.inv_diag, y, top)
        if m > 0:
            first = _free_motion(step, chunk, band, contacts, history, work, rows, g0)
            if not _contact_forces(step, chunk, contacts, work, g0, S, cT, lam, counters):
                counters[STATUS] = NOT_POSITIVE_DEFINITE
                counters[FAILED_STEP] = recording.record_from + step
                return step
            _apply_contact_forces(step, chunk, band, contacts, work, rows, lam, first)
        _backward_pass(band.upper_right, band.upper_table, band.upper_data, band.inv_diag, y, top)
        if history.carry_weight != 0.0:
            _carry_forces(step, chunk, band, contacts, history, rows, lam)
        if not _newmark_update(history, work):
            counters[STATUS] = NOT_FINITE
            counters[FAILED_STEP] = recording.record_from + step
            return step
        _record(recording.record_from + step, recording, work, lam, n_s)
    return k
