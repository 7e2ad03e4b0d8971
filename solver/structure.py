"""Bridge and track: beam lines, discrete rail supports, and the assembled structural matrices.

The structure (bridge spans + left rail + right rail) has constant M, C, K. Everything that moves
(the wheels) is handled in contact.py; everything here is built once per case.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from . import beam
from .model import Model, sleeper_position
from .timestep import rail_elements


@dataclass
class BeamLine:
    """A chain of beam elements along x (one rail, or one bridge span), with global DOF numbers."""

    x_start: np.ndarray  # (n_el,) element start coordinates, m
    length: np.ndarray  # (n_el,) element lengths, m
    node_dofs: np.ndarray  # (n_el + 1, 6) global DOF number of every node DOF (-1 = restrained)

    @property
    def x_end(self) -> float:
        return float(self.x_start[-1] + self.length[-1])

    @property
    def node_x(self) -> np.ndarray:
        return np.append(self.x_start, self.x_end)

    def locate(self, x: np.ndarray):
        """Element index, local coordinate in [0, 1] and an on-line mask for points x."""
        x = np.asarray(x, float)
        inside = (x >= self.x_start[0] - 1e-9) & (x <= self.x_end + 1e-9)
        element = np.clip(np.searchsorted(self.x_start, x, side="right") - 1, 0, self.x_start.size - 1)
        xi = np.clip((x - self.x_start[element]) / self.length[element], 0.0, 1.0)
        return element, xi, inside

    def bending(self, x: np.ndarray, plane: str):
        """DOFs and coefficients (n, 4) that interpolate v (plane 'v') or w (plane 'w') at x."""
        element, xi, inside = self.locate(x)
        comp, slope = (beam.V, beam.DV) if plane == "v" else (beam.W, beam.DW)
        a, b = self.node_dofs[element], self.node_dofs[element + 1]
        dofs = np.stack([a[:, comp], a[:, slope], b[:, comp], b[:, slope]], axis=-1)
        coefs = beam.hermite(xi, self.length[element]) * inside[:, None]
        return dofs, coefs

    def torsion(self, x: np.ndarray):
        """DOFs and coefficients (n, 2) that interpolate the torsion angle θx at x."""
        element, xi, inside = self.locate(x)
        dofs = np.stack([self.node_dofs[element, beam.TX], self.node_dofs[element + 1, beam.TX]], axis=-1)
        return dofs, beam.linear(xi) * inside[:, None]


def clean(dofs: np.ndarray, coefs: np.ndarray):
    """Map restrained DOFs (-1) to DOF 0 with a zero coefficient, so the pair can be used in gathers."""
    restrained = dofs < 0
    return np.where(restrained, 0, dofs), np.where(restrained, 0.0, coefs)


@dataclass
class Deck:
    """The bridge seen from above: where a point (x, lateral offset y, height h_b) moves with the girder."""

    spans: list[BeamLine]
    height: float  # h_b: deck above torsion centre, m

    def _span_of(self, x: np.ndarray) -> np.ndarray:
        starts = np.array([s.x_start[0] for s in self.spans])
        return np.clip(np.searchsorted(starts, x, side="right") - 1, 0, len(self.spans) - 1)

    def point(self, x: np.ndarray, y: np.ndarray | float, direction: str):
        """DOFs and coefficients (n, 6) of the vertical ('v') or lateral ('w') motion of deck point (x, y).

        Rigid cross-section kinematics: a point at lateral offset y (left positive) and height h_b above
        the torsion centre moves vertically by v + y·θx and laterally by w − h_b·θx.
        """
        x = np.atleast_1d(np.asarray(x, float))
        y = np.broadcast_to(np.asarray(y, float), x.shape)
        dofs = np.zeros((x.size, 6), int)
        coefs = np.zeros((x.size, 6))
        span_index = self._span_of(x)
        for i, span in enumerate(self.spans):
            sel = span_index == i
            if not sel.any():
                continue
            b_dofs, b_coefs = span.bending(x[sel], direction)
            t_dofs, t_coefs = span.torsion(x[sel])
            arm = y[sel][:, None] if direction == "v" else -self.height
            dofs[sel] = np.concatenate([b_dofs, t_dofs], axis=1)
            coefs[sel] = np.concatenate([b_coefs, arm * t_coefs], axis=1)
        return clean(dofs, coefs)


@dataclass
class GapSupports:
    """Supports of voided sleepers with a gap: no-tension spring–dashpots at fixed DOFs, solved as contacts.

    The separation of support i is s = gap_i + b_i·u (b the kinematic vector of the upper part's downward
    approach: sleeper − ballast, or rail − deck/ground); it pushes (force k s + c ṡ < 0) once s < 0 and never pulls.
    In the contact convention (gap = −coefs·u − ρ, vehicle part zero): coefs = −b and ρ = −gap.
    """

    dofs: np.ndarray  # (n, w) structural DOFs
    coefs: np.ndarray  # (n, w) contact coefficients, −b
    stiffness: np.ndarray  # (n,) N/m once closed
    damping: np.ndarray  # (n,) N·s/m once closed
    gap: np.ndarray  # (n,) clearance in the unloaded track, m
    x: np.ndarray  # (n,) sleeper position, m
    side: np.ndarray  # (n,) 0 left rail seat, 1 right
    lateral_position: np.ndarray  # (n,) y of the rail seat, m
    void: np.ndarray  # (n,) index into model.unsupported_sleepers
    sleeper: np.ndarray  # (n,) sleeper index (into Structure.sleeper_x)

    @property
    def size(self) -> int:
        return int(self.gap.size)

    @property
    def width(self) -> int:
        return int(self.dofs.shape[1])


def _no_gap_supports() -> GapSupports:
    z, zi = np.zeros(0), np.zeros(0, np.int64)
    return GapSupports(np.zeros((0, 1), np.int64), np.zeros((0, 1)), z, z, z, z, zi, z, zi, zi)


@dataclass
class SpringGroup:
    """Springs of one kind, one row per rail seat (row side·n_sleepers + sleeper): kinematic vectors b (the
    elongation is b·u, positive when the upper part moves up relative to the lower one), stiffness, damping."""

    dofs: np.ndarray
    coefs: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray


@dataclass
class Structure:
    """Assembled bridge + track: constant sparse M, C, K over the free structural DOFs."""

    n: int
    M: sp.csc_matrix
    C: sp.csc_matrix
    K: sp.csc_matrix
    spans: list[BeamLine]
    rails: dict[str, BeamLine]  # "left", "right"; empty without a track
    deck: Deck | None
    rail_offset: float
    sleeper_x: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rayleigh: tuple[float, float] = (0.0, 0.0)
    rayleigh_frequencies: tuple[float, float] = (0.0, 0.0)
    track_kind: str = "direct_fastening"
    # Vertical support springs by kind, for the metrics: direct fastening 'rail_seat'; ballasted 'pad',
    # 'ballast' (sleeper–ballast), 'foundation' (ballast–subgrade or deck).
    springs: dict[str, SpringGroup] = field(default_factory=dict)
    sleeper_dofs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))  # (sleepers, 2) rail seats
    ballast_dofs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))  # (sleepers, 2)
    gap_supports: GapSupports = field(default_factory=_no_gap_supports)

    def rail_point(self, side: str, x: np.ndarray, direction: str):
        """DOFs and coefficients (n, 4) of the rail's vertical ('v') or lateral ('w') motion at x."""
        return clean(*self.rails[side].bending(np.atleast_1d(np.asarray(x, float)), direction))


