"""Structured scenarios (issue 21) against hand computations: shared and hierarchical Theta,
drifting contexts, structured reporter errors, and the shared-belief agent.

Every statistical check is a bound that holds for any seed at its stated level (chi-square or
binomial tests at p > 1e-6, variance bounds from the chi-square distribution).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats
from scipy.special import softmax

from oacmab import laplace_update
from oacmab.agent import Agent
from oacmab.batch import BeliefModel, Reports, steps
from oacmab.config import parse_config
from oacmab.errors import ConfigError
from oacmab.fusion import NoFusion
from oacmab.mixture import GaussianMixture
from oacmab.policy import UCB1, ThompsonSampling
from oacmab.sim import AgentSpec, ChannelSpec, Scenario, ScenarioSpec, simulate_batch
from oacmab.sim.channel import ChannelNoise, make_reports
from oacmab.sim.dynamics import is_dynamic, make_timeline
from oacmab.sim.scenario import sample_scenario
from oacmab.sim.specs import ReporterSpec

P_MIN = 1e-6


# ---- shared and hierarchical Theta -----------------------------------------------------------


def test_shared_theta_every_site_is_softmax_of_the_one_theta() -> None:
    spec = ScenarioSpec(n_sites=40, n_context=3, n_labels=4, theta_sharing="shared")
    sites = sample_scenario(np.random.default_rng(3), spec)
    theta0 = sites.theta[0]
    assert np.array_equal(sites.theta, np.broadcast_to(theta0, sites.theta.shape))
    for k in range(sites.n_sites):  # by hand: z_f = sum_c Theta[c, f] x_k[c]
        x = sites.x_common + sites.x_site[k]
        z = [sum(theta0[c, f] * x[c] for c in range(3)) for f in range(4)]
        e = np.exp(np.array(z) - max(z))
        np.testing.assert_allclose(sites.label_probs[k], e / e.sum(), rtol=1e-12)
        assert sites.psi[k] == pytest.approx(e[0] / e.sum(), rel=1e-12)


def test_independent_sites_are_the_papers_draws() -> None:
    spec = ScenarioSpec(n_sites=6, n_context=3, n_labels=4)
    rng = np.random.default_rng(11)
    theta = rng.uniform(0.0, 1.0, size=(6, 3, 4))
    xc = (rng.random(3) < 0.5).astype(float)
    xs = (rng.random((6, 3)) < 0.5).astype(float)
    sites = sample_scenario(np.random.default_rng(11), spec)
    assert np.array_equal(sites.theta, theta)
    assert np.array_equal(sites.x_common, xc) and np.array_equal(sites.x_site, xs)


def test_hierarchical_theta_scatters_around_the_shared_one() -> None:
    """Same seed: the hierarchical draw is the shared draw (Theta_0, contexts) plus
    theta_spread * N(0, 1) per entry; the deviations' mean and variance within their exact
    sampling bounds."""
    spread, k = 0.3, 500
    shared = sample_scenario(
        np.random.default_rng(5),
        ScenarioSpec(n_sites=k, n_context=3, n_labels=4, theta_sharing="shared"),
    )
    hier = sample_scenario(
        np.random.default_rng(5),
        ScenarioSpec(
            n_sites=k, n_context=3, n_labels=4, theta_sharing="hierarchical", theta_spread=spread
        ),
    )
    assert np.array_equal(hier.x_site, shared.x_site)
    dev = (hier.theta - shared.theta).reshape(-1)
    n = dev.size
    z = dev.mean() / (spread / np.sqrt(n))
    assert 2 * stats.norm.sf(abs(z)) > P_MIN
    chi2 = (dev**2).sum() / spread**2  # known mean 0: chi-square with n degrees of freedom
    assert stats.chi2.sf(chi2, n) > P_MIN / 2 and stats.chi2.cdf(chi2, n) > P_MIN / 2


# ---- drifting contexts -----------------------------------------------------------------------


@pytest.mark.parametrize("drift", [0.1, 1.0])
def test_context_drift_statistics(drift: float) -> None:
    """Each element of x_c is redrawn with probability p per step: every step's x_c is
    Bernoulli(q) and an element changes with probability 2 p q (1 - q); x_k never changes."""
    q, horizon, c = 0.3, 4000, 4
    spec = ScenarioSpec(n_sites=2, n_context=c, n_labels=2, context_prob=q, context_drift=drift)
    assert is_dynamic(spec)
    sites = sample_scenario(np.random.default_rng(1), spec)
    tl = make_timeline(spec, sites, horizon, np.random.default_rng(2))
    xc = np.stack([tl.epochs[int(tl.epoch[t])].x_common for t in range(1, horizon + 1)])
    for e in tl.epochs:
        assert np.array_equal(e.x_site, sites.x_site)
        assert np.array_equal(e.theta, sites.theta)
    # the chain is stationary from step 1 (x_c ~ Bernoulli(q)); its lag-1 correlation is 1 - p,
    # so the variance of a mean of n steps is inflated by at most (2 - p) / p
    inflation = (2.0 - drift) / drift
    ones = xc.mean(axis=0)
    sd = np.sqrt(q * (1 - q) * inflation / horizon)
    assert np.all(np.abs(ones - q) < 5.3 * sd)
    changes = (xc[1:] != xc[:-1]).mean(axis=0)
    expected = 2 * drift * q * (1 - q)
    sd_change = np.sqrt(expected * (1 - expected) * inflation / (horizon - 1))
    assert np.all(np.abs(changes - expected) < 5.3 * sd_change)
    for t in (1, horizon // 2, horizon):  # the contexts in force are x_c(t) + x_k
        np.testing.assert_array_equal(tl.contexts(t), xc[t - 1][None, :] + sites.x_site)


def test_reports_under_drift_use_the_context_of_the_step_they_refer_to() -> None:
    """Reports.contexts: the update is Laplace under the given context, not the site's now."""
    ctx = np.array([[1.0, 0.0], [1.0, 1.0]])
    agent = Agent(ctx, 2, 0, policy=UCB1(), fusion=_naive())
    then = np.array([0.0, 2.0])
    reports = Reports(
        runs=np.zeros(1, dtype=np.int64),
        sites=np.array([1]),
        labels=[1],
        negative=np.zeros(1, dtype=bool),
        contexts=then[None],
    )
    state, _ = steps.fuse(agent.model, agent.state, reports)
    prior = agent.beliefs[1]
    direct = laplace_update(prior.means[0], prior.covs[0], then, 1)
    got = state.beliefs.mixture((0, 1))
    np.testing.assert_allclose(got.means[0], direct.mean, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(got.covs[0], direct.cov, rtol=1e-10, atol=1e-12)


def test_simulation_with_drift_regret_uses_each_steps_psi() -> None:
    spec = ScenarioSpec(n_sites=4, n_context=3, n_labels=3, context_drift=0.5)
    seed = np.random.SeedSequence(9, spawn_key=(0, 0))
    (res,) = simulate_batch(
        spec, ChannelSpec(fp_rate=0.2), [AgentSpec.parse("ts/psda")], 25, [seed]
    )
    assert res.timeline is not None and len(res.timeline.epochs) > 1
    psi = res.timeline.psi()[1:]
    arms = res.steps.arm.to_numpy()
    expected = np.cumsum(psi.max(axis=1) - psi[np.arange(25), arms])
    np.testing.assert_allclose(res.steps.regret.to_numpy(), expected, rtol=1e-12)


# ---- structured reporter errors --------------------------------------------------------------


def _report_freqs(reporter: ReporterSpec, probs: np.ndarray, n: int, seed: int) -> np.ndarray:
    """Label counts of n reports on one site with true label distribution ``probs`` (F,)."""
    f = probs.shape[0]
    theta = np.log(probs)[None, None, :]  # one context element of 1: softmax(log p) = p
    sites = Scenario(theta, np.array([1.0]), np.zeros((1, 1)), 0)
    channel = ChannelSpec(reporters=(reporter,), downlink_interval=n)
    noise = ChannelNoise.draw(np.random.default_rng(seed), n, 1, 1)
    reps = make_reports(channel, sites, noise, dict.fromkeys(range(1, n + 1), 0), n)
    return np.bincount([r.label for r in reps], minlength=f)


CONFUSION = (
    (0.0, 0.9, 0.1, 0.0),
    (0.8, 0.0, 0.0, 0.2),
    (0.0, 0.0, 0.0, 1.0),
    (0.25, 0.25, 0.25, 0.25),
)


@pytest.mark.parametrize("fp", [1.0, 0.35])
def test_confusion_matrix_report_frequencies(fp: float) -> None:
    """p(report = f) = (1 - FP) p(f) + FP sum_g p(g) M[g, f] (chi-square goodness of fit)."""
    probs = np.array([0.5, 0.2, 0.2, 0.1])
    m = np.array(CONFUSION)
    n = 40_000
    counts = _report_freqs(ReporterSpec("r", fp, confusion=CONFUSION), probs, n, 4)
    expected = (1 - fp) * probs + fp * probs @ m
    keep = expected > 0
    assert counts[~keep].sum() == 0
    assert stats.chisquare(counts[keep], n * expected[keep]).pvalue > P_MIN


def test_favourite_label_report_frequencies() -> None:
    probs = np.array([0.1, 0.3, 0.6])
    n, fp = 30_000, 0.4
    counts = _report_freqs(ReporterSpec("r", fp, favourite=0), probs, n, 8)
    expected = (1 - fp) * probs + fp * np.array([1.0, 0.0, 0.0])
    assert stats.chisquare(counts, n * expected).pvalue > P_MIN
    # the favourite is the confusion matrix whose every row names it
    rows = tuple(tuple(1.0 if f == 0 else 0.0 for f in range(3)) for _ in range(3))
    assert np.array_equal(
        ReporterSpec("r", fp, favourite=0).error_matrix(3),
        ReporterSpec("r", fp, confusion=rows).error_matrix(3),
    )


def test_uniform_errors_are_unchanged_by_the_new_fields() -> None:
    probs = np.array([0.4, 0.4, 0.2])
    a = _report_freqs(ReporterSpec("r", 0.5), probs, 2000, 3)
    b = _report_freqs(ReporterSpec("r", 0.5, confusion=((1 / 3,) * 3,) * 3), probs, 2000, 3)
    assert a.sum() == b.sum() == 2000
    assert stats.chisquare(a, 2000 * (0.5 * probs + 0.5 / 3)).pvalue > P_MIN


# ---- config ----------------------------------------------------------------------------------


def _config(**changes: object) -> dict[str, object]:
    cfg: dict[str, object] = {
        "root_seed": 1,
        "runs": 1,
        "horizon": 5,
        "agents": ["aif/psda"],
        "scenarios": [{"n_sites": 4, "n_context": 2, "n_labels": 3}],
    }
    cfg.update(changes)
    return cfg


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        (
            {"scenarios": [{"n_sites": 4, "n_context": 2, "n_labels": 3, "theta_sharing": "x"}]},
            "scenarios[0].theta_sharing",
        ),
        (
            {"scenarios": [{"n_sites": 4, "n_context": 2, "n_labels": 3, "context_drift": 2.0}]},
            "scenarios[0].context_drift",
        ),
        ({"belief": {"sharing": "all"}}, "belief.sharing"),
        ({"channel": {"reporters": [{"name": "a", "favourite": 3}]}}, "favourite = 3"),
        (
            {"channel": {"reporters": [{"name": "a", "confusion": [[1.0, 0.0], [0.0, 1.0]]}]}},
            "must be 3 x 3",
        ),
        (
            {"channel": {"reporters": [{"name": "a", "confusion": [[0.5, 0.4, 0.0]] * 3}]}},
            "confusion[0]",
        ),
    ],
)
def test_config_errors_are_one_line(changes: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_config(_config(**changes))
    text = str(info.value)
    assert message in text and "\n" not in text


def test_config_builds_the_structured_components() -> None:
    cfg = parse_config(
        _config(
            belief={"sharing": "shared", "update": "vbis", "vbis_samples": 32},
            channel={"reporters": [{"name": "a", "fp_rate": 0.2, "favourite": 2}]},
            scenarios=[
                {
                    "n_sites": 4,
                    "n_context": 2,
                    "n_labels": 3,
                    "theta_sharing": "hierarchical",
                    "theta_spread": 0.5,
                    "context_drift": 0.2,
                }
            ],
        )
    )
    plan = cfg.plan(0)
    assert plan.agents[0].belief == BeliefModel(update="vbis", sharing="shared", vbis_samples=32)
    assert plan.scenario.theta_sharing == "hierarchical" and plan.scenario.theta_spread == 0.5
    assert plan.channel.reporters[0].favourite == 2


# ---- the shared-belief agent -----------------------------------------------------------------


def _naive():  # type: ignore[no-untyped-def]
    from oacmab.fusion import NaiveFusion

    return NaiveFusion()


def test_shared_belief_is_sequential_laplace_with_the_stacked_contexts() -> None:
    """Readings at sites 0, 2, 1, 2 update one belief over Theta, each with its site's context:
    the sequential Laplace updates of the stacked contexts, in every site's slot."""
    rng = np.random.default_rng(0)
    ctx = rng.integers(0, 3, size=(5, 3)).astype(float) + np.eye(5, 3)
    agent = Agent(ctx, 4, 0, policy=UCB1(), fusion=NoFusion(), belief=BeliefModel(sharing="shared"))
    prior = agent.beliefs[0]
    mean, cov = prior.means[0], prior.covs[0]
    for site, label in ((0, 1), (2, 3), (1, 0), (2, 3)):
        agent.observe(site, label)
        res = laplace_update(mean, cov, ctx[site], label)
        mean, cov = res.mean, res.cov
    for k in range(5):
        belief = agent.beliefs[k]
        assert belief.n_components == 1
        np.testing.assert_allclose(belief.means[0], mean, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(belief.covs[0], cov, rtol=1e-9, atol=1e-12)
    # a per-site agent leaves the unvisited sites 3 and 4 at the prior
    per_site = Agent(ctx, 4, 0, policy=UCB1(), fusion=NoFusion())
    for site, label in ((0, 1), (2, 3), (1, 0), (2, 3)):
        per_site.observe(site, label)
    assert per_site.beliefs[3] == prior and agent.beliefs[3] != prior


def test_shared_belief_matches_quadrature_d2() -> None:
    """C = 1, F = 2 (d = 2): after readings at three sites of contexts 1, 2, 0.5 the shared
    belief's mean is close to the exact posterior's (2-d quadrature), as Laplace is."""
    ctx = np.array([[1.0], [2.0], [0.5]])
    agent = Agent(ctx, 2, 0, policy=UCB1(), fusion=NoFusion(), belief=BeliefModel(sharing="shared"))
    readings = ((0, 0), (1, 1), (2, 0), (1, 0), (0, 1))
    for site, label in readings:
        agent.observe(site, label)
    g = np.linspace(-10.0, 11.0, 701)
    t0, t1 = np.meshgrid(g, g, indexing="ij")
    log_p = -((t0 - 0.5) ** 2 + (t1 - 0.5) ** 2) / (2 * 5.0)
    for site, label in readings:
        z = ctx[site, 0] * np.stack([t0, t1])
        log_p = log_p + z[label] - np.logaddexp(z[0], z[1])
    w = np.exp(log_p - log_p.max())
    w /= w.sum()
    exact = np.array([(w * t0).sum(), (w * t1).sum()])
    sd = np.sqrt([(w * (t0 - exact[0]) ** 2).sum(), (w * (t1 - exact[1]) ** 2).sum()])
    got = agent.beliefs[2].mean()
    assert np.all(np.abs(got - exact) < 0.1 * sd)


def test_thompson_draws_one_theta_for_all_sites_of_a_shared_belief() -> None:
    """Two sites with the same context get the same psi draw (one joint Theta); with
    independent per-site draws they would differ almost surely."""
    ctx = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    shared = Agent(
        ctx,
        3,
        0,
        policy=ThompsonSampling(),
        fusion=NoFusion(),
        belief=BeliefModel(sharing="shared"),
    )
    per_site = Agent(ctx, 3, 0, policy=ThompsonSampling(), fusion=NoFusion())
    for seed in range(5):
        s = shared.decide(np.random.default_rng(seed)).scores
        p = per_site.decide(np.random.default_rng(seed)).scores
        assert s[0] == s[1] and p[0] != p[1]
    # the joint draw by hand: theta ~ N(mu, Sigma), psi_k = softmax(Theta^T x_k)_0
    rng = np.random.default_rng(3)
    got = shared.decide(np.random.default_rng(3)).scores
    belief = shared.beliefs[0]
    rng.random()  # the mixand's uniform (one mixand)
    theta = belief.means[0] + np.linalg.cholesky(belief.covs[0]) @ rng.standard_normal(6)
    expected = softmax(ctx @ theta.reshape(2, 3), axis=1)[:, 0]
    np.testing.assert_allclose(got, expected, rtol=1e-12)
    # Agent.view() is what decide() decides from: the policy called on it draws the same
    view = shared.view()
    assert view.shared and not per_site.view().shared
    again = ThompsonSampling().decide(np.random.default_rng(3), view).scores
    np.testing.assert_array_equal(again, got)


def test_shared_belief_needs_one_prior() -> None:
    ctx = np.ones((2, 1))
    priors = [GaussianMixture.from_gaussian(np.zeros(2), np.eye(2)) for _ in range(2)]
    priors[1] = GaussianMixture.from_gaussian(np.ones(2), np.eye(2))
    with pytest.raises(ValueError, match="same prior for every site"):
        Agent(ctx, 2, 0, policy=UCB1(), prior=priors, belief=BeliefModel(sharing="shared"))


def test_shared_belief_batch_equals_runs_one_at_a_time() -> None:
    spec = ScenarioSpec(n_sites=6, n_context=2, n_labels=3, theta_sharing="shared")
    seeds = [np.random.SeedSequence(4, spawn_key=(0, r)) for r in range(3)]
    agents = [AgentSpec.parse(a, belief=BeliefModel(sharing="shared")) for a in ("aif/psda", "ts")]
    together = simulate_batch(spec, ChannelSpec(fp_rate=0.3), agents, 16, seeds)
    for seed, res in zip(seeds, together, strict=True):
        (alone,) = simulate_batch(spec, ChannelSpec(fp_rate=0.3), agents, 16, [seed])
        cols = ["agent", "t", "arm", "label", "regret"]
        assert alone.steps[cols].equals(res.steps[cols])


# ---- the experiment --------------------------------------------------------------------------


def test_structure_experiment_runs_and_reports(tmp_path: object) -> None:
    """Every family and variant at 2 runs, T = 8, in process: structure.md has the summary
    row of every family and the claims of each with a three-kind verdict."""
    from pathlib import Path

    from oacmab.reproduce import structure
    from oacmab.reproduce.experiments import SweepRunner
    from oacmab.runner.executors import make_executor

    out = Path(str(tmp_path))
    runner = SweepRunner(lambda: make_executor("local", workers=1), progress=False)
    computed, kept = structure.run(out / "structure", 2, 8, 5, runner)
    n_sweeps = sum(len(f.variants) for f in structure.FAMILIES)
    assert (computed, kept) == (2 * n_sweeps, 0)
    assert structure.run(out / "structure", 2, 8, 5, runner) == (0, 2 * n_sweeps)
    data = structure.load(out / "structure")
    text = structure.write(out, data).read_text()
    for fam in structure.FAMILIES:
        assert f"## {fam.name}: " in text
        assert f"\n| {fam.name} | " in text  # its summary row
    assert "aif[shared]/psda" in text and "ts[vbis]/psda" in text and "ts[em]/psda" in text
    assert "expected-count rule" in text and "| vbis-vbis |" in text and "not a cost ratio" in text
    finals = structure.final_regrets(out / "structure")
    assert not finals.duplicated(["scenario", "agent", "run"]).any()


def test_verdict_names_the_three_kinds_and_the_mde() -> None:
    """The structure report's wording of :meth:`Comparison.verdict` (whose tests and MDE are
    checked against Monte Carlo in test_verdicts): the MDE is quoted where not detectable."""
    from oacmab.analysis import holm_family, paired_comparison
    from oacmab.reproduce.structure import verdict

    rng = np.random.default_rng(0)
    b = rng.normal(10.0, 1.0, 30)
    for shift, expected in ((-2.0, "supported"), (2.0, "contradicted"), (0.0, "not detectable")):
        a = b + shift + rng.normal(0.0, 0.5, 30)
        c = holm_family([paired_comparison(a, b, "less")])[0]
        assert verdict(c).startswith(expected)
        assert ("MDE" in verdict(c)) == (expected == "not detectable")
    assert verdict(c) == f"not detectable (MDE {c.mde:.2f})"


def test_a_switch_redraws_shared_sites_as_shared() -> None:
    spec = ScenarioSpec(
        n_sites=5, n_context=2, n_labels=3, theta_sharing="shared", site_switch_steps=(4,)
    )
    sites = sample_scenario(np.random.default_rng(0), spec)
    tl = make_timeline(spec, sites, 6, np.random.default_rng(1))
    after = tl.epochs[int(tl.epoch[4])].theta
    assert not np.array_equal(after, sites.theta)
    assert np.array_equal(after, np.broadcast_to(after[0], after.shape))
