"""GaussianMixture: construction, moments, density, sampling, marginals."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from helpers import random_mixture, random_spd
from oacmab import GaussianMixture


def _direct_moments(mix: GaussianMixture) -> tuple[np.ndarray, np.ndarray]:
    mean = sum(w * m for w, m in zip(mix.weights, mix.means, strict=True))
    cov = sum(
        w * (p + np.outer(m - mean, m - mean))
        for w, m, p in zip(mix.weights, mix.means, mix.covs, strict=True)
    )
    return mean, cov


def test_properties_and_from_gaussian() -> None:
    rng = np.random.default_rng(0)
    mix = random_mixture(rng, 4, 6)
    assert mix.n_components == 4
    assert mix.dim == 6
    assert mix.weights.shape == (4,)
    assert mix.means.shape == (4, 6)
    assert mix.covs.shape == (4, 6, 6)

    mean = rng.normal(size=3)
    cov = random_spd(rng, 3)
    single = GaussianMixture.from_gaussian(mean, cov)
    assert single.n_components == 1
    assert single.dim == 3
    np.testing.assert_array_equal(single.weights, [1.0])
    np.testing.assert_allclose(single.mean(), mean, rtol=0, atol=1e-15)
    np.testing.assert_allclose(single.cov(), cov, rtol=1e-14, atol=1e-15)


def test_frozen() -> None:
    mix = random_mixture(np.random.default_rng(1), 2, 3)
    with pytest.raises(dataclasses.FrozenInstanceError):
        mix.weights = np.array([0.5, 0.5])  # type: ignore[misc]


def test_mean_and_cov_are_the_whole_mixture_moments() -> None:
    rng = np.random.default_rng(2)
    for _ in range(5):
        mix = random_mixture(rng, int(rng.integers(1, 7)), int(rng.integers(1, 6)))
        mean, cov = _direct_moments(mix)
        np.testing.assert_allclose(mix.mean(), mean, rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(mix.cov(), cov, rtol=1e-12, atol=1e-13)


def test_logpdf_matches_scipy_and_broadcasts() -> None:
    rng = np.random.default_rng(3)
    mix = random_mixture(rng, 3, 4)
    points = rng.normal(0.5, 1.0, size=(2, 5, 4))
    expected = np.log(
        sum(
            w * multivariate_normal(m, p).pdf(points)
            for w, m, p in zip(mix.weights, mix.means, mix.covs, strict=True)
        )
    )
    got = mix.logpdf(points)
    assert got.shape == (2, 5)
    np.testing.assert_allclose(got, expected, rtol=1e-11, atol=1e-12)
    single = mix.logpdf(points[0, 0])
    assert np.shape(single) == ()
    np.testing.assert_allclose(single, expected[0, 0], rtol=1e-11)


def test_logpdf_far_in_the_tail_is_finite() -> None:
    mix = GaussianMixture([0.3, 0.7], [[0.0], [1.0]], [[[1e-2]], [[1e-2]]])
    value = mix.logpdf(np.array([[60.0]]))
    assert np.all(np.isfinite(value))
    # dominated by the second mixand: log 0.7 + log N(60; 1, 0.01)
    expected = np.log(0.7) + multivariate_normal(1.0, 1e-2).logpdf(60.0)
    np.testing.assert_allclose(value, [expected], rtol=1e-10)


def test_sample_shape_and_moments() -> None:
    rng = np.random.default_rng(4)
    mix = random_mixture(rng, 3, 3, mean_spread=2.0)
    n = 200_000
    draws = mix.sample(np.random.default_rng(5), n)
    assert draws.shape == (n, 3)
    mean, cov = mix.mean(), mix.cov()
    # standard error of the sample mean is sqrt(diag(cov)/n); allow 6 sigma
    se = np.sqrt(np.diag(cov) / n)
    assert np.all(np.abs(draws.mean(axis=0) - mean) < 6 * se)
    np.testing.assert_allclose(np.cov(draws.T), cov, rtol=0, atol=0.03 * np.abs(cov).max())


def test_sample_is_reproducible_from_the_generator() -> None:
    mix = random_mixture(np.random.default_rng(6), 2, 2)
    a = mix.sample(np.random.default_rng(7), 10)
    b = mix.sample(np.random.default_rng(7), 10)
    np.testing.assert_array_equal(a, b)


def test_marginal() -> None:
    rng = np.random.default_rng(8)
    mix = random_mixture(rng, 3, 5)
    idx = [3, 0]
    marg = mix.marginal(idx)
    assert isinstance(marg, GaussianMixture)
    assert marg.dim == 2
    np.testing.assert_array_equal(marg.weights, mix.weights)
    np.testing.assert_array_equal(marg.means, mix.means[:, idx])
    np.testing.assert_array_equal(marg.covs, mix.covs[:, idx][:, :, idx])
    np.testing.assert_allclose(marg.mean(), mix.mean()[idx], rtol=1e-13)
    np.testing.assert_allclose(marg.cov(), mix.cov()[np.ix_(idx, idx)], rtol=1e-12, atol=1e-14)


def test_construction_does_not_alias_or_freeze_caller_arrays() -> None:
    rng = np.random.default_rng(9)
    weights = np.array([0.25, 0.75])
    means = rng.normal(size=(2, 3))
    covs = np.array([random_spd(rng, 3) for _ in range(2)])
    mix = GaussianMixture(weights, means, covs)
    expected_mean = mix.mean()
    for name, arr in (("weights", weights), ("means", means), ("covs", covs)):
        assert arr.flags.writeable, f"GaussianMixture(...) made the caller's {name} read-only"
    means[:] = 100.0
    weights[:] = [1.0, 0.0]
    covs[:] = np.eye(3)
    np.testing.assert_allclose(mix.mean(), expected_mean)

    mean, cov = rng.normal(size=3), random_spd(rng, 3)
    single = GaussianMixture.from_gaussian(mean, cov)
    expected = single.means.copy()
    assert mean.flags.writeable and cov.flags.writeable
    mean[:] = 100.0
    np.testing.assert_array_equal(single.means, expected)
