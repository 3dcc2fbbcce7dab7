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


# --------------------------------------------------------------------------------------------
# The compiled Runnalls reduction against an independent slow greedy loop
# --------------------------------------------------------------------------------------------

EPS = float(np.finfo(np.float64).eps)


def _ref_logdet(p: np.ndarray) -> np.ndarray:
    """log|P| over a stack, -inf where slogdet's sign is not positive."""
    sign, logdet = np.linalg.slogdet(p)
    return np.where(sign > 0, logdet, -np.inf)


def _ref_merge(
    w_i: np.ndarray, m_i: np.ndarray, p_i: np.ndarray, w_j: np.ndarray, m_j: np.ndarray,
    p_j: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """The moment-preserving merge written out from its formula (stacks of pairs)."""
    w = w_i + w_j
    m = (w_i[:, None] * m_i + w_j[:, None] * m_j) / w[:, None]
    diff = m_i - m_j
    p = (w_i[:, None, None] * p_i + w_j[:, None, None] * p_j) / w[:, None, None] + (
        w_i * w_j / w**2
    )[:, None, None] * np.einsum("nk,nl->nkl", diff, diff)
    return w, m, 0.5 * (p + np.swapaxes(p, 1, 2))


def _ref_costs(w: np.ndarray, m: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All pairs i < j of the current mixands and their B(i,j), recomputed from scratch."""
    rows, cols = np.triu_indices(w.shape[0], k=1)
    w_ij, _, p_ij = _ref_merge(w[rows], m[rows], p[rows], w[cols], m[cols], p[cols])
    ld = _ref_logdet(p)
    cost = 0.5 * (w_ij * _ref_logdet(p_ij) - w[rows] * ld[rows] - w[cols] * ld[cols])
    return np.stack([rows, cols], axis=1), cost


def _hard_mixture(rng: np.random.Generator, n: int, d: int, near_singular: bool) -> GaussianMixture:
    """Weights with zeros and ties, a duplicated mixand, and (optionally) covariances with
    eigenvalues down to 1e-6 of their largest."""
    weights = rng.dirichlet(np.ones(n))
    if n >= 4:
        weights[2] = weights[1]  # a tie in weight
    if n >= 6:
        weights[rng.choice(np.arange(4, n), size=max(1, n // 6), replace=False)] = 0.0
    means = 0.5 + rng.normal(size=(n, d)) * rng.uniform(0.1, 2.0)
    covs = np.empty((n, d, d))
    for u in range(n):
        if near_singular and u % 2 == 0:
            q, _ = np.linalg.qr(rng.normal(size=(d, d)))
            covs[u] = (q * np.logspace(-6, 0, d)) @ q.T
        else:
            covs[u] = random_spd(rng, d, float(np.exp(rng.uniform(-3.0, 1.0))))
    if n >= 4:  # mixand 3 a copy of mixand 1: exact ties in the costs
        weights[3], means[3], covs[3] = weights[1], means[1], covs[1]
    return GaussianMixture(weights / weights.sum(), means, covs)


def _cost_tolerance(w: np.ndarray, m: np.ndarray, p: np.ndarray) -> float:
    """Rounding allowance for comparing two implementations' costs: every merged covariance
    lies between the smallest eigenvalue of the mixands and the largest plus the spread of
    the means, which bounds its condition number and so the error of its log-determinant."""
    eig = np.linalg.eigvalsh(p)
    spread = float(np.max(np.sum((m[:, None, :] - m[None, :, :]) ** 2, axis=-1)))
    kappa = (float(eig.max()) + spread) / float(eig.min())
    return 1e-10 + 64.0 * m.shape[1] * EPS * kappa


@pytest.mark.parametrize("d", [1, 2, 5, 12, 36])
@pytest.mark.parametrize("n", [2, 11, 20, 40])
@pytest.mark.parametrize("near_singular", [False, True])
def test_compiled_runnalls_equals_slow_reference(d: int, n: int, near_singular: bool) -> None:
    from oacmab.reduction.runnalls import runnalls_reduce_arrays

    rng = np.random.default_rng([d, n, int(near_singular)])
    mix = _hard_mixture(rng, n, d, near_singular)
    pruned = mix.prune()
    n_pos = pruned.n_components
    assert n_pos == n or n >= 6
    w0, m0, p0 = (np.array(x) for x in (pruned.weights, pruned.means, pruned.covs))
    *_, merges = runnalls_reduce_arrays(w0[None], m0[None], p0[None], 1)
    merges = merges[0]
    assert merges.shape == (n_pos - 1, 2)
    tol = _cost_tolerance(w0, m0, p0)

    # replay the compiled merge sequence in the reference: each merged pair must be a least
    # cost pair (to the rounding allowance), and the least one when no other is that close
    w, m, p = w0.copy(), m0.copy(), p0.copy()
    index = list(range(n_pos))  # position in (w, m, p) -> input index of the mixand kept there
    unambiguous = 0
    tol_moments = _moment_tol(mix)
    for step, (i, j) in enumerate(merges):
        assert 0 <= i < j < n_pos and i in index and j in index
        pairs, cost = _ref_costs(w, m, p)
        a, b = index.index(i), index.index(j)
        chosen = int(np.flatnonzero((pairs[:, 0] == a) & (pairs[:, 1] == b))[0])
        best = float(np.min(cost))
        assert cost[chosen] <= best + tol, (step, cost[chosen], best, tol)
        close = np.flatnonzero(cost <= best + tol)
        if close.size == 1:
            unambiguous += 1
            assert close[0] == chosen, (step, pairs[close[0]], (a, b))
        w_ab, m_ab, p_ab = _ref_merge(w[[a]], m[[a]], p[[a]], w[[b]], m[[b]], p[[b]])
        w[a], m[a], p[a] = w_ab[0], m_ab[0], p_ab[0]
        keep = np.arange(w.shape[0]) != b
        w, m, p = w[keep], m[keep], p[keep]
        del index[b]
        # the compiled reduction to this size: the same mixands, in input order, and the
        # whole mixture's mean and covariance preserved
        target = n_pos - step - 1
        out = runnalls_reduce(mix, target)
        assert out.n_components == target
        np.testing.assert_allclose(out.weights, w / w.sum(), rtol=1e-10, atol=1e-15)
        scale_m = 1.0 + float(np.abs(m0).max())
        np.testing.assert_allclose(out.means, m, rtol=1e-10, atol=1e-10 * scale_m)
        scale_p = float(np.abs(p0).max()) + scale_m**2
        np.testing.assert_allclose(out.covs, p, rtol=1e-10, atol=1e-10 * scale_p)
        np.testing.assert_allclose(out.mean(), mix.mean(), rtol=0, atol=tol_moments)
        np.testing.assert_allclose(out.cov(), mix.cov(), rtol=0, atol=tol_moments)
        # the merges to a size are the first merges to any smaller size
        *_, prefix = runnalls_reduce_arrays(w0[None], m0[None], p0[None], target)
        np.testing.assert_array_equal(prefix[0], merges[: step + 1])
    if not near_singular:
        assert unambiguous >= (n_pos - 1) // 2, (unambiguous, n_pos)


def test_exact_cost_ties_go_to_the_lexicographically_smallest_pair() -> None:
    # means 3, 0, 1, 2 (exact in binary), equal weights and covariances: the pairs (0, 3),
    # (1, 2), (2, 3) have equal costs in exact arithmetic, and in floating point too
    from oacmab.reduction.runnalls import runnalls_reduce_arrays

    means = np.array([[3.0, 0.0], [0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    covs = np.broadcast_to(np.eye(2), (4, 2, 2))
    mix = GaussianMixture(np.full(4, 0.25), means, covs)
    cost = runnalls_cost(mix)
    assert cost[0, 3] == cost[1, 2] == cost[2, 3] < min(cost[0, 1], cost[0, 2], cost[1, 3])
    *_, merges = runnalls_reduce_arrays(mix.weights[None], mix.means[None], mix.covs[None], 1)
    np.testing.assert_array_equal(merges[0, 0], [0, 3])  # merged at index 0: mean 2.5
    out = runnalls_reduce(mix, 3)
    np.testing.assert_array_equal(out.weights, [0.5, 0.25, 0.25])
    np.testing.assert_array_equal(out.means[:, 0], [2.5, 0.0, 1.0])
    np.testing.assert_array_equal(out.covs[0], [[1.25, 0.0], [0.0, 1.0]])
    # then (1, 2) (cost 0.5 * 0.5 log 1.25) before any pair with the heavier mixand 0
    np.testing.assert_array_equal(merges[0, 1], [1, 2])


def test_degenerate_log_determinants() -> None:
    # Cholesky's rule: log|P| = -inf when a pivot is not positive. A singular mixand makes its
    # costs +inf; two mixands singular in one direction give a singular merge and a NaN cost
    # (-inf + inf), which is merged first (numpy.argmin's rule); an indefinite matrix of
    # positive determinant counts as singular (slogdet would give it a finite log|P|).
    from oacmab.reduction.runnalls import runnalls_cost_array, runnalls_reduce_arrays

    s = np.array([[1.0, 0.0], [0.0, 0.0]])
    w = np.array([0.5, 0.25, 0.25])
    m = np.array([[0.0, 1.0], [0.0, 0.0], [1.0, 0.0]])
    p = np.stack([np.eye(2), s, s])
    cost = runnalls_cost_array(w, m, p)
    assert cost[0, 1] == cost[0, 2] == np.inf
    assert np.isnan(cost[1, 2])
    *_, merges = runnalls_reduce_arrays(w[None], m[None], p[None], 2)
    np.testing.assert_array_equal(merges[0], [[1, 2]])

    indefinite = -np.eye(2)  # det = +1, slogdet's sign +1
    assert np.linalg.slogdet(indefinite)[0] > 0
    cost = runnalls_cost_array(
        np.array([0.9, 0.1]), np.array([[0.0, 0.0], [1.0, 0.0]]), np.stack([np.eye(2), indefinite])
    )
    assert cost[0, 1] == np.inf


def test_batched_reduction_equals_one_at_a_time_bit_for_bit() -> None:
    from oacmab.reduction import runnalls_reduce_batch
    from oacmab.reduction.runnalls import runnalls_reduce_arrays

    rng = np.random.default_rng(21)
    limit = 10
    mixtures = [
        _hard_mixture(rng, int(rng.choice([4, 12, 20, 20, 20, 21])), d, bool(rng.integers(2)))
        for d in (3, 12, 12, 12, 36, 12, 3, 12)
    ]
    got = runnalls_reduce_batch(mixtures, limit)
    assert len(got) == len(mixtures)
    for mix, out in zip(mixtures, got, strict=True):
        ref = runnalls_reduce(mix, limit)
        assert out.n_components == min(limit, mix.prune().n_components)
        for a, b in ((out.weights, ref.weights), (out.means, ref.means), (out.covs, ref.covs)):
            assert np.array_equal(a, b)
    # the array entry point: B mixtures of one size in one call, each as if alone
    same = [_hard_mixture(rng, 20, 12, bool(b % 2)).prune() for b in range(6)]
    same = [x for x in same if x.n_components == same[0].n_components]
    together = runnalls_reduce_arrays(
        np.stack([x.weights for x in same]),
        np.stack([x.means for x in same]),
        np.stack([x.covs for x in same]),
        limit,
    )
    for q, x in enumerate(same):
        alone = runnalls_reduce_arrays(x.weights[None], x.means[None], x.covs[None], limit)
        for t, one in zip(together, alone, strict=True):
            assert np.array_equal(t[q], one[0])
    assert runnalls_reduce_batch([], limit) == []


def test_batched_reduction_validates_its_arguments() -> None:
    from oacmab.reduction import runnalls_reduce_batch

    mix = random_mixture(np.random.default_rng(0), 3, 2)
    with pytest.raises(TypeError, match=r"mixtures\[1\] must be a GaussianMixture"):
        runnalls_reduce_batch([mix, np.eye(2)], 2)  # type: ignore[list-item]
    with pytest.raises(ValueError, match="max_components must be >= 1"):
        runnalls_reduce_batch([mix], 0)
    with pytest.raises(TypeError, match="max_components must be an integer"):
        runnalls_reduce_batch([mix], 2.0)  # type: ignore[arg-type]
