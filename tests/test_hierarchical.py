"""The hierarchical belief (``belief.sharing = "hierarchical"``): a shared belief over
Theta_0 and each site's own, handed off at the site's first observation from the shared one
with covariances + s^2 I.

Checked against hand computations (the theta-space Laplace reference of ``oacmab.reference``,
the inflation written out), against the shared belief in the limit s -> 0, and the online
Agent against the simulator's batch (a run replayed step by step through an Agent).
"""

from __future__ import annotations

import numpy as np
import pytest

from oacmab import reference
from oacmab.agent import Agent, Forgetting
from oacmab.batch import BeliefModel
from oacmab.config import parse_config
from oacmab.errors import ConfigError
from oacmab.fusion import PSDA, NoFusion
from oacmab.mixture import GaussianMixture
from oacmab.policy import UCB1, ActiveInference
from oacmab.sim import AgentSpec, ChannelSpec, ScenarioSpec, simulate, simulate_batch
from oacmab.sim.simulate import agent_seed

SPREAD = 0.3


def _hier(spread: float = SPREAD) -> BeliefModel:
    return BeliefModel(sharing="hierarchical", theta_spread=spread)


def _contexts(seed: int, n_sites: int = 4, n_ctx: int = 2) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, 2, size=(n_sites, n_ctx)).astype(float) + 0.5


def _assert_gaussian(
    belief: GaussianMixture, mean: np.ndarray, cov: np.ndarray, atol: float = 1e-8
) -> None:
    """``belief`` is the one Gaussian N(mean, cov)."""
    assert belief.n_components == 1
    np.testing.assert_allclose(belief.means[0], mean, rtol=0, atol=atol)
    np.testing.assert_allclose(belief.covs[0], cov, rtol=0, atol=atol)


def _shared(agent: Agent) -> GaussianMixture:
    shared, _ = agent.state.hierarchy()
    return shared.mixture((0, 0))


def _assert_inflated(agent: Agent, spread: float) -> None:
    """Every site not yet observed holds the shared belief with covariances + s^2 I."""
    _, own = agent.state.hierarchy()
    shared = _shared(agent)
    extra = spread**2 * np.eye(shared.dim)
    for k in np.flatnonzero(~own[0]):
        belief = agent.beliefs[k]
        np.testing.assert_array_equal(belief.weights, shared.weights)
        np.testing.assert_array_equal(belief.means, shared.means)
        np.testing.assert_array_equal(belief.covs, shared.covs + extra)


# ---- the inflation and the hand-off, by hand ---------------------------------------------------


def test_hand_off_is_the_inflated_shared_posterior() -> None:
    """Prior N(m 1, c I); a reading at site 0, then the first at site 1: site 1's belief
    before its update is N(mu_shared, Sigma_shared + s^2 I), after it that prior's Laplace
    update; the shared belief is the sequential Laplace update of both readings; site 0 keeps
    its own belief (from N(m 1, (c + s^2) I)) when site 1 is read."""
    ctx = _contexts(0)
    agent = Agent(ctx, 3, 0, policy=UCB1(), fusion=NoFusion(), belief=_hier())
    d, s2 = 6, SPREAD**2
    m0, c0 = np.full(d, 0.5), 5.0 * np.eye(d)
    eye = np.eye(d)
    for k in range(4):  # nothing seen: every site N(m 1, (c + s^2) I)
        _assert_gaussian(agent.beliefs[k], m0, c0 + s2 * eye, atol=1e-15)

    agent.observe(0, 2)
    mu_s, sig_s = reference.laplace_theta(m0, c0, ctx[0], 2)[:2]
    own_mu, own_sig = reference.laplace_theta(m0, c0 + s2 * eye, ctx[0], 2)[:2]
    _assert_gaussian(agent.beliefs[0], own_mu, own_sig)
    _assert_gaussian(_shared(agent), mu_s, sig_s)
    # site 1's belief before its first update: N(mu_shared, Sigma_shared + s^2 I)
    _assert_gaussian(agent.beliefs[1], mu_s, sig_s + s2 * eye)

    site0 = agent.beliefs[0]
    agent.observe(1, 0)
    own_mu, own_sig = reference.laplace_theta(mu_s, sig_s + s2 * eye, ctx[1], 0)[:2]
    mu_s2, sig_s2 = reference.laplace_theta(mu_s, sig_s, ctx[1], 0)[:2]
    _assert_gaussian(agent.beliefs[1], own_mu, own_sig, atol=1e-7)
    _assert_gaussian(_shared(agent), mu_s2, sig_s2, atol=1e-7)
    assert agent.beliefs[0] == site0  # its own data only
    for k in (2, 3):  # never observed: predicted from the inflated shared belief
        _assert_gaussian(agent.beliefs[k], mu_s2, sig_s2 + s2 * eye, atol=1e-7)
    _assert_inflated(agent, SPREAD)


