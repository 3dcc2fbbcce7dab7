"""A crash-safe, resumable, growable Monte Carlo sweep into a results directory.

:func:`run_sweep` takes a validated config and a directory. It

1. takes an exclusive lock on the directory (``filelock``; one sweep writes at a time) and
   checks that it can write there before computing anything;
2. writes ``manifest.json`` (the normalised config, its hash, the package version, the root
   seed, the creation time), or, when one exists, checks the config against it: the same
   config resumes; more runs or scenarios appended at the end grow the sweep (the manifest
   records the new config); anything else that would change finished runs is refused with the
   first differing field;
3. removes the temporary directories a killed sweep left, checks every finished run against its
   integrity record (footer, schema, rows, size and SHA-256), moves damaged and stray ones to
   ``DIR/quarantine/`` and computes them again;
4. estimates the sweep's peak memory and refuses it above the limit;
5. sends the remaining runs (a lazy generator) to the executor and writes each finished run
   atomically from this (the main) process as it arrives, in whatever order.

Killing the process at any moment loses at most the runs in flight; running the same command
again resumes. Seeds depend only on ``(root_seed, seed_index, run_index)``, so a recomputed or
added run has exactly the rows it would have had in one uninterrupted sweep.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import os
import shutil
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from oacmab.atomic import atomic_directory, storage_error, umask
from oacmab.storage import (
    MANIFEST,
    QUARANTINE,
    RUNS,
    TMP_PREFIX,
    ResultsError,
    clean_temporary,
    ensure_runs_directory,
    quarantine,
    read_manifest,
    required_files,
    run_dir_name,
    scan_runs,
    write_manifest,
    write_run,
)

from ..errors import StorageError, UserError
from .batch import imap_batches, resolve_batch_size
from .executors import Executor, default_workers, make_executor
from .resources import check_memory, default_memory_limit
from .tasks import RunOutput, RunTask, execute_task

LOCK = ".oacmab.lock"
#: Version of the results layout written in the manifest.
FORMAT_VERSION = 2
SEEDING = "SeedSequence(root_seed, spawn_key=(seed_index, run_index))"
#: Whether a resuming sweep computes the SHA-256 of every finished run (else footer, schema,
#: row counts and sizes only). Measured: about 0.1 ms per run of T = 100 (docs/scaling.md).
RESUME_CHECKSUM = True


class SweepError(UserError):
    """The output directory cannot be used (other config, not empty, locked); one line."""


@dataclass(frozen=True)
class SweepReport:
    """What a sweep did: runs in total, already finished before it, newly computed, seconds;
    damaged or stray run directories moved to ``DIR/quarantine``; whether it grew the sweep."""

    directory: Path
    total: int
    skipped: int
    completed: int
    seconds: float
    quarantined: int = 0
    grown: bool = False
    #: Runs of an earlier, failed write moved in from the spill directory (counted in skipped).
    imported: int = 0

    def line(self) -> str:
        """One line for the terminal."""
        rate = self.completed / self.seconds if self.seconds > 0 and self.completed else 0.0
        done = self.skipped + self.completed
        extra = ""
        if self.quarantined:
            extra += (
                f"; {self.quarantined} damaged or stray run director"
                f"{'y' if self.quarantined == 1 else 'ies'} moved to "
                f"{self.directory / QUARANTINE}"
            )
        if self.grown:
            extra += "; the sweep was extended (manifest updated)"
        if self.imported:
            extra += f"; {self.imported} kept from a failed write moved in"
        return (
            f"{done}/{self.total} runs finished in {self.directory} "
            f"({self.completed} new, {self.skipped} already there) in {self.seconds:.1f} s"
            + (f", {rate:.2f} runs/s" if self.completed else "")
            + extra
        )


def manifest_for(config: Any) -> dict[str, Any]:
    """The manifest of a results directory for ``config``."""
    from oacmab import __version__
    from oacmab.config import config_hash

    now = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    return {
        "format_version": FORMAT_VERSION,
        "config_hash": config_hash(config),
        "oacmab_version": __version__,
        "root_seed": config.root_seed,
        "seeding": SEEDING,
        "created": now,
        "updated": now,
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


def config_change(new: dict[str, Any], old: dict[str, Any]) -> tuple[bool, str | None]:
    """Compare two normalised configs: ``(grows, refusal)``.

    ``refusal`` is the first field that would change finished runs (``path: new vs old``), or
    None. ``grows`` is True when ``new`` only adds runs or appends scenarios. Generic over the
    config layout: every top-level field but ``runs`` and ``scenarios`` must be equal, the old
    scenarios must be a prefix of the new ones, and ``runs`` may only grow.
    """
    a, b = dict(new), dict(old)
    runs_a, runs_b = a.pop("runs", None), b.pop("runs", None)
    scen_a, scen_b = list(a.pop("scenarios", [])), list(b.pop("scenarios", []))
    diff = _first_difference(a, b)
    if diff:
        return False, diff
    if len(scen_a) < len(scen_b):
        return False, (
            f"scenarios: {len(scen_a)} entries vs {len(scen_b)} (scenarios may only be "
            "appended at the end)"
        )
    diff = _first_difference(scen_a[: len(scen_b)], scen_b, "scenarios")
    if diff:
        return False, diff + " (scenarios may only be appended at the end)"
    if not isinstance(runs_a, int) or not isinstance(runs_b, int):
        return False, None if runs_a == runs_b else f"runs: {runs_a!r} vs {runs_b!r}"
    if runs_a < runs_b:
        return False, f"runs: {runs_a} vs {runs_b} (a sweep grows, it does not shrink)"
    return (runs_a > runs_b or len(scen_a) > len(scen_b)), None


@contextlib.contextmanager
def _locked(directory: Path) -> Iterator[None]:
    """An exclusive lock on ``directory`` (``filelock``; released on exit, and by the OS when
    the process dies)."""
    from filelock import FileLock, Timeout

    lock = FileLock(str(directory / LOCK), timeout=0, mode=0o666 & ~umask())
    try:
        lock.acquire()
    except Timeout:
        raise SweepError(
            f"{directory}: another oacmab sweep is writing to this directory"
        ) from None
    except OSError as exc:
        raise storage_error(exc, directory / LOCK, "create the lock file") from exc
    try:
        yield
    finally:
        lock.release()


def check_writable(directory: Path) -> None:
    """Create ``directory/runs`` and a probe file in it (then remove it): the output directory
    can be written, before anything is computed. :class:`StorageError` naming the path."""
    runs = ensure_runs_directory(directory)
    try:
        fd, name = tempfile.mkstemp(prefix=f"{TMP_PREFIX}probe-", dir=runs)
    except OSError as exc:
        raise storage_error(exc, runs, "write to") from exc
    try:
        os.write(fd, b"oacmab")
        os.fsync(fd)
    except OSError as exc:
        raise storage_error(exc, runs, "write to") from exc
    finally:
        os.close(fd)
        with contextlib.suppress(OSError):
            os.unlink(name)


def prepare_directory(directory: Path, config: Any) -> tuple[dict[str, Any], bool]:
    """Create or check ``directory`` for ``config`` (call with the lock held): its manifest
    and whether this config grows the directory's sweep (the manifest is then rewritten)."""
    from oacmab.config import config_hash

    manifest_path = directory / MANIFEST
    if manifest_path.exists():
        try:
            existing = read_manifest(directory)
        except ResultsError as exc:
            raise SweepError(str(exc)) from None
        if existing["config_hash"] == config_hash(config):
            return existing, False
        grows, diff = config_change(config.normalised(), existing.get("config", {}))
        if not grows:
            raise SweepError(
                f"{directory} holds results of a different config"
                + (f" ({diff}: this config vs the directory's)" if diff else "")
                + "; only more runs or scenarios appended at the end extend a sweep: use "
                "another --out directory"
            )
        manifest = manifest_for(config)
        manifest["created"] = existing.get("created", manifest["created"])
        history = list(existing.get("history", []))
        history.append(
            {
                "config_hash": existing["config_hash"],
                "runs": existing.get("config", {}).get("runs"),
                "scenarios": len(existing.get("config", {}).get("scenarios", [])),
                "until": manifest["updated"],
            }
        )
        manifest["history"] = history
        write_manifest(directory, manifest)
        return manifest, True
    others = [
        p.name for p in directory.iterdir() if p.name != LOCK and not p.name.startswith(TMP_PREFIX)
    ]
    if others:
        raise SweepError(
            f"{directory} is not empty and holds no {MANIFEST} (found {sorted(others)[0]!r}); "
            "use a new or empty --out directory (or `oacmab verify DIR --adopt CONFIG` if its "
            "manifest was lost)"
        )
    manifest = manifest_for(config)
    write_manifest(directory, manifest)
    return manifest, False


