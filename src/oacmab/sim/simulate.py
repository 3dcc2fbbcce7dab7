"""One Monte Carlo run: every agent faces the same sites and the same outcome stream."""

from __future__ import annotations

import time
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from .._validate import FloatArray, IntArray, check_int
from ..batch import AgentModel, AgentState, Reports, steps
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


def update_seed(seed: np.random.SeedSequence, name: str) -> np.random.SeedSequence:
    """The seed of agent ``name``'s VB-IS draws in the run of ``seed`` (apart from its policy's
    and from every stream of the world)."""
    return _child(seed, 5, zlib.crc32(name.encode()))


@dataclass(frozen=True)
class World:
    """What every agent of one run faces: the sites, the channel and the common random
    numbers (outcome uniforms (T+1,), report noise, downlink steps)."""

    sites: Scenario
    channel: ChannelSpec
    noise: ChannelNoise
    u_outcome: FloatArray
    downlinks: frozenset[int]
    timeline: Timeline

    @classmethod
    def draw(
        cls,
        scenario: ScenarioSpec | Scenario | Timeline,
        channel: ChannelSpec,
        horizon: int,
        seed: np.random.SeedSequence,
    ) -> World:
        """The world of the run of ``seed``: the sites (a spec's drawn from the seed), the
        timeline, the outcome uniforms and the report noise, each from its own child seed."""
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
        for i, rep in enumerate(channel.reporters):  # error models must fit the F labels
            try:
                rep.check_labels(sites.n_labels)
            except ValueError as exc:
                raise ValueError(f"channel.reporters[{i}].{exc}") from None
        u_outcome = np.random.default_rng(_child(seed, 1)).random(horizon + 1)
        noise = ChannelNoise.draw(
            np.random.default_rng(_child(seed, 2)),
            horizon,
            sites.n_sites,
            channel.reports_per_visit,
        )
        downlinks = frozenset(downlink_steps(channel, horizon))
        return cls(sites, channel, noise, u_outcome, downlinks, timeline)

    def reading(self, t: int, site: int) -> int:
        """The label the lander reads at ``site`` in step t (1..T): the inverse-CDF draw of
        the sites in force at t with the run's outcome uniform of t (what every agent of the
        run reads there)."""
        return int(draw_label(self.timeline.label_probs(t)[site], self.u_outcome[t]))

    def reports(self, arms: IntArray, t: int) -> list[Report]:
        """The reports of the downlink after step t, given the run's arms so far (T,); each
        drawn from the sites in force at the step it refers to."""
        channel, timeline, noise = self.channel, self.timeline, self.noise
        start = t - channel.downlink_interval + 1
        visits = {s: int(arms[s - 1]) for s in range(max(start, 1), t + 1)}
        if len(timeline.epochs) == 1:
            return make_reports(channel, timeline.sites, noise, visits, t)
        if channel.report_on != "visited":
            return make_reports(channel, timeline.epochs[int(timeline.epoch[t])], noise, visits, t)
        out: list[Report] = []
        for e in dict.fromkeys(int(timeline.epoch[s]) for s in visits):
            part = {s: v for s, v in visits.items() if timeline.epoch[s] == e}
            out += make_reports(channel, timeline.epochs[e], noise, part, t)
        return out


