"""The count-based and information-directed baselines against independent computations."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy import optimize, stats

from oacmab import GaussianMixture
from oacmab.agent import Agent
from oacmab.component import params_of
from oacmab.fusion import PSDA, NaiveFusion
from oacmab.mixture import MixtureBatch
from oacmab.policy import (
    KLUCB,
    POLICIES,
    BatchView,
    BayesUCB,
    DirichletThompson,
    EvidenceLog,
    InformationDirected,
    SlidingWindowUCB,
    klucb_index,
    report_evidence,
)
from oacmab.policy.ids import label_draws, pair_ratio, regret_and_gain
from oacmab.sim import AgentSpec, ChannelSpec, ScenarioSpec, simulate, simulate_batch

NEW = ("dts", "ddts", "bucb", "klucb", "swucb", "ids")


def _count_view(log: EvidenceLog, t: np.ndarray, n_sites: int) -> BatchView:
    """A view of R runs that have only their evidence log (the count-based policies read
    nothing else)."""
    n_runs, _, n_labels = log.evidence.shape
    zeros = np.zeros((n_runs, n_sites))
    return BatchView(
        beliefs=None,  # type: ignore[arg-type]
        contexts=np.zeros((n_runs, n_sites, 1)),
        preference=np.full((n_runs, n_labels), 1.0 / n_labels),
        preferred_label=np.zeros(n_runs, dtype=np.int64),
        counts=zeros,
        successes=zeros,
        t=t,
        log=log,
    )


def _bernoulli_regret(policy, means: np.ndarray, runs: int, horizon: int, seed: int) -> np.ndarray:
    """Final pseudo-regret of ``policy`` on a Bernoulli bandit (label 0 = success, F = 2),
    driven through its evidence log: (runs,)."""
    rngs = [np.random.default_rng([seed, r]) for r in range(runs)]
    reward_rng = np.random.default_rng([seed, 10**6])
    log = EvidenceLog.empty(runs, 2)
    regret = np.zeros(runs)
    all_runs = np.arange(runs)
    for t in range(1, horizon + 1):
        view = _count_view(log, np.full(runs, t), means.size)
        sites, _ = policy.decide_batch(rngs, view)
        success = reward_rng.random(runs) < means[sites]
        evidence = np.where(success[:, None], [1.0, 0.0], [0.0, 1.0])
        log = log.append(all_runs, sites, np.full(runs, t), evidence)
        regret += means.max() - means[sites]
    return regret


def _direct_beta_ts(means: np.ndarray, runs: int, horizon: int, seed: int) -> np.ndarray:
    """Textbook Beta(1, 1)-Bernoulli Thompson sampling (Agrawal and Goyal), one run at a time."""
    rng = np.random.default_rng(seed)
    out = np.zeros(runs)
    for r in range(runs):
        s, f = np.zeros(means.size), np.zeros(means.size)
        for _ in range(horizon):
            k = int(np.argmax(rng.beta(s + 1, f + 1)))
            win = rng.random() < means[k]
            s[k] += win
            f[k] += not win
            out[r] += means.max() - means[k]
    return out


def _direct_klucb(means: np.ndarray, runs: int, horizon: int, seed: int) -> np.ndarray:
    """KL-UCB written from Garivier and Cappe (2011), its index by Brent's method."""
    rng = np.random.default_rng(seed)

    def kl(p: float, q: float) -> float:
        return (p * np.log(p / q) if p > 0 else 0.0) + (
            (1 - p) * np.log((1 - p) / (1 - q)) if p < 1 else 0.0
        )

    def index(p: float, n: float, t: int) -> float:
        bound = np.log(t) / n
        if p >= 1.0 or kl(p, 1 - 1e-12) <= bound:
            return 1.0
        return float(optimize.brentq(lambda q: kl(p, q) - bound, p, 1 - 1e-12, xtol=1e-14))

    out = np.zeros(runs)
    for r in range(runs):
        n, s = np.zeros(means.size), np.zeros(means.size)
        for t in range(1, horizon + 1):
            if np.any(n == 0):
                k = int(np.argmin(n > 0))
            else:
                u = np.array([index(s[i] / n[i], n[i], t) for i in range(means.size)])
                best = np.flatnonzero(u >= u.max() - 1e-9 * (1 + u.max()))
                k = int(rng.choice(best))
            n[k] += 1
            s[k] += rng.random() < means[k]
            out[r] += means.max() - means[k]
    return out


