r"""Runnalls' (2007) KL-discrimination-based greedy mixture reduction."""

from __future__ import annotations

import numpy as np

from .._validate import FloatArray, IntArray
from ..mixture import GaussianMixture, check_mixture
from ._greedy import check_max_components, greedy_reduce, merge_moments


def _logdet(p: FloatArray) -> FloatArray:
    sign, logdet = np.linalg.slogdet(p)
    return np.asarray(np.where(sign > 0, logdet, -np.inf))


class _RunnallsCost:
    """Pair costs :math:`B(i,j)` with a cache of the mixands' log-determinants."""

    def __init__(self, covs: FloatArray) -> None:
        self.logdet = _logdet(covs)

    def __call__(
        self, w: FloatArray, m: FloatArray, p: FloatArray, i: IntArray, j: IntArray
    ) -> FloatArray:
        w_ij, _, p_ij = merge_moments(w[i], m[i], p[i], w[j], m[j], p[j])
        cost = 0.5 * (w_ij * _logdet(p_ij) - w[i] * self.logdet[i] - w[j] * self.logdet[j])
        return np.asarray(cost, dtype=np.float64)

    def refresh(self, p: FloatArray, i: int) -> None:
        self.logdet[i] = _logdet(p[i])


def runnalls_cost(mixture: GaussianMixture) -> FloatArray:
    r"""Pairwise Runnalls costs, shape (M, M), symmetric with a zero diagonal:

    :math:`B(i,j) = \tfrac12[(w_i+w_j)\log|P_{ij}| - w_i\log|P_i| - w_j\log|P_j|]`, an upper
    bound on the KL discrimination lost by merging i and j (:math:`P_{ij}` the merged
    covariance).
    """
    mix = check_mixture(mixture)
    n = mix.n_components
    w, m, p = np.asarray(mix.weights), np.asarray(mix.means), np.asarray(mix.covs)
    rows, cols = np.triu_indices(n, k=1)
    out = np.zeros((n, n))
    out[rows, cols] = _RunnallsCost(p)(w, m, p, rows, cols)
    out[cols, rows] = out[rows, cols]
    return out


def runnalls_reduce(mixture: GaussianMixture, max_components: int) -> GaussianMixture:
    r"""Reduce ``mixture`` to at most ``max_components`` mixands by Runnalls' greedy method.

    Repeatedly merges (moment-preservingly) the pair of least :math:`B(i,j)`
    (:func:`runnalls_cost`). Every merge preserves the whole mixture's mean and covariance.
    A mixture already small enough is returned unchanged.
    """
    mix = check_mixture(mixture)
    n_max = check_max_components(max_components)
    if mix.n_components <= n_max:
        return mix
    fn = _RunnallsCost(np.asarray(mix.covs))
    return greedy_reduce(mix, n_max, fn, on_merge=fn.refresh)
