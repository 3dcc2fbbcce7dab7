"""Integrity of run directories: the record written with each run, the checks, the quarantine.

Every run directory holds ``integrity.json``, written inside the temporary directory before
the atomic rename::

    {"format": 1, "scenario_index": 0, "run_index": 3,
     "files": {"steps.parquet": {"rows": 300, "bytes": 9321, "sha256": "..."},
               "reports.parquet": {...}}}

:func:`check_run` compares a run directory with its record: the files exist, their Parquet
footers are readable, their schemas are those of their names (a reports file in place of a
steps file is caught), their row counts and sizes are the recorded ones, the steps table has
``horizon x agents`` rows, and (``checksum=True``) their SHA-256 is the recorded one (a flipped
bit anywhere). ``deep=True`` also decodes every data page with Parquet's page checksums.
A damaged run is moved to ``DIR/quarantine/`` (never deleted) by :func:`quarantine`.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..atomic import TMP_PREFIX, atomic_write, fsync_dir
from ..errors import StorageError
from .layout import (
    DATA_FILES,
    INTEGRITY_FILE,
    OPTIONAL_FILES,
    QUARANTINE,
    RUNS,
    run_dir_name,
    run_key,
    schema_for,
)

#: Version of the integrity record.
INTEGRITY_FORMAT = 1


def sha256_file(path: str | os.PathLike[str]) -> str:
    """The SHA-256 of a file, hex."""
    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


def file_record(path: Path) -> dict[str, Any]:
    """``{"rows", "bytes", "sha256"}`` of one written Parquet file."""
    import pyarrow.parquet as pq

    return {
        "rows": int(pq.read_metadata(path).num_rows),
        "bytes": path.stat().st_size,
        "sha256": sha256_file(path),
    }


def write_integrity(run_dir: Path, key: tuple[int, int]) -> dict[str, Any]:
    """Write ``integrity.json`` for the data files in ``run_dir`` (run ``key``: every one of
    :data:`DATA_FILES` and those of :data:`OPTIONAL_FILES` it holds); return it."""
    names = [*DATA_FILES, *(n for n in OPTIONAL_FILES if (run_dir / n).is_file())]
    record = {
        "format": INTEGRITY_FORMAT,
        "scenario_index": key[0],
        "run_index": key[1],
        "files": {name: file_record(run_dir / name) for name in names},
    }
    atomic_write(run_dir / INTEGRITY_FILE, json.dumps(record, indent=2) + "\n")
    return record


def _check_file(path: Path, expected_rows: int | None) -> tuple[str | None, int]:
    """Footer, schema and row count of one data file: (problem or None, rows)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    name = path.name
    if not path.is_file():
        return f"{name} is missing", 0
    try:
        meta = pq.read_metadata(path)
        schema = meta.schema.to_arrow_schema()
    except (OSError, pa.ArrowException) as exc:
        return f"{name}: unreadable Parquet footer (truncated or not Parquet: {exc})", 0
    wanted = schema_for(name)
    got = [(f.name, f.type) for f in schema]
    if got != [(f.name, f.type) for f in wanted]:
        other = [n for n in DATA_FILES + OPTIONAL_FILES if n != name]
        for candidate in other:
            if got == [(f.name, f.type) for f in schema_for(candidate)]:
                return f"{name}: holds a {candidate} table (wrong schema)", 0
        return f"{name}: wrong schema (columns {schema.names})", 0
    rows = int(meta.num_rows)
    if expected_rows is not None and rows != expected_rows:
        return f"{name}: {rows} rows, expected {expected_rows} (horizon x agents)", rows
    return None, rows


def check_files(run_dir: Path, expected_steps_rows: int | None = None) -> str | None:
    """Footers, schemas and the steps row count of a run's data files (no record needed)."""
    for name in DATA_FILES:
        expected = expected_steps_rows if name == DATA_FILES[0] else None
        problem, _ = _check_file(run_dir / name, expected)
        if problem:
            return problem
    return None


def read_integrity(run_dir: Path) -> dict[str, Any] | str:
    """The integrity record of ``run_dir``, or the problem reading it."""
    path = run_dir / INTEGRITY_FILE
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return f"no {INTEGRITY_FILE} (an incomplete run, or written by an older oacmab)"
    except (OSError, ValueError) as exc:
        return f"unreadable {INTEGRITY_FILE}: {exc}"
    files = record.get("files") if isinstance(record, dict) else None
    if record.get("format") != INTEGRITY_FORMAT or not isinstance(files, dict):
        return f"{INTEGRITY_FILE}: not an oacmab integrity record (format {INTEGRITY_FORMAT})"
    for name in DATA_FILES:
        entry = files.get(name)
        if not isinstance(entry, dict) or not {"rows", "bytes", "sha256"} <= set(entry):
            return f"{INTEGRITY_FILE}: no record of {name}"
    return record


