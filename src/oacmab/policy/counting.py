r"""Context-free baselines on empirical frequencies of the preferred label :math:`f_p`.

Each acts on :math:`\hat\psi_k = s_k / n_k` (successes over observations of site k, counting
fused external reports); a site never observed has :math:`\hat\psi_k = 0`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import softmax

from .._validate import FloatArray
from ..component import param
from .base import POLICIES, Decision, DecisionView, Policy, argmax_random_tie


def empirical_means(view: DecisionView) -> FloatArray:
    """:math:`\\hat\\psi_k`, shape (K,); 0 for sites never observed."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(view.counts > 0, view.successes / view.counts, 0.0)


@POLICIES.register("ucb")
@dataclass(frozen=True)
class UCB1(Policy):
    r"""UCB1 (Auer et al. 2002): every unobserved site first (at random), then
    :math:`\arg\max_k \hat\psi_k + c\sqrt{2\ln n / n_k}`, n the total observation count.

    Scores: the UCB index, :math:`+\infty` for a site never observed.
    """

    c: float = param(0.8, "UCB1 exploration constant c (companion T-RO paper: 0.8).", ge=0.0)

    score_name = "ucb_index"

    def decide(self, rng: np.random.Generator, view: DecisionView) -> Decision:
        unseen = np.flatnonzero(view.counts <= 0)
        total = float(view.counts.sum())
        with np.errstate(divide="ignore", invalid="ignore"):
            bonus = self.c * np.sqrt(2.0 * np.log(max(total, 1.0)) / view.counts)
        index = np.where(view.counts > 0, empirical_means(view) + bonus, np.inf)
        if unseen.size:
            return self._decision(int(rng.choice(unseen)), index)
        return self._decision(argmax_random_tie(rng, index), index)


@POLICIES.register("egreedy")
@dataclass(frozen=True)
class EpsilonGreedy(Policy):
    r"""With probability :math:`\varepsilon` a uniformly random site, else
    :math:`\arg\max_k \hat\psi_k` (ties at random). Scores: :math:`\hat\psi_k`."""

    epsilon: float = param(
        0.25, "Probability of a uniformly random site (paper: 0.25).", ge=0.0, le=1.0
    )

    score_name = "psi_empirical"

    def decide(self, rng: np.random.Generator, view: DecisionView) -> Decision:
        means = empirical_means(view)
        if rng.random() < self.epsilon:
            return self._decision(int(rng.integers(view.n_sites)), means)
        return self._decision(argmax_random_tie(rng, means), means)


@POLICIES.register("softmax")
@dataclass(frozen=True)
class SoftmaxExploration(Policy):
    r"""Boltzmann exploration: :math:`q(a=k) \propto \exp(\hat\psi_k / \tau)`.

    Scores: :math:`\hat\psi_k`.
    """

    temperature: float = param(
        0.1, "Softmax (Boltzmann) exploration temperature tau (paper: 0.1).", gt=0.0
    )

    score_name = "psi_empirical"

    def decide(self, rng: np.random.Generator, view: DecisionView) -> Decision:
        means = empirical_means(view)
        probs = softmax(means / self.temperature)
        return self._decision(int(rng.choice(view.n_sites, p=probs)), means)


@POLICIES.register("random")
@dataclass(frozen=True)
class RandomPolicy(Policy):
    """A uniformly random site every step. Scores: the uniform probabilities 1/K."""

    score_name = "probability"

    def decide(self, rng: np.random.Generator, view: DecisionView) -> Decision:
        return self._decision(
            int(rng.integers(view.n_sites)), np.full(view.n_sites, 1.0 / view.n_sites)
        )


@POLICIES.register("oracle")
@dataclass(frozen=True)
class Oracle(Policy):
    r"""The best site, :math:`\arg\max_k \psi_k`, from the true parameters (simulation only).

    Scores: the true :math:`\psi_k`.
    """

    score_name = "psi_true"

    def decide(self, rng: np.random.Generator, view: DecisionView) -> Decision:
        if view.true_psi is None:
            raise ValueError("the oracle policy needs the true psi (only a simulation has it)")
        return self._decision(int(np.argmax(view.true_psi)), view.true_psi)
