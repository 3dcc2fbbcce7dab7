"""Switching sites (Theta redrawn, hazard, drift) and forgetting for the Bayesian agents."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from oacmab.agent import Agent, Forgetting, IsotropicPrior
from oacmab.component import ParamError
from oacmab.config import ConfigError, parse_config
from oacmab.mixture import GaussianMixture
from oacmab.policy import RandomPolicy, ThompsonSampling
from oacmab.sim import AgentSpec, ChannelSpec, ScenarioSpec, simulate
from oacmab.sim.dynamics import make_timeline
from oacmab.sim.scenario import sample_scenario


def _spec(**kw: object) -> ScenarioSpec:
    return ScenarioSpec(n_sites=5, n_context=3, n_labels=4, **kw)  # type: ignore[arg-type]


# ---- switching sites ---------------------------------------------------------------------------


def test_sites_are_redrawn_exactly_at_the_switch_steps() -> None:
    rng = np.random.default_rng(0)
    spec = _spec(site_switch_every=50)
    sites = sample_scenario(rng, spec)
    tl = make_timeline(spec, sites, 300, np.random.default_rng(1))
    assert tl.changes() == [51, 101, 151, 201, 251]
    assert len(tl.epochs) == 6 and tl.epochs[0] is sites
    for t in range(1, 301):
        assert tl.epoch[t] == (t - 1) // 50
    for e in tl.epochs:  # contexts stay, Theta changes, within the scenario's range
        np.testing.assert_array_equal(e.contexts, sites.contexts)
        assert np.all((e.theta >= 0.0) & (e.theta <= 1.0))
    assert not np.array_equal(tl.epochs[1].theta, tl.epochs[0].theta)
    given = make_timeline(_spec(site_switch_steps=(10, 40)), sites, 50, np.random.default_rng(1))
    assert given.changes() == [10, 40]


def test_hazard_switches_are_reproducible_and_about_as_frequent_as_the_hazard() -> None:
    spec = _spec(site_hazard=0.02)
    sites = sample_scenario(np.random.default_rng(0), spec)
    counts = []
    for seed in range(40):
        a = make_timeline(spec, sites, 300, np.random.default_rng(seed))
        b = make_timeline(spec, sites, 300, np.random.default_rng(seed))
        assert a.changes() == b.changes()
        counts.append(len(a.changes()))
    # 299 Bernoulli(0.02) trials per run: mean 5.98, sd of the mean over 40 runs ~ 0.38
    assert 4.0 < np.mean(counts) < 8.0


def test_drift_changes_theta_every_step_by_the_given_sd() -> None:
    spec = _spec(site_drift=0.05)
    sites = sample_scenario(np.random.default_rng(0), spec)
    tl = make_timeline(spec, sites, 400, np.random.default_rng(3))
    steps = np.diff(np.stack([e.theta for e in tl.epochs]), axis=0)
    assert steps.shape[0] == 399
    assert abs(steps.std() - 0.05) < 0.002


def test_readings_and_regret_follow_the_sites_in_force() -> None:
    spec = _spec(site_switch_every=10)
    res = simulate(
        spec, ChannelSpec(enabled=False), [AgentSpec(RandomPolicy())], 40, np.random.SeedSequence(2)
    )
    tl = res.timeline
    assert tl is not None
    psi = tl.psi()
    st = res.steps
    inc = np.diff(np.concatenate([[0.0], st.regret.to_numpy()]))
    want = [psi[t].max() - psi[t, a] for t, a in zip(st.t, st.arm, strict=True)]
    np.testing.assert_allclose(inc, want, rtol=0, atol=1e-12)
    # the psi table is the label probability of the epoch in force
    for t in (1, 10, 11, 40):
        np.testing.assert_array_equal(psi[t], tl.epochs[tl.epoch[t]].label_probs[:, 0])


def test_oracle_regret_is_zero_under_switching_sites_and_preferences() -> None:
    for spec in (
        _spec(site_switch_every=25),
        _spec(site_hazard=0.05),
        _spec(site_drift=0.1),
        _spec(site_switch_every=30, preference_every=20),
    ):
        res = simulate(
            spec,
            ChannelSpec(fp_rate=0.2),
            [AgentSpec.parse("oracle")],
            100,
            np.random.SeedSequence(4),
        )
        assert np.all(res.steps.regret.to_numpy() == 0.0), spec
        assert res.timeline is not None and res.timeline.changes()


def test_reports_are_drawn_from_the_sites_in_force_at_the_step_they_refer_to() -> None:
    spec = _spec(site_switch_steps=(3,))
    channel = ChannelSpec(fp_rate=0.0, downlink_interval=4, report_delay=0, reports_per_visit=1)
    agent = AgentSpec.parse("random/naive")
    seed = np.random.SeedSequence(9)
    dyn = simulate(spec, channel, [agent], 4, seed)
    static = simulate(_spec(), channel, [agent], 4, seed)
    # steps 1-2 are before the switch: the same reports; steps 3-4 come from the new sites
    pd.testing.assert_frame_equal(dyn.reports.iloc[:2], static.reports.iloc[:2])
    tl = dyn.timeline
    assert tl is not None and tl.epoch[3] == 1
    assert dyn.reports.step_ref.tolist() == [1, 2, 3, 4]


# ---- forgetting --------------------------------------------------------------------------------


def test_forgetting_is_the_documented_map_on_a_hand_checked_case() -> None:
    # Sigma = diag(1, 4), mu = (2, -1), prior N(0.5 1, 5 I), r = 0.1:
    # Lambda' = 0.9 diag(1, 1/4) + 0.02 I = diag(0.92, 0.245)
    # Lambda' mu' = 0.9 (2, -1/4) + 0.02 * 0.5 = (1.81, -0.215)
    belief = GaussianMixture([1.0], [[2.0, -1.0]], [np.diag([1.0, 4.0])])
    out = Forgetting(0.1).apply(belief, IsotropicPrior(0.5, 5.0))
    np.testing.assert_allclose(out.covs[0], np.diag([1 / 0.92, 1 / 0.245]), rtol=1e-14)
    np.testing.assert_allclose(out.means[0], [1.81 / 0.92, -0.215 / 0.245], rtol=1e-14)
    np.testing.assert_array_equal(out.weights, belief.weights)


def test_forgetting_matches_the_precision_form_on_full_matrices() -> None:
    rng = np.random.default_rng(5)
    a = rng.standard_normal((2, 4, 4))
    covs = a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(4)
    means = rng.standard_normal((2, 4))
    belief = GaussianMixture([0.3, 0.7], means, covs)
    r, prior = 0.07, IsotropicPrior(0.2, 3.0)
    out = Forgetting(r).apply(belief, prior)
    for u in range(2):
        lam = (1 - r) * np.linalg.inv(covs[u]) + r * np.eye(4) / 3.0
        eta = (1 - r) * np.linalg.inv(covs[u]) @ means[u] + r * np.full(4, 0.2) / 3.0
        np.testing.assert_allclose(out.covs[u], np.linalg.inv(lam), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(out.means[u], np.linalg.solve(lam, eta), rtol=1e-10)


def test_forgetting_a_belief_with_no_data_returns_it_to_the_prior() -> None:
    prior = IsotropicPrior(0.5, 5.0)
    belief = GaussianMixture([1.0], [[3.0, -2.0, 0.0]], [0.01 * np.eye(3)])
    for _ in range(2000):
        belief = Forgetting(0.05).apply(belief, prior)
    np.testing.assert_allclose(belief.covs[0], 5.0 * np.eye(3), rtol=1e-9)
    np.testing.assert_allclose(belief.means[0], 0.5, rtol=1e-9)


def test_forgetting_off_leaves_beliefs_and_runs_bit_identical() -> None:
    belief = GaussianMixture([1.0], [[1.0, 2.0]], [np.eye(2)])
    assert Forgetting().apply(belief, IsotropicPrior()) is belief
    names = ["aif/psda", "ts/none", "ucb/psda"]
    plain = [AgentSpec.parse(n) for n in names]
    off = [AgentSpec.parse(n, forgetting=Forgetting(0.0)) for n in names]
    seed = np.random.SeedSequence(1)
    a = simulate(_spec(), ChannelSpec(fp_rate=0.2), plain, 30, seed, record_beliefs=(30,))
    b = simulate(_spec(), ChannelSpec(fp_rate=0.2), off, 30, seed, record_beliefs=(30,))
    cols = ["agent", "t", "arm", "label", "reward", "regret"]
    pd.testing.assert_frame_equal(a.steps[cols], b.steps[cols], check_exact=True)
    for n in names:
        for x, y in zip(a.beliefs[n][30], b.beliefs[n][30], strict=True):
            assert np.array_equal(x.means, y.means) and np.array_equal(x.covs, y.covs)


def test_forgetting_keeps_every_covariance_spd_and_finite_over_10000_steps() -> None:
    rng = np.random.default_rng(0)
    ctx = np.array([[1.0, 0.0, 1.0], [1.0, 1.0, 1.0], [0.0, 0.0, 1.0]])
    rate, s = 0.05, 5.0
    agent = Agent(
        ctx,
        4,
        0,
        policy=ThompsonSampling(),
        fusion=None,
        forgetting=Forgetting(rate),
        prior=IsotropicPrior(0.5, s),
    )
    probs = np.array([[0.7, 0.1, 0.1, 0.1], [0.25, 0.25, 0.25, 0.25], [0.05, 0.05, 0.1, 0.8]])
    site = 0
    for t in range(10_000):
        if t % 10 == 0:
            site = agent.select(rng)  # a real decision now and then (TS draws need SPD covs)
        agent.observe(site, int(rng.choice(4, p=probs[site])))
        if t % 97 == 0 or t == 9_999:
            for b in agent.beliefs:
                covs = np.asarray(b.covs)
                assert np.all(np.isfinite(covs)) and np.all(np.isfinite(b.means))
                eig = np.linalg.eigvalsh(covs)
                assert np.all(eig > 0), t
                assert np.all(eig < s / rate * (1 + 1e-9)), t  # the documented bound
    assert agent.n_steps == 10_000


def test_forgetting_round_trips_through_save_and_load(tmp_path: Path) -> None:
    ctx = np.ones((2, 2))
    agent = Agent(ctx, 3, 1, forgetting=Forgetting(0.02), prior=IsotropicPrior(0.1, 2.0))
    agent.observe(0, 1)
    loaded = Agent.load(agent.save(tmp_path / "f.npz"))
    assert loaded.forgetting == Forgetting(0.02)
    assert loaded.prior_settings == IsotropicPrior(0.1, 2.0)
    agent.observe(1, 2)
    loaded.observe(1, 2)
    for x, y in zip(agent.beliefs, loaded.beliefs, strict=True):
        np.testing.assert_array_equal(x.covs, y.covs)


# ---- bad input ---------------------------------------------------------------------------------


def test_a_negative_forgetting_rate_is_refused_naming_the_field() -> None:
    with pytest.raises(ParamError, match=r"^rate = -0.1: must be in \[0, 1\)$"):
        Forgetting(-0.1)
    base = {
        "root_seed": 0,
        "runs": 1,
        "horizon": 10,
        "agents": ["aif"],
        "scenarios": [{"n_sites": 3, "n_context": 2, "n_labels": 4}],
    }
    with pytest.raises(ConfigError, match=r"belief\.forgetting_rate = -0\.2") as info:
        parse_config({**base, "belief": {"forgetting_rate": -0.2}})
    assert "\n" not in str(info.value)
    scen = [{"n_sites": 3, "n_context": 2, "n_labels": 4, "forgetting_rate": -0.2}]
    with pytest.raises(ConfigError, match=r"scenarios\[0\]\.forgetting_rate = -0\.2"):
        parse_config({**base, "scenarios": scen})
    for bad in ({"site_hazard": 1.5}, {"site_switch_every": -1}, {"site_drift": -0.1}):
        with pytest.raises(ConfigError, match=rf"scenarios\[0\]\.{next(iter(bad))} = "):
            parse_config({**base, "scenarios": [{**base["scenarios"][0], **bad}]})  # type: ignore[dict-item]


def test_the_cli_exits_2_on_a_negative_forgetting_rate(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from oacmab.cli import main

    path = tmp_path / "c.toml"
    path.write_text(
        'root_seed = 0\nruns = 1\nhorizon = 10\nagents = ["aif"]\n[belief]\n'
        "forgetting_rate = -0.1\n[[scenarios]]\nn_sites = 3\nn_context = 2\nn_labels = 4\n"
    )
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "belief.forgetting_rate = -0.1" in err[0], err


def test_forgetting_from_the_config_reaches_the_agents() -> None:
    config = parse_config(
        {
            "root_seed": 0,
            "runs": 1,
            "horizon": 10,
            "agents": ["aif", "ts"],
            "belief": {"forgetting_rate": 0.01},
            "scenarios": [
                {"n_sites": 3, "n_context": 2, "n_labels": 4, "site_switch_every": 5},
                {"name": "b", "n_sites": 3, "n_context": 2, "n_labels": 4, "forgetting_rate": 0.2},
            ],
        }
    )
    assert [a.forgetting.rate for a in config.plan(0).agents] == [0.01, 0.01]
    assert [a.forgetting.rate for a in config.plan(1).agents] == [0.2, 0.2]
    assert config.plan(0).scenario.site_switch_every == 5
