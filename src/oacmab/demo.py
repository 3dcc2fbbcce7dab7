"""A short demonstration of the main job: ``python -m oacmab.demo`` (or ``make demo``).

A lander chooses among K = 5 sites (C = 3 context features, F = 4 labels) for T = 100 steps,
while scientists send delayed reports, 20 % of them wrong. Active inference and Thompson
sampling, with PSDA, naive or no fusion of the reports, face the same sites and outcomes; the
demo prints their mean final regret over a few runs and the EFE of one decision.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import scipy.stats

from .agent import Agent
from .fusion import PSDA
from .policy import ActiveInference
from .sim import AgentSpec, ChannelSpec, ScenarioSpec, sample_scenario, simulate
from .sim.channel import draw_label

AGENTS = ["aif/psda", "aif/naive", "aif/none", "ts/psda", "ts/none", "oracle/none"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m oacmab.demo", description=__doc__)
    parser.add_argument("--runs", type=int, default=6, help="Monte Carlo runs (default 6)")
    parser.add_argument("--horizon", type=int, default=100, help="steps per run (default 100)")
    parser.add_argument("--seed", type=int, default=2024, help="root seed (default 2024)")
    args = parser.parse_args(argv)
    if args.runs < 1 or args.horizon < 1:
        parser.error("--runs and --horizon must be >= 1")

    scenario = ScenarioSpec(n_sites=5, n_context=3, n_labels=4, preferred_label=0)
    channel = ChannelSpec(downlink_interval=4, report_delay=2, fp_rate=0.2)
    agents = [AgentSpec.parse(a) for a in AGENTS]
    print(f"OA-CMAB demo: K=5, C=3, F=4, FP=0.2, T={args.horizon}, {args.runs} runs\n")

    # 1. The online agent, as a mission loop would use it.
    rng = np.random.default_rng(args.seed)
    sites = sample_scenario(rng, scenario)
    agent = Agent(sites.contexts, 4, 0, ActiveInference(), fusion=PSDA(fp_rate=0.2))
    for t in range(1, 13):
        site = agent.select(rng)
        agent.observe(site, draw_label(sites.label_probs[site], rng.random()))
        if t % 4 == 0:
            agent.report(site, draw_label(sites.label_probs[site], rng.random()))
    decision = agent.decide(rng)
    efe = decision.scores
    print("online agent after 12 steps: EFE per site =", np.array2string(efe, precision=3))
    print(
        f"  next site: {decision.site} (true best: {sites.best_site}); mixands per "
        f"site: {[b.n_components for b in agent.beliefs]}\n"
    )

    # 2. A small Monte Carlo study with common random numbers.
    tic = time.perf_counter()
    finals: dict[str, list[float]] = {a: [] for a in AGENTS}
    for run in range(args.runs):
        seed = np.random.SeedSequence(args.seed, spawn_key=(0, run))
        res = simulate(scenario, channel, agents, args.horizon, seed)
        for name, grp in res.steps.groupby("agent"):
            finals[str(name)].append(float(grp.regret.iloc[-1]))
    print(f"{'agent':<12} {'final regret':>12} {'s.e.':>6}")
    for name in AGENTS:
        vals = np.array(finals[name])
        se = float(scipy.stats.sem(vals)) if len(vals) > 1 else float("nan")
        print(f"{name:<12} {vals.mean():12.2f} {se:6.2f}")
    print(f"\n{args.runs} runs in {time.perf_counter() - tic:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
