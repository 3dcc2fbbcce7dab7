"""Scaling laws on record: one AIF decision against K, F, M, C, and sweep throughput vs workers.

    python benchmarks/scaling.py                 # the whole benchmark (about 5-10 min)
    python benchmarks/scaling.py --quick         # a 1-2 minute version (fewer points)
    python benchmarks/scaling.py --only decision # or --only sweep

1. **One decision** (``expected_free_energy`` of every site, the computation behind
   ``oacmab.policy.ActiveInference``, as timed by ``benchmarks/decision.py``) with one size
   varied at a time around the base point K=15, C=3, F=12, M=10. The problems are built by
   ``benchmarks/decision.py``'s ``build_problem`` (imported, sizes set for the call): beliefs of
   exactly M mixands from PSDA updates and Runnalls reductions. Building is slow at large d = C F
   (Runnalls in d = 240 at C = 20), so ``--sites`` distinct sites (default 5) are built per
   (C, F, M) and repeated to K sites: every site is still solved in full (the kernel does
   K * M * F Laplace solves whatever the beliefs), so the work is that of K sites. Time: the
   median CPU time of this thread over repetitions (one thread: ``*_NUM_THREADS=1`` and
   threadpoolctl). Memory: the ``tracemalloc`` peak during one call above what was allocated
   before it; tracemalloc sees Python objects, numpy arrays and the compiled kernel's arrays
   (numba allocates through CPython's raw allocator), not the interpreter's stack or the
   shared libraries. The slopes are fitted by least squares in log-log, over the whole range
   and over the points at or above the base value (the asymptotic regime).
2. **Sweep throughput** (agent-steps per second of wall time) against workers, through
   ``oacmab.runner.run_sweep``: the local process executor (``LocalExecutor(n)``, n spawned
   worker processes; the sweep run in this process, as ``--workers 1`` does, for reference),
   and a real Dask cluster given by address, started here (``dask scheduler`` and one
   ``dask worker --nworkers 1 --nthreads 1`` process per worker, from this venv) and shut down
   afterwards. The sweep is the asymptotic study's scenario (K=5, C=3, F=4, aif/psda and
   ts/psda, FP = 0) in lockstep batches of ``--batch-size`` runs. Parallel efficiency =
   throughput(n) / (n * throughput(1)) of the same executor. The load average (as ``uptime``
   prints it) is recorded before and after every point: the machine is shared.

Prints markdown tables; writes a JSON file and the figures ``docs/images/scaling_decision.png``
and ``docs/images/scaling_sweep.png``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import contextlib  # noqa: E402
import datetime as _dt  # noqa: E402
import functools  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import socket  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from collections.abc import Callable, Iterator, Sequence  # noqa: E402
from dataclasses import asdict, dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

_HERE = Path(__file__).resolve().parent
if str(_HERE) not in sys.path:  # imported by the tests: decision.py lives beside this file
    sys.path.insert(0, str(_HERE))

import decision  # noqa: E402  (benchmarks/decision.py: the problem construction)
from _machine import cpu_model  # noqa: E402
from oacmab import expected_free_energy  # noqa: E402

REPO = _HERE.parent
IMAGES = REPO / "docs" / "images"
BASE = {"K": 15, "C": 3, "F": 12, "M": 10}
AXES: dict[str, list[int]] = {
    "K": [5, 10, 15, 25, 50, 100, 200],
    "F": [2, 3, 4, 6, 8, 12, 16, 24, 32],
    "M": [1, 2, 5, 10, 20, 40],
    "C": [1, 2, 3, 5, 10, 20],
}
QUICK_AXES: dict[str, list[int]] = {
    "K": [5, 15, 50, 200],
    "F": [2, 4, 12, 24],
    "M": [1, 5, 10, 40],
    "C": [1, 3, 10],
}
#: Expected log-log slopes of the decision's time and peak memory (docs/scaling.md, 'Expected').
#: C: the time is flat at small C and tends to slope 2 (the logit moments, C^2 F^2 per mixand);
#: both references are drawn.
Slopes = dict[str, tuple[float, ...]]
EXPECTED_TIME: Slopes = {"K": (1.0,), "F": (4.0,), "M": (1.0,), "C": (0.0, 2.0)}
EXPECTED_MEMORY: Slopes = {"K": (1.0,), "F": (2.0,), "M": (1.0,), "C": (0.0,)}
SWEEP_AGENTS = ("aif/psda", "ts/psda")


# ----------------------------------------------------------------------------- pure helpers
def fit_slope(x: Sequence[float], y: Sequence[float]) -> tuple[float, float]:
    """Least-squares line through (log x, log y): ``(slope, intercept)``, so y ~ e^b x^slope.

    Needs at least two points with distinct positive x and positive y.
    """
    xa, ya = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if xa.shape != ya.shape or xa.ndim != 1:
        raise ValueError(f"x and y must be 1-d of equal length, got {xa.shape} and {ya.shape}")
    ok = np.isfinite(xa) & np.isfinite(ya) & (xa > 0) & (ya > 0)
    if xa.size < 2 or not np.all(ok):
        raise ValueError("fit_slope needs >= 2 points with positive, finite x and y")
    lx, ly = np.log(xa), np.log(ya)
    if np.ptp(lx) == 0.0:
        raise ValueError("fit_slope needs at least two distinct x values")
    slope, intercept = np.polyfit(lx, ly, 1)
    return float(slope), float(intercept)


def efficiency(throughputs: dict[int, float]) -> dict[int, float]:
    """Parallel efficiency throughput(n) / (n * throughput(1)), for every n measured."""
    if 1 not in throughputs:
        raise ValueError("efficiency needs the throughput at 1 worker")
    one = throughputs[1]
    return {n: tp / (n * one) for n, tp in throughputs.items()}


def load_average() -> float:
    """The 1-minute load average, as ``uptime`` prints it."""
    return os.getloadavg()[0]


# ----------------------------------------------------------------------------- decisions
@dataclass
class DecisionPoint:
    axis: str
    value: int
    K: int
    C: int
    F: int
    M: int
    solves: int
    repeats: int
    cpu_ms_median: float
    cpu_ms_min: float
    wall_ms_median: float
    peak_bytes: int
    load_before: float
    load_after: float


@contextlib.contextmanager
def _decision_sizes(k: int, c: int, f: int, m: int) -> Iterator[None]:
    """Set benchmarks/decision.py's problem sizes for one ``build_problem`` call."""
    saved = (decision.K, decision.C, decision.F, decision.M)
    decision.K, decision.C, decision.F, decision.M = k, c, f, m
    try:
        yield
    finally:
        decision.K, decision.C, decision.F, decision.M = saved


