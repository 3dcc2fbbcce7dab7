"""Slow, direct reference implementations used by the tests and as the benchmark baseline.

Everything here is written the obvious way, in THETA space (dimension ``d = C*F``), with plain
Python loops over mixands and outcomes, and deliberately does NOT use the logit-space (``z``)
reduction that the fast core relies on (``docs/math.md``, 'Logit-space Laplace'). It shares no code
with the fast core, so agreement between the two is evidence that both are right.

Conventions (``docs/math.md``, 'Conventions'):

- ``Theta`` has shape ``(C, F)`` and its flat form is row-major, ``theta[c*F + f] = Theta[c, f]``.
- Logits ``z = Theta.T @ x`` (shape ``(F,)``), likelihood ``p(o=f | theta; x) = softmax(z)[f]``.
- Labels are 0-based, ``0 <= f < F``; ``C = len(x)`` and ``F = d // C``.
- A mixture is given as ``weights (M,)``, ``means (M, d)``, ``covs (M, d, d)``.

None of these functions validate their input beyond what they need: they are test oracles.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.special
import scipy.stats
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "efe_loop",
    "efe_monte_carlo_direct",
    "exact_posterior_moments_qmc",
    "gaussian_kl",
    "laplace_theta",
    "merge_pair",
    "runnalls_bruteforce",
    "runnalls_pair_cost",
    "salmond_bruteforce",
    "salmond_pair_cost",
]

FloatArray = NDArray[np.float64]

_LOG_2PI = math.log(2.0 * math.pi)


# --------------------------------------------------------------------------------------------
# Small helpers
# --------------------------------------------------------------------------------------------


def _logdet_spd(matrix: FloatArray) -> float:
    """``log|matrix|`` of an SPD matrix via Cholesky. ``matrix``: ``(n, n)``."""
    chol = np.linalg.cholesky(matrix)
    return float(2.0 * np.sum(np.log(np.diag(chol))))


def _spd_inverse(matrix: FloatArray) -> FloatArray:
    """Inverse of an SPD matrix via Cholesky, symmetrised. ``matrix``: ``(n, n)``."""
    factor = scipy.linalg.cho_factor(matrix, lower=True)
    inverse = scipy.linalg.cho_solve(factor, np.eye(matrix.shape[0]))
    return np.asarray(0.5 * (inverse + inverse.T), dtype=np.float64)


def _dims(d: int, x: FloatArray) -> tuple[int, int]:
    """``(C, F)`` for a theta of size ``d`` and a context ``x`` of shape ``(C,)``."""
    n_context = x.shape[0]
    if n_context < 1 or d % n_context != 0:
        raise ValueError(f"x has length {n_context}, which does not divide d = {d}")
    return n_context, d // n_context


def _log_softmax_label(theta: FloatArray, x: FloatArray, label: int) -> float:
    """``log softmax(Theta.T @ x)[label]`` for one flat ``theta`` of shape ``(C*F,)``."""
    n_context, n_labels = _dims(theta.shape[0], x)
    logits = theta.reshape(n_context, n_labels).T @ x  # (F,)
    return float(logits[label] - scipy.special.logsumexp(logits))


def gaussian_kl(mean0: FloatArray, cov0: FloatArray, mean1: FloatArray, cov1: FloatArray) -> float:
    """``KL( N(mean0, cov0) || N(mean1, cov1) )``. Means ``(d,)``, covariances ``(d, d)``."""
    d = mean0.shape[0]
    precision1 = _spd_inverse(cov1)
    diff = mean1 - mean0
    return 0.5 * float(
        np.trace(precision1 @ cov0)
        + diff @ precision1 @ diff
        - d
        + _logdet_spd(cov1)
        - _logdet_spd(cov0)
    )


# --------------------------------------------------------------------------------------------
# Laplace approximation in theta space
# --------------------------------------------------------------------------------------------


def laplace_theta(
    mean: ArrayLike, cov: ArrayLike, x: ArrayLike, label: int
) -> tuple[FloatArray, FloatArray, float]:
    """Theta-space Laplace approximation of ``N(mean, cov) * softmax(Theta.T x)[label]``.

    Args:
        mean: prior mean, ``(d,)`` with ``d = C*F``.
        cov: prior covariance, ``(d, d)``, SPD.
        x: context, ``(C,)``.
        label: observed outcome ``f``, ``0 <= f < F``.

    Returns:
        ``(post_mean (d,), post_cov (d, d), log_evidence)`` where ``post_mean`` is the MAP of
        the unnormalised posterior, ``post_cov`` the inverse Hessian of its negative log at the
        MAP, and ``log_evidence = log lik(MAP) + log prior(MAP) + (d/2) log 2pi
        + 0.5 log|post_cov|`` (the Laplace estimate of ``log C = log E_prior[lik]``).

    The MAP is found with ``scipy.optimize.minimize(method="trust-exact")`` using the analytic
    gradient and Hessian of ``g(theta) = 0.5 (theta-mean)' cov^-1 (theta-mean)
    - log softmax(Theta.T x)[label]`` in ``d`` dimensions, then polished with a few plain
    Newton steps (``g`` is strictly convex) so the result is accurate to ~1e-13.
    """
    mu = np.asarray(mean, dtype=np.float64)
    sigma = np.asarray(cov, dtype=np.float64)
    xv = np.asarray(x, dtype=np.float64)
    d = mu.shape[0]
    n_context, n_labels = _dims(d, xv)
    if not 0 <= int(label) < n_labels:
        raise ValueError(f"label {label} outside 0..{n_labels - 1}")
    label = int(label)

    if not np.any(xv):
        # x = 0: every logit is 0, the likelihood is the constant 1/F; posterior = prior.
        return mu.copy(), sigma.copy(), -math.log(n_labels)

    precision = _spd_inverse(sigma)  # (d, d)
    onehot = np.zeros(n_labels)
    onehot[label] = 1.0
    xxT = np.outer(xv, xv)  # (C, C)

    def probs(theta: FloatArray) -> FloatArray:
        logits = theta.reshape(n_context, n_labels).T @ xv  # (F,)
        return np.asarray(scipy.special.softmax(logits), dtype=np.float64)

    def objective(theta: FloatArray) -> float:
        diff = theta - mu
        return 0.5 * float(diff @ precision @ diff) - _log_softmax_label(theta, xv, label)

    def gradient(theta: FloatArray) -> FloatArray:
        # d(-log p_f)/dTheta[c, g] = x_c (p_g - delta_{fg})  ->  flat index c*F + g
        residual = probs(theta) - onehot  # (F,)
        lik_grad = np.outer(xv, residual).reshape(d)
        return np.asarray(precision @ (theta - mu) + lik_grad, dtype=np.float64)

    def hessian(theta: FloatArray) -> FloatArray:
        # d2(-log p_f)/dTheta[c,g] dTheta[c',g'] = x_c x_c' (p_g delta_{gg'} - p_g p_g')
        p = probs(theta)
        lik_hess = np.kron(xxT, np.diag(p) - np.outer(p, p))  # (d, d), index c*F + g
        return np.asarray(precision + lik_hess, dtype=np.float64)

    result = scipy.optimize.minimize(
        objective,
        mu.copy(),
        jac=gradient,
        hess=hessian,
        method="trust-exact",
        options={"gtol": 1e-12, "maxiter": 1000},
    )
    theta_map = np.asarray(result.x, dtype=np.float64)
    for _ in range(5):  # Newton polish: quadratic convergence near the optimum
        step = np.linalg.solve(hessian(theta_map), gradient(theta_map))
        theta_map = theta_map - step
        if np.max(np.abs(step)) <= 1e-15 * (1.0 + np.max(np.abs(theta_map))):
            break

    post_cov = _spd_inverse(hessian(theta_map))
    diff = theta_map - mu
    log_lik = _log_softmax_label(theta_map, xv, label)
    log_prior = -0.5 * (d * _LOG_2PI + _logdet_spd(sigma) + float(diff @ precision @ diff))
    log_evidence = log_lik + log_prior + 0.5 * d * _LOG_2PI + 0.5 * _logdet_spd(post_cov)
    return theta_map, post_cov, float(log_evidence)


# --------------------------------------------------------------------------------------------
# Expected free energy (Algorithm 2) and its Monte Carlo reference
# --------------------------------------------------------------------------------------------


def efe_loop(
    weights: ArrayLike,
    means: ArrayLike,
    covs: ArrayLike,
    x: ArrayLike,
    preference: ArrayLike,
    renormalize: bool = False,
) -> float:
    """Expected free energy of one arm by Algorithm 2, with direct loops over ``o`` and ``u``.

    Args:
        weights: mixture weights ``w_u``, ``(M,)``.
        means: mixand means, ``(M, d)``.
        covs: mixand covariances, ``(M, d, d)``.
        x: context of the arm, ``(C,)``.
        preference: ``p_ev(o)``, ``(F,)``, strictly positive.
        renormalize: if True, divide ``q(o)`` and the ambiguity weights ``w_u C_u(o)`` by
            ``Z = sum_o q(o)`` (the Laplace evidences need not sum to 1 over ``o``).

    Returns:
        ``EFE = sum_o q(o) log(q(o)/p_ev(o))
        - sum_o sum_u w_u C_u(o) [log C_u(o) + KL(N(post_u(o)) || N(prior_u))]``
        with ``q(o) = sum_u w_u C_u(o)`` (not renormalised by default), each
        ``(post_u(o), C_u(o))`` from :func:`laplace_theta` and the KL taken in theta space
        (``docs/math.md``, 'Expected free energy').
    """
    w = np.asarray(weights, dtype=np.float64)
    mus = np.asarray(means, dtype=np.float64)
    sigmas = np.asarray(covs, dtype=np.float64)
    xv = np.asarray(x, dtype=np.float64)
    p_ev = np.asarray(preference, dtype=np.float64)
    n_labels = p_ev.shape[0]

    q = [0.0] * n_labels  # q(o)
    ambiguity = 0.0
    for o in range(n_labels):
        for u in range(w.shape[0]):
            post_mean, post_cov, log_c = laplace_theta(mus[u], sigmas[u], xv, o)
            evidence = math.exp(log_c)
            kl = gaussian_kl(post_mean, post_cov, mus[u], sigmas[u])
            q[o] += w[u] * evidence
            # E_post[log p(o|theta)] ~ log C_u(o) + KL(post || prior)   (eq. second_term)
            ambiguity -= w[u] * evidence * (log_c + kl)
    if renormalize:
        total = sum(q)
        q = [q_o / total for q_o in q]
        ambiguity /= total
    risk = 0.0
    for o in range(n_labels):
        risk += q[o] * math.log(q[o] / p_ev[o])
    return risk + ambiguity


def _sample_mixture(
    weights: FloatArray, means: FloatArray, covs: FloatArray, rng: np.random.Generator, n: int
) -> FloatArray:
    """``n`` draws ``(n, d)`` from the mixture: pick a mixand, then a Gaussian sample."""
    counts = rng.multinomial(n, weights / weights.sum())
    blocks = []
    for u, count in enumerate(counts):
        if count == 0:
            continue
        chol = np.linalg.cholesky(covs[u])
        normal = rng.standard_normal((count, means.shape[1]))
        blocks.append(means[u] + normal @ chol.T)
    samples = np.concatenate(blocks, axis=0)
    return np.asarray(samples[rng.permutation(n)], dtype=np.float64)


def efe_monte_carlo_direct(
    weights: ArrayLike,
    means: ArrayLike,
    covs: ArrayLike,
    x: ArrayLike,
    preference: ArrayLike,
    rng: np.random.Generator,
    n_samples: int = 65536,
) -> float:
    """Monte Carlo EFE of one arm, independent of any Gaussian approximation.

    Draws ``theta`` from the mixture in theta space (``(n_samples, d)``), forms
    ``p = softmax(Theta.T x)`` per draw and returns
    ``KL(q || p_ev) + E[H(p)]`` with ``q(o) = E[p(o)]`` (``docs/math.md``, 'Expected free energy').
    Shapes as in :func:`efe_loop`.
    """
    w = np.asarray(weights, dtype=np.float64)
    mus = np.asarray(means, dtype=np.float64)
    sigmas = np.asarray(covs, dtype=np.float64)
    xv = np.asarray(x, dtype=np.float64)
    p_ev = np.asarray(preference, dtype=np.float64)
    n_context, n_labels = _dims(mus.shape[1], xv)

    thetas = _sample_mixture(w, mus, sigmas, rng, int(n_samples))  # (n, d)
    logits = np.einsum("ncf,c->nf", thetas.reshape(-1, n_context, n_labels), xv)  # (n, F)
    log_p = logits - scipy.special.logsumexp(logits, axis=1, keepdims=True)
    p = np.exp(log_p)
    q = p.mean(axis=0)  # (F,)
    entropy = -np.sum(p * log_p, axis=1).mean()
    risk = float(np.sum(q * (np.log(q) - np.log(p_ev))))
    return risk + float(entropy)


# --------------------------------------------------------------------------------------------
# Mixture reduction by brute force
# --------------------------------------------------------------------------------------------


def merge_pair(
    w_i: float, m_i: FloatArray, p_i: FloatArray, w_j: float, m_j: FloatArray, p_j: FloatArray
) -> tuple[float, FloatArray, FloatArray]:
    """Moment-preserving merge of two weighted Gaussians (``docs/math.md``, 'Mixture reduction').

    Means ``(d,)``, covariances ``(d, d)``; returns ``(w, m, P)`` of the merged mixand.
    Two zero-weight mixands merge into a zero-weight copy of mixand ``i``.
    """
    w = w_i + w_j
    if w == 0.0:
        return 0.0, m_i.copy(), p_i.copy()
    m = (w_i * m_i + w_j * m_j) / w
    diff = m_i - m_j
    p = (w_i * p_i + w_j * p_j) / w + (w_i * w_j / w**2) * np.outer(diff, diff)
    return w, m, 0.5 * (p + p.T)


def runnalls_pair_cost(
    w_i: float, m_i: FloatArray, p_i: FloatArray, w_j: float, m_j: FloatArray, p_j: FloatArray
) -> float:
    """Runnalls' upper bound ``B(i,j) = 0.5 [w log|P_ij| - w_i log|P_i| - w_j log|P_j|]``."""
    w, _, p_ij = merge_pair(w_i, m_i, p_i, w_j, m_j, p_j)
    return 0.5 * (w * _logdet_spd(p_ij) - w_i * _logdet_spd(p_i) - w_j * _logdet_spd(p_j))


