"""Where each wheel touches the structure at a given train position: the moving part of the model.

For every contact this gives the structural DOFs and interpolation coefficients of the surface point
under the wheel (rail, or bridge deck when there is no track). A wheel beyond the modelled structure
runs on rigid, smooth rail: all its coefficients are zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import beam
from .structure import Structure, clean


@dataclass
class SurfaceMap:
    """Maps contact points (x, side, direction, lateral position) to structural DOFs and coefficients."""

    structure: Structure
    width: int  # coefficients per contact
    centre_contacts: bool  # a sprung mass on a track rides on both rails (half each)

    @classmethod
    def for_structure(cls, structure: Structure, sides: np.ndarray) -> SurfaceMap:
        if structure.rails:
            centre = bool(np.any(sides == 2))
            return cls(structure, 8 if centre else 4, centre)
        return cls(structure, 6, False)

    def vectors(self, x: np.ndarray, side: np.ndarray, direction: np.ndarray, lateral_position: np.ndarray):
        """Structural DOFs and coefficients (m, width) of the surface motion under each contact."""
        m = x.size
        dofs = np.zeros((m, self.width), int)
        coefs = np.zeros((m, self.width))
        s = self.structure
        for d, plane in ((0, "v"), (1, "w")):
            sel_d = direction == d
            if not sel_d.any():
                continue
            if s.rails:
                for k, name in enumerate(("left", "right")):
                    weight = np.where(side == k, 1.0, np.where(side == 2, 0.5, 0.0))
                    sel = sel_d & (weight > 0)
                    if not sel.any():
                        continue
                    r_dofs, r_coefs = s.rail_point(name, x[sel], plane)
                    cols = slice(4 * k, 4 * k + 4) if self.centre_contacts else slice(0, 4)
                    dofs[sel, cols] = r_dofs
                    coefs[sel, cols] = r_coefs * weight[sel, None]
            elif s.deck is not None:
                d_dofs, d_coefs = s.deck.point(x[sel_d], lateral_position[sel_d], plane)
                dofs[sel_d], coefs[sel_d] = d_dofs, d_coefs
        return dofs, coefs

    def contact_dofs(self) -> np.ndarray:
        """Every structural DOF that any contact can touch (the support of the contact flexibility)."""
        s = self.structure
        if s.rails:
            tables = [line.node_dofs[:, [beam.V, beam.DV, beam.W, beam.DW]] for line in s.rails.values()]
        else:
            tables = [line.node_dofs[:, [beam.V, beam.DV, beam.W, beam.DW, beam.TX]] for line in s.spans]
        allowed = np.unique(np.concatenate([t.ravel() for t in tables]))
        return allowed[allowed >= 0]


def point_probe(structure: Structure, x: float, side: str | None, plane: str, y: float = 0.0):
    """DOFs and coefficients of one measuring point: a rail (side 'left'/'right') or the girder axis (None)."""
    xs = np.array([x], float)
    if side is not None:
        return structure.rail_point(side, xs, plane)
    assert structure.deck is not None
    # The girder axis (torsion centre): bending only, no torsion arm.
    span_starts = np.array([sp.x_start[0] for sp in structure.spans])
    span = structure.spans[int(np.clip(np.searchsorted(span_starts, x, side="right") - 1, 0, len(span_starts) - 1))]
    return clean(*span.bending(xs, plane))