class _Numbering:
    """Hands out global DOF numbers, node by node, and remembers which DOFs are restrained."""

    def __init__(self) -> None:
        self.count = 0

    def nodes(self, n_nodes: int, restrained: np.ndarray) -> np.ndarray:
        """Node DOF table (n_nodes, 6) with -1 where restrained[node, dof] is True."""
        table = -np.ones((n_nodes, beam.NODE_DOFS), int)
        free = ~restrained
        table[free] = self.count + np.arange(free.sum())
        self.count += int(free.sum())
        return table

    def block(self, count: int) -> np.ndarray:
        """`count` consecutive DOF numbers (DOFs that are not beam nodes: sleepers, ballast blocks)."""
        dofs = self.count + np.arange(count)
        self.count += count
        return dofs


def _assemble_elements(line: BeamLine, Ke: np.ndarray, Me: np.ndarray, rows: list, cols: list, kv: list, mv: list):
    """Append the COO triplets of all elements of a beam line (restrained DOFs dropped)."""
    dofs = np.concatenate([line.node_dofs[:-1], line.node_dofs[1:]], axis=1)  # (n_el, 12)
    r = np.broadcast_to(dofs[:, :, None], Ke.shape)
    c = np.broadcast_to(dofs[:, None, :], Ke.shape)
    keep = (r >= 0) & (c >= 0)
    rows.append(r[keep])
    cols.append(c[keep])
    kv.append(Ke[keep])
    mv.append(Me[keep])


