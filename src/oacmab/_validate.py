"""Input validation shared by the public API.

Every check raises :class:`ValueError` (or :class:`TypeError` for a wrong type) whose message
names the argument and says what is allowed. These run once, at the public boundary; the
numerical kernels behind them assume validated input.
"""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Tolerance on ``sum(weights) == 1`` and ``sum(preference) == 1``.
SUM_TOL = 1e-6
#: Relative tolerance on covariance symmetry.
SYM_TOL = 1e-8


def as_float_array(value: Any, name: str, ndim: int | None = None) -> FloatArray:
    """Convert ``value`` to a finite float64 array, checking its number of dimensions."""
    if type(value) is np.ndarray and value.dtype == np.float64:
        arr = value  # the common case: no conversion to check
    else:
        arr = _to_float64(value, name)
    if ndim is not None and arr.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimension(s), got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must contain only finite numbers (no NaN or inf)")
    return arr


def _to_float64(value: Any, name: str) -> FloatArray:
    """``value`` as a float64 array, refusing what is not an array of real numbers."""
    if isinstance(value, (str, bytes)) or value is None:
        raise TypeError(f"{name} must be an array of numbers, got {type(value).__name__}")
    try:
        arr = np.asarray(value)
    except Exception as exc:  # pragma: no cover - numpy's own conversion failure
        raise TypeError(f"{name} must be an array of numbers: {exc}") from None
    if arr.dtype == object or not (
        np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.bool_)
    ):
        raise TypeError(f"{name} must be an array of real numbers, got dtype {arr.dtype}")
    if np.iscomplexobj(arr):
        raise TypeError(f"{name} must be real, got a complex array")
    return arr.astype(np.float64, copy=False)


def check_int(value: Any, name: str, minimum: int | None = None) -> int:
    """Return ``value`` as an ``int``; reject bools, floats and values below ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__}")
    out = int(value)
    if minimum is not None and out < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {out}")
    return out


def check_probability(value: Any, name: str) -> float:
    """A probability in [0, 1] (NaN rejected)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number in [0, 1], got {type(value).__name__}")
    out = float(value)
    if not (0.0 <= out <= 1.0):  # also rejects NaN
        raise ValueError(f"{name} must be in [0, 1], got {out!r}")
    return out


def check_labels(label: Any, n_labels: int, name: str = "label") -> IntArray:
    """Integer label(s) in ``0..n_labels-1`` as an int64 array (0-d for a scalar)."""
    arr = np.asarray(label)
    if arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.integer):
        if (
            np.issubdtype(arr.dtype, np.floating)
            and np.all(np.isfinite(arr))
            and np.all(arr == np.round(arr))
        ):
            arr = arr.astype(np.int64)
        else:
            raise TypeError(f"{name} must be an integer or an integer array, got {arr.dtype}")
    arr = arr.astype(np.int64, copy=False)
    if np.any(arr < 0) or np.any(arr >= n_labels):
        raise ValueError(f"{name} must be in 0..{n_labels - 1} (F = {n_labels}), got {label!r}")
    return arr


def check_spd(covs: FloatArray, name: str) -> None:
    """Check that every matrix of a ``(..., d, d)`` stack is symmetric positive definite."""
    if covs.ndim < 2 or covs.shape[-1] != covs.shape[-2]:
        raise ValueError(f"{name} must be square matrices (..., d, d), got shape {covs.shape}")
    scale = np.maximum(np.abs(covs).max(axis=(-2, -1), keepdims=True), 1e-300)
    if np.any(np.abs(covs - np.swapaxes(covs, -1, -2)) > SYM_TOL * scale):
        raise ValueError(f"{name} must be symmetric")
    try:
        np.linalg.cholesky(covs)
    except np.linalg.LinAlgError:
        raise ValueError(f"{name} must be positive definite") from None


def check_weights(weights: FloatArray, name: str = "weights") -> None:
    """Non-negative weights summing to 1 (within :data:`SUM_TOL`)."""
    if np.any(weights < 0):
        raise ValueError(f"{name} must be non-negative, got min {weights.min()!r}")
    total = float(weights.sum())
    if abs(total - 1.0) > SUM_TOL:
        raise ValueError(f"{name} must sum to 1 (within {SUM_TOL}), got sum {total!r}")


def check_preference(preference: Any, n_labels: int | None = None) -> FloatArray:
    """The evolutionary prior ``p_ev(o)``: a strictly positive probability vector ``(F,)``."""
    if (
        type(preference) is np.ndarray
        and preference.dtype == np.float64
        and preference.ndim == 1
        and preference.shape[0] >= 2
        and (n_labels is None or preference.shape[0] == n_labels)
    ):  # the common case: all entries in (0, 1] (so finite, and their sum cannot overflow)
        if np.minimum.reduce(preference) > 0 and np.maximum.reduce(preference) <= 1.0:
            total = float(preference.sum())
            if abs(total - 1.0) <= SUM_TOL:
                return preference / total
    pref = as_float_array(preference, "preference", ndim=1)
    if n_labels is not None and pref.shape[0] != n_labels:
        raise ValueError(
            f"preference must have length F = {n_labels} (one entry per label), "
            f"got length {pref.shape[0]}"
        )
    if pref.shape[0] < 2:
        raise ValueError(f"preference must have at least 2 entries, got {pref.shape[0]}")
    if np.any(pref <= 0):
        raise ValueError(
            f"preference must be strictly positive (log p_ev(o) is needed), got min {pref.min()!r}"
        )
    total = float(pref.sum())
    if abs(total - 1.0) > SUM_TOL:
        raise ValueError(f"preference must sum to 1 (within {SUM_TOL}), got sum {total!r}")
    return pref / total


def n_labels_of(dim: int, n_context: int, name: str = "x") -> int:
    """``F = d / C``; raise when the belief dimension is not a multiple of the context size."""
    if n_context < 1:
        raise ValueError(f"{name} must have at least one context feature, got C = {n_context}")
    if dim % n_context != 0 or dim // n_context < 1:
        raise ValueError(
            f"{name} has C = {n_context} features, but the belief dimension d = {dim} "
            "is not a multiple of C (d must equal C*F)"
        )
    return dim // n_context