def salmond_pair_cost(
    w_i: float, m_i: FloatArray, w_j: float, m_j: FloatArray, whole_cov: FloatArray
) -> float:
    """Salmond's ``(w_i w_j / (w_i + w_j)) (m_i - m_j)' P^-1 (m_i - m_j)``, ``P = whole_cov``.

    Zero (the limit) when both weights are zero.
    """
    if w_i + w_j == 0.0:
        return 0.0
    diff = m_i - m_j
    return float(w_i * w_j / (w_i + w_j) * (diff @ np.linalg.solve(whole_cov, diff)))


def _mixture_moments(
    weights: list[float], means: list[FloatArray], covs: list[FloatArray]
) -> tuple[FloatArray, FloatArray]:
    """Mean ``(d,)`` and covariance ``(d, d)`` of the whole mixture, by a loop over mixands."""
    total = sum(weights)
    mean = np.zeros(means[0].shape[0])
    for w, m in zip(weights, means, strict=True):
        mean += w * m
    mean /= total
    cov = np.zeros((mean.shape[0], mean.shape[0]))
    for w, m, p in zip(weights, means, covs, strict=True):
        diff = m - mean
        cov += w * (p + np.outer(diff, diff))
    cov /= total
    return mean, 0.5 * (cov + cov.T)