def test_a_report_hands_off_too_and_mixtures_are_inflated_per_mixand() -> None:
    """A PSDA report (FP 0.3) of an unobserved site makes both beliefs two-mixand mixtures;
    the site becomes its own, every other unobserved site is the shared mixture with each
    mixand's covariance + s^2 I."""
    agent = Agent(_contexts(1), 3, 0, policy=UCB1(), fusion=PSDA(0.3), belief=_hier())
    agent.report(2, 1)
    _, own = agent.state.hierarchy()
    assert own[0].tolist() == [False, False, True, False]
    assert _shared(agent).n_components == 2 and agent.beliefs[2].n_components == 2
    _assert_inflated(agent, SPREAD)


def test_forgetting_forgets_the_shared_belief_and_keeps_the_inflation() -> None:
    agent = Agent(
        _contexts(2), 3, 0, policy=UCB1(), belief=_hier(), forgetting=Forgetting(rate=0.2)
    )
    for site, label in ((0, 1), (0, 2), (3, 0)):
        agent.observe(site, label)
        _assert_inflated(agent, SPREAD)


# ---- the limit s -> 0, and the shared belief inside --------------------------------------------


def _feed(agent: Agent) -> None:
    for site, label in ((0, 1), (2, 0), (0, 0)):
        agent.observe(site, label)
    agent.report(2, 2)
    agent.report(0, 1, negative=True)


@pytest.mark.parametrize("spread", [0.5, 1e-7])
def test_the_shared_part_is_the_shared_belief_and_unvisited_sites_tend_to_it(
    spread: float,
) -> None:
    """Fed the same readings and reports, the hierarchical agent's shared belief is the shared
    agent's bit for bit (whatever s); as s -> 0 its predictions of unvisited sites (beliefs
    and AIF scores) are the shared agent's."""
    ctx = _contexts(3, n_sites=5)
    make = {
        "shared": BeliefModel(sharing="shared"),
        "hier": _hier(spread),
    }
    agents = {
        n: Agent(ctx, 3, 0, policy=ActiveInference(), fusion=PSDA(0.3), belief=b)
        for n, b in make.items()
    }
    for a in agents.values():
        _feed(a)
    shared = agents["shared"].beliefs[0]
    assert _shared(agents["hier"]) == shared
    unvisited = [1, 3, 4]
    if spread < 1e-3:
        for k in unvisited:
            got = agents["hier"].beliefs[k]
            np.testing.assert_allclose(got.weights, shared.weights, rtol=1e-12)
            np.testing.assert_allclose(got.means, shared.means, rtol=1e-12)
            np.testing.assert_allclose(got.covs, shared.covs, atol=1e-12)
        scores = {n: a.decide(np.random.default_rng(0)).scores for n, a in agents.items()}
        np.testing.assert_allclose(scores["hier"][unvisited], scores["shared"][unvisited], 1e-9)
    else:  # a spread that matters: the unvisited sites are less certain than the shared belief
        assert agents["hier"].beliefs[1] != shared


# ---- config and construction errors ------------------------------------------------------------


def _config(belief: dict[str, object]) -> dict[str, object]:
    return {
        "root_seed": 1,
        "runs": 1,
        "horizon": 5,
        "agents": ["aif/psda"],
        "scenarios": [{"n_sites": 4, "n_context": 2, "n_labels": 3}],
        "belief": belief,
    }


