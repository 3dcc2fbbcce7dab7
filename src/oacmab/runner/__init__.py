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
from .resources import MemoryLimitError, estimate_peak_memory
from .sweep import (
    SweepError,
    SweepReport,
    adopt,
    iter_tasks,
    manifest_for,
    plan_tasks,
    run_sweep,
)
from .tasks import RunOutput, RunTask, execute_task, run_seed

__all__ = [
    "DaskExecutor",
    "Executor",
    "ExecutorError",
    "InProcessExecutor",
    "LocalExecutor",
    "MemoryLimitError",
    "RunOutput",
    "RunTask",
    "SweepError",
    "SweepReport",
    "TaskError",
    "adopt",
    "default_workers",
    "estimate_peak_memory",
    "execute_task",
    "iter_tasks",
    "make_executor",
    "manifest_for",
    "plan_tasks",
    "run_seed",
    "run_sweep",
]