def _spring_matrix(n: int, dofs: np.ndarray, coefs: np.ndarray, values: np.ndarray) -> sp.csc_matrix:
    """Σ value · b bᵀ for springs whose kinematic vectors b have the given DOFs and coefficients (m, w)."""
    r = np.broadcast_to(dofs[:, :, None], (*dofs.shape, dofs.shape[1]))
    c = np.broadcast_to(dofs[:, None, :], r.shape)
    v = values[:, None, None] * coefs[:, :, None] * coefs[:, None, :]
    return sp.coo_matrix((v.ravel(), (r.ravel(), c.ravel())), shape=(n, n)).tocsc()


def _bridge_spans(model: Model, numbering: _Numbering) -> list[BeamLine]:
    bridge = model.bridge
    if bridge is None:
        return []
    spans = []
    x0 = bridge.start
    for span_length in bridge.spans:
        n_el = max(1, round(span_length / bridge.element_length))
        restrained = np.zeros((n_el + 1, beam.NODE_DOFS), bool)
        # Simply supported for both bending planes and torsion at both bearings; axially fixed at the left one.
        restrained[0, [beam.V, beam.W, beam.TX, beam.U]] = True
        restrained[-1, [beam.V, beam.W, beam.TX]] = True
        lengths = np.full(n_el, span_length / n_el)
        spans.append(BeamLine(x0 + np.arange(n_el) * lengths[0], lengths, numbering.nodes(n_el + 1, restrained)))
        x0 += span_length
    return spans


def _rails(model: Model, numbering: _Numbering) -> tuple[dict[str, BeamLine], np.ndarray]:
    track = model.track
    if track is None:
        return {}, np.zeros(0)
    s = track.sleeper_spacing
    first, last = int(np.ceil(track.x_min / s - 1e-9)), int(np.floor(track.x_max / s + 1e-9))
    sleeper_x = np.arange(first, last + 1) * s
    # Graded mesh (timestep.rail_elements): finest near the rail probes, finer in the section of interest and its
    # margins, coarse in the rest of the lead-in and lead-out (where the rail only carries the train in and out).
    bay_start = sleeper_x[:-1]
    per_bay = rail_elements(model, bay_start)
    h = np.repeat(s / per_bay, per_bay)
    n_el = h.size
    x_start = np.repeat(bay_start, per_bay) + (np.arange(n_el) - np.repeat(np.cumsum(per_bay) - per_bay, per_bay)) * h
    restrained = np.zeros((n_el + 1, beam.NODE_DOFS), bool)
    # Rail axial and torsional DOFs carry no load in this model (no longitudinal or twisting forces): restrained.
    restrained[:, [beam.U, beam.TX]] = True
    if track.rail_ends == "clamped":
        # The rails continue as the rigid rail beyond the model: a wheel crosses the joint without a jump.
        restrained[[0, -1]] = True
    rails = {
        side: BeamLine(x_start, h, numbering.nodes(n_el + 1, restrained)) for side in ("left", "right")
    }
    return rails, sleeper_x


@dataclass
class _SeatState:
    """What the unsupported_sleepers do to every rail seat: stiffness factors and the seats with a gap."""

    vertical: dict[str, np.ndarray]  # side -> (sleepers,) factor on the vertical support below the rail seat
    lateral: dict[str, np.ndarray]
    gaps: list[tuple[int, int, float, float, int]]  # (sleeper, side 0/1, gap m, fraction once closed, void index)


def _seat_state(model: Model, sleeper_x: np.ndarray) -> _SeatState:
    track = model.track
    assert track is not None
    n_s = sleeper_x.size
    vertical = {"left": np.ones(n_s), "right": np.ones(n_s)}
    lateral = {"left": np.ones(n_s), "right": np.ones(n_s)}
    gaps = []
    for void, sleeper in enumerate(model.unsupported_sleepers):
        i = int(np.argmin(np.abs(sleeper_x - sleeper_position(track, sleeper))))
        sides = ("left", "right") if sleeper.side == "both" else (sleeper.side,)
        for side in sides:
            if sleeper.gap is not None:
                # The linear support goes; a no-tension support with the gap takes its place (GapSupports).
                vertical[side][i] = 0.0
                gaps.append((i, 0 if side == "left" else 1, sleeper.gap, sleeper.residual_fraction, void))
            else:
                vertical[side][i] = min(vertical[side][i], sleeper.residual_fraction)
            if sleeper.remove_lateral:
                lateral[side][i] = min(lateral[side][i], sleeper.residual_fraction)
    return _SeatState(vertical, lateral, gaps)


