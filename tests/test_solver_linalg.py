"""The banded Cholesky of the fast path: band order, partial triangular passes and the flexibility block."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from solver import Model, beam
from solver.linalg import BandedCholesky
from solver.newmark import Newmark
from solver.structure import build_structure
from solver.surface import SurfaceMap
from solver.vehicle import build_train


@pytest.fixture(scope="module")
def default_structure():
    model = Model()
    structure = build_structure(model)
    surface = SurfaceMap(structure, build_train(model).contacts.side)
    nm = Newmark(model.time_step)
    A = sp.csr_matrix(structure.K + nm.a0 * structure.M + nm.a1 * structure.C)
    return A, surface, BandedCholesky(A, last=surface.entry_dofs())


def _random_spd(n: int = 300, seed: int = 0) -> sp.csr_matrix:
    """A sparse SPD matrix whose graph is a scrambled chain with chords (so that ordering matters)."""
    rng = np.random.default_rng(seed)
    scramble = rng.permutation(n)
    i = np.concatenate([np.arange(n - 1), np.arange(n - 3)])
    j = np.concatenate([np.arange(1, n), np.arange(3, n)])
    W = sp.coo_matrix((rng.uniform(0.1, 1.0, i.size), (scramble[i], scramble[j])), shape=(n, n))
    W = W + W.T
    return sp.csr_matrix(W + sp.diags(np.asarray(abs(W).sum(axis=1)).ravel() + 1.0))


@pytest.mark.parametrize("last", [None, np.array([5])])
def test_solve_and_partial_passes(last) -> None:
    A = _random_spd()
    lu = BandedCholesky(A, last=last)
    b = np.random.default_rng(1).normal(size=A.shape[0])
    assert np.allclose(lu.solve(b), spla.spsolve(A.tocsc(), b), rtol=1e-12, atol=1e-12)
    # A right-hand side that is zero before row s (band order): the forward pass of rows s: alone is exact,
    # and so are the unknowns of rows s: from the backward pass of those rows alone.
    s = 120
    rhs = np.zeros(A.shape[0])
    rhs[s:] = b[s:]
    full = rhs.copy()
    lu.forward(full)
    part = rhs.copy()
    lu.forward(part, s)
    assert np.array_equal(full[:s], np.zeros(s)) and np.allclose(part, full, rtol=1e-13, atol=1e-15)
    y = np.random.default_rng(2).normal(size=A.shape[0])
    back_full, back_part = y.copy(), y.copy()
    lu.backward(back_full)
    lu.backward(back_part, s)
    assert np.allclose(back_part[s:], back_full[s:], rtol=1e-13, atol=1e-15)
    assert np.array_equal(back_part[:s], y[:s])  # rows before s are left alone


def test_inverse_block_equals_the_inverse() -> None:
    A = _random_spd(seed=3)
    lu = BandedCholesky(A, last=np.array([0]))
    dofs = np.random.default_rng(4).choice(A.shape[0], 90, replace=False)
    inverse = np.linalg.inv(A.toarray())
    assert np.allclose(lu.inverse_block(dofs), inverse[np.ix_(dofs, dofs)], rtol=1e-10, atol=1e-14)


def test_track_band_order_runs_from_the_track_end_to_its_start(default_structure) -> None:
    A, surface, lu = default_structure
    # Every rail's vertical DOFs at the sleepers come in falling band position along x: the rows of a train
    # entering at the track start are then the trailing ones, which the partial passes exploit. Between sleepers
    # of the graded mesh the breadth-first order may take a rail node a few rows out of turn (the deck's nodes
    # are 1 m apart); the partial passes take the lowest row any contact touches, so that costs rows, not accuracy.
    structure = build_structure(Model())
    for rail in structure.rails.values():
        nodes = np.append(rail.x_start, rail.x_start[-1] + rail.length[-1])
        at_sleeper = np.isin(np.round(nodes, 9), np.round(structure.sleeper_x, 9))
        dofs = rail.node_dofs[at_sleeper, beam.V]
        positions = lu.position[dofs[dofs >= 0]]
        assert np.all(np.diff(positions) < 0)
    for line in range(surface.dof_a.shape[0]):
        dofs = surface.dof_a[line, :, beam.V]
        positions = lu.position[dofs[dofs >= 0]]
        assert positions[0] > positions[-1] and np.all(np.diff(positions) < lu.bandwidth)
    rcm = BandedCholesky(A)
    assert lu.bandwidth <= rcm.bandwidth
