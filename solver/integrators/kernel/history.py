"""The history product: the incremental effective load from the previous state, H [u; v; a] (layout: kernel.layout)."""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import config, njit, types
from numba.core import cgutils
from numba.extending import intrinsic

from .flags import FAST_MATH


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

