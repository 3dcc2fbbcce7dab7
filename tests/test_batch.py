"""The batch steps (oacmab.batch) against independent computations, and R runs in one batch
against R runs one at a time.

The steps are checked against the theta-space reference (``oacmab.reference``: Laplace by
scipy's trust-region solver, EFE by direct loops) and closed forms (PSDA's association
probabilities, FP = 0 and 1, negative reports, forgetting's precisions, Thompson sampling's
draws); the simulator's batches against single runs, bit for bit, for every policy, fusion
rule and scenario feature.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy.special import softmax
from scipy.stats import ks_2samp

from oacmab import reference
from oacmab.agent import Agent, Forgetting
from oacmab.batch import AgentModel, AgentState, IsotropicPrior, Preference, Reports, steps
from oacmab.fusion import PSDA, LearnedFP, NaiveFusion, NoFusion
from oacmab.mixture import GaussianMixture, MixtureBatch
from oacmab.policy import (
    TIE_TOLERANCE,
    UCB1,
    ActiveInference,
    BatchView,
    EpsilonGreedy,
    Oracle,
    ThompsonSampling,
    argmax_random_tie,
    argmin_within_tolerance,
    preference_vector,
)
from oacmab.reduction import Runnalls
from oacmab.sim import AgentSpec, ChannelSpec, ScenarioSpec, SimResult, simulate, simulate_batch
from oacmab.sim.specs import ReporterSpec

POLICIES = ("aif", "ts", "ucb", "egreedy", "softmax", "random", "oracle")
SCENARIO = ScenarioSpec(n_sites=4, n_context=3, n_labels=3)


def _model(fusion=None, policy=None, n_labels=3, forgetting=None) -> AgentModel:
    return AgentModel(
        n_labels=n_labels,
        policy=policy or ActiveInference(),
        fusion=fusion or NaiveFusion(),
        reducer=Runnalls(),
        prior=IsotropicPrior(),
        preference=Preference(),
        forgetting=forgetting or Forgetting(),
    )


def _state(model: AgentModel, priors, contexts, preferred=0) -> AgentState:
    n_runs = len(priors)
    return AgentState.initial(model, contexts, priors, [preferred] * n_runs)


def _random_mixture(rng: np.random.Generator, m: int, d: int) -> GaussianMixture:
    a = rng.normal(size=(m, d, d)) * 0.3
    covs = a @ np.swapaxes(a, -1, -2) + 0.5 * np.eye(d)
    return GaussianMixture(rng.dirichlet(np.ones(m)), rng.normal(size=(m, d)) * 0.5, covs)


# ----------------------------------------------------------------- steps vs closed forms
def test_observe_is_the_theta_space_laplace_update() -> None:
    rng = np.random.default_rng(0)
    n_ctx, n_labels = 2, 3
    d = n_ctx * n_labels
    priors = [[_random_mixture(rng, 1, d) for _ in range(2)] for _ in range(3)]
    contexts = rng.integers(0, 2, size=(3, 2, n_ctx)).astype(float) + 0.5
    model = _model()
    state = _state(model, priors, contexts)
    sites, labels = np.array([1, 0, 1]), np.array([2, 0, 1])
    state, infos = steps.observe(model, state, sites, labels)
    for r in range(3):
        k = sites[r]
        prior = priors[r][k]
        mean, cov, log_c = reference.laplace_theta(
            prior.means[0], prior.covs[0], contexts[r, k], int(labels[r])
        )
        got = state.beliefs.mixture((r, k))
        np.testing.assert_allclose(got.means[0], mean, atol=1e-8)
        np.testing.assert_allclose(got.covs[0], cov, atol=1e-8)
        assert infos[r].log_evidence == pytest.approx(log_c, abs=1e-8)
        assert state.counts[r, k] == 1.0 and state.label_counts[r, k, labels[r]] == 1.0
        other = 1 - k
        assert state.beliefs.mixture((r, other)) == priors[r][other]  # untouched
    assert np.all(state.n_steps == 1)


def test_psda_gamma_and_weights_by_hand() -> None:
    rng = np.random.default_rng(1)
    n_ctx, n_labels, fp = 2, 3, 0.3
    d = n_ctx * n_labels
    priors = [[_random_mixture(rng, 2, d)] for _ in range(2)]
    contexts = np.array([[[1.0, 0.5]], [[0.2, 1.0]]])
    model = _model(PSDA(fp_rate=fp))
    state = _state(model, priors, contexts)
    labels = [1, 2]
    reports = Reports(np.arange(2), np.zeros(2, dtype=np.int64), labels, np.zeros(2, bool))
    state, infos = steps.fuse(model, state, reports)
    for r in range(2):
        prior = priors[r][0]
        sols = [
            reference.laplace_theta(prior.means[u], prior.covs[u], contexts[r, 0], labels[r])
            for u in range(2)
        ]
        evid = np.exp([s[2] for s in sols])
        lam = float(prior.weights @ evid)
        g0, g1 = fp / n_labels, (1 - fp) * lam
        gamma1 = g1 / (g0 + g1)
        assert infos[r].gamma1 == pytest.approx(gamma1, rel=1e-8)
        assert infos[r].log_evidence == pytest.approx(math.log(g0 + g1), rel=1e-8)
        got = state.beliefs.mixture((r, 0))
        want_w = np.concatenate([(1 - gamma1) * prior.weights, gamma1 * prior.weights * evid / lam])
        np.testing.assert_allclose(got.weights, want_w, rtol=1e-8)
        np.testing.assert_allclose(got.means[2:], [s[0] for s in sols], atol=1e-8)
        np.testing.assert_array_equal(got.means[:2], prior.means)


def test_psda_fp0_is_naive_and_fp1_keeps_the_prior() -> None:
    rng = np.random.default_rng(2)
    d = 6
    priors = [[_random_mixture(rng, 3, d), _random_mixture(rng, 1, d)] for _ in range(2)]
    contexts = np.ones((2, 2, 2))
    reports = Reports(np.array([0, 1, 0]), np.array([0, 1, 1]), [2, 0, 1], np.zeros(3, dtype=bool))
    naive = steps.fuse(_model(NaiveFusion()), _state(_model(), priors, contexts), reports)[0]
    fp0, infos0 = steps.fuse(_model(PSDA(0.0)), _state(_model(), priors, contexts), reports)
    fp1, infos1 = steps.fuse(_model(PSDA(1.0)), _state(_model(), priors, contexts), reports)
    for r in range(2):
        for k in range(2):
            a, b = fp0.beliefs.mixture((r, k)), naive.beliefs.mixture((r, k))
            np.testing.assert_array_equal(a.means, b.means)  # the naive posterior's mixands
            np.testing.assert_array_equal(a.covs, b.covs)
            np.testing.assert_allclose(a.weights, b.weights, rtol=1e-14)  # renormalised
            assert fp1.beliefs.mixture((r, k)) == priors[r][k]
    assert all(i.gamma1 == 1.0 for i in infos0) and all(i.gamma1 == 0.0 for i in infos1)
    np.testing.assert_array_equal(fp1.counts, 0.0)


def test_negative_report_by_its_formula() -> None:
    # "does not show f": each mixand u becomes F-1 mixands g != f, weight ~ w_u C_{u,g}
    rng = np.random.default_rng(3)
    n_ctx, n_labels = 2, 4
    d = n_ctx * n_labels
    prior = _random_mixture(rng, 2, d)
    x = np.array([1.0, 0.7])
    model = _model(NaiveFusion(), n_labels=n_labels)
    state = _state(model, [[prior]], x[None, None])
    reports = Reports(
        np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64), [(1,)], np.ones(1, dtype=bool)
    )
    state, infos = steps.fuse(model, state, reports)
    others = [0, 2, 3]
    rows = [
        (u, g, reference.laplace_theta(prior.means[u], prior.covs[u], x, g))
        for u in range(2)
        for g in others
    ]
    w = np.array([prior.weights[u] * math.exp(s[2]) for u, _, s in rows])
    got = state.beliefs.mixture((0, 0))
    assert got.n_components == 6
    np.testing.assert_allclose(got.weights, w / w.sum(), rtol=1e-7)
    np.testing.assert_allclose(got.means, [s[0] for _, _, s in rows], atol=1e-8)
    assert infos[0].log_evidence == pytest.approx(math.log(w.sum()), rel=1e-8)
    # a negative report naming a label other than f_p counts a trial of that label only
    assert state.counts[0, 0] == 0.0 and state.label_trials[0, 0, 1] == 1.0
    assert state.label_trials[0, 0].sum() == 1.0


def test_forgetting_closed_form() -> None:
    rng = np.random.default_rng(4)
    d, rate = 6, 0.2
    priors = [[_random_mixture(rng, 3, d), _random_mixture(rng, 1, d)]]
    model = _model(forgetting=Forgetting(rate))
    state = steps.forget(model, _state(model, priors, np.ones((1, 2, 2))))
    lam0 = np.eye(d) / 5.0
    for k in range(2):
        got, before = state.beliefs.mixture((0, k)), priors[0][k]
        for u in range(before.n_components):
            lam = np.linalg.inv(before.covs[u])
            want_prec = (1 - rate) * lam + rate * lam0
            want_mean = np.linalg.solve(
                want_prec, (1 - rate) * lam @ before.means[u] + rate * lam0 @ np.full(d, 0.5)
            )
            np.testing.assert_allclose(np.linalg.inv(got.covs[u]), want_prec, rtol=1e-9)
            np.testing.assert_allclose(got.means[u], want_mean, atol=1e-10)
        np.testing.assert_array_equal(got.weights, before.weights)


def test_efe_batch_against_the_direct_loops() -> None:
    rng = np.random.default_rng(5)
    n_ctx, n_labels = 2, 3
    d = n_ctx * n_labels
    beliefs = [[_random_mixture(rng, m, d) for m in (1, 3)] for _ in range(2)]
    contexts = rng.random((2, 2, n_ctx)) + 0.5
    prefs = np.stack([preference_vector(n_labels, 0), preference_vector(n_labels, 2)])
    view = BatchView(
        MixtureBatch.of(beliefs),
        contexts,
        prefs,
        np.array([0, 2]),
        np.zeros((2, 2)),
        np.zeros((2, 2)),
        np.ones(2, dtype=np.int64),
    )
    efe = ActiveInference().efe_batch(view)
    for r in range(2):
        for k in range(2):
            b = beliefs[r][k]
            want = reference.efe_loop(b.weights, b.means, b.covs, contexts[r, k], prefs[r])
            assert efe[r, k] == pytest.approx(want, abs=1e-7)


def test_thompson_draws_follow_each_runs_mixture() -> None:
    # every run's draws of psi against Monte Carlo in theta space (Kolmogorov-Smirnov)
    rng = np.random.default_rng(6)
    n_ctx, n_labels = 2, 3
    d = n_ctx * n_labels
    mixes = [_random_mixture(rng, 2, d), _random_mixture(rng, 1, d)]
    x = np.array([1.0, 2.0])
    view = BatchView(
        MixtureBatch.of([[m] for m in mixes]),
        np.broadcast_to(x, (2, 1, 2)),
        np.stack([preference_vector(n_labels, 1)] * 2),
        np.array([1, 1]),
        np.zeros((2, 1)),
        np.zeros((2, 1)),
        np.ones(2, dtype=np.int64),
    )
    ts = ThompsonSampling()
    rngs = [np.random.default_rng(10), np.random.default_rng(11)]
    draws = np.array([ts.sample_psi_batch(rngs, view)[:, 0] for _ in range(3000)])
    for r, mix in enumerate(mixes):
        thetas = mix.sample(rng, 3000)
        direct = np.array([softmax(th.reshape(n_ctx, n_labels).T @ x)[1] for th in thetas])
        assert ks_2samp(draws[:, r], direct).pvalue > 1e-3


def test_ragged_reports_equal_the_agent_one_by_one() -> None:
    # run 0 gets three reports (two on one site), run 1 none, run 2 one: as Agent.report does
    rng = np.random.default_rng(7)
    contexts = rng.integers(0, 2, size=(3, 3, 2)).astype(float)
    agents = [
        Agent(contexts[r], 3, 0, fusion=PSDA(0.2), reporters={"a": LearnedFP()}) for r in range(3)
    ]
    model = agents[0].model
    state = AgentState.initial(
        model, contexts, [a.beliefs for a in agents], [0, 0, 0], [a.reporters for a in agents]
    )
    items = [(0, 1, 2, False), (2, 0, 1, False), (0, 1, 0, True), (0, 2, 1, False)]
    reports = Reports(
        np.array([i[0] for i in items]),
        np.array([i[1] for i in items]),
        [i[2] if not i[3] else (i[2],) for i in items],
        np.array([i[3] for i in items]),
        ["a"] * len(items),
    )
    state, infos = steps.fuse(model, state, reports)
    for (r, k, f, neg), info in zip(items, infos, strict=True):
        want = agents[r].report(k, f, reporter="a", negative=neg)
        assert info == want
    for r, agent in enumerate(agents):
        assert state.beliefs.row(r) == agent.beliefs
        np.testing.assert_array_equal(state.counts[r], agent.counts)
        np.testing.assert_array_equal(state.label_trials[r], agent.label_trials)
        assert state.reporters[r] == agent.reporters


# --------------------------------------------------------------------------------- ties
def test_scores_perturbed_in_the_last_bits_give_the_same_decision() -> None:
    values = np.array([0.3, 0.7, 0.2, 0.7])
    for eps in (1e-16, -3e-16, 5e-13):
        bumped = values.copy()
        bumped[3] *= 1.0 + eps
        for seed in range(20):
            a = argmax_random_tie(np.random.default_rng(seed), values)
            b = argmax_random_tie(np.random.default_rng(seed), bumped)
            assert a == b and a in (1, 3)
    # active inference's ties go to the lowest index, the oracle's too
    efe = np.array([1.0, 0.5 * (1 + 1e-15), 0.5, 2.0])
    assert argmin_within_tolerance(efe) == argmin_within_tolerance(np.round(efe, 12)) == 1
    psi = np.array([[0.2, 0.6 * (1 - 1e-15), 0.6, 0.1]])
    view = _counts_view(np.zeros((1, 4)), np.zeros((1, 4)), true_psi=psi)
    assert Oracle().decide_batch([np.random.default_rng(0)], view)[0][0] == 1
    assert 1e-12 < TIE_TOLERANCE < 1e-6  # a stated relative tolerance, far below any real gap


def test_count_policies_ignore_last_bit_noise_in_the_tallies() -> None:
    counts = np.array([[4.0, 4.0, 4.0]])
    succ = np.array([[1.0, 3.0, 3.0]])
    bumped = succ.copy()
    bumped[0, 2] = np.nextafter(3.0, 4.0)
    for policy in (UCB1(), EpsilonGreedy(epsilon=0.0)):
        for seed in range(10):
            got = [
                policy.decide_batch([np.random.default_rng(seed)], _counts_view(counts, s))[0][0]
                for s in (succ, bumped)
            ]
            assert got[0] == got[1]


def _counts_view(
    counts: np.ndarray, successes: np.ndarray, true_psi: np.ndarray | None = None
) -> BatchView:
    n_runs, n_sites = counts.shape
    prior = IsotropicPrior().mixture(6)
    return BatchView(
        MixtureBatch.of([[prior] * n_sites] * n_runs),
        np.ones((n_runs, n_sites, 2)),
        np.stack([preference_vector(3, 0)] * n_runs),
        np.zeros(n_runs, np.int64),
        counts,
        successes,
        np.ones(n_runs, np.int64),
        true_psi,
    )


# ---------------------------------------------------------- batches equal single runs
def _seeds(root: int, n: int) -> list[np.random.SeedSequence]:
    return [np.random.SeedSequence(root, spawn_key=(0, r)) for r in range(n)]


def _assert_same(ref: SimResult, got: SimResult) -> None:
    pd.testing.assert_frame_equal(
        got.steps.drop(columns="decision_seconds"), ref.steps.drop(columns="decision_seconds")
    )
    pd.testing.assert_frame_equal(got.reports, ref.reports)
    np.testing.assert_array_equal(got.psi, ref.psi)
    assert got.beliefs == ref.beliefs


def _compare(scenario, channel, agents, horizon, seeds, record=()) -> None:
    together = simulate_batch(scenario, channel, agents, horizon, seeds, record_beliefs=record)
    assert len(together) == len(seeds)
    for seed, res in zip(seeds, together, strict=True):
        _assert_same(simulate(scenario, channel, agents, horizon, seed, record), res)


@pytest.mark.parametrize("fusion", ["none", "naive", "psda"])
def test_every_policy_in_a_batch_equals_single_runs(fusion: str) -> None:
    # FP 0.3: PSDA's beliefs become mixtures, reduced by Runnalls above 10 mixands
    agents = [AgentSpec.parse(f"{p}/{fusion}") for p in POLICIES]
    _compare(SCENARIO, ChannelSpec(fp_rate=0.3), agents, 30, _seeds(12, 3))


def test_channel_variants_and_assumed_fp_in_a_batch() -> None:
    agents = [
        AgentSpec.parse("aif/psda", assumed_fp_rate=1.0),
        AgentSpec.parse("ts/psda", assumed_fp_rate=0.5),
        AgentSpec(ActiveInference(selection="sample", renormalize=True)),
    ]
    channel = ChannelSpec(fp_rate=0.2, report_on="all", reports_per_visit=2, downlink_interval=3)
    _compare(SCENARIO, channel, agents, 20, _seeds(14, 3))


def test_dynamic_features_in_a_batch() -> None:
    scenario = ScenarioSpec(
        n_sites=4, n_context=3, n_labels=3, preference_every=7, site_hazard=0.1, site_drift=0.05
    )
    agents = [
        AgentSpec.parse("aif/psda", forgetting=Forgetting(0.1)),
        AgentSpec.parse("ts/naive", forgetting=Forgetting(0.05)),
        AgentSpec.parse("ucb/psda"),
    ]
    _compare(scenario, ChannelSpec(fp_rate=0.2), agents, 24, _seeds(17, 3), record=(0, 5, 24))


def test_negative_reports_and_reporters_in_a_batch() -> None:
    reporters = (
        ReporterSpec(name="a", fp_rate=0.1, share=2.0),
        ReporterSpec(name="b", fp_rate=0.5),
    )
    channel = ChannelSpec(negative_prob=0.4, reporters=reporters)
    agents = [
        AgentSpec.parse("aif/psda", reporter=LearnedFP()),
        AgentSpec.parse("ts/psda", reporter=LearnedFP(quantile=0.8)),
        AgentSpec.parse("egreedy/naive"),
    ]
    _compare(SCENARIO, channel, agents, 24, _seeds(20, 3))
    res = simulate_batch(SCENARIO, channel, agents, 24, _seeds(20, 1))[0].reports
    assert res["negative"].any() and not res["negative"].all()
    assert res["learned_fp"].notna().any()


def test_result_independent_of_batch_composition() -> None:
    agents = [AgentSpec.parse("aif/psda"), AgentSpec.parse("ts/psda")]
    seeds = _seeds(16, 4)
    together = simulate_batch(SCENARIO, ChannelSpec(fp_rate=0.4), agents, 20, seeds)
    part = simulate_batch(SCENARIO, ChannelSpec(fp_rate=0.4), agents, 20, seeds[1:3])
    _assert_same(together[2], part[1])


def test_no_fusion_reports_leave_beliefs_alone() -> None:
    model = _model(NoFusion())
    prior = IsotropicPrior().mixture(6)
    state = _state(model, [[prior]], np.ones((1, 1, 2)))
    reports = Reports(np.zeros(1, np.int64), np.zeros(1, np.int64), [1], np.zeros(1, bool))
    state, infos = steps.fuse(model, state, reports)
    assert infos[0].gamma1 is None and infos[0].weight == 0.0
    assert state.beliefs.mixture((0, 0)) == prior
