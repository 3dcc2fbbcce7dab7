"""Negative reports ("the site does not show f") against independent computations.

Measured errors (seeds below; these are what the tolerances are set from):

* each of the M (F-1) Laplace posteriors against the theta-space solve of
  :func:`oacmab.reference.laplace_theta`: means to 1.2e-14, covariances to 1.5e-15, the log
  negative evidence to 2.2e-15, the weights to 4.5e-16 (solver precision);
* the whole posterior mixture of 2 mixands with covariances 0.01 I (d = 12) against the exact
  posterior of ``1 - softmax_f`` by quasi-Monte Carlo (2^16 Sobol points per mixand; two QMC
  seeds agree to 2e-6 in mean and 4e-6 in covariance): mean error <= 5.1e-5, covariance error
  <= 2.3e-5, log evidence error <= 2.6e-5 (the Laplace error; it grows with the prior width:
  1.1e-3 at 0.05 I, 1.1e-2 at 0.2 I);
* for one Gaussian, positive + negative Laplace evidences of a label sum to 1 - 2.8e-4 ..
  1 - 1.2e-2 (covariances 0.05..2): exactly the sum of the F positive Laplace evidences, whose
  deviation from 1 is the Laplace evidence error.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy
from scipy.special import logsumexp

from helpers import random_context, random_mixture
from oacmab import Agent, GaussianMixture, negative_update
from oacmab.fusion import (
    PSDA,
    NaiveFusion,
    NoFusion,
    naive_posterior,
    negative_posterior,
    psda_negative_posterior,
    psda_negative_update,
)
from oacmab.reference import exact_posterior_moments_qmc, laplace_theta


def _problem(seed: int, scale: float | tuple[float, float] = (0.05, 2.0), n_components=None):
    rng = np.random.default_rng(seed)
    n_context, n_labels = int(rng.integers(1, 4)), int(rng.integers(2, 6))
    mix = random_mixture(
        rng, n_components or int(rng.integers(1, 4)), n_context * n_labels, scale=scale
    )
    x = random_context(rng, n_context, "binary" if seed % 2 else "real")
    if not np.any(x):
        x[0] = 1.0
    return mix, x, int(rng.integers(n_labels)), n_labels


@pytest.mark.parametrize("seed", range(6))
def test_each_laplace_posterior_matches_the_theta_space_solve(seed: int) -> None:
    mix, x, f, n_labels = _problem(seed)
    post, log_lambda = negative_posterior(mix, x, f)
    others = [g for g in range(n_labels) if g != f]
    assert post.n_components == mix.n_components * (n_labels - 1)
    log_w, i = [], 0
    for u in range(mix.n_components):  # mixand-major, labels g != f in increasing order
        for g in others:
            mean, cov, log_c = laplace_theta(mix.means[u], mix.covs[u], x, g)
            np.testing.assert_allclose(post.means[i], mean, rtol=0, atol=1e-11)
            np.testing.assert_allclose(post.covs[i], cov, rtol=0, atol=1e-11)
            log_w.append(np.log(mix.weights[u]) + log_c)
            i += 1
    ref = logsumexp(log_w)
    assert log_lambda == pytest.approx(ref, abs=1e-11)
    np.testing.assert_allclose(post.weights, np.exp(np.array(log_w) - ref), rtol=0, atol=1e-12)


def _qmc_negative(mix: GaussianMixture, x: np.ndarray, f: int, qmc_seed: int, m: int = 16):
    """Exact moments and evidence of ``sum_u w_u N_u(theta) (1 - softmax_f(Theta' x))`` by
    scrambled-Sobol importance sampling from each mixand."""
    d, n_context = mix.dim, x.shape[0]
    n_labels = d // n_context
    mass, first, second = 0.0, np.zeros(d), np.zeros((d, d))
    for u in range(mix.n_components):
        sobol = scipy.stats.qmc.Sobol(d, scramble=True, seed=np.random.default_rng(qmc_seed + u))
        z = scipy.stats.norm.ppf(np.clip(sobol.random_base2(m), 1e-16, 1 - 1e-16))
        theta = mix.means[u] + z @ np.linalg.cholesky(mix.covs[u]).T
        logits = np.einsum("ncf,c->nf", theta.reshape(-1, n_context, n_labels), x)
        lik = 1.0 - scipy.special.softmax(logits, axis=1)[:, f]
        w = mix.weights[u] / lik.shape[0]
        mass += w * lik.sum()
        first += w * (lik @ theta)
        second += w * (theta.T * lik) @ theta
    mean = first / mass
    return mean, second / mass - np.outer(mean, mean), mass


@pytest.mark.parametrize("seed", range(4))
def test_mixture_matches_the_exact_posterior_on_a_tight_prior(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    mix = random_mixture(rng, 2, 12, scale=0.01)  # C = 3, F = 4
    x = rng.integers(0, 2, 3).astype(float)
    x[0] = 1.0
    f = int(rng.integers(4))
    post, log_lambda = negative_posterior(mix, x, f)
    mean, cov, mass = _qmc_negative(mix, x, f, qmc_seed=seed)
    # measured: <= 5.1e-5 (mean), 2.3e-5 (cov), 2.6e-5 (log evidence); QMC noise ~4e-6
    np.testing.assert_allclose(post.mean(), mean, rtol=0, atol=2e-4)
    np.testing.assert_allclose(post.cov(), cov, rtol=0, atol=1e-4)
    assert log_lambda == pytest.approx(math.log(mass), abs=1e-4)


@pytest.mark.parametrize("seed", range(4))
def test_positive_and_negative_evidences_sum_to_one_within_the_laplace_error(seed: int) -> None:
    mix, x, _, n_labels = _problem(200 + seed, n_components=1)
    log_c = [naive_posterior(mix, x, g)[1] for g in range(n_labels)]
    # the Laplace evidence error, measured against the QMC evidence of every label
    exact = [
        exact_posterior_moments_qmc(mix.means[0], mix.covs[0], x, g, 2**14, seed=seed)[2]
        for g in range(n_labels)
    ]
    laplace_error = sum(abs(math.exp(a) - math.exp(b)) for a, b in zip(log_c, exact, strict=True))
    assert sum(math.exp(e) for e in exact) == pytest.approx(1.0, abs=1e-6)  # QMC is exact
    for f in range(n_labels):
        total = math.exp(log_c[f]) + math.exp(negative_posterior(mix, x, f)[1])
        assert total == pytest.approx(sum(math.exp(c) for c in log_c), rel=1e-12)
        assert abs(total - 1.0) <= laplace_error + 1e-5


@pytest.mark.parametrize("seed", range(4))
def test_psda_fp_one_returns_the_prior_and_fp_zero_the_plain_update(seed: int) -> None:
    mix, x, f, _ = _problem(300 + seed)
    prior, gamma = psda_negative_update(mix, x, f, 1.0)
    np.testing.assert_array_equal(gamma, [1.0, 0.0])
    assert prior.n_components == mix.n_components
    np.testing.assert_array_equal(prior.means, mix.means)
    np.testing.assert_array_equal(prior.covs, mix.covs)
    np.testing.assert_allclose(prior.weights, mix.weights, rtol=0, atol=1e-15)

    plain = negative_update(mix, x, f)
    post, gamma = psda_negative_update(mix, x, f, 0.0)
    np.testing.assert_array_equal(gamma, [0.0, 1.0])
    np.testing.assert_array_equal(post.means, plain.means)
    np.testing.assert_array_equal(post.covs, plain.covs)
    np.testing.assert_allclose(post.weights, plain.weights, rtol=0, atol=1e-15)


@pytest.mark.parametrize("seed", range(4))
def test_psda_association_probabilities_by_hand(seed: int) -> None:
    """gamma_1 = (1-FP) L / (F-1) / (FP / F + (1-FP) L / (F-1)), L the negative evidence;
    the mixture is the prior (gamma_0) stacked with the negative posterior (gamma_1)."""
    mix, x, f, n_labels = _problem(400 + seed)
    fp = float(np.random.default_rng(seed).uniform(0.05, 0.95))
    plain, log_lambda = negative_posterior(mix, x, f)
    post, gamma, log_evidence = psda_negative_posterior(mix, x, f, fp)
    wrong, right = fp / n_labels, (1 - fp) * math.exp(log_lambda) / (n_labels - 1)
    assert gamma[1] == pytest.approx(right / (wrong + right), rel=1e-12)
    assert log_evidence == pytest.approx(math.log(wrong + right), rel=1e-12)
    m = mix.n_components
    np.testing.assert_allclose(post.weights[:m], gamma[0] * mix.weights, rtol=1e-12)
    np.testing.assert_allclose(post.weights[m:], gamma[1] * plain.weights, rtol=1e-12)
    np.testing.assert_array_equal(post.means[m:], plain.means)


def test_a_set_of_labels_uses_the_complement_and_the_set_model() -> None:
    """'shows none of {f1, f2}': one posterior per remaining label; a correct report names a
    set uniformly among the C(F-1, s) sets avoiding the shown label, a wrong one among C(F, s)."""
    n_labels = 4
    mix, x = random_mixture(np.random.default_rng(7), 2, 2 * n_labels), np.array([1.0, 0.5])
    named = [0, n_labels - 1]
    post, log_lambda = negative_posterior(mix, x, named)
    rest = [g for g in range(n_labels) if g not in named]
    log_w = [
        np.log(mix.weights[u]) + laplace_theta(mix.means[u], mix.covs[u], x, g)[2]
        for u in range(2)
        for g in rest
    ]
    assert post.n_components == 2 * len(rest)
    assert log_lambda == pytest.approx(logsumexp(log_w), abs=1e-11)
    fp = 0.3
    _, gamma, _ = psda_negative_posterior(mix, x, named, fp)
    wrong = fp / math.comb(n_labels, 2)
    right = (1 - fp) * math.exp(log_lambda) / math.comb(n_labels - 1, 2)
    assert gamma[1] == pytest.approx(right / (wrong + right), rel=1e-12)
    # the order of the named labels does not matter
    again, _ = negative_posterior(mix, x, named[::-1])
    np.testing.assert_array_equal(again.means, post.means)


def test_fusion_components_take_a_negative_flag() -> None:
    mix, x, f, _ = _problem(11)
    post, info = PSDA(fp_rate=0.3).update(mix, x, f, negative=True)
    ref, gamma, log_evidence = psda_negative_posterior(mix, x, f, 0.3)
    assert post == ref and info.gamma1 == gamma[1] == info.weight
    assert info.log_evidence == log_evidence
    post, info = NaiveFusion().update(mix, x, f, negative=True)
    ref, log_lambda = negative_posterior(mix, x, f)
    assert post == ref and info.log_evidence == log_lambda and info.weight == 1.0
    post, info = NoFusion().update(mix, x, f, negative=True)
    assert post is mix and info.weight == 0.0
    # positive reports are unchanged by the new flag's default
    assert PSDA(fp_rate=0.3).update(mix, x, f)[0] == PSDA(fp_rate=0.3).update(mix, x, f, False)[0]


@pytest.mark.parametrize(
    ("label", "message"),
    [
        ([0, 1, 2, 3], "label = \\[0, 1, 2, 3\\] names every label 0..3"),
        ((3, 1, 0, 2), "names every label"),
        (4, "label must be in 0..3"),
        (-1, "label must be in 0..3"),
        ([1, 1], "label must name distinct labels"),
        ([], "label must name at least one label"),
    ],
)
def test_bad_negative_labels_are_named(label, message) -> None:
    mix = GaussianMixture.from_gaussian(np.full(8, 0.5), np.eye(8))
    x = np.array([1.0, 0.0])
    with pytest.raises(ValueError, match=message):
        negative_update(mix, x, label)
    with pytest.raises(ValueError, match=message):
        psda_negative_update(mix, x, label, 0.2)
    agent = Agent(np.array([[1.0, 0.0]]), 4, 0, fusion=PSDA(fp_rate=0.2))
    with pytest.raises(ValueError, match=message):
        agent.report(0, label, negative=True)


def test_bad_fp_rate_is_named() -> None:
    mix = GaussianMixture.from_gaussian(np.full(8, 0.5), np.eye(8))
    with pytest.raises(ValueError, match="fp_rate must be in \\[0, 1\\]"):
        psda_negative_update(mix, np.array([1.0, 0.0]), 1, 1.5)


def test_agent_negative_report_counts_as_a_failure_only_for_the_preferred_label() -> None:
    ctx = np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0]])
    agent = Agent(ctx, 4, preferred_label=2, fusion=PSDA(fp_rate=0.2))
    info = agent.report(0, 2, negative=True)
    assert agent.counts[0] == pytest.approx(info.gamma1) and agent.successes[0] == 0.0
    ref, _, _ = psda_negative_posterior(
        GaussianMixture.from_gaussian(np.full(12, 0.5), 5 * np.eye(12)), ctx[0], 2, 0.2
    )
    np.testing.assert_allclose(agent.beliefs[0].mean(), ref.mean(), rtol=0, atol=1e-12)
    agent.report(1, 0, negative=True)
    assert agent.counts[1] == 0.0 and agent.successes[1] == 0.0
    assert agent.beliefs[1].n_components > 1  # the belief still moved
