"""Writing and reading a sweep's results directory.

Layout of ``DIR`` (written by :func:`oacmab.runner.run_sweep`)::

    DIR/manifest.json                      the normalised config, its hash, version, root seed
    DIR/runs/s{scenario:03d}_r{run:05d}/   one finished run (renamed into place atomically)
        steps.parquet                      one row per (agent, t)
        reports.parquet                    one row per report delivered to a fusing agent
        estimates.parquet                  one row per agent: its estimation errors at t = T
                                           (only when the config sets record_estimates)
        integrity.json                     rows, bytes and SHA-256 of both files
    DIR/runs/.tmp-*                        a run being written (removed when a sweep starts)
    DIR/quarantine/                        damaged or stray run directories moved aside

A run directory under its final name is complete when written: it is filled under a temporary
name inside ``runs/`` and renamed (:func:`oacmab.atomic.atomic_directory`). The loaders check
every run against its integrity record (footer, schema, rows, size; not the checksum, which
``oacmab verify`` and a resuming sweep compute) and raise one :class:`ResultsError` naming the
run and the fix.

pandas and pyarrow are imported lazily, so ``import oacmab`` stays light.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..atomic import atomic_directory, atomic_write
from ..errors import ResultsError, StorageError
from .integrity import check_run, write_integrity
from .layout import (
    ESTIMATES_FILE,
    INTEGRITY_FILE,
    MANIFEST,
    REPORTS_FILE,
    RUNS,
    STEPS_FILE,
    TMP_PREFIX,
    estimates_schema,
    reports_schema,
    run_dir_name,
    run_key,
    steps_schema,
)

if TYPE_CHECKING:  # pragma: no cover - typing only
    import pandas as pd
    import pyarrow as pa

# ---- writing ---------------------------------------------------------------------------------


def ensure_runs_directory(directory: str | Path) -> Path:
    """``directory/runs``, created if needed; :class:`StorageError` naming it if it cannot be."""
    runs = Path(directory) / RUNS
    try:
        runs.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StorageError(f"cannot create {runs}: {exc.strerror or exc}") from exc
    return runs


def write_run(
    directory: str | Path,
    scenario_index: int,
    run_index: int,
    steps: pa.Table,
    reports: pa.Table,
    estimates: pa.Table | None = None,
) -> Path:
    """Write one finished run atomically: a temporary directory in ``runs/``, then a rename.

    The tables (zstd, with Parquet page checksums; ``estimates`` when given) and the integrity
    record are written and fsynced before the rename. Returns the final directory. A process
    killed at any moment leaves either the complete run under its final name, or a ``.tmp-*``
    directory that :func:`clean_temporary` removes. Any OSError is a :class:`StorageError`
    naming the path.
    """
    import pyarrow.parquet as pq

    runs = ensure_runs_directory(directory)
    key = (scenario_index, run_index)
    final = runs / run_dir_name(*key)
    tables = [(steps, STEPS_FILE), (reports, REPORTS_FILE)]
    if estimates is not None:
        tables.append((estimates, ESTIMATES_FILE))
    with atomic_directory(final) as tmp:
        for table, filename in tables:
            pq.write_table(table, tmp / filename, compression="zstd", write_page_checksum=True)
        write_integrity(tmp, key)
    return final


def write_manifest(directory: str | Path, manifest: dict[str, Any]) -> Path:
    """Write ``manifest.json`` atomically (mode from the umask)."""
    text = json.dumps(manifest, indent=2, sort_keys=False) + "\n"
    return atomic_write(Path(directory) / MANIFEST, text)


def clean_temporary(directory: str | Path) -> int:
    """Remove the temporary files and directories a killed sweep left; return how many."""
    directory = Path(directory)
    stale = list(directory.glob(f"{TMP_PREFIX}*"))
    runs = directory / RUNS
    if runs.is_dir():
        stale += [p for p in runs.iterdir() if p.name.startswith(TMP_PREFIX)]
    for path in stale:
        try:
            if path.is_dir():
                shutil.rmtree(path)
            else:
                path.unlink(missing_ok=True)
        except OSError as exc:
            raise StorageError(f"cannot remove the stale temporary {path}: {exc}") from exc
    return len(stale)


# ---- reading ---------------------------------------------------------------------------------


def run_directories(directory: str | Path) -> dict[tuple[int, int], Path]:
    """``{key: path}`` of every entry of ``runs/`` under a canonical run name, sorted."""
    runs = Path(directory) / RUNS
    out: dict[tuple[int, int], Path] = {}
    if not runs.is_dir():
        return out
    for entry in runs.iterdir():
        key = run_key(entry.name)
        if key is not None and entry.is_dir():
            out[key] = entry
    return dict(sorted(out.items()))


def finished_runs(directory: str | Path) -> dict[tuple[int, int], Path]:
    """``{(scenario_index, run_index): run directory}`` of every run directory that holds its
    files and integrity record (existence only; :func:`~oacmab.storage.check_run` checks)."""
    return {
        key: path
        for key, path in run_directories(directory).items()
        if all((path / f).is_file() for f in (STEPS_FILE, REPORTS_FILE, INTEGRITY_FILE))
    }


def damaged_message(directory: str | Path, run_dir: Path, problem: str) -> str:
    """The one line naming a damaged run and the fix."""
    return (
        f"{run_dir}: damaged run: {problem}; run `oacmab run CONFIG --out {directory}` to move "
        f"it to {Path(directory) / 'quarantine'} and recompute it (`oacmab verify {directory}` "
        "checks every run)"
    )


def read_manifest(directory: str | Path) -> dict[str, Any]:
    """The manifest of a results directory; :class:`ResultsError` if absent or unreadable."""
    path = Path(directory) / MANIFEST
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except FileNotFoundError:
        if not Path(directory).is_dir():
            raise ResultsError(f"{directory}: no such directory") from None
        raise ResultsError(
            f"{directory}: not a results directory (no {MANIFEST}; if it was lost, "
            f"`oacmab verify {directory} --adopt CONFIG` re-creates it)"
        ) from None
    except (OSError, ValueError) as exc:
        raise ResultsError(f"{path}: unreadable manifest: {exc}") from None
    if not isinstance(data, dict) or "config_hash" not in data or "config" not in data:
        raise ResultsError(f"{path}: not an oacmab manifest (no config_hash)")
    return data


def required_files(config: dict[str, Any]) -> tuple[str, ...]:
    """The optional data files every run of a sweep must hold, from its normalised config
    (the manifest's ``config``): ``estimates.parquet`` when it sets ``record_estimates``."""
    return (ESTIMATES_FILE,) if config.get("record_estimates", False) else ()


def _expected_steps_rows(manifest: dict[str, Any]) -> int | None:
    """``horizon x agents``, the rows of every steps table of the manifest's config."""
    try:
        return int(manifest["config"]["horizon"]) * len(manifest["agents"])
    except (KeyError, TypeError, ValueError):
        return None


def _load(
    directory: str | Path,
    filename: str,
    schema: pa.Schema,
    sort: Sequence[str],
    columns: Sequence[str] | None,
    row_filter: Any = None,
) -> pd.DataFrame:
    import numpy as np
    import pandas as pd
    import pyarrow as pa
    import pyarrow.dataset as ds

    manifest = read_manifest(directory)
    expected_rows = _expected_steps_rows(manifest)
    files = []
    for run, path in run_directories(directory).items():
        problem = check_run(path, run, expected_steps_rows=expected_rows)
        if problem is not None:
            raise ResultsError(damaged_message(directory, path, problem))
        files.append(str(path / filename))
    if columns is not None:
        unknown = [c for c in columns if c not in schema.names]
        if unknown:
            raise ValueError(f"unknown column(s) {unknown}; the columns are {schema.names}")
    wanted = list(schema.names) if columns is None else list(columns)
    keys = [c for c in sort if c in schema.names]
    read = wanted + [k for k in keys if k not in wanted]
    parquet = ds.ParquetFileFormat(
        default_fragment_scan_options=ds.ParquetFragmentScanOptions(page_checksum_verification=True)
    )
    try:
        table = ds.dataset(files, schema=schema, format=parquet).to_table(
            columns=read, filter=row_filter
        )
    except (OSError, pa.ArrowException) as exc:
        raise ResultsError(
            f"{directory}: cannot read results ({exc}); `oacmab verify {directory}` finds the "
            f"damaged run and `oacmab run CONFIG --out {directory}` recomputes it"
        ) from None
    frame = table.to_pandas()
    order = {
        "scenario": {name: i for i, name in enumerate(manifest.get("scenarios", []))},
        "agent": {name: i for i, name in enumerate(manifest.get("agents", []))},
    }
    sort_cols = []
    for key in keys:
        if key in order:
            # the position in config order (NaN for a name the manifest lacks), vectorised
            codes = pd.Index(list(order[key])).get_indexer(frame[key])
            frame[f"__{key}"] = np.where(codes >= 0, codes, np.nan)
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


def load_estimates(directory: str | Path, columns: Sequence[str] | None = None) -> pd.DataFrame:
    """Every agent's estimation errors at t = T in every finished run of a sweep whose config
    sets ``record_estimates`` (:mod:`oacmab.sim.estimates`), one row per (scenario, agent, run).

    Sorted like :func:`load_results`. Columns: the scenario columns and run, agent, t,
    predictive_tv (the mean over the sites of the total-variation distance between the
    predictive label distribution and the true one), preferred_error (the mean absolute error
    of the preferred label's predicted probability). :class:`ResultsError` when the sweep
    records no estimates."""
    if not required_files(read_manifest(directory)["config"]):
        raise ResultsError(
            f"{directory}: the sweep records no estimates (its config does not set "
            "record_estimates = true)"
        )
    return _load(
        directory, ESTIMATES_FILE, estimates_schema(), ("scenario", "agent", "run"), columns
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
