"""Gaussian-mixture reduction: Runnalls (2007) and Salmond (1990).

As components (:data:`REDUCERS`: :class:`Runnalls`, :class:`Salmond`) and as functions
(:func:`runnalls_reduce`, :func:`salmond_reduce`).
"""

from ._greedy import merge_moments
from .reducers import REDUCERS, Reducer, Runnalls, Salmond
from .runnalls import runnalls_cost, runnalls_reduce
from .salmond import salmond_cost, salmond_reduce

__all__ = [
    "REDUCERS",
    "Reducer",
    "Runnalls",
    "Salmond",
    "merge_moments",
    "runnalls_cost",
    "runnalls_reduce",
    "salmond_cost",
    "salmond_reduce",
]
