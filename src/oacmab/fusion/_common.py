"""Shared validation and the per-mixand Laplace step of the fusion rules."""

from __future__ import annotations

from typing import Any

import numpy as np

from .._validate import FloatArray, as_float_array, check_labels, n_labels_of
from ..mixture import GaussianMixture, check_mixture
from ..update.laplace import laplace_batch


def check_context(x: Any, dim: int) -> tuple[FloatArray, int]:
    """Context ``x`` (C,) for a belief of dimension ``d``; returns ``(x, F)``."""
    ctx = as_float_array(x, "x", ndim=1)
    return ctx, n_labels_of(dim, ctx.shape[0])


def mixand_posteriors(
    mixture: GaussianMixture, x: FloatArray, label: int, n_labels: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Laplace update of every mixand by one label.

    Returns post_means (M, d), post_covs (M, d, d), log_evidence (M,) = ``log C_u``.
    """
    m = mixture.n_components
    res = laplace_batch(
        np.asarray(mixture.means),
        np.asarray(mixture.covs),
        x,
        np.full(m, label, dtype=np.int64),
        n_labels,
    )
    return res.mean, res.cov, res.log_evidence


def validated(mixture: Any, x: Any, label: Any) -> tuple[GaussianMixture, FloatArray, int, int]:
    mix = check_mixture(mixture)
    ctx, n_labels = check_context(x, mix.dim)
    lab = check_labels(label, n_labels)
    if lab.ndim != 0:
        raise ValueError(f"label must be a single integer, got shape {lab.shape}")
    return mix, ctx, int(lab), n_labels
