"""Small numerical helpers for the hot path (lighter than their SciPy counterparts)."""

from __future__ import annotations

from typing import Any

import numpy as np


def logsumexp(a: Any, axis: int | None = None, keepdims: bool = False) -> Any:
    """``log(sum(exp(a)))`` along ``axis``, stable; rows of ``-inf`` give ``-inf``.

    Same values as :func:`scipy.special.logsumexp` for real input without ``b``/signs, at a
    fraction of its per-call overhead (it is called once per belief update).
    """
    arr = np.asarray(a, dtype=np.float64)
    peak = np.max(arr, axis=axis, keepdims=True)
    peak = np.where(np.isfinite(peak), peak, 0.0)
    with np.errstate(divide="ignore"):
        out = np.log(np.sum(np.exp(arr - peak), axis=axis, keepdims=True)) + peak
    if not keepdims:
        out = np.squeeze(out, axis=axis) if axis is not None else out.reshape(())
    return out if np.ndim(out) else float(out)