def check_run(
    run_dir: Path,
    key: tuple[int, int],
    *,
    checksum: bool = False,
    expected_steps_rows: int | None = None,
    deep: bool = False,
    required: Sequence[str] = (),
) -> str | None:
    """The first problem of run directory ``run_dir`` (run ``key``), or None if it is sound.

    Always: the record, the files, their footers, schemas, row counts and sizes (the data files,
    the optional ones the record lists, and ``required``, optional files the config asks for).
    ``checksum``: also their SHA-256. ``deep``: also decode every page (Parquet page
    checksums)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    record = read_integrity(run_dir)
    if isinstance(record, str):
        return record
    recorded_key = (record.get("scenario_index"), record.get("run_index"))
    if recorded_key != key:
        return (
            f"{INTEGRITY_FILE} is that of run {run_dir_name(*recorded_key)}"  # type: ignore[arg-type]
            if all(isinstance(k, int) for k in recorded_key)
            else f"{INTEGRITY_FILE} names no run"
        )
    for name in required:
        if name not in record["files"]:
            return f"no {name} (the config records it; the run was written without it)"
    listed = [n for n in OPTIONAL_FILES if n in record["files"]]
    for name in [*DATA_FILES, *listed]:
        entry = record["files"][name]
        expected = expected_steps_rows if name == DATA_FILES[0] else None
        path = run_dir / name
        problem, rows = _check_file(path, expected)
        if problem:
            return problem
        if rows != entry["rows"]:
            return f"{name}: {rows} rows, the integrity record says {entry['rows']}"
        size = path.stat().st_size
        if size != entry["bytes"]:
            return f"{name}: {size} bytes, the integrity record says {entry['bytes']}"
        if checksum and sha256_file(path) != entry["sha256"]:
            return f"{name}: SHA-256 differs from the integrity record (changed after writing)"
        if deep:
            try:
                pq.read_table(path, page_checksum_verification=True)
            except (OSError, pa.ArrowException) as exc:
                return f"{name}: unreadable data ({exc})"
    return None


@dataclass
class Scan:
    """The run directories of a results directory, sorted into sound, damaged and stray."""

    ok: dict[tuple[int, int], Path] = field(default_factory=dict)
    #: ``(path, why)`` of canonical run directories that fail :func:`check_run`.
    damaged: list[tuple[Path, str]] = field(default_factory=list)
    #: ``(path, why)`` of other entries of ``runs/``: copies, second directories of a run,
    #: runs outside the config.
    stray: list[tuple[Path, str]] = field(default_factory=list)
    #: Runs whose directory was written by an older oacmab (no record) and passed the footer
    #: checks; :func:`scan_runs` with ``upgrade=True`` writes their record.
    upgraded: list[Path] = field(default_factory=list)


def scan_runs(
    directory: str | Path,
    *,
    checksum: bool,
    expected_steps_rows: int | None = None,
    shape: tuple[int, int] | None = None,
    deep: bool = False,
    upgrade: bool = False,
    required: Sequence[str] = (),
) -> Scan:
    """Check every entry of ``directory/runs`` (see :func:`check_run`).

    ``shape = (n_scenarios, runs)``: run directories outside it are stray. ``upgrade``: a run
    directory without a record whose files pass the footer, schema and row checks gets one.
    ``required``: optional files (:data:`OPTIONAL_FILES`) every run must hold.
    """
    runs = Path(directory) / RUNS
    scan = Scan()
    if not runs.is_dir():
        return scan
    for entry in sorted(runs.iterdir()):
        if entry.name.startswith(TMP_PREFIX):
            continue
        key = run_key(entry.name)
        if key is None or not entry.is_dir():
            scan.stray.append((entry, _stray_reason(entry)))
            continue
        if shape is not None and (key[0] >= shape[0] or key[1] >= shape[1]):
            scan.stray.append(
                (entry, f"run {key} is outside the config ({shape[0]} scenarios x {shape[1]} runs)")
            )
            continue
        problem = check_run(
            entry,
            key,
            checksum=checksum,
            expected_steps_rows=expected_steps_rows,
            deep=deep,
            required=required,
        )
        if problem is not None and problem.startswith(f"no {INTEGRITY_FILE}") and upgrade:
            if check_files(entry, expected_steps_rows) is None:
                write_integrity(entry, key)
                scan.upgraded.append(entry)
                problem = check_run(entry, key, required=required)  # the files it must hold
        if problem is None:
            scan.ok[key] = entry
        else:
            scan.damaged.append((entry, problem))
    return scan


def _stray_reason(entry: Path) -> str:
    import re

    match = re.match(r"^s(\d+)_r(\d+)", entry.name)
    if match:
        key = (int(match[1]), int(match[2]))
        return f"not a run directory name: a second copy of run {run_dir_name(*key)}?"
    return "not a run directory"


def quarantine(directory: str | Path, entry: Path, why: str) -> Path:
    """Move ``entry`` to ``directory/quarantine/<name>-<UTC time>`` (with ``<...>.why.txt``
    saying why); return the new path. Nothing is deleted."""
    qdir = Path(directory) / QUARANTINE
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    dest = qdir / f"{entry.name}-{stamp}"
    n = 1
    while dest.exists():
        dest = qdir / f"{entry.name}-{stamp}-{n}"
        n += 1
    try:
        qdir.mkdir(exist_ok=True)
        os.rename(entry, dest)
    except OSError as exc:
        raise StorageError(
            f"cannot move the damaged run {entry} to {qdir}: {exc.strerror or exc}"
        ) from exc
    fsync_dir(entry.parent)
    atomic_write(qdir / f"{dest.name}.why.txt", f"{entry}: {why}\n")
    return dest


__all__ = [
    "INTEGRITY_FORMAT",
    "Scan",
    "check_files",
    "check_run",
    "file_record",
    "quarantine",
    "read_integrity",
    "scan_runs",
    "sha256_file",
    "write_integrity",
]
