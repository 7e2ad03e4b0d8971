"""The fast path's compiled per-step work (numba): one call of `run_chunk` advances a chunk of time steps.

The kernel holds no model logic: it takes the arrays the fast integrator built (band factor, flexibility,
history matrix, vehicle blocks, contact tables) and the per-step inputs of the moving load (DOFs and
coefficients under every wheel, irregularity, moving forces), and does what `FastIntegrator` describes:
triangular passes, flexibility renewal and contraction, the contact solve with the no-tension state
iteration (the rules of `contact_law`, called from here as from the reference path and the static start), the
Newmark update and the recording of the probes. `NUMBA_DISABLE_JIT=1` runs the same code as Python.

Error codes returned in `counters[STATUS]`: 0 ok, 1 contact system not positive definite, 2 non-finite state.

Where each part lives:
- layout.py: the numpy-only planning of the band factor's segments, the history product's rows, aligned buffers;
- band.py: forward and backward passes of the band factor;
- history.py: the history product (the effective load from the previous state);
- flexibility.py: renewal of the contacts' flexibility rows and the contraction to the contact system;
- contact.py: the dense Cholesky solve and the contact-state iteration of solver.contact_law;
- step.py: the chunk's grouped inputs and the step in named stages, `run_chunk`;
- codes.py, flags.py: counters and status codes; compile flags.
"""

from .codes import (
                    COUNTERS,
                    FAILED_STEP,
                    GRAZING,
                    ITERATIONS_MAX,
                    LIFT_OFFS,
                    LIMIT_HITS,
                    NOT_FINITE,
                    NOT_POSITIVE_DEFINITE,
                    OK,
                    STATUS,
)
from .step import Band, ChunkInputs, ContactSystem, History, Recording, Work, run_chunk

__all__ = ["COUNTERS", "FAILED_STEP", "GRAZING", "ITERATIONS_MAX", "LIFT_OFFS", "LIMIT_HITS", "NOT_FINITE",
           "NOT_POSITIVE_DEFINITE", "OK", "STATUS", "Band", "ChunkInputs", "ContactSystem", "History", "Recording",
           "Work", "run_chunk"]
