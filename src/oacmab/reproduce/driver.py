"""``oacmab reproduce``: run the paper's experiments into one directory, then plot and report.

Layout of ``DIR``::

    DIR/<experiment>/            results of a sweep experiment (the runner's layout: manifest,
                                 runs/...), or of the single-run posterior study
    DIR/figures/<figure>.png|pdf the paper's figures
    DIR/report.md                each claim of Sec. IV-C with the measured numbers

Sweeps resume like ``oacmab run`` (finished runs are kept, never recomputed or duplicated);
the single-run posterior study is written atomically and reused when its settings match.
Figures and the report are always redrawn from what is stored (:func:`redraw`).
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
import pandas as pd

from ..config import parse_config
from ..errors import UserError
from ..runner import run_sweep
from ..runner.executors import default_workers, make_executor
from ..sim import AgentSpec, ChannelSpec, ScenarioSpec, simulate
from ..storage import load_reports, load_results
from .experiments import EXPERIMENTS, POSTERIOR_PARAMS, sweep_config

DEFAULT_ROOT_SEED = 2024
POSTERIOR = "posterior-transitions"
FIGURES = "figures"
TIMINGS = "timings.json"


class ReproduceError(UserError):
    """A user mistake or an unusable output directory; ``str()`` is one line."""


@dataclass(frozen=True)
class ExecutorChoice:
    """Where sweeps run: ``kind`` "local" or "dask", ``workers``, Dask ``scheduler``."""

    kind: str = "local"
    workers: int | None = None
    scheduler: str | None = None


@dataclass
class ReproduceSummary:
    """What a call did: per experiment its wall time and runs computed/kept, and the files."""

    seconds: dict[str, float] = field(default_factory=dict)
    computed: dict[str, int] = field(default_factory=dict)
    kept: dict[str, int] = field(default_factory=dict)
    figures: list[Path] = field(default_factory=list)
    report: Path | None = None


def experiment_names(name: str) -> list[str]:
    """``[name]``, or every experiment for ``"all"``; unknown names list the known ones."""
    if name == "all":
        return list(EXPERIMENTS)
    if name not in EXPERIMENTS:
        raise ReproduceError(
            f"unknown experiment {name!r}; available: {', '.join([*EXPERIMENTS, 'all'])}"
        )
    return [name]


def run_posterior_study(directory: Path, horizon: int, root_seed: int) -> tuple[int, int]:
    """Fig. estimates_transitions: one run at K=2, C=3, F=4, FP=0.4 for AIF with no, naive and
    PSDA fusion, keeping the beliefs at t in {2, T/5, T/2, T} (the paper: 2, 20, 50, 100).
    Always one run (a typical one, like the paper's): ``--runs`` does not apply.

    Writes ``steps.parquet``, ``reports.parquet``, ``marginals.parquet`` (the 1-D marginal
    mixture of theta_5 and theta_6 of the site AIF/PSDA visited most) and ``meta.json``.
    Returns (computed, kept) runs.
    """
    meta = {
        "experiment": POSTERIOR,
        "root_seed": root_seed,
        "horizon": horizon,
        "K": 2,
        "C": 3,
        "F": 4,
        "fp_rate": 0.4,
        "params": list(POSTERIOR_PARAMS),
    }
    meta_path = directory / "meta.json"
    if meta_path.exists():
        old = json.loads(meta_path.read_text())
        if old != meta:
            raise ReproduceError(
                f"{directory} holds a {POSTERIOR} study with other settings "
                f"(horizon {old.get('horizon')}, seed {old.get('root_seed')}); "
                "use another --out directory"
            )
        return 0, 1
    steps_shown = sorted({min(2, horizon), max(1, horizon // 5), max(1, horizon // 2), horizon})
    scenario = ScenarioSpec(n_sites=2, n_context=3, n_labels=4)
    channel = ChannelSpec(fp_rate=0.4)
    agents = [AgentSpec.parse(a) for a in ("aif/psda", "aif/naive", "aif/none")]
    seed = np.random.SeedSequence(root_seed, spawn_key=(0, 0))
    res = simulate(scenario, channel, agents, horizon, seed, record_beliefs=steps_shown)
    track = res.steps[res.steps.agent == "aif/psda"].arm.value_counts()
    site = int(track.index[0])
    rows = []
    for agent, by_t in res.beliefs.items():
        for t, beliefs in by_t.items():
            belief = beliefs[site]
            for p in POSTERIOR_PARAMS:
                marg = belief.marginal([p])
                for u in range(marg.n_components):
                    rows.append(
                        (
                            agent,
                            t,
                            site,
                            p,
                            u,
                            marg.weights[u],
                            marg.means[u, 0],
                            marg.covs[u, 0, 0],
                        )
                    )
    marginals = pd.DataFrame(
        rows, columns=["agent", "t", "site", "param", "component", "weight", "mean", "var"]
    )
    truth = {int(p): float(res.scenario.theta[site].reshape(-1)[p]) for p in POSTERIOR_PARAMS}
    meta_out = {
        **meta,
        "site": site,
        "truth": truth,
        "steps_shown": steps_shown,
        "psi": res.psi.tolist(),
    }
    directory.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".tmp-", dir=directory.parent))
    res.steps.assign(scenario="K2-C3-F4-fp0.4", run=0).to_parquet(tmp / "steps.parquet")
    res.reports.assign(scenario="K2-C3-F4-fp0.4", run=0).to_parquet(tmp / "reports.parquet")
    marginals.to_parquet(tmp / "marginals.parquet")
    (tmp / "details.json").write_text(json.dumps(meta_out, indent=2))
    (tmp / "meta.json").write_text(json.dumps(meta, indent=2))
    if directory.exists():  # an empty or partial directory from a killed call
        shutil.rmtree(directory)
    os.rename(tmp, directory)
    return 1, 0


def reproduce(
    name: str,
    out: str | Path,
    *,
    runs: int | None = None,
    horizon: int | None = None,
    executor: ExecutorChoice | None = None,
    root_seed: int = DEFAULT_ROOT_SEED,
    progress: bool | None = None,
    stream: IO[str] | None = None,
    log: Callable[[str], None] | None = None,
) -> ReproduceSummary:
    """Run experiment ``name`` (or ``"all"``) into ``out``; then redraw figures and report.

    ``runs`` and ``horizon`` override the paper's defaults of every experiment run.
    """
    names = experiment_names(name)
    for value, flag in ((runs, "--runs"), (horizon, "--horizon")):
        if value is not None and (not isinstance(value, int) or value < 1):
            raise ReproduceError(f"{flag} must be an integer >= 1, got {value!r}")
    out = Path(out)
    executor = executor or ExecutorChoice()
    say = log or (lambda msg: print(msg, file=sys.stderr))
    summary = ReproduceSummary()
    for exp_name in names:
        exp = EXPERIMENTS[exp_name]
        n_runs = runs if runs is not None else exp.runs
        n_steps = horizon if horizon is not None else exp.horizon
        tic = time.perf_counter()
        say(f"[{exp_name}] {n_runs} run(s), T = {n_steps} (Fig. {exp.figure})")
        if exp.kind == "sweep":
            config = parse_config(
                sweep_config(exp_name, n_runs, n_steps, root_seed), source=exp_name
            )
            ex = make_executor(
                executor.kind, workers=executor.workers, scheduler=executor.scheduler
            )
            report = run_sweep(config, out / exp_name, ex, progress=progress, stream=stream)
            summary.computed[exp_name] = report.completed
            summary.kept[exp_name] = report.skipped
        else:
            computed, kept = run_posterior_study(
                out / exp_name, n_steps, root_seed + exp.seed_offset
            )
            summary.computed[exp_name], summary.kept[exp_name] = computed, kept
        summary.seconds[exp_name] = time.perf_counter() - tic
        say(
            f"[{exp_name}] done in {summary.seconds[exp_name]:.1f} s "
            f"({summary.computed[exp_name]} computed, {summary.kept[exp_name]} kept)"
        )
    _record_timings(out, summary, executor)
    figures, report_path = redraw(out)
    summary.figures, summary.report = figures, report_path
    return summary


def _record_timings(out: Path, summary: ReproduceSummary, executor: ExecutorChoice) -> None:
    """Merge this call's wall times into ``out/timings.json`` (read by the report)."""
    path = out / TIMINGS
    timings = json.loads(path.read_text()) if path.exists() else {}
    for name, seconds in summary.seconds.items():
        if summary.computed[name] == 0 and name in timings:
            continue  # nothing new was computed: keep the time of the call that did
        timings[name] = {
            "seconds": round(seconds, 2),
            "computed": summary.computed[name],
            "kept": summary.kept[name],
            "executor": executor.kind,
            "workers": executor.workers or default_workers(),
        }
    out.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(timings, indent=2))
    os.replace(tmp, path)


