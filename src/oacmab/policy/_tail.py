r"""The arithmetic of the expected free energy after the Laplace solves, compiled.

Given per arm k, mixand u and outcome o the log weight :math:`\log w_u`, the Laplace log evidence
:math:`\log\mathcal{C}_u(o)` and :math:`\mathrm{KL}_u(o)` (docs/math.md, 'Expected free
energy'), :func:`efe_tail` returns per arm

.. math::
    q(o) = \sum_u w_u\,\mathcal{C}_u(o) \quad\text{(eq. qo)},\qquad
    \text{risk} = \sum_o q(o)\log\frac{q(o)}{p_{ev}(o)},\qquad
    \text{ambiguity} = -\sum_o\sum_u w_u\,\mathcal{C}_u(o)\,[\log\mathcal{C}_u(o) +
    \mathrm{KL}_u(o)],

with ``renormalize`` dividing :math:`q(o)` and the ambiguity weights
:math:`w_u\mathcal{C}_u(o)` by :math:`Z = \sum_o q(o)`.

Symbols and shapes: K arms, M mixands per arm (padded), F outcomes.

- ``log_w`` (K, M): :math:`\log w_u`; padded mixands have :math:`-\infty`.
- ``log_c`` (K, M, F): :math:`\log\mathcal{C}_u(o)`; ``kl`` (K, M, F): :math:`\mathrm{KL}_u(o)`.
- ``log_pref`` (F,): :math:`\log p_{ev}(o)`, the log evolutionary prior.

:math:`\log q(o)` is a log-sum-exp over mixands with the peak
:math:`\max_u \log w_u\mathcal{C}_u(o)` factored out (a peak of :math:`-\infty` is taken as 0, so
:math:`q(o) = 0`, :math:`\log q(o) = -\infty`). A term whose weight
:math:`w_u\mathcal{C}_u(o)` is 0 contributes 0 to the ambiguity (padded mixands, underflow), and
an outcome with :math:`q(o) = 0` contributes 0 to the risk (:math:`0 \log 0 = 0`). Each arm is
computed on its own, in a fixed order, so its values do not depend on the other arms of the
batch (the lockstep simulator relies on it).

Plain loops with NumPy's elementary functions, no fastmath: every value is a fixed sequence of
IEEE operations and calls of the C library's ``exp`` and ``log``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .._validate import FloatArray, IntArray


@njit(cache=True, error_model="numpy")
def efe_tail(
    log_w: FloatArray,
    log_c: FloatArray,
    kl: FloatArray,
    log_pref: FloatArray,
    renormalize: bool,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Risk (K,), ambiguity (K,) and q(o) (K, F) of K arms; see the module docstring."""
    n_arms, n_mix, n_labels = log_c.shape
    risk = np.empty(n_arms)
    ambiguity = np.empty(n_arms)
    q = np.empty((n_arms, n_labels))
    peak = np.empty(n_labels)  # max_u log w_u C_u(o)
    total = np.empty(n_labels)  # sum_u exp(log w_u C_u(o) - peak(o))
    weighted = np.empty(n_labels)  # sum_u exp(... - peak(o)) [log C_u(o) + KL_u(o)]
    log_q = np.empty(n_labels)
    for k in range(n_arms):
        for o in range(n_labels):
            peak[o] = -np.inf
            total[o] = 0.0
            weighted[o] = 0.0
        for u in range(n_mix):
            lw = log_w[k, u]
            if lw == -np.inf:  # a padded mixand: weight 0
                continue
            for o in range(n_labels):
                peak[o] = max(peak[o], lw + log_c[k, u, o])
        for o in range(n_labels):
            if not math.isfinite(peak[o]):
                peak[o] = 0.0
        for u in range(n_mix):
            lw = log_w[k, u]
            if lw == -np.inf:
                continue
            for o in range(n_labels):
                lc = log_c[k, u, o]
                e = np.exp(lw + lc - peak[o])
                total[o] += e
                weighted[o] += 0.0 if e == 0.0 else e * (lc + kl[k, u, o])
        amb = 0.0
        for o in range(n_labels):
            scale = np.exp(peak[o])
            amb += scale * weighted[o]
            log_q[o] = np.log(total[o]) + peak[o]
        amb = -amb
        if renormalize:
            top = -np.inf
            for o in range(n_labels):
                top = max(top, log_q[o])
            if not math.isfinite(top):
                top = 0.0
            z = 0.0
            for o in range(n_labels):
                z += np.exp(log_q[o] - top)
            log_z = np.log(z) + top
            for o in range(n_labels):
                log_q[o] -= log_z
            amb *= np.exp(-log_z)
        r = 0.0
        for o in range(n_labels):
            qo = np.exp(log_q[o])
            q[k, o] = qo
            r += 0.0 if qo == 0.0 else qo * (log_q[o] - log_pref[o])
        risk[k] = r
        ambiguity[k] = amb
    return risk, ambiguity, q


@njit(cache=True, error_model="numpy")
def pad_mixands(
    rows_log_w: FloatArray, rows_log_c: FloatArray, rows_kl: FloatArray, n_mix: IntArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    r"""Rows of P = sum_k M_k mixands, arms in order (log_w (P,), log_c and kl (P, F)), into
    the padded (K, M) and (K, M, F) arrays of :func:`efe_tail`, M = max_k M_k; padded mixands
    get log weight :math:`-\infty`, log C 0 and KL 0. ``n_mix`` (K,) holds the counts M_k."""
    n_arms, n_labels = n_mix.shape[0], rows_log_c.shape[1]
    m_max = 0
    for a in range(n_arms):
        m_max = max(m_max, n_mix[a])
    log_w = np.full((n_arms, m_max), -np.inf)
    log_c = np.zeros((n_arms, m_max, n_labels))
    kl = np.zeros((n_arms, m_max, n_labels))
    row = 0
    for a in range(n_arms):
        for u in range(n_mix[a]):
            log_w[a, u] = rows_log_w[row]
            for o in range(n_labels):
                log_c[a, u, o] = rows_log_c[row, o]
                kl[a, u, o] = rows_kl[row, o]
            row += 1
    return log_w, log_c, kl
