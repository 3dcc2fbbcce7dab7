"""End to end: every experiment of ``oacmab reproduce`` with few runs and a short horizon."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pandas as pd
import pytest

from oacmab import load_reports, load_results
from oacmab.reproduce import EXPERIMENTS, ExecutorChoice, ReproduceError, redraw, reproduce

FIGURES = {
    "human-benefit": ["result_1"],
    "site-transitions": ["pulled_arm_transition"],
    "varying-fp": ["varying_FP"],
    "posterior-transitions": ["estimates_transitions"],
    "asymptotic": ["asymptotic", "hist"],
}


def _check_figure(stem: Path) -> None:
    png, pdf = stem.with_suffix(".png"), stem.with_suffix(".pdf")
    assert png.stat().st_size > 5_000 and pdf.stat().st_size > 2_000
    assert pdf.read_bytes()[:5] == b"%PDF-"
    img = mpimg.imread(png)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200
    # not a blank canvas: a real plot has many distinct pixel values
    assert np.unique(img.reshape(-1, img.shape[-1]), axis=0).shape[0] > 50


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    out = tmp_path_factory.mktemp("reproduce")
    summary = reproduce(
        "all",
        out,
        runs=3,
        horizon=12,
        executor=ExecutorChoice("local", 1),
        progress=False,
        log=lambda _msg: None,
    )
    return out, summary


def test_every_experiment_runs_end_to_end(reproduced) -> None:
    out, summary = reproduced
    assert set(summary.seconds) == set(EXPERIMENTS)
    for stems in FIGURES.values():
        for stem in stems:
            _check_figure(out / "figures" / stem)
    for name in ("human-benefit", "site-transitions", "varying-fp", "asymptotic"):
        steps = load_results(out / name)
        assert set(steps.t) == set(range(1, 13))
        assert steps.groupby(["scenario", "agent"]).run.nunique().eq(3).all()
        assert isinstance(load_reports(out / name), pd.DataFrame)
    hb = load_results(out / "human-benefit")
    assert set(hb.scenario) == {"K5-C3-F4", "K10-C3-F4", "K10-C6-F8", "K15-C3-F12"}
    assert len(set(hb.agent)) == 10
    vf = load_results(out / "varying-fp")
    assert sorted(set(vf.fp_rate)) == [0.2, 0.4, 0.6]
    marg = pd.read_parquet(out / "posterior-transitions" / "marginals.parquet")
    assert set(marg.agent) == {"aif/psda", "aif/naive", "aif/none"}
    assert np.allclose(marg.groupby(["agent", "t", "param"]).weight.sum(), 1.0)
    report = (out / "report.md").read_text()
    for claim in ("Claim 1", "Claim 2", "Claim 3", "Claim 4"):
        assert claim in report
    assert "Not checked" not in report
    assert "wall time" in report


def test_rerun_keeps_finished_runs_and_plot_redraws(reproduced) -> None:
    out, _ = reproduced
    before = load_results(out / "varying-fp")
    timings = json.loads((out / "timings.json").read_text())
    assert set(timings) == set(EXPERIMENTS)
    assert all(t["computed"] > 0 and t["seconds"] > 0 for t in timings.values())
    again = reproduce(
        "varying-fp",
        out,
        runs=3,
        horizon=12,
        executor=ExecutorChoice("local", 1),
        progress=False,
        log=lambda _msg: None,
    )
    assert again.computed["varying-fp"] == 0 and again.kept["varying-fp"] == 9
    pd.testing.assert_frame_equal(load_results(out / "varying-fp"), before)
    # a call that computed nothing keeps the wall time of the call that did
    assert json.loads((out / "timings.json").read_text()) == timings
    for stem in FIGURES["varying-fp"]:
        (out / "figures" / f"{stem}.png").unlink()
    figures, report = redraw(out)
    assert (out / "figures" / "varying_FP.png").exists()
    assert len(figures) == 2 * sum(len(v) for v in FIGURES.values())
    assert report.exists()


def test_bad_input_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ReproduceError, match="available: human-benefit"):
        reproduce("nonsense", tmp_path)
    with pytest.raises(ReproduceError, match="--runs"):
        reproduce("asymptotic", tmp_path, runs=0)
    with pytest.raises(ReproduceError, match="--horizon"):
        reproduce("asymptotic", tmp_path, horizon=0)
    with pytest.raises(ReproduceError, match="no stored results"):
        redraw(tmp_path)


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "oacmab", *args], capture_output=True, text=True, timeout=300
    )


def test_cli_reproduce_and_plot(tmp_path: Path) -> None:
    out = tmp_path / "out"
    done = _cli("reproduce", "posterior-transitions", "--out", str(out), "--horizon", "8")
    assert done.returncode == 0, done.stderr
    _check_figure(out / "figures" / "estimates_transitions")
    (out / "figures" / "estimates_transitions.png").unlink()
    replot = _cli("plot", str(out))
    assert replot.returncode == 0, replot.stderr
    _check_figure(out / "figures" / "estimates_transitions")
    other = _cli("reproduce", "posterior-transitions", "--out", str(out), "--horizon", "9")
    assert other.returncode == 2 and "other settings" in other.stderr


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["reproduce", "fig9", "--out", "X"], "available: human-benefit, site-transitions"),
        (["reproduce", "all", "--out", "X", "--runs", "0"], "--runs must be >= 1"),
        (["reproduce", "all", "--out", "X", "--horizon", "-3"], "--horizon must be >= 1"),
        (["reproduce", "all", "--out", "X", "--runs", "many"], "--runs 'many' is not an integer"),
        (["plot", "X"], "no stored results"),
    ],
)
def test_cli_bad_input_one_line_no_traceback(tmp_path: Path, args: list[str], needle: str) -> None:
    args = [str(tmp_path / "x") if a == "X" else a for a in args]
    done = _cli(*args)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("oacmab: error:"), done.stderr
    assert needle in lines[0]
    assert "Traceback" not in done.stderr
    assert not (tmp_path / "x").exists()
