"""The one entry point: simulate(model) -> Result.

Two integrators solve the same equations. The reference path assembles and factorizes the whole
coupled system at every step (plain, obviously right, slow). The fast path factorizes the constant
structural matrix once and treats the moving wheel-rail springs as a low-rank (Woodbury) correction:
with λ the contact forces, (D⁻¹ + Bᵀ A⁻¹ B) λ = Bᵀ A⁻¹ r − ρ, where Bᵀ A⁻¹ B comes from a precomputed
flexibility of the contact DOFs. The contact state (no tension, Eq. 4) is iterated to a fixed point
within every step in both paths.
"""

from __future__ import annotations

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


class _Coupled:
    """State and contact logic shared by both integrators."""

    def __init__(self, structure: Structure, train: TrainModel, newmark: Newmark, max_iterations: int):
        self.s, self.t, self.nm = structure, train, newmark
        self.max_iterations = max_iterations
        c = train.contacts
        self.k = c.stiffness
        self.m = c.size
        self.is_vertical = c.direction == 0
        self.vertical_of = c.vertical_of
        self.bonded = c.bonded
        # Vehicle part of every contact's kinematic vector, in global vehicle DOF numbers.
        self.v_dofs, self.v_coefs = c.vehicle_dofs, c.vehicle_coefs
        self.iterations_max = 0
        self.iteration_limit_hits = 0

    def next_active(self, gap: np.ndarray, active: np.ndarray) -> np.ndarray:
        """Contact state implied by the gaps: a vertical contact is closed while compressed (gap < 0)."""
        vertical = self.bonded | (gap < 0.0)
        closed = np.where(self.is_vertical, vertical, vertical[self.vertical_of])
        return closed

    def vehicle_rhs(self, u_v, v_v, a_v):
        hm, hc = self.nm.history(u_v, v_v, a_v)
        cars, d = self.t.cars, self.t.car_dofs
        if d == 0:
            return np.zeros(0)
        return self.t.gravity + (
            np.einsum("cij,cj->ci", self.t.M, hm.reshape(cars, d)) + np.einsum("cij,cj->ci", self.t.C, hc.reshape(cars, d))
        ).ravel()

    def structure_rhs(self, load, u_s, v_s, a_s):
        hm, hc = self.nm.history(u_s, v_s, a_s)
        return load + self.s.M @ hm + self.s.C @ hc


def _vehicle_block(train: TrainModel, a0: float, a1: float) -> np.ndarray:
    return train.K + a0 * train.M + a1 * train.C


