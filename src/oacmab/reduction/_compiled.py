r"""Compiled Runnalls (2007) greedy reduction on arrays, one mixture or a batch of B.

The algorithm of :func:`oacmab.reduction.runnalls_reduce` (docs of :mod:`._greedy`): the pair
costs

    B(i,j) = 0.5 [(w_i + w_j) log|P_ij| - w_i log|P_i| - w_j log|P_j|]

(``P_ij`` the covariance of the moment-preserving merge of i and j) are computed once; the
pair of least cost is merged, the merged mixand taking the smaller index; ties go to the
lexicographically smallest pair; only the merged mixand's costs are recomputed; the survivors
keep their order and their weights are renormalised.

Floating point, stated once:

* The merge is the IEEE operation sequence of :func:`._greedy.merge_moments`:
  ``a = w_i/w``, ``c = w_j/w``, ``m = a m_i + c m_j``,
  ``P = sym((a P_i + c P_j) + (a c)(dd^T))``, ``sym(X) = 0.5 (X + X^T)``.
* The cost is evaluated as ``0.5 (w log|P_ij| - (w_i log|P_i| + w_j log|P_j|))``, which is
  bitwise symmetric in (i, j) (the merged covariance is too), so the cost matrix is exactly
  symmetric whatever order a pair was evaluated in, and costs that are equal in exact
  arithmetic because two mixands are copies of each other are equal in floating point: the
  tie rule (lexicographically smallest pair) decides them, not rounding.
* ``log|P|`` is ``2 sum_k log L_kk`` of a right-looking Cholesky factor (each entry updated in
  the order ``k = 0, 1, ...``); ``-inf`` when a pivot is not > 0 or NaN: a singular or
  indefinite matrix, which between SPD mixands only happens when a merged covariance is singular
  to working precision. Then a merged ``-inf`` makes the cost ``-inf`` (that pair is merged
  first), a mixand's own ``-inf`` makes its costs ``+inf`` or NaN; NaN costs are chosen first
  (``numpy.argmin``'s rule).
* Covariances are symmetrised on entry (``0.5 (P + P^T)``, a no-op for the exactly symmetric
  covariances of a :class:`~oacmab.mixture.GaussianMixture` built by its constructor), so
  each merged ``P_ij`` is exactly symmetric and its costs read one triangle.

No fastmath: every result is a fixed sequence of IEEE operations, so a mixture's result does
not depend on the other mixtures of a batch (``tests/test_reduction.py`` checks it bit for
bit).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .._validate import FloatArray, IntArray


@njit(cache=True, error_model="numpy")
def _chol_logdet(s: FloatArray) -> float:
    """``log|S|`` of the SPD ``S`` (d, d) held in the upper triangle of ``s`` (``s[l, k]``,
    ``k >= l``; row l becomes column l of the lower factor), by Cholesky; destroys ``s``.
    ``-inf`` when a pivot is not positive (singular or indefinite to working precision)."""
    d = s.shape[0]
    acc = 0.0
    for j in range(d):
        piv = s[j, j]
        if not piv > 0.0:
            return -math.inf
        r = math.sqrt(piv)
        acc += math.log(r)
        for t in range(j + 1, d):
            s[j, t] = s[j, t] / r
        for k in range(j + 1, d):
            lk = s[j, k]
            for t in range(k, d):
                s[k, t] = s[k, t] - s[j, t] * lk
    return 2.0 * acc


@njit(cache=True, error_model="numpy")
def _own_logdet(p: FloatArray, u: int, s: FloatArray) -> float:
    """``log|P_u|`` of mixand u of ``p`` (n, d, d), through the scratch ``s`` (d, d)."""
    d = s.shape[0]
    for l in range(d):
        for t in range(l, d):
            s[l, t] = p[u, l, t]
    return _chol_logdet(s)


@njit(cache=True, error_model="numpy")
def _pair_cost(
    w: FloatArray,
    m: FloatArray,
    p: FloatArray,
    logdet: FloatArray,
    i: int,
    j: int,
    s: FloatArray,
    diff: FloatArray,
) -> float:
    """``B(i,j)`` of mixands i, j of (w (n,), m (n, d), p (n, d, d)) with their
    log-determinants ``logdet`` (n,); ``s`` (d, d) and ``diff`` (d,) are scratch."""
    d = s.shape[0]
    wi = w[i]
    wj = w[j]
    wt = wi + wj
    if wt > 0.0:
        a = wi / wt
        c = wj / wt
    else:  # two zero weights: a zero-weight copy of i (as merge_moments)
        a = 1.0
        c = 0.0
    ac = a * c
    for t in range(d):
        diff[t] = m[i, t] - m[j, t]
    for l in range(d):
        dl = diff[l]
        for t in range(l, d):
            s[l, t] = (a * p[i, l, t] + c * p[j, l, t]) + ac * (dl * diff[t])
    ld = _chol_logdet(s)
    return float(0.5 * (wt * ld - (wi * logdet[i] + wj * logdet[j])))


@njit(cache=True, error_model="numpy")
def _merge_into(
    w: FloatArray, m: FloatArray, p: FloatArray, i: int, j: int, t: FloatArray, diff: FloatArray
) -> None:
    """Overwrite mixand i by the moment-preserving merge of i and j (merge_moments'
    operations); ``t`` (d, d) and ``diff`` (d,) scratch."""
    d = t.shape[0]
    wi = w[i]
    wj = w[j]
    wt = wi + wj
    if wt > 0.0:
        a = wi / wt
        c = wj / wt
    else:
        a = 1.0
        c = 0.0
    ac = a * c
    for k in range(d):
        diff[k] = m[i, k] - m[j, k]
    for k in range(d):
        m[i, k] = a * m[i, k] + c * m[j, k]
    for k in range(d):
        dk = diff[k]
        for l in range(d):
            t[k, l] = (a * p[i, k, l] + c * p[j, k, l]) + ac * (dk * diff[l])
    for k in range(d):
        for l in range(d):
            p[i, k, l] = 0.5 * (t[k, l] + t[l, k])
    w[i] = wt


@njit(cache=True, error_model="numpy")
def _load(
    w_in: FloatArray,
    m_in: FloatArray,
    p_in: FloatArray,
    w: FloatArray,
    m: FloatArray,
    p: FloatArray,
    logdet: FloatArray,
    s: FloatArray,
) -> None:
    """Copy one mixture (w_in (n,), m_in (n, d), p_in (n, d, d)) into the work arrays,
    covariances symmetrised, and the mixands' log-determinants into ``logdet``."""
    n, d = m_in.shape
    for u in range(n):
        w[u] = w_in[u]
        for k in range(d):
            m[u, k] = m_in[u, k]
        for k in range(d):
            for l in range(d):
                p[u, k, l] = 0.5 * (p_in[u, k, l] + p_in[u, l, k])
    for u in range(n):
        logdet[u] = _own_logdet(p, u, s)