def iter_tasks(
    config: Any, done: Iterable[tuple[int, int]] = (), stop: threading.Event | None = None
) -> Iterator[RunTask]:
    """Every run of ``config`` not in ``done``, scenario-major, generated lazily (a sweep of
    10^8 runs builds no list); stops early once ``stop`` is set."""
    finished = set(done)
    for s in range(len(config.scenarios)):
        plan = config.plan(s)
        for r in range(config.runs):
            if stop is not None and stop.is_set():
                return
            if (s, r) not in finished:
                yield RunTask(plan, r, config.horizon, config.root_seed)


def plan_tasks(config: Any, done: set[tuple[int, int]] | None = None) -> list[RunTask]:
    """Every run of ``config`` not in ``done``, scenario-major, as a list (see
    :func:`iter_tasks` for large sweeps)."""
    return list(iter_tasks(config, done or ()))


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


def repair(directory: Path, config: Any, stream: IO[str] | None = None) -> tuple[set[Any], int]:
    """Check every run directory of ``directory`` against ``config``; move damaged and stray
    ones to ``DIR/quarantine``. Returns the keys of the sound runs and how many were moved."""
    scan = scan_runs(
        directory,
        checksum=RESUME_CHECKSUM,
        expected_steps_rows=int(config.horizon) * len(config.agents),
        shape=(len(config.scenarios), int(config.runs)),
        upgrade=True,
        required=required_files(config.normalised()),
    )
    moved = 0
    for path, why in scan.damaged + scan.stray:
        dest = quarantine(directory, path, why)
        moved += 1
        if stream is not None:
            stream.write(f"oacmab: {path.name}: {why}; moved to {dest}, recomputing it\n")
    return set(scan.ok), moved


