"""The results layout: file names, run directory names and the Parquet schemas."""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover - typing only
    import pandas as pd
    import pyarrow as pa

MANIFEST = "manifest.json"
RUNS = "runs"
TMP_PREFIX = ".tmp-"  # the prefix of every temporary (oacmab.atomic.TMP_PREFIX)
STEPS_FILE = "steps.parquet"
REPORTS_FILE = "reports.parquet"
#: One row per agent: its estimation errors at the last step (only when the config sets
#: ``record_estimates``; :mod:`oacmab.sim.estimates`).
ESTIMATES_FILE = "estimates.parquet"
#: The integrity record of a run directory: row count, size and SHA-256 of each data file.
INTEGRITY_FILE = "integrity.json"
#: Where damaged, incomplete or stray run directories are moved (never deleted).
QUARANTINE = "quarantine"
#: The data files of every run directory, in the order they are written.
DATA_FILES = (STEPS_FILE, REPORTS_FILE)
#: Data files a run directory holds when its config asks for them (recorded in its integrity
#: record when written).
OPTIONAL_FILES = (ESTIMATES_FILE,)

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
    ("reporter", "string"),
    ("negative", "bool"),
    ("learned_fp", "float64"),
)

#: Columns of ``estimates`` that come from the simulation (:mod:`oacmab.sim.estimates`).
ESTIMATE_COLUMNS: tuple[tuple[str, str], ...] = (
    ("agent", "string"),
    ("t", "int64"),
    ("predictive_tv", "float64"),
    ("preferred_error", "float64"),
)

_RUN_DIR = re.compile(r"^s(\d{3,})_r(\d{5,})$")


def run_dir_name(scenario_index: int, run_index: int) -> str:
    """``s{scenario:03d}_r{run:05d}``, the directory of one finished run."""
    return f"s{scenario_index:03d}_r{run_index:05d}"


def run_key(name: str) -> tuple[int, int] | None:
    """``(scenario_index, run_index)`` of a run directory name, if it is the canonical name of
    one (``s000_r00003``; ``s0000_r00003`` or ``s000_r00003.bak`` are not)."""
    match = _RUN_DIR.match(name)
    if match is None:
        return None
    key = (int(match[1]), int(match[2]))
    return key if run_dir_name(*key) == name else None


def schema_for(filename: str) -> pa.Schema:
    """The Arrow schema of a run's data file ``filename`` (steps or reports)."""
    if filename == STEPS_FILE:
        return steps_schema()
    if filename == REPORTS_FILE:
        return reports_schema()
    if filename == ESTIMATES_FILE:
        return estimates_schema()
    raise ValueError(f"{filename!r} is not a results file: {DATA_FILES + OPTIONAL_FILES}")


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


def estimates_schema() -> pa.Schema:
    """Arrow schema of ``estimates.parquet``: scenario columns, run, then the errors."""
    return _schema(SCENARIO_COLUMNS + ESTIMATE_COLUMNS)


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
