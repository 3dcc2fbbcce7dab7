"""Gaussian-mixture reduction: Runnalls (2007) and Salmond (1990).

As components (:data:`REDUCERS`: :class:`Runnalls`, :class:`Salmond`) and as functions
(:func:`runnalls_reduce`, :func:`runnalls_reduce_batch` for many mixtures in one compiled
call, :func:`salmond_reduce`).
"""

from ._greedy import merge_moments
from .reducers import REDUCERS, Reducer, Runnalls, Salmond
from .runnalls import runnalls_cost, runnalls_reduce, runnalls_reduce_batch
from .salmond import salmond_cost, salmond_reduce

__all__ = [
    "REDUCERS",
    "Reducer",
    "Runnalls",
    "Salmond",
    "merge_moments",
    "runnalls_cost",
    "runnalls_reduce",
    "runnalls_reduce_batch",
    "salmond_cost",
    "salmond_reduce",
]
