"""The moving load: where every contact and moving force acts at each time step (vectorized over chunks of steps)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .irregularity import build_profile
from .model import Model, RailCar
from .structure import Structure
from .surface import SurfaceMap, contact_width, with_gap_supports
from .vehicle import TrainModel


@dataclass
class LoadChunk:
    """Everything about the moving load that depends on the train position, for k consecutive steps."""

    x: np.ndarray  # (k, m) contact positions, m
    dofs: np.ndarray  # (k, m, w) structural DOFs under each contact (DOF order)
    coefs: np.ndarray  # (k, m, w) interpolation coefficients (zero off the flexible structure)
    irregularity: np.ndarray  # (k, m) rail irregularity at each contact, m
    lo: np.ndarray  # (k,) contacts lo:hi include every contact on the flexible structure
    hi: np.ndarray  # (k,)
    moved: np.ndarray  # (k, m) bool: the contact's DOFs (or which of them it touches) differ from the last step
    force_dofs: np.ndarray  # (k, f, wf) structural DOFs of the moving forces
    force_weights: np.ndarray  # (k, f, wf) their load on those DOFs, N

    @property
    def size(self) -> int:
        return int(self.lo.size)

    def step(self, j: int) -> StepInput:
        return StepInput(self.x[j], self.dofs[j], self.coefs[j], self.irregularity[j], self.force_dofs[j],
                         self.force_weights[j])


@dataclass
class StepInput:
    """The moving load at one time step (see LoadChunk)."""

    x: np.ndarray
    dofs: np.ndarray
    coefs: np.ndarray
    irregularity: np.ndarray
    force_dofs: np.ndarray
    force_weights: np.ndarray

    def load(self, n_s: int) -> np.ndarray:
        """The moving forces as a structural load vector (DOF order), N."""
        return np.bincount(self.force_dofs.ravel(), self.force_weights.ravel(), minlength=n_s)


class MovingLoads:
    """Builds the LoadChunks of a run: contacts, irregularity, moving forces.

    The no-tension supports of voided sleepers with a gap (structure.gap_supports) are contacts too, at fixed
    DOFs: they are appended to the train's contacts here (train.contacts becomes a ContactSet, wheels first), so
    that the static start, both integrators and the recorder see one set of contacts; their rows follow the
    wheels' in every LoadChunk (gap offset ρ = −gap in the irregularity slot).
    """

    def __init__(self, model: Model, structure: Structure, train: TrainModel):
        self.model, self.structure, self.train = model, structure, train
        supports = structure.gap_supports
        if supports.size:
            train.contacts = with_gap_supports(train.contacts, supports, train.n)
        c = train.contacts
        self.wheels = getattr(c, "wheels", c.size)
        self.surface = SurfaceMap(structure, c.side[: self.wheels])
        self.width = contact_width(self.surface, structure)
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
        return next(self.chunks(np.array([t]))).step(0)

    def chunks(self, times: np.ndarray, size: int = 256):
        """LoadChunks for a sequence of times, `size` steps each."""
        c = self.train.contacts
        wheels = slice(0, self.wheels)
        offset, side, direction = c.offset[wheels], c.side[wheels], c.direction[wheels]
        lateral_position = c.lateral_position[wheels]
        supports = self.structure.gap_supports
        n_sup = supports.size
        previous = None
        for start in range(0, times.size, size):
            m = self.wheels
            t = times[start : start + size]
            k = t.size
            lead = self.x_start + self.model.train.speed * t
            x = (lead[:, None] - offset[None, :]).ravel()
            dofs, coefs = self.surface.vectors(x, np.tile(side, k), np.tile(direction, k),
                                               np.tile(lateral_position, k))
            if self.profile is None:
                irr = np.zeros(k * m)
            else:
                irr = self.profile.at(x, np.tile(side, k), np.tile(direction, k))
            x, irr = x.reshape(k, m), irr.reshape(k, m)
            w = self.surface.width
            dofs, coefs = dofs.reshape(k, m, w), coefs.reshape(k, m, w)
            if n_sup:
                # The gap supports after the wheels, every step the same; rows padded to a common width.
                width = self.width
                pad = ((0, 0), (0, 0), (0, width - w))
                s_pad = ((0, 0), (0, width - supports.width))
                s_dofs = np.pad(supports.dofs, s_pad)
                s_coefs = np.pad(supports.coefs, s_pad)
                dofs = np.concatenate([np.pad(dofs, pad), np.broadcast_to(s_dofs, (k, n_sup, width))], axis=1)
                coefs = np.concatenate([np.pad(coefs, pad), np.broadcast_to(s_coefs, (k, n_sup, width))], axis=1)
                x = np.concatenate([x, np.broadcast_to(supports.x, (k, n_sup))], axis=1)
                irr = np.concatenate([irr, np.broadcast_to(-supports.gap, (k, n_sup))], axis=1)
                m = c.size
            # Which contacts moved onto other DOFs since the previous step (all of them at the first step).
            nonzero = coefs != 0.0
            touched = np.where(nonzero, dofs, -1)
            moved = np.empty((k, m), bool)
            moved[0] = True if previous is None else np.any(touched[0] != previous, axis=1)
            moved[1:] = _any_last(touched[1:] != touched[:-1])
            previous = touched[-1]
            # The contacts on the flexible structure: from the first to the last with a nonzero coefficient.
            touching = _any_last(nonzero)
            lo, hi = np.zeros(k, np.int64), np.zeros(k, np.int64)
            if m:
                some = touching.any(axis=1)
                lo[some] = touching[some].argmax(axis=1)
                hi[some] = m - touching[some, ::-1].argmax(axis=1)
            nf = self.force_value.size
            if nf:
                fx = (lead[:, None] - self.force_x_offset[None, :]).ravel()
                # Only forces on the flexible structure load it: a long train (an HSLM-A train is ~400 m) over a
                # short span has most of its forces off it, so interpolate just the ones on it (the others keep
                # zero weights, as the interpolation would give them).
                on = (fx >= self.surface.x_start[0] - 1e-9) & (fx <= self.surface.x_end + 1e-9)
                f_dofs = np.zeros((fx.size, self.surface.width), np.int64)
                f_coefs = np.zeros((fx.size, self.surface.width))
                if on.any():
                    f_dofs[on], f_coefs[on] = self.surface.vectors(fx[on], np.tile(self.force_side, k)[on],
                                                                   np.zeros(int(on.sum()), int),
                                                                   np.tile(self.force_y, k)[on])
                weights = -np.tile(self.force_value, k)[:, None] * f_coefs
                force_dofs, force_weights = f_dofs.reshape(k, nf, -1), weights.reshape(k, nf, -1)
            else:
                force_dofs, force_weights = np.zeros((k, 0, 0), np.int64), np.zeros((k, 0, 0))
            yield LoadChunk(x, np.ascontiguousarray(dofs, dtype=np.int64), np.ascontiguousarray(coefs),
                            np.ascontiguousarray(irr), lo, hi, moved, force_dofs.astype(np.int64), force_weights)


def _any_last(flags: np.ndarray) -> np.ndarray:
    """flags.any(axis=-1) for a short last axis (a contact's 4 to 8 DOFs), as an or over its columns: numpy's
    reduction over a short axis took 0.5 ms per chunk of 256 steps, a third of the chunk's load."""
    out = flags[..., 0].copy()
    for column in range(1, flags.shape[-1]):
        out |= flags[..., column]
    return out
