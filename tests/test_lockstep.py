"""The lockstep simulator gives the per-run simulator's results, run by run.

``simulate_batch`` advances R runs together with one batched solve per step; every policy and
fusion rule, with and without reports, must give exactly the arms, labels and rewards of
``simulate`` for the same seeds, regret and gamma1 within 1e-9 (they are in fact bit for bit
equal: every reduction runs on arrays of the per-run shape).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from oacmab.agent import Forgetting
from oacmab.policy import ActiveInference
from oacmab.sim import AgentSpec, ChannelSpec, ScenarioSpec, SimResult, simulate
from oacmab.sim.lockstep import lockstep_unsupported, simulate_batch

POLICIES = ("aif", "ts", "ucb", "egreedy", "softmax", "random", "oracle")
SCENARIO = ScenarioSpec(n_sites=4, n_context=3, n_labels=3)


def _seeds(root: int, n: int) -> list[np.random.SeedSequence]:
    return [np.random.SeedSequence(root, spawn_key=(0, r)) for r in range(n)]


def _assert_same(ref: SimResult, got: SimResult) -> None:
    for col in ("agent", "t", "arm", "label", "reward"):
        np.testing.assert_array_equal(got.steps[col].to_numpy(), ref.steps[col].to_numpy())
    np.testing.assert_allclose(
        got.steps["regret"].to_numpy(), ref.steps["regret"].to_numpy(), rtol=0, atol=1e-9
    )
    assert list(got.steps.columns) == list(ref.steps.columns)
    assert len(got.reports) == len(ref.reports)
    for col in ("agent", "site", "step_ref", "step_arrive", "label", "correct", "reporter",
                "negative"):  # fmt: skip
        np.testing.assert_array_equal(got.reports[col].to_numpy(), ref.reports[col].to_numpy())
    np.testing.assert_allclose(
        got.reports["gamma1"].to_numpy(), ref.reports["gamma1"].to_numpy(), rtol=0, atol=1e-9
    )
    pd.testing.assert_frame_equal(
        got.reports.drop(columns="gamma1"), ref.reports.drop(columns="gamma1")
    )
    assert got.reports.dtypes.to_dict() == ref.reports.dtypes.to_dict()
    np.testing.assert_array_equal(got.psi, ref.psi)
    np.testing.assert_array_equal(got.scenario.theta, ref.scenario.theta)


def _compare(channel: ChannelSpec, agents: list[AgentSpec], horizon: int, seeds: list) -> None:
    assert lockstep_unsupported(SCENARIO, channel, agents) is None
    got = simulate_batch(SCENARIO, channel, agents, horizon, seeds)
    assert len(got) == len(seeds)
    for seed, res in zip(seeds, got, strict=True):
        _assert_same(simulate(SCENARIO, channel, agents, horizon, seed), res)


@pytest.mark.parametrize("fusion", ["none", "naive", "psda"])
def test_every_policy_with_reports_fp0(fusion: str) -> None:
    agents = [AgentSpec.parse(f"{p}/{fusion}") for p in POLICIES]
    _compare(ChannelSpec(fp_rate=0.0), agents, 30, _seeds(11, 3))


@pytest.mark.parametrize("fusion", ["naive", "psda"])
def test_every_policy_wrong_reports_mixtures(fusion: str) -> None:
    # FP 0.3: PSDA's beliefs become mixtures (reduced by Runnalls above 10 mixands)
    agents = [AgentSpec.parse(f"{p}/{fusion}") for p in POLICIES]
    _compare(ChannelSpec(fp_rate=0.3), agents, 30, _seeds(12, 3))


def test_without_reports() -> None:
    agents = [AgentSpec.parse(f"{p}/{f}") for p in POLICIES for f in ("none", "psda")]
    _compare(ChannelSpec(enabled=False), agents, 25, _seeds(13, 3))


def test_channel_variants_and_assumed_fp() -> None:
    agents = [
        AgentSpec.parse("aif/psda", assumed_fp_rate=1.0),  # gamma1 = 0: the prior is kept
        AgentSpec.parse("ts/psda", assumed_fp_rate=0.5),
        AgentSpec.parse("ucb/naive"),
        AgentSpec(ActiveInference(selection="sample", renormalize=True)),
    ]
    channel = ChannelSpec(fp_rate=0.2, report_on="all", reports_per_visit=2, downlink_interval=3)
    _compare(channel, agents, 20, _seeds(14, 3))


def test_long_runs_single_gaussian() -> None:
    # the asymptotic study's agents over a longer horizon: beliefs sharpen, ties and slow
    # Newton solves appear; still the same arms, bit for bit
    agents = [AgentSpec.parse("aif/psda"), AgentSpec.parse("ts/psda")]
    _compare(ChannelSpec(fp_rate=0.0), agents, 150, _seeds(15, 2))


def test_result_independent_of_batch_composition() -> None:
    agents = [AgentSpec.parse("aif/psda"), AgentSpec.parse("ts/psda")]
    seeds = _seeds(16, 4)
    together = simulate_batch(SCENARIO, ChannelSpec(fp_rate=0.4), agents, 20, seeds)
    alone = simulate_batch(SCENARIO, ChannelSpec(fp_rate=0.4), agents, 20, seeds[2:3])
    _assert_same(together[2], alone[0])


def test_negative_reports() -> None:
    agents = [AgentSpec.parse(f"{p}/{f}") for p in ("aif", "ts", "ucb") for f in ("naive", "psda")]
    for fp in (0.0, 0.3):
        channel = ChannelSpec(fp_rate=fp, negative_prob=0.5)
        _compare(channel, agents, 24, _seeds(20, 3))
        reports = simulate_batch(SCENARIO, channel, agents, 24, _seeds(20, 1))[0].reports
        assert reports["negative"].any() and not reports["negative"].all()


def test_unsupported_features_fall_back_to_per_run() -> None:
    # recorded beliefs are not covered: simulate_batch runs simulate run by run
    channel = ChannelSpec(fp_rate=0.2)
    agents = [AgentSpec.parse("aif/psda", forgetting=Forgetting(0.1)), AgentSpec.parse("ts/naive")]
    assert lockstep_unsupported(SCENARIO, channel, agents) is None
    reason = lockstep_unsupported(SCENARIO, channel, agents, record_beliefs=(1,))
    assert reason is not None and "recorded" in reason
    seeds = _seeds(17, 2)
    got = simulate_batch(SCENARIO, channel, agents, 15, seeds, record_beliefs=(0, 15))
    for seed, res in zip(seeds, got, strict=True):
        ref = simulate(SCENARIO, channel, agents, 15, seed, record_beliefs=(0, 15))
        pd.testing.assert_frame_equal(
            res.steps.drop(columns="decision_seconds"), ref.steps.drop(columns="decision_seconds")
        )
        pd.testing.assert_frame_equal(res.reports, ref.reports)
        assert set(res.beliefs["aif/psda"]) == {0, 15}

    class MyForgetting(Forgetting):
        pass

    custom = [AgentSpec.parse("aif/none", forgetting=MyForgetting(0.1))]
    reason = lockstep_unsupported(SCENARIO, channel, custom)
    assert reason is not None and "MyForgetting" in reason
    # dynamic scenarios and forgetting are covered (tests below)
    dynamic = ScenarioSpec(n_sites=4, n_context=3, n_labels=3, preference_every=5)
    assert lockstep_unsupported(dynamic, ChannelSpec(), agents) is None


def test_bad_seeds() -> None:
    with pytest.raises(TypeError, match="SeedSequence"):
        simulate_batch(SCENARIO, ChannelSpec(), [AgentSpec.parse("aif")], 5, [1, 2])  # type: ignore[list-item]
    assert simulate_batch(SCENARIO, ChannelSpec(), [AgentSpec.parse("aif")], 5, []) == []


# ------------------------------------------------------------------------ sweeps in batches
def test_batched_sweeps_equal_single_run_sweeps(tmp_path: Path) -> None:
    from oacmab import load_reports, load_results
    from oacmab.runner import InProcessExecutor, LocalExecutor, run_sweep
    from sweep_helpers import comparable, config

    cfg = config(runs=5)
    run_sweep(cfg, tmp_path / "single", InProcessExecutor(), batch_size=1)
    run_sweep(cfg, tmp_path / "b2", InProcessExecutor(), batch_size=2)
    run_sweep(cfg, tmp_path / "b5", LocalExecutor(2), batch_size=5)
    expected_steps = comparable(load_results(tmp_path / "single"))
    expected_reports = load_reports(tmp_path / "single")
    for name in ("b2", "b5"):
        pd.testing.assert_frame_equal(comparable(load_results(tmp_path / name)), expected_steps)
        pd.testing.assert_frame_equal(load_reports(tmp_path / name), expected_reports)


def test_batch_size_auto_and_bad_values() -> None:
    from oacmab.runner.batch import MAX_BATCH, resolve_batch_size
    from sweep_helpers import config

    small = config(runs=5)
    assert resolve_batch_size("auto", small, 10, 2) == 1  # a tiny sweep: single runs
    big = config(runs=1000, horizon=1000)
    assert resolve_batch_size("auto", big, 2000, 2) == MAX_BATCH
    assert resolve_batch_size("auto", config(runs=100, horizon=1000), 200, 2) == 50
    assert resolve_batch_size(7, small, 10, 2) == 7
    for bad in (0, -1, 2.5, True, "many"):
        with pytest.raises(ValueError, match="batch_size"):
            resolve_batch_size(bad, small, 10, 2)  # type: ignore[arg-type]


def test_sigkill_during_batched_sweep_then_resume_gives_the_uninterrupted_rows(
    tmp_path: Path,
) -> None:
    """A batch killed before its runs are written is computed again; the runs written are
    kept (each atomically); the resumed sweep equals an uninterrupted single-run sweep."""
    import signal
    import subprocess
    import sys
    import time

    from oacmab import load_reports, load_results
    from oacmab.config import parse_config
    from oacmab.runner import InProcessExecutor, run_sweep
    from oacmab.storage import RUNS, finished_runs
    from sweep_helpers import child_env, comparable, tiny_config, to_toml

    data = tiny_config(runs=32, horizon=40, agents=["ts/psda", "aif/naive"])
    data["scenarios"] = data["scenarios"][:1]
    cfg_path = tmp_path / "sweep.toml"
    cfg_path.write_text(to_toml(data))
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "oacmab", "run", str(cfg_path), "--out", str(out)]
    cmd += ["--workers", "2", "--batch-size", "4", "--progress", "never"]
    proc = subprocess.Popen(
        cmd, env=child_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        start_new_session=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 180
        while not finished_runs(out):
            assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
            assert time.monotonic() < deadline, "no run finished within 180 s"
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        if proc.stderr:
            proc.stderr.close()
    n_before = len(finished_runs(out))
    assert 1 <= n_before < 32, "the sweep finished before it could be killed"
    resumed = subprocess.run(cmd, env=child_env(), capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    assert f"{32 - n_before} new, {n_before} already there" in resumed.stderr
    assert not [p for p in (out / RUNS).iterdir() if p.name.startswith(".tmp-")]
    run_sweep(parse_config(data), tmp_path / "clean", InProcessExecutor(), batch_size=1)
    killed, clean = load_results(out), load_results(tmp_path / "clean")
    assert len(killed) == 32 * 2 * 40
    pd.testing.assert_frame_equal(comparable(killed), comparable(clean))
    pd.testing.assert_frame_equal(load_reports(out), load_reports(tmp_path / "clean"))


def test_batched_runnalls_equals_runnalls_reduce() -> None:
    from oacmab.mixture import GaussianMixture
    from oacmab.reduction import runnalls_reduce, runnalls_reduce_batch

    rng = np.random.default_rng(3)
    d, n = 6, 20
    mixtures = []
    for b in range(7):
        w = rng.random(n) + 0.01
        means = rng.normal(size=(n, d))
        a = rng.normal(size=(n, d, d))
        covs = a @ np.swapaxes(a, 1, 2) / d + 0.1 * np.eye(d)
        if b == 0:  # exact duplicates: tied costs, broken toward the smallest pair
            means[5], covs[5], w[5] = means[2], covs[2], w[2]
        mixtures.append(GaussianMixture(w / w.sum(), means, covs))
    for limit in (10, 3):
        got = runnalls_reduce_batch(mixtures, limit)
        for mix, res in zip(mixtures, got, strict=True):
            ref = runnalls_reduce(mix, limit)
            assert res.n_components == ref.n_components == limit
            np.testing.assert_array_equal(res.weights, ref.weights)
            np.testing.assert_array_equal(res.means, ref.means)
            np.testing.assert_array_equal(res.covs, ref.covs)


@pytest.mark.parametrize(("n_mix", "n_labels"), [(1, 4), (10, 4), (3, 12)])
def test_efe_sums_do_not_depend_on_how_many_arms_share_them(n_mix: int, n_labels: int) -> None:
    """The EFE's reductions over a batch of 20 000+ (arm, mixand, outcome) terms give each arm
    the bits it gets in a batch of K = 5 (numpy's buffering does not reorder the sums)."""
    from oacmab.sim.lockstep import _efe_tail

    rng = np.random.default_rng(4)
    arms = 25_000 // (n_mix * n_labels) * 5
    log_w = np.log(rng.dirichlet(np.ones(n_mix), size=arms))
    log_c = rng.normal(size=(arms, n_mix, n_labels)) - 1.0
    kl = rng.random((arms, n_mix, n_labels))
    pref = rng.dirichlet(np.ones(n_labels))
    for renorm in (False, True):
        big = _efe_tail(log_w, log_c, kl, pref, renorm)
        for s in range(0, arms, 5 * 97):
            small = _efe_tail(log_w[s : s + 5], log_c[s : s + 5], kl[s : s + 5], pref, renorm)
            np.testing.assert_array_equal(small, big[s : s + 5])


def test_reporters_anonymous_given_and_learned() -> None:
    from oacmab.fusion import GivenFP, LearnedFP
    from oacmab.sim.specs import ReporterSpec

    channel = ChannelSpec(
        reporters=(
            ReporterSpec(name="ann", fp_rate=0.1, share=1.0),
            ReporterSpec(name="bob", fp_rate=0.4, share=2.0),
            ReporterSpec(name="cy", fp_rate=0.8, share=1.0),
        )
    )
    agents = [
        AgentSpec.parse("aif/psda", assumed_fp_rate=0.4),  # anonymous: one assumed FP
        AgentSpec.parse("ts/psda", reporter=GivenFP()),  # each reporter's true FP
        AgentSpec.parse("ucb/psda", reporter=LearnedFP()),
        AgentSpec.parse("egreedy/naive", reporter=LearnedFP()),  # naive: nothing to learn
    ]
    seeds = _seeds(18, 3)
    _compare(channel, agents, 30, seeds)
    got = simulate_batch(SCENARIO, channel, agents, 30, seeds)[0].reports
    assert set(got["reporter"]) == {"ann", "bob", "cy"}
    learned = got[got["agent"] == "ucb/psda"]["learned_fp"]
    assert learned.notna().all() and learned.nunique() > 1


def test_a_belief_beyond_the_numerical_domain_raises_as_per_run() -> None:
    from oacmab.agent import IsotropicPrior

    agents = [AgentSpec.parse("ucb/naive", prior=IsotropicPrior(cov_scale=1e9))]
    seeds = _seeds(19, 2)
    with pytest.raises(ValueError, match="numerical domain"):
        simulate(SCENARIO, ChannelSpec(), agents, 5, seeds[0])
    with pytest.raises(ValueError, match="numerical domain"):
        simulate_batch(SCENARIO, ChannelSpec(), agents, 5, seeds)


# ------------------------------------------------------------- dynamic scenarios, forgetting
DYNAMIC_AGENTS = ("aif/none", "aif/psda", "ts/none", "ts/psda", "ucb/psda", "oracle/none")
#: (case, scenario options, forgetting rate): every kind of dynamics of oacmab.sim.dynamics
DYNAMIC_CASES: dict[str, tuple[dict[str, Any], float]] = {
    "schedule": ({"preference_schedule": ((1, 2), (7, 1), (15, 0))}, 0.0),
    "every-order": ({"preference_every": 6, "preference_order": (2, 0, 1)}, 0.0),
    "switch-steps": ({"site_switch_steps": (5, 12)}, 0.0),
    "switch-every": ({"site_switch_every": 7}, 0.0),
    "hazard": ({"site_hazard": 0.15}, 0.0),
    "drift": ({"site_drift": 0.1}, 0.0),
    "forgetting": ({}, 0.05),
    "switching-forgetting": ({"site_hazard": 0.1, "preference_every": 8}, 0.02),
}
DYNAMIC_CHANNELS = {
    "no-reports": ChannelSpec(enabled=False),
    "fp0": ChannelSpec(fp_rate=0.0),
    "fp0.3-mixtures": ChannelSpec(fp_rate=0.3),  # PSDA's beliefs become mixtures
}


def _assert_identical(ref: SimResult, got: SimResult) -> None:
    """Every column of both tables bit for bit (NaN equal to NaN), dtypes and the timeline."""
    steps_ref, steps_got = ref.steps.drop(columns="decision_seconds"), got.steps
    pd.testing.assert_frame_equal(steps_got.drop(columns="decision_seconds"), steps_ref, atol=0)
    for col in steps_ref.columns:
        np.testing.assert_array_equal(steps_got[col].to_numpy(), steps_ref[col].to_numpy())
    assert list(got.reports.columns) == list(ref.reports.columns)
    assert got.reports.dtypes.to_dict() == ref.reports.dtypes.to_dict()
    for col in ref.reports.columns:
        np.testing.assert_array_equal(got.reports[col].to_numpy(), ref.reports[col].to_numpy())
    assert ref.timeline is not None and got.timeline is not None
    np.testing.assert_array_equal(got.timeline.epoch, ref.timeline.epoch)
    np.testing.assert_array_equal(got.timeline.preferred, ref.timeline.preferred)
    assert len(got.timeline.epochs) == len(ref.timeline.epochs)
    for a, b in zip(got.timeline.epochs, ref.timeline.epochs, strict=True):
        np.testing.assert_array_equal(a.theta, b.theta)
    np.testing.assert_array_equal(got.psi, ref.psi)


def _compare_dynamic(
    scenario: ScenarioSpec,
    channel: ChannelSpec,
    agents: list[AgentSpec],
    horizon: int,
    seeds: list[np.random.SeedSequence],
) -> list[SimResult]:
    assert lockstep_unsupported(scenario, channel, agents) is None
    got = simulate_batch(scenario, channel, agents, horizon, seeds)
    for seed, res in zip(seeds, got, strict=True):
        _assert_identical(simulate(scenario, channel, agents, horizon, seed), res)
    return got


@pytest.mark.parametrize("channel_name", list(DYNAMIC_CHANNELS))
@pytest.mark.parametrize("case", list(DYNAMIC_CASES))
def test_dynamic_scenarios_and_forgetting_bit_for_bit(case: str, channel_name: str) -> None:
    options, rate = DYNAMIC_CASES[case]
    scenario = ScenarioSpec(n_sites=4, n_context=3, n_labels=3, **options)
    channel = DYNAMIC_CHANNELS[channel_name]
    agents = [AgentSpec.parse(n, forgetting=Forgetting(rate)) for n in DYNAMIC_AGENTS]
    got = _compare_dynamic(scenario, channel, agents, 24, _seeds(30, 3))
    timeline = got[0].timeline
    assert timeline is not None
    if options:  # the dynamics are really there: the preference or the sites change
        assert timeline.changes()
    if channel.enabled and channel.fp_rate > 0:  # PSDA weighed the reports (mixtures)
        gamma1 = got[0].reports.query("agent == 'aif/psda'")["gamma1"]
        assert len(gamma1) and (gamma1 < 1.0).any()


def test_dynamic_reports_on_all_sites_and_count_policies() -> None:
    # reports on every site at each downlink, drawn from the sites in force; the count-based
    # policies count the label in force from the label tallies after each switch
    scenario = ScenarioSpec(
        n_sites=4, n_context=3, n_labels=3, site_switch_every=5, preference_every=4
    )
    channel = ChannelSpec(fp_rate=0.2, report_on="all", reports_per_visit=2, downlink_interval=3)
    agents = [
        AgentSpec.parse(n, forgetting=Forgetting(0.03))
        for n in ("aif/psda", "ts/naive", "ucb/psda", "egreedy/naive", "softmax/psda", "random")
    ]
    _compare_dynamic(scenario, channel, agents, 21, _seeds(31, 3))


def test_dynamic_negative_reports_and_learned_reporters() -> None:
    from oacmab.fusion import LearnedFP
    from oacmab.sim.specs import ReporterSpec

    scenario = ScenarioSpec(n_sites=4, n_context=3, n_labels=3, site_drift=0.05, preference_every=5)
    channel = ChannelSpec(
        negative_prob=0.3,
        reporters=(ReporterSpec("ann", 0.1, 1.0), ReporterSpec("bob", 0.5, 2.0)),
    )
    agents = [
        AgentSpec.parse("aif/psda", reporter=LearnedFP(), forgetting=Forgetting(0.02)),
        AgentSpec.parse("ts/psda"),
        AgentSpec.parse("ucb/naive", forgetting=Forgetting(0.02)),
    ]
    _compare_dynamic(scenario, channel, agents, 20, _seeds(32, 2))


def test_dynamic_result_independent_of_batch_composition() -> None:
    # runs with different numbers of epochs share a batch: each is its own alone
    scenario = ScenarioSpec(n_sites=4, n_context=3, n_labels=3, site_hazard=0.2)
    agents = [AgentSpec.parse("aif/psda", forgetting=Forgetting(0.05)), AgentSpec.parse("ts")]
    seeds = _seeds(33, 4)
    together = simulate_batch(scenario, ChannelSpec(fp_rate=0.3), agents, 20, seeds)
    assert len({len(r.timeline.epochs) for r in together if r.timeline is not None}) > 1
    for i in (0, 3):
        alone = simulate_batch(scenario, ChannelSpec(fp_rate=0.3), agents, 20, seeds[i : i + 1])
        _assert_identical(together[i], alone[0])


def test_dynamic_schedule_beyond_the_horizon_raises_as_per_run() -> None:
    scenario = ScenarioSpec(n_sites=4, n_context=3, n_labels=3, site_switch_steps=(3, 40))
    agents = [AgentSpec.parse("aif")]
    with pytest.raises(ValueError, match=r"site_switch_steps\[1\]"):
        simulate(scenario, ChannelSpec(), agents, 10, _seeds(34, 1)[0])
    with pytest.raises(ValueError, match=r"site_switch_steps\[1\]"):
        simulate_batch(scenario, ChannelSpec(), agents, 10, _seeds(34, 2))


def test_forgetting_of_many_beliefs_at_once_is_each_belief_alone() -> None:
    # the batched forgetting the lockstep simulator uses: bit for bit Forgetting.apply of each
    from oacmab.agent import IsotropicPrior
    from oacmab.mixture import GaussianMixture

    rng = np.random.default_rng(35)
    d, prior = 6, IsotropicPrior(0.3, 4.0)
    beliefs = []
    for n in (1, 3, 2, 5):
        a = rng.standard_normal((n, d, d))
        covs = a @ a.transpose(0, 2, 1) + 0.1 * np.eye(d)
        beliefs.append(GaussianMixture(np.full(n, 1.0 / n), rng.standard_normal((n, d)), covs))
    forgetting = Forgetting(0.07)
    means, covs = forgetting.apply_arrays(
        np.concatenate([b.means for b in beliefs]), np.concatenate([b.covs for b in beliefs]), prior
    )
    start = 0
    for b in beliefs:
        alone = forgetting.apply(b, prior)
        stop = start + b.n_components
        np.testing.assert_array_equal(means[start:stop], alone.means)
        np.testing.assert_array_equal(covs[start:stop], alone.covs)
        start = stop
    # and the map itself: precision (1 - r) Lambda + r Lambda_0, toward mu_0 (module docstring)
    lam0 = np.eye(d) / prior.cov_scale
    for b, m, c in zip(
        beliefs,
        np.split(means, np.cumsum([1, 3, 2])),
        np.split(covs, np.cumsum([1, 3, 2])),
        strict=True,
    ):
        lam = np.linalg.inv(b.covs)
        new_lam = (1 - 0.07) * lam + 0.07 * lam0
        np.testing.assert_allclose(np.linalg.inv(c), new_lam, rtol=1e-9, atol=1e-9)
        rhs = (1 - 0.07) * np.einsum("mij,mj->mi", lam, b.means) + 0.07 * lam0 @ np.full(d, 0.3)
        np.testing.assert_allclose(np.einsum("mij,mj->mi", new_lam, m), rhs, rtol=1e-9, atol=1e-9)