def _run_agent(
    spec: AgentSpec,
    worlds: list[World],
    horizon: int,
    seeds: list[np.random.SeedSequence],
    record: set[int],
) -> tuple[
    list[pd.DataFrame], list[list[_ReportRow]], list[dict[int, tuple[GaussianMixture, ...]]]
]:
    """One agent spec in every run, the runs advanced together through the batch steps
    (:mod:`oacmab.batch.steps`): per run its steps table, its fused reports' rows and its
    beliefs after the steps in ``record``."""
    channel = worlds[0].channel
    n_runs = len(worlds)
    update_rngs = (  # each run's VB-IS generator, apart from its policy's
        [np.random.default_rng(update_seed(s, spec.name)) for s in seeds]
        if spec.belief.update == "vbis"
        else None
    )
    agents = [  # every run's agent as the online Agent makes and checks it
        spec.make_agent(
            w.sites.contexts,
            w.sites.n_labels,
            w.sites.preferred_label,
            channel.fp_rate,
            w.sites.psi,
            reporters=channel.reporters,
            update_rng=None if update_rngs is None else update_rngs[r],
        )
        for r, w in enumerate(worlds)
    ]
    model = agents[0].model
    state = AgentState.initial(
        model,
        np.stack([a.contexts for a in agents]),
        [a.state.priors(0) for a in agents],
        [a.preferred_label for a in agents],
        [a.reporters for a in agents],
        np.stack([w.sites.psi for w in worlds]),
        update_rngs,
    )
    declared = bool(agents[0].reporters)
    fuses = model.fusion.fuses
    psi_t = np.stack([w.timeline.psi() for w in worlds])  # (R, T+1, K)
    preferred_t = np.stack([w.timeline.preferred for w in worlds])  # (R, T+1)
    dynamic = not all(w.timeline.is_constant for w in worlds)
    moving = any(  # contexts that drift (oacmab.sim.dynamics): the agents see each step's
        not np.array_equal(e.x_common, w.sites.x_common) for w in worlds for e in w.timeline.epochs
    )
    u_outcome = np.stack([w.u_outcome for w in worlds])  # (R, T+1)
    probs = np.stack([w.sites.label_probs for w in worlds])  # (R, K, F), dynamic: per step
    rngs = [np.random.default_rng(agent_seed(s, spec.name)) for s in seeds]
    arms = np.empty((n_runs, horizon), dtype=np.int64)
    labels = np.empty((n_runs, horizon), dtype=np.int64)
    seconds = np.empty(horizon)
    pending: dict[int, list[tuple[int, Report]]] = {}
    rows: list[list[_ReportRow]] = [[] for _ in worlds]
    kept: list[dict[int, tuple[GaussianMixture, ...]]] = [{} for _ in worlds]
    runs = np.arange(n_runs)
    if 0 in record:
        for r in range(n_runs):
            kept[r][0] = state.beliefs.row(r)
    for t in range(1, horizon + 1):
        if dynamic:  # what is in force at step t (oacmab.sim.dynamics)
            change = np.flatnonzero(preferred_t[:, t] != state.preferred_label)
            if change.size:
                state = steps.set_preference(model, state, change, preferred_t[change, t])
            state = state.replace(true_psi=psi_t[:, t])
            probs = np.stack([w.timeline.label_probs(t) for w in worlds])
            if moving:
                state = state.replace(contexts=np.stack([w.timeline.contexts(t) for w in worlds]))
        tic = time.perf_counter()
        sites, _ = steps.decide(model, state, rngs)
        seconds[t - 1] = (time.perf_counter() - tic) / n_runs
        label = draw_label(probs[runs, sites], u_outcome[:, t])
        state, _ = steps.observe(model, state, sites, label)
        arms[:, t - 1], labels[:, t - 1] = sites, label
        if fuses and t in worlds[0].downlinks:
            for r, w in enumerate(worlds):
                for rep in w.reports(arms[r], t):
                    pending.setdefault(rep.step_arrive, []).append((r, rep))
        due = pending.pop(t, [])
        while due:  # one report of each run at a time, each run's in their order
            first: dict[int, int] = {}
            for i, (r, _) in enumerate(due):
                first.setdefault(r, i)
            now = [due[i] for i in first.values()]
            due = [item for i, item in enumerate(due) if i not in set(first.values())]
            state = _fuse(model, state, spec.name, now, declared, rows, worlds if moving else None)
        if t in record:
            for r in range(n_runs):
                kept[r][t] = state.beliefs.row(r)
    frames = []
    t_col = np.arange(1, horizon + 1, dtype=np.int64)
    for r in range(n_runs):
        frames.append(
            pd.DataFrame(
                {
                    "agent": spec.name,
                    "t": t_col,
                    "arm": arms[r],
                    "label": labels[r],
                    "reward": (labels[r] == preferred_t[r, 1:]).astype(np.int64),
                    "regret": np.cumsum(psi_t[r, 1:].max(axis=1) - psi_t[r, t_col, arms[r]]),
                    "decision_seconds": seconds,
                }
            )
        )
    return frames, rows, kept