def _on_bridge(model: Model, deck: Deck | None, sleeper_x: np.ndarray) -> np.ndarray:
    if deck is None or model.bridge is None:
        return np.zeros(sleeper_x.size, bool)
    return (sleeper_x >= model.bridge.start - 1e-9) & (sleeper_x <= model.bridge.end + 1e-9)


def _deck_points(deck: Deck | None, on_bridge: np.ndarray, x: np.ndarray, y: float, direction: str):
    """DOFs and coefficients (n, 6) of deck point (x, y) where on the bridge; zero (fixed ground) elsewhere."""
    dofs, coefs = np.zeros((x.size, 6), int), np.zeros((x.size, 6))
    if on_bridge.any():
        dofs[on_bridge], coefs[on_bridge] = deck.point(x[on_bridge], y, direction)  # type: ignore[union-attr]
    return dofs, coefs


def _support_springs(model: Model, rails: dict[str, BeamLine], deck: Deck | None, sleeper_x: np.ndarray,
                     seats: _SeatState):
    """Kinematic vectors, stiffness and damping of every rail support (per rail, per sleeper, per direction)."""
    track = model.track
    assert track is not None
    support = track.support
    all_dofs, all_coefs, all_k, all_c = [], [], [], []
    on_bridge = _on_bridge(model, deck, sleeper_x)
    for side, y in (("left", track.rail_offset), ("right", -track.rail_offset)):
        for direction, k, c, factor in (
            ("v", support.vertical_stiffness, support.vertical_damping, seats.vertical[side]),
            ("w", support.lateral_stiffness, support.lateral_damping, seats.lateral[side]),
        ):
            r_dofs, r_coefs = clean(*rails[side].bending(sleeper_x, direction))
            # Relative motion rail − deck point (or rail − ground on the subgrade): 4 rail + 6 deck entries.
            d_dofs, d_coefs = _deck_points(deck, on_bridge, sleeper_x, y, direction)
            dofs = np.concatenate([r_dofs, d_dofs], axis=1)
            coefs = np.concatenate([r_coefs, -d_coefs], axis=1)
            all_dofs.append(dofs)
            all_coefs.append(coefs)
            all_k.append(k * factor)
            all_c.append(c * factor)
    return np.concatenate(all_dofs), np.concatenate(all_coefs), np.concatenate(all_k), np.concatenate(all_c)


def _vertical_rows(dofs, coefs, k, c, n_s: int) -> SpringGroup:
    """The vertical rows of _support_springs' output (left v, left w, right v, right w), left then right."""
    rows = np.concatenate([np.arange(n_s), 2 * n_s + np.arange(n_s)])
    return SpringGroup(dofs[rows], coefs[rows], k[rows], c[rows])


