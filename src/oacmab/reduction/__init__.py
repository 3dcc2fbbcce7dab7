"""Gaussian-mixture reduction: Runnalls (2007) and Salmond (1990)."""

from ._greedy import merge_moments
from .runnalls import runnalls_cost, runnalls_reduce
from .salmond import salmond_cost, salmond_reduce

__all__ = ["merge_moments", "runnalls_cost", "runnalls_reduce", "salmond_cost", "salmond_reduce"]
