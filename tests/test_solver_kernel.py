"""The compiled kernel against the readable implementations: its contact iteration on constructed states, one
contact law for every path, band passes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.sparse as sp

from solver import Model, contact_law
from solver.contact_law import ContactLaw
from solver.integrators import kernel
from solver.integrators.kernel import band, contact, flexibility, history
from solver.integrators.kernel import layout as band_layout

ROOT = Path(__file__).resolve().parents[1]


def _contacts(wheels: int, bonded: np.ndarray | None = None):
    """`wheels` wheels, each a vertical contact 2i and a lateral contact 2i + 1."""
    m = 2 * wheels
    direction = np.tile([0, 1], wheels)
    vertical_of = np.repeat(np.arange(0, m, 2), 2)
    return SimpleNamespace(size=m, direction=direction, vertical_of=vertical_of,
                           bonded=np.zeros(m, bool) if bonded is None else bonded)


def _python_settle(law: ContactLaw, S, g0, compliance, active):
    """The fast path's solve (Woodbury system of the active contacts) under the readable contact law."""

    def solve(state):
        lam = np.zeros(g0.size)
        if state.all():
            lam = np.linalg.solve(S, g0)
            return lam, compliance * lam, None
        act = np.flatnonzero(state)
        if act.size:
            lam[act] = np.linalg.solve(S[np.ix_(act, act)], g0[act])
        return lam, g0 - S @ lam + compliance * lam, None

    lam, state, _ = law.settle(solve, active)
    return lam, state


def _random_state(rng: np.random.Generator, wheels: int):
    m = 2 * wheels
    compliance = rng.uniform(0.5, 2.0, m)
    G = rng.normal(size=(m, 3))
    S = np.diag(compliance) + G @ G.T
    # Vertical gaps near zero (wheels on the verge of lift-off), lateral ones of either sign.
    g0 = rng.normal(scale=1.0, size=m)
    g0[::2] = rng.normal(loc=-0.3, scale=1.0, size=wheels)
    active = rng.random(m) < 0.7
    return S, g0, compliance, active


def test_kernel_contact_law_equals_the_readable_one_on_constructed_states() -> None:
    rng = np.random.default_rng(7)
    outcomes = {"lift_off": 0, "grazing": 0, "all_closed": 0, "one_sided": 0}
    for trial in range(1500):
        wheels = int(rng.integers(1, 6))
        S, g0, compliance, active = _random_state(rng, wheels)
        contacts = _contacts(wheels)
        if trial % 5 == 0:  # one-sided: only the left wheels (even wheel numbers) may lift
            g0[2::4] = -np.abs(g0[2::4]) - 1.0
        law = ContactLaw(contacts, max_iterations=30)
        lam_py, state_py = _python_settle(law, S, g0, compliance, active.copy())
        state_k = active.copy()
        lam_k = np.zeros(g0.size)
        counters = np.zeros(kernel.COUNTERS, np.int64)
        ok = contact.settle(S, g0, compliance, state_k, law.is_vertical & ~contacts.bonded, contacts.bonded,
                           law.is_vertical, contacts.vertical_of, 30, lam_k, counters)
        assert ok
        np.testing.assert_array_equal(state_k, state_py, err_msg=f"trial {trial}")
        np.testing.assert_allclose(lam_k, lam_py, rtol=1e-9, atol=1e-12, err_msg=f"trial {trial}")
        assert counters[kernel.GRAZING] == law.grazing_resolutions
        assert counters[kernel.LIMIT_HITS] == law.iteration_limit_hits
        assert counters[kernel.ITERATIONS_MAX] == law.iterations_max
        outcomes["lift_off"] += int(not state_py[::2].all())
        outcomes["grazing"] += law.grazing_resolutions
        outcomes["all_closed"] += int(state_py.all())
        outcomes["one_sided"] += int(trial % 5 == 0 and not state_py[::2].all())
    # The constructed states exercise every branch of the law.
    assert all(count > 0 for count in outcomes.values()), outcomes


def test_contact_state_is_the_no_tension_rule() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        wheels = int(rng.integers(1, 8))
        bonded = rng.random(2 * wheels) < 0.2
        contacts = _contacts(wheels, bonded)
        gap = rng.normal(size=2 * wheels)
        out = np.zeros(gap.size, bool)
        contact_law.contact_state(gap, contacts.bonded, contacts.direction == 0, contacts.vertical_of, out)
        # Eq. (4): a vertical contact closed while compressed or bonded; a lateral one while its wheel's vertical is.
        vertical = contacts.bonded | (gap < 0.0)
        np.testing.assert_array_equal(out, np.where(contacts.direction == 0, vertical, vertical[contacts.vertical_of]))


