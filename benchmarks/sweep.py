"""Sweeps in lockstep against per-run simulation, measured in one run of this script.

    python benchmarks/sweep.py                      # throughput + the asymptotic study at 20 %
    python benchmarks/sweep.py --fraction 1         # the asymptotic study at the paper's counts
    python benchmarks/sweep.py --quick              # a smoke run (small counts)

The setting is that of ``oacmab reproduce asymptotic``: K=5, C=3, F=4, agents aif/psda and
ts/psda, FP = 0 (single-Gaussian beliefs), reports every 4 steps, T = 1000, 1000 runs.

1. **Throughput** (agent-steps per second): ``simulate`` run by run against
   ``simulate_batch`` over R runs, in this process; the median of ``--reps`` repetitions, as
   wall time and as CPU time of this process (the machine is shared: CPU time is less
   disturbed by the other processes, and the ratio is what to compare).
2. **The asymptotic study** through the real sweep machinery (``run_sweep``, ``--workers``
   local processes, Parquet writes): with lockstep batches (``batch_size="auto"``) on
   ``--fraction`` of the paper's 1000 runs, and per run (``batch_size=1``) on
   ``--per-run-runs`` runs; both extrapolated linearly to 1000 runs when measured on fewer
   (labelled "extrapolated"; a sweep's fixed cost, measured on a one-step sweep, is not
   scaled).

Prints a markdown table with the date, the machine and its load average.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import statistics
import tempfile
import time
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from _machine import cpu_model  # benchmarks/_machine.py, beside this script
from oacmab.config import parse_config
from oacmab.reproduce.experiments import sweep_config
from oacmab.runner import run_sweep
from oacmab.runner.batch import resolve_batch_size
from oacmab.sim import AgentSpec, ChannelSpec, ScenarioSpec, simulate, simulate_batch

PAPER_RUNS = 1000
PAPER_HORIZON = 1000
AGENTS = ("aif/psda", "ts/psda")


def _timed(fn: Any) -> tuple[float, float]:
    """(wall seconds, CPU seconds of this process) of ``fn()``."""
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - wall, time.process_time() - cpu


def throughput(horizon: int, lock_runs: int, per_runs: int, reps: int) -> dict[str, float]:
    """Agent-steps per second (median of ``reps``), wall and CPU, per-run and lockstep."""
    scenario = ScenarioSpec(n_sites=5, n_context=3, n_labels=4)
    channel = ChannelSpec(fp_rate=0.0)
    agents = [AgentSpec.parse(a) for a in AGENTS]
    seeds = [np.random.SeedSequence(2026, spawn_key=(0, r)) for r in range(lock_runs)]
    simulate(scenario, channel, agents, 5, seeds[0])  # warm-up: numba's cache, imports
    simulate_batch(scenario, channel, agents, 5, seeds[:2])
    out: dict[str, list[float]] = {k: [] for k in ("per_wall", "per_cpu", "lock_wall", "lock_cpu")}
    for _ in range(reps):  # interleaved, so that a load change hits both alike
        wall, cpu = _timed(
            lambda: [simulate(scenario, channel, agents, horizon, s) for s in seeds[:per_runs]]
        )
        steps = len(agents) * horizon * per_runs
        out["per_wall"].append(steps / wall)
        out["per_cpu"].append(steps / cpu)
        wall, cpu = _timed(lambda: simulate_batch(scenario, channel, agents, horizon, seeds))
        steps = len(agents) * horizon * lock_runs
        out["lock_wall"].append(steps / wall)
        out["lock_cpu"].append(steps / cpu)
    return {k: statistics.median(v) for k, v in out.items()}


def study_seconds(runs: int, horizon: int, workers: int, batch_size: int | str) -> float:
    """Wall seconds of the asymptotic study's sweep with ``runs`` runs (fresh directory)."""
    config = parse_config(sweep_config("asymptotic", runs, horizon, 20250))
    with tempfile.TemporaryDirectory() as tmp:
        tic = time.perf_counter()
        report = run_sweep(
            config, Path(tmp) / "out", workers=workers, progress=False, batch_size=batch_size
        )
        seconds = time.perf_counter() - tic
    assert report.completed == runs
    return seconds