_BUILT: dict[tuple[int, int, int, int, int], tuple[list[Any], np.ndarray, np.ndarray]] = {}


def build_sites(
    n_sites: int, c: int, f: int, m: int, seed: int
) -> tuple[list[Any], np.ndarray, np.ndarray]:
    """``n_sites`` beliefs of exactly ``m`` mixands (d = c f), contexts, preference; built by
    ``decision.build_problem`` and kept for the rest of the process."""
    key = (n_sites, c, f, m, seed)
    if key not in _BUILT:
        with _decision_sizes(n_sites, c, f, m):
            _BUILT[key] = decision.build_problem(seed)
    return _BUILT[key]


def problem(
    k: int, c: int, f: int, m: int, seed: int = 0, sites: int = 5
) -> tuple[list[Any], np.ndarray, np.ndarray]:
    """A decision problem of ``k`` sites: ``min(k, sites)`` distinct ones, repeated in turn."""
    if min(k, c, m, sites) < 1 or f < 2:
        raise ValueError(f"need K, C, M, sites >= 1 and F >= 2, got {k}, {c}, {f}, {m}, {sites}")
    n = min(k, sites)
    beliefs, xs, pref = build_sites(n, c, f, m, seed)
    order = [i % n for i in range(k)]
    return [beliefs[i] for i in order], xs[order], pref


def _time_calls(fn: Callable[[], Any], n: int, cpus: list[float], walls: list[float]) -> None:
    """Append the thread CPU and wall seconds of ``n`` calls of ``fn``."""
    for _ in range(n):
        wall, cpu = time.perf_counter(), time.thread_time()
        fn()
        cpus.append(time.thread_time() - cpu)
        walls.append(time.perf_counter() - wall)


def peak_bytes(fn: Callable[[], Any]) -> int:
    """tracemalloc peak during one call of ``fn``, above what was traced before it."""
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        tracemalloc.reset_peak()
        fn()
        return int(tracemalloc.get_traced_memory()[1] - before)
    finally:
        tracemalloc.stop()


