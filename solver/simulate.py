"""The one entry point: simulate(model) -> Result.

Two integrators solve the same equations. The reference path assembles and factorizes the whole
coupled system at every step (plain, obviously right, slow). The fast path factorizes the constant
structural matrix once and treats the moving wheel-rail springs as a low-rank (Woodbury) correction:
with λ the contact forces, (D⁻¹ + Bᵀ A⁻¹ B) λ = Bᵀ A⁻¹ r − ρ, where Bᵀ A⁻¹ B comes from a precomputed
flexibility of the contact DOFs. The contact state (no tension, Eq. 4) is iterated to a fixed point
within every step in both paths.
"""

from __future__ import annotations

import math
import time as _time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.linalg import lapack

from . import __version__
from .contact import SurfaceMap
from .irregularity import build_profile
from .linalg import BandedCholesky
from .metrics import Recorder, Result
from .model import Model, RailCar
from .newmark import Newmark
from .structure import Structure, build_structure
from .vehicle import TrainModel, build_train


class SolverError(RuntimeError):
    """The time integration failed (instability, non-finite values); the message says where."""


class SimulationCancelled(RuntimeError):
    """The progress callback asked the run to stop."""


@dataclass
class StepInput:
    """Everything about the moving load that depends on the train position at one time."""

    x: np.ndarray  # contact positions, m
    dofs: np.ndarray  # (m, w) structural DOFs under each contact
    coefs: np.ndarray  # (m, w) interpolation coefficients
    irregularity: np.ndarray  # (m,) rail irregularity at each contact, m
    load: np.ndarray  # (n_s,) prescribed structural load (moving forces), N
    on: tuple[int, int]  # contacts lo:hi include every contact on the flexible structure
    moved: np.ndarray  # (m,) bool: the contact's DOFs (or which of them it touches) differ from the last step
    rows: np.ndarray  # (m, w) where the integrator's state vectors hold those DOFs (storage[dofs], see chunks)
    first_row: int  # the lowest of rows over the DOFs with a nonzero coefficient (n_s if none)