# A test-only contact law, put in place of the real one in a process that runs the solver's code as Python (numba's
# compiled functions would keep the law they were compiled with): every contact stays closed, in tension too.
_CHANGED_LAW_RUN = """
import json, sys
from solver import Model, contact_law, simulate
if sys.argv[1] == "never_open":
    def never_open(gap, bonded, is_vertical, vertical_of, out):
        out[:] = True
    contact_law.contact_state = never_open
    contact_law.all_compressed = lambda values, may_lift: True
# One car over a 5 mm step down in both rails (its wheels fly over it), at a coarse step: a few hundred steps.
step = {"kind": "profile", "x": [-20.0, 5.0, 5.0001, 40.0], "vertical_left": [0.0, 0.0, -5e-3, -5e-3],
        "vertical_right": [0.0, 0.0, -5e-3, -5e-3]}
model = Model.model_validate({"bridge": None, "track": {"length": 10.0, "lead_in": 10.0, "lead_out": 10.0,
                              "elements_per_sleeper_bay": 1}, "train": {"cars": 1, "speed": 60.0},
                              "contact": {"kind": "hertz"}, "irregularity": step, "solver": {"time_step": 1e-3},
                              "output": {"keep_series": False, "points": {"A": 5.0}}})
out = {}
for method in ("fast", "reference"):
    result = simulate(model, method=method)
    out[method] = {"peaks": result.peaks, "openings": result.meta["contact_openings"]}
print(json.dumps(out))
"""


def test_a_changed_contact_law_changes_the_fast_and_the_reference_path_alike() -> None:
    runs = {}
    for law in ("as_is", "never_open"):
        done = subprocess.run([sys.executable, "-c", _CHANGED_LAW_RUN, law], capture_output=True, text=True, cwd=ROOT,
                              env={**os.environ, "NUMBA_DISABLE_JIT": "1"}, timeout=600)
        assert done.returncode == 0, done.stderr
        runs[law] = json.loads(done.stdout.strip().splitlines()[-1])
    for law, run in runs.items():  # the kernel, the reference path and the static start follow the law in place
        fast, reference = run["fast"], run["reference"]
        assert fast["openings"] == reference["openings"], law
        for name, value in reference["peaks"].items():
            assert fast["peaks"][name] == pytest.approx(value, rel=1e-7, abs=1e-9), (law, name)
    assert runs["as_is"]["fast"]["openings"] > 0
    assert runs["never_open"]["fast"]["openings"] == 0
    force = "wheel_rail_force_vertical_left"
    assert runs["never_open"]["fast"]["peaks"][force] != pytest.approx(runs["as_is"]["fast"]["peaks"][force], rel=1e-3)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 6, 7, 8, 9, 30, 80, 81])
