"""Batches of runs: the runs of one scenario shipped and simulated together.

A :class:`BatchTask` is ``(scenario, runs)``; a worker simulates its runs with
:func:`oacmab.sim.simulate_batch` (one batched solve per step for all of them) and
returns one :class:`~oacmab.runner.tasks.RunOutput` per run, each exactly what
:func:`~oacmab.runner.tasks.execute_task` returns for that run (the seeds depend only on
``(root_seed, seed_index, run_index)`` and a run's results do not depend on which runs
share a batch). The sweep writes every run of a batch as it writes a single run: its own
directory, atomically; a batch killed before its runs are written is computed again.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from itertools import groupby
from typing import TYPE_CHECKING, Any

from .tasks import RunOutput, RunTask, recorded_steps, run_output, run_seed

if TYPE_CHECKING:  # pragma: no cover - typing only
    from oacmab.sim import ScenarioPlan

    from .executors import Executor

#: Runs per batch at most (memory: about 0.2 MB per run of T = 1000 with two agents).
MAX_BATCH = 100
#: ``auto`` ships single runs when the sweep has fewer agent-steps than this: batching gains
#: little there (a few seconds of work), and single runs keep the finest granularity for kills
#: and write failures. Above it batching pays even at K = 15, F = 12, where a run-by-run
#: agent-step costs several milliseconds (the site-transitions study: 30 000 agent-steps).
AUTO_MIN_AGENT_STEPS = 10_000


@dataclass(frozen=True)
class BatchTask:
    """Runs ``run_indices`` (ascending) of scenario ``plan.index``."""

    plan: ScenarioPlan
    run_indices: tuple[int, ...]
    horizon: int
    root_seed: int

    @property
    def key(self) -> tuple[int, int]:
        """``(scenario_index, first run_index)``."""
        return (self.plan.index, self.run_indices[0])

    @property
    def keys(self) -> list[tuple[int, int]]:
        return [(self.plan.index, r) for r in self.run_indices]


def execute_batch(batch: BatchTask) -> list[RunOutput]:
    """Simulate the runs of ``batch`` together; one output per run, in run order."""
    from oacmab.sim import simulate_batch

    plan = batch.plan
    seeds = [run_seed(batch.root_seed, plan.seed_index, r) for r in batch.run_indices]
    results = simulate_batch(
        plan.scenario,
        plan.channel,
        plan.agents,
        batch.horizon,
        seeds,
        record_beliefs=recorded_steps(plan, batch.horizon),
    )
    return [
        run_output(plan, r, result, batch.horizon)
        for r, result in zip(batch.run_indices, results, strict=True)
    ]


def batches(tasks: Iterable[RunTask], size: int) -> Iterator[BatchTask]:
    """Consecutive tasks of one scenario grouped by up to ``size``, lazily."""
    for _, group in groupby(tasks, key=lambda task: task.plan.index):
        chunk: list[RunTask] = []
        for task in group:
            chunk.append(task)
            if len(chunk) == size:
                yield _batch(chunk)
                chunk = []
        if chunk:
            yield _batch(chunk)


def _batch(chunk: list[RunTask]) -> BatchTask:
    first = chunk[0]
    return BatchTask(first.plan, tuple(t.run_index for t in chunk), first.horizon, first.root_seed)


def resolve_batch_size(
    batch_size: int | str | None, config: Any, remaining: int, workers: int
) -> int:
    """Runs per task: an integer >= 1 as given; ``"auto"`` (or None): single runs for a sweep
    of fewer than :data:`AUTO_MIN_AGENT_STEPS` agent-steps, else about half of each worker's
    share of the remaining runs (at least two batches per worker, for balance and progress),
    at most :data:`MAX_BATCH` and at most the runs of a scenario."""
    if batch_size is None or batch_size == "auto":
        runs = int(config.runs)
        agent_steps = remaining * int(config.horizon) * len(config.agents)
        if agent_steps < AUTO_MIN_AGENT_STEPS or remaining <= 1:
            return 1
        share = math.ceil(remaining / (2 * max(workers, 1)))
        return max(1, min(MAX_BATCH, runs, share))
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"batch_size must be an integer >= 1 or 'auto', got {batch_size!r}")
    return batch_size


def imap_batches(
    executor: Executor, tasks: Iterable[RunTask], batch_size: int
) -> Iterator[tuple[BatchTask, RunOutput]]:
    """``(batch, output)`` for every run of ``tasks``, the tasks shipped in batches of up to
    ``batch_size`` runs of one scenario, as batches finish."""
    for batch, outputs in executor.imap_unordered(execute_batch, batches(tasks, batch_size)):
        for output in outputs:
            yield batch, output
