r"""The compiled solves of :func:`oacmab.update.laplace.solve_outcomes`, in one call.

``P`` mixands of ``K`` arms (arm ``k`` has ``M_k`` of them, rows in arm order), ``F`` outcomes:
``B = P F`` Laplace problems, ordered (arm, outcome, mixand), each a chain of one
(arm, outcome) over its mixands (problem (k, o, u) warm-starts from (k, o, u - 1)). From the
logit priors ``m0`` (P, F), ``s0`` (P, F, F) and the per-arm flags ``x_k = 0``,
:func:`outcome_table` builds the problem list, runs the three phases of
:func:`._kernel.laplace_logits_kernel` (priors, Newton modes, summaries) exactly as it does,
and scatters the log evidences :math:`\log\mathcal{C}_u(o)` and
:math:`\mathrm{KL}_u(o)` into (P, F) tables. Everything between the phases is allocated here,
in compiled code: no Python between them and nothing cached that a caller could alter.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .._validate import FloatArray, IntArray
from . import _lanes as ln
from ._kernel import _MAX_ITER, _prepare_priors, _solve_modes, _summaries


@njit(cache=True, error_model="numpy")
def outcome_table(
    m0: FloatArray,
    s0: FloatArray,
    arm_degenerate: np.ndarray,
    n_mix: IntArray,
    tol: float,
    max_iter: int,
    n_lanes: int,
) -> tuple[FloatArray, FloatArray, np.ndarray, int]:  # pragma: no cover - compiled
    """Laplace solves of every (mixand, outcome) of K arms.

    Parameters
    ----------
    m0 : (P, F) logit prior means; s0 : (P, F, F) logit prior covariances (rows in arm order,
    ``P = sum_k M_k``); arm_degenerate : (K,) bool, True where arm k's context is 0;
    n_mix : (K,) the mixand counts M_k (>= 1); tol, max_iter, n_lanes : as for
    :func:`._kernel.laplace_logits_kernel`.

    Returns
    -------
    log_c : (P, F), ``log_c[p, o]`` the log evidence of mixand row p for outcome o;
    kl : (P, F), its KL between the logit posterior and prior; status : (B,) int8 codes of
    :class:`~oacmab.update.result.LaplaceStatus`, problems in (arm, outcome, mixand) order;
    worst : the largest status code (-1 when B = 0).
    """
    n_arms = n_mix.shape[0]
    n_prior, n = m0.shape[0], m0.shape[1]
    n_prob = n_prior * n
    degenerate = np.empty(n_prior, dtype=np.bool_)
    prior_index = np.empty(n_prob, dtype=np.int64)
    labels = np.empty(n_prob, dtype=np.int64)
    warm = np.empty(n_prob, dtype=np.bool_)
    b = 0
    first = 0
    for k in range(n_arms):
        m = n_mix[k]
        for u in range(m):
            degenerate[first + u] = arm_degenerate[k]
        for o in range(n):
            for u in range(m):
                prior_index[b] = first + u
                labels[b] = o
                warm[b] = u > 0
                b += 1
        first += m
    # the three phases, as laplace_logits_kernel runs them (want_cov False)
    lanes = ln.lane_count(min(n_lanes, max(n_prob, n_prior)))
    p0, logdet0, prior_ok, e0, tl0 = _prepare_priors(m0, s0, degenerate, lanes)
    z_out = np.empty((n_prob, n))
    at_mode = np.zeros((n_prob, n + 3))
    iterations = np.zeros(n_prob, dtype=np.int64)
    status = np.full(n_prob, _MAX_ITER, dtype=np.int8)
    _solve_modes(
        m0, s0, degenerate, p0, e0, tl0, prior_ok, prior_index, labels, warm, tol, max_iter, lanes,
        z_out, at_mode, iterations, status,
    )  # fmt: skip
    sz_out = np.empty((0, n, n))
    log_ev = np.empty(n_prob)
    kl_b = np.empty(n_prob)
    _summaries(
        s0, p0, logdet0, prior_index, labels, z_out, at_mode, status, False, lanes,
        sz_out, log_ev, kl_b,
    )  # fmt: skip
    log_c = np.empty((n_prior, n))
    kl = np.empty((n_prior, n))
    worst = -1
    for b in range(n_prob):
        q, o = prior_index[b], labels[b]
        log_c[q, o] = log_ev[b]
        kl[q, o] = kl_b[b]
        worst = max(worst, int(status[b]))
    return log_c, kl, status, worst
