r"""Salmond's (1990) joining-algorithm mixture reduction."""

from __future__ import annotations

import numpy as np

from .._validate import FloatArray, IntArray
from ..mixture import GaussianMixture, check_mixture
from ._greedy import check_max_components, greedy_reduce


def salmond_cost(mixture: GaussianMixture) -> FloatArray:
    r"""Pairwise Salmond distances, shape (M, M), symmetric with a zero diagonal:
    :math:`D(i,j) = \frac{w_i w_j}{w_i + w_j}(m_i - m_j)^T P^{-1}(m_i - m_j)`, with ``P`` the
    whole mixture's covariance."""
    mix = check_mixture(mixture)
    chol = np.linalg.cholesky(mix.cov())
    n = mix.n_components
    w = np.asarray(mix.weights)
    white = np.linalg.solve(chol, np.asarray(mix.means).T).T  # (M, d): L^-1 m
    diff = white[:, None, :] - white[None, :, :]
    maha = np.einsum("ijd,ijd->ij", diff, diff)
    wsum = w[:, None] + w[None, :]
    ww = np.outer(w, w) / np.where(wsum > 0, wsum, 1.0)
    out = ww * maha
    out[np.arange(n), np.arange(n)] = 0.0
    return np.asarray(out)


def salmond_reduce(mixture: GaussianMixture, max_components: int) -> GaussianMixture:
    r"""Reduce ``mixture`` to at most ``max_components`` mixands by Salmond's greedy method.

    Repeatedly merges (moment-preservingly) the pair of least :math:`D(i,j)`
    (:func:`salmond_cost`). ``P`` is the covariance of the whole mixture, which the
    moment-preserving merges leave unchanged, so it is factorised once.
    """
    mix = check_mixture(mixture)
    n_max = check_max_components(max_components)
    if mix.n_components <= n_max:
        return mix
    chol = np.linalg.cholesky(mix.cov())

    def cost(w: FloatArray, m: FloatArray, p: FloatArray, i: IntArray, j: IntArray) -> FloatArray:
        diff = np.linalg.solve(chol, (m[j] - m[i]).T).T
        return np.asarray((w[i] * w[j] / (w[i] + w[j])) * np.einsum("nd,nd->n", diff, diff))

    return greedy_reduce(mix, n_max, cost)
