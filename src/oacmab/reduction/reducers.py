"""Mixture reducers as components: which method, and how many mixands a belief keeps."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from ..component import Component, Registry, param
from ..mixture import GaussianMixture
from .runnalls import runnalls_reduce, runnalls_reduce_batch
from .salmond import salmond_reduce

#: Reducers by short name, in the order runnalls, salmond.
REDUCERS: Registry[type[Reducer]] = Registry("reducer")


@dataclass(frozen=True)
class Reducer(Component):
    """Base of the reducers: ``reduce(mixture)`` returns a mixture of at most
    ``max_components`` mixands (the input itself when it is small enough)."""

    max_components: int = param(
        10, "Mixands kept per site belief (paper: reduce when above 10).", ge=1
    )

    def reduce(self, mixture: GaussianMixture) -> GaussianMixture:
        raise NotImplementedError

    def reduce_many(self, mixtures: Sequence[GaussianMixture]) -> list[GaussianMixture]:
        """``[self.reduce(m) for m in mixtures]`` (the batch steps' call; a reducer may do
        them together, with the same result for each)."""
        return [self.reduce(m) for m in mixtures]


@REDUCERS.register("runnalls")
@dataclass(frozen=True)
class Runnalls(Reducer):
    """Runnalls' (2007) greedy KL-bound reduction (:func:`runnalls_reduce`)."""

    def reduce(self, mixture: GaussianMixture) -> GaussianMixture:
        return runnalls_reduce(mixture, self.max_components)

    def reduce_many(self, mixtures: Sequence[GaussianMixture]) -> list[GaussianMixture]:
        """One compiled call per mixture size (:func:`runnalls_reduce_batch`), bit for bit
        :meth:`reduce` of each."""
        return runnalls_reduce_batch(mixtures, self.max_components)


@REDUCERS.register("salmond")
@dataclass(frozen=True)
class Salmond(Reducer):
    """Salmond's (1990) greedy joining reduction (:func:`salmond_reduce`)."""

    def reduce(self, mixture: GaussianMixture) -> GaussianMixture:
        return salmond_reduce(mixture, self.max_components)
