"""oacmab: observation-augmented contextual multi-armed bandits.

Gaussian-mixture beliefs with Laplace updates of softmax likelihoods, probabilistic semantic
data association (PSDA) for possibly wrong external reports, Runnalls/Salmond mixture
reduction, and option selection by expected free energy (Wakayama & Ahmed, RA-L 2024).
"""

from importlib.metadata import PackageNotFoundError, version

from .agent import Agent
from .fusion import naive_update, psda_update
from .mixture import GaussianMixture
from .policy import expected_free_energy, preference_vector
from .reduction import runnalls_reduce, salmond_reduce
from .storage import load_reports, load_results
from .update import laplace_update

try:
    __version__ = version("oacmab")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"

__all__ = [
    "Agent",
    "GaussianMixture",
    "__version__",
    "expected_free_energy",
    "laplace_update",
    "load_reports",
    "load_results",
    "naive_update",
    "preference_vector",
    "psda_update",
    "runnalls_reduce",
    "salmond_reduce",
]