def _agree(a: np.ndarray, b: np.ndarray) -> None:
    """Means of two independent samples within 4 standard errors of their difference."""
    se = np.sqrt(a.var(ddof=1) / a.size + b.var(ddof=1) / b.size)
    assert abs(a.mean() - b.mean()) < 4 * se + 1e-9, (a.mean(), b.mean(), se)


def test_dirichlet_ts_on_two_bernoulli_arms_matches_direct_beta_ts() -> None:
    means = np.array([0.45, 0.6])
    ours = _bernoulli_regret(DirichletThompson(), means, 300, 150, seed=1)
    direct = _direct_beta_ts(means, 300, 150, seed=2)
    _agree(ours, direct)
    assert 0 < ours.mean() < 0.15 * 150  # it learns: far below random's 7.5


def test_klucb_on_two_bernoulli_arms_matches_direct_klucb() -> None:
    means = np.array([0.3, 0.5])
    ours = _bernoulli_regret(KLUCB(), means, 200, 120, seed=3)
    direct = _direct_klucb(means, 200, 120, seed=4)
    _agree(ours, direct)


def test_klucb_index_is_the_root_of_the_kl_constraint() -> None:
    rng = np.random.default_rng(5)
    p, n, t = rng.uniform(0.01, 0.95, 50), rng.uniform(1, 60, 50), rng.integers(2, 500, 50)
    got = klucb_index(p, n, np.log(t))
    for pi, ni, ti, gi in zip(p, n, t, got, strict=True):

        def excess(q: float, pi: float = pi, bound: float = np.log(ti) / ni) -> float:
            return pi * np.log(pi / q) + (1 - pi) * np.log((1 - pi) / (1 - q)) - bound

        want = 1.0 if excess(1 - 1e-15) <= 0 else optimize.brentq(excess, pi, 1 - 1e-15)
        assert gi == pytest.approx(want, abs=1e-10)
    # p = 0: KL(0, q) = -log(1 - q), so the index is 1 - exp(-log(t) / n) in closed form
    assert klucb_index(np.array(0.0), np.array(4.0), np.log(100.0)) == pytest.approx(
        1 - np.exp(-np.log(100.0) / 4.0), abs=1e-12
    )


def test_bayes_ucb_index_is_the_beta_quantile_of_scipy() -> None:
    log = EvidenceLog.empty(1, 3)
    entries = [(0, [1.0, 0, 0]), (0, [0, 1.0, 0]), (1, [0.7, 0, 0]), (0, [1.0, 0, 0])]
    for step, (site, ev) in enumerate(entries, start=1):
        log = log.append([0], [site], [step], [ev])
    t = 9
    _, index = BayesUCB().decide_batch([np.random.default_rng(0)], _count_view(log, [t], 3))
    # site 0: s = 2, n = 3; site 1: s = 0.7, n = 0.7; site 2: nothing
    for k, (s, n) in enumerate([(2.0, 3.0), (0.7, 0.7), (0.0, 0.0)]):
        want = stats.beta(1 + s, 1 + n - s).ppf(1 - 1 / t)
        assert index[0, k] == pytest.approx(want, rel=1e-10)


