"""The decision interface shared by every option-selection policy."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from .._validate import FloatArray
from ..mixture import GaussianMixture


@dataclass(frozen=True)
class DecisionView:
    """What a policy may look at when it picks a site.

    Attributes
    ----------
    beliefs : tuple of K GaussianMixture
        :math:`q(\\theta_k)`, one per site.
    contexts : (K, C)
        :math:`x_c + x_k` for every site.
    preference : (F,)
        :math:`p_{ev}(o)`.
    preferred_label : int
        :math:`f_p`.
    counts : (K,)
        Observations of each site so far (own readings, plus fused reports).
    successes : (K,)
        How many of those were :math:`f_p`.
    t : int
        The step about to be taken (1-based).
    true_psi : (K,) or None
        The true :math:`\\psi_k`; only the oracle reads it, and only simulations supply it.
    """

    beliefs: tuple[GaussianMixture, ...]
    contexts: FloatArray
    preference: FloatArray
    preferred_label: int
    counts: FloatArray
    successes: FloatArray
    t: int
    true_psi: FloatArray | None = None

    @property
    def n_sites(self) -> int:
        return len(self.beliefs)


@runtime_checkable
class Policy(Protocol):
    """A policy maps (rng, view) to a site index in ``0..K-1``; it holds no state."""

    @property
    def name(self) -> str: ...

    def select(self, rng: np.random.Generator, view: DecisionView) -> int: ...


def argmax_random_tie(rng: np.random.Generator, values: FloatArray) -> int:
    """Index of the largest value, ties broken uniformly at random."""
    best = np.flatnonzero(values == values.max())
    return int(best[0] if best.size == 1 else rng.choice(best))
