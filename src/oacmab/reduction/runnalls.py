r"""Runnalls' (2007) KL-discrimination-based greedy mixture reduction.

The greedy loop runs compiled (:mod:`._compiled`, which states its floating-point rules):
one mixture at a time (:func:`runnalls_reduce`) or many in one call
(:func:`runnalls_reduce_batch`), with the same result for each mixture, bit for bit.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .._validate import FloatArray, IntArray
from ..mixture import GaussianMixture, check_mixture
from ._compiled import cost_matrix, reduce_batch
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


def _stack(x: Any, ndim: int, name: str) -> FloatArray:
    arr = np.ascontiguousarray(x, dtype=np.float64)
    if arr.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {arr.shape}")
    return arr


def runnalls_reduce_arrays(
    weights: Any, means: Any, covs: Any, max_components: int
) -> tuple[FloatArray, FloatArray, FloatArray, IntArray]:
    """Runnalls' greedy reduction of B mixtures of n mixands each, to ``N = min(n,
    max_components)`` mixands each, in one compiled call.

    Args:
        weights: ``(B, n)``, positive (zero-weight mixands must be pruned first: each
            mixture's weights are renormalised, not checked).
        means: ``(B, n, d)``; covs: ``(B, n, d, d)`` symmetric positive definite.
        max_components: ``N >= 1``.

    Returns:
        ``(weights (B, N), means (B, N, d), covs (B, N, d, d), merges (B, n - N, 2))``:
        the reduced mixtures and, per mixture, the merged pairs ``(i, j)``, ``i < j``, in
        the order merged (indices into the input; the merge is stored at ``i``).
    """
    w = _stack(weights, 2, "weights")
    m = _stack(means, 3, "means")
    p = _stack(covs, 4, "covs")
    n_b, n = w.shape
    if m.shape[:2] != (n_b, n) or m.shape[2] < 1:
        raise ValueError(f"means must have shape (B, n, d) = ({n_b}, {n}, d), got {m.shape}")
    d = m.shape[2]
    if p.shape != (n_b, n, d, d):
        raise ValueError(f"covs must have shape (B, n, d, d) = {(n_b, n, d, d)}, got {p.shape}")
    if n < 1:
        raise ValueError("weights must hold at least one mixand per mixture, got n = 0")
    n_keep = min(n, check_max_components(max_components))
    w_out = np.empty((n_b, n_keep))
    m_out = np.empty((n_b, n_keep, d))
    p_out = np.empty((n_b, n_keep, d, d))
    merges = np.empty((n_b, n - n_keep, 2), dtype=np.int64)
    reduce_batch(w, m, p, w_out, m_out, p_out, merges)
    return w_out, m_out, p_out, merges


def runnalls_cost_array(weights: FloatArray, means: FloatArray, covs: FloatArray) -> FloatArray:
    """The (n, n) matrix of ``B(i,j)`` of one mixture (w (n,), m (n, d), p (n, d, d)), by
    the compiled cost of the reduction."""
    w = np.ascontiguousarray(weights, dtype=np.float64)
    m = np.ascontiguousarray(means, dtype=np.float64)
    p = np.ascontiguousarray(covs, dtype=np.float64)
    out = np.empty((w.shape[0], w.shape[0]))
    cost_matrix(w, m, p, out)
    return out
