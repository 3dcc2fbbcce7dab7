"""The hierarchical belief against the shared and per-site ones, measured (not tuned).

    python benchmarks/hierarchical_belief.py                 # 8 runs, T = 100
    python benchmarks/hierarchical_belief.py --runs 4 --horizon 50

The ``hierarchical`` family of ``oacmab reproduce structure`` (K = 20, C = 3, F = 4, site
Thetas :math:`\\Theta_k = \\Theta_0 + 0.25 E_k`, reports at FP 0.3): aif/psda and ts/psda with
per-site beliefs, one shared belief and the hierarchical belief (spread 0.25, the true one),
each variant's runs in one batch (``oacmab.sim.simulate_batch``) with the same run seeds, so
run r of every variant faces the same sites, outcomes and reports and the differences are
paired. Prints a markdown table: the mean final regret with its standard error per agent and
variant, the paired differences of the hierarchical belief with a 95% t interval, and the CPU
seconds of each variant (``time.thread_time``; the machine may be shared).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy import stats

from oacmab.config import parse_config
from oacmab.reproduce import structure
from oacmab.runner.tasks import run_seed

AGENTS = ("aif/psda", "ts/psda")


def final_regrets(runs: int, horizon: int, root_seed: int) -> tuple[dict, dict]:
    """{(agent, variant): final regret per run (runs,)}, {variant: CPU seconds}."""
    from oacmab.sim import simulate_batch

    fam = structure.family("hierarchical")
    out, seconds = {}, {}
    for variant in fam.variants:
        plan = parse_config(structure.sweep_config(fam, variant, runs, horizon, root_seed)).plan(0)
        agents = [a for a in plan.agents if a.name in AGENTS]
        seeds = [run_seed(root_seed, plan.seed_index, r) for r in range(runs)]
        tic = time.thread_time()
        results = simulate_batch(plan.scenario, plan.channel, agents, horizon, seeds)
        seconds[variant.name] = time.thread_time() - tic
        for agent in agents:
            out[(agent.name, variant.name)] = np.array(
                [
                    res.steps.loc[res.steps.agent == agent.name, "regret"].to_numpy()[-1]
                    for res in results
                ]
            )
    return out, seconds


def _ci(diff: np.ndarray) -> str:
    n = diff.shape[0]
    se = diff.std(ddof=1) / np.sqrt(n)
    half = stats.t.ppf(0.975, n - 1) * se
    return f"{diff.mean():+.2f} [{diff.mean() - half:+.2f}, {diff.mean() + half:+.2f}]"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=8, help="runs per variant (default 8)")
    parser.add_argument("--horizon", type=int, default=100, help="steps T (default 100)")
    parser.add_argument("--root-seed", type=int, default=2024, help="root seed (default 2024)")
    args = parser.parse_args()
    regrets, seconds = final_regrets(args.runs, args.horizon, args.root_seed)
    variants = list(seconds)
    print(f"hierarchical family, {args.runs} runs, T = {args.horizon}, root seed {args.root_seed}")
    print()
    print("| agent | " + " | ".join(variants) + " | hier - shared | hier - per-site |")
    print("|---" * (len(variants) + 3) + "|")
    for agent in AGENTS:
        cells = []
        for v in variants:
            r = regrets[(agent, v)]
            cells.append(f"{r.mean():.2f} ± {r.std(ddof=1) / np.sqrt(r.shape[0]):.2f}")
        hier = regrets[(agent, "hierarchical")]
        diffs = [_ci(hier - regrets[(agent, other)]) for other in ("shared", "per-site")]
        print(f"| {agent} | " + " | ".join(cells + diffs) + " |")
    print()
    print("CPU seconds per variant: " + ", ".join(f"{v} {s:.1f}" for v, s in seconds.items()))


if __name__ == "__main__":
    main()
