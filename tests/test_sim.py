"""Scenario, scientists' channel and the bookkeeping of one simulated run."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import softmax

from oacmab.sim import (
    AgentSpec,
    ChannelSpec,
    Scenario,
    ScenarioSpec,
    downlink_steps,
    sample_scenario,
    simulate,
)

ALL_AGENTS = [
    "aif/psda",
    "aif/none",
    "ts/psda",
    "ts/naive",
    "ucb/none",
    "egreedy/psda",
    "softmax/none",
    "random/none",
    "oracle/none",
]


def test_sample_scenario_follows_the_paper_generators() -> None:
    rng = np.random.default_rng(0)
    spec = ScenarioSpec(n_sites=200, n_context=3, n_labels=4)
    sc = sample_scenario(rng, spec)
    assert sc.theta.shape == (200, 3, 4)
    assert sc.theta.min() >= 0.0 and sc.theta.max() <= 1.0
    # U(0, 1): mean 1/2, variance 1/12 (2400 draws: 6 standard errors)
    assert abs(sc.theta.mean() - 0.5) < 6 * np.sqrt(1 / 12 / sc.theta.size)
    assert set(np.unique(sc.x_site)) <= {0.0, 1.0}
    assert abs(sc.x_site.mean() - 0.5) < 6 * np.sqrt(0.25 / sc.x_site.size)
    np.testing.assert_allclose(sc.contexts, sc.x_common + sc.x_site)
    direct = np.array(
        [softmax(sc.theta[k].T @ (sc.x_common + sc.x_site[k]))[0] for k in range(200)]
    )
    np.testing.assert_allclose(sc.psi, direct, rtol=1e-12)


def test_user_supplied_scenario_is_validated() -> None:
    with pytest.raises(ValueError, match="x_site"):
        Scenario.from_arrays(np.zeros((3, 2, 4)), np.zeros(2), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="preferred_label"):
        Scenario.from_arrays(np.zeros((3, 2, 4)), np.zeros(2), np.zeros((3, 2)), 4)


@pytest.mark.parametrize(
    ("field", "kwargs"),
    [
        ("n_sites", dict(n_sites=1, n_context=3, n_labels=4)),
        ("n_labels", dict(n_sites=3, n_context=3, n_labels=1)),
        ("preferred_label", dict(n_sites=3, n_context=3, n_labels=4, preferred_label=4)),
        ("context_prob", dict(n_sites=3, n_context=3, n_labels=4, context_prob=1.5)),
    ],
)
def test_scenario_spec_errors_name_the_field(field: str, kwargs: dict) -> None:
    with pytest.raises(ValueError, match=field):
        ScenarioSpec(**kwargs)


@pytest.mark.parametrize(
    ("field", "kwargs"),
    [
        ("downlink_interval", dict(downlink_interval=0)),
        ("report_delay", dict(report_delay=-1)),
        ("fp_rate", dict(fp_rate=1.2)),
        ("fp_rate", dict(fp_rate=float("nan"))),
        ("reports_per_visit", dict(reports_per_visit=0)),
    ],
)
def test_channel_spec_errors_name_the_field(field: str, kwargs: dict) -> None:
    with pytest.raises(ValueError, match=field):
        ChannelSpec(**kwargs)


def test_agent_names_parse_and_reject() -> None:
    assert AgentSpec.parse("aif/psda").name == "aif/psda"
    assert AgentSpec.parse("oracle").name == "oracle/none"
    with pytest.raises(ValueError, match="policy one of"):
        AgentSpec.parse("aif/magic")


@pytest.mark.parametrize(("delta_down", "delay"), [(4, 2), (3, 0), (5, 7)])
def test_channel_schedule_one_report_per_downlinked_visit(delta_down: int, delay: int) -> None:
    horizon = 40
    channel = ChannelSpec(downlink_interval=delta_down, report_delay=delay, fp_rate=0.3)
    res = simulate(
        ScenarioSpec(4, 2, 3),
        channel,
        [AgentSpec.parse("random/naive")],
        horizon,
        np.random.SeedSequence(7),
    )
    rep = res.reports
    downs = downlink_steps(channel, horizon)
    assert downs == list(range(delta_down, horizon + 1, delta_down))
    # every report refers to a visit in the window of its downlink and arrives delay later
    down_of = ((rep.step_ref - 1) // delta_down + 1) * delta_down
    np.testing.assert_array_equal(rep.step_arrive, down_of + delay)
    # exactly one report per downlinked visit whose report arrives within the horizon
    expected = [s for d in downs if d + delay <= horizon for s in range(d - delta_down + 1, d + 1)]
    assert sorted(rep.step_ref.tolist()) == expected
    # the report is about the site visited at the step it refers to
    arms = res.steps.set_index("t").arm
    np.testing.assert_array_equal(rep.site.to_numpy(), arms.loc[rep.step_ref].to_numpy())
    # counted per downlink
    per_downlink = rep.groupby("step_arrive").size()
    assert (per_downlink == delta_down).all()


@pytest.mark.parametrize("fp", [0.0, 0.2, 0.6, 1.0])
def test_channel_error_rate_matches_fp(fp: float) -> None:
    horizon = 400
    channel = ChannelSpec(downlink_interval=1, report_delay=0, fp_rate=fp, report_on="all")
    spec = ScenarioSpec(5, 3, 4)
    res = simulate(
        spec, channel, [AgentSpec.parse("random/naive")], horizon, np.random.SeedSequence(11)
    )
    rep = res.reports
    n = len(rep)
    assert n == horizon * spec.n_sites
    wrong = 1.0 - rep.correct.mean()
    # binomial standard error; 5 sigma
    assert abs(wrong - fp) <= 5 * np.sqrt(max(fp * (1 - fp), 1e-12) / n) + 1e-12
    # wrong reports are uniform over labels; correct ones follow the true distribution
    probs = res.scenario.label_probs
    if fp < 1.0:
        ok = rep[rep.correct]
        for site, grp in ok.groupby("site"):
            freq = np.bincount(grp.label, minlength=4) / len(grp)
            assert np.abs(freq - probs[site]).max() < 5 * np.sqrt(0.25 / len(grp))
    if fp > 0.0:
        bad = rep[~rep.correct]
        freq = np.bincount(bad.label, minlength=4) / len(bad)
        assert np.abs(freq - 0.25).max() < 5 * np.sqrt(0.25 / len(bad))


def test_regret_bookkeeping_by_hand() -> None:
    theta = np.zeros((3, 1, 2))
    theta[:, 0, 0] = [0.0, 1.0, 2.0]  # logits of label 0 under x = 1
    sc = Scenario.from_arrays(theta, np.array([1.0]), np.zeros((3, 1)), preferred_label=0)
    psi = 1.0 / (1.0 + np.exp(-np.array([0.0, 1.0, 2.0])))
    res = simulate(
        sc,
        ChannelSpec(enabled=False),
        [AgentSpec.parse("random/none")],
        30,
        np.random.SeedSequence(3),
    )
    steps = res.steps
    np.testing.assert_allclose(res.psi, psi)
    hand = np.cumsum([psi.max() - psi[a] for a in steps.arm])
    np.testing.assert_allclose(steps.regret, hand)
    # eq. 2 at T: T psi* - sum_k N_T(k) psi_k
    counts = np.bincount(steps.arm, minlength=3)
    assert steps.regret.iloc[-1] == pytest.approx(30 * psi.max() - counts @ psi)
    np.testing.assert_array_equal(steps.reward, (steps.label == 0).astype(int))
    assert steps.t.tolist() == list(range(1, 31))


def test_oracle_regret_is_zero_and_everyone_shares_outcomes() -> None:
    res = simulate(
        ScenarioSpec(5, 3, 4),
        ChannelSpec(fp_rate=0.2),
        [AgentSpec.parse(a) for a in ALL_AGENTS],
        60,
        np.random.SeedSequence(5),
    )
    steps = res.steps
    oracle = steps[steps.agent == "oracle/none"]
    assert (oracle.regret == 0).all()
    assert (oracle.arm == res.scenario.best_site).all()
    assert set(steps.agent) == set(ALL_AGENTS)
    for _, grp in steps.groupby("agent"):
        assert (np.diff(grp.regret.to_numpy()) >= -1e-12).all()  # pseudo-regret never drops
    # common random numbers: two agents that pull the same site at the same step see the
    # same label
    wide = steps.pivot(index="t", columns="agent", values=["arm", "label"])
    a, b = "random/none", "oracle/none"
    same = wide["arm"][a] == wide["arm"][b]
    assert same.any()
    np.testing.assert_array_equal(wide["label"][a][same], wide["label"][b][same])
    # gamma1 is recorded for PSDA agents only
    rep = res.reports
    assert rep[rep.agent == "aif/psda"].gamma1.between(0, 1).all()
    assert rep[rep.agent == "ts/naive"].gamma1.isna().all()
    assert "aif/none" not in set(rep.agent)


def test_simulate_is_deterministic_and_agent_order_free() -> None:
    agents = [AgentSpec.parse(a) for a in ["aif/psda", "ts/psda", "egreedy/none"]]
    a = simulate(
        ScenarioSpec(4, 2, 3), ChannelSpec(fp_rate=0.4), agents, 30, np.random.SeedSequence(9)
    ).steps
    b = simulate(
        ScenarioSpec(4, 2, 3), ChannelSpec(fp_rate=0.4), agents[::-1], 30, np.random.SeedSequence(9)
    ).steps
    cols = ["agent", "t", "arm", "label", "reward", "regret"]
    a = a[cols].sort_values(["agent", "t"]).reset_index(drop=True)
    b = b[cols].sort_values(["agent", "t"]).reset_index(drop=True)
    assert a.equals(b)


def test_own_sites_example_runs(capsys: pytest.CaptureFixture[str]) -> None:
    import re
    import runpy
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "examples" / "own_sites.py"
    runpy.run_path(str(script), run_name="__main__")
    out = capsys.readouterr().out
    regrets = re.findall(
        r"^(aif/psda|ts/psda)\s+mean final regret over 5 runs: ([0-9.]+)$", out, flags=re.M
    )
    assert [name for name, _ in regrets] == ["aif/psda", "ts/psda"]
    assert all(0.0 <= float(v) <= 60.0 for _, v in regrets)
