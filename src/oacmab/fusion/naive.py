"""Naive fusion: Bayes' rule on every mixand, the observation taken at face value."""

from __future__ import annotations

from typing import Any

import numpy as np

from .._numeric import logsumexp
from ..mixture import GaussianMixture
from ._common import mixand_posteriors, validated


def naive_update(mixture: GaussianMixture, x: Any, label: Any) -> GaussianMixture:
    r"""Posterior mixture :math:`p(\theta \mid o=f) \propto p(o=f\mid\theta)\sum_u w_u
    \mathcal{N}_u(\theta)` with each mixand updated by Laplace (eq. posterior).

    mixture: M mixands over theta (d = C F); x: context (C,); label: f in 0..F-1.
    Weights :math:`w'_u = w_u \mathcal{C}_u / \sum_v w_v \mathcal{C}_v`, computed in log space.
    Returns a new mixture of M mixands (:class:`~oacmab.fusion.NaiveFusion` also returns the
    log evidence).
    """
    return naive_posterior(mixture, x, label)[0]


def naive_posterior(mixture: GaussianMixture, x: Any, label: Any) -> tuple[GaussianMixture, float]:
    r""":func:`naive_update` and the log evidence :math:`\log\Lambda = \log\sum_u w_u
    \mathcal{C}_u` of the observation."""
    mix, ctx, lab, n_labels = validated(mixture, x, label)
    post_means, post_covs, log_c = mixand_posteriors(mix, ctx, lab, n_labels)
    with np.errstate(divide="ignore"):
        log_w = np.log(mix.weights) + log_c
    log_lambda = float(logsumexp(log_w))
    weights = np.exp(log_w - log_lambda)
    return GaussianMixture.unchecked(weights, post_means, post_covs).prune(), log_lambda