@pytest.mark.parametrize(
    ("belief", "message"),
    [
        ({"sharing": "hierarchical"}, "belief.theta_spread = null: must be set (> 0)"),
        ({"sharing": "hierarchical", "theta_spread": -0.1}, "belief.theta_spread"),
        ({"sharing": "hierarchical", "theta_spread": 0.0}, "belief.theta_spread"),
        ({"sharing": "shared", "theta_spread": 0.2}, "only used with sharing = 'hierarchical'"),
    ],
)
def test_config_errors_name_the_spread_in_one_line(belief: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_config(_config(belief))
    text = str(info.value)
    assert message in text and "\n" not in text


def test_config_builds_the_hierarchical_belief() -> None:
    cfg = parse_config(_config({"sharing": "hierarchical", "theta_spread": 0.25}))
    assert cfg.plan(0).agents[0].belief == _hier(0.25)


def test_hierarchical_belief_needs_one_prior() -> None:
    priors = [GaussianMixture.from_gaussian(np.zeros(2), np.eye(2)) for _ in range(2)]
    priors[1] = GaussianMixture.from_gaussian(np.ones(2), np.eye(2))
    with pytest.raises(ValueError, match="same prior for every site"):
        Agent(np.ones((2, 1)), 2, 0, policy=UCB1(), prior=priors, belief=_hier())


# ---- the Agent and the simulator's batch agree --------------------------------------------------

SCENARIO = ScenarioSpec(
    n_sites=6, n_context=2, n_labels=3, theta_sharing="hierarchical", theta_spread=0.25
)
CHANNEL = ChannelSpec(fp_rate=0.3, negative_prob=0.3)
HORIZON = 24


@pytest.mark.parametrize("agent", ["aif/psda", "ts/naive", "ids/none", "ts/psda"])
def test_agent_replays_the_batch_run_step_by_step(agent: str) -> None:
    """Each run of a batch of 3 replayed through an online Agent with the run's policy seed:
    the same sites, the same PSDA gamma for every report, the same beliefs at the end; and the
    sites not yet observed hold the inflated shared belief after every step."""
    spec = AgentSpec.parse(agent, belief=_hier(0.25))
    seeds = [np.random.SeedSequence(8, spawn_key=(0, r)) for r in range(3)]
    results = simulate_batch(SCENARIO, CHANNEL, [spec], HORIZON, seeds, (HORIZON,))
    for seed, res in zip(seeds, results, strict=True):
        sites = res.scenario
        online = spec.make_agent(
            sites.contexts, sites.n_labels, sites.preferred_label, CHANNEL.fp_rate, res.psi
        )
        rng = np.random.default_rng(agent_seed(seed, spec.name))
        steps = res.steps.set_index("t")
        reports = res.reports
        gammas = []
        for t in range(1, HORIZON + 1):
            site = online.decide(rng).site
            assert site == steps.loc[t, "arm"]
            online.observe(site, int(steps.loc[t, "label"]))
            for row in reports[reports["step_arrive"] == t].itertuples():
                info = online.report(int(row.site), int(row.label), negative=bool(row.negative))
                gammas.append(np.nan if info.gamma1 is None else info.gamma1)
            _assert_inflated(online, 0.25)
        np.testing.assert_array_equal(gammas, reports["gamma1"].to_numpy())
        assert online.beliefs == res.beliefs[spec.name][HORIZON]


def test_one_run_alone_equals_the_batch() -> None:
    specs = [AgentSpec.parse(a, belief=_hier(0.25)) for a in ("aif/psda", "ts/psda")]
    seeds = [np.random.SeedSequence(9, spawn_key=(0, r)) for r in range(3)]
    together = simulate_batch(SCENARIO, CHANNEL, specs, HORIZON, seeds, (HORIZON,))
    for seed, res in zip(seeds, together, strict=True):
        alone = simulate(SCENARIO, CHANNEL, specs, HORIZON, seed, (HORIZON,))
        cols = ["agent", "t", "arm", "label", "regret"]
        assert alone.steps[cols].equals(res.steps[cols])
        assert alone.beliefs == res.beliefs


def test_vbis_updates_both_beliefs_and_the_batch_equals_one_run() -> None:
    spec = AgentSpec.parse(
        "aif/psda", belief=BeliefModel(sharing="hierarchical", theta_spread=0.25, update="vbis")
    )
    seeds = [np.random.SeedSequence(10, spawn_key=(0, r)) for r in range(2)]
    together = simulate_batch(SCENARIO, CHANNEL, [spec], 8, seeds, (8,))
    for seed, res in zip(seeds, together, strict=True):
        alone = simulate(SCENARIO, CHANNEL, [spec], 8, seed, (8,))
        assert alone.beliefs == res.beliefs


# ---- saved agents ------------------------------------------------------------------------------


def test_save_and_load_keep_the_shared_belief_and_the_own_sites(tmp_path: object) -> None:
    from pathlib import Path

    agent = Agent(_contexts(4), 3, 0, policy=ActiveInference(), fusion=PSDA(0.3), belief=_hier())
    _feed(agent)
    path = agent.save(Path(str(tmp_path)) / "hier.npz")
    loaded = Agent.load(path)
    assert loaded.beliefs == agent.beliefs and _shared(loaded) == _shared(agent)
    np.testing.assert_array_equal(loaded.state.hierarchy()[1], agent.state.hierarchy()[1])
    for a in (agent, loaded):
        a.observe(3, 1)
    assert loaded.beliefs == agent.beliefs
    _assert_inflated(loaded, SPREAD)


def test_a_refused_shared_update_writes_neither_belief(monkeypatch: pytest.MonkeyPatch) -> None:
    """The site's update passes, the shared belief's (the rule's second call) would break:
    the step is refused naming the shared belief, and no belief, flag or tally changes."""
    import dataclasses

    from oacmab.errors import ConvergenceError
    from oacmab.fusion import NaiveFusion

    agent = Agent(_contexts(5), 3, 0, policy=UCB1(), fusion=NaiveFusion(), belief=_hier())
    agent.observe(0, 1)
    before, shared, counts = agent.beliefs, _shared(agent), agent.counts.copy()
    own = agent.state.hierarchy()[1].copy()
    combine, calls = NaiveFusion.combine, []

    def second_broken(self, *args, **kwargs):
        fused = combine(self, *args, **kwargs)
        calls.append(1)
        return dataclasses.replace(fused, covs=-fused.covs) if len(calls) == 2 else fused

    monkeypatch.setattr(NaiveFusion, "combine", second_broken)
    with pytest.raises(ConvergenceError, match=r"the shared belief by site 2 .*positive definite"):
        agent.observe(2, 0)
    monkeypatch.undo()
    assert agent.beliefs == before and _shared(agent) == shared
    np.testing.assert_array_equal(agent.state.hierarchy()[1], own)
    np.testing.assert_array_equal(agent.counts, counts)
