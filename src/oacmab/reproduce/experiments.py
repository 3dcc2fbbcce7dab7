"""The experiments of the paper's Sec. IV as data: sweep configs and single-run studies.

Defaults are the paper's settings (runs, horizon, (K, C, F), FP rates); where the paper is
silent the choices of ``docs/math.md``, 'Where the paper is silent', apply.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

#: The root seed of ``oacmab reproduce`` unless ``--seed`` is given (each experiment offsets it).
DEFAULT_ROOT_SEED = 2024
#: Fig. result_1's (K, C, F) cases.
HUMAN_BENEFIT_CASES = ((5, 3, 4), (10, 3, 4), (10, 6, 8), (15, 3, 12))
HUMAN_BENEFIT_POLICIES = ("egreedy", "ucb", "softmax", "ts", "aif")
VARYING_FP_RATES = (0.2, 0.4, 0.6)
#: The paper's footnote on the assumed FP: the agents assume an FP this much above the truth.
ASSUMED_FP_MARGIN = 0.2
#: The baselines study (issue 20): every agent of the paper and the new baselines.
BASELINE_POLICIES = (
    "aif",
    "ts",
    "ucb",
    "egreedy",
    "softmax",
    "random",
    "dts",
    "bucb",
    "klucb",
    "ids",
    "mabwiser",
)
POSTERIOR_STEPS = (2, 20, 50, 100)
#: theta_5 and theta_6 of the paper (1-based) are flat indices 4 and 5: Theta[1, 0], Theta[1, 1]
#: for F = 4.
POSTERIOR_PARAMS = (4, 5)
#: Runs per family of ``structure`` (issue 21): the budget of about 6 minutes on 2 cores.
STRUCTURE_RUNS = 30


@dataclass(frozen=True)
class Experiment:
    """One experiment of ``oacmab reproduce``.

    name : the CLI name. kind : "sweep" (a Monte Carlo sweep run by the runner), "dynamic" or
    "structure" (several sweeps, :mod:`oacmab.reproduce.dynamic` and :mod:`.structure`), or "single"
    (one run whose beliefs or site choices are plotted). runs, horizon : the paper's defaults.
    figure : the paper's figure label(s). description : one line for the CLI help.
    """

    name: str
    kind: str
    runs: int
    horizon: int
    figure: str
    description: str
    seed_offset: int = 0


EXPERIMENTS: dict[str, Experiment] = {
    e.name: e
    for e in (
        Experiment(
            "human-benefit",
            "sweep",
            100,
            100,
            "result_1",
            "FP = 0: five methods with and without the scientists' reports, four (K, C, F)",
            seed_offset=1,
        ),
        Experiment(
            "site-transitions",
            "sweep",
            100,
            100,
            "pulled_arm_transition",
            "K=15, C=3, F=12: the site chosen by AIF with and without reports; the figure "
            "shows the run of median gain in steps on the best site",
            seed_offset=2,
        ),
        Experiment(
            "varying-fp",
            "sweep",
            100,
            100,
            "varying_FP",
            "FP in {0.2, 0.4, 0.6}: AIF and TS with no, naive and PSDA fusion, K=5, C=3, F=4",
            seed_offset=3,
        ),
        Experiment(
            "assumed-fp",
            "sweep",
            100,
            100,
            "(none; the footnote on the assumed FP)",
            "the varying-fp study with an assumed FP 0.2 above the true one (same runs)",
            seed_offset=3,
        ),
        Experiment(
            "posterior-transitions",
            "single",
            1,
            100,
            "estimates_transitions",
            "marginal posteriors of theta_5, theta_6 under AIF/PSDA at FP = 0.4 (K=2)",
            seed_offset=4,
        ),
        Experiment(
            "asymptotic",
            "sweep",
            1000,
            1000,
            "asymptotic, hist",
            "AIF and TS over T = 1000, 1000 runs: mean regret, AIF's clusters, histogram",
            seed_offset=5,
        ),
        Experiment(
            "baselines",
            "sweep",
            80,
            100,
            "(none; guide.md)",
            "every agent (AIF, TS, UCB, eps-greedy, softmax, random, Dirichlet TS, Bayes-UCB, "
            "KL-UCB, IDS, MABWiser LinUCB) with and without reports: the four (K, C, F) cases "
            "at FP 0, and K=5, C=3, F=4 at FP 0.2, 0.4, 0.6",
            seed_offset=8,
        ),
        # changing goals and switching sites (issue 11): oacmab.reproduce.dynamic
        Experiment(
            "dynamic-preference",
            "dynamic",
            100,
            100,
            "dynamic_preference (not in the paper)",
            "the preferred label switches every 20 steps (T=100) and every 50 (T=200): AIF, "
            "TS, UCB, egreedy with and without reports at FP 0.2; --horizon sets both T and "
            "scales the switch periods",
            seed_offset=6,
        ),
        Experiment(
            "switching",
            "dynamic",
            100,
            300,
            "switching, switch_windows (not in the paper)",
            "Sec. IV-C-3's conjecture: the sites' Theta redrawn every 50 steps or with hazard "
            "0.02 over T=300; AIF and TS without and with forgetting (rate tuned on other seeds); "
            "--horizon scales the switch period",
            seed_offset=7,
        ),
        # richer human reports (issue 10): oacmab.reproduce.human_reports; the offsets give
        # root seeds 20250 and 20251 (those of docs/results/human_reports.md)
        Experiment(
            "reporters",
            "sweep",
            100,
            100,
            "reporters_regret, reporters_learned_fp (not in the paper)",
            "three reporters with FP 0.1, 0.4, 0.8: PSDA assuming 0.4, with the true FPs, with "
            "learned FPs; AIF and TS, K=5, C=3, F=4",
            seed_offset=18226,
        ),
        Experiment(
            "negative",
            "sweep",
            100,
            100,
            "negative_regret_FP0, negative_regret_FP0p4 (not in the paper)",
            "half of the reports negative vs positive-only vs none at FP 0 and 0.4; AIF and TS",
            seed_offset=18227,
        ),
        # scenarios where the model matters (issue 21): oacmab.reproduce.structure
        Experiment(
            "structure",
            "structure",
            STRUCTURE_RUNS,
            100,
            "(none; structure.md)",
            "shared and hierarchical Theta, drifting contexts, K = 100 and 1,000, confusion and "
            "favourite-label reporters, Laplace vs VB-IS, the expected-count vs EM reliability "
            "rule; docs/results/structure.md",
            seed_offset=21,
        ),
    )
}


def sweep_config(name: str, runs: int, horizon: int, root_seed: int) -> dict[str, Any]:
    """The runner config (as TOML-like data) of sweep experiment ``name``."""
    if name in ("reporters", "negative"):  # issue 10: oacmab.reproduce.human_reports
        from .human_reports import sweep_config as human_reports_config

        return human_reports_config(name, runs, horizon, root_seed + EXPERIMENTS[name].seed_offset)
    if name == "human-benefit":
        agents = [f"{p}/{f}" for p in HUMAN_BENEFIT_POLICIES for f in ("none", "psda")]
        scenarios = [
            {"name": f"K{k}-C{c}-F{f}", "n_sites": k, "n_context": c, "n_labels": f}
            for k, c, f in HUMAN_BENEFIT_CASES
        ]
        channel = {"fp_rate": 0.0}
    elif name == "varying-fp":
        agents = [f"{p}/{f}" for p in ("aif", "ts") for f in ("none", "naive", "psda")]
        scenarios = [
            # seed_group 0: run r has the same sites and outcome stream at every FP (common
            # random numbers across the panels); only the reports differ
            {
                "name": f"FP{fp:g}",
                "n_sites": 5,
                "n_context": 3,
                "n_labels": 4,
                "fp_rate": fp,
                "seed_group": 0,
            }
            for fp in VARYING_FP_RATES
        ]
        channel = {"fp_rate": 0.0}
    elif name == "assumed-fp":
        # the varying-fp study (same root seed and seed group: the same sites, outcomes and
        # reports run by run) with agents that assume an FP ASSUMED_FP_MARGIN above the truth
        agents = [f"{p}/{f}" for p in ("aif", "ts") for f in ("none", "naive", "psda")]
        scenarios = [
            {
                "name": f"FP{fp:g}-assumed{fp + ASSUMED_FP_MARGIN:g}",
                "n_sites": 5,
                "n_context": 3,
                "n_labels": 4,
                "fp_rate": fp,
                "assumed_fp_rate": round(fp + ASSUMED_FP_MARGIN, 10),
                "seed_group": 0,
            }
            for fp in VARYING_FP_RATES
        ]
        channel = {"fp_rate": 0.0}
    elif name == "baselines":
        agents = [f"{p}/{f}" for p in BASELINE_POLICIES for f in ("none", "psda")]
        cases = [(k, c, f, 0.0, g) for g, (k, c, f) in enumerate(HUMAN_BENEFIT_CASES, start=1)]
        # K = 5 at every FP in seed group 0: the same sites and outcomes run by run
        cases = [(5, 3, 4, 0.0, 0)] + cases[1:] + [(5, 3, 4, fp, 0) for fp in VARYING_FP_RATES]
        scenarios = [
            {
                "name": f"K{k}-C{c}-F{f}-FP{fp:g}",
                "n_sites": k,
                "n_context": c,
                "n_labels": f,
                "fp_rate": fp,
                "seed_group": group,
            }
            for k, c, f, fp, group in cases
        ]
        channel = {"fp_rate": 0.0}
    elif name == "site-transitions":
        agents = ["aif/psda", "aif/none", "oracle/none"]
        scenarios = [{"name": "K15-C3-F12", "n_sites": 15, "n_context": 3, "n_labels": 12}]
        channel = {"fp_rate": 0.0}
    elif name == "asymptotic":
        agents = ["aif/psda", "ts/psda"]
        scenarios = [{"name": "K5-C3-F4", "n_sites": 5, "n_context": 3, "n_labels": 4}]
        channel = {"fp_rate": 0.0}
    else:
        raise KeyError(f"{name!r} is not a sweep experiment")
    config = {
        "root_seed": root_seed + EXPERIMENTS[name].seed_offset,
        "runs": runs,
        "horizon": horizon,
        "agents": agents,
        "channel": channel,
        "scenarios": scenarios,
    }
    if name == "varying-fp":  # the estimates check (report statement "psda-estimates")
        config["record_estimates"] = True
    return config


@dataclass(frozen=True)
class SweepRunner:
    """How the experiments of several sweeps run each one (:func:`oacmab.runner.run_sweep`):
    ``make_executor`` gives a fresh executor; ``progress``, ``stream`` and ``batch_size`` are
    ``run_sweep``'s."""

    make_executor: Callable[[], Any]
    progress: bool | None = None
    stream: IO[str] | None = None
    batch_size: int | str = "auto"

    def sweep(
        self, config: dict[str, Any], directory: Path, source: str, executor: Any = None
    ) -> Any:
        """``run_sweep`` of the raw config ``config`` (named ``source`` in errors) into
        ``directory``, on ``executor`` (None: a fresh one); returns its report."""
        from ..config import parse_config
        from ..runner import run_sweep

        return run_sweep(
            parse_config(config, source=source),
            directory,
            self.make_executor() if executor is None else executor,
            progress=self.progress,
            stream=self.stream,
            batch_size=self.batch_size,
        )
