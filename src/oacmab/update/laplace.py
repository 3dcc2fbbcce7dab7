r"""Laplace approximation of a Gaussian prior times a softmax likelihood, in logit space.

The likelihood :math:`p(o=f \mid \theta; x) = \mathrm{softmax}(\Theta^T x)_f` sees
:math:`\theta` only through the logits :math:`z = A\theta`, :math:`A = x^T \otimes I_F`
(docs/math.md, 'Logit-space Laplace'). With a Gaussian prior :math:`\mathcal{N}(\mu, \Sigma)`
the logits have prior
:math:`\mathcal{N}(m_0, S_0)`, :math:`m_0 = A\mu`, :math:`S_0 = A\Sigma A^T`; the Laplace
approximation is computed on ``F``-dimensional logits and lifted back exactly:

.. math::
    G = \Sigma A^T S_0^{-1},\quad \mu' = \mu + G(z^* - m_0),\quad
    \Sigma' = \Sigma - G (S_0 - S_z) G^T .

This equals the theta-space Laplace approximation (dimension ``d = C F``) to solver precision.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._validate import FloatArray, IntArray, as_float_array, check_labels, n_labels_of
from ..mixture import symmetrize
from ._kernel import laplace_logits_kernel

#: Newton step tolerance, relative to ``1 + |z|_inf``.
NEWTON_TOL = 1e-10
#: Newton iteration cap (damped Newton on this convex problem needs far fewer).
NEWTON_MAX_ITER = 100


class ConvergenceWarning(RuntimeWarning):
    """Damped Newton did not meet its tolerance within the iteration cap."""


@dataclass(frozen=True)
class LogitPrior:
    r"""The logit prior :math:`\mathcal{N}(m_0, S_0)` implied by a Gaussian belief over theta.

    Attributes
    ----------
    m0 : (..., F) logit means :math:`A\mu`.
    s0 : (..., F, F) logit covariances :math:`A\Sigma A^T`.
    sigma_at : (..., d, F) cross covariance :math:`\Sigma A^T` (used by the lift).
    degenerate : (...,) bool, True where ``x = 0`` (the likelihood is the constant ``1/F``).
    """

    m0: FloatArray
    s0: FloatArray
    sigma_at: FloatArray
    degenerate: np.ndarray


def logit_prior(mean: FloatArray, cov: FloatArray, x: FloatArray, n_labels: int) -> LogitPrior:
    """Logit prior of ``N(mean, cov)`` under context ``x``; shapes broadcast on leading axes.

    mean (..., d), cov (..., d, d), x (..., C) with ``d = C * F``.
    """
    n_ctx = x.shape[-1]
    batch = np.broadcast_shapes(mean.shape[:-1], cov.shape[:-2], x.shape[:-1])
    mu = mean.reshape(*mean.shape[:-1], n_ctx, n_labels)
    sig = cov.reshape(*cov.shape[:-2], n_ctx, n_labels, n_ctx, n_labels)
    m0 = np.einsum("...c,...cf->...f", x, mu)
    sigma_at = np.einsum("...afcg,...c->...afg", sig, x)  # (..., C, F, F): [a, f, g]
    s0 = np.einsum("...a,...afg->...fg", x, sigma_at)
    sigma_at = sigma_at.reshape(*sigma_at.shape[:-3], n_ctx * n_labels, n_labels)
    degenerate = np.broadcast_to(~np.any(x != 0, axis=-1), batch)
    return LogitPrior(
        m0=np.broadcast_to(m0, (*batch, n_labels)),
        s0=np.broadcast_to(symmetrize(s0), (*batch, n_labels, n_labels)),
        sigma_at=np.broadcast_to(sigma_at, (*batch, n_ctx * n_labels, n_labels)),
        degenerate=degenerate,
    )


@dataclass(frozen=True)
class LogitSolution:
    """Result of :func:`solve_logits` for a flat batch of ``B`` problems over ``P`` priors.

    z : (B, F) modes; sz : (B, F, F) Laplace covariances; p0 : (P, F, F) prior precisions;
    log_evidence : (B,) ``log C``; kl : (B,) ``KL(N(z, sz) || N(m0, s0))``;
    iterations : (B,) Newton iterations used.
    """

    z: FloatArray
    sz: FloatArray
    p0: FloatArray
    log_evidence: FloatArray
    kl: FloatArray
    iterations: IntArray


def solve_logits(
    m0: FloatArray,
    s0: FloatArray,
    degenerate: np.ndarray,
    prior_index: IntArray,
    labels: IntArray,
    want_cov: bool = True,
    warm_from: IntArray | None = None,
) -> LogitSolution:
    """Run the compiled Newton kernel on ``P`` logit priors and ``B`` (prior, label) problems.

    m0 (P, F), s0 (P, F, F), degenerate (P,) bool; prior_index (B,), labels (B,).
    Degenerate priors (``x = 0``) get the exact answer: the prior back, ``C = 1/F``, KL 0.
    ``want_cov=False`` skips the Laplace covariances (``sz`` is then empty). ``warm_from``
    (B,): for each problem an earlier problem whose mode displacement starts its Newton
    iterations, or -1 (the default for all: start at ``m0``); the result does not depend on
    it beyond the solver tolerance.
    """
    n_labels = m0.shape[-1]
    s0_safe = np.where(degenerate[:, None, None], np.eye(n_labels), s0)
    z, sz, p0, log_ev, kl, _quad, status = laplace_logits_kernel(
        np.ascontiguousarray(m0, dtype=np.float64),
        np.ascontiguousarray(s0_safe, dtype=np.float64),
        np.ascontiguousarray(prior_index, dtype=np.int64),
        np.ascontiguousarray(labels, dtype=np.int64),
        (
            np.full(len(labels), -1, dtype=np.int64)
            if warm_from is None
            else np.ascontiguousarray(warm_from, dtype=np.int64)
        ),
        NEWTON_TOL,
        NEWTON_MAX_ITER,
        bool(want_cov),
    )
    if np.any(status == -1):
        raise ValueError(
            "cov must be positive definite: the logit covariance A Sigma A^T of a mixand "
            "is not (the covariance is singular along the context direction)"
        )
    if not (np.all(np.isfinite(log_ev)) and np.all(np.isfinite(kl))):
        raise FloatingPointError(
            "Laplace solve failed: the Hessian at the mode is not positive definite in double "
            "precision (the logit prior covariance is too ill-conditioned); refusing to return "
            "NaN"
        )
    if np.any(status == -2):
        warnings.warn(
            f"Laplace Newton solve did not converge for {int(np.sum(status == -2))} problem(s)",
            ConvergenceWarning,
            stacklevel=3,
        )
    deg = degenerate[prior_index]
    if np.any(deg):
        z[deg] = m0[prior_index[deg]]
        if want_cov:
            sz[deg] = s0[prior_index[deg]]
        log_ev[deg] = -np.log(n_labels)
        kl[deg] = 0.0
    return LogitSolution(z, sz, p0, log_ev, kl, status)


def lift(
    mean: FloatArray,
    cov: FloatArray,
    prior: LogitPrior,
    z: FloatArray,
    sz: FloatArray,
    p0: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    r"""Lift a logit-space Laplace solution back to theta space (exact).

    mean (B, d), cov (B, d, d), prior fields flattened to batch ``B``, z (B, F), sz (B, F, F),
    p0 (B, F, F). Returns post_mean (B, d), post_cov (B, d, d).
    """
    gain = prior.sigma_at @ p0  # (B, d, F)
    post_mean = mean + np.einsum("bdf,bf->bd", gain, z - prior.m0)
    post_cov = cov - gain @ (prior.s0 - sz) @ np.swapaxes(gain, -1, -2)
    deg = prior.degenerate
    if np.any(deg):
        post_mean[deg] = mean[deg]
        post_cov[deg] = cov[deg]
    return post_mean, symmetrize(post_cov)


def laplace_update(
    mean: Any, cov: Any, x: Any, label: Any
) -> tuple[FloatArray, FloatArray, FloatArray]:
    r"""Laplace posterior of ``N(mean, cov)`` after observing ``label`` under context ``x``.

    Parameters
    ----------
    mean : array (..., d)
        Prior mean :math:`\mu` of the flat parameter :math:`\theta` (``d = C F``, row-major
        ``theta[c*F + f] = Theta[c, f]``).
    cov : array (..., d, d)
        Prior covariance :math:`\Sigma`, symmetric positive definite.
    x : array (..., C)
        Context :math:`x = x_c + x_k`.
    label : int or int array (...)
        Observed label :math:`o = f`, 0-based, in ``0..F-1``.

    Leading axes broadcast against each other.

    Returns
    -------
    post_mean : (..., d)
        :math:`\mu'`.
    post_cov : (..., d, d)
        :math:`\Sigma'`.
    log_evidence : (...)
        :math:`\log \mathcal{C} \approx \log \int p(o=f\mid\theta)`
        :math:`\mathcal{N}(\theta;\mu,\Sigma)d\theta`
        (Laplace). ``x = 0`` gives the prior back and ``log(1/F)``.
    """
    from .._validate import check_spd

    mu = as_float_array(mean, "mean")
    sig = as_float_array(cov, "cov")
    ctx = as_float_array(x, "x")
    if mu.ndim < 1:
        raise ValueError(f"mean must have shape (..., d), got shape {mu.shape}")
    if ctx.ndim < 1:
        raise ValueError(f"x must have shape (..., C), got shape {ctx.shape}")
    d = mu.shape[-1]
    if sig.ndim < 2 or sig.shape[-2:] != (d, d):
        raise ValueError(f"cov must have shape (..., d, d) with d = {d}, got {sig.shape}")
    check_spd(sig, "cov")
    n_labels = n_labels_of(d, ctx.shape[-1])
    lab = check_labels(label, n_labels)
    try:
        batch = np.broadcast_shapes(mu.shape[:-1], sig.shape[:-2], ctx.shape[:-1], lab.shape)
    except ValueError:
        raise ValueError(
            "mean, cov, x and label have leading (batch) shapes that do not broadcast: "
            f"{mu.shape[:-1]}, {sig.shape[:-2]}, {ctx.shape[:-1]}, {lab.shape}"
        ) from None
    n = int(np.prod(batch))
    mu_b = np.broadcast_to(mu, (*batch, d)).reshape(n, d)
    sig_b = np.broadcast_to(sig, (*batch, d, d)).reshape(n, d, d)
    ctx_b = np.broadcast_to(ctx, (*batch, ctx.shape[-1])).reshape(n, -1)
    lab_b = np.broadcast_to(lab, batch).reshape(n)
    post_mean, post_cov, log_ev = _laplace_flat(mu_b, sig_b, ctx_b, lab_b, n_labels)
    return (
        post_mean.reshape(*batch, d),
        post_cov.reshape(*batch, d, d),
        log_ev.reshape(batch),
    )


def _laplace_flat(
    mean: FloatArray, cov: FloatArray, x: FloatArray, labels: IntArray, n_labels: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Unvalidated flat-batch Laplace update: mean (B, d), cov (B, d, d), x (B, C) or (C,),
    labels (B,). Returns post_mean (B, d), post_cov (B, d, d), log_evidence (B,)."""
    n = mean.shape[0]
    prior = logit_prior(mean, cov, x, n_labels)
    prior = LogitPrior(
        m0=prior.m0.reshape(n, n_labels),
        s0=prior.s0.reshape(n, n_labels, n_labels),
        sigma_at=prior.sigma_at.reshape(n, -1, n_labels),
        degenerate=prior.degenerate.reshape(n),
    )
    sol = solve_logits(prior.m0, prior.s0, prior.degenerate, np.arange(n), labels)
    post_mean, post_cov = lift(mean, cov, prior, sol.z, sol.sz, sol.p0)
    return post_mean, post_cov, sol.log_evidence