#: Where the time of a step goes: (category, test on "file:function") in order, first match.
_CATEGORIES = (
    ("compiled Newton kernel (numba)", lambda f: "_kernel.py" in f),
    (
        "numpy numerics (einsum, matmul, cholesky, ufuncs)",
        lambda f: f.startswith("~:") and any(k in f for k in ("numpy", "ufunc", "ndarray")),
    ),
    ("pandas (the run's tables)", lambda f: "/pandas/" in f or "/pyarrow/" in f),
    ("numpy Python wrappers", lambda f: "/numpy/" in f),
    ("oacmab Python (objects, validation, per-run loops)", lambda f: "/oacmab/" in f),
)


def profile(horizon: int, lock_runs: int) -> None:
    """cProfile of per-run and lockstep simulation: self time per category, per agent-step."""
    import cProfile
    import pstats

    scenario = ScenarioSpec(n_sites=5, n_context=3, n_labels=4)
    channel = ChannelSpec(fp_rate=0.0)
    agents = [AgentSpec.parse(a) for a in AGENTS]
    seeds = [np.random.SeedSequence(2026, spawn_key=(0, r)) for r in range(lock_runs)]
    simulate(scenario, channel, agents, 5, seeds[0])
    simulate_batch(scenario, channel, agents, 5, seeds[:2])
    cases = {
        "per-run (1 run)": (lambda: simulate(scenario, channel, agents, horizon, seeds[0]), 1),
        f"lockstep (R = {lock_runs})": (
            lambda: simulate_batch(scenario, channel, agents, horizon, seeds),
            lock_runs,
        ),
    }
    print(f"\n### Profile: where an agent-step's time goes (cProfile, T = {horizon})\n")
    table: dict[str, dict[str, float]] = {}
    totals: dict[str, float] = {}
    for name, (fn, runs) in cases.items():
        prof = cProfile.Profile()
        prof.runcall(fn)
        stats = pstats.Stats(prof).stats  # type: ignore[attr-defined]
        steps = len(agents) * horizon * runs
        per: dict[str, float] = {c: 0.0 for c, _ in _CATEGORIES}
        per["other"] = 0.0
        for (file, _line, func), (_cc, _nc, tottime, _ct, _callers) in stats.items():
            key = f"{file}:{func}"
            cat = next((c for c, test in _CATEGORIES if test(key)), "other")
            per[cat] += tottime
        table[name] = {c: v / steps * 1e6 for c, v in per.items()}
        totals[name] = sum(per.values()) / steps * 1e6
    names = list(cases)
    print("| self time per agent-step (us) | " + " | ".join(names) + " |")
    print("| --- | " + " | ".join("---:" for _ in names) + " |")
    for cat in [*(c for c, _ in _CATEGORIES), "other"]:
        print(f"| {cat} | " + " | ".join(f"{table[n][cat]:.1f}" for n in names) + " |")
    print("| **total (under the profiler)** | " + " | ".join(f"{totals[n]:.1f}" for n in names))


#: Other experiments of ``oacmab reproduce``: (name, (K, C, F), FP, agents).
CASES = (
    ("human-benefit K15-C3-F12", (15, 3, 12), 0.0,
     [f"{p}/{f}" for p in ("egreedy", "ucb", "softmax", "ts", "aif") for f in ("none", "psda")]),
    ("varying-fp FP0.4 (mixtures)", (5, 3, 4), 0.4,
     [f"{p}/{f}" for p in ("aif", "ts") for f in ("none", "naive", "psda")]),
)  # fmt: skip


def _each(
    scenario: ScenarioSpec, channel: ChannelSpec, agents: Any, horizon: int, seeds: Any
) -> None:
    """``simulate`` run by run: the arguments of ``simulate_batch``."""
    for seed in seeds:
        simulate(scenario, channel, agents, horizon, seed)


