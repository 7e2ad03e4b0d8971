"""The fast path: factorize the structure once; the contacts enter each step as a small dense correction.

With λ the contact forces, (D⁻¹ + Bᵀ A⁻¹ B) λ = Bᵀ (u_n + A⁻¹ r) − ρ (Woodbury; r the incremental effective
load, newmark.py), where Bᵀ A⁻¹ B comes from a precomputed flexibility of the DOFs wheels can touch. The
structural state is kept in the band order of the factor (private to this integrator: loads and recorder see
DOF numbers). Per step, in the compiled kernel (kernel.run_chunk): one forward pass of the contact-free load;
a backward pass of only the trailing rows that hold the contacts' DOFs (the band order puts the track start
last, so the rows of the train are trailing ones) gives the free increment under the wheels; the contact
forces from the Woodbury system with the no-tension state iteration; a forward pass of the contact forces,
again on the trailing rows only; one full backward pass; the Newmark update; the probes recorded.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp

from ..errors import SolverError
from ..linalg import BandedCholesky
from ..loads import LoadChunk
from ..newmark import Newmark
from ..state import NewmarkState
from ..structure import Structure
from ..surface import ContactSet, SurfaceMap, contact_dofs, contact_width
from ..system import vehicle_block
from ..vehicle import TrainModel
from . import kernel
from .kernel import layout as band_layout


class FastIntegrator:
    def __init__(self, structure: Structure, train: TrainModel, newmark: Newmark, max_iterations: int,
                 surface: SurfaceMap):
        nm = newmark
        cdofs = contact_dofs(surface, structure)  # the wheels' surface, then the gap supports' DOFs
        A_s = structure.K + nm.mass_coefficient * structure.M + nm.damping_coefficient * structure.C
        lu = BandedCholesky(A_s, last=surface.entry_dofs())
        self.state = NewmarkState(structure, train, newmark, order=lu.perm)
        self.storage = np.ascontiguousarray(self.state.storage, dtype=np.int64)
        self.n_s, self.n_v = structure.n, train.n
        c = train.contacts
        m = self.m = c.size
        # Band factor rows in the layouts of the kernel's passes.
        n_s = structure.n
        (self.lower_table, self.lower_data), (self.upper_table, self.upper_data), self.inv_diag = \
            band_layout.band_segments(lu.lower)
        # The full backward pass of a band whose rows are mostly as wide as its widest (the default track: 1.6 times
        # the segments' work) runs faster in the uniform layout; one with a few wide stretches (0.6 m sleepers:
        # 2.8 times) on segments.
        if band_layout.backward_runs_uniform(lu.lower):
            self.upper_right = band_layout.band_upper_rows(lu.lower)
        else:
            self.upper_right = np.zeros((0, 1))
        # Flexibility of the structure on the DOFs wheels can touch, flat: A_s⁻¹[d1, d2] = F[row_offset[d1] + local[d2]].
        k = cdofs.size
        self.flex = lu.inverse_block(cdofs).ravel() if m else np.zeros(0)
        self.local = np.zeros(n_s, np.int64)  # DOF -> index among cdofs
        self.local[cdofs] = np.arange(k)
        self.row_offset = self.local * k
        # Vehicles: dense inverse per car, then the constant vehicle part of Bᵀ A⁻¹ B and A_v⁻¹ B_v.
        if train.car_dofs:
            blocks = vehicle_block(train, nm.mass_coefficient, nm.damping_coefficient)
            Av_inv = sp.block_diag(list(_invert_cars(blocks, nm.dt)), format="csr")
            Bv = np.zeros((self.n_v, m))
            np.add.at(Bv, (c.vehicle_dofs, np.arange(m)[:, None]), c.vehicle_coefs)
            self.Gv = np.ascontiguousarray(Av_inv @ Bv)
            Hv = Bv.T @ self.Gv
        else:
            Av_inv = sp.csr_matrix((0, 0))
            self.Gv, Hv = np.zeros((0, m)), np.zeros((m, m))
        # A car's DOFs answer only its own wheels: Gv is block-sparse, and the kernel reads it as CSR.
        gv = sp.csr_matrix(self.Gv)
        gv.eliminate_zeros()
        self.gv_csr = (gv.indptr.astype(np.int64), gv.indices.astype(np.uint64), gv.data)
        # One sparse product per step gives the structural effective load and the vehicles' contact-free
        # increments A_v⁻¹ r_v together.
        history = sp.vstack([self.state.history_matrix[:n_s], Av_inv @ self.state.history_matrix[n_s:]]).tocsr()
        self.history = band_layout.history_segments(*_fold_history(history, self.state.history_weights, self.state.n))
        self.c = nm.carry
        # Gravity is constant: f_{n+1} + c f_n = (1 + c) f (generalized-α; c = 0 for Newmark).
        self.r_const = (1.0 + self.c) * np.concatenate([np.zeros(n_s), Av_inv @ train.gravity])
        self.carry = np.zeros(self.state.n)  # generalized-α: c (f_n − B_n λ_n), structure in band order
        # Gap supports: spring and dashpot as one stiffness k + a1 c, the dashpot's history in the gap offset.
        self.rho_scale = None
        self.damping_share = np.zeros(m)
        stiffness = c.stiffness
        if isinstance(c, ContactSet):
            stiffness, self.rho_scale, self.damping_share = c.effective(nm.a1)
        self.compliance = 1.0 / stiffness
        self.S0 = np.ascontiguousarray(Hv + np.diag(self.compliance))  # vehicle flexibility + spring compliance
        self.vehicle_dofs = np.ascontiguousarray(c.vehicle_dofs, dtype=np.int64)
        self.vehicle_coefs = np.ascontiguousarray(c.vehicle_coefs, dtype=float)
        self.is_vertical = np.ascontiguousarray(c.direction == 0)
        self.bonded = np.ascontiguousarray(c.bonded, dtype=bool)
        self.may_lift = self.is_vertical & ~self.bonded
        self.vertical_of = np.ascontiguousarray(c.vertical_of, dtype=np.int64)
        self.max_iterations = max_iterations
        # The structural flexibility gathered on the current contact DOFs: R[i, a, b, j] = A_s⁻¹[dof a of
        # contact i, dof b of contact j]: the row and column of a contact are renewed only when it moves onto other DOFs.
        w = contact_width(surface, structure)
        self.R = np.zeros((m, w, w, m))
        self.active = np.ones(m, bool)
        self.counters = np.zeros(kernel.COUNTERS, np.int64)
        self.compile_seconds = 0.0  # spent compiling (or loading from numba's cache) the kernel in this run
        self._first_chunk = True
        n = self.state.n
        self._x0, self._load = np.zeros(n_s), np.zeros(n_s)
        self._r = np.zeros(n)
        self._packed_state = band_layout.aligned_zeros(4 * n)  # (u, v, a, 0) per DOF for the history product

    def start(self, u_s: np.ndarray, u_v: np.ndarray, active: np.ndarray, inp, lam: np.ndarray) -> None:
        """Start from the static state; `inp` and `lam` (its contact forces) at t = 0 for generalized-α's carry."""
        self.state.start(u_s, u_v)
        self.active = np.array(active, bool)
        self.carry[:] = 0.0
        if self.c:
            np.add.at(self.carry, self.storage[inp.force_dofs.ravel()], inp.force_weights.ravel())
            if self.m:
                np.add.at(self.carry, self.storage[inp.dofs.ravel()], (inp.coefs * lam[:, None]).ravel())
                self.carry[self.n_s :] = -(self.Gv @ lam)
            self.carry *= self.c

    def run(self, chunk: LoadChunk, recorder, first_step: int, dt: float) -> None:
        """Advance the steps of `chunk` (the first is step `first_step`) in the kernel, recording each."""
        rec = recorder
        steps = chunk.size
        rows = slice(first_step, first_step + steps)
        rec.time[rows] = np.arange(first_step, first_step + steps) * dt
        # The first call in this process compiles or loads the kernel (with NUMBA_DISABLE_JIT it is plain Python).
        # Asked at the first chunk only: the dispatcher's `signatures` costs 0.15 ms a call.
        compiling = self._first_chunk and not getattr(kernel.run_chunk, "signatures", True)
        self._first_chunk = False
        started = time.perf_counter()
        irregularity = chunk.irregularity if self.rho_scale is None else chunk.irregularity * self.rho_scale
        done = kernel.run_chunk(
            kernel.ChunkInputs(chunk.dofs, chunk.coefs, irregularity, chunk.lo, chunk.hi, chunk.moved,
                               chunk.force_dofs, chunk.force_weights),
            kernel.Band(self.storage, self.upper_right, self.lower_table, self.lower_data, self.upper_table,
                        self.upper_data, self.inv_diag),
            kernel.History(*self.history, self.r_const, self.state.dashpot_weights, self.state.update_weights,
                           float(self.c), self.carry),
            kernel.ContactSystem(self.flex, self.row_offset, self.local, self.S0, self.compliance, self.damping_share,
                                 *self.gv_csr, self.vehicle_dofs, self.vehicle_coefs, self.may_lift, self.bonded,
                                 self.is_vertical, self.vertical_of, int(self.max_iterations)),
            kernel.Work(self.state.array, self.active, self.R, self._x0, self._load, self._r, self._packed_state),
            kernel.Recording(int(first_step), rec.probe_index, rec.u_probe, rec.a_probe, rec.lam,
                             rec.car_body_index_array, rec.car_acc, rec.sprung_acc_array),
            self.counters,
        )
        if compiling:
            self.compile_seconds = time.perf_counter() - started
        status = self.counters[kernel.STATUS]
        if status != kernel.OK or done != steps:
            step = int(self.counters[kernel.FAILED_STEP])
            if status == kernel.NOT_POSITIVE_DEFINITE:
                raise SolverError(f"contact system not positive definite at t = {step * dt:.4f} s (step {step})")
            raise SolverError(f"non-finite displacement at t = {step * dt:.4f} s (step {step}): "
                              "the integration is unstable")

    def counters_meta(self) -> dict:
        c = self.counters
        meta = {"compile_seconds": round(self.compile_seconds, 3)} if self.compile_seconds else {}
        return {**meta, "contact_openings": int(c[kernel.LIFT_OFFS]),
                "max_contact_iterations_used": int(c[kernel.ITERATIONS_MAX]),
                "contact_iteration_limit_hits": int(c[kernel.LIMIT_HITS]),
                "contact_grazing_resolutions": int(c[kernel.GRAZING])}


