"""Shared validation and the per-mixand Laplace step of the fusion rules."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from .._validate import FloatArray, as_float_array, check_labels, n_labels_of
from ..errors import ConvergenceError, ConvergenceWarning
from ..mixture import GaussianMixture, check_mixture
from ..update import LaplaceResult, LaplaceStatus, laplace_batch
from ..update.domain import LOGIT_VARIANCE_MAX, check_domain


def check_context(x: Any, dim: int) -> tuple[FloatArray, int]:
    """Context ``x`` (C,) for a belief of dimension ``d``; returns ``(x, F)``."""
    ctx = as_float_array(x, "x", ndim=1)
    return ctx, n_labels_of(dim, ctx.shape[0])


def solve_checked(
    means: FloatArray, covs: FloatArray, x: FloatArray, labels: Any, n_labels: int
) -> LaplaceResult:
    """:func:`~oacmab.update.laplace_batch` for the fusion rules (and the lockstep simulator),
    refusing what could be silently wrong: ``ValueError`` outside the numerical domain
    (docs/math.md 'The numerical domain') and :class:`~oacmab.errors.ConvergenceError` when a
    solve did not converge. Either way nothing is changed (the caller keeps its belief).
    means (B, d), covs (B, d, d), x (C,) or one context per problem (B, C)."""
    xs = np.atleast_2d(x)
    # Gershgorin: the largest absolute row sum bounds lambda_max(Sigma), cheaply
    bound = np.abs(covs).sum(axis=-1).max(axis=-1) * np.einsum("bc,bc->b", xs, xs)
    for row in np.flatnonzero(bound > LOGIT_VARIANCE_MAX):
        # the exact bound of that problem; raises beyond the domain
        check_domain(covs[row : row + 1], xs[row if xs.shape[0] > 1 else 0], "belief")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)  # raised as an error below
        res = laplace_batch(means, covs, x, labels, n_labels)
    if not np.all(res.success):
        bad = int(np.flatnonzero(~res.success)[0])
        status = LaplaceStatus(int(res.status[bad]))
        raise ConvergenceError(
            f"the Laplace solve of mixand {bad} did not converge ({status.name}: "
            f"{status.message}); the belief is unchanged"
        )
    return res


def mixand_posteriors(
    mixture: GaussianMixture, x: FloatArray, label: int, n_labels: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Laplace update of every mixand by one label (:func:`solve_checked`).

    Returns post_means (M, d), post_covs (M, d, d), log_evidence (M,) = ``log C_u``.
    """
    labels = np.full(mixture.n_components, label, dtype=np.int64)
    res = solve_checked(np.asarray(mixture.means), np.asarray(mixture.covs), x, labels, n_labels)
    return res.mean, res.cov, res.log_evidence


def validated(mixture: Any, x: Any, label: Any) -> tuple[GaussianMixture, FloatArray, int, int]:
    mix = check_mixture(mixture)
    ctx, n_labels = check_context(x, mix.dim)
    lab = check_labels(label, n_labels)
    if lab.ndim != 0:
        raise ValueError(f"label must be a single integer, got shape {lab.shape}")
    return mix, ctx, int(lab), n_labels