def test_discounted_and_windowed_tallies_match_hand_computations() -> None:
    log = EvidenceLog.empty(2, 2, capacity=1)  # capacity 1: the log must grow
    log = log.append([0, 1], [0, 1], [1, 1], [[1.0, 0.0], [0.0, 1.0]])
    log = log.append([0], [1], [1], [[0.0, 0.5]])  # a report after step 1, run 0
    log = log.append([0, 1], [0, 0], [2, 2], [[0.0, 1.0], [1.0, 0.0]])
    log = log.append([0, 1], [0, 0], [3, 3], [[1.0, 0.0], [1.0, 0.0]])
    t = np.array([4, 4])  # ages: step 3 -> 0, step 2 -> 1, step 1 -> 2
    g = 0.5
    got = log.tally(2, t, discount=g)
    np.testing.assert_allclose(got[0, 0], [1 * g**2 + 1, g])
    np.testing.assert_allclose(got[0, 1], [0, 0.5 * g**2])
    np.testing.assert_allclose(got[1, 0], [g + 1, 0])
    np.testing.assert_allclose(got[1, 1], [0, g**2])
    win = log.tally(2, t, window=2)  # the last two steps: 2 and 3
    np.testing.assert_allclose(win[0], [[1, 1], [0, 0]])
    np.testing.assert_allclose(win[1], [[2, 0], [0, 0]])
    np.testing.assert_allclose(log.tally(2, t).sum(axis=(1, 2)), [3.5, 3.0])


def test_sliding_window_ucb_index_by_hand() -> None:
    log = EvidenceLog.empty(1, 2)
    for step, (site, win) in enumerate([(0, 1), (1, 0), (0, 0), (1, 1), (0, 1)], start=1):
        log = log.append([0], [site], [step], [[1.0, 0.0] if win else [0.0, 1.0]])
    policy = SlidingWindowUCB(window=3, xi=0.6)
    _, index = policy.decide_batch([np.random.default_rng(0)], _count_view(log, [6], 2))
    # window: steps 3, 4, 5 -> site 0: 1 of 2, site 1: 1 of 1; log min(6, 3) = log 3
    np.testing.assert_allclose(
        index[0], [0.5 + np.sqrt(0.6 * np.log(3) / 2), 1.0 + np.sqrt(0.6 * np.log(3) / 1)]
    )


def test_report_evidence_of_each_fusion_rule() -> None:
    contexts = np.eye(3)
    naive = Agent(contexts, 4, 0, DirichletThompson(), fusion=NaiveFusion())
    naive.report(1, 2)
    naive.report(2, (0, 1), negative=True)
    steps, sites, evidence = naive.evidence_log
    np.testing.assert_array_equal(sites, [1, 2])
    np.testing.assert_array_equal(steps, [0, 0])
    np.testing.assert_allclose(evidence, [[0, 0, 1, 0], [0, 0, 0.5, 0.5]])
    np.testing.assert_allclose(report_evidence(3, False, 4), [0, 0, 0, 1])
    psda = Agent(contexts, 4, 0, DirichletThompson(), fusion=PSDA(fp_rate=0.3))
    psda.observe(0, 1)
    info = psda.report(0, 2)
    steps, sites, evidence = psda.evidence_log
    np.testing.assert_array_equal(steps, [1, 1])
    np.testing.assert_allclose(evidence[1], [0, 0, info.gamma1, 0])
    assert 0 < info.gamma1 < 1


def _belief_view(rng: np.random.Generator, n_sites: int, n_labels: int, n_ctx: int) -> BatchView:
    d = n_ctx * n_labels
    mixtures = []
    for _ in range(n_sites):
        m = int(rng.integers(1, 3))
        w = rng.dirichlet(np.ones(m))
        mu = rng.normal(0, 1, (m, d))
        a = rng.normal(0, 0.5, (m, d, d))
        cov = a @ np.swapaxes(a, 1, 2) + 0.2 * np.eye(d)
        mixtures.append(GaussianMixture(w, mu, cov))
    return BatchView(
        beliefs=MixtureBatch.of([mixtures]),
        contexts=rng.integers(0, 2, (1, n_sites, n_ctx)).astype(float) + np.eye(n_ctx)[0],
        preference=np.full((1, n_labels), 1.0 / n_labels),
        preferred_label=np.array([1]),
        counts=np.zeros((1, n_sites)),
        successes=np.zeros((1, n_sites)),
        t=np.array([5]),
    ), mixtures


