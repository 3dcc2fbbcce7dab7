r"""Context-free baselines on empirical frequencies of the preferred label :math:`f_p`.

Each acts on :math:`\hat\psi_k = s_k / n_k` (successes over observations of site k, counting
fused external reports); a site never observed has :math:`\hat\psi_k = 0`. Every run of a batch
draws from its own generator, in the order one run alone would.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.special import softmax

from .._validate import FloatArray, IntArray
from ..component import param
from .base import POLICIES, BatchView, Policy, argmax_random_tie, first_best


def empirical_means(view: BatchView) -> FloatArray:
    """:math:`\\hat\\psi_k`, shape (R, K); 0 for sites never observed."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(view.counts > 0, view.successes / view.counts, 0.0)


@POLICIES.register("ucb")
@dataclass(frozen=True)
class UCB1(Policy):
    r"""UCB1 (Auer et al. 2002): every unobserved site first (at random), then
    :math:`\arg\max_k \hat\psi_k + c\sqrt{2\ln n / n_k}`, n the total observation count; the
    sites tied for the largest index (:func:`~oacmab.policy.base.best_sites`) are broken
    uniformly at random.

    Scores: the UCB index, :math:`+\infty` for a site never observed.
    """

    c: float = param(0.8, "UCB1 exploration constant c (companion T-RO paper: 0.8).", ge=0.0)

    score_name = "ucb_index"

    def decide_batch(
        self, rngs: Sequence[np.random.Generator], view: BatchView
    ) -> tuple[IntArray, FloatArray]:
        counts = view.counts
        total = np.maximum(counts.sum(axis=1, keepdims=True), 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            bonus = self.c * np.sqrt(2.0 * np.log(total) / counts)
        index = np.where(counts > 0, empirical_means(view) + bonus, np.inf)
        sites = np.empty(view.n_runs, dtype=np.int64)
        for r, rng in enumerate(rngs):
            unseen = np.flatnonzero(counts[r] <= 0)
            sites[r] = rng.choice(unseen) if unseen.size else argmax_random_tie(rng, index[r])
        return sites, index


@POLICIES.register("egreedy")
@dataclass(frozen=True)
class EpsilonGreedy(Policy):
    r"""With probability :math:`\varepsilon` a uniformly random site, else
    :math:`\arg\max_k \hat\psi_k`, the tied sites (:func:`~oacmab.policy.base.best_sites`)
    broken uniformly at random. Scores: :math:`\hat\psi_k`."""

    epsilon: float = param(
        0.25, "Probability of a uniformly random site (paper: 0.25).", ge=0.0, le=1.0
    )

    score_name = "psi_empirical"

    def decide_batch(
        self, rngs: Sequence[np.random.Generator], view: BatchView
    ) -> tuple[IntArray, FloatArray]:
        means = empirical_means(view)
        sites = np.empty(view.n_runs, dtype=np.int64)
        for r, rng in enumerate(rngs):
            if rng.random() < self.epsilon:
                sites[r] = rng.integers(view.n_sites)
            else:
                sites[r] = argmax_random_tie(rng, means[r])
        return sites, means


@POLICIES.register("softmax")
@dataclass(frozen=True)
class SoftmaxExploration(Policy):
    r"""Boltzmann exploration: :math:`q(a=k) \propto \exp(\hat\psi_k / \tau)` (a draw: no
    ties to break).

    Scores: :math:`\hat\psi_k`.
    """

    temperature: float = param(
        0.1, "Softmax (Boltzmann) exploration temperature tau (paper: 0.1).", gt=0.0
    )

    score_name = "psi_empirical"

    def decide_batch(
        self, rngs: Sequence[np.random.Generator], view: BatchView
    ) -> tuple[IntArray, FloatArray]:
        means = empirical_means(view)
        sites = np.array(
            [
                rng.choice(view.n_sites, p=softmax(means[r] / self.temperature))
                for r, rng in enumerate(rngs)
            ],
            dtype=np.int64,
        )
        return sites, means


@POLICIES.register("random")
@dataclass(frozen=True)
class RandomPolicy(Policy):
    """A uniformly random site every step. Scores: the uniform probabilities 1/K."""

    score_name = "probability"

    def decide_batch(
        self, rngs: Sequence[np.random.Generator], view: BatchView
    ) -> tuple[IntArray, FloatArray]:
        sites = np.array([rng.integers(view.n_sites) for rng in rngs], dtype=np.int64)
        return sites, np.full((view.n_runs, view.n_sites), 1.0 / view.n_sites)


@POLICIES.register("oracle")
@dataclass(frozen=True)
class Oracle(Policy):
    r"""The best site, :math:`\arg\max_k \psi_k`, from the true parameters (simulation only);
    of the sites tied for it (:func:`~oacmab.policy.base.best_sites`) the lowest index.

    Scores: the true :math:`\psi_k`.
    """

    score_name = "psi_true"

    def decide_batch(
        self, rngs: Sequence[np.random.Generator], view: BatchView
    ) -> tuple[IntArray, FloatArray]:
        if view.true_psi is None:
            raise ValueError("the oracle policy needs the true psi (only a simulation has it)")
        psi = np.asarray(view.true_psi, dtype=np.float64)
        return np.asarray(first_best(psi, lower_is_better=False), dtype=np.int64), psi
