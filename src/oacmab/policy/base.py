"""The decision interface shared by every option-selection policy, and their registry."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from .._validate import FloatArray, IntArray
from ..component import Component, Registry
from ..mixture import GaussianMixture, MixtureBatch
from .evidence import EvidenceLog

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
    shared : bool
        Every site's belief is the same belief over one shared Theta (:attr:`BatchView.shared`).
    """

    beliefs: tuple[GaussianMixture, ...]
    contexts: FloatArray
    preference: FloatArray
    preferred_label: int
    counts: FloatArray
    successes: FloatArray
    t: int
    true_psi: FloatArray | None = None
    shared: bool = False

    @property
    def n_sites(self) -> int:
        return len(self.beliefs)


@dataclass(frozen=True)
class BatchView:
    """What a policy may look at when it picks a site in each of R runs at once.

    Attributes
    ----------
    beliefs : MixtureBatch of shape (R, K)
        :math:`q(\\theta_k)` of every run and site (padded mixands of weight 0).
    contexts : (R, K, C)
    preference : (R, F)
        :math:`p_{ev}(o)` of every run.
    preferred_label : int array (R,)
    counts, successes : (R, K)
    t : int array (R,)
        The step each run is about to take (1-based).
    true_psi : (R, K) or None
        The true :math:`\\psi_k` (simulations only; the oracle reads it).
    log : EvidenceLog or None
        Every observation's label evidence and step (:mod:`oacmab.policy.evidence`); None in
        the one-run view of a bare :class:`DecisionView` (which has no history), where the
        policies that tally it refuse to decide (:meth:`tally`).
    shared : bool
        Every site's belief of a run is the same belief over one shared Theta (so a joint draw
        of Theta serves every site).
    """

    beliefs: MixtureBatch
    contexts: FloatArray
    preference: FloatArray
    preferred_label: IntArray
    counts: FloatArray
    successes: FloatArray
    t: IntArray
    true_psi: FloatArray | None = None
    log: EvidenceLog | None = None
    shared: bool = False

    def evidence_log(self) -> EvidenceLog:
        """:attr:`log`; a ``ValueError`` saying why when the view has none."""
        if self.log is None:
            raise ValueError(
                "this policy decides from the evidence log of the agent's state; decide "
                "through an Agent or the batch steps, not from a bare DecisionView"
            )
        return self.log

    def tally(self, discount: float = 1.0, window: int | None = None) -> FloatArray:
        """The label evidence (R, K, F) at this decision (:meth:`EvidenceLog.tally`)."""
        return self.evidence_log().tally(self.n_sites, self.t, discount, window)

    def run(self, r: int) -> DecisionView:
        """Run r's view (the inverse of :meth:`of`)."""
        return DecisionView(
            beliefs=self.beliefs.row(r),
            contexts=self.contexts[r],
            preference=self.preference[r],
            preferred_label=int(self.preferred_label[r]),
            counts=self.counts[r],
            successes=self.successes[r],
            t=int(self.t[r]),
            true_psi=None if self.true_psi is None else self.true_psi[r],
            shared=self.shared,
        )

    @classmethod
    def of(cls, view: DecisionView) -> BatchView:
        """The one-run batch of ``view``."""
        return cls(
            beliefs=MixtureBatch.of([view.beliefs]),
            contexts=np.asarray(view.contexts, dtype=np.float64)[None],
            preference=np.asarray(view.preference, dtype=np.float64)[None],
            preferred_label=np.array([view.preferred_label], dtype=np.int64),
            counts=np.asarray(view.counts, dtype=np.float64)[None],
            successes=np.asarray(view.successes, dtype=np.float64)[None],
            t=np.array([view.t], dtype=np.int64),
            true_psi=None if view.true_psi is None else np.asarray(view.true_psi)[None],
            shared=view.shared,
        )

    @property
    def n_runs(self) -> int:
        """R, the number of runs."""
        return len(self.t)

    @property
    def n_sites(self) -> int:
        """K, the number of sites."""
        return int(np.shape(self.counts)[1])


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

    A policy maps ``(rngs, view)`` of R runs to their sites and scores
    (:meth:`decide_batch`, what every subclass implements, once); each run draws only from its
    own generator, so a run's decision does not depend on the other runs of the batch.
    :meth:`decide` (one run, a :class:`Decision`), :meth:`select` and :meth:`scores` follow.

    Ties: the best sites are those whose score is within :data:`TIE_TOLERANCE` (relative to
    ``1 + |best|``) of the best score (:func:`best_sites`), so that rounding in the last bits
    (another CPU, another batch layout) does not change a decision; each policy states how it
    breaks them.
    """

    #: What :attr:`Decision.scores` holds for this policy.
    score_name: ClassVar[str] = "score"
    #: Whether the policy prefers low scores.
    lower_is_better: ClassVar[bool] = False

    def decide_batch(
        self, rngs: Sequence[np.random.Generator], view: BatchView
    ) -> tuple[IntArray, FloatArray]:
        """The site to visit in each run, (R,), and the scores it was chosen by, (R, K);
        ``rngs[r]`` is run r's generator."""
        raise NotImplementedError

    def decide(self, rng: np.random.Generator, view: DecisionView) -> Decision:
        """The site to visit and the scores it was chosen by (:meth:`decide_batch` of one
        run)."""
        sites, scores = self.decide_batch([rng], BatchView.of(view))
        return self._decision(int(sites[0]), scores[0])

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


#: Scores closer than this to the best (relative to ``1 + |best|``) are ties: the Newton solves
#: behind the Bayesian scores are accurate to about 1e-12, so smaller differences are
#: rounding, not information (sites with identical beliefs and contexts, unvisited sites
#: sharing a context, have equal scores up to rounding).
TIE_TOLERANCE = 1e-9


def best_sites(scores: Any, lower_is_better: bool, tol: float = TIE_TOLERANCE) -> Any:
    """The mask (..., K) of the sites tied for best in ``scores`` (..., K): within
    ``tol * (1 + |best|)`` of the best (the least where ``lower_is_better``)."""
    values = np.asarray(scores, dtype=np.float64)
    best = (
        values.min(axis=-1, keepdims=True)
        if lower_is_better
        else values.max(axis=-1, keepdims=True)
    )
    with np.errstate(invalid="ignore"):
        near = np.abs(values - best) <= tol * (1.0 + np.abs(best))
    return near | (values == best)


def first_best(scores: Any, lower_is_better: bool) -> Any:
    """The lowest index of the sites tied for best (:func:`best_sites`): an int for scores
    (K,), an int array (R,) for scores (R, K)."""
    first = np.argmax(best_sites(scores, lower_is_better), axis=-1)
    return int(first) if np.ndim(scores) == 1 else first


def argmax_random_tie(rng: np.random.Generator, values: FloatArray) -> int:
    """Index of the largest value, values (K,); the sites tied for it (:func:`best_sites`) are
    broken uniformly at random by one ``rng.choice`` (no draw without a tie)."""
    best = np.flatnonzero(best_sites(values, lower_is_better=False))
    return int(best[0] if best.size == 1 else rng.choice(best))


def argmax_random_ties(rngs: Sequence[np.random.Generator], values: FloatArray) -> IntArray:
    """:func:`argmax_random_tie` of every run: values (R, K), ``rngs[r]`` run r's generator."""
    tied = best_sites(values, lower_is_better=False)
    out = np.argmax(tied, axis=1)
    for r in np.flatnonzero(tied.sum(axis=1) > 1).tolist():
        out[r] = int(rngs[r].choice(np.flatnonzero(tied[r])))
    return np.asarray(out, dtype=np.int64)
