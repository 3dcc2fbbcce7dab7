"""The lockstep simulator gives the per-run simulator's results, run by run.

``simulate_batch`` advances R runs together with one batched solve per step; every policy and
fusion rule, with and without reports, must give exactly the arms, labels and rewards of
``simulate`` for the same seeds, regret and gamma1 within 1e-9 (they are in fact bit for bit
equal: every reduction runs on arrays of the per-run shape).
"""

from __future__ import annotations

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


def test_unsupported_features_fall_back_to_per_run() -> None:
    channel = ChannelSpec(fp_rate=0.2, negative_prob=0.5)
    agents = [AgentSpec.parse("aif/psda"), AgentSpec.parse("ts/naive")]
    reason = lockstep_unsupported(SCENARIO, channel, agents)
    assert reason is not None and "negative_prob" in reason
    seeds = _seeds(17, 2)
    got = simulate_batch(SCENARIO, channel, agents, 15, seeds)
    for seed, res in zip(seeds, got, strict=True):
        ref = simulate(SCENARIO, channel, agents, 15, seed)
        pd.testing.assert_frame_equal(
            res.steps.drop(columns="decision_seconds"), ref.steps.drop(columns="decision_seconds")
        )
        pd.testing.assert_frame_equal(res.reports, ref.reports)
    forgetting = [AgentSpec.parse("aif/psda", forgetting=Forgetting(0.1))]
    assert "forgetting" in str(lockstep_unsupported(SCENARIO, ChannelSpec(), forgetting))
    dynamic = ScenarioSpec(n_sites=4, n_context=3, n_labels=3, preference_every=5)
    assert lockstep_unsupported(dynamic, ChannelSpec(), agents) is not None
    assert lockstep_unsupported(SCENARIO, ChannelSpec(), agents, record_beliefs=(1,)) is not None


def test_bad_seeds() -> None:
    with pytest.raises(TypeError, match="SeedSequence"):
        simulate_batch(SCENARIO, ChannelSpec(), [AgentSpec.parse("aif")], 5, [1, 2])  # type: ignore[list-item]
    assert simulate_batch(SCENARIO, ChannelSpec(), [AgentSpec.parse("aif")], 5, []) == []
