"""The online agent: the loop a mission embeds, and its save/load round trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from oacmab import GaussianMixture, naive_update, psda_update
from oacmab.agent import Agent
from oacmab.fusion import PSDA, NoFusion
from oacmab.policy import (
    UCB1,
    ActiveInference,
    EpsilonGreedy,
    SoftmaxExploration,
    ThompsonSampling,
)
from oacmab.reduction import Runnalls
from oacmab.sim import ScenarioSpec, sample_scenario
from oacmab.sim.channel import draw_label


def _drive(agent: Agent, rng: np.random.Generator, probs: np.ndarray, steps: int) -> list[int]:
    sites = []
    for t in range(steps):
        site = agent.select(rng)
        agent.observe(site, draw_label(probs[site], rng.random()))
        if t % 3 == 2:
            agent.report(int(rng.integers(agent.n_sites)), int(rng.integers(agent.n_labels)))
        sites.append(site)
    return sites


@pytest.mark.parametrize(
    "policy",
    [
        ActiveInference(),
        ActiveInference(selection="sample", gamma=30.0),
        ThompsonSampling(),
        UCB1(0.8),
        EpsilonGreedy(0.25),
        SoftmaxExploration(0.1),
    ],
)
def test_save_load_round_trip_gives_identical_decisions(policy, tmp_path: Path) -> None:
    sc = sample_scenario(np.random.default_rng(1), ScenarioSpec(4, 2, 3))
    agent = Agent(sc.contexts, 3, 0, policy, fusion=PSDA(fp_rate=0.3), reducer=Runnalls(4))
    _drive(agent, np.random.default_rng(2), sc.label_probs, 25)
    assert max(b.n_components for b in agent.beliefs) > 1
    path = agent.save(tmp_path / "agent.npz")
    loaded = Agent.load(path)
    assert (loaded.policy, loaded.fusion, loaded.reducer) == (policy, PSDA(0.3), Runnalls(4))
    for a, b in zip(agent.beliefs, loaded.beliefs, strict=True):
        assert a == b  # bit for bit
    np.testing.assert_array_equal(agent.counts, loaded.counts)
    # the same random stream from here on gives the same decisions and beliefs
    s1 = _drive(agent, np.random.default_rng(3), sc.label_probs, 20)
    s2 = _drive(loaded, np.random.default_rng(3), sc.label_probs, 20)
    assert s1 == s2
    for a, b in zip(agent.beliefs, loaded.beliefs, strict=True):
        assert a == b


def test_observe_and_report_use_the_core_updates() -> None:
    contexts = np.array([[1.0, 0.0], [1.0, 1.0]])
    agent = Agent(contexts, 3, 1, ThompsonSampling(), fusion=PSDA(fp_rate=0.25))
    prior = agent.beliefs[1]
    agent.observe(1, 2)
    np.testing.assert_array_equal(agent.beliefs[1].means, naive_update(prior, contexts[1], 2).means)
    before = agent.beliefs[0]
    info = agent.report(0, 1)
    expected, gamma = psda_update(before, contexts[0], 1, 0.25)
    assert info.gamma1 == pytest.approx(gamma[1]) and info.weight == info.gamma1
    np.testing.assert_array_equal(agent.beliefs[0].weights, expected.weights)
    # counts: one own reading at site 1, gamma1 of a report (of f_p) at site 0
    np.testing.assert_allclose(agent.counts, [gamma[1], 1.0])
    np.testing.assert_allclose(agent.successes, [gamma[1], 0.0])


def test_reduction_threshold_is_respected() -> None:
    rng = np.random.default_rng(0)
    agent = Agent(np.ones((2, 2)), 3, 0, ThompsonSampling(), fusion=PSDA(0.5), reducer=Runnalls(5))
    for _ in range(30):
        agent.report(0, int(rng.integers(3)))
    assert agent.beliefs[0].n_components == 5
    assert agent.beliefs[1].n_components == 1


def test_fusion_none_ignores_reports() -> None:
    agent = Agent(np.ones((2, 2)), 3, 0, UCB1(), fusion=NoFusion())
    prior = agent.beliefs
    info = agent.report(0, 1)
    assert info.gamma1 is None and info.weight == 0.0
    assert agent.beliefs is prior and agent.counts.sum() == 0


def test_aif_prefers_an_unexplored_informative_site_over_a_known_bad_one() -> None:
    """AIF ordering (pymdp-style): a site known to rarely show f_p has a higher EFE than an
    uncertain site."""
    contexts = np.ones((2, 1))
    bad = GaussianMixture.from_gaussian(np.array([-3.0, 3.0]), 0.01 * np.eye(2))
    unknown = GaussianMixture.from_gaussian(np.zeros(2), 4.0 * np.eye(2))
    agent = Agent(contexts, 2, 0, ActiveInference(), prior=[bad, unknown])
    assert agent.select(np.random.default_rng(0)) == 1


@pytest.mark.parametrize(
    ("make", "error", "match"),
    [
        (lambda: Agent(np.ones((2, 2)), 3, 0, UCB1(), fusion="psda"), TypeError, "PSDA"),
        (lambda: PSDA(fp_rate=1.5), ValueError, r"fp_rate = 1\.5: must be in \[0, 1\]"),
        (lambda: Agent(np.ones((2, 2)), 3, 0, UCB1(), reducer="kmeans"), TypeError, "reducer"),
        (lambda: Runnalls(max_components=0), ValueError, "max_components = 0: must be >= 1"),
        (lambda: Agent(np.ones((2, 2)), 3, 0, policy="aif"), TypeError, "policy"),
        (lambda: UCB1(c=-1.0), ValueError, "c = -1.0"),
        (lambda: ActiveInference(selection="max"), ValueError, "selection"),
    ],
)
def test_agent_rejects_bad_options(make, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        make()


def test_agent_rejects_bad_site_and_label() -> None:
    agent = Agent(np.ones((2, 2)), 3, 0, UCB1())
    with pytest.raises(ValueError, match="site"):
        agent.observe(2, 0)
    with pytest.raises(ValueError, match="label"):
        agent.observe(0, 3)


def test_thompson_psi_draws_follow_the_belief() -> None:
    """The logit-space draw of psi has the distribution of softmax(Theta^T x)[f_p] under a
    theta drawn from the mixture (compared by Monte Carlo in theta space)."""
    from scipy.special import softmax
    from scipy.stats import ks_2samp

    from oacmab.policy import DecisionView, preference_vector

    rng = np.random.default_rng(4)
    n_ctx, n_labels = 2, 3
    d = n_ctx * n_labels
    mix = GaussianMixture(
        [0.3, 0.7], rng.normal(size=(2, d)), np.array([0.5 * np.eye(d), 2.0 * np.eye(d)])
    )
    x = np.array([1.0, 2.0])
    view = DecisionView(
        beliefs=(mix,),
        contexts=x[None, :],
        preference=preference_vector(n_labels, 1),
        preferred_label=1,
        counts=np.zeros(1),
        successes=np.zeros(1),
        t=1,
    )
    ts = ThompsonSampling()
    draws = np.array([ts.sample_psi(rng, view)[0] for _ in range(4000)])
    thetas = mix.sample(rng, 4000)
    direct = np.array([softmax(th.reshape(n_ctx, n_labels).T @ x)[1] for th in thetas])
    assert ks_2samp(draws, direct).pvalue > 1e-3


@pytest.mark.parametrize(
    "policy",
    [ActiveInference(), ThompsonSampling(), UCB1(), EpsilonGreedy(), SoftmaxExploration()],
)
def test_decide_returns_the_scores_the_site_was_chosen_by(policy) -> None:
    """Every policy shows its numbers: the chosen site is the best score where the rule is
    greedy, and decide() draws from the generator exactly as select() does."""
    sc = sample_scenario(np.random.default_rng(5), ScenarioSpec(4, 2, 3))
    agent = Agent(sc.contexts, 3, 0, policy, fusion=PSDA(0.2))
    _drive(agent, np.random.default_rng(6), sc.label_probs, 12)
    decision = agent.decide(np.random.default_rng(7))
    assert decision.scores.shape == (4,) and np.all(np.isfinite(decision.scores))
    assert decision.site == agent.select(np.random.default_rng(7))
    if isinstance(policy, ActiveInference):
        assert decision.lower_is_better and decision.site == int(np.argmin(decision.scores))
    elif isinstance(policy, (ThompsonSampling, UCB1)):
        assert decision.site == int(np.argmax(decision.scores))


def test_aif_breaks_ties_between_identical_sites_toward_the_lowest_index() -> None:
    """Sites with the same context and the same belief have the same EFE up to the solver's
    rounding; the decision must not depend on that rounding (nor on the batch layout)."""
    from oacmab.policy import argmin_within_tolerance

    rng = np.random.default_rng(3)
    for _ in range(20):
        x = rng.integers(0, 3, size=2).astype(float)
        contexts = np.stack([rng.uniform(0, 2, 2), x, rng.uniform(0, 2, 2), x])
        agent = Agent(contexts, 3, 0, ActiveInference())
        label = int(rng.integers(3))
        agent.observe(1, label)
        agent.observe(3, label)  # sites 1 and 3: identical context and belief
        d = agent.decide(np.random.default_rng(0))
        assert d.scores[1] == pytest.approx(d.scores[3], rel=1e-12, abs=1e-12)
        assert d.site != 3  # a tie with site 1 always goes to site 1
    assert argmin_within_tolerance(np.array([2.0, 1.0 + 1e-12, 1.0, 0.9])) == 3
    assert argmin_within_tolerance(np.array([2.0, 1.0 + 1e-12, 1.0])) == 1
    np.testing.assert_array_equal(
        argmin_within_tolerance(np.array([[1.0, 1.0, 0.0], [2.0, 2.0 - 1e-13, 3.0]])), [2, 0]
    )