def measure_points(
    specs: Sequence[tuple[str, int, dict[str, int]]],
    budget_s: float,
    sites: int,
    rounds: int = 5,
    seed: int = 0,
) -> tuple[list[DecisionPoint], list[float]]:
    """Decision points ``(axis, value, sizes)``, timed in ``rounds`` interleaved rounds.

    Every point is built and warmed up first (one call: compiled code, caches); then each round
    times every point in a shuffled order, ``ceil(budget_s / rounds / first call)`` calls each
    (at least one), so that a change of the machine's load hits all points alike rather than
    one axis. Returns the points and the load average at the start of every round.
    """
    rng = np.random.default_rng(seed)
    calls: list[Callable[[], Any]] = []
    per_round: list[int] = []
    for axis, value, sizes in specs:
        tic = time.perf_counter()
        beliefs, xs, pref = problem(sizes["K"], sizes["C"], sizes["F"], sizes["M"], sites=sites)
        call = functools.partial(expected_free_energy, beliefs, xs, pref)
        cpu = time.thread_time()
        call()  # warm-up
        first = max(time.thread_time() - cpu, 1e-6)
        calls.append(call)
        per_round.append(max(1, math.ceil(budget_s / rounds / first)))
        print(
            f"  built {axis}={value}: first call {1e3 * first:.2f} ms "
            f"({time.perf_counter() - tic:.0f} s with the build)",
            file=sys.stderr,
            flush=True,
        )
    cpus: list[list[float]] = [[] for _ in specs]
    walls: list[list[float]] = [[] for _ in specs]
    loads = []
    for r in range(rounds):
        loads.append(load_average())
        for i in rng.permutation(len(specs)):
            _time_calls(calls[i], per_round[i], cpus[i], walls[i])
        print(f"  round {r + 1}/{rounds} (load {loads[-1]:.2f})", file=sys.stderr, flush=True)
    loads.append(load_average())
    points = []
    for (axis, value, sizes), fn, cpu_s, wall_s in zip(specs, calls, cpus, walls, strict=True):
        k, c, f, m = sizes["K"], sizes["C"], sizes["F"], sizes["M"]
        points.append(
            DecisionPoint(
                axis=axis,
                value=value,
                K=k,
                C=c,
                F=f,
                M=m,
                solves=k * m * f,
                repeats=len(cpu_s),
                cpu_ms_median=1e3 * statistics.median(cpu_s),
                cpu_ms_min=1e3 * min(cpu_s),
                wall_ms_median=1e3 * statistics.median(wall_s),
                peak_bytes=peak_bytes(fn),
                load_before=loads[0],
                load_after=loads[-1],
            )
        )
    return points, loads


def decision_point(
    axis: str, value: int, sizes: dict[str, int], budget_s: float, sites: int
) -> DecisionPoint:
    """One decision point measured on its own (``measure_points`` of one)."""
    return measure_points([(axis, value, sizes)], budget_s, sites)[0][0]


def decision_slopes(points: list[DecisionPoint]) -> dict[str, dict[str, float]]:
    """Fitted log-log slopes per axis: time and memory, whole range and at/above the base."""
    out: dict[str, dict[str, float]] = {}
    for axis in ("K", "F", "M", "C"):
        pts = sorted((p for p in points if p.axis == axis), key=lambda p: p.value)
        if len(pts) < 2:
            continue
        upper = [p for p in pts if p.value >= BASE[axis]]
        x = [p.value for p in pts]
        row = {
            "time_all": fit_slope(x, [p.cpu_ms_median for p in pts])[0],
            "memory_all": fit_slope(x, [p.peak_bytes for p in pts])[0],
        }
        if len(upper) >= 2:
            xu = [p.value for p in upper]
            row["time_upper"] = fit_slope(xu, [p.cpu_ms_median for p in upper])[0]
            row["memory_upper"] = fit_slope(xu, [p.peak_bytes for p in upper])[0]
        out[axis] = row
    return out


def run_decisions(
    axes: dict[str, list[int]], budget_s: float, sites: int, rounds: int
) -> tuple[list[DecisionPoint], list[float]]:
    """Every point of ``axes`` (one size varied around :data:`BASE`), on one thread."""
    limiter, note = decision.thread_limiter()
    print(f"decision timings on one thread ({note})", file=sys.stderr)
    specs = [(axis, v, {**BASE, axis: v}) for axis, values in axes.items() for v in values]
    with limiter:
        return measure_points(specs, budget_s, sites, rounds)


# ----------------------------------------------------------------------------- sweeps
@dataclass
class SweepPoint:
    executor: str
    workers: int
    runs: int
    horizon: int
    batch_size: int
    agent_steps: int
    wall_s: float
    steps_per_s: float
    fixed_s: float
    steps_per_s_net: float
    load_before: float
    load_after: float
    efficiency: float = field(default=float("nan"))
    efficiency_net: float = field(default=float("nan"))
    walls: list[float] = field(default_factory=list)
    fixed: list[float] = field(default_factory=list)


