"""Where each wheel touches the structure at a given train position: the moving part of the model.

For every contact this gives the structural DOFs and interpolation coefficients of the surface point
under the wheel (rail, or bridge deck when there is no track). A wheel beyond the modelled structure
runs on rigid, smooth rail: all its coefficients are zero. Everything here is vectorized over contacts
because it runs once per time step.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import beam
from .structure import GapSupports, Structure, clean
from .vehicle import Contacts


class SurfaceMap:
    """Maps contact points (x, side, direction, lateral position) to structural DOFs and coefficients.

    The surface is one set of elements along x (both rails share one mesh; a multi-span deck is its
    spans' elements in a row), with one DOF table per line: left rail, right rail, or the deck.
    """

    def __init__(self, structure: Structure, sides: np.ndarray):
        self.structure = structure
        lines = list(structure.rails.values()) if structure.rails else structure.spans
        self.is_deck = not structure.rails
        if self.is_deck:
            # The deck: the spans' elements in a row, one line.
            self.x_start = np.concatenate([s.x_start for s in lines])
            self.length = np.concatenate([s.length for s in lines])
            self.dof_a = np.concatenate([s.node_dofs[:-1] for s in lines])[None]
            self.dof_b = np.concatenate([s.node_dofs[1:] for s in lines])[None]
        else:
            self.x_start, self.length = lines[0].x_start, lines[0].length
            self.dof_a = np.stack([s.node_dofs[:-1] for s in lines])
            self.dof_b = np.stack([s.node_dofs[1:] for s in lines])
        self.x_end = float(self.x_start[-1] + self.length[-1])
        self.centre_contacts = bool(structure.rails) and bool(np.any(sides == 2))
        per_line = 6 if self.is_deck else 4
        self.width = per_line * (2 if self.centre_contacts else 1)
        # The node DOFs wheels can touch, by plane: vertical (v, v'), lateral (w, w'), and the deck's torsion.
        self._planes = [[beam.V, beam.DV], [beam.W, beam.DW]] + ([[beam.TX]] if self.is_deck else [])
        self._touchable = [dof for plane in self._planes for dof in plane]
        if not self.is_deck:
            # DOFs of a contact in element e of a line, by plane (vertical, lateral): (v1, v1', v2, v2').
            self._plane_dofs = np.stack([np.concatenate([self.dof_a[:, :, cols], self.dof_b[:, :, cols]], axis=2)
                                         for cols in self._planes], axis=1)
            # The same, cleaned once (structure.clean: restrained DOFs as DOF 0), with the 0/1 factor that zeroes
            # their coefficients: a step then needs one gather and one product.
            dofs, free = clean(self._plane_dofs, np.ones(self._plane_dofs.shape))
            self._clean_dofs, self._free = dofs.reshape(-1, 4), free.reshape(-1, 4)  # row (line·2 + plane)·n_el + el

    def vectors(self, x: np.ndarray, side: np.ndarray, direction: np.ndarray, lateral_position: np.ndarray):
        """Structural DOFs and coefficients (m, width) of the surface motion under each contact."""
        x = np.asarray(x, float)
        inside = (x >= self.x_start[0] - 1e-9) & (x <= self.x_end + 1e-9)
        if self.is_deck:
            # Wheels directly on the deck (no track): the rigid cross-section kinematics of Deck.point.
            dofs, coefs = np.zeros((x.size, self.width), int), np.zeros((x.size, self.width))
            for code, plane in ((0, "v"), (1, "w")):
                sel = direction == code
                if sel.any():
                    dofs[sel], coefs[sel] = self.structure.deck.point(x[sel], lateral_position[sel], plane)
            return dofs, coefs * inside[:, None]
        el = np.clip(np.searchsorted(self.x_start, x, side="right") - 1, 0, self.x_start.size - 1)
        length = np.take(self.length, el)
        xi = np.clip((x - np.take(self.x_start, el)) / length, 0.0, 1.0)
        shape = beam.hermite(xi, length)
        if not inside.all():  # usually every wheel of a chunk is on the structure: no product needed
            np.multiply(shape, inside[:, None], out=shape)  # (the boolean-mask assignment measured 1.4× slower)
        plane = np.minimum(direction, 1)
        if not self.centre_contacts:  # one line per contact: its own rail
            row = (np.minimum(side, 1) * 2 + plane) * self.x_start.size + el  # np.take: a fraction of a 3-index gather
            return np.take(self._clean_dofs, row, axis=0), shape * np.take(self._free, row, axis=0)
        parts_d, parts_c = [], []
        # Centre contacts: both rails at half weight (others on their own rail only).
        for line in (0, 1):
            weight = np.where(side == 2, 0.5, (side == line) * 1.0)
            parts_d.append(self._plane_dofs[line, plane, el])
            parts_c.append(shape * weight[:, None])
        return clean(np.concatenate(parts_d, axis=1), np.concatenate(parts_c, axis=1))

    def entry_dofs(self) -> np.ndarray:
        """The DOFs wheels can touch at the first node of every line (where trains enter the structure)."""
        dofs = np.concatenate([self.dof_a[:, 0, self._touchable].ravel(), self.dof_b[:, 0, self._touchable].ravel()])
        return np.unique(dofs[dofs >= 0])

    def contact_dofs(self) -> np.ndarray:
        """Every structural DOF that any contact can touch (the support of the contact flexibility), ordered
        by line, plane and node: the DOFs of one contact lie close together (memory locality of the
        flexibility gathers)."""
        nodes = np.concatenate([self.dof_a, self.dof_b[:, -1:]], axis=1)  # (lines, nodes, NODE_DOFS)
        dofs = np.concatenate([nodes[line][:, comps].ravel() for line in range(nodes.shape[0])
                               for comps in self._planes])
        dofs = dofs[dofs >= 0]
        _, first = np.unique(dofs, return_index=True)
        return dofs[np.sort(first)]


def point_probe(structure: Structure, x: float, side: str | None, plane: str):
    """DOFs and coefficients of one measuring point: a rail (side 'left'/'right') or the girder axis (None)."""
    xs = np.array([x], float)
    if side is not None:
        return structure.rail_point(side, xs, plane)
    # The girder axis (torsion centre): bending only, no torsion arm.
    span_starts = np.array([sp.x_start[0] for sp in structure.spans])
    span = structure.spans[int(np.clip(np.searchsorted(span_starts, x, side="right") - 1, 0, len(span_starts) - 1))]
    return clean(*span.bending(xs, plane))


@dataclass
class ContactSet(Contacts):
    """The contacts of a run: the wheels' (first `wheels` of them) and the no-tension supports of voided sleepers
    (GapSupports), which are contacts at fixed DOFs with a zero vehicle part. All are solved by the same
    no-tension iteration. A support's force includes its dashpot: λ = k s + c ṡ (see docs/model.md, 'Gap law')."""

    damping: np.ndarray = field(default_factory=lambda: np.zeros(0))  # N·s/m (zero for the wheels)
    wheels: int = 0  # the wheel contacts are 0:wheels, the supports wheels:

    @property
    def supports(self) -> slice:
        return slice(self.wheels, self.size)

    def wheel_contacts(self) -> Contacts:
        """The wheel contacts alone (what the vehicle built)."""
        w = slice(0, self.wheels)
        return Contacts(self.offset[w], self.lateral_position[w], self.side[w], self.direction[w],
                        self.vehicle_dofs[w], self.vehicle_coefs[w], self.stiffness[w], self.bonded[w],
                        self.vertical_of[w], self.wheel[w], self.car[w])

    def effective(self, a1: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per contact for a Newmark step with constant a1 = γ/(β Δt): the stiffness k + a1 c of spring and
        dashpot, the factor k/(k + a1 c) on the gap offset ρ, and the share c/(k + a1 c) of the history vector q
        (v_{n+1} = a1 u_{n+1} − q_n) in it: ρ_eff = (k ρ − c coefs·q)/(k + a1 c)."""
        k_eff = self.stiffness + a1 * self.damping
        return k_eff, self.stiffness / k_eff, self.damping / k_eff


def with_gap_supports(wheels: Contacts, supports: GapSupports, vehicle_dofs: int) -> ContactSet:
    """The wheel contacts followed by the gap supports. `vehicle_dofs`: 0 when the train has no vehicle DOFs (moving
    forces), so that no contact refers to a vehicle DOF that does not exist."""
    if isinstance(wheels, ContactSet):
        wheels = wheels.wheel_contacts()
    m, n = wheels.size, supports.size
    width = wheels.vehicle_dofs.shape[1] if vehicle_dofs else 0
    index = m + np.arange(n)
    return ContactSet(
        offset=np.concatenate([wheels.offset, np.zeros(n)]),
        lateral_position=np.concatenate([wheels.lateral_position, supports.lateral_position]),
        side=np.concatenate([wheels.side, supports.side]).astype(int),
        direction=np.concatenate([wheels.direction, np.zeros(n, int)]),
        vehicle_dofs=np.concatenate([wheels.vehicle_dofs[:, :width], np.zeros((n, width), int)]).astype(int),
        vehicle_coefs=np.concatenate([wheels.vehicle_coefs[:, :width], np.zeros((n, width))]),
        stiffness=np.concatenate([wheels.stiffness, supports.stiffness]),
        bonded=np.concatenate([wheels.bonded, np.zeros(n, bool)]),
        vertical_of=np.concatenate([wheels.vertical_of, index]).astype(int),
        wheel=np.concatenate([wheels.wheel, np.full(n, -1)]).astype(int),
        car=np.concatenate([wheels.car, np.full(n, -1)]).astype(int),
        damping=np.concatenate([np.zeros(m), supports.damping]),
        wheels=m,
    )


def contact_width(surface: SurfaceMap, structure: Structure) -> int:
    """Entries per contact row: the surface's, or a wider gap support's."""
    return max(surface.width, structure.gap_supports.width if structure.gap_supports.size else 0)


def contact_dofs(surface: SurfaceMap, structure: Structure) -> np.ndarray:
    """The DOFs any contact (wheel or gap support) can touch: the surface's, then the supports' new ones."""
    dofs = surface.contact_dofs()
    supports = structure.gap_supports
    if not supports.size:
        return dofs
    extra = supports.dofs[supports.coefs != 0]
    extra = extra[~np.isin(extra, dofs)]
    _, first = np.unique(extra, return_index=True)
    return np.concatenate([dofs, extra[np.sort(first)]])
