"""Benchmark: Runnalls' reduction 20 -> 10 mixands, the previous numpy loop vs the compiled one.

Setting: the mission service's case: a site belief of 10 mixands doubled to 20 by a PSDA
report, reduced back to 10, at d = 36 (C = 3, F = 12) and d = 12 (C = 3, F = 4). Two kinds of
seeded mixtures: ``psda``: beliefs grown from the prior N(0.5, 5 I) by PSDA updates (FP 0.2,
labels from a hidden Theta ~ U(0, 1), 20 % uniformly wrong), reduced to 10 whenever above,
then one more report (20 mixands); ``random``: weights Dirichlet(1), means
0.5 + N(0, 0.5^2), covariances random SPD with scales log-uniform in [0.01, 3].

Timed, on one thread, the CPU time of this thread (``time.thread_time``; the machine is shared,
so the wall clock counts other processes too):

* ``numpy loop``: the greedy loop before the compiled reduction (``greedy_reduce`` of
  :mod:`oacmab.reduction._greedy`, still Salmond's, with a copy of the old cost class here:
  ``merge_moments`` and ``np.linalg.slogdet`` on each pair);
* ``compiled``: ``runnalls_reduce`` (validation, pruning, one compiled call);
* ``batched``: ``runnalls_reduce_batch`` of 32 mixtures in one call, per mixture.

Both implementations must give the same reduced mixture (1e-10 relative; they differ by
rounding only). Medians over ``--repeats`` repetitions, each over every mixture.

Usage: python benchmarks/reduction.py [--repeats 30] [--mixtures 8]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from functools import partial  # noqa: E402

import numpy as np  # noqa: E402

from oacmab import GaussianMixture, psda_update, runnalls_reduce  # noqa: E402
from oacmab.reduction import runnalls_reduce_batch  # noqa: E402
from oacmab.reduction._greedy import greedy_reduce, merge_moments  # noqa: E402

N_IN, N_OUT = 20, 10
BATCH = 32


def _logdet(p: np.ndarray) -> np.ndarray:
    sign, logdet = np.linalg.slogdet(p)
    return np.asarray(np.where(sign > 0, logdet, -np.inf))


class _OldRunnallsCost:
    """The numpy pair cost runnalls_reduce used before the compiled loop (a copy)."""

    def __init__(self, covs: np.ndarray) -> None:
        self.logdet = _logdet(covs)

    def __call__(
        self, w: np.ndarray, m: np.ndarray, p: np.ndarray, i: np.ndarray, j: np.ndarray
    ) -> np.ndarray:
        w_ij, _, p_ij = merge_moments(w[i], m[i], p[i], w[j], m[j], p[j])
        cost = 0.5 * (w_ij * _logdet(p_ij) - w[i] * self.logdet[i] - w[j] * self.logdet[j])
        return np.asarray(cost, dtype=np.float64)

    def refresh(self, p: np.ndarray, i: int) -> None:
        self.logdet[i] = _logdet(p[i])


def old_runnalls_reduce(mix: GaussianMixture, n_max: int) -> GaussianMixture:
    if mix.n_components <= n_max:
        return mix
    fn = _OldRunnallsCost(np.asarray(mix.covs))
    return greedy_reduce(mix, n_max, fn, on_merge=fn.refresh)


def make_mixture(rng: np.random.Generator, n: int, d: int) -> GaussianMixture:
    weights = rng.dirichlet(np.ones(n))
    means = 0.5 + 0.5 * rng.normal(size=(n, d))
    covs = np.empty((n, d, d))
    for u in range(n):
        a = rng.normal(size=(d, d))
        covs[u] = np.exp(rng.uniform(np.log(0.01), np.log(3.0))) * (a @ a.T / d + 0.2 * np.eye(d))
    return GaussianMixture(weights, means, covs)


def make_psda_mixture(rng: np.random.Generator, c: int, f: int) -> GaussianMixture:
    """A belief of 10 mixands grown by PSDA updates, doubled to 20 by one more report."""
    fp = 0.2
    theta = rng.uniform(0.0, 1.0, (c, f))
    while True:
        belief = GaussianMixture.from_gaussian(np.full(c * f, 0.5), 5.0 * np.eye(c * f))
        for _ in range(int(rng.integers(6, 25))):
            x = rng.integers(0, 2, c).astype(float)
            x[0] = 1.0
            if rng.random() < fp:
                label = int(rng.integers(f))
            else:
                logits = theta.T @ x
                p = np.exp(logits - logits.max())
                label = int(rng.choice(f, p=p / p.sum()))
            belief, _ = psda_update(belief, x, label, fp)
            if belief.n_components > N_OUT:
                belief = runnalls_reduce(belief, N_OUT)
        if belief.n_components == N_OUT:
            belief, _ = psda_update(belief, x, label, fp)
            if belief.n_components == N_IN:
                return belief


def each(
    reduce: Callable[[GaussianMixture, int], GaussianMixture], mixes: list[GaussianMixture]
) -> None:
    for mix in mixes:
        reduce(mix, N_OUT)


def cpu_ms(fn: Callable[[], object], repeats: int, per: int) -> float:
    """Median CPU ms of this thread per item, ``fn`` doing ``per`` items."""
    times = []
    for _ in range(repeats):
        t0 = time.thread_time()
        fn()
        times.append((time.thread_time() - t0) * 1e3 / per)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--mixtures", type=int, default=8)
    args = parser.parse_args()
    print(f"date: {time.strftime('%Y-%m-%d %H:%M:%S %Z')}")
    print("uptime:", subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())
    rows = []
    for kind in ("psda", "random"):
        for c, f in ((3, 12), (3, 4)):
            d = c * f
            rng = np.random.default_rng(d)
            if kind == "psda":
                mixes = [make_psda_mixture(rng, c, f) for _ in range(args.mixtures)]
            else:
                mixes = [make_mixture(rng, N_IN, d) for _ in range(args.mixtures)]
            batch = [mixes[b % len(mixes)] for b in range(BATCH)]
            # warm-up (compilation, caches) and agreement
            for mix in mixes:
                old, new = old_runnalls_reduce(mix, N_OUT), runnalls_reduce(mix, N_OUT)
                for a, b in (
                    (old.weights, new.weights),
                    (old.means, new.means),
                    (old.covs, new.covs),
                ):
                    np.testing.assert_allclose(b, a, rtol=1e-10, atol=1e-12)
            runnalls_reduce_batch(batch, N_OUT)
            n = len(mixes)
            t_old = cpu_ms(partial(each, old_runnalls_reduce, mixes), args.repeats, n)
            t_new = cpu_ms(partial(each, runnalls_reduce, mixes), args.repeats, n)
            t_bat = cpu_ms(partial(runnalls_reduce_batch, batch, N_OUT), args.repeats, BATCH)
            rows.append((kind, d, t_old, t_new, t_bat))
    print()
    print(f"Runnalls {N_IN} -> {N_OUT} mixands, CPU ms per mixture (median of {args.repeats})")
    print()
    print("| mixtures | d | numpy loop | compiled | ratio | batched (32/call) | ratio |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for kind, d, t_old, t_new, t_bat in rows:
        print(
            f"| {kind} | {d} | {t_old:.2f} | {t_new:.3f} | {t_old / t_new:.1f}x | {t_bat:.3f} | "
            f"{t_old / t_bat:.1f}x |"
        )


if __name__ == "__main__":
    main()