def _fuse(
    model: AgentModel,
    state: AgentState,
    name: str,
    due: list[tuple[int, Report]],
    declared: bool,
    rows: list[list[_ReportRow]],
    worlds: list[World] | None = None,
) -> AgentState:
    """Reports of distinct runs fused together; their rows appended to ``rows[run]``. With
    ``worlds`` (contexts that drift) each report is fused under the context of its site at the
    step it refers to."""
    contexts = None
    if worlds is not None:
        contexts = np.stack([worlds[r].timeline.contexts(rep.step_ref)[rep.site] for r, rep in due])
    reports = Reports(
        runs=np.array([r for r, _ in due], dtype=np.int64),
        sites=np.array([rep.site for _, rep in due], dtype=np.int64),
        labels=[rep.label for _, rep in due],
        negative=np.array([rep.negative for _, rep in due], dtype=bool),
        reporters=[rep.reporter for _, rep in due] if declared else None,
        contexts=contexts,
    )
    state, infos = steps.fuse(model, state, reports)
    for (r, rep), info in zip(due, infos, strict=True):
        learned = state.reporters[r][rep.reporter].fp_rate_estimate() if declared else float("nan")
        gamma1 = np.nan if info.gamma1 is None else info.gamma1
        rows[r].append(
            (
                name,
                rep.site,
                rep.step_ref,
                rep.step_arrive,
                rep.label,
                rep.correct,
                gamma1,
                rep.reporter,
                rep.negative,
                learned,
            )
        )
    return state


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
    reading and any reports fused at its end; 0 means the prior). :func:`simulate_batch` of
    one seed.
    """
    if not isinstance(seed, np.random.SeedSequence):
        raise TypeError(f"seed must be a numpy.random.SeedSequence, got {type(seed).__name__}")
    return simulate_batch(scenario, channel, agents, horizon, [seed], record_beliefs)[0]


def simulate_batch(
    scenario: ScenarioSpec | Scenario | Timeline,
    channel: ChannelSpec,
    agents: Sequence[AgentSpec],
    horizon: int,
    seeds: Sequence[np.random.SeedSequence],
    record_beliefs: Sequence[int] = (),
) -> list[SimResult]:
    """:func:`simulate` of every seed, the runs advanced together: at each step one batched
    decision and one batched belief update per agent serve all of them
    (:mod:`oacmab.batch.steps`). Each run's world and generators come from its own seed and
    every belief gets the same bits whatever else shares the batch, so a run's result does not
    depend on which runs share its batch; only ``decision_seconds`` is shared: the batched
    decision's wall time divided by the number of runs."""
    horizon = check_int(horizon, "horizon", minimum=1)
    seeds = list(seeds)
    for s in seeds:
        if not isinstance(s, np.random.SeedSequence):
            raise TypeError(f"seeds must be numpy.random.SeedSequence, got {type(s).__name__}")
    names = [a.name for a in agents]
    if len(set(names)) != len(names):
        raise ValueError(f"agents must have distinct names, got {names}")
    record = {check_int(t, "record_beliefs[]", minimum=0) for t in record_beliefs}
    if not seeds:
        return []
    worlds = [World.draw(scenario, channel, horizon, s) for s in seeds]
    step_frames: list[list[pd.DataFrame]] = [[] for _ in seeds]
    report_rows: list[list[_ReportRow]] = [[] for _ in seeds]
    beliefs: list[dict[str, dict[int, tuple[GaussianMixture, ...]]]] = [{} for _ in seeds]
    for spec in agents:
        frames, rows, kept = _run_agent(spec, worlds, horizon, seeds, record)
        for r in range(len(seeds)):
            step_frames[r].append(frames[r])
            report_rows[r] += rows[r]
            if record:
                beliefs[r][spec.name] = kept[r]
    return [
        _result(w, f, rows, b)
        for w, f, rows, b in zip(worlds, step_frames, report_rows, beliefs, strict=True)
    ]


def _result(
    world: World,
    step_frames: list[pd.DataFrame],
    report_rows: list[_ReportRow],
    beliefs: dict[str, dict[int, tuple[GaussianMixture, ...]]],
) -> SimResult:
    steps_table = (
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
    sites = world.sites
    return SimResult(
        steps=steps_table,
        reports=reports,
        psi=sites.psi,
        scenario=sites,
        beliefs=beliefs,
        timeline=world.timeline,
    )