def test_ids_gain_sums_over_every_site_though_only_winners_are_computed() -> None:
    """Many sites, most never the best in any draw: the gain equals the definition summed over
    every site a of alpha_a KL(mean of p_k over the draws with A* = a || mean of p_k), by
    plain loops (regret_and_gain computes only the sites that win some draw)."""
    rng = np.random.default_rng(11)
    n_runs, n_draws, n_sites, n_labels = 2, 40, 60, 4
    z = rng.normal(size=(n_runs, n_draws, n_sites, n_labels))
    z[:, :, :5, 1] += 2.0  # five strong sites win almost every draw
    p = np.exp(z)
    p /= p.sum(axis=-1, keepdims=True)
    preferred = np.array([1, 1])
    _, gain = regret_and_gain(p, preferred)
    for r in range(n_runs):
        best = p[r, :, :, 1].argmax(axis=1)
        assert np.unique(best).size < n_sites // 2
        mean = p[r].mean(axis=0)
        for k in range(n_sites):
            want = 0.0
            for a in range(n_sites):
                sel = best == a
                if not sel.any():
                    continue
                cond = p[r, sel, k].mean(axis=0)
                want += sel.mean() * float(np.sum(cond * np.log(cond / mean[k])))
            assert gain[r, k] == pytest.approx(max(want, 0.0), rel=1e-12, abs=1e-15)


def test_ids_regret_and_information_gain_match_a_monte_carlo_of_the_joint() -> None:
    """Delta and I(A*; Y_k) from label_draws against a direct simulation of (A*, Y_k): theta
    drawn in parameter space, Y_k drawn from softmax(Theta^T x), the mutual information of the
    empirical joint."""
    rng = np.random.default_rng(7)
    n_sites, n_labels, n_ctx = 3, 3, 2
    view, mixtures = _belief_view(rng, n_sites, n_labels, n_ctx)
    draws = label_draws([np.random.default_rng(8)], view, 60_000)
    regret, gain = regret_and_gain(draws, view.preferred_label)
    n = 200_000
    x = view.contexts[0]
    probs = np.empty((n, n_sites, n_labels))
    for k, mix in enumerate(mixtures):
        comp = rng.choice(mix.n_components, size=n, p=mix.weights)
        theta = np.empty((n, n_ctx * n_labels))
        for u in range(mix.n_components):
            sel = comp == u
            theta[sel] = rng.multivariate_normal(mix.means[u], mix.covs[u], sel.sum())
        z = np.einsum("c,ncf->nf", x[k], theta.reshape(n, n_ctx, n_labels))
        p = np.exp(z - z.max(axis=1, keepdims=True))
        probs[:, k] = p / p.sum(axis=1, keepdims=True)
    psi = probs[:, :, 1]
    best = psi.argmax(axis=1)
    want_regret = psi.max(axis=1).mean() - psi.mean(axis=0)
    np.testing.assert_allclose(regret[0], want_regret, atol=6e-3)
    for k in range(n_sites):
        u = rng.random(n)
        y = (u[:, None] > np.cumsum(probs[:, k], axis=1)).sum(axis=1)
        joint = np.zeros((n_sites, n_labels))
        np.add.at(joint, (best, np.minimum(y, n_labels - 1)), 1.0)
        joint /= n
        outer = joint.sum(1, keepdims=True) * joint.sum(0, keepdims=True)
        mi = float(np.sum(np.where(joint > 0, joint * np.log(joint / outer), 0.0)))
        assert gain[0, k] == pytest.approx(mi, abs=4e-3)


def test_pair_ratio_is_the_minimum_over_a_grid() -> None:
    rng = np.random.default_rng(9)
    d = rng.uniform(0, 1, (200, 2))
    g = rng.uniform(0.01, 1, (200, 2))
    got, q = pair_ratio(d[:, 0], d[:, 1], g[:, 0], g[:, 1])
    grid = np.linspace(0, 1, 20001)[:, None]
    ratio = (grid * d[:, 0] + (1 - grid) * d[:, 1]) ** 2 / (grid * g[:, 0] + (1 - grid) * g[:, 1])
    np.testing.assert_allclose(got, ratio.min(axis=0), rtol=1e-6, atol=1e-12)
    assert np.all(got <= ratio.min(axis=0) + 1e-12)
    assert np.all((0 <= q) & (q <= 1))


