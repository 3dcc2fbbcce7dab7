"""The decision interface shared by every option-selection policy, and their registry."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from .._validate import FloatArray
from ..component import Component, Registry
from ..mixture import GaussianMixture

#: Policy classes by short name (the ``<policy>`` of an agent name ``'<policy>/<fusion>'``).
POLICIES: Registry[type[Policy]] = Registry("policy")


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


@dataclass(frozen=True)
class Decision:
    """A policy's choice and the numbers it chose by.

    Attributes
    ----------
    site : int
        The site to visit, in ``0..K-1``.
    scores : (K,)
        What the policy decided on, per site (EFE for active inference, a posterior draw of
        :math:`\\psi_k` for Thompson sampling, the UCB index, ...); see ``score_name``.
    score_name : str
        What the scores are (``"efe"``, ``"psi_sample"``, ``"ucb_index"``, ...).
    lower_is_better : bool
        True where the policy prefers low scores (the EFE), False where it prefers high ones.
    """

    site: int
    scores: FloatArray
    score_name: str
    lower_is_better: bool


class Policy(Component):
    """Base of the option-selection policies: frozen, stateless, parameters declared once.

    A policy maps ``(rng, view)`` to a :class:`Decision`; the generator comes first and is the
    only source of randomness. Subclasses implement :meth:`decide`; :meth:`select` and
    :meth:`scores` follow from it.
    """

    #: What :attr:`Decision.scores` holds for this policy.
    score_name: ClassVar[str] = "score"
    #: Whether the policy prefers low scores.
    lower_is_better: ClassVar[bool] = False

    def decide(self, rng: np.random.Generator, view: DecisionView) -> Decision:
        """The site to visit and the scores it was chosen by."""
        raise NotImplementedError

    def select(self, rng: np.random.Generator, view: DecisionView) -> int:
        """The site to visit, in ``0..K-1``."""
        return self.decide(rng, view).site

    def scores(self, view: DecisionView, rng: np.random.Generator | None = None) -> FloatArray:
        """The numbers the policy decides on, shape (K,).

        Deterministic policies ignore ``rng``; randomised ones draw from it (a fresh
        ``default_rng()`` when None).
        """
        return self.decide(rng if rng is not None else np.random.default_rng(), view).scores

    def _decision(self, site: int, scores: FloatArray) -> Decision:
        return Decision(
            int(site), np.asarray(scores, dtype=float), self.score_name, self.lower_is_better
        )


def argmax_random_tie(rng: np.random.Generator, values: FloatArray) -> int:
    """Index of the largest value, ties broken uniformly at random."""
    best = np.flatnonzero(values == values.max())
    return int(best[0] if best.size == 1 else rng.choice(best))
