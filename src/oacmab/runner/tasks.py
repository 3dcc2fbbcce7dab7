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

    from oacmab.sim import ScenarioPlan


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
    """The tidy tables of one run (Arrow, with the scenario columns added)."""

    scenario_index: int
    run_index: int
    steps: pa.Table
    reports: pa.Table


def execute_task(task: RunTask) -> RunOutput:
    """Simulate one run and return its tables; what every worker process executes."""
    from oacmab.sim import simulate
    from oacmab.storage import reports_schema, steps_schema, tidy_table

    plan = task.plan
    result = simulate(
        plan.scenario,
        plan.channel,
        plan.agents,
        task.horizon,
        run_seed(task.root_seed, plan.seed_index, task.run_index),
    )
    columns = {**plan.columns, "run": task.run_index}
    return RunOutput(
        plan.index,
        task.run_index,
        tidy_table(result.steps, columns, steps_schema()),
        tidy_table(result.reports, columns, reports_schema()),
    )
