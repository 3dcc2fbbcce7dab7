"""Laplace update: against the theta-space reference, the exact (QMC) posterior, edge cases."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from helpers import random_context, random_spd
from oacmab import laplace_update
from oacmab.reference import exact_posterior_moments_qmc, laplace_theta

TOL = 1e-8


@pytest.mark.parametrize(("n_context", "n_labels"), list(itertools.product([1, 3, 5], [2, 4, 12])))
@pytest.mark.parametrize("kind", ["binary", "real"])
def test_matches_theta_space_reference(n_context: int, n_labels: int, kind: str) -> None:
    rng = np.random.default_rng(1000 * n_context + 10 * n_labels + (kind == "real"))
    d = n_context * n_labels
    for _ in range(3):
        mean = 0.5 + rng.normal(size=d)
        cov = random_spd(rng, d, scale=float(np.exp(rng.uniform(np.log(0.05), np.log(3.0)))))
        x = random_context(rng, n_context, kind)
        label = int(rng.integers(n_labels))
        res = laplace_update(mean, cov, x, label)
        post_mean, post_cov, log_c = res.mean, res.cov, res.log_evidence
        ref_mean, ref_cov, ref_log_c = laplace_theta(mean, cov, x, label)
        assert post_mean.shape == (d,)
        assert post_cov.shape == (d, d)
        np.testing.assert_allclose(post_mean, ref_mean, rtol=TOL, atol=TOL)
        np.testing.assert_allclose(post_cov, ref_cov, rtol=TOL, atol=TOL)
        np.testing.assert_allclose(log_c, ref_log_c, rtol=TOL, atol=TOL)
        np.testing.assert_array_equal(post_cov, post_cov.T)
        np.linalg.cholesky(post_cov)


def test_zero_context_returns_prior_and_uniform_evidence() -> None:
    rng = np.random.default_rng(1)
    for n_context, n_labels in [(1, 2), (3, 4), (2, 12)]:
        d = n_context * n_labels
        mean = rng.normal(size=d)
        cov = random_spd(rng, d)
        for label in range(n_labels):
            res = laplace_update(mean, cov, np.zeros(n_context), label)
            post_mean, post_cov, log_c = res.mean, res.cov, res.log_evidence
            np.testing.assert_allclose(post_mean, mean, rtol=0, atol=1e-14)
            np.testing.assert_allclose(post_cov, cov, rtol=1e-14, atol=1e-14)
            np.testing.assert_allclose(np.exp(log_c), 1.0 / n_labels, rtol=1e-14)


def test_evidences_over_labels_are_a_sensible_distribution() -> None:
    # Laplace evidences need not sum to 1, but for a tight prior they approach the prior
    # predictive softmax(m0), which does.
    rng = np.random.default_rng(2)
    n_context, n_labels = 3, 4
    d = n_context * n_labels
    mean = 0.5 + rng.normal(size=d)
    cov = random_spd(rng, d, 1e-4)
    x = random_context(rng, n_context)
    evidences = np.exp([laplace_update(mean, cov, x, f).log_evidence for f in range(n_labels)])
    logits = mean.reshape(n_context, n_labels).T @ x
    softmax = np.exp(logits - logits.max())
    softmax /= softmax.sum()
    np.testing.assert_allclose(evidences, softmax, rtol=2e-3)


@pytest.mark.parametrize("seed", range(4))
def test_broadcasting_equals_per_item_calls(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n_context, n_labels = 2, 3
    d = n_context * n_labels
    means = 0.5 + rng.normal(size=(3, 4, d))
    covs = np.array([[random_spd(rng, d, 0.5) for _ in range(4)] for _ in range(3)])
    xs = np.array([random_context(rng, n_context) for _ in range(3)])[:, None, :]  # (3, 1, C)
    xs[1, 0] = 0.0  # one degenerate context inside the batch
    labels = rng.integers(0, n_labels, size=(1, 4))

    res = laplace_update(means, covs, xs, labels)
    post_means, post_covs, log_c = res.mean, res.cov, res.log_evidence
    assert post_means.shape == (3, 4, d)
    assert post_covs.shape == (3, 4, d, d)
    assert np.shape(log_c) == (3, 4)
    for k, u in itertools.product(range(3), range(4)):
        one = laplace_update(means[k, u], covs[k, u], xs[k, 0], int(labels[0, u]))
        np.testing.assert_allclose(post_means[k, u], one.mean, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(post_covs[k, u], one.cov, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(log_c[k, u], one.log_evidence, rtol=1e-12, atol=1e-12)

    # one prior, many contexts, a scalar label
    xs_flat = xs[:, 0, :]
    res = laplace_update(means[0, 0], covs[0, 0], xs_flat, 1)
    post_means, post_covs, log_c = res.mean, res.cov, res.log_evidence
    assert post_means.shape == (3, d)
    for k in range(3):
        one = laplace_update(means[0, 0], covs[0, 0], xs_flat[k], 1)
        np.testing.assert_allclose(post_means[k], one.mean, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(post_covs[k], one.cov, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(log_c[k], one.log_evidence, rtol=1e-12, atol=1e-12)


def test_does_not_mutate_inputs() -> None:
    rng = np.random.default_rng(5)
    mean = rng.normal(size=6)
    cov = random_spd(rng, 6)
    x = np.array([1.0, 2.0])
    copies = (mean.copy(), cov.copy(), x.copy())
    laplace_update(mean, cov, x, 2)
    for before, after in zip(copies, (mean, cov, x), strict=True):
        np.testing.assert_array_equal(before, after)


# Prior scales (multiplying a fixed random SPD shape) from loose to tight. In units of the prior
# (errors whitened by the prior's Cholesky factor) the Laplace error vanishes as the prior
# tightens, because the log-likelihood becomes quadratic over the prior's support.
SCALES = (4.0, 1.0, 1 / 4, 1 / 16, 1 / 64)


def _whitened_errors(seed: int) -> np.ndarray:
    """Per scale: |mean err| + |cov err| (whitened) + |log-evidence err|, vs QMC (2^15 pts)."""
    rng = np.random.default_rng(seed)
    n_context, n_labels = 2, 3
    d = n_context * n_labels
    mean = 0.5 + rng.normal(size=d)
    shape = random_spd(rng, d, 1.0)
    x = random_context(rng, n_context, "binary" if seed % 2 else "real")
    x *= max(1.0, 1.0 / np.linalg.norm(x))  # a context that actually informs (|x| >= 1)
    label = int(rng.integers(n_labels))
    errors = []
    for scale in SCALES:
        cov = scale * shape
        lap = laplace_update(mean, cov, x, label)
        lap_mean, lap_cov, lap_log_c = lap.mean, lap.cov, lap.log_evidence
        qmc_mean, qmc_cov, qmc_log_c = exact_posterior_moments_qmc(
            mean, cov, x, label, 2**15, seed=seed
        )
        white = np.linalg.inv(np.linalg.cholesky(cov))
        errors.append(
            np.linalg.norm(white @ (lap_mean - qmc_mean))
            + np.linalg.norm(white @ (lap_cov - qmc_cov) @ white.T)
            + abs(lap_log_c - qmc_log_c)
        )
    return np.array(errors)


def test_approaches_exact_posterior_as_prior_tightens() -> None:
    errors = np.array([_whitened_errors(seed) for seed in range(8)])  # (problems, scales)
    mean_error = errors.mean(axis=0)
    print(
        "\nLaplace vs QMC, whitened error by prior scale",
        dict(zip(SCALES, mean_error, strict=True)),
    )
    assert np.all(np.diff(mean_error) < 0), mean_error
    assert mean_error[-1] < 0.1 * mean_error[0]
    assert mean_error[-1] < 0.01
    assert np.all(errors[:, -1] < 0.05)
    # loose priors are genuinely non-Gaussian posteriors: the check above is not vacuous
    assert mean_error[0] > 0.1


def _refine_longdouble(m0: np.ndarray, s0: np.ndarray, label: int, z: np.ndarray) -> np.ndarray:
    """A few Newton steps in extended precision on the optimality condition
    G(z) = (z - m0) + S0 (softmax(z) - e_f) = 0, Jacobian I + S0 (diag(p) - p p')."""
    ld = np.longdouble
    m, s, x = m0.astype(ld), s0.astype(ld), z.astype(ld)
    n = x.shape[0]
    for _ in range(6):
        e = np.exp(x - x.max())
        p = e / e.sum()
        grad = p.copy()
        grad[label] -= 1
        g = (x - m) + s @ grad
        jac = np.eye(n, dtype=ld) + s @ (np.diag(p) - np.outer(p, p))
        # Gaussian elimination with partial pivoting (numpy's solvers are double only)
        a = np.concatenate([jac, g[:, None]], axis=1)
        for c in range(n):
            piv = c + int(np.argmax(np.abs(a[c:, c])))
            a[[c, piv]] = a[[piv, c]]
            a[c + 1 :] -= np.outer(a[c + 1 :, c] / a[c, c], a[c])
        step = np.zeros(n, dtype=ld)
        for c in range(n - 1, -1, -1):
            step[c] = (a[c, n] - a[c, c + 1 : n] @ step[c + 1 :]) / a[c, c]
        x = x - step
    return x.astype(np.float64)


@pytest.mark.parametrize("log10_min_eig", [-3.0, -6.0, -10.0])
def test_newton_converges_on_ill_conditioned_logit_priors(log10_min_eig: float) -> None:
    """Logit priors with eigenvalues in 10^[log10_min_eig, 3] (condition numbers up to 1e13)
    and logits up to ~300: the damped Newton solve converges without a ConvergenceWarning
    (a regression test: the Armijo test once backtracked forever when the decrement sat at
    the objective's rounding level), and its mode matches an extended-precision Newton
    refinement to the accuracy double precision allows for the conditioning: measured
    relative errors are about cond(S0) * 1e-17 (<= 4e-9 up to cond 1e9)."""
    import warnings

    from oacmab.update.laplace import solve_logits

    rng = np.random.default_rng(int(-log10_min_eig))
    tol = {-3.0: 1e-10, -6.0: 1e-7}.get(log10_min_eig)
    # the extreme case is cheap to check (no refinement) and needs many problems: the old
    # Armijo test failed on about 1 in 10^4 of them
    for _ in range(15 if tol is not None else 300):
        n_labels, n_prior = int(rng.integers(2, 13)), 30 if tol is not None else 50
        s0 = np.empty((n_prior, n_labels, n_labels))
        for q in range(n_prior):
            basis, _ = np.linalg.qr(rng.normal(size=(n_labels, n_labels)))
            eig = 10 ** rng.uniform(log10_min_eig, 3, size=n_labels)
            s0[q] = (basis * eig) @ basis.T
            s0[q] = 0.5 * (s0[q] + s0[q].T)
        m0 = rng.normal(size=(n_prior, n_labels)) * 10 ** rng.uniform(-1, 2.5, (n_prior, 1))
        index = np.repeat(np.arange(n_prior), n_labels)
        labels = np.tile(np.arange(n_labels), n_prior)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            sol = solve_logits(m0, s0, np.zeros(n_prior, bool), index, labels)
        assert np.all(sol.success) and np.all(sol.iterations > 0)
        assert np.all(np.isfinite(sol.log_evidence)) and np.all(np.isfinite(sol.kl))
        if tol is None:
            continue  # cond up to 1e13: convergence and finiteness only
        for b in rng.choice(len(labels), size=5, replace=False):
            ref = _refine_longdouble(m0[index[b]], s0[index[b]], labels[b], sol.z[b])
            np.testing.assert_allclose(sol.z[b], ref, rtol=0, atol=tol * (1 + np.abs(ref).max()))


def test_newton_does_not_oscillate_on_a_broad_prior() -> None:
    """A logit prior met in a PSDA simulation (F = 4, S0 eigenvalues 0.3 .. 45, label 2): with
    a weak Armijo constant (1e-4) Newton accepted full steps that bounced between two points
    for 100 iterations and raised ConvergenceWarning. The mode must be found, and must
    satisfy the optimality condition (z - m0) + S0 (softmax(z) - e_f) = 0."""
    import warnings

    from scipy.special import softmax

    from oacmab.update.laplace import solve_logits

    m0 = np.array([4.531359804150055, 2.634860140623979, -0.740277765783871, 3.5740578210098737])
    s0 = np.array(
        [
            [12.157931225026122, 11.796896470156739, 9.13004543247583, 11.915126872340721],
            [11.796896470156739, 12.377011318062326, 9.124799226617817, 11.701292985162546],
            [9.13004543247583, 9.124799226617817, 17.69706398664087, 9.048091354265068],
            [11.915126872340721, 11.701292985162546, 9.048091354265068, 12.335488788231103],
        ]
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sol = solve_logits(m0[None], s0[None], np.zeros(1, bool), np.zeros(1, int), np.array([2]))
    assert sol.success[0] and sol.iterations[0] <= 10
    z = sol.z[0]
    grad = softmax(z)
    grad[2] -= 1.0
    np.testing.assert_allclose((z - m0) + s0 @ grad, 0.0, atol=1e-9)
    ref = _refine_longdouble(m0, s0, 2, z)
    np.testing.assert_allclose(z, ref, rtol=0, atol=1e-10)
