"""Compiled logit-prior moments: ``m0 = A mu``, ``S0 = A Sigma A'`` with ``A = x' (x) I_F``.

Plain loops, no fastmath: each entry is a fixed sequence of IEEE operations (the loops over
the column ``g`` are elementwise, so the compiler may vectorise them without changing a bit).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .._validate import FloatArray


@njit(cache=True, error_model="numpy")
def logit_moments_into(
    means: FloatArray, covs: FloatArray, x: FloatArray, m0: FloatArray, s0: FloatArray, start: int
) -> bool:
    """Logit prior of M mixands under one context, written to rows ``start .. start+M-1``.

    means (M, d), covs (M, d, d), x (C,) with d = C F; m0 (P, F), s0 (P, F, F) outputs.
    ``m0[f] = sum_c x_c mu[cF+f]``; ``S0[f, g] = sum_a x_a sum_c x_c Sigma[aF+f, cF+g]``
    (``t_a[g] = sum_c Sigma[aF+f, cF+g] x_c`` first, both sums in order),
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
        for f in range(n):
            for g in range(n):
                s0[row, f, g] = 0.0
            for a in range(n_ctx):
                for g in range(n):
                    t[g] = 0.0
                for c in range(n_ctx):
                    for g in range(n):
                        t[g] += covs[u, a * n + f, c * n + g] * x[c]
                for g in range(n):
                    s0[row, f, g] += x[a] * t[g]
        for f in range(n):
            for g in range(f):
                v = 0.5 * (s0[row, f, g] + s0[row, g, f])
                s0[row, f, g] = v
                s0[row, g, f] = v
    return degenerate
