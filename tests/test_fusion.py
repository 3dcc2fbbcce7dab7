"""Naive and PSDA fusion (Algorithm 1) against hand computations from laplace_theta."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import logsumexp

from helpers import random_context, random_mixture
from oacmab import GaussianMixture, naive_update, psda_update
from oacmab.reference import laplace_theta


def _by_hand(mix: GaussianMixture, x: np.ndarray, label: int, fp_rate: float):
    """Algorithm 1 line by line, in log space, from the theta-space reference Laplace."""
    n_labels = mix.dim // x.shape[0]
    posts = [laplace_theta(m, p, x, label) for m, p in zip(mix.means, mix.covs, strict=True)]
    post_means = np.array([p[0] for p in posts])
    post_covs = np.array([p[1] for p in posts])
    log_c = np.array([p[2] for p in posts])
    with np.errstate(divide="ignore"):
        log_wc = np.log(mix.weights) + log_c
        log_lambda = logsumexp(log_wc)
        post_weights = np.exp(log_wc - log_lambda)
        log_g0 = np.log(fp_rate) - np.log(n_labels)
        log_g1 = np.log1p(-fp_rate) + log_lambda
    norm = np.logaddexp(log_g0, log_g1)
    gamma = np.exp([log_g0 - norm, log_g1 - norm])
    return post_weights, post_means, post_covs, gamma


@pytest.mark.parametrize("seed", range(6))
def test_gamma_and_mixture_match_algorithm_1(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n_context, n_labels = int(rng.integers(1, 4)), int(rng.integers(2, 6))
    d = n_context * n_labels
    mix = random_mixture(rng, int(rng.integers(1, 5)), d, scale=(0.05, 2.0))
    x = random_context(rng, n_context, "binary" if seed % 2 else "real")
    label = int(rng.integers(n_labels))
    fp_rate = float(rng.uniform(0.05, 0.95))

    out, gamma = psda_update(mix, x, label, fp_rate)
    post_w, post_m, post_p, gamma_ref = _by_hand(mix, x, label, fp_rate)

    assert gamma.shape == (2,)
    np.testing.assert_allclose(gamma, gamma_ref, rtol=1e-8)
    np.testing.assert_allclose(gamma.sum(), 1.0, rtol=1e-14)
    m = mix.n_components
    assert out.n_components == 2 * m
    np.testing.assert_allclose(out.weights[:m], gamma_ref[0] * mix.weights, rtol=1e-8)
    np.testing.assert_allclose(out.weights[m:], gamma_ref[1] * post_w, rtol=1e-8)
    np.testing.assert_allclose(out.weights.sum(), 1.0, rtol=1e-13)
    np.testing.assert_array_equal(out.means[:m], mix.means)
    np.testing.assert_array_equal(out.covs[:m], mix.covs)
    np.testing.assert_allclose(out.means[m:], post_m, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(out.covs[m:], post_p, rtol=1e-8, atol=1e-8)


@pytest.mark.parametrize("seed", range(4))
def test_fp_rate_zero_is_the_naive_update(seed: int) -> None:
    rng = np.random.default_rng(seed)
    mix = random_mixture(rng, 3, 6)
    x = random_context(rng, 2)
    label = int(rng.integers(3))
    naive = naive_update(mix, x, label)
    out, gamma = psda_update(mix, x, label, 0.0)
    np.testing.assert_array_equal(gamma, [0.0, 1.0])
    assert out.n_components == naive.n_components == mix.n_components
    np.testing.assert_allclose(out.weights, naive.weights, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(out.means, naive.means, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(out.covs, naive.covs, rtol=1e-14, atol=1e-15)

    post_w, post_m, post_p, _ = _by_hand(mix, x, label, 0.5)
    np.testing.assert_allclose(naive.weights, post_w, rtol=1e-8)
    np.testing.assert_allclose(naive.means, post_m, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(naive.covs, post_p, rtol=1e-8, atol=1e-8)


@pytest.mark.parametrize("seed", range(3))
def test_fp_rate_one_returns_the_prior(seed: int) -> None:
    rng = np.random.default_rng(seed)
    mix = random_mixture(rng, 4, 8)
    out, gamma = psda_update(mix, random_context(rng, 2), 1, 1.0)
    np.testing.assert_array_equal(gamma, [1.0, 0.0])
    assert out.n_components == mix.n_components
    np.testing.assert_allclose(out.weights, mix.weights, rtol=1e-15)
    np.testing.assert_array_equal(out.means, mix.means)
    np.testing.assert_array_equal(out.covs, mix.covs)


def test_zero_context_gamma_is_the_prior_fp_rate() -> None:
    # x = 0: every evidence is 1/F, so Lambda = 1/F and gamma0 = FP exactly.
    rng = np.random.default_rng(7)
    mix = random_mixture(rng, 2, 6)
    out, gamma = psda_update(mix, np.zeros(3), 0, 0.3)
    np.testing.assert_allclose(gamma, [0.3, 0.7], rtol=1e-13)
    np.testing.assert_allclose(out.weights, np.concatenate([0.3 * mix.weights, 0.7 * mix.weights]))


def _extreme_mixture(offsets: list[float], n_context: int = 3, n_labels: int = 4):
    """Mixands whose mean strongly favours label 0 (Theta[:, 0] = offset), tight-ish covs."""
    d = n_context * n_labels
    means = np.zeros((len(offsets), d))
    for u, offset in enumerate(offsets):
        means[u].reshape(n_context, n_labels)[:, 0] = offset
    covs = np.broadcast_to(0.5 * np.eye(d), (len(offsets), d, d)).copy()
    return GaussianMixture(np.full(len(offsets), 1.0 / len(offsets)), means, covs)


def test_tiny_evidences_stay_finite_and_match_log_space_hand_computation() -> None:
    # log C ~ -600 (representable once multiplied out) and ~ -900 (underflows exp)
    mix = _extreme_mixture([200.0, 300.0])
    x = np.ones(3)
    out, gamma = psda_update(mix, x, 2, 0.2)
    _, _, _, gamma_ref = _by_hand(mix, x, 2, 0.2)
    assert np.all(np.isfinite(gamma))
    assert 0.0 < gamma[1] < 1e-200
    np.testing.assert_allclose(gamma, gamma_ref, rtol=1e-6)
    assert np.all(np.isfinite(out.weights))
    np.testing.assert_allclose(out.weights.sum(), 1.0, rtol=1e-14)
    assert np.all(np.isfinite(out.means))
    assert np.all(np.isfinite(out.covs))


@pytest.mark.parametrize("fp_rate", [0.0, 0.1, 0.9])
def test_all_evidences_underflowing(fp_rate: float) -> None:
    # every log C_u < -745: the naive form w C / sum(w C) would be 0/0
    mix = _extreme_mixture([300.0, 320.0, 310.0])
    x = np.ones(3)
    out, gamma = psda_update(mix, x, 1, fp_rate)
    assert np.all(np.isfinite(gamma))
    np.testing.assert_allclose(gamma.sum(), 1.0, rtol=1e-14)
    assert np.all(np.isfinite(out.weights))
    np.testing.assert_allclose(out.weights.sum(), 1.0, rtol=1e-14)
    assert np.all(np.isfinite(out.means)) and np.all(np.isfinite(out.covs))
    if fp_rate > 0:
        np.testing.assert_array_equal(gamma, [1.0, 0.0])  # a report this unlikely is wrong
    else:
        np.testing.assert_array_equal(gamma, [0.0, 1.0])
        naive = naive_update(mix, x, 1)
        post_w, _, _, _ = _by_hand(mix, x, 1, 0.5)
        np.testing.assert_allclose(out.weights, post_w, rtol=1e-8)
        np.testing.assert_allclose(naive.weights, post_w, rtol=1e-8)


def test_does_not_mutate_the_prior() -> None:
    rng = np.random.default_rng(9)
    mix = random_mixture(rng, 3, 4)
    before = (mix.weights.copy(), mix.means.copy(), mix.covs.copy())
    psda_update(mix, random_context(rng, 2), 0, 0.4)
    naive_update(mix, random_context(rng, 2), 1)
    for a, b in zip(before, (mix.weights, mix.means, mix.covs), strict=True):
        np.testing.assert_array_equal(a, b)


def test_update_accepts_single_gaussian() -> None:
    mix = GaussianMixture.from_gaussian(np.full(6, 0.5), 5.0 * np.eye(6))
    out, gamma = psda_update(mix, np.array([1.0, 0.0]), 2, 0.25)
    ref = laplace_theta(np.full(6, 0.5), 5.0 * np.eye(6), np.array([1.0, 0.0]), 2)
    np.testing.assert_allclose(out.means[1], ref[0], rtol=1e-8, atol=1e-8)
    lam = np.exp(ref[2])
    np.testing.assert_allclose(gamma[0], (0.25 / 3) / (0.25 / 3 + 0.75 * lam), rtol=1e-8)


@pytest.mark.parametrize("fp_rate", [0.0, 0.2, 0.5, 1.0])
def test_keeps_one_gaussian_says_what_each_rule_does(fp_rate: float) -> None:
    """The claim of ``keeps_one_gaussian`` (used by the runner's memory estimate) against
    what a fused report does to a one-Gaussian belief."""
    from oacmab.fusion import PSDA, NaiveFusion, NoFusion

    rng = np.random.default_rng(int(10 * fp_rate))
    d = 3 * 4
    belief = GaussianMixture.from_gaussian(rng.normal(size=d), 2.0 * np.eye(d))
    x = np.array([1.0, 0.0, 2.0])
    for rule in (NoFusion(), NaiveFusion(), PSDA(fp_rate=fp_rate)):
        post, _ = rule.update(belief, x, 2)
        assert rule.keeps_one_gaussian() == (post.prune().n_components == 1), rule
        post, _ = rule.update(belief, x, 2, negative=True)
        assert rule.keeps_one_gaussian(negative=True) == (post.prune().n_components == 1), rule


def test_assuming_fp_rate_sets_the_declared_parameter() -> None:
    """The parameter a rule declares as its assumed FP is the one ``assuming_fp_rate`` sets
    (the config leaves exactly that one to the scenario); rules without one are unchanged."""
    from oacmab.fusion import FUSIONS, PSDA, NaiveFusion, NoFusion

    assert PSDA(fp_rate=0.1).assuming_fp_rate(0.3) == PSDA(fp_rate=0.3)
    assert NaiveFusion().assuming_fp_rate(0.3) == NaiveFusion()
    assert NoFusion().assuming_fp_rate(0.3) == NoFusion()
    for _, cls in FUSIONS.items():
        if cls.assumed_fp_param is not None:
            assert getattr(cls().assuming_fp_rate(0.7), cls.assumed_fp_param) == 0.7