def present_experiments(out: Path) -> list[str]:
    """Experiments with stored results in ``out``."""
    found = []
    for name in EXPERIMENTS:
        d = out / name
        if (d / "manifest.json").exists() or (d / "meta.json").exists():
            found.append(name)
    return found


def redraw(out: str | Path) -> tuple[list[Path], Path]:
    """Draw every figure and write ``report.md`` from the results stored in ``out``."""
    from ..plots import (
        plot_asymptotic,
        plot_final_histogram,
        plot_human_benefit,
        plot_posterior_transitions,
        plot_site_transitions,
        plot_varying_fp,
        save_figure,
    )
    from .report import write_report

    out = Path(out)
    names = present_experiments(out)
    if not names:
        raise ReproduceError(
            f"{out}: no stored results of any experiment "
            f"({', '.join(EXPERIMENTS)}); run 'oacmab reproduce' first"
        )
    figdir = out / FIGURES
    paths: list[Path] = []
    data: dict[str, Any] = {}
    for name in names:
        d = out / name
        if name == POSTERIOR:
            details = json.loads((d / "details.json").read_text())
            marg = pd.read_parquet(d / "marginals.parquet")
            steps = pd.read_parquet(d / "steps.parquet")
            data[name] = {"details": details, "marginals": marg, "steps": steps}
            fig = plot_posterior_transitions(
                marg,
                {int(k): v for k, v in details["truth"].items()},
                details["steps_shown"],
                "aif/psda",
                ["aif/none", "aif/naive", "aif/psda"],
            )
            paths += save_figure(fig, figdir / "estimates_transitions")
            continue
        steps = load_results(d)
        reports = load_reports(d)
        data[name] = {"steps": steps, "reports": reports}
        scenarios = list(dict.fromkeys(steps.scenario))
        if name == "human-benefit":
            paths += save_figure(plot_human_benefit(steps, scenarios), figdir / "result_1")
        elif name == "varying-fp":
            paths += save_figure(plot_varying_fp(steps, scenarios), figdir / "varying_FP")
        elif name == "site-transitions":
            run0 = steps[steps.run == steps.run.min()]
            rep0 = reports[reports.run == steps.run.min()]
            best = int(run0[run0.agent == "oracle/none"].arm.iloc[0])
            fig = plot_site_transitions(run0, rep0, "aif/psda", "aif/none", best)
            paths += save_figure(fig, figdir / "pulled_arm_transition")
        elif name == "asymptotic":
            paths += save_figure(
                plot_asymptotic(steps, "aif/psda", "ts/psda"), figdir / "asymptotic"
            )
            paths += save_figure(
                plot_final_histogram(steps, ["aif/psda", "ts/psda"]), figdir / "hist"
            )
    timings_path = out / TIMINGS
    timings = json.loads(timings_path.read_text()) if timings_path.exists() else {}
    report = write_report(out, data, timings)
    return paths, report
