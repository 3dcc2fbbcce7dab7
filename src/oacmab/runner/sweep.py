"""A crash-safe, resumable Monte Carlo sweep into a results directory.

:func:`run_sweep` takes a validated config and a directory. It

1. takes an exclusive lock on the directory (one sweep writes at a time);
2. writes ``manifest.json`` (the normalised config, its hash, the package version, the root
   seed, the creation time), or, when one exists, refuses the directory unless its config hash
   is the same (results of different configs are never mixed);
3. removes the temporary directories a killed sweep left, lists the finished runs and skips them;
4. sends the remaining runs to the executor and writes each finished run atomically from this
   (the main) process as it arrives, in whatever order.

Killing the process at any moment loses at most the runs in flight; running the same command
again resumes. Seeds depend only on ``(root_seed, scenario_index, run_index)``.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from oacmab.config import ExperimentConfig, config_hash
from oacmab.storage import (
    MANIFEST,
    TMP_PREFIX,
    ResultsError,
    clean_temporary,
    finished_runs,
    read_manifest,
    run_dir_name,
    write_json_atomic,
    write_run,
)

from ..errors import UserError
from .executors import Executor, default_workers, make_executor
from .tasks import RunOutput, RunTask, execute_task

LOCK = ".oacmab.lock"
#: Version of the results layout written in the manifest.
FORMAT_VERSION = 1
SEEDING = "SeedSequence(root_seed, spawn_key=(scenario_index, run_index))"


class SweepError(UserError):
    """The output directory cannot be used (other config, not empty, locked); one line."""


@dataclass(frozen=True)
class SweepReport:
    """What a sweep did: runs in total, already finished before it, newly computed, seconds."""

    directory: Path
    total: int
    skipped: int
    completed: int
    seconds: float

    def line(self) -> str:
        """One line for the terminal."""
        rate = self.completed / self.seconds if self.seconds > 0 and self.completed else 0.0
        done = self.skipped + self.completed
        return (
            f"{done}/{self.total} runs finished in {self.directory} "
            f"({self.completed} new, {self.skipped} already there) in {self.seconds:.1f} s"
            + (f", {rate:.2f} runs/s" if self.completed else "")
        )


def manifest_for(config: ExperimentConfig) -> dict[str, Any]:
    """The manifest of a results directory for ``config``."""
    from oacmab import __version__

    return {
        "format_version": FORMAT_VERSION,
        "config_hash": config_hash(config),
        "oacmab_version": __version__,
        "root_seed": config.root_seed,
        "seeding": SEEDING,
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "scenarios": [config.scenario_name(i) for i in range(len(config.scenarios))],
        "agents": list(config.agents),
        "config": config.normalised(),
    }


def _first_difference(a: Any, b: Any, path: str = "") -> str | None:
    """The first key path where two JSON values differ, as ``path: a vs b``."""
    if isinstance(a, dict) and isinstance(b, dict):
        for key in list(a) + [k for k in b if k not in a]:
            sub = f"{path}.{key}" if path else str(key)
            if key not in a or key not in b:
                return f"{sub}: {'absent' if key not in a else a[key]!r} vs " + (
                    "absent" if key not in b else repr(b[key])
                )
            found = _first_difference(a[key], b[key], sub)
            if found:
                return found
        return None
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return f"{path}: {len(a)} entries vs {len(b)}"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            found = _first_difference(x, y, f"{path}[{i}]")
            if found:
                return found
        return None
    return None if a == b else f"{path}: {a!r} vs {b!r}"


@contextlib.contextmanager
def _locked(directory: Path) -> Iterator[None]:
    """An exclusive advisory lock on ``directory`` (released on exit, also when killed)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: no locking
        yield
        return
    fh = open(directory / LOCK, "a+")
    try:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise SweepError(
                f"{directory}: another oacmab sweep is writing to this directory"
            ) from None
        yield
    finally:
        fh.close()


