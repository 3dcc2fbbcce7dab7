"""Benchmark: one active-inference decision (the EFE of every arm) against the reference loop.

Setting: K = 15 arms, C = 3, F = 12 (the paper's largest case, d = 36), 10 mixands per arm.
Each arm's belief is built realistically: from the prior N(0.5, 5 I), PSDA updates by labels
drawn from a hidden Theta ~ U(0, 1) (with a 20 % chance of a uniformly wrong report, assumed
FP = 0.2), reduced by Runnalls to 10 mixands whenever it exceeds 10.

Timed: the batched ``expected_free_energy(beliefs, xs, preference)`` (one call for all K arms)
versus ``oacmab.reference.efe_loop`` called per arm (theta-space Laplace by scipy, plain loops),
both on one thread in the same process. Both must give the same EFEs (1e-6 relative).

Usage: python benchmarks/decision.py [--repeats 50] [--loop-repeats 3] [--json PATH]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from contextlib import nullcontext  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from oacmab import (  # noqa: E402
    GaussianMixture,
    expected_free_energy,
    preference_vector,
    psda_update,
    runnalls_reduce,
)
from oacmab.reference import efe_loop  # noqa: E402

K, C, F, M = 15, 3, 12, 10
FP_RATE = 0.2
TARGET_MS = 10.0
TARGET_SPEEDUP = 250.0
RTOL = 1e-6


def thread_limiter() -> tuple[Any, str]:
    """``threadpoolctl.threadpool_limits(1)`` if threadpoolctl is installed."""
    try:
        from threadpoolctl import threadpool_info, threadpool_limits
    except ImportError:
        return nullcontext(), "threadpoolctl not installed; *_NUM_THREADS=1 set before numpy"
    limiter = threadpool_limits(limits=1)
    pools = ", ".join(f"{p['internal_api']}={p['num_threads']}" for p in threadpool_info())
    return limiter, f"threadpoolctl: {pools or 'no native pools found'}"


def build_problem(seed: int) -> tuple[list[GaussianMixture], np.ndarray, np.ndarray]:
    """K beliefs of exactly M mixands each (d = C*F), contexts xs (K, C), preference (F,)."""
    rng = np.random.default_rng(seed)
    d = C * F
    x_common = rng.integers(0, 2, C)
    xs = (x_common + rng.integers(0, 2, (K, C))).astype(float)
    xs[~xs.any(axis=1), 0] = 1.0  # every arm gets an informative context
    beliefs = []
    for k in range(K):
        theta = rng.uniform(0.0, 1.0, (C, F))
        belief = GaussianMixture.from_gaussian(np.full(d, 0.5), 5.0 * np.eye(d))
        n_updates = int(rng.integers(6, 25))
        for _ in range(n_updates):
            x = xs[k] if rng.random() < 0.5 else (x_common + rng.integers(0, 2, C)).astype(float)
            if rng.random() < FP_RATE:
                label = int(rng.integers(F))
            else:
                logits = theta.T @ x
                p = np.exp(logits - logits.max())
                label = int(rng.choice(F, p=p / p.sum()))
            belief, _ = psda_update(belief, x, label, FP_RATE)
            if belief.n_components > M:
                belief = runnalls_reduce(belief, M)
        if belief.n_components != M:
            raise RuntimeError(f"arm {k}: built {belief.n_components} mixands, wanted {M}")
        beliefs.append(belief)
    return beliefs, xs, preference_vector(F, 0)


def time_fast(beliefs: list[GaussianMixture], xs: np.ndarray, pref: np.ndarray, repeats: int):
    expected_free_energy(beliefs, xs, pref)  # warm-up (JIT compilation, caches)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        efe = expected_free_energy(beliefs, xs, pref)
        times.append(time.perf_counter() - start)
    return np.asarray(efe), times


def time_loop(beliefs: list[GaussianMixture], xs: np.ndarray, pref: np.ndarray, repeats: int):
    times = []
    efe = np.empty(len(beliefs))
    for _ in range(repeats):
        start = time.perf_counter()
        for k, (belief, x) in enumerate(zip(beliefs, xs, strict=True)):
            efe[k] = efe_loop(belief.weights, belief.means, belief.covs, x, pref)
        times.append(time.perf_counter() - start)
    return efe, times


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=50, help="timed runs of the fast EFE")
    parser.add_argument("--loop-repeats", type=int, default=3, help="timed runs of the loop")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random problem")
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.loop_repeats < 1:
        parser.error("--repeats and --loop-repeats must be >= 1")

    limiter, thread_note = thread_limiter()
    with limiter:
        beliefs, xs, pref = build_problem(args.seed)
        efe_fast, fast_times = time_fast(beliefs, xs, pref, args.repeats)
        efe_ref, loop_times = time_loop(beliefs, xs, pref, args.loop_repeats)

    fast_ms = 1e3 * statistics.median(fast_times)
    loop_ms = 1e3 * statistics.median(loop_times)
    speedup = loop_ms / fast_ms
    max_rel = float(np.max(np.abs(efe_fast - efe_ref) / np.abs(efe_ref)))
    same = bool(np.allclose(efe_fast, efe_ref, rtol=RTOL, atol=0.0))
    same_choice = int(np.argmin(efe_fast)) == int(np.argmin(efe_ref))

    print(f"# One decision: K={K} arms, C={C}, F={F} (d={C * F}), M={M} mixands per arm")
    print(f"{K * F * M} Laplace solves per decision; one thread ({thread_note})\n")
    print("| implementation | runs | median [ms] | min [ms] |")
    print("|---|---:|---:|---:|")
    print(
        f"| expected_free_energy (batched) | {args.repeats} | {fast_ms:.3f} | "
        f"{1e3 * min(fast_times):.3f} |"
    )
    print(
        f"| reference efe_loop (per arm) | {args.loop_repeats} | {loop_ms:.1f} | "
        f"{1e3 * min(loop_times):.1f} |"
    )
    print()
    print("| check | value | target | ok |")
    print("|---|---:|---:|:-:|")
    print(
        f"| fast median | {fast_ms:.3f} ms | <= {TARGET_MS:g} ms | "
        f"{'yes' if fast_ms <= TARGET_MS else 'NO'} |"
    )
    print(
        f"| speed-up | {speedup:.0f}x | >= {TARGET_SPEEDUP:g}x | "
        f"{'yes' if speedup >= TARGET_SPEEDUP else 'NO'} |"
    )
    print(
        f"| max relative EFE difference | {max_rel:.2e} | <= {RTOL:g} | {'yes' if same else 'NO'} |"
    )
    print(
        f"| same argmin arm | {int(np.argmin(efe_fast))} vs {int(np.argmin(efe_ref))} | "
        f"equal | {'yes' if same_choice else 'NO'} |"
    )

    if args.json is not None:
        result = {
            "K": K,
            "C": C,
            "F": F,
            "M": M,
            "seed": args.seed,
            "fast_ms_median": fast_ms,
            "fast_ms_all": [1e3 * t for t in fast_times],
            "loop_ms_median": loop_ms,
            "loop_ms_all": [1e3 * t for t in loop_times],
            "speedup": speedup,
            "max_relative_difference": max_rel,
            "same_efe": same,
            "efe_fast": efe_fast.tolist(),
            "efe_loop": efe_ref.tolist(),
            "threads": thread_note,
            "python": sys.version.split()[0],
            "numpy": np.__version__,
            "machine": platform.machine(),
        }
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