def sweep_config(runs: int, horizon: int, seed: int = 20250) -> Any:
    """The asymptotic study's sweep (K=5, C=3, F=4, aif/psda and ts/psda, FP = 0)."""
    from oacmab.config import parse_config
    from oacmab.reproduce.experiments import sweep_config as experiment_config

    return parse_config(experiment_config("asymptotic", runs, horizon, seed))


def timed_sweep(executor: Any, runs: int, horizon: int, batch_size: int) -> float:
    """Wall seconds of ``run_sweep`` into a fresh directory (executor start and stop included)."""
    from oacmab.runner import run_sweep

    config = sweep_config(runs, horizon)
    with tempfile.TemporaryDirectory(prefix="oacmab-scaling-") as tmp:
        tic = time.perf_counter()
        report = run_sweep(
            config, Path(tmp) / "out", executor, progress=False, batch_size=batch_size
        )
        seconds = time.perf_counter() - tic
    if report.completed != runs:
        raise RuntimeError(f"sweep completed {report.completed} of {runs} runs")
    return seconds


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class DaskCluster:
    """A scheduler and ``dask worker`` processes started from this venv's ``dask`` command."""

    def __init__(self, log_dir: Path) -> None:
        self.dask = Path(sys.executable).parent / "dask"
        if not self.dask.exists():
            raise FileNotFoundError(f"{self.dask}: no dask command in this environment")
        self.port = _free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        self.log_dir = log_dir
        self.scheduler: subprocess.Popen[bytes] | None = None
        self.workers: list[subprocess.Popen[bytes]] = []
        self._logs: list[Any] = []

    def _spawn(self, name: str, args: list[str]) -> subprocess.Popen[bytes]:
        log = open(self.log_dir / f"{name}.log", "wb")  # closed in stop()
        self._logs.append(log)
        return subprocess.Popen(
            [str(self.dask), *args], stdout=log, stderr=subprocess.STDOUT, env=dict(os.environ)
        )

    def start(self) -> None:
        self.scheduler = self._spawn(
            "scheduler",
            ["scheduler", "--host", "127.0.0.1", "--port", str(self.port), "--no-dashboard"],
        )
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if self.scheduler.poll() is not None:
                raise RuntimeError(f"dask scheduler exited; see {self.log_dir / 'scheduler.log'}")
            with (
                contextlib.suppress(OSError),
                socket.create_connection(("127.0.0.1", self.port), timeout=1),
            ):
                return
            time.sleep(0.2)
        raise RuntimeError(f"dask scheduler not listening on {self.address} after 60 s")

    def add_worker(self) -> None:
        """One more worker process (1 thread); returns once the scheduler sees it, warmed up
        (``oacmab.sim.simulate_batch`` imported, the compiled kernels loaded from numba's cache)."""
        from distributed import Client

        n = len(self.workers) + 1
        self.workers.append(
            self._spawn(
                f"worker{n}",
                [
                    "worker",
                    self.address,
                    "--nworkers",
                    "1",
                    "--nthreads",
                    "1",
                    "--no-dashboard",
                    "--name",
                    f"scaling-{n}",
                ],
            )
        )
        with Client(self.address, timeout=30) as client:
            client.wait_for_workers(n, timeout=120)
            client.run(_warm_worker)

    def stop(self) -> None:
        """Terminate the workers (their nannies close them), then the scheduler; kill what
        does not exit within 30 s."""
        for group in (self.workers, [self.scheduler] if self.scheduler else []):
            for proc in group:
                if proc.poll() is None:
                    proc.terminate()
            for proc in group:
                try:
                    proc.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(timeout=10)
        for log in self._logs:
            log.close()
        self.workers, self.scheduler, self._logs = [], None, []

    def __enter__(self) -> DaskCluster:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _warm_worker() -> bool:
    """Run on every Dask worker once it is up: a tiny lockstep simulation (with reports), so
    that the compiled kernels are loaded from numba's cache before the timed sweeps (cloudpickle
    ships this function by value when the benchmark runs as ``__main__``)."""
    warm_up()
    return True


def warm_up() -> None:
    """A tiny lockstep simulation of the sweep's scenario: imports and the compiled kernels."""
    from oacmab.sim import AgentSpec, ChannelSpec, ScenarioSpec, simulate_batch

    scenario = ScenarioSpec(n_sites=5, n_context=3, n_labels=4)
    agents = [AgentSpec.parse(a) for a in SWEEP_AGENTS]
    seeds = [np.random.SeedSequence(1, spawn_key=(0, r)) for r in range(2)]
    simulate_batch(scenario, ChannelSpec(fp_rate=0.0), agents, 9, seeds)


