r"""Runnalls' (2007) KL-discrimination-based greedy mixture reduction.

The greedy loop runs compiled (:mod:`._compiled`, which states its floating-point rules):
one mixture at a time (:func:`runnalls_reduce`) or many in one call
(:func:`runnalls_reduce_batch`), with the same result for each mixture, bit for bit.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .._validate import FloatArray
from ..mixture import GaussianMixture, check_mixture
from ._compiled import runnalls_cost_array, runnalls_reduce_arrays
from ._greedy import check_max_components


def runnalls_cost(mixture: GaussianMixture) -> FloatArray:
    r"""Pairwise Runnalls costs, shape (M, M), symmetric with a zero diagonal:

    :math:`B(i,j) = \tfrac12[(w_i+w_j)\log|P_{ij}| - w_i\log|P_i| - w_j\log|P_j|]`, an upper
    bound on the KL discrimination lost by merging i and j (:math:`P_{ij}` the merged
    covariance). The costs :func:`runnalls_reduce` compares (log-determinants by Cholesky).
    """
    mix = check_mixture(mixture)
    return runnalls_cost_array(mix.weights, mix.means, mix.covs)


def runnalls_reduce(mixture: GaussianMixture, max_components: int) -> GaussianMixture:
    r"""Reduce ``mixture`` to at most ``max_components`` mixands by Runnalls' greedy method.

    Zero-weight mixands are dropped first; then the pair of least :math:`B(i,j)`
    (:func:`runnalls_cost`) is merged (moment-preservingly) until ``max_components``
    remain: the merged mixand takes the smaller index, ties go to the lexicographically
    smallest pair, the survivors keep their order. Every merge preserves the whole mixture's
    mean and covariance. A mixture already small enough is returned unchanged.
    """
    mix = check_mixture(mixture)
    return _reduce([mix], check_max_components(max_components))[0]


def runnalls_reduce_batch(
    mixtures: Sequence[GaussianMixture], max_components: int
) -> list[GaussianMixture]:
    """``[runnalls_reduce(mix, max_components) for mix in mixtures]``, bit for bit, with one
    compiled call for all the mixtures of one dimension and one size (after pruning)."""
    n_max = check_max_components(max_components)
    return _reduce([check_mixture(mix, f"mixtures[{b}]") for b, mix in enumerate(mixtures)], n_max)


def _reduce(mixtures: list[GaussianMixture], n_max: int) -> list[GaussianMixture]:
    """The reduction of checked mixtures: those above ``n_max`` mixands pruned, then reduced in
    one compiled call per (size, dimension) group; the others returned as they are."""
    out = list(mixtures)
    groups: dict[tuple[int, int], list[int]] = {}
    for b, mix in enumerate(out):
        if mix.n_components <= n_max:
            continue
        out[b] = mix = mix.prune()
        if mix.n_components > n_max:
            groups.setdefault((mix.n_components, mix.dim), []).append(b)
    for idx in groups.values():
        w, m, p, _ = runnalls_reduce_arrays(
            np.stack([out[b].weights for b in idx]),
            np.stack([out[b].means for b in idx]),
            np.stack([out[b].covs for b in idx]),
            n_max,
        )
        for q, b in enumerate(idx):
            out[b] = GaussianMixture.unchecked(w[q], m[q], p[q])
    return out
