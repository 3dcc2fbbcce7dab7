"""Compiled damped-Newton kernel for the logit-space Laplace approximation
(docs/math.md, 'The Newton kernel').

For each problem ``b`` with logit prior ``N(m0, S0)`` (``F``-dimensional) and observed label
``f``, minimise the strictly convex

    g(z) = 0.5 (z - m0)' S0^-1 (z - m0) - z[f] + logsumexp(z)

by Newton's method with Armijo backtracking, starting from ``z = m0``; then return the mode
``z*``, the Laplace covariance ``Sz = (S0^-1 + diag(p) - p p')^-1``, the log evidence and the
KL divergence ``KL(N(z*, Sz) || N(m0, S0))``. All matrices are ``F x F`` (``F <= ~50``), so
hand-written Cholesky factorisations in compiled loops beat LAPACK calls on small batches.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .._validate import FloatArray, IntArray

# Sufficient-decrease constant of the Armijo test. It must be < 1/2 to let Newton take full
# steps near the mode; a small one (1e-4) let Newton oscillate between two points for
# hundreds of steps on broad priors, so it is 1/4 (Boyd & Vandenberghe suggest 0.01-0.3).
_ARMIJO = 0.25
_MAX_BACKTRACK = 60
#: Relative rounding error allowed in comparisons of the objective (a few ulps per term).
_ROUNDING = 16 * 2.220446049250313e-16
#: Newton steps at the rounding level of the objective after which the solve has converged.
_ROUNDING_STEPS = 4
#: Relative residual of the optimality condition accepted when Newton runs out of iterations.
_RESIDUAL = 1e-8
# Reassociation and contraction (FMA) let the compiler vectorise the small dot products; NaN
# and inf semantics are kept (no "nnan"/"ninf"), so the positive-definiteness tests still work.
_FASTMATH = {"nsz", "arcp", "contract", "reassoc"}


@njit(cache=True, inline="always", error_model="numpy", fastmath=_FASTMATH)
def _cholesky(a: FloatArray, out: FloatArray, inv_diag: FloatArray) -> bool:  # pragma: no cover
    """Lower Cholesky factor of ``a`` (lower triangle read) into ``out`` and the reciprocals
    of its diagonal into ``inv_diag``; False when ``a`` is not positive definite."""
    n = a.shape[0]
    for j in range(n):
        s = a[j, j]
        for k in range(j):
            s -= out[j, k] * out[j, k]
        if not s > 0.0:
            return False
        d = np.sqrt(s)
        out[j, j] = d
        inv = 1.0 / d
        inv_diag[j] = inv
        for i in range(j + 1, n):
            t = a[i, j]
            for k in range(j):
                t -= out[i, k] * out[j, k]
            out[i, j] = t * inv
    return True


@njit(cache=True, inline="always", error_model="numpy", fastmath=_FASTMATH)
def _cho_solve(
    low: FloatArray, inv_diag: FloatArray, b: FloatArray, out: FloatArray
) -> None:  # pragma: no cover - compiled
    """Solve ``(L L') x = b`` given the lower factor ``L`` (upper triangle not read)."""
    n = low.shape[0]
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= low[i, k] * out[k]
        out[i] = s * inv_diag[i]
    for i in range(n - 1, -1, -1):
        s = out[i]
        for k in range(i + 1, n):
            s -= low[k, i] * out[k]
        out[i] = s * inv_diag[i]


@njit(cache=True, inline="always", error_model="numpy", fastmath=_FASTMATH)
def _tri_inverse(
    low: FloatArray, inv_diag: FloatArray, work: FloatArray
) -> None:  # pragma: no cover
    """``work = L^-1`` (lower triangular; its upper triangle is not written)."""
    n = low.shape[0]
    for j in range(n):
        work[j, j] = inv_diag[j]
        for i in range(j + 1, n):
            s = 0.0
            for k in range(j, i):
                s -= low[i, k] * work[k, j]
            work[i, j] = s * inv_diag[i]


@njit(cache=True, inline="always", error_model="numpy", fastmath=_FASTMATH)
def _cho_inverse(
    low: FloatArray, inv_diag: FloatArray, out: FloatArray, work: FloatArray
) -> None:  # pragma: no cover - compiled
    """``out = (L L')^-1`` (symmetric), via the inverse of the triangular factor."""
    n = low.shape[0]
    _tri_inverse(low, inv_diag, work)
    # out = L^-T L^-1
    for i in range(n):
        for j in range(i + 1):
            s = 0.0
            for k in range(i, n):
                s += work[k, i] * work[k, j]
            out[i, j] = s
            out[j, i] = s


@njit(cache=True, inline="always", error_model="numpy", fastmath=_FASTMATH)
def _logsumexp(z: FloatArray) -> float:  # pragma: no cover - compiled
    mx = z[0]
    for i in range(1, z.shape[0]):
        mx = max(mx, z[i])
    tot = 0.0
    for i in range(z.shape[0]):
        tot += np.exp(z[i] - mx)
    return mx + np.log(tot)


@njit(cache=True, error_model="numpy", fastmath=_FASTMATH)
def laplace_logits_kernel(
    m0: FloatArray,
    s0: FloatArray,
    prior_index: IntArray,
    labels: IntArray,
    warm_from: IntArray,
    tol: float,
    max_iter: int,
    want_cov: bool,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, IntArray]:
    """Batched logit-space Laplace solves.

    Parameters
    ----------
    m0 : (P, F) logit prior means; s0 : (P, F, F) logit prior covariances (SPD).
    prior_index : (B,) index into the P priors of each problem; labels : (B,) in 0..F-1.
    warm_from : (B,) index of an earlier problem (< b) whose mode displacement ``z* - m0``
    starts problem b (similar priors converge in fewer steps), or -1 to start at ``m0``.
    tol : step tolerance (relative to 1 + |z|_inf); max_iter : Newton iteration cap;
    want_cov : fill ``sz`` (else it is left uninitialised: the EFE needs only its trace
    and log-determinant).

    Returns
    -------
    z : (B, F) modes; sz : (B, F, F) Laplace covariances; p0 : (P, F, F) prior precisions;
    log_evidence : (B,); kl : (B,) KL(N(z, sz) || N(m0, s0)); quad : (B,)
    (z - m0)' S0^-1 (z - m0); status : (B,) Newton iterations used, -1 when S0 is not
    positive definite, -2 when Newton did not converge.
    """
    n_prior, n = m0.shape
    n_prob = labels.shape[0]
    p0 = np.empty((n_prior, n, n))
    logdet0 = np.empty(n_prior)
    prior_ok = np.ones(n_prior, dtype=np.bool_)
    low = np.empty((n, n))
    work = np.empty((n, n))
    dinv = np.empty(n)
    for q in range(n_prior):
        if not _cholesky(s0[q], low, dinv):
            prior_ok[q] = False
            for i in range(n):
                for j in range(n):
                    p0[q, i, j] = 1.0 if i == j else 0.0
            logdet0[q] = 0.0
            continue
        ld = 0.0
        for i in range(n):
            ld += np.log(low[i, i])
        logdet0[q] = 2.0 * ld
        _cho_inverse(low, dinv, p0[q], work)

    z_out = np.empty((n_prob, n))
    sz_out = np.empty((n_prob if want_cov else 0, n, n))
    log_ev = np.empty(n_prob)
    kl = np.empty(n_prob)
    quad_out = np.empty(n_prob)
    status = np.zeros(n_prob, dtype=np.int64)

    z = np.empty(n)
    zn = np.empty(n)
    r = np.empty(n)
    p = np.empty(n)
    grad = np.empty(n)
    delta = np.empty(n)
    hess = np.empty((n, n))
    pr = np.empty(n)
    u = np.empty(n)

    for b in range(n_prob):
        q = prior_index[b]
        f = labels[b]
        pq = p0[q]
        mq = m0[q]
        if not prior_ok[q]:
            status[b] = -1
            for i in range(n):
                z_out[b, i] = mq[i]
            log_ev[b] = np.nan
            kl[b] = np.nan
            quad_out[b] = np.nan
            continue
        # State: z, r = z - m0, pr = S0^-1 r, quad = r' S0^-1 r. Along a Newton direction
        # delta (with u = S0^-1 delta) the objective is evaluated in O(F):
        # quad(t) = quad + 2 t delta'pr + t^2 delta'u.
        src = warm_from[b]
        if src >= 0 and src < b and status[src] > 0:
            msrc = m0[prior_index[src]]
            for i in range(n):
                r[i] = z_out[src, i] - msrc[i]
        else:
            for i in range(n):
                r[i] = 0.0
        quad = 0.0
        for i in range(n):
            z[i] = mq[i] + r[i]
            s = 0.0
            for k in range(n):
                s += pq[i, k] * r[k]
            pr[i] = s
            quad += r[i] * s
        lse = _logsumexp(z)
        g0 = 0.5 * quad - z[f] + lse
        if quad > 0.0:  # keep the warm start only if it beats the cold start z = m0
            lse_cold = _logsumexp(mq)
            g_cold = lse_cold - mq[f]
            if g_cold <= g0:
                for i in range(n):
                    z[i] = mq[i]
                    r[i] = 0.0
                    pr[i] = 0.0
                quad = 0.0
                lse = lse_cold
                g0 = g_cold
        converged = False
        rounding_steps = 0
        prev_step = 0.0
        it = 0
        while it < max_iter:
            it += 1
            for i in range(n):
                p[i] = np.exp(z[i] - lse)
            for i in range(n):
                grad[i] = pr[i] + p[i]
            grad[f] -= 1.0
            # Hessian S0^-1 + diag(p) - p p'
            for i in range(n):
                for j in range(i + 1):
                    hess[i, j] = pq[i, j] - p[i] * p[j]
                hess[i, i] += p[i]
            if not _cholesky(hess, low, dinv):  # cannot happen for SPD S0; guard anyway
                break
            _cho_solve(low, dinv, grad, delta)
            dec = 0.0
            step_max = 0.0
            for i in range(n):
                delta[i] = -delta[i]
                dec -= grad[i] * delta[i]
                step_max = max(step_max, abs(delta[i]))
            d_pr = 0.0
            d_u = 0.0
            for i in range(n):
                s = 0.0
                for k in range(n):
                    s += pq[i, k] * delta[k]
                u[i] = s
                d_pr += delta[i] * pr[i]
                d_u += delta[i] * s
            # Rounding level of g: its terms are of size |z_f|, |lse| and quad / 2.
            slack = _ROUNDING * (1.0 + abs(z[f]) + abs(lse) + 0.5 * quad)
            t = 1.0
            gn = g0
            lse_n = lse
            accepted = False
            for _ in range(_MAX_BACKTRACK):
                for i in range(n):
                    zn[i] = z[i] + t * delta[i]
                lse_n = _logsumexp(zn)
                gn = 0.5 * (quad + 2.0 * t * d_pr + t * t * d_u) - zn[f] + lse_n
                # Armijo, with the rounding slack; a decrement below the rounding level of
                # g cannot be judged by g, so the full Newton step is taken.
                if gn <= g0 - _ARMIJO * t * dec + slack or dec <= slack:
                    accepted = True
                    break
                t *= 0.5
            if not accepted:  # no measurable decrease in any direction: optimal to rounding
                converged = dec <= 1e4 * slack
                break
            z_max = 0.0
            for i in range(n):
                z[i] = zn[i]
                r[i] += t * delta[i]
                pr[i] += t * u[i]
                z_max = max(z_max, abs(z[i]))
            quad = quad + 2.0 * t * d_pr + t * t * d_u
            lse = lse_n
            g0 = gn
            # Converged after a full Newton step below the tolerance, or when two full steps
            # in a row contract so fast that the error left is below it: with the rate
            # r = s_k / s_{k-1} < 1, the remaining error is at most ~ s_k r / (1 - r) (exact
            # for linear convergence, an over-estimate for Newton's quadratic one); or after
            # several steps whose decrement is at the rounding level of g (the gradient's own
            # noise floor).
            if t == 1.0:
                bound = tol * (1.0 + z_max)
                if step_max <= bound or (
                    step_max < prev_step and step_max * step_max <= bound * (prev_step - step_max)
                ):
                    converged = True
                    break
                prev_step = step_max
            else:
                prev_step = 0.0
            if dec <= slack:
                rounding_steps += 1
                if rounding_steps >= _ROUNDING_STEPS:
                    converged = True
                    break
        if not converged:
            # Out of iterations (or a failed factorisation) on a problem at the limit of double
            # precision (a logit prior with condition number ~1e15 and beyond): accept the
            # iterate if it satisfies the optimality condition (z - m0) + S0 (p - e_f) = 0 to
            # within _RESIDUAL of its scale, a form that does not involve S0^-1.
            lse_r = _logsumexp(z)
            sq = s0[q]
            res_max = 0.0
            scale = 1.0
            for i in range(n):
                acc = z[i] - mq[i]
                for k in range(n):
                    acc += sq[i, k] * (np.exp(z[k] - lse_r) - (1.0 if k == f else 0.0))
                    scale = max(scale, abs(sq[i, k]))
                res_max = max(res_max, abs(acc))
                scale = max(scale, abs(z[i]))
            converged = res_max <= _RESIDUAL * scale
        status[b] = it if converged else -2

        # Laplace covariance and summaries at the mode.
        mx = z[0]
        for i in range(1, n):
            mx = max(mx, z[i])
        tot = 0.0
        for i in range(n):
            p[i] = np.exp(z[i] - mx)
            tot += p[i]
        lse = mx + np.log(tot)
        for i in range(n):
            p[i] /= tot
        for i in range(n):
            for j in range(i + 1):
                hess[i, j] = pq[i, j] - p[i] * p[j]
            hess[i, i] += p[i]
        if not _cholesky(hess, low, dinv):
            status[b] = -2
            log_ev[b] = np.nan
            kl[b] = np.nan
            quad_out[b] = np.nan
            continue
        ldz = 0.0
        for i in range(n):
            ldz += np.log(dinv[i])
        ldz *= 2.0
        # tr(S0^-1 Sz) = F - tr(W Sz), W = diag(p) - p p', from Li = L^-1 (Sz = Li' Li):
        # tr(W Sz) = sum_i p_i Sz_ii - |Li p|^2.
        _tri_inverse(low, dinv, work)
        wtrace = 0.0
        for i in range(n):
            s = 0.0
            for k in range(i, n):
                s += work[k, i] * work[k, i]
            wtrace += p[i] * s
        for k in range(n):
            s = 0.0
            for i in range(k + 1):
                s += work[k, i] * p[i]
            wtrace -= s * s
        trace = n - wtrace
        if want_cov:
            szb = sz_out[b]
            for i in range(n):
                for j in range(i + 1):
                    s = 0.0
                    for k in range(i, n):
                        s += work[k, i] * work[k, j]
                    szb[i, j] = s
                    szb[j, i] = s
        for i in range(n):
            z_out[b, i] = z[i]
        quad_out[b] = quad
        log_ev[b] = (z[f] - lse) - 0.5 * quad + 0.5 * (ldz - logdet0[q])
        kl[b] = 0.5 * (trace + quad - n + logdet0[q] - ldz)
    return z_out, sz_out, p0, log_ev, kl, quad_out, status