class FastIntegrator(_Coupled):
    """Factorize the structure once; contacts enter as a small dense correction each step."""

    def __init__(self, structure: Structure, train: TrainModel, newmark: Newmark, max_iterations: int,
                 surface: SurfaceMap):
        super().__init__(structure, train, newmark, max_iterations)
        nm = newmark
        self.lu = BandedCholesky(structure.K + nm.a0 * structure.M + nm.a1 * structure.C)
        cdofs = surface.contact_dofs()
        self.local = np.zeros(structure.n, int)
        self.local[cdofs] = np.arange(cdofs.size)
        # Flexibility of the effective structural matrix on the DOFs wheels can touch (n_c × n_c).
        unit = np.zeros((structure.n, cdofs.size))
        unit[cdofs, np.arange(cdofs.size)] = 1.0
        self.F = np.ascontiguousarray(self.lu.solve(unit)[cdofs])
        del unit
        # Vehicle: dense inverse per car, then the constant vehicle part of Bᵀ A⁻¹ B and A_v⁻¹ B_v.
        self.n_v = train.n
        if train.car_dofs:
            self.Av_inv = np.linalg.inv(_vehicle_block(train, nm.a0, nm.a1))
            Bv = np.zeros((self.n_v, self.m))
            np.add.at(Bv, (self.v_dofs, np.arange(self.m)[:, None]), self.v_coefs)
            d = train.car_dofs
            Gv = np.einsum("cij,cjm->cim", self.Av_inv, Bv.reshape(train.cars, d, self.m)).reshape(self.n_v, self.m)
            self.Gv, self.Hv = Gv, Bv.T @ Gv
        else:
            self.Av_inv = np.zeros((train.cars, 0, 0))
            self.Gv, self.Hv = np.zeros((0, self.m)), np.zeros((self.m, self.m))
        # F gathered on the current contact DOFs, laid out G[a, i, b, j] = F[dof a of contact i, dof b of j]
        # so that the contraction with the coefficients is two fast einsums. Only contacts that moved to
        # another element since the last step have their rows and columns renewed.
        w = surface.width
        self._loc = np.full((self.m, w), -1)
        self._G = np.zeros((w, self.m, w, self.m))
        self.MC = sp.hstack([structure.M, structure.C]).tocsr()
        self.MCv = np.concatenate([train.M, train.C], axis=2) if train.car_dofs else None

    def _structure_flexibility(self, dofs: np.ndarray, coefs: np.ndarray) -> np.ndarray:
        """B_sᵀ A_s⁻¹ B_s (m × m): structural flexibility between the contact points."""
        loc = np.where(coefs != 0.0, self.local[dofs], 0)
        changed = np.flatnonzero(np.any(loc != self._loc, axis=1))
        if changed.size:
            block = self.F[loc[changed][:, :, None, None], loc.T[None, None, :, :]]  # [i, a, b, j]
            self._G[:, changed, :, :] = block.transpose(1, 0, 2, 3)
            self._G[:, :, :, changed] = block.transpose(2, 3, 1, 0)
            self._loc = loc
        cT = coefs.T
        half = np.einsum("ai,aibj->ibj", cT, self._G)
        return np.einsum("ibj,bj->ij", half, cT)

    def step(self, inp: StepInput, state: dict, active: np.ndarray):
        nm = self.nm
        hm, hc = nm.history(state["u_s"], state["v_s"], state["a_s"])
        rs = inp.load + self.MC @ np.concatenate([hm, hc])
        x0s = self.lu.solve(rs)
        if self.m == 0:
            return x0s, np.zeros(0), np.zeros(0), active
        cars, d = self.t.cars, self.t.car_dofs
        hm, hc = nm.history(state["u_v"], state["v_v"], state["a_v"])
        rv = self.t.gravity + np.einsum(
            "cij,cj->ci", self.MCv, np.concatenate([hm.reshape(cars, d), hc.reshape(cars, d)], axis=1)).ravel()
        x0v = np.einsum("cij,cj->ci", self.Av_inv, rv.reshape(cars, d)).ravel()
        g0 = (self.v_coefs * x0v[self.v_dofs]).sum(1) - (inp.coefs * x0s[inp.dofs]).sum(1) - inp.irregularity
        H = self._structure_flexibility(inp.dofs, inp.coefs)
        H += self.Hv
        lam = np.zeros(self.m)
        for iteration in range(1, self.max_iterations + 1):
            all_active = bool(active.all())
            act = None if all_active else np.flatnonzero(active)
            lam[:] = 0.0
            if all_active or act.size:
                S = H.copy() if all_active else H[np.ix_(act, act)]
                S.flat[:: S.shape[0] + 1] += 1.0 / (self.k if all_active else self.k[act])
                _, lam_act, info = lapack.dposv(S, g0 if all_active else g0[act])
                if info != 0:
                    raise SolverError(f"contact system not positive definite (LAPACK dposv info = {info})")
                if all_active:
                    lam[:] = lam_act
                else:
                    lam[act] = lam_act
            gap = g0 - H @ lam
            new_active = self.next_active(gap, active)
            if np.array_equal(new_active, active):
                break
            active = new_active
        else:
            self.iteration_limit_hits += 1
        self.iterations_max = max(self.iterations_max, iteration)
        force = np.bincount(inp.dofs.ravel(), (inp.coefs * lam[:, None]).ravel(), minlength=self.s.n)
        xs = self.lu.solve(rs + force)
        xv = x0v - self.Gv @ lam
        return xs, xv, lam, active


class ReferenceIntegrator(_Coupled):
    """Assemble and factorize the full coupled system at every step (and every contact iteration)."""

    def __init__(self, structure: Structure, train: TrainModel, newmark: Newmark, max_iterations: int):
        super().__init__(structure, train, newmark, max_iterations)
        nm = newmark
        A_s = structure.K + nm.a0 * structure.M + nm.a1 * structure.C
        A_v = sp.block_diag(list(_vehicle_block(train, nm.a0, nm.a1)), format="csc") if train.car_dofs else None
        self.A = sp.block_diag([A_s, A_v], format="csc") if A_v is not None else A_s.tocsc()
        self.n_s = structure.n

    def contact_vectors(self, inp: StepInput):
        """Full kinematic vectors B (n × m) of all contacts: gap = Bᵀ x − ρ."""
        m, w = inp.dofs.shape
        rows = np.concatenate([inp.dofs.ravel(), (self.n_s + self.v_dofs).ravel()])
        cols = np.concatenate([np.repeat(np.arange(m), w), np.repeat(np.arange(m), 2)])
        vals = np.concatenate([-inp.coefs.ravel(), self.v_coefs.ravel()])
        return sp.csc_matrix((vals, (rows, cols)), shape=(self.A.shape[0], m))

    def step(self, inp: StepInput, state: dict, active: np.ndarray):
        rs = self.structure_rhs(inp.load, state["u_s"], state["v_s"], state["a_s"])
        rv = self.vehicle_rhs(state["u_v"], state["v_v"], state["a_v"])
        r = np.concatenate([rs, rv])
        B = self.contact_vectors(inp)
        lam = np.zeros(self.m)
        for iteration in range(1, self.max_iterations + 1):
            D = sp.diags(np.where(active, self.k, 0.0))
            x = spla.splu((self.A + B @ D @ B.T).tocsc()).solve(r + B @ (D @ inp.irregularity))
            gap = B.T @ x - inp.irregularity
            lam = np.where(active, self.k * gap, 0.0)
            new_active = self.next_active(gap, active)
            if np.array_equal(new_active, active):
                break
            active = new_active
        else:
            self.iteration_limit_hits += 1
        self.iterations_max = max(self.iterations_max, iteration)
        return x[: self.n_s], x[self.n_s :], lam, active