def spill_directory(directory: Path, config: Any) -> Path:
    """Where runs computed but not writable to ``directory`` are kept until the next start:
    ``<tempdir>/oacmab-spill/<hash of DIR>-<config hash>`` (another filesystem, usually)."""
    from oacmab.config import config_hash

    where = hashlib.sha256(str(directory.resolve()).encode()).hexdigest()[:16]
    name = f"{where}-{config_hash(config)[:12]}"
    return Path(tempfile.gettempdir()) / "oacmab-spill" / name


def import_spilled(
    directory: Path, config: Any, done: set[Any], stream: IO[str] | None = None
) -> int:
    """Move the sound runs of this sweep's spill directory into ``directory`` (adding their
    keys to ``done``), then remove it; return how many were moved in."""
    spill = spill_directory(directory, config)
    if not (spill / RUNS).is_dir():
        return 0
    scan = scan_runs(
        spill,
        checksum=True,
        expected_steps_rows=int(config.horizon) * len(config.agents),
        shape=(len(config.scenarios), int(config.runs)),
        required=required_files(config.normalised()),
    )
    moved = 0
    for key, path in scan.ok.items():
        if key in done:
            continue
        with atomic_directory(directory / RUNS / path.name) as tmp:
            for item in path.iterdir():
                shutil.copyfile(item, tmp / item.name)
        done.add(key)
        moved += 1
    shutil.rmtree(spill, ignore_errors=True)
    if moved and stream is not None:
        stream.write(f"oacmab: moved {moved} run(s) kept in {spill} into {directory}\n")
    return moved


