"""The results directory of a sweep: layout, Parquet schemas, atomic writes and loading.

Layout of ``DIR`` (written by :func:`oacmab.runner.run_sweep`)::

    DIR/manifest.json                      the normalised config, its hash, version, root seed
    DIR/runs/s{scenario:03d}_r{run:05d}/   one finished run (renamed into place atomically)
        steps.parquet                      one row per (agent, t)
        reports.parquet                    one row per report delivered to a fusing agent
    DIR/runs/.tmp-*                        a run being written (removed when a sweep starts)

A run directory under its final name is always complete: it is written under a temporary name
inside ``runs/`` and renamed, so a killed sweep leaves at most stale temporary directories.

pandas and pyarrow are imported lazily, so ``import oacmab`` stays light.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover - typing only
    import pandas as pd
    import pyarrow as pa

MANIFEST = "manifest.json"
RUNS = "runs"
TMP_PREFIX = ".tmp-"
STEPS_FILE = "steps.parquet"
REPORTS_FILE = "reports.parquet"

#: Scenario-level columns added to every row of both tables, then the run index.
SCENARIO_COLUMNS: tuple[tuple[str, str], ...] = (
    ("scenario", "string"),
    ("K", "int64"),
    ("C", "int64"),
    ("F", "int64"),
    ("preferred_label", "int64"),
    ("fp_rate", "float64"),
    ("assumed_fp_rate", "float64"),
    ("downlink_interval", "int64"),
    ("report_delay", "int64"),
    ("run", "int64"),
)
#: Columns of ``steps`` that come from the simulation.
STEP_COLUMNS: tuple[tuple[str, str], ...] = (
    ("agent", "string"),
    ("t", "int64"),
    ("arm", "int64"),
    ("label", "int64"),
    ("reward", "int64"),
    ("regret", "float64"),
    ("decision_seconds", "float64"),
)
#: Columns of ``reports`` that come from the simulation.
REPORT_COLUMNS: tuple[tuple[str, str], ...] = (
    ("agent", "string"),
    ("site", "int64"),
    ("step_ref", "int64"),
    ("step_arrive", "int64"),
    ("label", "int64"),
    ("correct", "bool"),
    ("gamma1", "float64"),
)

_RUN_DIR = re.compile(r"^s(\d{3,})_r(\d{5,})$")


from .errors import ResultsError  # noqa: E402  (re-exported: the results layer raises it)


def run_dir_name(scenario_index: int, run_index: int) -> str:
    """``s{scenario:03d}_r{run:05d}``, the directory of one finished run."""
    return f"s{scenario_index:03d}_r{run_index:05d}"


def _schema(columns: Sequence[tuple[str, str]]) -> pa.Schema:
    import pyarrow as pa

    types = {"string": pa.string(), "int64": pa.int64(), "float64": pa.float64()}
    types["bool"] = pa.bool_()
    return pa.schema([pa.field(name, types[kind], nullable=False) for name, kind in columns])


def steps_schema() -> pa.Schema:
    """Arrow schema of ``steps.parquet``: scenario columns, run, then the simulation's."""
    return _schema(SCENARIO_COLUMNS + STEP_COLUMNS)


def reports_schema() -> pa.Schema:
    """Arrow schema of ``reports.parquet``; ``gamma1`` is NaN unless the fusion is PSDA."""
    return _schema(SCENARIO_COLUMNS + REPORT_COLUMNS)


def tidy_table(frame: pd.DataFrame, columns: dict[str, Any], schema: pa.Schema) -> pa.Table:
    """One run's simulation table with the scenario ``columns`` added, cast to ``schema``.

    ``frame`` must hold the simulation columns of ``schema``; ``columns`` the scenario-level
    values (name, K, C, F, ..., run), repeated on every row.
    """
    import numpy as np
    import pyarrow as pa

    n = len(frame)
    arrays = []
    for field in schema:
        if field.name in columns:
            value = columns[field.name]
            if pa.types.is_string(field.type):
                arrays.append(pa.array([value] * n, type=field.type))
            else:
                arrays.append(pa.array(np.full(n, value), type=field.type))
        else:
            if field.name not in frame.columns:
                raise ValueError(f"simulation table lacks column {field.name!r}")
            col = frame[field.name]
            if pa.types.is_string(field.type):
                arrays.append(pa.array([str(v) for v in col], type=field.type))
            else:
                arrays.append(pa.array(col.to_numpy(), type=field.type))
    return pa.Table.from_arrays(arrays, schema=schema)