def _greedy_reduce(
    weights: ArrayLike,
    means: ArrayLike,
    covs: ArrayLike,
    max_components: int,
    criterion: str,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Greedy pairwise merging; every step recomputes every pair's cost from the definition.

    The least-cost pair (ties: lexicographically smallest ``(i, j)``, ``i < j``) is merged
    moment-preservingly into index ``i``; ``j`` is deleted and the remaining order is kept.
    """
    if max_components < 1:
        raise ValueError(f"max_components must be >= 1, got {max_components}")
    w_list = [float(v) for v in np.asarray(weights, dtype=np.float64)]
    m_list = [np.array(v, dtype=np.float64) for v in np.asarray(means, dtype=np.float64)]
    p_list = [np.array(v, dtype=np.float64) for v in np.asarray(covs, dtype=np.float64)]

    while len(w_list) > max_components:
        if criterion == "salmond":
            _, whole_cov = _mixture_moments(w_list, m_list, p_list)
        best: tuple[float, int, int] | None = None
        for i in range(len(w_list)):
            for j in range(i + 1, len(w_list)):
                if criterion == "runnalls":
                    cost = runnalls_pair_cost(
                        w_list[i], m_list[i], p_list[i], w_list[j], m_list[j], p_list[j]
                    )
                else:
                    cost = salmond_pair_cost(w_list[i], m_list[i], w_list[j], m_list[j], whole_cov)
                if best is None or cost < best[0]:  # strict: the first (i, j) wins ties
                    best = (cost, i, j)
        assert best is not None
        _, i, j = best
        w_list[i], m_list[i], p_list[i] = merge_pair(
            w_list[i], m_list[i], p_list[i], w_list[j], m_list[j], p_list[j]
        )
        del w_list[j], m_list[j], p_list[j]

    return np.array(w_list), np.array(m_list), np.array(p_list)


def runnalls_bruteforce(
    weights: ArrayLike, means: ArrayLike, covs: ArrayLike, max_components: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Runnalls' greedy reduction to at most ``max_components`` mixands, by brute force.

    Inputs ``weights (M,)``, ``means (M, d)``, ``covs (M, d, d)``; returns the reduced
    ``(weights (M',), means (M', d), covs (M', d, d))``, ``M' = min(M, max_components)``.
    """
    return _greedy_reduce(weights, means, covs, max_components, "runnalls")


def salmond_bruteforce(
    weights: ArrayLike, means: ArrayLike, covs: ArrayLike, max_components: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Salmond's greedy reduction, by brute force (``P`` = the current whole-mixture cov).

    Shapes as in :func:`runnalls_bruteforce`.
    """
    return _greedy_reduce(weights, means, covs, max_components, "salmond")


# --------------------------------------------------------------------------------------------
# "Exact" posterior by quasi-Monte Carlo importance sampling over the prior
# --------------------------------------------------------------------------------------------


def exact_posterior_moments_qmc(
    mean: ArrayLike, cov: ArrayLike, x: ArrayLike, label: int, n: int, *, seed: int = 0
) -> tuple[FloatArray, FloatArray, float]:
    """Exact posterior moments of ``N(mean, cov) * softmax(Theta.T x)[label]`` by QMC.

    Draws ``n`` scrambled Sobol points (seeded with ``seed``; ``n`` a power of two gives the
    balanced ``random_base2`` design), maps them to ``theta ~ N(mean, cov)`` and weights each
    by the likelihood (importance sampling with the prior as proposal).

    Args:
        mean: ``(d,)``; cov: ``(d, d)``; x: ``(C,)``; label: ``0 <= f < F``; n: number of points.

    Returns:
        ``(post_mean (d,), post_cov (d, d), log_evidence)`` with
        ``log_evidence = log E_prior[softmax(Theta.T x)[label]]``.
    """
    mu = np.asarray(mean, dtype=np.float64)
    sigma = np.asarray(cov, dtype=np.float64)
    xv = np.asarray(x, dtype=np.float64)
    d = mu.shape[0]
    n_context, n_labels = _dims(d, xv)

    sobol = scipy.stats.qmc.Sobol(d, scramble=True, seed=np.random.default_rng(seed))
    m = round(math.log2(n))
    uniform = sobol.random_base2(m) if 2**m == n else sobol.random(n)
    uniform = np.clip(uniform, 1e-16, 1.0 - 1e-16)
    normal = scipy.stats.norm.ppf(uniform)  # (n, d)
    thetas = mu + normal @ np.linalg.cholesky(sigma).T  # (n, d)

    logits = np.einsum("ncf,c->nf", thetas.reshape(-1, n_context, n_labels), xv)  # (n, F)
    log_lik = logits[:, label] - scipy.special.logsumexp(logits, axis=1)  # (n,)
    shift = float(np.max(log_lik))
    lik = np.exp(log_lik - shift)
    total = float(np.sum(lik))
    post_mean = (lik @ thetas) / total
    centred = thetas - post_mean
    post_cov = (centred.T * lik) @ centred / total
    log_evidence = shift + math.log(total / n)
    return post_mean, 0.5 * (post_cov + post_cov.T), float(log_evidence)