def run_sweep(
    config: Any,
    directory: str | Path,
    executor: Executor | None = None,
    *,
    workers: int | None = None,
    progress: bool | None = None,
    stream: IO[str] | None = None,
    on_run: Callable[[RunOutput, Path], None] | None = None,
    max_memory: int | str | None = "default",
    batch_size: int | str | None = 1,
) -> SweepReport:
    """Run every unfinished run of ``config`` into ``directory``; see the module docstring.

    ``executor`` defaults to local processes (``workers``, default: the core count; one worker
    runs in this process). ``progress``: show a tqdm bar on ``stream`` (default stderr); None
    shows it only on a terminal. ``on_run`` is called after each run is written.
    ``max_memory``: refuse a sweep whose estimated peak memory is above this many bytes
    (default: half the machine's memory; None: no limit).
    ``batch_size``: runs of one scenario per task, simulated in lockstep (``oacmab.runner.batch``;
    1: one run per task; ``"auto"``: chosen from the sweep's size and the workers). Results do
    not depend on it; every run is still written atomically as it arrives.
    """
    stream = sys.stderr if stream is None else stream
    directory = Path(directory)
    if directory.exists() and not directory.is_dir():
        raise SweepError(f"{directory}: exists and is not a directory")
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise storage_error(exc, directory, "create the output directory") from exc
    start = time.perf_counter()
    total = len(config.scenarios) * int(config.runs)
    n_workers = min(workers or default_workers(), total)
    limit = default_memory_limit() if max_memory == "default" else max_memory
    # the batch size for all runs bounds the one resolved for the runs still to do
    planned_batch = resolve_batch_size(batch_size, config, total, n_workers)
    check_memory(config, n_workers, None if isinstance(limit, str) else limit, planned_batch)
    with _locked(directory):
        _, grown = prepare_directory(directory, config)
        check_writable(directory)
        clean_temporary(directory)
        done, moved = repair(directory, config, stream)
        imported = import_spilled(directory, config, done, stream)
        skipped = len(done)
        remaining = total - skipped
        completed = 0
        if remaining:
            if executor is None:
                executor = make_executor("local", workers=min(n_workers, remaining))
            stop = threading.Event()
            tasks = iter_tasks(config, done, stop)
            spill = spill_directory(directory, config)
            failure: StorageError | None = None
            spilled = lost = 0
            bar = _progress(total, skipped, progress, stream)
            try:
                with executor:
                    batch = resolve_batch_size(batch_size, config, remaining, n_workers)
                    outputs = (
                        executor.imap_unordered(execute_task, tasks)
                        if batch == 1
                        else imap_batches(executor, tasks, batch)
                    )
                    for _task, output in outputs:
                        if failure is None:
                            try:
                                path = write_run(
                                    directory,
                                    output.scenario_index,
                                    output.run_index,
                                    output.steps,
                                    output.reports,
                                    output.estimates,
                                )
                            except StorageError as exc:
                                failure = exc
                                stop.set()  # no new runs; those in flight still arrive
                            else:
                                completed += 1
                                bar.update(1)
                                if on_run is not None:
                                    on_run(output, path)
                                continue
                        try:  # DIR cannot take it: keep it in the spill directory
                            write_run(
                                spill,
                                output.scenario_index,
                                output.run_index,
                                output.steps,
                                output.reports,
                                output.estimates,
                            )
                            spilled += 1
                        except StorageError:
                            lost += 1
            finally:
                bar.close()
            if failure is not None:
                raise _unwritten(failure, directory, skipped + completed, spill, spilled, lost)
    return SweepReport(
        directory, total, skipped, completed, time.perf_counter() - start, moved, grown, imported
    )