def _ballasted_layers(model: Model, rails: dict[str, BeamLine], deck: Deck | None, sleeper_x: np.ndarray,
                      seats: _SeatState, numbering: _Numbering):
    """The layers of a ballasted track (Zhai's model, per rail seat): DOFs, spring groups and lumped masses.

    DOFs per sleeper: the vertical motion of its two rail seats (a rigid sleeper's vertical and roll motion in
    rail-seat coordinates) and of the ballast block under each. Springs per rail seat: pad (rail − seat), ballast
    (seat − block), shear (block − next block on the same rail), foundation (block − ground, or − deck point at
    the rail's lateral offset on the bridge); the rail's lateral support stays rail − deck/ground (track.support).
    """
    track = model.track
    assert track is not None
    layers = track.ballast
    n_s = sleeper_x.size
    seat = numbering.block(2 * n_s).reshape(n_s, 2)
    block = numbering.block(2 * n_s).reshape(n_s, 2)
    on_bridge = _on_bridge(model, deck, sleeper_x)
    groups: dict[str, list] = {"pad": [], "ballast": [], "foundation": [], "lateral": [], "shear": []}
    for j, (side, y) in enumerate((("left", track.rail_offset), ("right", -track.rail_offset))):
        r_dofs, r_coefs = clean(*rails[side].bending(sleeper_x, "v"))
        ones = np.ones((n_s, 1))
        groups["pad"].append((np.concatenate([r_dofs, seat[:, j : j + 1]], axis=1),
                              np.concatenate([r_coefs, -ones], axis=1),
                              np.full(n_s, layers.pad_stiffness), np.full(n_s, layers.pad_damping)))
        factor = seats.vertical[side]
        groups["ballast"].append((np.stack([seat[:, j], block[:, j]], axis=1), np.tile([1.0, -1.0], (n_s, 1)),
                                  layers.ballast_stiffness * factor, layers.ballast_damping * factor))
        d_dofs, d_coefs = _deck_points(deck, on_bridge, sleeper_x, y, "v")
        groups["foundation"].append((np.concatenate([block[:, j : j + 1], d_dofs], axis=1),
                                     np.concatenate([ones, -d_coefs], axis=1),
                                     np.where(on_bridge, layers.deck_stiffness, layers.subgrade_stiffness),
                                     np.where(on_bridge, layers.deck_damping, layers.subgrade_damping)))
        groups["shear"].append((np.stack([block[:-1, j], block[1:, j]], axis=1), np.tile([1.0, -1.0], (n_s - 1, 1)),
                                np.full(n_s - 1, layers.ballast_shear_stiffness),
                                np.full(n_s - 1, layers.ballast_shear_damping)))
        w_dofs, w_coefs = clean(*rails[side].bending(sleeper_x, "w"))
        dw_dofs, dw_coefs = _deck_points(deck, on_bridge, sleeper_x, y, "w")
        groups["lateral"].append((np.concatenate([w_dofs, dw_dofs], axis=1), np.concatenate([w_coefs, -dw_coefs], axis=1),
                                  track.support.lateral_stiffness * seats.lateral[side],
                                  track.support.lateral_damping * seats.lateral[side]))
    springs = {name: SpringGroup(*(np.concatenate([part[i] for part in parts]) for i in range(4)))
               for name, parts in groups.items()}
    # Masses: the rigid sleeper m, J in rail-seat coordinates (z = (z_l + z_r)/2, roll = (z_l − z_r)/2f); the blocks.
    f = track.rail_offset
    blocks = block.T.ravel()
    mass_dofs = np.concatenate([seat, seat, np.stack([blocks, blocks], axis=1)])
    mass_coefs = np.concatenate([np.tile([0.5, 0.5], (n_s, 1)), np.tile([0.5 / f, -0.5 / f], (n_s, 1)),
                                 np.tile([1.0, 0.0], (2 * n_s, 1))])
    mass_values = np.concatenate([np.full(n_s, layers.sleeper_mass), np.full(n_s, layers.roll_inertia()),
                                  np.full(2 * n_s, layers.ballast_mass)])
    return seat, block, springs, (mass_dofs, mass_coefs, mass_values)


def _gap_supports(model: Model, structure_springs: dict[str, SpringGroup], seats: _SeatState, sleeper_x: np.ndarray,
                  kind: str) -> GapSupports:
    """The no-tension supports of the seats with a gap: under the sleeper (ballasted) or the rail seat."""
    if not seats.gaps:
        return _no_gap_supports()
    track = model.track
    assert track is not None
    n_s = sleeper_x.size
    group = structure_springs["ballast" if kind == "ballasted" else "rail_seat"]
    sleeper, side, gap, fraction, void = (np.array(v) for v in zip(*seats.gaps, strict=True))
    rows = side * n_s + sleeper
    if kind == "ballasted":
        k0, c0 = track.ballast.ballast_stiffness, track.ballast.ballast_damping
    else:
        k0, c0 = track.support.vertical_stiffness, track.support.vertical_damping
    b_dofs, b_coefs = group.dofs[rows], group.coefs[rows]
    # Keep the nonzero entries only (a rail node has one, a deck point up to six): a narrow contact row.
    width = max(1, int((b_coefs != 0).sum(axis=1).max()))
    dofs, coefs = np.zeros((rows.size, width), np.int64), np.zeros((rows.size, width))
    for r in range(rows.size):
        nz = np.flatnonzero(b_coefs[r])
        dofs[r, : nz.size], coefs[r, : nz.size] = b_dofs[r, nz], -b_coefs[r, nz]
    return GapSupports(dofs, coefs, k0 * fraction.astype(float), c0 * fraction.astype(float), gap.astype(float),
                       sleeper_x[sleeper], side.astype(np.int64),
                       np.where(side == 0, track.rail_offset, -track.rail_offset), void.astype(np.int64),
                       sleeper.astype(np.int64))


def vertical_bending_frequencies(model: Model, count: int = 2) -> list[float]:
    """Beam-theory vertical bending frequencies f_1 ... f_count of the first span, Hz."""
    b = model.bridge
    assert b is not None
    return b.bending_frequencies(b.spans[0], tuple(range(1, count + 1)))


