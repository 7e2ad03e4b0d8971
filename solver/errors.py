"""The solver's own exceptions: a failed integration and a cancelled run."""

from __future__ import annotations


class SolverError(RuntimeError):
    """The time integration failed (instability, non-finite values); the message says where."""


class SimulationCancelled(RuntimeError):
    """The progress callback asked the run to stop."""