def sweep_point(
    name: str, make: Callable[[], Any], workers: int, runs: int, horizon: int, batch_size: int
) -> SweepPoint:
    """One point: a tiny sweep, one lockstep batch of 2 runs x T=8 per worker (the fixed cost:
    executor start-up, process spawn, imports, compiled code loaded, a first round trip), then
    the timed sweep; ``make()`` gives a fresh executor for each."""
    load = load_average()
    fixed = timed_sweep(make(), 2 * workers, 8, 2)
    wall = timed_sweep(make(), runs, horizon, batch_size)
    steps = runs * horizon * len(SWEEP_AGENTS)
    point = SweepPoint(
        executor=name,
        workers=workers,
        runs=runs,
        horizon=horizon,
        batch_size=batch_size,
        agent_steps=steps,
        wall_s=wall,
        steps_per_s=steps / wall,
        fixed_s=fixed,
        steps_per_s_net=steps / (wall - fixed) if wall > fixed else float("nan"),
        load_before=load,
        load_after=load_average(),
        walls=[wall],
        fixed=[fixed],
    )
    print(
        f"  {name} x{workers}: {wall:.1f} s, {point.steps_per_s:,.0f} agent-steps/s, fixed cost "
        f"{fixed:.1f} s (load {point.load_before:.2f} -> {point.load_after:.2f})",
        file=sys.stderr,
        flush=True,
    )
    return point


def merge_repetitions(points: Sequence[SweepPoint]) -> list[SweepPoint]:
    """One point per (executor, workers): the median wall time and fixed cost of its
    repetitions (all kept in ``walls`` and ``fixed``), the first load before, the last after."""
    groups: dict[tuple[str, int], list[SweepPoint]] = {}
    for p in points:
        groups.setdefault((p.executor, p.workers), []).append(p)
    out = []
    for (name, n), reps in groups.items():
        wall = statistics.median(p.wall_s for p in reps)
        fixed = statistics.median(p.fixed_s for p in reps)
        steps = reps[0].agent_steps
        out.append(
            SweepPoint(
                executor=name,
                workers=n,
                runs=reps[0].runs,
                horizon=reps[0].horizon,
                batch_size=reps[0].batch_size,
                agent_steps=steps,
                wall_s=wall,
                steps_per_s=steps / wall,
                fixed_s=fixed,
                steps_per_s_net=steps / (wall - fixed) if wall > fixed else float("nan"),
                load_before=reps[0].load_before,
                load_after=reps[-1].load_after,
                walls=[w for p in reps for w in p.walls],
                fixed=[f for p in reps for f in p.fixed],
            )
        )
    return out


def run_sweeps(
    workers: Sequence[int],
    runs: int,
    horizon: int,
    batch_size: int,
    dask: bool = True,
    in_process: bool = True,
    reps: int = 1,
) -> tuple[list[SweepPoint], dict[str, Any]]:
    """Local and Dask points by worker count, ``reps`` repetitions each with the executors
    taking turns (a burst of load hits them alike), merged by their medians; at one worker
    also the sweep in this process (what ``--workers 1`` does), for reference."""
    from oacmab.runner import InProcessExecutor, LocalExecutor, make_executor

    extra: dict[str, Any] = {}
    timed_sweep(LocalExecutor(2), 4, 8, 2)  # numba's cache filled, files in the page cache
    raw: list[SweepPoint] = []
    with contextlib.ExitStack() as stack:
        cluster = None
        if dask:
            log_dir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="oacmab-dask-")))
            cluster = stack.enter_context(DaskCluster(log_dir))
            extra["dask_address"] = cluster.address
        for n in sorted(workers):
            if cluster is not None:
                while len(cluster.workers) < n:
                    cluster.add_worker()
            for _ in range(reps):  # the executors take turns at every repetition
                if in_process and n == 1:
                    here = InProcessExecutor
                    raw.append(sweep_point("in-process", here, 1, runs, horizon, batch_size))
                local = functools.partial(LocalExecutor, n)
                raw.append(sweep_point("local", local, n, runs, horizon, batch_size))
                if cluster is not None:
                    remote = functools.partial(make_executor, "dask", scheduler=cluster.address)
                    raw.append(sweep_point("dask", remote, n, runs, horizon, batch_size))
    points = merge_repetitions(raw)
    for name in ("in-process", "local", "dask"):
        mine = [p for p in points if p.executor == name]
        if any(p.workers == 1 for p in mine):
            eff = efficiency({p.workers: p.steps_per_s for p in mine})
            eff_net = efficiency({p.workers: p.steps_per_s_net for p in mine})
            for p in mine:
                p.efficiency = eff[p.workers]
                p.efficiency_net = eff_net[p.workers]
    return points, extra


