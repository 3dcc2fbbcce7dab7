"""Run the AIF-gap study: the variants of ``aif_gap.toml`` on the same sites and outcome streams.

    python run.py aif_gap.toml --out out/aif_gap --workers 2 [--runs N]   (from this directory)

Every run draws its sites, outcome uniforms and report noise exactly as
:func:`oacmab.sim.simulate` does (the same child seeds), so every agent of a run faces the same
sites and the same outcomes (common random numbers); agent ``name``'s policy randomness comes
from :func:`oacmab.sim.simulate.agent_seed`. The loop is simulate's loop with an arbitrary
policy (``select(rng, view) -> site``), so policies the library lacks can be compared. The
script checks once that its loop gives the library's numbers for AIF (``--check``).

Writes ``OUT/steps.parquet`` (case, agent, run, t, arm, regret) and ``OUT/sites.parquet``
(case, run, site, psi) and ``OUT/timing.json``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy.special import softmax

from oacmab import Agent
from oacmab.agent import default_prior
from oacmab.policy import ActiveInference, EpsilonGreedy, SoftmaxExploration, ThompsonSampling
from oacmab.policy.base import DecisionView, argmax_random_tie
from oacmab.policy.efe import efe_terms_monte_carlo
from oacmab.sim import ChannelSpec, ScenarioSpec
from oacmab.sim.channel import ChannelNoise, downlink_steps, draw_label, make_reports
from oacmab.sim.scenario import sample_scenario
from oacmab.sim.simulate import agent_seed


def child(seed: np.random.SeedSequence, *key: int) -> np.random.SeedSequence:
    """As in :mod:`oacmab.sim.simulate`: a child seed depending only on seed and key."""
    return np.random.SeedSequence(seed.entropy, spawn_key=(*seed.spawn_key, *key))


# --------------------------------------------------------------------------- extra policies
@dataclass(frozen=True)
class MonteCarloAIF:
    """argmin of the Monte Carlo estimate of the exact EFE (instead of the Laplace closed form)."""

    n_samples: int = 2000
    name: str = "aif-mc"

    def select(self, rng: np.random.Generator, view: DecisionView) -> int:
        terms = efe_terms_monte_carlo(
            view.beliefs, view.contexts, view.preference, rng, self.n_samples
        )
        return int(np.argmin(terms.efe))


def posterior_mean_psi(rng: np.random.Generator, view: DecisionView, n: int) -> np.ndarray:
    """E[psi_k] under the belief of each site: q(o = f_p) of the Monte Carlo EFE terms (the
    exact push-forward of the mixture to the logits), shape (K,)."""
    terms = efe_terms_monte_carlo(view.beliefs, view.contexts, view.preference, rng, n)
    return np.asarray(terms.q_o[:, view.preferred_label])


@dataclass(frozen=True)
class BayesEpsilonGreedy:
    """epsilon-greedy on the posterior mean of psi (not on raw counts)."""

    epsilon: float = 0.25
    n_samples: int = 500
    name: str = "egreedy-bayes"

    def select(self, rng: np.random.Generator, view: DecisionView) -> int:
        if self.epsilon > 0 and rng.random() < self.epsilon:
            return int(rng.integers(view.n_sites))
        return argmax_random_tie(rng, posterior_mean_psi(rng, view, self.n_samples))


@dataclass(frozen=True)
class BayesSoftmax:
    """softmax exploration (temperature tau) on the posterior mean of psi."""

    temperature: float = 0.1
    n_samples: int = 500
    name: str = "softmax-bayes"

    def select(self, rng: np.random.Generator, view: DecisionView) -> int:
        psi = posterior_mean_psi(rng, view, self.n_samples)
        return int(rng.choice(view.n_sites, p=softmax(psi / self.temperature)))


def make_policy(spec: dict[str, Any], cfg: dict[str, Any]) -> Any:
    kind = spec["kind"]
    if kind == "aif":
        return ActiveInference(
            selection=spec.get("selection", "argmin"),
            gamma=float(spec.get("gamma", 30.0)),
            renormalize=bool(spec.get("renormalize", False)),
        )
    if kind == "aif-mc":
        return MonteCarloAIF(int(cfg["mc_samples"]))
    if kind == "ts":
        return ThompsonSampling()
    if kind == "egreedy":
        return EpsilonGreedy(float(spec["epsilon"]))
    if kind == "softmax":
        return SoftmaxExploration(float(spec["temperature"]))
    if kind == "egreedy-bayes":
        return BayesEpsilonGreedy(float(spec["epsilon"]), int(cfg["psi_samples"]))
    if kind == "softmax-bayes":
        return BayesSoftmax(float(spec["temperature"]), int(cfg["psi_samples"]))
    raise ValueError(f"unknown agent kind {kind!r}")


# --------------------------------------------------------------------------- one run
def one_run(cfg: dict[str, Any], case_index: int, run: int) -> tuple[pd.DataFrame, pd.DataFrame]:
    case = cfg["cases"][case_index]
    k, c, f = case["K"], case["C"], case["F"]
    horizon = int(cfg["horizon"])
    seed = np.random.SeedSequence(int(cfg["root_seed"]), spawn_key=(case_index, run))
    spec = ScenarioSpec(n_sites=k, n_context=c, n_labels=f)
    channel = ChannelSpec(fp_rate=float(cfg["fp_rate"]))
    sites = sample_scenario(np.random.default_rng(child(seed, 0)), spec)
    u_outcome = np.random.default_rng(child(seed, 1)).random(horizon + 1)
    noise = ChannelNoise.draw(
        np.random.default_rng(child(seed, 2)), horizon, k, channel.reports_per_visit
    )
    probs, psi = sites.label_probs, sites.psi
    downlinks = set(downlink_steps(channel, horizon))
    frames = []
    for a in cfg["agents"]:
        agent = Agent(
            sites.contexts,
            f,
            sites.preferred_label,
            make_policy(a, cfg),
            fusion="psda",
            fp_rate=float(cfg["fp_rate"]),
            prior=default_prior(c * f, 0.5, float(a.get("prior_scale", 5.0))),
        )
        rng = np.random.default_rng(agent_seed(seed, a["name"]))
        arms = np.empty(horizon, dtype=np.int64)
        visits: dict[int, int] = {}
        pending: dict[int, list[Any]] = {}
        for t in range(1, horizon + 1):
            site = agent.select(rng)
            agent.observe(site, draw_label(probs[site], u_outcome[t]))
            arms[t - 1] = site
            visits[t] = site
            if t in downlinks:
                for rep in make_reports(channel, sites, noise, visits, t):
                    pending.setdefault(rep.step_arrive, []).append(rep)
            for rep in pending.pop(t, []):
                agent.report(rep.site, rep.label)
        frames.append(
            pd.DataFrame(
                {
                    "case": f"K{k}-C{c}-F{f}",
                    "agent": a["name"],
                    "run": run,
                    "t": np.arange(1, horizon + 1),
                    "arm": arms,
                    "regret": np.cumsum(psi.max() - psi[arms]),
                }
            )
        )
    site_rows = pd.DataFrame(
        {"case": f"K{k}-C{c}-F{f}", "run": run, "site": np.arange(k), "psi": psi}
    )
    return pd.concat(frames, ignore_index=True), site_rows


def _task(args: tuple[dict[str, Any], int, int]) -> tuple[pd.DataFrame, pd.DataFrame]:
    return one_run(*args)


def check_against_library(cfg: dict[str, Any]) -> None:
    """This loop reproduces :func:`oacmab.sim.simulate` for AIF/PSDA at prior scale 5."""
    from oacmab.sim import AgentSpec, simulate

    cfg1 = {**cfg, "agents": [{"name": "aif/psda", "kind": "aif"}], "horizon": 30}
    mine, _ = one_run(cfg1, 0, 0)
    case = cfg["cases"][0]
    lib = simulate(
        ScenarioSpec(n_sites=case["K"], n_context=case["C"], n_labels=case["F"]),
        ChannelSpec(fp_rate=float(cfg["fp_rate"])),
        [AgentSpec.parse("aif/psda")],
        30,
        np.random.SeedSequence(int(cfg["root_seed"]), spawn_key=(0, 0)),
    )
    assert np.array_equal(lib.steps.arm.to_numpy(), mine.arm.to_numpy()), "loop differs"
    assert np.allclose(lib.steps.regret.to_numpy(), mine.regret.to_numpy())
    print("check: the loop reproduces oacmab.sim.simulate for aif/psda (30 steps)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("--out", required=True)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--runs", type=int, default=None, help="override the config's runs")
    ap.add_argument("--check", action="store_true", help="only compare with simulate and exit")
    args = ap.parse_args()
    cfg = tomllib.loads(Path(args.config).read_text())
    if args.runs is not None:
        cfg["runs"] = args.runs
    check_against_library(cfg)
    if args.check:
        return
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tasks = [(cfg, i, r) for i in range(len(cfg["cases"])) for r in range(int(cfg["runs"]))]
    tic = time.perf_counter()
    steps, sites = [], []
    with mp.get_context("spawn").Pool(args.workers) as pool:
        for n, (st, si) in enumerate(pool.imap_unordered(_task, tasks), start=1):
            steps.append(st)
            sites.append(si)
            if n % 10 == 0 or n == len(tasks):
                print(f"{n}/{len(tasks)} runs, {time.perf_counter() - tic:.0f} s", flush=True)
    seconds = time.perf_counter() - tic
    pd.concat(steps, ignore_index=True).to_parquet(out / "steps.parquet")
    pd.concat(sites, ignore_index=True).to_parquet(out / "sites.parquet")
    (out / "timing.json").write_text(
        json.dumps(
            {"seconds": round(seconds, 1), "runs": cfg["runs"], "workers": args.workers}, indent=2
        )
    )
    print(f"done: {len(tasks)} runs in {seconds:.0f} s -> {out}")


if __name__ == "__main__":
    main()
