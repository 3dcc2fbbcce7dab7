"""What one scenario of a sweep hands the simulator: a picklable plan."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .specs import AgentSpec, ChannelSpec, ScenarioSpec


@dataclass(frozen=True)
class ScenarioPlan:
    """The simulation inputs of one scenario of a sweep; picklable.

    ``index`` is the scenario's position in the config (it names the run directories);
    ``seed_index`` is the first spawn key of its runs' seeds (the index unless the config sets
    ``seed_group``), so run r of every scenario with the same ``seed_index`` gets the same seed.
    ``columns`` are the scenario-level values added to every results row (scenario name, K, C,
    F, preferred_label, fp_rate, assumed_fp_rate, downlink_interval, report_delay).
    ``record_estimates``: also return every agent's estimation errors at t = T
    (:mod:`oacmab.sim.estimates`).
    """

    index: int
    scenario: ScenarioSpec
    channel: ChannelSpec
    agents: tuple[AgentSpec, ...]
    columns: dict[str, Any]
    seed_index: int
    record_estimates: bool = False
