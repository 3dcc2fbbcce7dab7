"""Greedy pairwise mixture reduction with a cached pairwise cost matrix.

Both Runnalls' and Salmond's methods repeatedly merge the pair of mixands of least cost by the
moment-preserving merge. The cost matrix is computed once; after a merge only the merged row
(and column) is recomputed, so a reduction from M to N mixands costs O(M^2) cost evaluations
plus O(M (M - N)) more. Salmond's method runs this numpy loop; Runnalls' runs the same
algorithm compiled (:mod:`._compiled`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from .._validate import FloatArray, IntArray, check_int
from ..mixture import GaussianMixture, symmetrize

#: ``cost(weights, means, covs, i, j) -> (n,)``: costs of merging mixands ``i[n]`` and ``j[n]``.
PairCost = Callable[[FloatArray, FloatArray, FloatArray, IntArray, IntArray], FloatArray]


def merge_moments(
    w_i: Any, m_i: FloatArray, p_i: FloatArray, w_j: Any, m_j: FloatArray, p_j: FloatArray
) -> tuple[Any, FloatArray, FloatArray]:
    r"""Moment-preserving merge of mixands i and j (broadcasts over leading axes).

    :math:`w = w_i + w_j`, :math:`m = (w_i m_i + w_j m_j)/w`,
    :math:`P = (w_i P_i + w_j P_j)/w + (w_i w_j/w^2)(m_i - m_j)(m_i - m_j)^T`.
    Shapes: w (...), m (..., d), P (..., d, d).
    """
    w = w_i + w_j
    # Two zero-weight mixands merge into a zero-weight copy of mixand i (no 0/0).
    pos = np.asarray(w) > 0
    w_safe = np.where(pos, w, 1.0)
    a = np.where(pos, w_i / w_safe, 1.0)[..., None]
    b = np.where(pos, w_j / w_safe, 0.0)[..., None]
    m = a * m_i + b * m_j
    diff = m_i - m_j
    p = (a[..., None] * p_i + b[..., None] * p_j) + (a * b)[..., None] * (
        diff[..., :, None] * diff[..., None, :]
    )
    return w, m, symmetrize(p)


def check_max_components(max_components: Any) -> int:
    return check_int(max_components, "max_components", minimum=1)


def greedy_reduce(
    mixture: GaussianMixture,
    max_components: int,
    pair_cost: PairCost,
    on_merge: Callable[[FloatArray, int], None] | None = None,
) -> GaussianMixture:
    """Merge least-cost pairs until at most ``max_components`` mixands remain.

    The merged mixand takes the smaller index; ties go to the lexicographically smallest pair;
    the surviving mixands keep their order. ``on_merge(covs, i)`` is called after mixand ``i``
    has been overwritten by a merge (for cost caches such as log-determinants).
    """
    mixture = mixture.prune()  # zero-weight mixands carry nothing: drop them first
    n = mixture.n_components
    if n <= max_components:
        return mixture
    w = np.array(mixture.weights)
    m = np.array(mixture.means)
    p = np.array(mixture.covs)
    active = np.ones(n, dtype=bool)
    cost = np.full((n, n), np.inf)
    rows, cols = np.triu_indices(n, k=1)
    cost[rows, cols] = pair_cost(w, m, p, rows, cols)
    cost[cols, rows] = cost[rows, cols]
    for _ in range(n - max_components):
        flat = int(np.argmin(cost))
        i, j = divmod(flat, n)
        if i > j:
            i, j = j, i
        w[i], m[i], p[i] = merge_moments(w[i], m[i], p[i], w[j], m[j], p[j])
        active[j] = False
        cost[j, :] = np.inf
        cost[:, j] = np.inf
        if on_merge is not None:
            on_merge(p, i)
        others = np.flatnonzero(active)
        others = others[others != i]
        if others.size:
            row = pair_cost(w, m, p, np.full(others.size, i), others)
            cost[i, others] = row
            cost[others, i] = row
    keep = np.flatnonzero(active)
    weights = w[keep]
    return GaussianMixture.unchecked(weights / weights.sum(), m[keep], p[keep])