def prepare_directory(directory: Path, config: ExperimentConfig) -> dict[str, Any]:
    """Create or check ``directory`` for ``config`` (call with the lock held); its manifest."""
    manifest_path = directory / MANIFEST
    if manifest_path.exists():
        try:
            existing = read_manifest(directory)
        except ResultsError as exc:
            raise SweepError(str(exc)) from None
        wanted = config_hash(config)
        if existing["config_hash"] != wanted:
            diff = _first_difference(config.normalised(), existing.get("config", {}))
            raise SweepError(
                f"{directory} holds results of a different config"
                + (f" ({diff}: this config vs the directory's)" if diff else "")
                + "; use another --out directory"
            )
        return existing
    others = [
        p.name for p in directory.iterdir() if p.name != LOCK and not p.name.startswith(TMP_PREFIX)
    ]
    if others:
        raise SweepError(
            f"{directory} is not empty and holds no {MANIFEST} (found {sorted(others)[0]!r}); "
            "use a new or empty --out directory"
        )
    manifest = manifest_for(config)
    write_json_atomic(manifest_path, manifest)
    return manifest


def plan_tasks(config: ExperimentConfig, done: set[tuple[int, int]] | None = None) -> list[RunTask]:
    """Every run of ``config`` not in ``done``, scenario-major."""
    done = done or set()
    tasks = []
    for s in range(len(config.scenarios)):
        plan = config.plan(s)
        for r in range(config.runs):
            if (s, r) not in done:
                tasks.append(RunTask(plan, r, config.horizon, config.root_seed))
    return tasks


def _progress(total: int, initial: int, enabled: bool | None, stream: IO[str]) -> Any:
    from tqdm import tqdm

    show = stream.isatty() if enabled is None else enabled
    return tqdm(
        total=total,
        initial=initial,
        unit="run",
        desc="runs",
        file=stream,
        disable=not show,
        dynamic_ncols=True,
        smoothing=0.1,
    )


def run_sweep(
    config: ExperimentConfig,
    directory: str | Path,
    executor: Executor | None = None,
    *,
    workers: int | None = None,
    progress: bool | None = None,
    stream: IO[str] | None = None,
    on_run: Callable[[RunOutput, Path], None] | None = None,
) -> SweepReport:
    """Run every unfinished run of ``config`` into ``directory``; see the module docstring.

    ``executor`` defaults to local processes (``workers``, default: the core count; one worker
    runs in this process). ``progress``: show a tqdm bar on ``stream`` (default stderr); None
    shows it only on a terminal. ``on_run`` is called after each run is written.
    """
    stream = sys.stderr if stream is None else stream
    directory = Path(directory)
    if directory.exists() and not directory.is_dir():
        raise SweepError(f"{directory}: exists and is not a directory")
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SweepError(f"{directory}: cannot create the output directory: {exc}") from None
    start = time.perf_counter()
    with _locked(directory):
        prepare_directory(directory, config)
        clean_temporary(directory)
        done = set(finished_runs(directory))
        tasks = plan_tasks(config, done)
        total = len(config.scenarios) * config.runs
        skipped = total - len(tasks)
        completed = 0
        if tasks:
            if executor is None:
                n_workers = min(workers or default_workers(), len(tasks))
                executor = make_executor("local", workers=n_workers)
            bar = _progress(total, skipped, progress, stream)
            try:
                with executor:
                    for _task, output in executor.imap_unordered(execute_task, tasks):
                        path = write_run(
                            directory,
                            output.scenario_index,
                            output.run_index,
                            output.steps,
                            output.reports,
                        )
                        completed += 1
                        bar.update(1)
                        if on_run is not None:
                            on_run(output, path)
            finally:
                bar.close()
    return SweepReport(directory, total, skipped, completed, time.perf_counter() - start)


__all__ = [
    "FORMAT_VERSION",
    "SweepError",
    "SweepReport",
    "manifest_for",
    "plan_tasks",
    "prepare_directory",
    "run_dir_name",
    "run_sweep",
]