class _Coupled:
    """Newmark state of structure and vehicles (one vector [u; v; a]) and the contact logic of both paths.

    The structural DOFs are stored in the order `order` (storage index -> structural DOF; the fast path
    keeps them in its band order so that its solves need no gathers); `storage` maps a DOF to its index.
    """

    def __init__(self, structure: Structure, train: TrainModel, newmark: Newmark, max_iterations: int,
                 order: np.ndarray | None = None):
        self.t, self.nm = train, newmark
        self.max_iterations = max_iterations
        c = train.contacts
        self.k = c.stiffness
        self.m = c.size
        self.is_vertical = c.direction == 0
        self._may_lift = np.flatnonzero(self.is_vertical & ~c.bonded)  # the contacts whose gap decides the state
        self._all_closed = np.ones(c.size, bool)
        self.iterations_max = 0
        self.iteration_limit_hits = 0
        self.grazing_resolutions = 0
        self.n_s, self.n_v = structure.n, train.n
        n = self.n = self.n_s + self.n_v
        self.order = np.arange(self.n_s) if order is None else order
        self.storage = np.empty_like(self.order)
        self.storage[self.order] = np.arange(self.n_s)
        # Rows u, v, a (the state z) and a scratch row for the new displacement: the Newmark history and
        # update are then one small dense product each.
        self._state = np.zeros((4, n))
        self.z = self._state[:3].reshape(-1)
        self.u, self.v, self.a = self._state[0], self._state[1], self._state[2]
        self.u_s, self.a_s = self.u[: self.n_s], self.a[: self.n_s]
        self.u_v, self.a_v = self.u[self.n_s :], self.a[self.n_s :]
        self._history_weights = newmark.history_weights()
        self._update_weights = newmark.update_weights()
        self._next = np.zeros((3, n))
        # Effective load of the total Newmark formulation: f + M p + C q with p = a0 u + a2 v + a3 a and
        # q = a1 u + a4 v + a5 a, one sparse product [M C] [p; q] per step.
        M_s, C_s = structure.M, structure.C
        if order is not None:
            M_s, C_s = M_s[order][:, order], C_s[order][:, order]
        self.MC = sp.hstack([_block_diag(M_s, train.M), _block_diag(C_s, train.C)]).tocsr()
        self.pq = np.zeros(2 * n)
        self.gravity = np.concatenate([np.zeros(self.n_s), train.gravity])

    def start(self, u_s: np.ndarray, u_v: np.ndarray) -> None:
        """Static equilibrium: displacements given (structure in DOF order), velocities and accelerations zero."""
        self.z[:] = 0.0
        self.u_s[:], self.u_v[:] = u_s[self.order], u_v

    def history_vectors(self) -> np.ndarray:
        """[p; q] of the current state (in a reused buffer)."""
        np.dot(self._history_weights, self._state[:3], out=self.pq.reshape(2, self.n))
        return self.pq

    def advance(self, x: np.ndarray) -> None:
        """Newmark update of the state to the new displacements x (in storage order)."""
        self._state[3] = x
        np.dot(self._update_weights, self._state, out=self._next)
        self._state[:3] = self._next

    def all_compressed(self, values: np.ndarray) -> bool:
        """Every wheel that may lift is compressed: its gap (or, all being closed, its force λ = k gap) < 0."""
        return bool(values[self._may_lift].max(initial=-1.0) < 0.0)

    def next_active(self, gap: np.ndarray) -> np.ndarray:
        if self.all_compressed(gap):  # the usual case
            return self._all_closed
        return contact_state(self.t.contacts, gap)

    def settle(self, solve: Callable[[np.ndarray], tuple], active: np.ndarray) -> tuple:
        """Iterate the contact state to a fixed point (Eq. 4): solve(active) -> (λ, gap, x); returns (λ, active, x).
        The state returned is the `active` given (the same object) when it did not change.

        A wheel on the verge of lift-off can have no consistent state: open, it penetrates; closed, its lateral
        spring rolls it into tension. The plain iteration then flips it for ever. Once a state repeats, such
        wheels are taken as grazing: vertical contact closed, no lateral force (a wheel that barely touches
        carries next to no lateral force), opened only if even then in tension.
        """
        seen: list[np.ndarray] = []
        for iteration in range(1, self.max_iterations + 1):
            lam, gap, x = solve(active)
            new_active = self.next_active(gap)
            if new_active is active or np.array_equal(new_active, active):
                break
            seen.append(active)
            repeat = next((k for k, earlier in enumerate(seen) if np.array_equal(new_active, earlier)), None)
            if repeat is not None:
                lam, active, x = self._grazing(solve, seen[repeat:])
                self.grazing_resolutions += 1
                break
            active = new_active
        else:
            self.iteration_limit_hits += 1
        self.iterations_max = max(self.iterations_max, iteration)
        return lam, active, x

    def _grazing(self, solve: Callable[[np.ndarray], tuple], cycle: list[np.ndarray]) -> tuple:
        """Resolve a cycle of contact states: the wheels that flip in it graze (see settle)."""
        states = np.array(cycle)
        flipping = np.flatnonzero((states != states[0]).any(axis=0))
        wheels = np.unique(self.t.contacts.vertical_of[flipping])  # vertical contacts of the flipping wheels
        active = states.all(axis=0)  # closed in every state of the cycle
        active[wheels] = True
        grazing_lateral = np.isin(self.t.contacts.vertical_of, wheels) & ~self.is_vertical
        active[grazing_lateral] = False
        lam, gap, x = solve(active)
        tension = wheels[gap[wheels] >= 0.0]
        if tension.size:
            active[tension] = False
            lam, gap, x = solve(active)
        return lam, active, x