# ----------------------------------------------------------------------------- output
def decision_tables(points: list[DecisionPoint], slopes: dict[str, dict[str, float]]) -> str:
    lines = [
        "| varied | K | C | F | M | Laplace solves | reps | median CPU [ms] | min CPU [ms] "
        "| µs per solve | peak memory [MB] |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for p in points:
        lines.append(
            f"| {p.axis}={p.value} | {p.K} | {p.C} | {p.F} | {p.M} | {p.solves} | {p.repeats} | "
            f"{p.cpu_ms_median:.3f} | {p.cpu_ms_min:.3f} | "
            f"{1e3 * p.cpu_ms_median / p.solves:.2f} | {p.peak_bytes / 1e6:.3f} |"
        )
    lines += [
        "",
        "| axis | range | time slope expected | fitted (all) | fitted (≥ base) "
        "| memory slope expected | fitted (all) | fitted (≥ base) |",
        "|---|---|---|---:|---:|---|---:|---:|",
    ]
    for axis, row in slopes.items():
        values = sorted(p.value for p in points if p.axis == axis)
        lines.append(
            f"| {axis} | {values[0]}..{values[-1]} | "
            f"{' → '.join(f'{s:g}' for s in EXPECTED_TIME[axis])} | {row['time_all']:.2f} | "
            f"{row.get('time_upper', float('nan')):.2f} | "
            f"{' → '.join(f'{s:g}' for s in EXPECTED_MEMORY[axis])} | "
            f"{row['memory_all']:.2f} | {row.get('memory_upper', float('nan')):.2f} |"
        )
    return "\n".join(lines)


def _spread(values: Sequence[float]) -> str:
    return f" ({min(values):.1f} to {max(values):.1f})" if len(values) > 1 else ""


def sweep_table(points: list[SweepPoint]) -> str:
    lines = [
        "| executor | workers | wall [s], median (min to max) | agent-steps/s | efficiency "
        "| fixed cost [s] "
        "| agent-steps/s net of it | efficiency net | load before → after |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    order = {"in-process": 0, "local": 1, "dask": 2}
    for p in sorted(points, key=lambda p: (order.get(p.executor, 3), p.workers)):
        lines.append(
            f"| {p.executor} | {p.workers} | {p.wall_s:.1f}{_spread(p.walls)} | "
            f"{p.steps_per_s:,.0f} | "
            f"{p.efficiency:.2f} | {p.fixed_s:.1f} | {p.steps_per_s_net:,.0f} | "
            f"{p.efficiency_net:.2f} | {p.load_before:.2f} → {p.load_after:.2f} |"
        )
    return "\n".join(lines)


def _save(fig: Any, path: Path) -> None:
    from oacmab.plots.figures import DPI

    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight", dpi=DPI)


def _reference(ax: Any, x: np.ndarray, slope: float, x0: float, y0: float, style: str) -> None:
    ax.plot(x, y0 * (x / x0) ** slope, style, color="0.45", lw=0.9, label=f"slope {slope:g}")


def plot_decisions(
    points: list[DecisionPoint], slopes: dict[str, dict[str, float]], path: Path
) -> None:
    """2 x 4 panels: decision time (top) and peak memory (bottom) against K, F, M, C."""
    import matplotlib as mpl
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import NullFormatter

    from oacmab.plots.figures import STYLE

    names = {"K": "sites K", "F": "labels F", "M": "mixands per site M", "C": "context C"}
    with mpl.rc_context(STYLE):
        fig = Figure(figsize=(10, 4.8), layout="constrained")
        FigureCanvasAgg(fig)  # the Agg canvas for this figure only: no pyplot, no backend switch
        axes = fig.subplots(2, 4)
        for j, axis in enumerate(("K", "F", "M", "C")):
            pts = sorted((p for p in points if p.axis == axis), key=lambda p: p.value)
            if not pts:
                continue
            x = np.array([p.value for p in pts], dtype=float)
            rows: tuple[tuple[str, np.ndarray, dict[str, tuple[float, ...]], str], ...] = (
                ("time", np.array([p.cpu_ms_median for p in pts]), EXPECTED_TIME, "CPU ms"),
                ("memory", np.array([p.peak_bytes / 1e6 for p in pts]), EXPECTED_MEMORY, "MB"),
            )
            for i, (what, y, expected, unit) in enumerate(rows):
                ax = axes[i, j]
                fitted = slopes.get(axis, {}).get(f"{what}_upper", float("nan"))
                ax.loglog(
                    x,
                    y,
                    "o-",
                    color="tab:orange",
                    ms=3.5,
                    label=f"measured (fit ≥ base: {fitted:.2f})",
                )
                refs = expected[axis]
                for n, slope in enumerate(refs):
                    # anchored at the last point, or the first for the flat (small C) reference
                    at = 0 if (len(refs) > 1 and n == 0) else -1
                    _reference(ax, x, slope, x[at], y[at], "--" if n == len(refs) - 1 else ":")
                ax.axvline(BASE[axis], color="0.8", lw=0.8, zorder=0)
                ax.set_ylim(y.min() / 2.5, y.max() * 2.5)
                ax.set_xticks(x, labels=[f"{v:g}" for v in x])
                ax.xaxis.set_minor_formatter(NullFormatter())
                ax.yaxis.set_minor_formatter(NullFormatter())
                ax.set_xlabel(names[axis])
                if j == 0:
                    ax.set_ylabel(f"decision {what} [{unit}]")
                ax.legend(loc="upper left")
        fig.suptitle(
            "One AIF decision (EFE of every site), one thread; base K=15, C=3, F=12, M=10 "
            "(grey line); top: median CPU time, bottom: tracemalloc peak"
        )
        _save(fig, path)


def plot_sweeps(points: list[SweepPoint], path: Path) -> None:
    """Throughput and parallel efficiency against workers, local vs Dask."""
    import matplotlib as mpl
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from oacmab.plots.figures import STYLE

    colors = {"local": "tab:blue", "dask": "tab:orange", "in-process": "0.3"}
    with mpl.rc_context(STYLE):
        fig = Figure(figsize=(8, 3.2), layout="constrained")
        FigureCanvasAgg(fig)
        ax_tp, ax_eff = fig.subplots(1, 2)
        for p in points:
            if p.executor == "in-process":
                ax_tp.plot([1], [p.steps_per_s], "D", color="0.3", ms=4, label="in-process")
        for name in ("local", "dask"):
            mine = sorted((p for p in points if p.executor == name), key=lambda p: p.workers)
            if not mine:
                continue
            n = np.array([p.workers for p in mine])
            tp = np.array([p.steps_per_s for p in mine])
            net = np.array([p.steps_per_s_net for p in mine])
            c = colors[name]
            ax_tp.plot(n, tp, "o-", color=c, label=f"{name} (end to end)")
            ax_tp.plot(n, net, "s--", color=c, mfc="none", ms=4, lw=0.9, label=f"{name}, net")
            if mine[0].workers == 1:
                ax_tp.plot(n, n * tp[0], ":", color=c, lw=0.8, label=f"{name}: n x 1 worker")
                ax_eff.plot(n, [p.efficiency for p in mine], "o-", color=c, label=name)
                ax_eff.plot(
                    n, [p.efficiency_net for p in mine], "s--", color=c, mfc="none", ms=4,
                    lw=0.9, label=f"{name}, net of the fixed cost",
                )  # fmt: skip
            for p in mine:
                ax_tp.annotate(
                    f"{p.load_before:.1f}",
                    (p.workers, p.steps_per_s),
                    fontsize=5,
                    xytext=(3, -7),
                    textcoords="offset points",
                    color=colors[name],
                )
        cores = os.cpu_count() or 1
        for ax in (ax_tp, ax_eff):
            ax.axvline(cores, color="0.6", lw=0.8, ls="--", zorder=0)
            ax.set_xlabel("workers")
            ax.set_xticks(sorted({p.workers for p in points}))
        ax_tp.set_ylabel("agent-steps per second (wall)")
        ax_tp.set_ylim(bottom=0)
        ax_eff.set_ylabel("parallel efficiency tp(n) / (n tp(1))")
        ax_eff.set_ylim(0, 1.15)
        ax_eff.axhline(1.0, color="0.6", lw=0.8)
        ax_eff.plot([], [], " ", label=f"vertical line: {cores} cores")
        ax_tp.legend(loc="upper left")
        ax_eff.legend(loc="lower left")
        p0 = points[0]
        fig.suptitle(
            f"Sweep throughput: K=5, C=3, F=4, {p0.runs} runs x T={p0.horizon} x 2 agents, "
            f"lockstep batches of {p0.batch_size} (numbers: load average before)"
        )
        _save(fig, path)


# ----------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer points, short sweeps")
    parser.add_argument("--only", choices=("decision", "sweep"), default=None)
    parser.add_argument("--sites", type=int, default=None, help="distinct sites built (5)")
    parser.add_argument("--budget", type=float, default=None, help="CPU s per decision point")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved timing rounds")
    parser.add_argument("--workers", default=None, help="worker counts, e.g. 1,2,3,4")
    parser.add_argument("--runs", type=int, default=None, help="runs of each sweep point (240)")
    parser.add_argument("--horizon", type=int, default=None, help="T of each sweep (500)")
    parser.add_argument("--batch-size", type=int, default=None, help="runs per batch (20)")
    parser.add_argument("--reps", type=int, default=None, help="repetitions per sweep point (3)")
    parser.add_argument("--no-dask", action="store_true", help="local executor only")
    parser.add_argument(
        "--no-in-process", action="store_true", help="skip the in-process reference point"
    )
    parser.add_argument("--json", type=Path, default=IMAGES / "scaling_results.json")
    parser.add_argument("--images", type=Path, default=IMAGES, help="where the figures go")
    args = parser.parse_args(argv)
    quick = args.quick
    sites = args.sites or (3 if quick else 5)
    budget = args.budget or (0.3 if quick else 1.5)
    rounds = args.rounds
    reps = args.reps or (1 if quick else 3)
    workers = [int(w) for w in (args.workers or ("1,2" if quick else "1,2,3,4")).split(",")]
    runs = args.runs or (80 if quick else 240)
    horizon = args.horizon or (200 if quick else 500)
    batch = args.batch_size or (10 if quick else 20)
    if (
        sites < 1
        or budget <= 0
        or runs < 1
        or horizon < 1
        or batch < 1
        or min(workers) < 1
        or rounds < 1
    ):
        parser.error(
            "--sites, --budget, --rounds, --reps, --runs, --horizon, --batch-size, --workers: > 0"
        )

    started = _dt.datetime.now(_dt.UTC)
    result: dict[str, Any] = {
        "date": started.isoformat(timespec="seconds"),
        "machine": f"{os.cpu_count()} x {cpu_model()}",
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "load_start": list(os.getloadavg()),
        "quick": quick,
    }
    out: list[str] = [
        f"# Scaling ({started:%Y-%m-%d %H:%M} UTC, {result['machine']}, "
        f"load average {result['load_start'][0]:.2f} at the start)\n"
    ]
    if args.only in (None, "decision"):
        points, round_loads = run_decisions(QUICK_AXES if quick else AXES, budget, sites, rounds)
        slopes = decision_slopes(points)
        result["decision"] = {
            "base": BASE,
            "sites_built": sites,
            "rounds": rounds,
            "load_per_round": round_loads,
            "points": [asdict(p) for p in points],
            "slopes": slopes,
            "expected_time": EXPECTED_TIME,
            "expected_memory": EXPECTED_MEMORY,
        }
        plot_decisions(points, slopes, args.images / "scaling_decision.png")
        out += [
            f"## One decision (one thread; {sites} distinct sites repeated to K)\n",
            decision_tables(points, slopes),
            "",
        ]
    if args.only in (None, "sweep"):
        spoints, extra = run_sweeps(
            workers,
            runs,
            horizon,
            batch,
            dask=not args.no_dask,
            in_process=not args.no_in_process,
            reps=reps,
        )
        result["sweep"] = {"points": [asdict(p) for p in spoints], **extra}
        plot_sweeps(spoints, args.images / "scaling_sweep.png")
        out += [
            f"## Sweep throughput ({runs} runs x T={horizon} x {len(SWEEP_AGENTS)} agents, "
            f"batches of {batch}; {reps} repetitions per point, medians)\n",
            sweep_table(spoints),
            "",
            "Fixed cost: the wall time of a tiny sweep (one lockstep batch of 2 runs x T=8 per "
            "worker) measured just before each point (executor start-up, process spawn, imports, "
            "compiled code loaded, connection, a first round trip); 'net' subtracts it from the "
            "point's wall time. The Dask workers are started and warmed up outside the timed "
            "sweeps; local workers are spawned by each sweep. 'in-process': the sweep in this "
            "process (what --workers 1 does), simulation and writes in turn.",
            "",
        ]
    result["load_end"] = list(os.getloadavg())
    result["seconds"] = (_dt.datetime.now(_dt.UTC) - started).total_seconds()
    out.append(
        f"Load average at the end {result['load_end'][0]:.2f}; "
        f"the benchmark took {result['seconds']:.0f} s."
    )
    print("\n".join(out))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
