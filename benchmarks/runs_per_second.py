"""Monte Carlo throughput: runs per second of one agent, through the real sweep machinery.

    python benchmarks/runs_per_second.py                 # aif/psda, K=5 C=3 F=4 T=100, 20 runs
    python benchmarks/runs_per_second.py --runs 50 --workers 1 2 4 --executor local
    python benchmarks/runs_per_second.py --compile       # also the first run after install

Each measurement is a full ``run_sweep`` into a fresh temporary directory (worker start-up,
simulation, Parquet writes), after one untimed warm-up run in this process (numba's compile
cache). ``--compile`` first times one run in a fresh process twice: with an empty numba cache
(``NUMBA_CACHE_DIR`` a new directory: what the first run after install pays) and with the
cache just filled. ``--workers 1`` runs in this process; more workers are local 'spawn'
processes (or a Dask LocalCluster with ``--executor dask``). Prints a markdown table.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _machine import cpu_model  # benchmarks/_machine.py, beside this script
from oacmab.config import parse_config
from oacmab.runner import execute_task, make_executor, plan_tasks, run_sweep

#: One run of the benchmark's config in a fresh interpreter (imports, compile or cache load).
_ONE_RUN = """
from oacmab.config import parse_config
from oacmab.runner import execute_task, plan_tasks
config = parse_config({"root_seed": 1, "runs": 1, "horizon": 100, "agents": ["aif/psda"],
                       "scenarios": [{"name": "b", "n_sites": 5, "n_context": 3, "n_labels": 4}]})
execute_task(plan_tasks(config)[0])
"""


def _first_run_seconds() -> tuple[float, float]:
    """(seconds with an empty numba cache, seconds with it filled) of one run in a new process."""
    times = []
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for _ in range(2):
            tic = time.perf_counter()
            subprocess.run([sys.executable, "-c", _ONE_RUN], env=env, check=True)
            times.append(time.perf_counter() - tic)
    return times[0], times[1]


def _cpu_seconds() -> float:
    """User + system CPU seconds of this process and its reaped children (local workers; a
    Dask cluster's processes are not counted)."""
    import resource

    total = 0.0
    for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN):
        usage = resource.getrusage(who)
        total += usage.ru_utime + usage.ru_stime
    return total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20, help="runs per measurement (20)")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="(1 2)")
    parser.add_argument("--agent", default="aif/psda", help="agent (aif/psda)")
    parser.add_argument("--horizon", type=int, default=100, help="T (100)")
    parser.add_argument("--fp-rate", type=float, default=0.2, help="true FP rate (0.2)")
    parser.add_argument("--executor", choices=("local", "dask"), default="local")
    parser.add_argument("--sites", type=int, nargs=3, default=[5, 3, 4], metavar=("K", "C", "F"))
    parser.add_argument("--compile", action="store_true", help="also time the first run")
    args = parser.parse_args()
    if args.compile:
        cold, warm = _first_run_seconds()
        print(
            f"one run in a new process: {cold:.1f} s with an empty numba cache (compiling), "
            f"{warm:.1f} s with the cache filled\n"
        )

    k, c, f = args.sites
    config = parse_config(
        {
            "root_seed": 1,
            "runs": args.runs,
            "horizon": args.horizon,
            "agents": [args.agent],
            "channel": {"fp_rate": args.fp_rate},
            "scenarios": [{"name": "bench", "n_sites": k, "n_context": c, "n_labels": f}],
        }
    )
    execute_task(plan_tasks(config)[0])  # warm-up: imports and compile cache, untimed

    load = os.getloadavg()[0]
    rows = []
    for workers in args.workers:
        with tempfile.TemporaryDirectory() as tmp:
            executor = make_executor(args.executor, workers=workers)
            cpu0 = _cpu_seconds()
            tic = time.perf_counter()
            report = run_sweep(config, Path(tmp) / "out", executor, progress=False)
            seconds = time.perf_counter() - tic
            cpu = _cpu_seconds() - cpu0
        assert report.completed == args.runs
        rows.append((workers, executor.name, args.runs, seconds, args.runs / seconds, cpu))

    print(
        f"'{args.agent}', K={k}, C={c}, F={f}, T={args.horizon}, FP={args.fp_rate:g}; "
        f"{cpu_model()}, {os.cpu_count()} logical cores, Python {platform.python_version()}"
    )
    print()
    print("| workers | executor | runs | seconds | runs/s | CPU s/run |")
    print("| ---: | --- | ---: | ---: | ---: | ---: |")
    for workers, name, runs, seconds, rate, cpu in rows:
        print(f"| {workers} | {name} | {runs} | {seconds:.2f} | {rate:.2f} | {cpu / runs:.3f} |")
    print(f"\nload average at the start: {load:.1f} (other processes share the cores)")


if __name__ == "__main__":
    main()
