"""benchmarks/scaling.py's pure helpers and one tiny measurement, so the script cannot rot.

Nothing here is timed against a threshold: the measurements only have to be positive and
finite, the slope fit has to recover a slope it was given.
"""

from __future__ import annotations

import importlib.util
import math
import os
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "scaling.py"
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


@pytest.fixture(scope="module")
def scaling() -> ModuleType:
    # the benchmark pins the thread pools in os.environ at import: undo that for other tests
    saved = {var: os.environ.get(var) for var in _THREAD_VARS}
    try:
        spec = importlib.util.spec_from_file_location("scaling_bench", BENCH)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules["scaling_bench"] = module
        spec.loader.exec_module(module)
    finally:
        for var, value in saved.items():
            if value is None:
                os.environ.pop(var, None)
            else:
                os.environ[var] = value
    return module


def test_fit_slope_recovers_a_known_power_law(scaling: ModuleType) -> None:
    x = np.geomspace(2.0, 200.0, 9)
    slope, intercept = scaling.fit_slope(x, 3.0 * x**2.5)
    assert slope == pytest.approx(2.5, abs=1e-12)
    assert intercept == pytest.approx(math.log(3.0), abs=1e-12)
    rng = np.random.default_rng(0)
    noisy = 0.2 * x**-1.0 * np.exp(rng.normal(0.0, 0.01, x.shape))
    assert scaling.fit_slope(x, noisy)[0] == pytest.approx(-1.0, abs=0.05)


@pytest.mark.parametrize(
    ("x", "y"),
    [([1.0], [1.0]), ([1.0, 2.0], [1.0, 0.0]), ([0.0, 2.0], [1.0, 2.0]), ([3.0, 3.0], [1.0, 2.0])],
)
def test_fit_slope_rejects_what_it_cannot_fit(scaling: ModuleType, x: list, y: list) -> None:
    with pytest.raises(ValueError, match="fit_slope"):
        scaling.fit_slope(x, y)


def test_efficiency(scaling: ModuleType) -> None:
    assert scaling.efficiency({1: 10.0, 2: 15.0, 4: 20.0}) == {1: 1.0, 2: 0.75, 4: 0.5}
    with pytest.raises(ValueError, match="1 worker"):
        scaling.efficiency({2: 15.0})


def test_problem_repeats_the_built_sites(scaling: ModuleType) -> None:
    beliefs, xs, pref = scaling.problem(k=5, c=2, f=3, m=2, sites=2)
    assert len(beliefs) == 5 and xs.shape == (5, 2) and pref.shape == (3,)
    assert beliefs[2] is beliefs[0] and beliefs[3] is beliefs[1]
    assert all(b.n_components == 2 and b.dim == 6 for b in beliefs)
    np.testing.assert_array_equal(xs[4], xs[0])
    with pytest.raises(ValueError, match="F >= 2"):
        scaling.problem(k=2, c=1, f=1, m=1)


def test_one_tiny_decision_point_and_its_outputs(scaling: ModuleType, tmp_path: Path) -> None:
    sizes = {"K": 3, "C": 1, "F": 2, "M": 2}
    points = [
        scaling.decision_point("K", k, {**sizes, "K": k}, budget_s=0.01, sites=2) for k in (2, 3)
    ]
    for p in points:
        assert p.repeats >= 5 and p.solves == p.K * p.M * p.F
        for value in (p.cpu_ms_median, p.cpu_ms_min, p.wall_ms_median, p.peak_bytes):
            assert math.isfinite(value) and value > 0
    slopes = scaling.decision_slopes(points)
    assert set(slopes) == {"K"} and math.isfinite(slopes["K"]["time_all"])
    table = scaling.decision_tables(points, slopes)
    assert "| K=2 |" in table and "| K | 2..3 |" in table
    scaling.plot_decisions(points, slopes, tmp_path / "decision.png")
    assert (tmp_path / "decision.png").stat().st_size > 0


def test_sweep_table_and_figure_from_given_points(scaling: ModuleType, tmp_path: Path) -> None:
    points = [
        scaling.SweepPoint(
            "local", n, 10, 5, 5, 100, 100 / tp, tp, 1.0, 100 / (100 / tp - 1), 1.0, 1.0
        )
        for n, tp in ((1, 10.0), (2, 18.0))
    ]
    eff = scaling.efficiency({p.workers: p.steps_per_s for p in points})
    eff_net = scaling.efficiency({p.workers: p.steps_per_s_net for p in points})
    for p in points:
        p.efficiency = eff[p.workers]
        p.efficiency_net = eff_net[p.workers]
    table = scaling.sweep_table(points)
    assert "| local | 2 |" in table and "0.90" in table
    scaling.plot_sweeps(points, tmp_path / "sweep.png")
    assert (tmp_path / "sweep.png").stat().st_size > 0


def test_repetitions_merge_to_their_medians(scaling: ModuleType) -> None:
    def rep(wall: float, fixed: float, load: float) -> object:
        return scaling.SweepPoint(
            "dask", 2, 10, 5, 5, 100, wall, 100 / wall, fixed, 0.0, load, load + 1,
            walls=[wall], fixed=[fixed],
        )  # fmt: skip

    reps = [rep(4.0, 1.0, 1.0), rep(2.0, 3.0, 2.0), rep(3.0, 2.0, 3.0)]
    (merged,) = scaling.merge_repetitions(reps)
    assert (merged.executor, merged.workers, merged.wall_s, merged.fixed_s) == ("dask", 2, 3.0, 2.0)
    assert merged.steps_per_s == pytest.approx(100 / 3.0)
    assert merged.steps_per_s_net == pytest.approx(100.0)
    assert merged.walls == [4.0, 2.0, 3.0] and merged.fixed == [1.0, 3.0, 2.0]
    assert (merged.load_before, merged.load_after) == (1.0, 4.0)
    assert "3.0 (2.0 to 4.0)" in scaling.sweep_table([merged])
