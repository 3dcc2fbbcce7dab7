"""Runnalls and Salmond reduction: invariants, brute-force references, external test vector."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.io
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linear_sum_assignment

from helpers import SHARED, random_mixture, random_spd
from oacmab import GaussianMixture, runnalls_reduce, salmond_reduce
from oacmab.reduction import runnalls_cost
from oacmab.reference import runnalls_bruteforce, runnalls_pair_cost, salmond_bruteforce

REDUCERS = {"runnalls": runnalls_reduce, "salmond": salmond_reduce}
BRUTEFORCE = {"runnalls": runnalls_bruteforce, "salmond": salmond_bruteforce}


def _moment_tol(mix: GaussianMixture) -> float:
    return 1e-10 * (1.0 + float(np.abs(mix.cov()).max()) + float(np.abs(mix.mean()).max()) ** 2)


@pytest.mark.parametrize("method", sorted(REDUCERS))
@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_components=st.integers(1, 16),
    d=st.integers(1, 5),
    max_components=st.integers(1, 12),
    mean_spread=st.floats(0.0, 5.0),
    scale_high=st.floats(0.01, 10.0),
)
def test_reduction_preserves_whole_mixture_moments(
    method: str,
    seed: int,
    n_components: int,
    d: int,
    max_components: int,
    mean_spread: float,
    scale_high: float,
) -> None:
    rng = np.random.default_rng(seed)
    mix = random_mixture(
        rng, n_components, d, scale=(scale_high / 100, scale_high), mean_spread=mean_spread
    )
    out = REDUCERS[method](mix, max_components)
    assert isinstance(out, GaussianMixture)
    assert out.n_components == min(n_components, max_components)
    tol = _moment_tol(mix)
    np.testing.assert_allclose(out.mean(), mix.mean(), rtol=0, atol=tol)
    np.testing.assert_allclose(out.cov(), mix.cov(), rtol=0, atol=tol)
    np.testing.assert_allclose(out.weights.sum(), 1.0, rtol=1e-13)
    np.linalg.cholesky(out.covs)


@pytest.mark.parametrize("method", sorted(REDUCERS))
@pytest.mark.parametrize("seed", range(8))
def test_reduction_equals_bruteforce(method: str, seed: int) -> None:
    rng = np.random.default_rng(seed)
    n_components = int(rng.integers(2, 15))
    d = int(rng.integers(1, 5))
    mix = random_mixture(rng, n_components, d, scale=(0.01, 3.0), mean_spread=1.5)
    for max_components in {1, int(rng.integers(1, n_components + 1)), n_components - 1}:
        out = REDUCERS[method](mix, max_components)
        w, m, p = BRUTEFORCE[method](mix.weights, mix.means, mix.covs, max_components)
        assert out.n_components == w.shape[0]
        np.testing.assert_allclose(out.weights, w, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(out.means, m, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(out.covs, p, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("method", sorted(REDUCERS))
def test_small_mixture_is_unchanged(method: str) -> None:
    mix = random_mixture(np.random.default_rng(3), 4, 3)
    for max_components in (4, 5, 100):
        out = REDUCERS[method](mix, max_components)
        np.testing.assert_array_equal(out.weights, mix.weights)
        np.testing.assert_array_equal(out.means, mix.means)
        np.testing.assert_array_equal(out.covs, mix.covs)


@pytest.mark.parametrize("method", sorted(REDUCERS))
def test_zero_weight_mixands(method: str) -> None:
    # GaussianMixture accepts zero weights; merging two of them must not give 0/0.
    rng = np.random.default_rng(6)
    means = rng.normal(size=(5, 2))
    covs = np.array([random_spd(rng, 2) for _ in range(5)])
    mix = GaussianMixture([0.0, 0.5, 0.0, 0.5, 0.0], means, covs)
    out = REDUCERS[method](mix, 2)
    assert np.all(np.isfinite(out.means)), out.means
    assert np.all(np.isfinite(out.covs)), out.covs
    # the zero-weight mixands vanish into the others: the two real mixands remain
    order = np.argsort(out.means[:, 0])
    expected = np.argsort(means[[1, 3], 0])
    np.testing.assert_allclose(out.weights[order], [0.5, 0.5], rtol=1e-14)
    np.testing.assert_allclose(out.means[order], means[[1, 3]][expected], rtol=1e-13)
    np.testing.assert_allclose(out.covs[order], covs[[1, 3]][expected], rtol=1e-13)
    np.testing.assert_allclose(out.mean(), mix.mean(), atol=1e-13)
    np.testing.assert_allclose(out.cov(), mix.cov(), atol=1e-13)


def test_runnalls_cost_matrix() -> None:
    rng = np.random.default_rng(4)
    mix = random_mixture(rng, 6, 3, scale=(0.05, 2.0), mean_spread=1.0)
    # make mixand 4 a copy of mixand 1 (same mean and covariance, different weight)
    weights = mix.weights.copy()
    means = mix.means.copy()
    covs = mix.covs.copy()
    means[4], covs[4] = means[1], covs[1]
    mix = GaussianMixture(weights, means, covs)

    cost = runnalls_cost(mix)
    assert cost.shape == (6, 6)
    np.testing.assert_array_equal(cost, cost.T)
    np.testing.assert_array_equal(np.diag(cost), 0.0)
    assert abs(cost[1, 4]) < 1e-12
    off_diagonal = cost[~np.eye(6, dtype=bool)]
    assert np.all(off_diagonal >= -1e-12)  # B(i,j) >= 0 by concavity of log det
    for i in range(6):
        for j in range(6):
            if i != j:
                ref = runnalls_pair_cost(
                    weights[i], means[i], covs[i], weights[j], means[j], covs[j]
                )
                np.testing.assert_allclose(cost[i, j], ref, rtol=1e-10, atol=1e-13)


def test_identical_mixands_are_merged_first() -> None:
    rng = np.random.default_rng(5)
    cov = random_spd(rng, 2)
    means = np.array([[0.0, 0.0], [3.0, 1.0], [-2.0, 4.0], [3.0, 1.0]])
    covs = np.array([cov, 2 * cov, 0.5 * cov, 2 * cov])
    mix = GaussianMixture([0.1, 0.2, 0.3, 0.4], means, covs)
    for reduce in (runnalls_reduce, salmond_reduce):
        out = reduce(mix, 3)
        np.testing.assert_allclose(out.weights, [0.1, 0.6, 0.3], rtol=1e-14)
        np.testing.assert_allclose(out.means, means[:3], rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(out.covs, covs[:3], rtol=1e-14, atol=1e-15)


EXTERNAL = SHARED / "external" / "runnalls-vector"


@pytest.mark.skipif(
    not (EXTERNAL / "from_python.mat").is_file(),
    reason=f"external Runnalls test vector not found at {EXTERNAL} (shared/ beside the repo)",
)
def test_runnalls_external_vector() -> None:
    src = scipy.io.loadmat(EXTERNAL / "from_python.mat")
    expected = scipy.io.loadmat(EXTERNAL / "from_matlab.mat")
    weights = src["weights"].ravel()
    mix = GaussianMixture(weights / weights.sum(), src["means"], src["covariances"])
    assert mix.n_components == 100
    out = runnalls_reduce(mix, int(src["max_num_mixands"].item()))

    exp_w = expected["weights"].ravel()
    exp_w = exp_w / exp_w.sum()
    exp_m = expected["means"]
    exp_p = np.moveaxis(expected["covariances"], -1, 0)  # (2, 2, 10) -> (10, 2, 2)
    assert out.n_components == exp_w.shape[0] == 10

    distance = np.linalg.norm(out.means[:, None, :] - exp_m[None, :, :], axis=-1)
    rows, cols = linear_sum_assignment(distance)
    assert np.all(distance[rows, cols] < 1e-10)
    np.testing.assert_allclose(out.weights[rows], exp_w[cols], rtol=1e-12, atol=0)
    np.testing.assert_allclose(out.means[rows], exp_m[cols], rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(out.covs[rows], exp_p[cols], rtol=1e-12, atol=1e-13)