def cases(lock_runs: int, per_runs: int, horizon: int = 100) -> None:
    """CPU seconds per run of other experiments' scenarios, per-run vs lockstep (T = 100)."""
    print(f"\n### Other experiments: CPU seconds per run (T = {horizon})\n")
    print(f"| scenario | agents | per-run ({per_runs} runs) | lockstep (R = {lock_runs}) | ratio |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for name, (k, c, f), fp, names in CASES:
        scenario = ScenarioSpec(n_sites=k, n_context=c, n_labels=f)
        channel = ChannelSpec(fp_rate=fp)
        agents = [AgentSpec.parse(a) for a in names]
        seeds = [np.random.SeedSequence(2026, spawn_key=(0, r)) for r in range(lock_runs)]
        simulate(scenario, channel, agents, 5, seeds[0])
        simulate_batch(scenario, channel, agents, 5, seeds[:2])
        job = (scenario, channel, agents, horizon)
        _, per = _timed(partial(_each, *job, seeds[:per_runs]))
        _, lock = _timed(partial(simulate_batch, *job, seeds))
        per, lock = per / per_runs, lock / lock_runs
        print(f"| {name} | {len(agents)} | {per:.3f} | {lock:.3f} | {per / lock:.1f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--fraction", type=float, default=0.2, help="of the 1000 runs (lockstep)")
    parser.add_argument("--per-run-runs", type=int, default=8, help="runs of the per-run sweep")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--reps", type=int, default=3, help="repetitions of the throughput")
    parser.add_argument("--lock-runs", type=int, default=100, help="R of the throughput test")
    parser.add_argument("--quick", action="store_true", help="small counts (a smoke run)")
    parser.add_argument(
        "--profile", action="store_true", help="only the profile of a step, per-run vs lockstep"
    )
    parser.add_argument(
        "--cases",
        action="store_true",
        help="only other experiments' scenarios (human-benefit K=15, varying-fp FP 0.4)",
    )
    args = parser.parse_args()
    if args.profile:
        profile(200 if not args.quick else 30, args.lock_runs if not args.quick else 10)
        return
    if args.cases:
        cases(50 if not args.quick else 4, 4 if not args.quick else 1)
        return
    horizon = PAPER_HORIZON
    tp_horizon, per_runs = 200, 2
    if args.quick:
        horizon, tp_horizon, args.lock_runs, args.reps = 100, 50, 10, 1
        args.fraction, args.per_run_runs = 0.01, 2
    lock_study_runs = max(1, round(PAPER_RUNS * args.fraction))

    load = os.getloadavg()
    tp = throughput(tp_horizon, args.lock_runs, per_runs, args.reps)
    # a sweep's fixed cost (spawning workers, imports, numba's cache): measured on a sweep of
    # one step per worker, after one that fills the cache; not scaled when extrapolating
    study_seconds(args.workers, 2, args.workers, 2)
    startup = study_seconds(args.workers, 1, args.workers, 1)
    lock_s = study_seconds(lock_study_runs, horizon, args.workers, "auto")
    per_s = study_seconds(args.per_run_runs, horizon, args.workers, 1)
    lock_full = startup + max(lock_s - startup, 0.0) * PAPER_RUNS / lock_study_runs
    per_full = startup + max(per_s - startup, 0.0) * PAPER_RUNS / args.per_run_runs
    config = parse_config(sweep_config("asymptotic", lock_study_runs, horizon, 20250))
    batch = resolve_batch_size("auto", config, lock_study_runs, args.workers)
    load_after = os.getloadavg()

    def label(n: int) -> str:
        return "measured" if n == PAPER_RUNS else f"extrapolated from {n} runs"

    print(f"## Sweeps in lockstep ({_dt.date.today().isoformat()})\n")
    print(
        f"Machine: {os.cpu_count()} x {cpu_model()}, shared (load average "
        f"{load[0]:.1f} before, {load_after[0]:.1f} after); T = {horizon}, K=5, C=3, F=4, "
        f"agents {', '.join(AGENTS)}, FP = 0.\n"
    )
    print("| measure | per-run | lockstep | ratio |")
    print("| --- | --- | --- | --- |")
    print(
        f"| agent-steps/s, wall (T = {tp_horizon}; lockstep R = {args.lock_runs}; median of "
        f"{args.reps}) | {tp['per_wall']:,.0f} | {tp['lock_wall']:,.0f} | "
        f"{tp['lock_wall'] / tp['per_wall']:.1f} |"
    )
    print(
        f"| agent-steps/s, CPU of this process | {tp['per_cpu']:,.0f} | {tp['lock_cpu']:,.0f} | "
        f"{tp['lock_cpu'] / tp['per_cpu']:.1f} |"
    )
    print(
        f"| asymptotic study, {args.workers} workers, wall s at {PAPER_RUNS} runs x T = "
        f"{horizon} | {per_full:,.0f} ({label(args.per_run_runs)}) | {lock_full:,.0f} "
        f"({label(lock_study_runs)}) | {per_full / lock_full:.1f} |"
    )
    print(
        f"\nMeasured sweeps: per-run {args.per_run_runs} runs in {per_s:.1f} s; lockstep "
        f"{lock_study_runs} runs in {lock_s:.1f} s (batches of {batch}); a sweep's fixed "
        f"cost (workers, imports) {startup:.1f} s, not scaled when extrapolating."
    )


if __name__ == "__main__":
    main()
