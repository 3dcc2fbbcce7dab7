"""Monte Carlo runner: seeded run tasks, executors (local processes, Dask) and resumable sweeps."""

from .executors import (
    DaskExecutor,
    Executor,
    ExecutorError,
    InProcessExecutor,
    LocalExecutor,
    TaskError,
    default_workers,
    make_executor,
)
from .sweep import SweepError, SweepReport, manifest_for, plan_tasks, run_sweep
from .tasks import RunOutput, RunTask, execute_task, run_seed

__all__ = [
    "DaskExecutor",
    "Executor",
    "ExecutorError",
    "InProcessExecutor",
    "LocalExecutor",
    "RunOutput",
    "RunTask",
    "SweepError",
    "SweepReport",
    "TaskError",
    "default_workers",
    "execute_task",
    "make_executor",
    "manifest_for",
    "plan_tasks",
    "run_seed",
    "run_sweep",
]
