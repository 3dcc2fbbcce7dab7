r"""The compiled glue of :func:`oacmab.update.laplace.solve_outcomes` around the kernel.

``P`` mixands of ``K`` arms (arm ``k`` has ``M_k`` of them, rows in arm order), ``F`` outcomes:
``B = P F`` Laplace problems, ordered (arm, outcome, mixand), each a chain of one
(arm, outcome) over its mixands (problem (k, o, u) warm-starts from (k, o, u - 1)). From the
logit priors ``m0`` (P, F), ``s0`` (P, F, F) and the per-arm flags ``x_k = 0``,
:func:`outcome_table` builds the problem list (compiled), runs the kernel
:func:`._kernel.laplace_logits_kernel` on it and scatters the log evidences
:math:`\log\mathcal{C}_u(o)` and :math:`\mathrm{KL}_u(o)` into (P, F) tables (compiled).
Nothing is cached that a caller could alter. The kernel is called from Python, not from a
compiled caller: a compiled caller links the kernel's code into its own and has LLVM optimise
it again, which costs seconds of compilation per caller on a fresh install (the lockstep
simulator and :func:`~oacmab.update.laplace.solve_logits` call the same entry).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .._validate import FloatArray, IntArray
from ._kernel import laplace_logits_kernel


@njit(cache=True, error_model="numpy")
def _problem_list(
    arm_degenerate: np.ndarray, n_mix: IntArray, n_labels: int
) -> tuple[np.ndarray, IntArray, IntArray, np.ndarray]:
    """Per mixand row: degenerate (P,); per problem, in (arm, outcome, mixand) order:
    prior_index, labels, warm (B,) (see the module docstring)."""
    n_arms = n_mix.shape[0]
    n_prior = 0
    for k in range(n_arms):
        n_prior += n_mix[k]
    n_prob = n_prior * n_labels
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
        for o in range(n_labels):
            for u in range(m):
                prior_index[b] = first + u
                labels[b] = o
                warm[b] = u > 0
                b += 1
        first += m
    return degenerate, prior_index, labels, warm


@njit(cache=True, error_model="numpy")
def _scatter(
    prior_index: IntArray,
    labels: IntArray,
    log_ev: FloatArray,
    kl_b: FloatArray,
    status: np.ndarray,
    n_prior: int,
    n_labels: int,
) -> tuple[FloatArray, FloatArray, int]:
    """The per-problem log evidences and KLs into (P, F) tables, and the largest status code
    (-1 when there is no problem)."""
    log_c = np.empty((n_prior, n_labels))
    kl = np.empty((n_prior, n_labels))
    worst = -1
    for b in range(prior_index.shape[0]):
        q, o = prior_index[b], labels[b]
        log_c[q, o] = log_ev[b]
        kl[q, o] = kl_b[b]
        worst = max(worst, int(status[b]))
    return log_c, kl, worst


def outcome_table(
    m0: FloatArray,
    s0: FloatArray,
    arm_degenerate: np.ndarray,
    n_mix: IntArray,
    tol: float,
    max_iter: int,
    n_lanes: int,
) -> tuple[FloatArray, FloatArray, np.ndarray, int]:
    """Laplace solves of every (mixand, outcome) of K arms.

    Parameters
    ----------
    m0 : (P, F) logit prior means; s0 : (P, F, F) logit prior covariances (rows in arm order,
    ``P = sum_k M_k``); arm_degenerate : (K,) bool, True where arm k's context is 0;
    n_mix : (K,) int64, the mixand counts M_k (>= 1); tol, max_iter, n_lanes : as for
    :func:`._kernel.laplace_logits_kernel`.

    Returns
    -------
    log_c : (P, F), ``log_c[p, o]`` the log evidence of mixand row p for outcome o;
    kl : (P, F), its KL between the logit posterior and prior; status : (B,) int8 codes of
    :class:`~oacmab.update.result.LaplaceStatus`, problems in (arm, outcome, mixand) order;
    worst : the largest status code (-1 when B = 0).
    """
    n_prior, n_labels = m0.shape
    degenerate, prior_index, labels, warm = _problem_list(arm_degenerate, n_mix, n_labels)
    _, _, _, log_ev, kl_b, _, status = laplace_logits_kernel(
        m0, s0, degenerate, prior_index, labels, warm, tol, max_iter, False, n_lanes
    )
    log_c, kl, worst = _scatter(prior_index, labels, log_ev, kl_b, status, n_prior, n_labels)
    return log_c, kl, status, int(worst)