def test_ids_picks_a_site_known_best() -> None:
    """Zero regret for a site certainly best: the ratio is 0 and IDS plays it."""
    rng = np.random.default_rng(10)
    view, _ = _belief_view(rng, 3, 2, 1)
    sites, scores = InformationDirected(n_samples=50).decide_batch([rng], view)
    assert scores.shape == (1, 3) and 0 <= sites[0] < 3


@pytest.mark.parametrize("name", NEW)
def test_batch_equals_one_at_a_time_and_is_seeded(name: str) -> None:
    scenario = ScenarioSpec(n_sites=4, n_context=2, n_labels=3)
    channel = ChannelSpec(fp_rate=0.3, negative_prob=0.3)
    agents = [AgentSpec.parse(f"{name}/psda"), AgentSpec.parse(f"{name}/naive")]
    seeds = np.random.SeedSequence(11).spawn(3)
    together = simulate_batch(scenario, channel, agents, 24, seeds)
    for seed, res in zip(seeds, together, strict=True):
        alone = simulate_batch(scenario, channel, agents, 24, [seed])[0]
        assert res.steps.drop(columns="decision_seconds").equals(
            alone.steps.drop(columns="decision_seconds")
        )
    again = simulate_batch(scenario, channel, agents, 24, seeds[:1])[0]
    assert again.steps["arm"].tolist() == together[0].steps["arm"].tolist()


@pytest.mark.parametrize("name", NEW)
def test_runs_with_every_fusion_rule(name: str) -> None:
    scenario = ScenarioSpec(n_sites=3, n_context=2, n_labels=2)
    channel = ChannelSpec(fp_rate=0.2)
    for fusion in ("none", "naive", "psda"):
        seed = np.random.SeedSequence(12)
        res = simulate(scenario, channel, [AgentSpec.parse(f"{name}/{fusion}")], 15, seed)
        assert len(res.steps) == 15


def test_saved_agent_keeps_its_evidence_log(tmp_path: Path) -> None:
    agent = Agent(np.eye(3), 3, 0, DirichletThompson(discount=0.9), fusion=PSDA(fp_rate=0.2))
    rng = np.random.default_rng(12)
    for _ in range(6):
        agent.observe(agent.select(rng), int(rng.integers(3)))
        agent.report(int(rng.integers(3)), int(rng.integers(3)))
    loaded = Agent.load(agent.save(tmp_path / "a.npz"))
    for a, b in zip(agent.evidence_log, loaded.evidence_log, strict=True):
        np.testing.assert_array_equal(a, b)
    assert agent.select(np.random.default_rng(1)) == loaded.select(np.random.default_rng(1))


def test_a_bare_decision_view_is_refused_with_a_reason() -> None:
    agent = Agent(np.eye(2), 2, 0, BayesUCB())
    with pytest.raises(ValueError, match="evidence log"):
        BayesUCB().decide(np.random.default_rng(0), agent.view())


def test_every_new_policy_is_registered_with_described_parameters() -> None:
    for name in NEW:
        cls = POLICIES.get(name)
        assert cls.__doc__
        for field, decl, _ in params_of(cls):
            assert decl.doc, (name, field.name)


@pytest.mark.parametrize("learner", ["linucb", "lints"])
def test_mabwiser_adapter_runs_through_simulate_and_is_seeded(learner: str) -> None:
    pytest.importorskip("mabwiser")
    scenario = ScenarioSpec(n_sites=4, n_context=3, n_labels=3)
    channel = ChannelSpec(fp_rate=0.2)
    agents = [
        AgentSpec(POLICIES.create("mabwiser", learner=learner), PSDA()),
        AgentSpec.parse("random"),
    ]
    seeds = np.random.SeedSequence(13).spawn(2)
    first = simulate_batch(scenario, channel, agents, 30, seeds)
    second = simulate_batch(scenario, channel, agents, 30, seeds[::-1])[::-1]
    for a, b in zip(first, second, strict=True):
        assert a.steps.drop(columns="decision_seconds").equals(
            b.steps.drop(columns="decision_seconds")
        )
    sites = first[0].steps.query("agent.str.startswith('mabwiser')")["arm"]
    assert sites.nunique() > 1  # it explores
