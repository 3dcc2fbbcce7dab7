"""``oacmab reproduce``: the paper's Sec. IV experiments, figures and claim report.

The experiment descriptions (:mod:`~oacmab.reproduce.experiments`) need only the core; the
driver (pandas, matplotlib: the ``study`` and ``plot`` extras) is imported on first use, so that
``oacmab --help`` works wherever the core is installed.
"""

from typing import Any

from .experiments import EXPERIMENTS, Experiment

_DRIVER = {
    "ExecutorChoice",
    "ReproduceError",
    "ReproduceSummary",
    "experiment_names",
    "redraw",
    "reproduce",
}


def __getattr__(name: str) -> Any:
    if name in _DRIVER:
        from . import driver

        return getattr(driver, name)
    raise AttributeError(f"module 'oacmab.reproduce' has no attribute {name!r}")


__all__ = [
    "EXPERIMENTS",
    "ExecutorChoice",
    "Experiment",
    "ReproduceError",
    "ReproduceSummary",
    "experiment_names",
    "redraw",
    "reproduce",
]