def _block_diag(structural: sp.spmatrix, vehicle_blocks: np.ndarray) -> sp.csr_matrix:
    if vehicle_blocks.shape[1] == 0:
        return sp.csr_matrix(structural)
    return sp.block_diag([structural, *vehicle_blocks], format="csr")


def contact_state(contacts, gap: np.ndarray) -> np.ndarray:
    """Contact state implied by the gaps: a vertical contact is closed while compressed (gap < 0); a lateral
    contact is closed while its wheel's vertical contact is (a lifted wheel carries no lateral force either)."""
    vertical = contacts.bonded | (gap < 0.0)
    return np.where(contacts.direction == 0, vertical, vertical[contacts.vertical_of])


def contact_vectors(inp: StepInput, train: TrainModel, n_s: int) -> sp.csc_matrix:
    """Full kinematic vectors B ((n_s + n_v) × m) of all contacts: gap = Bᵀ x − ρ."""
    c = train.contacts
    m, w = inp.dofs.shape
    rows = np.concatenate([inp.dofs.ravel(), (n_s + c.vehicle_dofs).ravel()])
    cols = np.concatenate([np.repeat(np.arange(m), w), np.repeat(np.arange(m), c.vehicle_dofs.shape[1])])
    vals = np.concatenate([-inp.coefs.ravel(), c.vehicle_coefs.ravel()])
    return sp.csc_matrix((vals, (rows, cols)), shape=(n_s + train.n, m))


def _vehicle_block(train: TrainModel, a0: float, a1: float) -> np.ndarray:
    return train.K + a0 * train.M + a1 * train.C


