"""One Monte Carlo run: every agent faces the same sites and the same outcome stream."""

from __future__ import annotations

import time
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from .._validate import FloatArray, check_int
from ..fusion import NoFusion
from ..mixture import GaussianMixture
from .channel import ChannelNoise, Report, downlink_steps, draw_label, make_reports
from .dynamics import Timeline, dynamics_rng, is_dynamic, make_timeline
from .scenario import Scenario, sample_scenario
from .specs import AgentSpec, ChannelSpec, ScenarioSpec

STEP_COLUMNS = ["agent", "t", "arm", "label", "reward", "regret", "decision_seconds"]
REPORT_COLUMNS = [
    "agent",
    "site",
    "step_ref",
    "step_arrive",
    "label",
    "correct",
    "gamma1",
    "reporter",
    "negative",
    "learned_fp",
]
_ReportRow = tuple[str, int, int, int, int, bool, float, str, bool, float]


@dataclass(frozen=True)
class SimResult:
    """Tables of one run.

    Attributes
    ----------
    steps
        one row per (agent, t): agent, t (1..T), arm, label, reward (0/1: the label is the
        preferred label in force at t), regret (cumulative pseudo-regret, eq. 2, against the
        preference and the sites in force at each step), decision_seconds.
    reports
        one row per report delivered to an agent that fuses reports: agent, site,
        step_ref, step_arrive, label, correct, gamma1 (NaN unless fusion is PSDA), reporter
        ("" for the anonymous source), negative (the report says the site does not show
        ``label``), learned_fp (the FP the agent assumes for that reporter's next report,
        after this one; NaN when the agent declares no reporters).
    psi
        (K,) true :math:`\\psi_k` (of step 1).
    scenario
        the sites of the run (of step 1).
    beliefs
        {agent: {t: the K site beliefs after step t}} for the steps asked for in
        ``record_beliefs`` (empty otherwise).
    """

    steps: pd.DataFrame
    reports: pd.DataFrame
    psi: FloatArray
    scenario: Scenario
    beliefs: dict[str, dict[int, tuple[GaussianMixture, ...]]] = field(default_factory=dict)
    timeline: Timeline | None = None


def _child(seed: np.random.SeedSequence, *key: int) -> np.random.SeedSequence:
    """A child seed that depends only on ``seed`` and ``key`` (not on spawn history)."""
    return np.random.SeedSequence(seed.entropy, spawn_key=(*seed.spawn_key, *key))


def agent_seed(seed: np.random.SeedSequence, name: str) -> np.random.SeedSequence:
    """The policy seed of agent ``name``: stable, so adding agents changes no other agent."""
    return _child(seed, 3, zlib.crc32(name.encode()))


@dataclass(frozen=True)
class _World:
    """What every agent of one run faces: the sites, the channel and the common random
    numbers (outcome uniforms (T+1,), report noise, downlink steps)."""

    sites: Scenario
    channel: ChannelSpec
    noise: ChannelNoise
    u_outcome: FloatArray
    downlinks: frozenset[int]
    timeline: Timeline


def _run_agent(
    spec: AgentSpec,
    world: _World,
    horizon: int,
    seed: np.random.SeedSequence,
    record: set[int],
    kept: dict[int, tuple[GaussianMixture, ...]],
    report_rows: list[_ReportRow],
) -> pd.DataFrame:
    """One agent's run: its steps table; its fused reports appended to ``report_rows`` and
    its beliefs after the steps in ``record`` put in ``kept``."""
    sites, channel = world.sites, world.channel
    probs, psi = sites.label_probs, sites.psi
    agent = spec.make_agent(
        sites.contexts,
        sites.n_labels,
        sites.preferred_label,
        channel.fp_rate,
        psi,
        reporters=channel.reporters,
    )
    declared = bool(agent.reporters)
    fuses = not isinstance(spec.fusion, NoFusion)
    timeline = world.timeline
    static = timeline.is_constant
    psi_t = timeline.psi()
    rng = np.random.default_rng(agent_seed(seed, spec.name))
    arms = np.empty(horizon, dtype=np.int64)
    labels = np.empty(horizon, dtype=np.int64)
    seconds = np.empty(horizon)
    visits: dict[int, int] = {}
    pending: dict[int, list[Report]] = {}
    if 0 in record:
        kept[0] = agent.beliefs
    for t in range(1, horizon + 1):
        if not static:  # what is in force at step t (oacmab.sim.dynamics)
            if timeline.preferred[t] != agent.preferred_label:
                agent.set_preference(int(timeline.preferred[t]))
            agent.true_psi = psi_t[t]
            probs = timeline.label_probs(t)
        tic = time.perf_counter()
        site = agent.select(rng)
        seconds[t - 1] = time.perf_counter() - tic
        label = draw_label(probs[site], world.u_outcome[t])
        agent.observe(site, label)
        arms[t - 1], labels[t - 1] = site, label
        visits[t] = site
        if t in world.downlinks:
            for rep in _reports(channel, timeline, world.noise, visits, t):
                pending.setdefault(rep.step_arrive, []).append(rep)
        for rep in pending.pop(t, []):
            if not fuses:
                continue
            reporter = rep.reporter if declared else None
            info = agent.report(rep.site, rep.label, reporter=reporter, negative=rep.negative)
            learned = (
                agent.reporters[rep.reporter].fp_rate_estimate() if reporter is not None else np.nan
            )
            report_rows.append(
                (
                    spec.name,
                    rep.site,
                    rep.step_ref,
                    rep.step_arrive,
                    rep.label,
                    rep.correct,
                    np.nan if info.gamma1 is None else info.gamma1,
                    rep.reporter,
                    rep.negative,
                    learned,
                )
            )
        if t in record:
            kept[t] = agent.beliefs
    return pd.DataFrame(
        {
            "agent": spec.name,
            "t": np.arange(1, horizon + 1, dtype=np.int64),
            "arm": arms,
            "label": labels,
            "reward": (labels == timeline.preferred[1:]).astype(np.int64),
            "regret": np.cumsum(psi_t[1:].max(axis=1) - psi_t[np.arange(1, horizon + 1), arms]),
            "decision_seconds": seconds,
        }
    )


