"""``oacmab reproduce``: the paper's Sec. IV experiments, figures and claim report."""

from .driver import (
    ExecutorChoice,
    ReproduceError,
    ReproduceSummary,
    experiment_names,
    redraw,
    reproduce,
)
from .experiments import EXPERIMENTS, Experiment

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
