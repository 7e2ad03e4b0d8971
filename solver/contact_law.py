"""The wheel-rail contact law, once: no tension (Eq. 4), lateral force only on a loaded wheel, grazing wheels.

The rules are numba functions on flat arrays, so that the compiled kernel (kernel.settle), the reference path
(ContactLaw.settle) and the static start call the same code; numba functions are callable from Python. Each
path keeps only its own solve for a given state (the kernel's Cholesky of the contact system, the reference
path's sparse LU of the full system) and the loop that alternates solve and law:

    state ← given; loop: solve(state) → gaps; step(gaps) → SETTLED | CHANGED (state ← the new one) | CYCLE
    (state ← the grazing state: solve once more, then release_tension, and if it opened a wheel solve again).

A wheel on the verge of lift-off can have no consistent state: open, it penetrates; closed, its lateral spring
rolls it into tension, and the plain iteration flips it for ever. Once a state repeats, the wheels that flip in
the cycle are taken as grazing: vertical contact closed, no lateral force (a wheel that barely touches carries
next to no lateral force), opened only if even then in tension.
"""

from __future__ import annotations

import types
from collections.abc import Callable

import numpy as np
from numba import config, njit

from .vehicle import Contacts

# What `step` found: the state is a fixed point; it changed to the state the gaps imply; or it returned to an earlier
# state of this iteration (a cycle), and the grazing state replaced it.
SETTLED, CHANGED, CYCLE = 0, 1, 2


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def all_compressed(values, may_lift):
    """Every contact that may lift is compressed: its gap (or, all being closed, its force λ = k·gap) < 0."""
    for i in range(values.size):
        if may_lift[i] and not values[i] < 0.0:
            return False
    return True


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def contact_state(gap, bonded, is_vertical, vertical_of, out):
    """The state the gaps imply, into `out`: a vertical contact is closed while compressed (gap < 0) or bonded; a
    lateral contact is closed while its wheel's vertical contact is (a lifted wheel carries no lateral force)."""
    m = gap.size
    for i in range(m):
        if is_vertical[i]:
            out[i] = bonded[i] or gap[i] < 0.0
    for i in range(m):
        if not is_vertical[i]:
            j = vertical_of[i]
            out[i] = bonded[j] or gap[j] < 0.0


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _same(a, b):
    for i in range(a.size):
        if a[i] != b[i]:
            return False
    return True


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def grazing_state(cycle, is_vertical, vertical_of, active, wheel):
    """The state that resolves a cycle of states (rows of `cycle`), into `active`: closed what is closed in every
    state of the cycle, and the wheels that flip in it (marked in `wheel`, on their vertical contacts) grazing:
    vertical closed, lateral open."""
    m = active.size
    for i in range(m):
        wheel[i] = False
    for i in range(m):
        closed_always = True
        for k in range(cycle.shape[0]):
            if cycle[k, i] != cycle[0, i]:
                wheel[vertical_of[i]] = True
            closed_always = closed_always and cycle[k, i]
        active[i] = closed_always
    for i in range(m):
        if wheel[i]:
            active[i] = True
    for i in range(m):
        if wheel[vertical_of[i]] and not is_vertical[i]:
            active[i] = False


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def release_tension(wheel, gap, active):
    """Open the grazing wheels that are in tension even so (gap ≥ 0); returns whether any opened."""
    opened = False
    for i in range(active.size):
        if wheel[i] and gap[i] >= 0.0:
            active[i] = False
            opened = True
    return opened


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def step(gap, active, may_lift, bonded, is_vertical, vertical_of, seen, n_seen, new, wheel):
    """One iteration of the law after a solve of `active` gave `gap`: returns (SETTLED | CHANGED | CYCLE, n_seen).

    `seen[:n_seen]` holds the earlier states of this iteration (scratch of max_iterations rows); `new` and `wheel`
    are scratch. CHANGED leaves the implied state in `active`; CYCLE the grazing state (with its wheels in `wheel`),
    which the caller solves, then calls release_tension and, if that opened a wheel, solves once more."""
    if all_compressed(gap, may_lift):  # the usual case
        new[:] = True
    else:
        contact_state(gap, bonded, is_vertical, vertical_of, new)
    if _same(new, active):
        return SETTLED, n_seen
    for i in range(active.size):
        seen[n_seen, i] = active[i]
    n_seen += 1
    for k in range(n_seen):
        if _same(seen[k], new):
            grazing_state(seen[k:n_seen], is_vertical, vertical_of, active, wheel)
            return CYCLE, n_seen
    for i in range(active.size):
        active[i] = new[i]
    return CHANGED, n_seen


def _as_python(*functions) -> types.SimpleNamespace:
    """The law's functions as plain Python, calling one another as Python: the same code objects, run by the
    interpreter. The Python callers (the reference path, the static start) take these, so that a process compiles
    only the kernel (a compiled `step` called from Python would compile the law a second time, on its own, at every
    cold start); under NUMBA_DISABLE_JIT the module's functions are Python already and are used as they are, so that
    a law replaced in this module reaches every path."""
    if config.DISABLE_JIT:
        return types.SimpleNamespace(**{f.__name__: f for f in functions})
    namespace = dict(globals())
    plain = {f.__name__: types.FunctionType(f.py_func.__code__, namespace, f.__name__) for f in functions}
    namespace.update(plain)
    return types.SimpleNamespace(**plain)


class ContactLaw:
    """The contact-state iteration of one run in Python (the reference path, the static start), with its counters
    (meta): the loop around `step` with a solve given as a function."""

    def __init__(self, contacts: Contacts, max_iterations: int):
        self.contacts = contacts
        self.max_iterations = max_iterations
        self.is_vertical = contacts.direction == 0
        self.may_lift = self.is_vertical & ~contacts.bonded  # the contacts whose gap decides
        self.iterations_max = 0
        self.iteration_limit_hits = 0
        self.grazing_resolutions = 0
        m = contacts.size
        self._seen = np.empty((max_iterations, m), np.bool_)
        self._new = np.empty(m, np.bool_)
        self._wheel = np.empty(m, np.bool_)

    def settle(self, solve: Callable[[np.ndarray], tuple], active: np.ndarray) -> tuple:
        """Iterate the contact state to a fixed point (Eq. 4): solve(active) -> (λ, gap, x); returns (λ, active, x).
        The state returned is the `active` given (the same object) when it did not change."""
        contacts, state = self.contacts, np.array(active, np.bool_)
        n_seen, settled, iteration = 0, False, 0
        law = _PYTHON if not config.DISABLE_JIT else _as_python(step, release_tension)
        for iteration in range(1, self.max_iterations + 1):
            lam, gap, x = solve(state)
            code, n_seen = law.step(np.asarray(gap, float), state, self.may_lift, contacts.bonded, self.is_vertical,
                                contacts.vertical_of, self._seen, n_seen, self._new, self._wheel)
            if code == SETTLED:
                settled = True
                break
            if code == CYCLE:
                lam, gap, x = solve(state)
                if law.release_tension(self._wheel, np.asarray(gap, float), state):
                    lam, gap, x = solve(state)
                self.grazing_resolutions += 1
                settled = True
                break
        if not settled:
            self.iteration_limit_hits += 1
        self.iterations_max = max(self.iterations_max, iteration)
        if np.array_equal(state, active):
            return lam, active, x
        return lam, state, x


_PYTHON = _as_python(all_compressed, contact_state, _same, grazing_state, release_tension, step)
