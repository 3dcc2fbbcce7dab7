"""Filesystem trouble is a user-facing error: an unwritable output directory, an unwritable
``runs/``, a full disk. One line naming the path, exit status 2, finished runs kept, nothing
computed lost (a run computed but not written is kept in a spill directory and moved in at
the next start; if even that fails, it is computed again). Modes follow the umask.

The real cases use a size-limited or read-only tmpfs (and a read-only bind mount), which needs
root (CI runs as root, where chmod does not stop writes); without it they are skipped and the
simulated ENOSPC test below still runs.
"""

from __future__ import annotations

import errno
import os
import shutil
import stat
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pandas as pd
import pytest

from oacmab import load_results
from oacmab.cli import main
from oacmab.errors import StorageError
from oacmab.runner import InProcessExecutor, run_sweep
from oacmab.storage import RUNS, finished_runs, scan_runs
from sweep_helpers import comparable, config, tiny_config, to_toml


def _mount(*args: str) -> bool:
    return subprocess.run(["mount", *args], capture_output=True, check=False).returncode == 0


@pytest.fixture
def tmpfs(tmp_path: Path) -> Iterator[Path]:
    """A 256 KiB tmpfs (root only; else skipped)."""
    point = tmp_path / "mnt"
    point.mkdir()
    if os.geteuid() != 0 or not _mount("-t", "tmpfs", "-o", "size=256k", "tmpfs", str(point)):
        pytest.skip("mounting a tmpfs needs root")
    try:
        yield point
    finally:
        subprocess.run(["umount", "-R", "-l", str(point)], check=False)


def _one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("oacmab: error: ") and "Traceback" not in err
    return lines[0]


def _write_config(tmp_path: Path, **overrides: object) -> Path:
    path = tmp_path / "sweep.toml"
    path.write_text(to_toml(tiny_config(**overrides)))
    return path


def test_a_read_only_output_directory_is_one_line(
    tmpfs: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = _write_config(tmp_path)
    out = tmpfs / "out"
    out.mkdir()
    assert _mount("-o", "remount,ro", str(tmpfs))
    assert main(["run", str(cfg), "--out", str(out), "-j", "1"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert str(out) in line and "Read-only file system" in line
    # and a directory that cannot even be created
    assert main(["run", str(cfg), "--out", str(out / "sub"), "-j", "1"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert str(out / "sub") in line


def test_an_unwritable_runs_directory_fails_before_computing(
    tmpfs: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import oacmab.runner.sweep as sweep

    out = tmpfs / "out"
    run_sweep(config(runs=1), out, InProcessExecutor())
    runs = out / RUNS
    assert _mount("--bind", str(runs), str(runs))
    assert _mount("-o", "remount,ro,bind", str(runs))
    computed = []
    real = sweep.execute_task
    monkeypatch.setattr(sweep, "execute_task", lambda task: computed.append(task) or real(task))
    cfg = _write_config(tmp_path, runs=2)
    assert main(["run", str(cfg), "--out", str(out), "-j", "1"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert str(runs) in line and "Read-only file system" in line
    assert computed == []  # nothing computed, so nothing thrown away
    assert len(finished_runs(out)) == 2  # the finished runs are kept
    subprocess.run(["umount", str(runs)], check=True)
    assert main(["run", str(cfg), "--out", str(out), "-j", "1"]) == 0
    assert len(finished_runs(out)) == 4


def test_a_full_disk_keeps_finished_runs_and_the_computed_run(
    tmpfs: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # the spill directory's filesystem
    cfg = _write_config(tmp_path, runs=20)
    out = tmpfs / "out"
    assert main(["run", str(cfg), "--out", str(out), "-j", "1", "--progress", "never"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "No space left on device" in line and str(out / RUNS) in line
    kept = finished_runs(out)
    assert 0 < len(kept) < 40
    assert f"{len(kept)} finished runs are kept" in line
    # the run computed but not written is kept outside the full disk, nothing is lost
    spill = tmp_path / "oacmab-spill"
    assert f"1 computed run that could not be written is kept in {spill}" in line
    assert "computed again" not in line
    assert len(list(spill.glob("*/runs/s*"))) == 1
    scan = scan_runs(out, checksum=True, deep=True)
    assert len(scan.ok) == len(kept) and not scan.damaged and not scan.stray
    assert not [p for p in (out / RUNS).iterdir() if p.name.startswith(".tmp-")]
    assert _mount("-o", "remount,size=16m", str(tmpfs))
    assert main(["run", str(cfg), "--out", str(out), "-j", "1", "--progress", "never"]) == 0
    err = capsys.readouterr().err
    assert f"{40 - len(kept) - 1} new, {len(kept) + 1} already there" in err
    assert "1 kept from a failed write moved in" in err
    assert not list(spill.glob("*/runs"))
    run_sweep(config(runs=20), tmp_path / "fresh", InProcessExecutor())
    pd.testing.assert_frame_equal(
        comparable(load_results(out)), comparable(load_results(tmp_path / "fresh"))
    )


def test_simulated_enospc_on_a_write_is_one_error_and_loses_nothing_finished(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Without root: the Parquet writer raises ENOSPC from the third run on (in the spill
    directory too)."""
    import pyarrow.parquet as pq

    real = pq.write_table
    calls = {"n": 0}

    def full(table, where, **kw):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        if calls["n"] >= 5:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(table, where, **kw)

    monkeypatch.setattr(pq, "write_table", full)
    out = tmp_path / "out"
    with pytest.raises(StorageError) as info:
        run_sweep(config(), out, InProcessExecutor())
    message = str(info.value)
    assert info.value.errno == errno.ENOSPC and "\n" not in message
    assert "s000_r00002" in message and "No space left on device" in message
    assert "2 finished runs are kept" in message
    assert "1 computed run could be kept nowhere and will be computed again" in message
    assert list(finished_runs(out)) == [(0, 0), (0, 1)]
    monkeypatch.setattr(pq, "write_table", real)
    report = run_sweep(config(), out, InProcessExecutor())
    assert (report.skipped, report.completed) == (2, 4)
    run_sweep(config(), tmp_path / "fresh", InProcessExecutor())
    pd.testing.assert_frame_equal(
        comparable(load_results(out)), comparable(load_results(tmp_path / "fresh"))
    )


def test_files_and_directories_follow_the_umask(tmp_path: Path) -> None:
    old = os.umask(0o022)
    try:
        out = tmp_path / "out"
        run_sweep(config(runs=1), out, InProcessExecutor())
        # a damaged run: resume moves it to quarantine
        shutil.rmtree(out / RUNS / "s000_r00000")
        shutil.copytree(out / RUNS / "s001_r00000", out / RUNS / "s000_r00000")
        run_sweep(config(runs=1), out, InProcessExecutor())
    finally:
        os.umask(old)
    dirs = [out, out / RUNS, out / "quarantine"]
    files = [out / "manifest.json", out / ".oacmab.lock"]
    for run in (out / RUNS).iterdir():
        dirs.append(run)
        files += list(run.iterdir())
    files += list((out / "quarantine").glob("*.why.txt"))
    for path in dirs:
        assert stat.S_IMODE(path.stat().st_mode) == 0o755, path
    for path in files:
        assert stat.S_IMODE(path.stat().st_mode) == 0o644, path
