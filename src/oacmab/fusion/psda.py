"""Probabilistic semantic data association (PSDA) update, Algorithm 1 of the paper."""

from __future__ import annotations

from typing import Any

import numpy as np

from .._numeric import logsumexp
from .._validate import FloatArray, check_probability
from ..mixture import GaussianMixture
from ._common import mixand_posteriors, validated


def association_probabilities(log_lambda: float, fp_rate: float, n_labels: int) -> FloatArray:
    r""":math:`[\gamma_0, \gamma_1]` from :math:`\log\Lambda` and :math:`FP = p(\zeta=0)`.

    :math:`\gamma_0 \propto FP / F`, :math:`\gamma_1 \propto (1-FP)\Lambda`, normalised in log
    space so that tiny evidences do not underflow.
    """
    with np.errstate(divide="ignore"):
        log_g = np.array([np.log(fp_rate) - np.log(n_labels), np.log1p(-fp_rate) + log_lambda])
    return np.asarray(np.exp(log_g - logsumexp(log_g)))


def psda_update(
    mixture: GaussianMixture, x: Any, label: Any, fp_rate: Any
) -> tuple[GaussianMixture, FloatArray]:
    r"""PSDA measurement update of a mixture belief by a possibly wrong report ``o = label``.

    Parameters
    ----------
    mixture : GaussianMixture
        Prior :math:`\sum_u w_u \mathcal{N}(\theta; \mu_u, \Sigma_u)`, M mixands, d = C F.
    x : array (C,)
        Context :math:`x_c + x_k` of the reported site.
    label : int
        Reported label ``f`` in ``0..F-1``.
    fp_rate : float
        :math:`FP = p(\zeta = 0)` in [0, 1], the assumed probability that a report is wrong
        (a wrong report is uniform over the F labels: :math:`p(\zeta=0, o) = FP/F`).

    Returns
    -------
    mixture : GaussianMixture
        :math:`\gamma_0 \sum_u w_u \mathcal{N}_u` stacked with
        :math:`\gamma_1 \sum_u w'_u \mathcal{N}'_u` (prior mixands first; 2M mixands, minus any
        of exactly zero weight, so ``fp_rate = 0`` gives the naive update and ``fp_rate = 1``
        the prior).
    gamma : array (2,)
        :math:`[\gamma_0, \gamma_1]`, the posterior probabilities that the report is wrong /
        correct.
    """
    post, gamma, _ = psda_posterior(mixture, x, label, fp_rate)
    return post, gamma


def psda_posterior(
    mixture: GaussianMixture, x: Any, label: Any, fp_rate: Any
) -> tuple[GaussianMixture, FloatArray, float]:
    r""":func:`psda_update` and the log evidence of the report,
    :math:`\log(FP/F + (1-FP)\Lambda)`."""
    mix, ctx, lab, n_labels = validated(mixture, x, label)
    fp = check_probability(fp_rate, "fp_rate")
    post_means, post_covs, log_c = mixand_posteriors(mix, ctx, lab, n_labels)
    return _psda_combine(mix, post_means, post_covs, log_c, fp, n_labels)


def _psda_combine(
    mix: GaussianMixture,
    post_means: FloatArray,
    post_covs: FloatArray,
    log_c: FloatArray,
    fp: float,
    n_labels: int,
) -> tuple[GaussianMixture, FloatArray, float]:
    with np.errstate(divide="ignore"):
        log_w = np.log(mix.weights)
    log_wc = log_w + log_c
    log_lambda = float(logsumexp(log_wc))
    gamma = association_probabilities(log_lambda, fp, n_labels)
    with np.errstate(divide="ignore"):
        log_evidence = float(
            np.logaddexp(np.log(fp) - np.log(n_labels), np.log1p(-fp) + log_lambda)
        )
    w_post = np.exp(log_wc - log_lambda)
    weights = np.concatenate([gamma[0] * mix.weights, gamma[1] * w_post])
    weights = weights / weights.sum()
    means = np.concatenate([mix.means, post_means])
    covs = np.concatenate([mix.covs, post_covs])
    return GaussianMixture.unchecked(weights, means, covs).prune(), gamma, log_evidence
