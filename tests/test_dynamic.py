"""Changing goals: preference schedules in the config, the simulator and the online agent."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from oacmab.agent import Agent, Preference
from oacmab.config import ConfigError, parse_config
from oacmab.policy import UCB1, RandomPolicy
from oacmab.sim import AgentSpec, ChannelSpec, Scenario, ScenarioSpec, Timeline, simulate
from oacmab.sim.dynamics import preference_steps

DATA = Path(__file__).parent / "data"
ALL_AGENTS = [
    "aif/none",
    "ts/none",
    "ucb/none",
    "egreedy/none",
    "softmax/none",
    "random/none",
    "oracle/none",
    "aif/psda",
    "ts/psda",
    "ucb/psda",
    "egreedy/naive",
    "softmax/psda",
]


def _tiny() -> Scenario:
    """K=2, C=1, F=2: psi is a logistic function of one number per site."""
    theta = np.array([[[0.0, 1.0]], [[0.5, -0.5]]])  # (K, C, F)
    return Scenario(theta, np.array([1.0]), np.array([[0.0], [1.0]]), preferred_label=0)


def _hand_probs(theta: np.ndarray, x: np.ndarray) -> np.ndarray:
    """softmax(Theta_k^T x_k) written out, independent of Scenario.label_probs."""
    z = np.array(
        [
            [sum(theta[k, c, f] * x[k, c] for c in range(x.shape[1])) for f in (0, 1)]
            for k in range(theta.shape[0])
        ]
    )
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


def _drop_time(df: pd.DataFrame) -> pd.DataFrame:
    return df.drop(columns=["decision_seconds"]).reset_index(drop=True)


# ---- regret bookkeeping ----------------------------------------------------------------------


def test_regret_under_a_preference_schedule_equals_a_hand_computation() -> None:
    sites = _tiny()
    horizon = 8
    pref = np.array([0, 0, 0, 1, 1, 1, 0, 0, 0])  # f_p(t), t = 0..8: label 1 for steps 3..5
    timeline = Timeline((sites,), np.zeros(horizon + 1, dtype=np.int64), pref)
    res = simulate(
        timeline,
        ChannelSpec(enabled=False),
        [AgentSpec(RandomPolicy())],
        horizon,
        np.random.SeedSequence(11),
    )
    st = res.steps
    probs = _hand_probs(np.asarray(sites.theta), np.asarray(sites.contexts))
    expected_regret, total = [], 0.0
    for t, arm in zip(st.t, st.arm, strict=True):
        f = pref[t]
        total += probs[:, f].max() - probs[arm, f]
        expected_regret.append(total)
    np.testing.assert_allclose(st.regret, expected_regret, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(st.reward, (st.label.to_numpy() == pref[1:]).astype(int))
    # both sites are chosen at some point, so regret grows in both preference regimes
    assert st.arm.nunique() == 2


def test_preference_every_and_schedule_give_the_labels_in_force() -> None:
    every = ScenarioSpec(n_sites=3, n_context=2, n_labels=4, preferred_label=2, preference_every=20)
    labels = preference_steps(every, 100)
    assert labels[1:21].tolist() == [2] * 20
    assert labels[21:41].tolist() == [3] * 20
    assert labels[41:61].tolist() == [0] * 20
    assert labels[81:].tolist() == [2] * 20  # cycles after F switches
    ordered = ScenarioSpec(
        n_sites=3, n_context=2, n_labels=4, preference_every=50, preference_order=(3, 1)
    )
    assert preference_steps(ordered, 200)[[1, 50, 51, 100, 101, 151]].tolist() == [3, 3, 1, 1, 3, 1]
    sched = ScenarioSpec(
        n_sites=3, n_context=2, n_labels=4, preferred_label=1, preference_schedule=((5, 3), (9, 0))
    )
    assert preference_steps(sched, 10)[1:].tolist() == [1, 1, 1, 1, 3, 3, 3, 3, 0, 0]


def test_oracle_regret_is_zero_under_switching_preferences() -> None:
    spec = ScenarioSpec(n_sites=5, n_context=3, n_labels=4, preference_every=7)
    for seed in range(3):
        res = simulate(
            spec,
            ChannelSpec(fp_rate=0.2),
            [AgentSpec.parse("oracle")],
            60,
            np.random.SeedSequence(seed),
        )
        assert np.all(res.steps.regret.to_numpy() == 0.0)
        assert res.timeline is not None and len(set(res.timeline.preferred.tolist())) == 4


def test_the_reward_column_follows_the_preference_in_force() -> None:
    spec = ScenarioSpec(n_sites=4, n_context=2, n_labels=3, preference_every=10)
    res = simulate(spec, ChannelSpec(), [AgentSpec.parse("ts/psda")], 40, np.random.SeedSequence(5))
    st = res.steps
    assert res.timeline is not None
    np.testing.assert_array_equal(
        st.reward.to_numpy(), (st.label.to_numpy() == res.timeline.preferred[1:]).astype(int)
    )


# ---- bit-identical when nothing changes ------------------------------------------------------


def test_constant_schedule_is_bit_identical_to_no_schedule() -> None:
    agents = [AgentSpec.parse(a) for a in ALL_AGENTS]
    base = dict(n_sites=5, n_context=3, n_labels=4, preferred_label=1)
    constants = [
        ScenarioSpec(**base, preference_schedule=((1, 1),)),
        ScenarioSpec(**base, preference_schedule=((1, 1), (20, 1))),
        ScenarioSpec(**base, preference_every=10, preference_order=(1,)),
    ]
    for seed in (0, 3):
        ref = simulate(
            ScenarioSpec(**base),
            ChannelSpec(fp_rate=0.2),
            agents,
            30,
            np.random.SeedSequence(seed),
            record_beliefs=(30,),
        )
        for spec in constants:
            got = simulate(
                spec,
                ChannelSpec(fp_rate=0.2),
                agents,
                30,
                np.random.SeedSequence(seed),
                record_beliefs=(30,),
            )
            pd.testing.assert_frame_equal(
                _drop_time(got.steps), _drop_time(ref.steps), check_exact=True
            )
            pd.testing.assert_frame_equal(got.reports, ref.reports, check_exact=True)
            for name in ALL_AGENTS:
                for b, r in zip(got.beliefs[name][30], ref.beliefs[name][30], strict=True):
                    assert np.array_equal(b.means, r.means) and np.array_equal(b.covs, r.covs)


def test_static_results_equal_those_recorded_before_schedules_existed() -> None:
    """tests/data/static_baseline.json was written by the simulator before this feature."""
    recorded = json.loads((DATA / "static_baseline.json").read_text())["agents"]
    spec = ScenarioSpec(n_sites=5, n_context=3, n_labels=4, preferred_label=1)
    res = simulate(
        spec,
        ChannelSpec(fp_rate=0.2),
        [AgentSpec.parse(a) for a in recorded],
        40,
        np.random.SeedSequence(7),
    )
    for name, want in recorded.items():
        got = res.steps[res.steps.agent == name]
        assert got.arm.tolist() == want["arm"], name
        assert got.label.tolist() == want["label"], name
        assert got.reward.tolist() == want["reward"], name
        assert [float(x).hex() for x in got.regret] == want["regret"], name


# ---- the online agent --------------------------------------------------------------------------


def _agent(**kw: object) -> Agent:
    ctx = np.array([[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    return Agent(ctx, 3, 0, policy=UCB1(), **kw)  # type: ignore[arg-type]


def test_counts_follow_the_preferred_label_from_the_labels_seen() -> None:
    agent = _agent()
    rng = np.random.default_rng(0)
    seen = []
    for _ in range(30):
        k, f = int(rng.integers(3)), int(rng.integers(3))
        agent.observe(k, f)
        seen.append((k, f, 1.0))
    for k, f in ((0, 2), (1, 2), (2, 1)):
        info = agent.report(k, f)
        seen.append((k, f, info.weight))
    for label in (2, 1, 0, 2):
        agent.set_preference(label)
        for k in range(3):
            assert agent.counts[k] == pytest.approx(sum(w for s, _, w in seen if s == k))
            assert agent.successes[k] == pytest.approx(
                sum(w for s, g, w in seen if s == k and g == label)
            )
        view = agent.view()
        assert view.preferred_label == label
        np.testing.assert_array_equal(view.successes, agent.label_counts[:, label])
        assert np.argmax(view.preference) == label


def test_a_switch_leaves_the_beliefs_unchanged() -> None:
    agent = _agent()
    for k, f in ((0, 1), (1, 0), (2, 2)):
        agent.observe(k, f)
    before = agent.beliefs
    agent.set_preference(2)
    assert agent.beliefs is before


@pytest.mark.parametrize("preference", [2, [0.1, 0.3, 0.6]])
def test_set_preference_round_trips_through_save_and_load(
    tmp_path: Path, preference: object
) -> None:
    agent = _agent(preference=Preference(0.05))
    for k, f in ((0, 1), (1, 2), (1, 2), (2, 0)):
        agent.observe(k, f)
    agent.report(0, 2)
    agent.set_preference(preference)
    loaded = Agent.load(agent.save(tmp_path / "a.npz"))
    assert loaded.preferred_label == agent.preferred_label == 2
    np.testing.assert_array_equal(loaded.preference, agent.preference)
    for name in ("counts", "successes", "label_counts", "label_trials"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(agent, name))
    # the loaded agent keeps switching correctly
    loaded.set_preference(1)
    agent.set_preference(1)
    np.testing.assert_array_equal(loaded.successes, agent.successes)
    np.testing.assert_array_equal(loaded.preference, agent.preference)


def test_set_preference_rejects_bad_values() -> None:
    agent = _agent()
    with pytest.raises(ValueError, match=r"preference must be in 0\.\.2"):
        agent.set_preference(3)
    with pytest.raises(ValueError, match="summing to 1"):
        agent.set_preference([0.5, 0.4, 0.3])
    with pytest.raises(ValueError, match="one largest"):
        agent.set_preference([0.4, 0.4, 0.2])
    with pytest.raises(ValueError, match="F = 3"):
        agent.set_preference([0.5, 0.5])


# ---- config and CLI ----------------------------------------------------------------------------


def _config(**scenario: object) -> dict[str, object]:
    return {
        "root_seed": 0,
        "runs": 1,
        "horizon": 100,
        "agents": ["ucb"],
        "scenarios": [{"n_sites": 3, "n_context": 2, "n_labels": 4, **scenario}],
    }


BAD = [
    ({"preference_schedule": [[20, 1], [101, 2]]}, "scenarios[0].preference_schedule[1]", "1..T"),
    ({"preference_schedule": [[0, 1]]}, "scenarios[0].preference_schedule[0]", ">= 1"),
    ({"preference_schedule": [[20, 4]]}, "scenarios[0].preference_schedule[0]", "0..3"),
    ({"preference_schedule": [[20, -1]]}, "scenarios[0].preference_schedule[0]", "0..3"),
    (
        {"preference_every": 20, "preference_order": [1, 9]},
        "scenarios[0].preference_order[1]",
        "0..3",
    ),
    ({"site_switch_steps": [50, 101]}, "scenarios[0].site_switch_steps[1]", "1..T"),
]


@pytest.mark.parametrize(("scenario", "field", "rule"), BAD)
def test_bad_schedules_give_one_line_errors_naming_the_field(
    scenario: dict[str, object], field: str, rule: str
) -> None:
    with pytest.raises(ConfigError) as info:
        parse_config(_config(**scenario))
    message = str(info.value)
    assert "\n" not in message
    assert field in message and rule in message, message


def test_a_schedule_in_the_config_reaches_the_simulator() -> None:
    config = parse_config(_config(preference_schedule=[[30, 2], [60, 3]]))
    spec = config.plan(0).scenario
    assert spec.preference_schedule == ((30, 2), (60, 3))
    assert preference_steps(spec, 100)[[29, 30, 59, 60]].tolist() == [0, 2, 2, 3]


@pytest.mark.parametrize(("scenario", "field", "rule"), BAD[:3])
def test_the_cli_exits_2_on_a_bad_schedule(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    scenario: dict[str, object],
    field: str,
    rule: str,
) -> None:
    from oacmab.cli import main

    rows = ", ".join(f"[{a}, {b}]" for a, b in scenario["preference_schedule"])  # type: ignore[attr-defined]
    path = tmp_path / "c.toml"
    path.write_text(
        'root_seed = 0\nruns = 1\nhorizon = 100\nagents = ["ucb"]\n[[scenarios]]\n'
        f"n_sites = 3\nn_context = 2\nn_labels = 4\npreference_schedule = [{rows}]\n"
    )
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0] and rule in err[0], err
    assert not (tmp_path / "out").exists()


# ---- the experiments' configs and analysis (oacmab.reproduce.dynamic) --------------------------


def test_experiment_configs_parse_and_tuning_uses_other_seeds() -> None:
    from oacmab.reproduce import dynamic

    for setting, every, horizon in dynamic.PREFERENCE_SETTINGS:
        cfg = parse_config(dynamic.preference_config(setting, 100, None, 2030))
        assert cfg.horizon == horizon and cfg.plan(0).scenario.preference_every == every
        assert cfg.fp_rate(0) == 0.2 and len(cfg.agents) == 8
    rates = {v: [0.0, 0.01] for v, _ in dynamic.SWITCH_VARIANTS}
    cfg = parse_config(dynamic.switching_config(rates, 100, None, 2031))
    assert cfg.horizon == 300
    plans = [cfg.plan(i) for i in range(len(cfg.scenarios))]
    assert [p.scenario.site_switch_every for p in plans] == [50, 50, 0, 0]
    assert [p.scenario.site_hazard for p in plans] == [0.0, 0.0, 0.02, 0.02]
    assert [p.agents[0].forgetting.rate for p in plans] == [0.0, 0.01, 0.0, 0.01]
    # a variant's scenarios share sites and outcomes (one seed group); tuning seeds differ
    assert [p.seed_index for p in plans] == [0, 0, 1, 1]
    assert dynamic.TUNING_SEED_SHIFT > 0
    # --horizon scales the switch periods with T
    assert dynamic.scaled_period(20, 100, 50) == 10 and dynamic.scaled_period(50, 300, None) == 50


def _table(regrets: dict[tuple[str, str, int], list[float]], arms: list[int]) -> pd.DataFrame:
    rows = []
    for (scen, agent, run), incs in regrets.items():
        total = 0.0
        for t, inc in enumerate(incs, start=1):
            total += inc
            rows.append((scen, agent, run, t, arms[t - 1], total))
    return pd.DataFrame(rows, columns=["scenario", "agent", "run", "t", "arm", "regret"])


def test_choose_rates_takes_the_lowest_mean_final_regret_of_the_grid() -> None:
    from oacmab.reproduce import dynamic

    regrets = {}
    for variant, _ in dynamic.SWITCH_VARIANTS:
        for rate in dynamic.FORGETTING_GRID:
            for agent, best in (("aif/none", 0.01), ("ts/none", 0.0)):
                for run in range(3):
                    final = abs(rate - best) + 0.1 * run
                    regrets[(f"{variant}-forget{rate:g}", agent, run)] = [0.0, final]
    chosen = dynamic.choose_rates(_table(regrets, [0, 0]))
    assert chosen == {v: {"aif/none": 0.01, "ts/none": 0.0} for v, _ in dynamic.SWITCH_VARIANTS}


def test_window_statistics_by_hand() -> None:
    from oacmab.reproduce import dynamic

    # run 0 stays on a suboptimal site (increment 0.2) for steps 3-6; run 1 is on the best
    steps = pd.concat(
        [
            _table({("s", "aif/none", 0): [0.1, 0.0, 0.2, 0.2, 0.2, 0.2]}, [1, 0, 2, 2, 2, 2]),
            _table({("s", "aif/none", 1): [0.3, 0.3, 0.0, 0.0, 0.0, 0.0]}, [3, 3, 0, 0, 0, 0]),
        ]
    )
    ws = dynamic.window_stats(steps, 3, 6).set_index("run")
    assert ws.loc[0, "regret"] == pytest.approx(0.8) and ws.loc[1, "regret"] == 0.0
    assert ws.loc[0, "locked_suboptimal"] and not ws.loc[1, "locked_suboptimal"]
    assert ws.loc[0, "best_share"] == 0.0 and ws.loc[1, "best_share"] == 1.0
    between = dynamic.regret_between(steps, 3, 6).set_index("run").regret
    assert between.loc[0] == pytest.approx(0.8) and between.loc[1] == 0.0


def test_the_hazard_switch_steps_recomputed_by_the_analysis_are_the_simulators() -> None:
    from oacmab.reproduce import dynamic
    from oacmab.runner import run_seed

    meta = {"root_seed": 77, "hazard": 0.05}
    first = dynamic.hazard_first_switches(meta, [0, 1, 2], 60)
    spec = ScenarioSpec(n_sites=5, n_context=3, n_labels=4, site_hazard=0.05)
    for run in (0, 1, 2):
        res = simulate(
            spec, ChannelSpec(enabled=False), [AgentSpec.parse("oracle")], 60, run_seed(77, 1, run)
        )  # seed group 1: the hazard variant
        assert res.timeline is not None
        changes = res.timeline.changes()
        assert first.get(run) == (changes[0] if changes else None)
