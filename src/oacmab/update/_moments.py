"""Compiled logit-prior moments: ``m0 = A mu``, ``S0 = A Sigma A'`` with ``A = x' (x) I_F``."""

from __future__ import annotations

import numpy as np
from numba import njit

from .._validate import FloatArray


@njit(cache=True, error_model="numpy")
def logit_moments_into(
    means: FloatArray, covs: FloatArray, x: FloatArray, m0: FloatArray, s0: FloatArray, start: int
) -> bool:  # pragma: no cover - compiled
    """Logit prior of M mixands under one context, written to rows ``start .. start+M-1``.

    means (M, d), covs (M, d, d), x (C,) with d = C F; m0 (P, F), s0 (P, F, F) outputs.
    ``m0[f] = sum_c x_c mu[cF+f]``; ``S0[f, g] = sum_a sum_c x_a x_c Sigma[aF+f, cF+g]``,
    symmetrised as ``(S0 + S0') / 2``. Returns True when ``x = 0`` (degenerate).
    """
    n_mix = means.shape[0]
    n_ctx = x.shape[0]
    n = means.shape[1] // n_ctx
    degenerate = True
    for c in range(n_ctx):
        if x[c] != 0.0:
            degenerate = False
    t = np.empty(n)
    for u in range(n_mix):
        row = start + u
        for f in range(n):
            s = 0.0
            for c in range(n_ctx):
                s += x[c] * means[u, c * n + f]
            m0[row, f] = s
        # s0[f, g] = sum_a x_a t_a[g], t_a[g] = sum_c Sigma[aF+f, cF+g] x_c, both sums in
        # order; the loops over g inside run along rows of Sigma (contiguous, vectorised).
        # Indexed directly: a view per row would cost a reference-count round trip.
        for f in range(n):
            for g in range(n):
                s0[row, f, g] = 0.0
        for a in range(n_ctx):  # rows of Sigma in order (a, then f): a sequential read
            xa = x[a]
            for f in range(n):
                for g in range(n):
                    t[g] = 0.0
                for c in range(n_ctx):
                    xc = x[c]
                    base = c * n
                    for g in range(n):
                        t[g] += covs[u, a * n + f, base + g] * xc
                for g in range(n):
                    s0[row, f, g] += xa * t[g]
        for f in range(n):
            for g in range(f):
                v = 0.5 * (s0[row, f, g] + s0[row, g, f])
                s0[row, f, g] = v
                s0[row, g, f] = v
    return degenerate