def test_cholesky_solve_and_its_refusal_of_an_indefinite_matrix(n: int) -> None:
    # Sizes around the pairs of columns, the blocks of four rows and the padding of the dot products to multiples
    # of 8.
    rng = np.random.default_rng(n)
    A = rng.normal(size=(n, n))
    S = A @ A.T + n * np.eye(n)
    g = rng.normal(size=n)
    out = np.zeros(n)
    upper = S.copy()
    upper[np.tril_indices(n, -1)] = np.nan  # only the upper triangle is read (the contraction writes only that)
    assert contact._cholesky_solve(upper, g, out)
    np.testing.assert_allclose(out, np.linalg.solve(S, g), rtol=1e-10)
    assert not contact._cholesky_solve(-S, g, out)
    if n > 1:
        indefinite = S.copy()
        indefinite[n - 1, n - 1] = -1.0  # fails only at the last column
        assert not contact._cholesky_solve(indefinite, g, out)
        for column in (0, 1, n // 2):  # the first or the second column of a pair
            indefinite = S.copy()
            indefinite[column, column] = -1.0
            assert not contact._cholesky_solve(indefinite, g, out)


@pytest.mark.parametrize("w", [4, 6])
def test_renewed_flexibility_rows_and_contraction_equal_the_dense_product(w: int) -> None:
    # Contacts move onto other DOFs over a few steps, some at a time; after each step S must hold
    # S0 + Σ_ab c[i, a] F[dof a of i, dof b of j] c[j, b] for the current DOFs (the rows of the others renewed by
    # symmetry).
    rng = np.random.default_rng(w)
    k, m, lo, hi = 40, 12, 2, 11
    A = rng.normal(size=(k, k))
    F = A @ A.T  # a symmetric flexibility over k contact DOFs
    cdofs = np.arange(100, 100 + k)
    local = np.zeros(200, np.int64)
    local[cdofs] = np.arange(k)
    row_offset = local * k
    R = np.zeros((m, w, w, m))
    dofs = rng.choice(cdofs, size=(m, w))
    moved = np.ones(m, bool)
    for step in range(8):
        if step >= 5:  # contacts leave and enter the flexible range: one that enters has moved (loads.py)
            lo, hi = lo + 1, hi - 1 if step == 5 else hi + 1
            moved[lo - 1 : lo + 1] = moved[hi - 1 : min(hi + 1, m)] = True
        c = rng.normal(size=(m, w))
        c[:lo] = c[hi:] = 0.0
        flexibility._renew(F.ravel(), row_offset, local, dofs, moved, lo, hi, R)
        S0 = rng.normal(size=(m, m))  # the vehicles' part and the compliances; every upper entry of S is written
        S = np.full((m, m), np.nan)
        flexibility._contract(R, c, S0, S, lo, hi, np.zeros((w, m)))
        index = local[dofs]
        expected = S0 + np.einsum("ia,iajb,jb->ij", c, F[index[:, :, None, None], index[None, None, :, :]], c)
        upper = np.triu_indices(m)
        np.testing.assert_allclose(S[upper], expected[upper], rtol=1e-12, atol=1e-12 * np.abs(expected).max())
        assert np.isnan(S[np.tril_indices(m, -1)]).all()  # the lower triangle is left to _mirror
        flexibility._mirror(S)
        np.testing.assert_array_equal(S, np.triu(S) + np.triu(S, 1).T)
        moved = rng.random(m) < 0.3
        dofs = np.where(moved[:, None], rng.choice(cdofs, size=(m, w)), dofs)


@pytest.mark.parametrize("layout", ["uniform", "segments"])
@pytest.mark.parametrize("kd", [0, 1, 3, 4, 5, 16, 50])
@pytest.mark.parametrize("start", [0, 7, 29, 40])
def test_band_passes_equal_dense_triangular_solves(start: int, kd: int, layout: str) -> None:
    # Segments: rows padded to the register chain's width of 4 for kd < 4; the uniform backward pass takes the
    # plain loop for kd < 4. kd = 4: an empty vector part; 50: a band wider than n.
    rng = np.random.default_rng(start)
    n = 40
    A = np.zeros((n, n))
    for d in range(min(kd, n - 1) + 1):
        A += np.diag(rng.uniform(-1, 1, n - d), -d)
    L = np.tril(A) + np.diag(np.full(n, kd + 2.0))  # lower band, well conditioned
    lower = np.zeros((kd + 1, n))  # LAPACK lower band storage: lower[d, i] = L[i + d, i]
    for d in range(min(kd, n - 1) + 1):
        lower[d, : n - d] = np.diag(L, -d)
    lower_rows, upper_rows, inv_diag = band_layout.band_segments(lower)
    if layout == "uniform":  # band.backward_band on (n, kd) rows, as _backward_pass dispatches
        upper_right = band_layout.band_upper_rows(lower)
    else:
        upper_right = np.zeros((0, 1))
    b = rng.normal(size=n)
    b[:start] = 0.0
    x = b.copy()
    x[:start] = np.nan  # the pass treats the part before `start` as zero without reading it
    band.forward(*lower_rows, inv_diag, x, start)
    x[:start] = 0.0
    np.testing.assert_allclose(x, np.linalg.solve(L, b), rtol=1e-12, atol=1e-14)
    y = rng.normal(size=n)
    z = y.copy()
    z[:start] = np.nan  # not read either
    band._backward_pass(upper_right, *upper_rows, inv_diag, z, start)
    np.testing.assert_allclose(z[start:], np.linalg.solve(L.T, y)[start:] if start == 0 else
                               np.linalg.solve(L.T[start:, start:], y[start:]), rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("start", [0, 5, 50, 85, 139, 150, 199])
def test_band_passes_on_a_varying_envelope_equal_dense_solves(start: int) -> None:
    # Like the track's factor: narrow rows, a wide stretch (the bridge), narrow again; the layout cuts the rows
    # into segments of their own width, and a pass may start anywhere in one.
    rng = np.random.default_rng(start)
    n, kd = 200, 20
    reach = np.where(np.arange(n) < 80, 3, np.where(np.arange(n) < 140, kd, 6))
    L = np.diag(np.full(n, kd + 2.0))
    for j in range(n):
        first = max(0, j - reach[j])
        L[j, first:j] = rng.uniform(-1, 1, j - first)
    lower = np.zeros((kd + 1, n))
    for d in range(kd + 1):
        lower[d, : n - d] = np.diag(L, -d)
    lower_rows, upper_rows, inv_diag = band_layout.band_segments(lower)
    table, data = lower_rows
    assert table.shape[0] - 1 >= 3 and data.size < 0.6 * n * kd  # segments, not one band of the widest row
    b = rng.normal(size=n)
    b[:start] = 0.0
    x = b.copy()
    x[:start] = np.nan
    band.forward(*lower_rows, inv_diag, x, start)
    x[:start] = 0.0
    np.testing.assert_allclose(x, np.linalg.solve(L, b), rtol=1e-12, atol=1e-14)
    y = rng.normal(size=n)
    z = y.copy()
    z[:start] = np.nan
    band.backward(*upper_rows, inv_diag, z, start)
    np.testing.assert_allclose(z[start:], np.linalg.solve(L.T[start:, start:], y[start:]), rtol=1e-12, atol=1e-14)


def test_history_product_on_padded_segments_equals_the_sparse_product() -> None:
    # Rows of 0 to 40 entries in runs, like the track (few) and the bridge and the cars (many).
    rng = np.random.default_rng(3)
    n = 300
    counts = np.concatenate([rng.integers(0, 6, 100), rng.integers(10, 41, 60), np.zeros(20, int),
                             rng.integers(1, 9, 120)])
    indptr = np.r_[0, np.cumsum(counts)]
    indices = np.concatenate([np.sort(rng.choice(n, c, replace=False)) for c in counts]).astype(np.uint64)
    values = rng.normal(size=(indices.size, 3))
    table, columns, padded = band_layout.history_segments(indptr, indices, values)
    assert table.shape[0] - 1 >= 3 and columns.size < counts.max() * n  # segments, not one padded width
    u, v, a = rng.normal(size=(3, n))
    r_const, carry = rng.normal(size=(2, n))
    r = np.full(n, np.nan)
    state = np.full(4 * n, np.nan)
    history.pack_state(u, v, a, state)
    history.history_product(table, columns, padded, r_const, carry, state, r)
    H = [sp.csr_matrix((values[:, c], indices.astype(np.int64), indptr), shape=(n, n)) for c in range(3)]
    expected = r_const + carry + H[0] @ u + H[1] @ v + H[2] @ a
    np.testing.assert_allclose(r, expected, rtol=1e-12, atol=1e-12)
    # The plain-Python body that NUMBA_DISABLE_JIT runs instead of the intrinsic gives the same sums.
    for s in range(table.shape[0] - 1):
        r0, width, offset = table[s]
        for q in range(r0, table[s + 1, 0]):
            k = offset + (q - r0) * width
            assert history._packed_dot_python(padded, state, columns, k, width) == pytest.approx(
                expected[q] - r_const[q] - carry[q], rel=1e-12, abs=1e-12)


def test_pass_widths_round_up_to_cheaper_vector_lengths_only() -> None:
    # Never narrower, at most 15 columns of padding, monotonic (the segments' dynamic programming relies on it), never
    # costlier by the measured table than the row's own width, the cheapest within its padding, and unpadded where
    # no wider width is cheaper: properties of whatever table a machine measures, not that table's values.
    width = np.arange(band_layout._NEAR, 200)
    padded = band_layout.pass_width(width)
    assert np.all(padded >= width) and np.all(padded - width <= 15) and np.all(np.diff(padded) >= 0)
    cost = band_layout.pass_cost
    assert np.all(cost(padded) <= cost(width))
    within = np.stack([cost(width + k) for k in range(16)])
    assert np.all(cost(padded) == within.min(axis=0))
    assert np.all((padded == width) == (cost(width) <= within.min(axis=0)))


@pytest.mark.parametrize(("data", "uniform"), [({"track": {"elements_per_sleeper_bay": 1}}, True),
                                               ({"track": {"sleeper_spacing": 0.6, "elements_per_sleeper_bay": 1}}, False),
                                               ({}, False)])
def test_full_backward_layout_choice_is_measured_on_unpadded_segments(data: dict, uniform: bool) -> None:
    # The choices docs/model.md gives (Band layouts), as the fast integrator makes them: the padding of pass_width
    # must not move them.
    from solver.integrators import FastIntegrator
    from solver.loads import MovingLoads
    from solver.newmark import Newmark
    from solver.structure import build_structure
    from solver.vehicle import build_train

    model = Model.model_validate(data)
    structure, train = build_structure(model), build_train(model)
    loads = MovingLoads(model, structure, train)
    integrator = FastIntegrator(structure, train, Newmark(model.time_step), model.solver.max_contact_iterations,
                                loads.surface)
    assert (integrator.upper_right.shape[0] > 0) is uniform  # an empty uniform layout: the segments