def _reports(
    channel: ChannelSpec,
    timeline: Timeline,
    noise: ChannelNoise,
    visits: dict[int, int],
    t: int,
) -> list[Report]:
    """The reports of the downlink after step t; each drawn from the sites in force at the
    step it refers to."""
    if len(timeline.epochs) == 1:
        return make_reports(channel, timeline.sites, noise, visits, t)
    if channel.report_on != "visited":
        return make_reports(channel, timeline.epochs[int(timeline.epoch[t])], noise, visits, t)
    steps = [s for s in range(t - channel.downlink_interval + 1, t + 1) if s in visits]
    out: list[Report] = []
    for e in dict.fromkeys(int(timeline.epoch[s]) for s in steps):
        part = {s: visits[s] for s in steps if timeline.epoch[s] == e}
        out += make_reports(channel, timeline.epochs[e], noise, part, t)
    return out


def simulate(
    scenario: ScenarioSpec | Scenario | Timeline,
    channel: ChannelSpec,
    agents: Sequence[AgentSpec],
    horizon: int,
    seed: np.random.SeedSequence,
    record_beliefs: Sequence[int] = (),
) -> SimResult:
    """Run every agent for ``horizon`` steps against one draw of the sites.

    Common random numbers: the sites (from ``scenario``: a spec, a fixed Scenario, or a
    :class:`~oacmab.sim.dynamics.Timeline` of preferences and sites per step), the
    outcome uniforms of each step and the report noise are drawn once from ``seed``; agent i's
    policy randomness comes from :func:`agent_seed`. The result depends only on the arguments.
    ``record_beliefs``: steps after which every agent's beliefs are kept (after that step's
    reading and any reports fused at its end; 0 means the prior).
    """
    horizon = check_int(horizon, "horizon", minimum=1)
    if not isinstance(seed, np.random.SeedSequence):
        raise TypeError(f"seed must be a numpy.random.SeedSequence, got {type(seed).__name__}")
    names = [a.name for a in agents]
    if len(set(names)) != len(names):
        raise ValueError(f"agents must have distinct names, got {names}")
    if isinstance(scenario, ScenarioSpec):
        sites = sample_scenario(np.random.default_rng(_child(seed, 0)), scenario)
        timeline = (
            make_timeline(scenario, sites, horizon, dynamics_rng(seed))
            if is_dynamic(scenario)
            else Timeline.constant(sites, horizon)
        )
    elif isinstance(scenario, Timeline):
        if scenario.horizon != horizon:
            raise ValueError(f"the timeline has T = {scenario.horizon}, horizon = {horizon}")
        timeline, sites = scenario, scenario.sites
    else:
        sites = scenario
        timeline = Timeline.constant(sites, horizon)
    u_outcome = np.random.default_rng(_child(seed, 1)).random(horizon + 1)
    noise = ChannelNoise.draw(
        np.random.default_rng(_child(seed, 2)), horizon, sites.n_sites, channel.reports_per_visit
    )
    psi = sites.psi
    downlinks = frozenset(downlink_steps(channel, horizon))

    record = {check_int(t, "record_beliefs[]", minimum=0) for t in record_beliefs}
    world = _World(sites, channel, noise, u_outcome, downlinks, timeline)
    beliefs: dict[str, dict[int, tuple[GaussianMixture, ...]]] = {}
    step_frames = []
    report_rows: list[_ReportRow] = []
    for spec in agents:
        kept: dict[int, tuple[GaussianMixture, ...]] = {}
        step_frames.append(_run_agent(spec, world, horizon, seed, record, kept, report_rows))
        if record:
            beliefs[spec.name] = kept
    steps = (
        pd.concat(step_frames, ignore_index=True)
        if step_frames
        else pd.DataFrame({c: [] for c in STEP_COLUMNS})
    )
    reports = pd.DataFrame.from_records(report_rows, columns=REPORT_COLUMNS)
    reports = reports.astype(
        {
            "site": "int64",
            "step_ref": "int64",
            "step_arrive": "int64",
            "label": "int64",
            "correct": "bool",
            "gamma1": "float64",
            "reporter": "str",
            "negative": "bool",
            "learned_fp": "float64",
        }
    )
    return SimResult(
        steps=steps, reports=reports, psi=psi, scenario=sites, beliefs=beliefs, timeline=timeline
    )
