"""Run integrity: every damage case is detected (verify, loaders), resume repairs it exactly,
and a directory that lost its manifest is adopted again."""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq
import pytest

from oacmab import load_reports, load_results
from oacmab.cli import main
from oacmab.config import config_hash
from oacmab.errors import ResultsError
from oacmab.runner import InProcessExecutor, SweepError, run_sweep
from oacmab.storage import (
    INTEGRITY_FILE,
    MANIFEST,
    QUARANTINE,
    REPORTS_FILE,
    RUNS,
    STEPS_FILE,
    run_dir_name,
    scan_runs,
    write_integrity,
)
from sweep_helpers import comparable, config, tiny_config, to_toml

#: The run every case damages (scenario 1, run 2).
KEY = (1, 2)


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An undamaged sweep of the tiny config (2 scenarios x 3 runs, T = 12)."""
    out = tmp_path_factory.mktemp("reference") / "out"
    run_sweep(config(), out, InProcessExecutor())
    return out


def _run(directory: Path, key: tuple[int, int] = KEY) -> Path:
    return directory / RUNS / run_dir_name(*key)


def _truncate(d: Path) -> None:
    path = _run(d) / STEPS_FILE
    with open(path, "r+b") as fh:
        fh.truncate(path.stat().st_size // 2)


def _wrong_schema(d: Path) -> None:
    shutil.copyfile(_run(d) / REPORTS_FILE, _run(d) / STEPS_FILE)


def _missing(d: Path) -> None:
    (_run(d) / REPORTS_FILE).unlink()


def _bit_flip(d: Path) -> None:
    """Flip one bit inside the last data page of the regret column (not a footer or header)."""
    path = _run(d) / STEPS_FILE
    meta = pq.read_metadata(path)
    names = [meta.schema.column(i).name for i in range(meta.num_columns)]
    chunk = meta.row_group(0).column(names.index("regret"))
    start = chunk.dictionary_page_offset or chunk.data_page_offset
    offset = start + chunk.total_compressed_size - 2
    data = bytearray(path.read_bytes())
    data[offset] ^= 0x10
    path.write_bytes(bytes(data))


def _duplicate(d: Path) -> None:
    shutil.copytree(_run(d), _run(d).with_name(_run(d).name + ".bak"))


def _second_directory(d: Path) -> None:
    """A second directory that parses to the same key (``s0001_r00002``)."""
    shutil.copytree(_run(d), _run(d).with_name("s0001_r00002"))


def _copied_over(d: Path) -> None:
    """Run (1, 2) replaced by a copy of run (1, 1): files and record sound, of another run."""
    shutil.rmtree(_run(d))
    shutil.copytree(_run(d, (1, 1)), _run(d))


def _no_record(d: Path) -> None:
    (_run(d) / INTEGRITY_FILE).unlink()
    (_run(d) / REPORTS_FILE).unlink()


DAMAGE: dict[str, Callable[[Path], None]] = {
    "truncated file": _truncate,
    "wrong-schema file": _wrong_schema,
    "missing file": _missing,
    "bit flip in a data page": _bit_flip,
    "duplicated run directory": _duplicate,
    "second directory of a run": _second_directory,
    "run copied over another": _copied_over,
    "incomplete run without a record": _no_record,
}
#: Damage the loaders cannot see (copies under other names are never read): verify and resume
#: still report and move them.
INVISIBLE_TO_LOADERS = {"duplicated run directory", "second directory of a run"}


@pytest.mark.parametrize("case", list(DAMAGE))
def test_damage_is_detected_and_resume_repairs_it_exactly(
    case: str, reference: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    DAMAGE[case](out)

    # oacmab verify: exit status 1, the damaged entry named
    assert main(["verify", str(out)]) == 1
    captured = capsys.readouterr()
    assert "1 damaged or stray" in captured.err
    named = [line for line in captured.out.splitlines() if "damaged:" in line or "stray:" in line]
    assert len(named) == 1 and named[0].startswith("s0001_r00002" if "second" in case else "s001")

    # the loaders: one ResultsError naming the run and the fix, or (copies) the right rows
    if case in INVISIBLE_TO_LOADERS:
        pd.testing.assert_frame_equal(load_results(out), load_results(reference))
    else:
        with pytest.raises(ResultsError) as info:
            load_results(out)
        message = str(info.value)
        assert "\n" not in message
        assert run_dir_name(*KEY) in message or "verify" in message
        assert "oacmab run CONFIG --out" in message and "oacmab verify" in message
        assert main(["summary", str(out)]) == 2  # one line, no traceback
        err = capsys.readouterr().err.strip()
        assert err.startswith("oacmab: error: ") and "\n" not in err and "Traceback" not in err

    # resume: the entry moved to quarantine (kept), the run recomputed, rows identical
    report = run_sweep(config(), out, InProcessExecutor())
    assert report.quarantined == 1
    assert report.completed == (0 if case in INVISIBLE_TO_LOADERS else 1)
    moved = [p for p in (out / QUARANTINE).iterdir() if not p.name.endswith(".why.txt")]
    assert len(moved) == 1
    assert len(list((out / QUARANTINE).glob("*.why.txt"))) == 1
    pd.testing.assert_frame_equal(
        comparable(load_results(out)), comparable(load_results(reference))
    )
    pd.testing.assert_frame_equal(load_reports(out), load_reports(reference))
    assert main(["verify", "-v", str(out)]) == 0
    listed = capsys.readouterr().out.splitlines()
    assert [line for line in listed if line.endswith(": ok")] == [
        f"{run_dir_name(s, r)}: ok" for s in range(2) for r in range(3)
    ]
    again = run_sweep(config(), out, InProcessExecutor())
    assert (again.skipped, again.completed, again.quarantined) == (6, 0, 0)


def test_a_reports_file_in_place_of_a_steps_file_is_named(reference: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    _wrong_schema(out)
    with pytest.raises(ResultsError, match=r"steps\.parquet: holds a reports\.parquet table"):
        load_results(out)


def test_an_old_run_without_a_record_but_sound_files_is_upgraded(
    reference: Path, tmp_path: Path
) -> None:
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    (_run(out) / INTEGRITY_FILE).unlink()
    report = run_sweep(config(), out, InProcessExecutor())
    assert (report.completed, report.quarantined) == (0, 0)
    assert (_run(out) / INTEGRITY_FILE).is_file()
    assert (_run(out) / INTEGRITY_FILE).read_bytes() == (
        _run(reference) / INTEGRITY_FILE
    ).read_bytes()


def test_checksums_of_many_runs_are_cheap(reference: Path, tmp_path: Path) -> None:
    """What resume pays for its SHA-256 of every run: 600 runs, checked with and without."""
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    source = _run(out, (0, 0))
    for r in range(3, 300):
        for s in range(2):
            shutil.copytree(source, _run(out, (s, r)))
            write_integrity(_run(out, (s, r)), (s, r))
    tic = time.perf_counter()
    quick = scan_runs(out, checksum=False)
    t_quick = time.perf_counter() - tic
    tic = time.perf_counter()
    full = scan_runs(out, checksum=True)
    t_full = time.perf_counter() - tic
    assert len(quick.ok) == len(full.ok) == 600
    print(f"scan of 600 runs: {t_quick * 1e3:.0f} ms without, {t_full * 1e3:.0f} ms with SHA-256")


def test_a_lost_manifest_is_adopted_after_checking_every_run(
    reference: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    manifest = json.loads((out / MANIFEST).read_text())
    (out / MANIFEST).unlink()
    with pytest.raises(SweepError, match="--adopt"):
        run_sweep(config(), out, InProcessExecutor())
    with pytest.raises(ResultsError, match=r"no manifest\.json"):
        load_results(out)

    path = tmp_path / "sweep.toml"
    # another config: a scenario field (fp_rate), the horizon or the agents differ: refused
    for other in (
        tiny_config(channel={"fp_rate": 0.3, "downlink_interval": 3, "report_delay": 1}),
        tiny_config(horizon=13),
        tiny_config(agents=["aif/psda", "ts/naive", "ts/none"]),
    ):
        path.write_text(to_toml(other))
        assert main(["verify", str(out), "--adopt", str(path)]) == 2
        line = capsys.readouterr().err.strip()
        assert line.startswith("oacmab: error: ") and "\n" not in line
        assert "not a sweep of this config" in line
        assert not (out / MANIFEST).exists()

    path.write_text(to_toml(tiny_config()))
    assert main(["verify", str(out), "--adopt", str(path)]) == 0
    adopted = json.loads((out / MANIFEST).read_text())
    assert adopted["config_hash"] == manifest["config_hash"] == config_hash(config())
    assert adopted["config"] == manifest["config"]
    report = run_sweep(config(), out, InProcessExecutor())
    assert (report.skipped, report.completed) == (6, 0)
    pd.testing.assert_frame_equal(load_results(out), load_results(reference))
