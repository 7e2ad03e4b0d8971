"""ttbi solver: the 3-D coupled train-track-bridge interaction model (numpy/scipy, a numba kernel; no I/O)."""

__version__ = "0.1.0"

from .errors import SimulationCancelled, SolverError  # noqa: E402
from .fingerprint import solver_fingerprint as solver_fingerprint  # noqa: E402  (re-exported)
from .model import Model  # noqa: E402
from .recorder import Result  # noqa: E402
from .simulate import simulate  # noqa: E402

__all__ = ["Model", "Result", "SimulationCancelled", "SolverError", "simulate", "__version__"]