@njit(cache=True, error_model="numpy")
def reduce_batch(
    w_in: FloatArray,
    m_in: FloatArray,
    p_in: FloatArray,
    w_out: FloatArray,
    m_out: FloatArray,
    p_out: FloatArray,
    merges: IntArray,
) -> None:
    """Reduce mixture b of (w_in (B, n), m_in (B, n, d), p_in (B, n, d, d)) to
    ``N = w_out.shape[1]`` mixands, for every b, into w_out (B, N), m_out (B, N, d),
    p_out (B, N, d, d); ``merges`` (B, n - N, 2) receives the merged pairs (i < j), in order.
    Scratch arrays are allocated once per call."""
    n_b, n, d = m_in.shape
    n_keep = w_out.shape[1]
    w = np.empty(n)
    m = np.empty((n, d))
    p = np.empty((n, d, d))
    logdet = np.empty(n)
    cost = np.empty((n, n))
    active = np.empty(n, dtype=np.bool_)
    s = np.empty((d, d))
    diff = np.empty(d)
    for b in range(n_b):
        _load(w_in[b], m_in[b], p_in[b], w, m, p, logdet, s)
        for u in range(n):
            active[u] = True
        for i in range(n):
            for j in range(i + 1, n):
                cost[i, j] = _pair_cost(w, m, p, logdet, i, j, s, diff)
        for step in range(n - n_keep):
            # least cost over the active pairs i < j in lexicographic order: the first NaN,
            # else the first minimum (numpy.argmin's rule on the symmetric matrix)
            bi = -1
            bj = -1
            best = math.inf
            for i in range(n):
                if not active[i]:
                    continue
                for j in range(i + 1, n):
                    if not active[j]:
                        continue
                    c = cost[i, j]
                    if bi < 0 or c < best or (c != c and best == best):
                        bi = i
                        bj = j
                        best = c
                    if best != best:
                        break
                if best != best:
                    break
            merges[b, step, 0] = bi
            merges[b, step, 1] = bj
            _merge_into(w, m, p, bi, bj, s, diff)
            active[bj] = False
            logdet[bi] = _own_logdet(p, bi, s)
            for k in range(n):
                if active[k] and k != bi:
                    c = _pair_cost(w, m, p, logdet, bi, k, s, diff)
                    if k < bi:
                        cost[k, bi] = c
                    else:
                        cost[bi, k] = c
        total = 0.0
        for u in range(n):
            if active[u]:
                total += w[u]
        q = 0
        for u in range(n):
            if active[u]:
                w_out[b, q] = w[u] / total
                for k in range(d):
                    m_out[b, q, k] = m[u, k]
                for k in range(d):
                    for l in range(d):
                        p_out[b, q, k, l] = p[u, k, l]
                q += 1


@njit(cache=True, error_model="numpy")
def cost_matrix(w_in: FloatArray, m_in: FloatArray, p_in: FloatArray, out: FloatArray) -> None:
    """All pair costs of one mixture (w (n,), m (n, d), p (n, d, d)) into ``out`` (n, n),
    symmetric with a zero diagonal."""
    n, d = m_in.shape
    w = np.empty(n)
    m = np.empty((n, d))
    p = np.empty((n, d, d))
    logdet = np.empty(n)
    s = np.empty((d, d))
    diff = np.empty(d)
    _load(w_in, m_in, p_in, w, m, p, logdet, s)
    for i in range(n):
        out[i, i] = 0.0
        for j in range(i + 1, n):
            c = _pair_cost(w, m, p, logdet, i, j, s, diff)
            out[i, j] = c
            out[j, i] = c
