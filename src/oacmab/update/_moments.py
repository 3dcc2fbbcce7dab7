"""Compiled logit-prior moments: ``m0 = A mu``, ``S0 = A Sigma A'`` with ``A = x' (x) I_F``.

The rows of ``S0`` are computed ``VW`` columns at a time with the explicit vectors of
:mod:`oacmab._simd` (F = 12 fills 12 of 16 lanes; the lanes past F are computed from whatever
follows in memory and dropped). Every lane performs the scalar operations of the plain loop,
in its order, so the result is bitwise that of the loop over ``g``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .._simd import VW, vload, vsplat, vstore
from .._validate import FloatArray


@njit(cache=True, error_model="numpy", inline="always")
def _s0_rows(
    src: FloatArray,
    base: int,
    x: FloatArray,
    n: int,
    acc: FloatArray,
    s0: FloatArray,
    row: int,
) -> None:  # pragma: no cover - compiled
    """``s0[row, f, g] = sum_a x_a sum_c x_c Sigma[aF+f, cF+g]`` (both sums in order, from
    0.0) for one mixand whose ``Sigma`` (d, d) starts at flat position ``base`` of ``src``.

    Each vector load reads ``VW`` consecutive entries from ``base + (aF+f) d + cF + g0``: up
    to ``acc.shape[0] - F`` entries past the row's block, which the caller guarantees are in
    ``src``. ``acc`` (width,) holds one row of S0, ``width`` = F rounded up to ``VW``.
    """
    n_ctx = x.shape[0]
    d = n_ctx * n
    width = acc.shape[0]
    for f in range(n):
        for g0 in range(0, width, VW):
            sv = vsplat(0.0)
            for a in range(n_ctx):
                r0 = base + (a * n + f) * d + g0
                t = vsplat(0.0)
                for c in range(n_ctx):
                    t = t + vload(src, r0 + c * n) * vsplat(x[c])
                sv = sv + vsplat(x[a]) * t
            vstore(acc, g0, sv)
        for g in range(n):
            s0[row, f, g] = acc[g]


@njit(cache=True, error_model="numpy")
def logit_moments_into(
    means: FloatArray, covs: FloatArray, x: FloatArray, m0: FloatArray, s0: FloatArray, start: int
) -> bool:  # pragma: no cover - compiled
    """Logit prior of M mixands under one context, written to rows ``start .. start+M-1``.

    means (M, d), covs (M, d, d), x (C,) with d = C F; m0 (P, F), s0 (P, F, F) outputs.
    ``m0[f] = sum_c x_c mu[cF+f]``; ``S0[f, g] = sum_a x_a sum_c x_c Sigma[aF+f, cF+g]``
    (``t_a[g] = sum_c Sigma[aF+f, cF+g] x_c`` first, both sums in order),
    symmetrised as ``(S0 + S0') / 2``. Returns True when ``x = 0`` (degenerate).
    """
    n_mix = means.shape[0]
    n_ctx = x.shape[0]
    n = means.shape[1] // n_ctx
    d = n_ctx * n
    degenerate = True
    for c in range(n_ctx):
        if x[c] != 0.0:
            degenerate = False
    flat = np.ascontiguousarray(covs).reshape(-1)  # no copy of a C-contiguous stack
    width = ((n + VW - 1) // VW) * VW
    acc = np.empty(width)
    block = d * d
    # mixands whose loads all stay inside covs: the last row's reach d - F + width from its
    # start; the others are copied into a padded block first
    n_safe = n_mix
    while n_safe > 0 and (n_safe - 1) * block + (d - 1) * d + (d - n) + width > flat.shape[0]:
        n_safe -= 1
    pad = np.zeros(block + width if n_safe < n_mix else 0)
    for u in range(n_mix):
        row = start + u
        for f in range(n):
            s = 0.0
            for c in range(n_ctx):
                s += x[c] * means[u, c * n + f]
            m0[row, f] = s
        if u < n_safe:
            _s0_rows(flat, u * block, x, n, acc, s0, row)
        else:
            for j in range(block):
                pad[j] = flat[u * block + j]
            _s0_rows(pad, 0, x, n, acc, s0, row)
        for f in range(n):
            for g in range(f):
                v = 0.5 * (s0[row, f, g] + s0[row, g, f])
                s0[row, f, g] = v
                s0[row, g, f] = v
    return degenerate