def _unwritten(
    exc: StorageError, directory: Path, kept: int, spill: Path, spilled: int, lost: int
) -> StorageError:
    """The one line for runs computed but not written to ``directory``: how many were kept in
    the spill directory (moved in at the next start) and how many will be computed again."""
    parts = [f"{exc}; {kept} finished run{'s are' if kept != 1 else ' is'} kept in {directory}"]
    if spilled:
        parts.append(
            f"{spilled} computed run{'s' if spilled != 1 else ''} that could not be written "
            f"{'are' if spilled != 1 else 'is'} kept in {spill} and moved in at the next start"
        )
    if lost:
        parts.append(
            f"{lost} computed run{'s' if lost != 1 else ''} could be kept nowhere and "
            "will be computed again at the next start"
        )
    error = StorageError("; ".join(parts) + " (fix the disk, then run the same command)")
    error.errno = exc.errno
    return error


def adopt(directory: str | Path, config: Any) -> tuple[dict[str, Any], list[str]]:
    """Re-create the lost manifest of ``directory`` for ``config`` after checking every run
    against it (integrity, row counts, scenario columns, agents, run index).

    Returns the manifest and the problems of damaged runs (left for a resuming sweep to
    quarantine and recompute). Raises :class:`ResultsError` if a sound run is not of this
    config, or if the directory already has a manifest.
    """
    import pyarrow.parquet as pq

    from oacmab.storage import SCENARIO_COLUMNS, STEPS_FILE

    directory = Path(directory)
    if (directory / MANIFEST).exists():
        raise ResultsError(f"{directory}: has a {MANIFEST} already; nothing to adopt")
    if not (directory / RUNS).is_dir():
        raise ResultsError(f"{directory}: not a results directory (no {RUNS}/)")
    with _locked(directory):
        scan = scan_runs(
            directory,
            checksum=True,
            expected_steps_rows=int(config.horizon) * len(config.agents),
            shape=(len(config.scenarios), int(config.runs)),
            deep=True,
            required=required_files(config.normalised()),
        )
        problems = [f"{p.name}: {why}" for p, why in scan.damaged + scan.stray]
        for path, why in scan.damaged:
            if "(horizon x agents)" in why:
                raise ResultsError(f"{path}: {why}: {directory} is not a sweep of this config")
        names = [name for name, _ in SCENARIO_COLUMNS]
        plans: dict[int, Any] = {}
        for (s, r), path in scan.ok.items():
            plan = plans.setdefault(s, config.plan(s))
            table = pq.read_table(path / STEPS_FILE, columns=[*names, "agent"])
            expected = {**plan.columns, "run": r}
            for name in names:
                values = set(table.column(name).to_pylist())
                if values != {expected[name]}:
                    raise ResultsError(
                        f"{path}: column {name} holds {sorted(values, key=str)}, this config "
                        f"gives {expected[name]!r}: {directory} is not a sweep of this config"
                    )
            agents = set(table.column("agent").to_pylist())
            if agents != set(config.agents):
                raise ResultsError(
                    f"{path}: agents {sorted(agents)}, this config has {sorted(config.agents)}: "
                    f"{directory} is not a sweep of this config"
                )
        manifest = manifest_for(config)
        manifest["adopted"] = manifest["updated"]
        write_manifest(directory, manifest)
    return manifest, problems


__all__ = [
    "FORMAT_VERSION",
    "RESUME_CHECKSUM",
    "SweepError",
    "SweepReport",
    "adopt",
    "check_writable",
    "config_change",
    "iter_tasks",
    "manifest_for",
    "plan_tasks",
    "prepare_directory",
    "repair",
    "run_dir_name",
    "run_sweep",
]