def _fold_history(history: sp.csr_matrix, weights: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """history · (W ⊗ I) as one CSR pattern with three value columns: r = history · [W[0]·x; W[1]·x; …] with
    x = (u, v, a) is Σ_c H_c x_c, H_c = Σ_row W[row, c] history[:, row block]. The kernel then reads u, v and a
    at each column once instead of building the history vectors first."""
    coo = history.tocoo()
    block, col = np.divmod(coo.col.astype(np.int64), n)
    key = coo.row.astype(np.int64) * n + col
    order = np.argsort(key, kind="stable")
    key, block, values = key[order], block[order], coo.data[order]
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    data = np.stack([np.add.reduceat(values * weights[block, c], starts) for c in range(3)], axis=1)
    rows, cols = np.divmod(key[starts], n)
    indptr = np.zeros(history.shape[0] + 1, np.int64)
    np.add.at(indptr, rows + 1, 1)
    return np.cumsum(indptr), cols.astype(np.uint64), np.ascontiguousarray(data)  # unsigned: see kernel


# A car's effective matrix K + a0 M + a1 C has a condition number of about 1e3 to 1e6 for physical parameters; past
# this it is singular to working precision, and whether LAPACK then fails or returns garbage depends on the machine.
_CAR_CONDITION_LIMIT = 1e12


def _invert_cars(blocks: np.ndarray, dt: float) -> np.ndarray:
    """The inverses of the cars' effective matrices (cars, d, d), or a SolverError naming the fields to check."""
    condition = np.linalg.cond(blocks) if np.all(np.isfinite(blocks)) else np.array([np.inf])
    if not np.all(condition < _CAR_CONDITION_LIMIT):
        raise SolverError(f"the cars' effective matrix K + a0·M + a1·C at Δt = {dt:.3g} s is singular (condition "
                          f"number {float(np.max(condition)):.1e}): a train.vehicle stiffness, damping or mass is "
                          "outside its physical range")
    return np.linalg.inv(blocks)