def build_structure(model: Model) -> Structure:
    """Assemble the constant M, C, K of bridge and track for a model."""
    numbering = _Numbering()
    spans = _bridge_spans(model, numbering)
    rails, sleeper_x = _rails(model, numbering)
    seats = _seat_state(model, sleeper_x) if model.track is not None else None
    deck = Deck(spans, model.bridge.torsion_centre_depth) if model.bridge is not None else None
    ballasted = model.track is not None and model.track.kind == "ballasted"
    if ballasted:
        seat, block, layer_springs, masses = _ballasted_layers(model, rails, deck, sleeper_x, seats, numbering)
    n = numbering.count
    rows: list = []
    cols: list = []
    kv: list = []
    mv: list = []
    bridge_rows: list = []
    bridge_cols: list = []
    bridge_k: list = []
    bridge_m: list = []
    if model.bridge is not None:
        b = model.bridge
        for span in spans:
            Ke, Me = beam.element_matrices(
                span.length, b.youngs_modulus, b.youngs_modulus / (2 * (1 + b.poisson_ratio)), b.area,
                b.inertia_vertical, b.inertia_lateral, b.torsion_constant, b.mass_per_length, b.torsional_mass,
            )
            _assemble_elements(span, Ke, Me, bridge_rows, bridge_cols, bridge_k, bridge_m)
    if model.track is not None:
        r = model.track.rail
        for line in rails.values():
            # Axial and torsion DOFs are restrained, so their (placeholder) properties never enter.
            Ke, Me = beam.element_matrices(
                line.length, r.youngs_modulus, r.youngs_modulus / 2.4, 1.0, r.inertia_vertical, r.inertia_lateral,
                1.0, r.mass_per_length, 1.0,
            )
            _assemble_elements(line, Ke, Me, rows, cols, kv, mv)

    def coo(values, r_, c_):
        if not values:
            return sp.csc_matrix((n, n))
        return sp.coo_matrix((np.concatenate(values), (np.concatenate(r_), np.concatenate(c_))), shape=(n, n)).tocsc()

    K_bridge, M_bridge = coo(bridge_k, bridge_rows, bridge_cols), coo(bridge_m, bridge_rows, bridge_cols)
    K = coo(kv, rows, cols) + K_bridge
    M = coo(mv, rows, cols) + M_bridge
    C = sp.csc_matrix((n, n))
    alpha = beta = 0.0
    freqs = (0.0, 0.0)
    if model.bridge is not None and model.bridge.zeta > 0:
        # ζ(ω) = α/(2ω) + βω/2 equals ζ at both fit frequencies and is below it between them.
        f1, f2 = model.bridge.rayleigh_fit_frequencies()
        w1, w2 = 2 * np.pi * f1, 2 * np.pi * f2
        zeta = model.bridge.zeta
        alpha, beta = 2 * zeta * w1 * w2 / (w1 + w2), 2 * zeta / (w1 + w2)
        C = alpha * M_bridge + beta * K_bridge
        freqs = (f1, f2)
    springs: dict[str, SpringGroup] = {}
    extra: dict = {}
    if model.track is not None and not ballasted:
        dofs, coefs, k, c = _support_springs(model, rails, deck, sleeper_x, seats)
        K = K + _spring_matrix(n, dofs, coefs, k)
        C = C + _spring_matrix(n, dofs, coefs, c)
        springs["rail_seat"] = _vertical_rows(dofs, coefs, k, c, sleeper_x.size)
    elif ballasted:
        for group in layer_springs.values():
            K = K + _spring_matrix(n, group.dofs, group.coefs, group.stiffness)
            C = C + _spring_matrix(n, group.dofs, group.coefs, group.damping)
        M = M + _spring_matrix(n, *masses)
        springs = {name: layer_springs[name] for name in ("pad", "ballast", "foundation")}
        extra = {"sleeper_dofs": seat, "ballast_dofs": block}
    if model.track is not None:
        extra["gap_supports"] = _gap_supports(model, springs, seats, sleeper_x, model.track.kind)
    return Structure(
        n=n, M=M.tocsc(), C=C.tocsc(), K=K.tocsc(), spans=spans, rails=rails, deck=deck,
        rail_offset=model.track.rail_offset if model.track is not None else 0.0, sleeper_x=sleeper_x,
        rayleigh=(alpha, beta), rayleigh_frequencies=freqs,
        track_kind=model.track.kind if model.track is not None else "direct_fastening", springs=springs, **extra,
    )
