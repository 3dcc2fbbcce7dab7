"""One Monte Carlo run as a picklable task, and its seed.

A task is ``(scenario_index, run_index)`` plus the simulation inputs; its seed depends only on
``(root_seed, seed_index, run_index)`` (``seed_index`` is the scenario index unless the config
groups scenarios for common random numbers), so a sweep's results do not depend on the executor,
the number of workers or the order runs finish.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover - typing only
    import pyarrow as pa

    from oacmab.sim import ScenarioPlan, SimResult


def run_seed(root_seed: int, scenario_index: int, run_index: int) -> np.random.SeedSequence:
    """``SeedSequence(root_seed, spawn_key=(scenario_index, run_index))``: the seed of one run."""
    return np.random.SeedSequence(root_seed, spawn_key=(scenario_index, run_index))


@dataclass(frozen=True)
class RunTask:
    """Everything a worker needs for run ``run_index`` of scenario ``plan.index``."""

    plan: ScenarioPlan
    run_index: int
    horizon: int
    root_seed: int

    @property
    def key(self) -> tuple[int, int]:
        """``(scenario_index, run_index)``."""
        return (self.plan.index, self.run_index)


@dataclass(frozen=True)
class RunOutput:
    """The tidy tables of one run (Arrow, with the scenario columns added); ``estimates``
    only when the plan records them."""

    scenario_index: int
    run_index: int
    steps: pa.Table
    reports: pa.Table
    estimates: pa.Table | None = None


def recorded_steps(plan: ScenarioPlan, horizon: int) -> list[int]:
    """The steps whose beliefs a run of ``plan`` keeps: T when it records estimates."""
    return [horizon] if plan.record_estimates else []


def run_output(plan: ScenarioPlan, run_index: int, result: SimResult, horizon: int) -> RunOutput:
    """The tables of run ``run_index`` of ``plan`` from its simulation ``result`` (which holds
    the beliefs of :func:`recorded_steps`)."""
    from oacmab.sim.estimates import estimates_table
    from oacmab.storage import estimates_schema, reports_schema, steps_schema, tidy_table

    columns = {**plan.columns, "run": run_index}
    estimates = None
    if plan.record_estimates:
        estimates = tidy_table(estimates_table(result, horizon), columns, estimates_schema())
    return RunOutput(
        plan.index,
        run_index,
        tidy_table(result.steps, columns, steps_schema()),
        tidy_table(result.reports, columns, reports_schema()),
        estimates,
    )


def execute_task(task: RunTask) -> RunOutput:
    """Simulate one run and return its tables; what every worker process executes."""
    from oacmab.sim import simulate

    plan = task.plan
    result = simulate(
        plan.scenario,
        plan.channel,
        plan.agents,
        task.horizon,
        run_seed(task.root_seed, plan.seed_index, task.run_index),
        record_beliefs=recorded_steps(plan, task.horizon),
    )
    return run_output(plan, task.run_index, result, task.horizon)
