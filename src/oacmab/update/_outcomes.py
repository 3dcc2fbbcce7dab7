r"""The compiled glue of :func:`oacmab.update.laplace.solve_outcomes` around the kernel.

``P`` mixands of ``K`` arms (arm ``k`` has ``M_k`` of them, rows in arm order), ``F`` outcomes:
``B = P F`` Laplace problems, ordered (arm, outcome, mixand), each a chain of one
(arm, outcome) over its mixands (problem (k, o, u) warm-starts from (k, o, u - 1)).
:func:`problem_list` builds the problem list for :func:`.laplace.outcome_table`, which runs
:func:`._kernel.laplace_logits_kernel` on it (from Python: a compiled caller would compile the
kernel into its own code again), and :func:`scatter_outcomes` puts
:math:`\log\mathcal{C}_u(o)` and :math:`\mathrm{KL}_u(o)` into (P, F) tables."""

from __future__ import annotations

import numpy as np
from numba import njit

from .._validate import FloatArray, IntArray


@njit(cache=True, error_model="numpy")
def problem_list(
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
def scatter_outcomes(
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
