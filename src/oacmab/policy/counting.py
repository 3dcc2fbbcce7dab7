r"""Context-free baselines on empirical frequencies of the preferred label :math:`f_p`.

Each acts on :math:`\hat\psi_k = s_k / n_k` (successes over observations of site k, counting
fused external reports); a site never observed has :math:`\hat\psi_k = 0`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import softmax

from .._validate import FloatArray
from .base import DecisionView, argmax_random_tie


def empirical_means(view: DecisionView) -> FloatArray:
    """:math:`\\hat\\psi_k`, shape (K,); 0 for sites never observed."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(view.counts > 0, view.successes / view.counts, 0.0)


@dataclass(frozen=True)
class UCB1:
    r"""UCB1 (Auer et al. 2002): every unobserved site first (at random), then
    :math:`\arg\max_k \hat\psi_k + c\sqrt{2\ln n / n_k}`, n the total observation count."""

    c: float = 0.8
    name: str = "ucb"

    def __post_init__(self) -> None:
        if not np.isfinite(self.c) or self.c < 0:
            raise ValueError(f"ucb_c must be a non-negative number, got {self.c!r}")

    def select(self, rng: np.random.Generator, view: DecisionView) -> int:
        unseen = np.flatnonzero(view.counts <= 0)
        if unseen.size:
            return int(rng.choice(unseen))
        total = float(view.counts.sum())
        bonus = self.c * np.sqrt(2.0 * np.log(max(total, 1.0)) / view.counts)
        return argmax_random_tie(rng, empirical_means(view) + bonus)


@dataclass(frozen=True)
class EpsilonGreedy:
    r"""With probability :math:`\varepsilon` a uniformly random site, else
    :math:`\arg\max_k \hat\psi_k` (ties at random). The paper uses :math:`\varepsilon = 0.25`."""

    epsilon: float = 0.25
    name: str = "egreedy"

    def __post_init__(self) -> None:
        if not 0.0 <= self.epsilon <= 1.0:
            raise ValueError(f"epsilon must be in [0, 1], got {self.epsilon!r}")

    def select(self, rng: np.random.Generator, view: DecisionView) -> int:
        if rng.random() < self.epsilon:
            return int(rng.integers(view.n_sites))
        return argmax_random_tie(rng, empirical_means(view))


@dataclass(frozen=True)
class SoftmaxExploration:
    r"""Boltzmann exploration: :math:`q(a=k) \propto \exp(\hat\psi_k / \tau)`, default
    :math:`\tau = 0.1`."""

    temperature: float = 0.1
    name: str = "softmax"

    def __post_init__(self) -> None:
        if not np.isfinite(self.temperature) or self.temperature <= 0:
            raise ValueError(
                f"softmax_temperature must be a positive number, got {self.temperature!r}"
            )

    def select(self, rng: np.random.Generator, view: DecisionView) -> int:
        probs = softmax(empirical_means(view) / self.temperature)
        return int(rng.choice(view.n_sites, p=probs))


@dataclass(frozen=True)
class RandomPolicy:
    """A uniformly random site every step."""

    name: str = "random"

    def select(self, rng: np.random.Generator, view: DecisionView) -> int:
        return int(rng.integers(view.n_sites))


@dataclass(frozen=True)
class Oracle:
    r"""The best site, :math:`\arg\max_k \psi_k`, from the true parameters (simulation only)."""

    name: str = "oracle"

    def select(self, rng: np.random.Generator, view: DecisionView) -> int:
        if view.true_psi is None:
            raise ValueError("the oracle policy needs the true psi (only a simulation has it)")
        return int(np.argmax(view.true_psi))
