"""One call advances a chunk of time steps: load -> free motion -> contact forces -> apply -> Newmark update -> record."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from ... import contact_law
from .band import _backward_pass, backward, forward
from .codes import FAILED_STEP, ITERATIONS_MAX, LIFT_OFFS, NOT_FINITE, NOT_POSITIVE_DEFINITE, STATUS
from .contact import _cholesky_solve, _copy, settle
from .flags import FAST_MATH
from .flexibility import _contract, _mirror, _renew
from .history import history_product, pack_state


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
    """The structure's Cholesky factor in band order and its pass layouts (kernel.layout)."""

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
