"""Checks of the slow reference implementations themselves (they are the tests' oracles)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.io
from scipy.optimize import approx_fprime, linear_sum_assignment
from scipy.special import log_softmax

from helpers import SHARED, random_context, random_spd
from oacmab.reference import (
    exact_posterior_moments_qmc,
    gaussian_kl,
    laplace_theta,
    merge_pair,
    runnalls_bruteforce,
)


def test_laplace_theta_is_a_stationary_point_with_the_right_curvature() -> None:
    rng = np.random.default_rng(0)
    n_context, n_labels = 2, 3
    d = n_context * n_labels
    mean, cov = 0.5 + rng.normal(size=d), random_spd(rng, d)
    x, label = random_context(rng, n_context), 2
    post_mean, post_cov, _ = laplace_theta(mean, cov, x, label)
    precision = np.linalg.inv(cov)

    def neg_log_post(theta: np.ndarray) -> float:
        diff = theta - mean
        return 0.5 * diff @ precision @ diff - log_softmax(theta.reshape(2, 3).T @ x)[label]

    grad = approx_fprime(post_mean, neg_log_post, 1e-7)
    assert np.max(np.abs(grad)) < 1e-5
    hess = np.array(
        [
            approx_fprime(post_mean, lambda t, i=i: approx_fprime(t, neg_log_post, 1e-5)[i], 1e-5)
            for i in range(d)
        ]
    )
    np.testing.assert_allclose(np.linalg.inv(post_cov), hess, rtol=0, atol=1e-3)


def test_laplace_theta_zero_context() -> None:
    mean, cov = np.arange(4.0), np.eye(4)
    post_mean, post_cov, log_c = laplace_theta(mean, cov, np.zeros(2), 1)
    np.testing.assert_array_equal(post_mean, mean)
    np.testing.assert_array_equal(post_cov, cov)
    assert log_c == pytest.approx(-np.log(2.0), rel=1e-15)


def test_qmc_evidence_of_a_tight_prior_is_the_likelihood_at_the_mean() -> None:
    rng = np.random.default_rng(1)
    mean = rng.normal(size=6)
    x = np.array([1.0, 2.0])
    _, _, log_c = exact_posterior_moments_qmc(mean, 1e-8 * np.eye(6), x, 0, 2**10)
    assert log_c == pytest.approx(log_softmax(mean.reshape(2, 3).T @ x)[0], abs=1e-6)


def test_gaussian_kl_hand_values() -> None:
    assert gaussian_kl(np.zeros(2), np.eye(2), np.zeros(2), np.eye(2)) == pytest.approx(0.0)
    # KL(N(0, 1) || N(1, 4)) = log 2 + (1 + 1) / 8 - 1/2
    got = gaussian_kl(np.zeros(1), np.eye(1), np.ones(1), 4 * np.eye(1))
    assert got == pytest.approx(np.log(2.0) + 2.0 / 8.0 - 0.5, rel=1e-14)


def test_merge_pair_preserves_moments() -> None:
    rng = np.random.default_rng(2)
    m1, m2 = rng.normal(size=3), rng.normal(size=3)
    p1, p2 = random_spd(rng, 3), random_spd(rng, 3)
    w, m, p = merge_pair(0.2, m1, p1, 0.5, m2, p2)
    mean = (0.2 * m1 + 0.5 * m2) / 0.7
    second = (0.2 * (p1 + np.outer(m1, m1)) + 0.5 * (p2 + np.outer(m2, m2))) / 0.7
    assert w == pytest.approx(0.7)
    np.testing.assert_allclose(m, mean, rtol=1e-14)
    np.testing.assert_allclose(p + np.outer(m, m), second, rtol=1e-13)


EXTERNAL = SHARED / "external" / "runnalls-vector"


@pytest.mark.slow
@pytest.mark.skipif(
    not (EXTERNAL / "from_python.mat").is_file(),
    reason=f"external Runnalls test vector not found at {EXTERNAL} (shared/ beside the repo)",
)
def test_runnalls_bruteforce_reproduces_external_vector() -> None:
    src = scipy.io.loadmat(EXTERNAL / "from_python.mat")
    expected = scipy.io.loadmat(EXTERNAL / "from_matlab.mat")
    weights = src["weights"].ravel()
    w, m, p = runnalls_bruteforce(weights / weights.sum(), src["means"], src["covariances"], 10)
    exp_w = expected["weights"].ravel() / expected["weights"].sum()
    exp_p = np.moveaxis(expected["covariances"], -1, 0)
    rows, cols = linear_sum_assignment(
        np.linalg.norm(m[:, None, :] - expected["means"][None, :, :], axis=-1)
    )
    np.testing.assert_allclose(w[rows], exp_w[cols], rtol=1e-12)
    np.testing.assert_allclose(m[rows], expected["means"][cols], rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(p[rows], exp_p[cols], rtol=1e-12, atol=1e-13)