class FastIntegrator(_Coupled):
    """Factorize the structure once; contacts enter as a small dense correction each step.

    The structural state is kept in the band order of the factor. Per step: one forward pass of the
    contact-free load; a backward pass of only the trailing rows that hold the contacts' DOFs (the
    band order puts the track start last, so the rows of the train are trailing ones) gives the free
    displacement under the wheels; the contact forces from the Woodbury system; a forward pass of the
    contact forces, again on the trailing rows only; one full backward pass.
    """

    def __init__(self, structure: Structure, train: TrainModel, newmark: Newmark, max_iterations: int,
                 surface: SurfaceMap):
        nm = newmark
        cdofs = surface.contact_dofs()
        lu = BandedCholesky(structure.K + nm.a0 * structure.M + nm.a1 * structure.C, last=surface.entry_dofs())
        super().__init__(structure, train, newmark, max_iterations, order=lu.perm)
        self.lu = lu
        self.moving_loads = train.moving_loads.size > 0
        # Flexibility of the structure on the DOFs wheels can touch, flat: A_s⁻¹[d1, d2] = F[row_offset[d1] + local[d2]].
        k = cdofs.size
        self._F = lu.inverse_block(cdofs).ravel()
        self.local = np.zeros(structure.n, np.intp)  # DOF -> index among cdofs
        self.local[cdofs] = np.arange(k)
        self.row_offset = self.local * k
        # Vehicles: dense inverse per car, then the constant vehicle part of Bᵀ A⁻¹ B and A_v⁻¹ B_v.
        n_s, m = self.n_s, self.m
        if train.car_dofs:
            Av_inv = sp.block_diag(list(np.linalg.inv(_vehicle_block(train, nm.a0, nm.a1))), format="csr")
            Bv = np.zeros((self.n_v, m))
            # Vehicle part of every contact's kinematic vector, in global vehicle DOF numbers.
            np.add.at(Bv, (train.contacts.vehicle_dofs, np.arange(m)[:, None]), train.contacts.vehicle_coefs)
            self.Gv = np.ascontiguousarray(Av_inv @ Bv)
            Hv = Bv.T @ self.Gv
            self.Bv_T = np.ascontiguousarray(Bv.T)
        else:
            Av_inv = sp.csr_matrix((0, 0))
            self.Gv, Hv, self.Bv_T = np.zeros((0, m)), np.zeros((m, m)), np.zeros((m, 0))
        # One sparse product per step gives the structural effective load and the vehicles' contact-free
        # displacements A_v⁻¹ r_v together.
        self.fast_history = sp.vstack([self.MC[:n_s], Av_inv @ self.MC[n_s:]]).tocsr()
        self.fast_constant = np.concatenate([np.zeros(n_s), Av_inv @ train.gravity])
        self.compliance = 1.0 / self.k
        # The contact system without its structural part: vehicle flexibility plus the spring compliance.
        self.S0 = Hv + np.diag(self.compliance)
        self._x0 = np.zeros(n_s)
        self._ones_w = np.ones(surface.width)
        # The structural flexibility gathered on the current contact DOFs: R[i, a, j, b] = A_s⁻¹[dof a of
        # contact i, dof b of contact j]. The row and column of a contact are renewed only when it moves
        # onto other DOFs (about one step in ten); only contacts lo:hi (on the flexible structure,
        # contacts being ordered along the train) take part, the others have zero coefficients.
        w = surface.width
        self._R = np.zeros((m, w, m, w))

    def _structure_flexibility(self, inp: StepInput, lo: int, hi: int) -> np.ndarray:
        """B_sᵀ A_s⁻¹ B_s between the contacts lo:hi (the rest is zero)."""
        changed = lo + np.flatnonzero(inp.moved[lo:hi])
        if changed.size:
            # A DOF with a zero coefficient may map anywhere: it is multiplied by zero.
            w = inp.dofs.shape[1]
            index = self.row_offset[inp.dofs[changed]].reshape(-1, 1) + self.local[inp.dofs[lo:hi]].reshape(1, -1)
            block = self._F.take(index).reshape(changed.size, w, hi - lo, w)
            self._R[changed, :, lo:hi, :] = block
            self._R[lo:hi, :, changed, :] = block.transpose(2, 3, 0, 1)
        c = inp.coefs[lo:hi]
        half = np.einsum("ia,iajb->ijb", c, self._R[lo:hi, :, lo:hi, :])
        return np.matmul(half.transpose(1, 0, 2), c[:, :, None])[:, :, 0].T  # Σ_b half[i, j, b] c[j, b]

    def step(self, inp: StepInput, active: np.ndarray):
        """Advance one step; returns the contact forces λ and the new contact state."""
        n_s, lu = self.n_s, self.lu
        r = self.fast_history @ self.history_vectors()
        r += self.fast_constant
        y, x0v = r[:n_s], r[n_s:]  # the structural load (solved in place below), the vehicles' free motion
        if self.moving_loads:
            y += inp.load[self.order]
        lu.forward(y)
        if self.m == 0:
            lu.backward(y)
            self.advance(r)
            return np.zeros(0), active
        lo, hi = inp.on
        positions, first = inp.rows, inp.first_row  # band rows of the contacts' DOFs; the lowest one they act on
        # Free structural displacement, needed at the contacts only: rows first: suffice. The rows before
        # `first` keep stale (finite) values that only meet zero coefficients.
        x0 = self._x0
        x0[first:] = y[first:]
        lu.backward(x0, first)
        g0 = self.Bv_T @ x0v
        g0 -= (inp.coefs * x0[positions]) @ self._ones_w  # Σ_a c_ia x0[dof a of i]
        g0 -= inp.irregularity
        flexibility = self._structure_flexibility(inp, lo, hi) if hi > lo else None
        lam = self._all_closed_forces(self._contact_matrix(flexibility, lo, hi), g0) if active.all() else None
        if lam is None:  # some wheel lifts off (or was lifted): iterate the contact state
            lam, active = self._settle_contacts(self._contact_matrix(flexibility, lo, hi), g0, active)
        # Add the contact forces' response: their load is zero before row `first`.
        load = np.bincount(positions.ravel(), (inp.coefs * lam[:, None]).ravel(), minlength=n_s)
        lu.forward(load, first)
        y[first:] += load[first:]
        lu.backward(y)
        x0v -= self.Gv @ lam
        self.advance(r)
        return lam, active

    def _contact_matrix(self, flexibility: np.ndarray | None, lo: int, hi: int) -> np.ndarray:
        """D⁻¹ + Bᵀ A⁻¹ B of all contacts (a new array)."""
        S = self.S0.copy()
        if flexibility is not None:
            S[lo:hi, lo:hi] += flexibility
        return S

    def _all_closed_forces(self, S: np.ndarray, g0: np.ndarray) -> np.ndarray | None:
        """The usual step: λ with every contact closed, or None when that λ puts some wheel in tension.
        S is overwritten."""
        _, lam, info = lapack.dposv(S, g0, overwrite_a=1)
        _solved(info)
        self.iterations_max = max(self.iterations_max, 1)
        # With all closed, the gaps are D⁻¹ λ: compressed exactly where λ < 0.
        return lam if self.all_compressed(lam) else None

    def _settle_contacts(self, S: np.ndarray, g0: np.ndarray, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The contact state iteration of the general case (Eq. 4), with S = D⁻¹ + Bᵀ A⁻¹ B."""

        def solve(active: np.ndarray):
            lam = np.zeros(self.m)
            if active.all():
                _, lam, info = lapack.dposv(S.copy(), g0, overwrite_a=1)
                _solved(info)
                return lam, self.compliance * lam, None  # g0 − Bᵀ A⁻¹ B λ = D⁻¹ λ when all are closed
            if active.any():
                act = np.flatnonzero(active)
                _, lam[act], info = lapack.dposv(S[np.ix_(act, act)], g0[act], overwrite_a=1)
                _solved(info)
            gap = g0 - S @ lam
            gap += self.compliance * lam  # gap = g0 − Bᵀ A⁻¹ B λ
            return lam, gap, None

        lam, active, _ = self.settle(solve, active)
        return lam, active


def _solved(info: int) -> None:
    if info != 0:
        raise SolverError(f"contact system not positive definite (LAPACK dposv info = {info})")


class ReferenceIntegrator(_Coupled):
    """Assemble and factorize the full coupled system at every step (and every contact iteration)."""

    def __init__(self, structure: Structure, train: TrainModel, newmark: Newmark, max_iterations: int):
        super().__init__(structure, train, newmark, max_iterations)
        nm = newmark
        A_s = structure.K + nm.a0 * structure.M + nm.a1 * structure.C
        self.A = _block_diag(A_s, _vehicle_block(train, nm.a0, nm.a1)).tocsc()

    def step(self, inp: StepInput, active: np.ndarray):
        # Effective load in DOF order (this path keeps the structure unpermuted).
        r = self.MC @ self.history_vectors()
        r += self.gravity
        r[: self.n_s] += inp.load
        B = contact_vectors(inp, self.t, self.n_s)

        def solve(active: np.ndarray):
            D = sp.diags(np.where(active, self.k, 0.0))
            x = spla.splu((self.A + B @ D @ B.T).tocsc()).solve(r + B @ (D @ inp.irregularity))
            gap = B.T @ x - inp.irregularity
            return np.where(active, self.k * gap, 0.0), gap, x

        lam, active, x = self.settle(solve, active)
        self.advance(x)
        return lam, active


def static_state(structure: Structure, train: TrainModel, inp: StepInput, max_iterations: int = 50):
    """Static equilibrium of the coupled system under gravity (and moving forces) at one train position."""
    K = _block_diag(structure.K, train.K).tocsc()
    r = np.concatenate([inp.load, train.gravity])
    active = np.ones(train.contacts.size, bool)
    if train.contacts.size == 0:
        return spla.spsolve(K, r), np.zeros(0), np.zeros(0), active
    B = contact_vectors(inp, train, structure.n)
    k = train.contacts.stiffness
    for _ in range(max_iterations):
        D = sp.diags(np.where(active, k, 0.0))
        x = spla.spsolve((K + B @ D @ B.T).tocsc(), r + B @ (D @ inp.irregularity))
        gap = B.T @ x - inp.irregularity
        new_active = contact_state(train.contacts, gap)
        if np.array_equal(new_active, active):
            break
        active = new_active
    lam = np.where(active, k * gap, 0.0)
    return x[: structure.n], x[structure.n :], lam, active


class _Loads:
    """Builds the StepInput for a train position (contacts, irregularity, moving forces)."""

    def __init__(self, model: Model, structure: Structure, train: TrainModel):
        self.model, self.structure, self.train = model, structure, train
        c = train.contacts
        self.surface = SurfaceMap(structure, c.side)
        half = model.train.vehicle.contact_half_distance if isinstance(model.train.vehicle, RailCar) else 0.7465
        self.profile = build_profile(model, half)
        self.x_start = model.start_position()
        # Moving forces: each axle load split equally between the two wheels at ±e.
        n_axles = train.moving_loads.size
        self.force_x_offset = np.repeat(train.moving_offsets, 2)
        self.force_side = np.tile([0, 1], n_axles)
        self.force_y = np.tile([half, -half], n_axles)
        self.force_value = np.repeat(train.moving_loads / 2.0, 2)

    def at(self, t: float) -> StepInput:
        return next(self.chunks(np.array([t])))

    def chunks(self, times: np.ndarray, storage: np.ndarray | None = None, size: int = 256):
        """StepInputs for a sequence of times, computed vectorized over blocks of `size` steps; `storage` is the
        integrator's storage index of every structural DOF (its `storage`; the DOF itself if None)."""
        storage = np.arange(self.structure.n) if storage is None else storage
        c = self.train.contacts
        m = c.size
        zero_load = np.zeros(self.structure.n)
        previous = None
        for start in range(0, times.size, size):
            t = times[start : start + size]
            k = t.size
            lead = self.x_start + self.model.train.speed * t
            x = (lead[:, None] - c.offset[None, :]).ravel()
            dofs, coefs = self.surface.vectors(x, np.tile(c.side, k), np.tile(c.direction, k),
                                               np.tile(c.lateral_position, k))
            if self.profile is None:
                irr = np.zeros(k * m)
            else:
                irr = self.profile.at(x, np.tile(c.side, k), np.tile(c.direction, k))
            x, irr = x.reshape(k, m), irr.reshape(k, m)
            w = self.surface.width
            dofs, coefs = dofs.reshape(k, m, w), coefs.reshape(k, m, w)
            # Which contacts moved onto other DOFs since the previous step (all of them at the first step).
            touched = np.where(coefs != 0.0, dofs, -1)
            moved = np.empty((k, m), bool)
            moved[0] = True if previous is None else np.any(touched[0] != previous, axis=1)
            moved[1:] = np.any(touched[1:] != touched[:-1], axis=2)
            previous = touched[-1]
            # The contacts on the flexible structure: from the first to the last with a nonzero coefficient.
            touching = coefs.any(axis=2)
            lo, hi = np.zeros(k, int), np.zeros(k, int)
            if m:
                some = touching.any(axis=1)
                lo[some] = touching[some].argmax(axis=1)
                hi[some] = m - touching[some, ::-1].argmax(axis=1)
            loads = None
            if self.force_value.size:
                nf = self.force_value.size
                fx = (lead[:, None] - self.force_x_offset[None, :]).ravel()
                f_dofs, f_coefs = self.surface.vectors(fx, np.tile(self.force_side, k), np.zeros(fx.size, int),
                                                       np.tile(self.force_y, k))
                weights = -np.tile(self.force_value, k)[:, None] * f_coefs
                step_of = np.repeat(np.arange(k), nf)[:, None]
                flat = (step_of * self.structure.n + f_dofs).ravel()
                loads = np.bincount(flat, weights.ravel(), minlength=k * self.structure.n).reshape(k, -1)
            rows = storage[dofs]
            first = np.where(coefs != 0.0, rows, self.structure.n).min(axis=(1, 2), initial=self.structure.n)
            for j in range(k):
                yield StepInput(x[j], dofs[j], coefs[j], irr[j], zero_load if loads is None else loads[j],
                                (int(lo[j]), int(hi[j])), moved[j], rows[j], int(first[j]))


def simulate(model: Model, progress: Callable[[float], bool | None] | None = None,
             method: str | None = None) -> Result:
    """Run one case: static start, Newmark-β time stepping, peaks and time histories.

    `progress(fraction)` is called about every 2 % of the run; returning False stops it with
    SimulationCancelled. `method` ('fast' or 'reference') overrides model.solver.method.
    """
    wall_start = _time.perf_counter()
    settings = model.solver
    method = method or settings.method
    structure = build_structure(model)
    train = build_train(model)
    loads = _Loads(model, structure, train)
    newmark = Newmark(settings.time_step, settings.beta, settings.gamma)
    if method == "fast":
        integrator: FastIntegrator | ReferenceIntegrator = FastIntegrator(
            structure, train, newmark, settings.max_contact_iterations, loads.surface)
    else:
        integrator = ReferenceIntegrator(structure, train, newmark, settings.max_contact_iterations)

    n_steps = model.step_count()
    dt = settings.time_step
    recorder = Recorder(model, structure, train, n_steps, integrator.storage)
    inp = loads.at(0.0)
    u_s, u_v, lam, active = static_state(structure, train, inp)
    integrator.start(u_s, u_v)
    recorder.record(0, 0.0, integrator, inp, lam)
    setup_time = _time.perf_counter() - wall_start
    lift_offs = 0
    report_every = max(1, n_steps // 50)
    times = np.arange(1, n_steps + 1) * dt
    for step, inp in enumerate(loads.chunks(times, integrator.storage), start=1):
        t = step * dt
        lam, new_active = integrator.step(inp, active)
        if not math.isfinite(integrator.u.sum()):
            raise SolverError(f"non-finite displacement at t = {t:.4f} s (step {step}): the integration is unstable")
        if new_active is not active:
            lift_offs += int(np.count_nonzero(active & ~new_active & integrator.is_vertical))
            active = new_active
        recorder.record(step, t, integrator, inp, lam)
        if progress is not None and step % report_every == 0 and progress(step / n_steps) is False:
            raise SimulationCancelled(f"cancelled at step {step} of {n_steps}")
    n_s, n_v = structure.n, train.n
    meta = {
        "solver_version": __version__,
        "method": method,
        "dofs": n_s + n_v,
        "dofs_structure": n_s,
        "dofs_vehicles": n_v,
        "contacts": train.contacts.size,
        "steps": n_steps,
        "time_step": dt,
        "duration": n_steps * dt,
        "lift_off_events": lift_offs,
        "max_contact_iterations_used": integrator.iterations_max,
        "contact_iteration_limit_hits": integrator.iteration_limit_hits,
        "contact_grazing_resolutions": integrator.grazing_resolutions,
        "rayleigh_alpha": float(structure.rayleigh[0]),
        "rayleigh_beta": float(structure.rayleigh[1]),
        "rayleigh_fit_frequencies_hz": [float(f) for f in structure.rayleigh_frequencies],
        "static_wheel_load": float(train.static_wheel_load),
        "train_weight": float(train.weight),
    }
    result = recorder.result(meta)
    result.meta["wall_time"] = _time.perf_counter() - wall_start
    result.meta["setup_time"] = setup_time  # model assembly, factorization, flexibility, static start
    return result