def static_state(structure: Structure, train: TrainModel, inp: StepInput, max_iterations: int = 50):
    """Static equilibrium of the coupled system under gravity (and moving forces) at one train position."""
    K_v = sp.block_diag(list(train.K), format="csc") if train.car_dofs else None
    K = sp.block_diag([structure.K, K_v], format="csc") if K_v is not None else structure.K.tocsc()
    solver = ReferenceIntegrator.__new__(ReferenceIntegrator)
    _Coupled.__init__(solver, structure, train, Newmark(1.0), max_iterations)
    solver.A, solver.n_s = K, structure.n
    r = np.concatenate([inp.load, train.gravity])
    active = np.ones(train.contacts.size, bool)
    if train.contacts.size == 0:
        return spla.spsolve(K, r), np.zeros(0), np.zeros(0), active
    B = solver.contact_vectors(inp)
    for _ in range(max_iterations):
        D = sp.diags(np.where(active, solver.k, 0.0))
        x = spla.spsolve((K + B @ D @ B.T).tocsc(), r + B @ (D @ inp.irregularity))
        gap = B.T @ x - inp.irregularity
        new_active = solver.next_active(gap, active)
        if np.array_equal(new_active, active):
            break
        active = new_active
    lam = np.where(active, solver.k * gap, 0.0)
    return x[: structure.n], x[structure.n :], lam, active


class _Loads:
    """Builds the StepInput for a train position (contacts, irregularity, moving forces)."""

    def __init__(self, model: Model, structure: Structure, train: TrainModel):
        self.model, self.structure, self.train = model, structure, train
        c = train.contacts
        self.surface = SurfaceMap(structure, c.side)
        half = model.train.vehicle.contact_half_distance if isinstance(model.train.vehicle, RailCar) else 0.7465
        self.profile = build_profile(model, half)
        self.x_start = model.section()[0]
        # Moving forces: each axle load split equally between the two wheels at ±e.
        n_axles = train.moving_loads.size
        self.force_x_offset = np.repeat(train.moving_offsets, 2)
        self.force_side = np.tile([0, 1], n_axles)
        self.force_y = np.tile([half, -half], n_axles)
        self.force_value = np.repeat(train.moving_loads / 2.0, 2)

    def at(self, t: float) -> StepInput:
        return next(self.chunks(np.array([t])))

    def chunks(self, times: np.ndarray, size: int = 256):
        """StepInputs for a sequence of times, computed vectorized over blocks of `size` steps."""
        c = self.train.contacts
        m = c.size
        zero_load = np.zeros(self.structure.n)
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
            for j in range(k):
                yield StepInput(x[j], dofs[j], coefs[j], irr[j], zero_load if loads is None else loads[j])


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
    recorder = Recorder(model, structure, train, n_steps)
    inp = loads.at(0.0)
    u_s, u_v, lam, active = static_state(structure, train, inp)
    n_s, n_v = structure.n, train.n
    state = {"u_s": u_s, "v_s": np.zeros(n_s), "a_s": np.zeros(n_s),
             "u_v": u_v, "v_v": np.zeros(n_v), "a_v": np.zeros(n_v)}
    recorder.record(0, 0.0, state, inp, lam)
    lift_offs = 0
    report_every = max(1, n_steps // 50)
    times = np.arange(1, n_steps + 1) * dt
    for step, inp in enumerate(loads.chunks(times), start=1):
        t = step * dt
        xs, xv, lam, new_active = integrator.step(inp, state, active)
        if not (np.isfinite(xs).all() and np.isfinite(xv).all()):
            raise SolverError(f"non-finite displacement at t = {t:.4f} s (step {step}): the integration is unstable")
        lift_offs += int(np.count_nonzero(active & ~new_active & integrator.is_vertical))
        active = new_active
        v_s, a_s = newmark.update(xs, state["u_s"], state["v_s"], state["a_s"])
        v_v, a_v = newmark.update(xv, state["u_v"], state["v_v"], state["a_v"])
        state = {"u_s": xs, "v_s": v_s, "a_s": a_s, "u_v": xv, "v_v": v_v, "a_v": a_v}
        recorder.record(step, t, state, inp, lam)
        if progress is not None and step % report_every == 0 and progress(step / n_steps) is False:
            raise SimulationCancelled(f"cancelled at step {step} of {n_steps}")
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
        "rayleigh_alpha": float(structure.rayleigh[0]),
        "rayleigh_beta": float(structure.rayleigh[1]),
        "rayleigh_fit_frequencies_hz": [float(f) for f in structure.rayleigh_frequencies],
        "static_wheel_load": float(train.static_wheel_load),
        "train_weight": float(train.weight),
    }
    result = recorder.result(meta)
    result.meta["wall_time"] = _time.perf_counter() - wall_start
    return result