# ---- writing ---------------------------------------------------------------------------------


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory fds
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def write_run(
    directory: str | Path, scenario_index: int, run_index: int, steps: pa.Table, reports: pa.Table
) -> Path:
    """Write one finished run atomically: a temporary directory in ``runs/``, then a rename.

    Returns the final directory. A process killed at any moment leaves either the complete run
    under its final name, or a ``.tmp-*`` directory that :func:`clean_temporary` removes.
    """
    import pyarrow.parquet as pq

    runs = Path(directory) / RUNS
    runs.mkdir(parents=True, exist_ok=True)
    name = run_dir_name(scenario_index, run_index)
    final = runs / name
    tmp = Path(tempfile.mkdtemp(prefix=f"{TMP_PREFIX}{name}-", dir=runs))
    try:
        for table, filename in ((steps, STEPS_FILE), (reports, REPORTS_FILE)):
            path = tmp / filename
            pq.write_table(table, path, compression="zstd")
            with open(path, "rb+") as fh:
                os.fsync(fh.fileno())
        _fsync_dir(tmp)
        os.rename(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _fsync_dir(runs)
    return final


def write_json_atomic(path: Path, data: Any) -> None:
    """Write ``data`` as JSON to ``path`` through a temporary file and a rename."""
    fd, tmp = tempfile.mkstemp(prefix=f"{TMP_PREFIX}{path.name}-", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(data, fh, indent=2, sort_keys=False)
            fh.write("\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def clean_temporary(directory: str | Path) -> int:
    """Remove the temporary files and directories a killed sweep left; return how many."""
    directory = Path(directory)
    stale = [p for p in directory.glob(f"{TMP_PREFIX}*")]
    runs = directory / RUNS
    if runs.is_dir():
        stale += [p for p in runs.iterdir() if p.name.startswith(TMP_PREFIX)]
    for path in stale:
        if path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
    return len(stale)


# ---- reading ---------------------------------------------------------------------------------


def read_manifest(directory: str | Path) -> dict[str, Any]:
    """The manifest of a results directory; :class:`ResultsError` if absent or unreadable."""
    path = Path(directory) / MANIFEST
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except FileNotFoundError:
        if not Path(directory).is_dir():
            raise ResultsError(f"{directory}: no such directory") from None
        raise ResultsError(f"{directory}: not a results directory (no {MANIFEST})") from None
    except (OSError, ValueError) as exc:
        raise ResultsError(f"{path}: unreadable manifest: {exc}") from None
    if not isinstance(data, dict) or "config_hash" not in data or "config" not in data:
        raise ResultsError(f"{path}: not an oacmab manifest (no config_hash)")
    return data


def finished_runs(directory: str | Path) -> dict[tuple[int, int], Path]:
    """``{(scenario_index, run_index): run directory}`` of every complete run in ``directory``."""
    runs = Path(directory) / RUNS
    out: dict[tuple[int, int], Path] = {}
    if not runs.is_dir():
        return out
    for entry in runs.iterdir():
        match = _RUN_DIR.match(entry.name)
        if match is None or not entry.is_dir():
            continue
        if (entry / STEPS_FILE).is_file() and (entry / REPORTS_FILE).is_file():
            out[(int(match[1]), int(match[2]))] = entry
    return dict(sorted(out.items()))


def _load(
    directory: str | Path,
    filename: str,
    schema: pa.Schema,
    sort: Sequence[str],
    columns: Sequence[str] | None,
    row_filter: Any = None,
) -> pd.DataFrame:
    import pyarrow.dataset as ds

    manifest = read_manifest(directory)
    files = [str(path / filename) for path in finished_runs(directory).values()]
    if columns is not None:
        unknown = [c for c in columns if c not in schema.names]
        if unknown:
            raise ValueError(f"unknown column(s) {unknown}; the columns are {schema.names}")
    wanted = list(schema.names) if columns is None else list(columns)
    keys = [c for c in sort if c in schema.names]
    read = wanted + [k for k in keys if k not in wanted]
    try:
        table = ds.dataset(files, schema=schema, format="parquet").to_table(
            columns=read, filter=row_filter
        )
    except OSError as exc:
        raise ResultsError(f"{directory}: cannot read results: {exc}") from None
    frame = table.to_pandas()
    order = {
        "scenario": {name: i for i, name in enumerate(manifest.get("scenarios", []))},
        "agent": {name: i for i, name in enumerate(manifest.get("agents", []))},
    }
    sort_cols = []
    for key in keys:
        if key in order:
            frame[f"__{key}"] = frame[key].map(order[key]).astype("float64")
            sort_cols += [f"__{key}", key]
        else:
            sort_cols.append(key)
    frame = frame.sort_values(sort_cols, kind="stable", ignore_index=True)
    return frame[wanted]


def load_results(directory: str | Path, columns: Sequence[str] | None = None) -> pd.DataFrame:
    """Every step of every finished run of a sweep, one row per (scenario, agent, run, t).

    Sorted by scenario and agent (in config order), run, then t. Columns: scenario, K, C, F,
    preferred_label, fp_rate, assumed_fp_rate, downlink_interval, report_delay, run, agent, t,
    arm, label, reward, regret (cumulative pseudo-regret, paper eq. 2), decision_seconds.
    ``columns`` selects a subset (read from disk only).
    """
    return _load(directory, STEPS_FILE, steps_schema(), ("scenario", "agent", "run", "t"), columns)


def load_reports(directory: str | Path, columns: Sequence[str] | None = None) -> pd.DataFrame:
    """Every scientist's report delivered to a fusing agent, in every finished run.

    Sorted by scenario, agent, run, step_arrive, step_ref, site. Columns: the scenario columns
    and run (as in :func:`load_results`), agent, site, step_ref, step_arrive, label, correct
    (for analysis only), gamma1 (the PSDA association probability; NaN for naive fusion).
    """
    return _load(
        directory,
        REPORTS_FILE,
        reports_schema(),
        ("scenario", "agent", "run", "step_arrive", "step_ref", "site"),
        columns,
    )


def load_final_regret(directory: str | Path) -> pd.DataFrame:
    """The cumulative regret at t = T of every (scenario, agent, run): columns scenario, agent,
    run, regret. Reads only the last step of each run."""
    import pyarrow.dataset as ds

    horizon = int(read_manifest(directory)["config"]["horizon"])
    return _load(
        directory,
        STEPS_FILE,
        steps_schema(),
        ("scenario", "agent", "run"),
        ["scenario", "agent", "run", "regret"],
        row_filter=ds.field("t") == horizon,
    )
