"""The discretization rules: the rail mesh and the time step follow what the reported metrics count.

The mesh rule's numbers are checked against the beam element itself (the pinned-pinned frequency table) and
against static solutions of the assembled track (the bending a coarse mesh misses under a wheel between nodes);
the time step and the rail band are checked to depend on the rail, not on its mesh.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse.linalg as spla

from solver import Model, beam
from solver.metrics import rail_acceleration_band
from solver.structure import build_structure
from solver.timestep import (
    LOCAL_BENDING_TOLERANCE,
    PINNED_PINNED_ERROR,
    PINNED_PINNED_TOLERANCE,
    local_bending_fraction,
    mesh_rule,
    pinned_pinned_frequency,
)


def _simply_supported_first_frequency(elements: int) -> float:
    """First bending frequency of a unit simply supported span (EI = m = 1) meshed with Hermite elements, rad/s."""
    K_e, M_e = beam.hermite_bending(np.full(elements, 1.0 / elements), np.ones(elements), np.ones(elements))
    n = 2 * (elements + 1)
    K, M = np.zeros((n, n)), np.zeros((n, n))
    for e in range(elements):
        K[2 * e:2 * e + 4, 2 * e:2 * e + 4] += K_e[e]
        M[2 * e:2 * e + 4, 2 * e:2 * e + 4] += M_e[e]
    free = [i for i in range(n) if i not in (0, n - 2)]  # v = 0 at both ends, slopes free
    return float(np.sqrt(sla.eigh(K[np.ix_(free, free)], M[np.ix_(free, free)], eigvals_only=True)[0]))


@pytest.mark.parametrize("elements", [1, 2, 3, 4, 5, 8, 16, 32])
def test_pinned_pinned_error_table_is_the_hermite_element_s(elements: int) -> None:
    """The exact first frequency of a simply supported span is π²·√(EI/(m L⁴)); the table holds the mesh's
    relative error to its 3 significant digits."""
    error = _simply_supported_first_frequency(elements) / np.pi**2 - 1.0
    assert PINNED_PINNED_ERROR[elements] == pytest.approx(error, rel=5e-3)


def _mid_bay_deflection(spacing: float, elements: int, plane: str) -> float:
    """Static deflection of the left rail under a unit load midway between two sleepers of a track on subgrade, m/N."""
    model = Model.model_validate({
        "bridge": None, "train": {"vehicle": {"kind": "moving_force"}}, "output": {"points": {"A": 6.0}},
        "track": {"sleeper_spacing": spacing, "length": 40 * spacing, "lead_in": 0.0, "lead_out": 0.0,
                  "elements_per_sleeper_bay": elements, "refined_margin": 0.0,
                  "lead_elements_per_sleeper_bay": elements}})
    structure = build_structure(model)
    x = 20.5 * spacing
    dofs, coefs = structure.rail_point("left", np.array([x]), "v" if plane == "vertical" else "w")
    load = np.zeros(structure.n)
    np.add.at(load, dofs[0], coefs[0])
    u = spla.spsolve(structure.K.tocsc(), load)
    return float(coefs[0] @ u[dofs[0]])


@pytest.mark.parametrize(("spacing", "plane"), [(1.0, "vertical"), (1.0, "lateral"), (0.6, "vertical")])
def test_local_bending_fraction_bounds_what_a_coarse_mesh_misses(spacing: float, plane: str) -> None:
    """With one element per bay the mesh misses the element's own bending under a wheel between nodes: the
    deflection at mid-bay is low by close to h³/(192 EI) (a clamped-clamped element; the real element's ends are
    not quite clamped, so the estimate is an upper bound within a factor of about 1.5). 16 elements per bay stand
    for the continuous rail (nodally exact statics put a node under the load)."""
    exact = _mid_bay_deflection(spacing, 16, plane)
    coarse = _mid_bay_deflection(spacing, 1, plane)
    model = Model.model_validate({"track": {"sleeper_spacing": spacing}})
    missed = (exact - coarse) / exact
    estimate = local_bending_fraction(model.track, 1, plane)
    assert 0.0 < missed <= estimate * 1.05
    assert missed >= estimate / 1.5


@pytest.mark.parametrize("spacing", [0.5, 0.6, 0.75, 1.0])
@pytest.mark.parametrize("kind", ["direct_fastening", "ballasted"])
def test_mesh_rule_meets_its_tolerances_with_the_fewest_elements(spacing: float, kind: str) -> None:
    track = Model.model_validate({"track": {"sleeper_spacing": spacing, "kind": kind}}).track
    rule = mesh_rule(track)
    n = rule["recommended"]
    assert n == 5  # measured in docs/model.md, 'Rail mesh', for these spacings
    assert PINNED_PINNED_ERROR[n] <= PINNED_PINNED_TOLERANCE
    assert max(local_bending_fraction(track, n, p) for p in ("vertical", "lateral")) <= LOCAL_BENDING_TOLERANCE
    fewer = n - 1
    assert (PINNED_PINNED_ERROR[fewer] > PINNED_PINNED_TOLERANCE
            or max(local_bending_fraction(track, fewer, p) for p in ("vertical", "lateral")) > LOCAL_BENDING_TOLERANCE)


def test_time_step_and_rail_band_follow_the_rail_not_its_mesh() -> None:
    """Refining the mesh adds element modes above the reported band; neither the step nor the band moves."""
    models = [Model.model_validate({"track": {"elements_per_sleeper_bay": n}}) for n in (1, 4, 8)]
    assert {m.time_step for m in models} == {4.8e-05}
    bands = {rail_acceleration_band(m) for m in models}
    assert len(bands) == 1
    assert bands.pop() == pytest.approx(2 * pinned_pinned_frequency(models[0].track))
    assert pinned_pinned_frequency(models[0].track) == pytest.approx(519.3, abs=0.1)


def test_a_coarser_mesh_than_recommended_runs_with_a_warning_naming_the_field() -> None:
    coarse = Model.model_validate({"track": {"elements_per_sleeper_bay": 1}})
    (warning,) = coarse.discretization_warnings()
    assert warning["code"] == "mesh_coarser_than_recommended"
    assert warning["field"] == "track.elements_per_sleeper_bay"
    assert warning["recommended"] == 5
    assert "track.elements_per_sleeper_bay" in warning["message"]
    section = Model.model_validate({"track": {"section_elements_per_sleeper_bay": 1}})
    (warning,) = section.discretization_warnings()
    assert (warning["field"], warning["recommended"]) == ("track.section_elements_per_sleeper_bay", 2)
    assert Model.model_validate({}).discretization_warnings() == []
    assert Model.model_validate({"track": {"elements_per_sleeper_bay": 8}}).discretization_warnings() == []


def test_graded_mesh_is_finest_at_the_probes_finer_in_the_section_and_coarse_in_the_lead() -> None:
    model = Model.model_validate({"unsupported_sleepers": [{"x": 40.0}]})
    rail = build_structure(model).rails["left"]
    track = model.track
    rule = model.mesh_rule()
    assert (rule["recommended"], rule["section_recommended"]) == (5, 2)
    half = model.output.force_window_half_width + track.probe_margin
    centre = rail.x_start + rail.length / 2
    probes = np.zeros(centre.size, bool)
    for x in (6.0, 28.0, 40.0):  # A, B and the unsupported sleeper
        probes |= (centre > x - half) & (centre < x + half)
    section = (centre > -track.refined_margin) & (centre < track.section_length + track.refined_margin)
    assert np.allclose(rail.length[probes], track.sleeper_spacing / 5)
    assert np.allclose(rail.length[section & ~probes], track.sleeper_spacing / 2)
    assert np.allclose(rail.length[~section], track.sleeper_spacing)
    assert np.allclose(rail.x_start[1:], rail.x_start[:-1] + rail.length[:-1])  # contiguous
    # Every sleeper is a node.
    nodes = np.append(rail.x_start, rail.x_start[-1] + rail.length[-1])
    sleepers = np.arange(-track.lead_in, track.section_length + track.lead_out + 1e-9, track.sleeper_spacing)
    assert np.isin(np.round(sleepers, 9), np.round(nodes, 9)).all()
    assert model.travel_cell() == track.sleeper_spacing


def test_the_section_mesh_never_exceeds_the_probes_mesh() -> None:
    model = Model.model_validate({"track": {"elements_per_sleeper_bay": 1}})
    rail = build_structure(model).rails["left"]
    assert np.allclose(rail.length, model.track.sleeper_spacing)
