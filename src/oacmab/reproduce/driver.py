"""``oacmab reproduce``: run the paper's experiments into one directory, then plot and report.

Layout of ``DIR``::

    DIR/<experiment>/            results of a sweep experiment (the runner's layout: manifest,
                                 runs/...), or of the single-run posterior study
    DIR/varying-fp/runs/*/estimates.parquet
                                 every agent's estimation error at t = T (the config's
                                 record_estimates; report.md's estimates statement)
    DIR/figures/<figure>.png|pdf the paper's figures
    DIR/report.md                each statement of Sec. IV-C with the measured numbers
    DIR/final_regrets.parquet    one row per (experiment, scenario, agent, run): the final
                                 regret and the run's seed (root_seed, seed_index, run);
                                 for runs longer than T = 100 also the regret at t = 50, 100
                                 (regret_t50, regret_t100; NaN for the others)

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

from ..analysis import final_regret
from ..errors import UserError
from ..runner.executors import default_workers, make_executor
from ..sim import AgentSpec, ChannelSpec, ScenarioSpec, simulate
from ..storage import (
    load_estimates,
    load_reports,
    load_results,
    read_manifest,
    required_files,
)
from .experiments import (
    DEFAULT_ROOT_SEED,
    EXPERIMENTS,
    POSTERIOR_PARAMS,
    SweepRunner,
    sweep_config,
)
from .finals import sweep_final_regrets

POSTERIOR = "posterior-transitions"
FIGURES = "figures"
TIMINGS = "timings.json"


class ReproduceError(UserError):
    """A user mistake or an unusable output directory; ``str()`` is one line."""


@dataclass(frozen=True)
class ExecutorChoice:
    """Where sweeps run: ``kind`` "local" or "dask", ``workers``, Dask ``scheduler``;
    ``batch_size``: runs per task, simulated in lockstep (``run_sweep``'s)."""

    kind: str = "local"
    workers: int | None = None
    scheduler: str | None = None
    batch_size: int | str = "auto"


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
    res = simulate(scenario, channel, agents, horizon, seed, record_beliefs=range(horizon + 1))
    track = res.steps[res.steps.agent == "aif/psda"].arm.value_counts()
    site = int(track.index[0])
    identified, sd_floor = identified_quantities(res, site)
    rows = []
    for agent, by_t in res.beliefs.items():
        for t, beliefs in by_t.items():
            if t == 0:
                continue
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
        "context": res.scenario.contexts[site].tolist(),
        "sd_floor": sd_floor,
    }
    directory.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".tmp-", dir=directory.parent))
    res.steps.assign(scenario="K2-C3-F4-fp0.4", run=0).to_parquet(tmp / "steps.parquet")
    res.reports.assign(scenario="K2-C3-F4-fp0.4", run=0).to_parquet(tmp / "reports.parquet")
    marginals.to_parquet(tmp / "marginals.parquet")
    identified.to_parquet(tmp / "identified.parquet")
    (tmp / "details.json").write_text(json.dumps(meta_out, indent=2))
    (tmp / "meta.json").write_text(json.dumps(meta, indent=2))
    if directory.exists():  # an empty or partial directory from a killed call
        shutil.rmtree(directory)
    os.rename(tmp, directory)
    return 1, 0


def _logit_difference_map(x: np.ndarray, n_labels: int, base: int) -> np.ndarray:
    """(F-1, C*F): theta -> (z_f - z_base for f != base), z = Theta^T x, theta row-major."""
    n_ctx = x.shape[0]
    a = np.zeros((n_labels, n_ctx * n_labels))
    for f in range(n_labels):
        a[f, np.arange(n_ctx) * n_labels + f] = x
    keep = [f for f in range(n_labels) if f != base]
    return a[keep] - a[base]


def identified_quantities(res: Any, site: int) -> tuple[pd.DataFrame, dict[int, float]]:
    """The quantities one context per site identifies, per (agent, t): the F - 1 logit
    differences z_f - z_{f_p} (exact mixture mean and sd) and psi of the site (mean and sd of
    4000 posterior draws, fixed seed), with their true values; and the identifiability floor
    of the sd of each parameter of POSTERIOR_PARAMS: the prior sd left once the logit
    differences are known exactly, ``sqrt(S_pp - (S D^T (D S D^T)^-1 D S)_pp)``."""
    x = np.asarray(res.scenario.contexts[site], dtype=float)
    n_labels = int(res.scenario.n_labels)
    base = int(res.scenario.preferred_label)
    dmap = _logit_difference_map(x, n_labels, base)
    names = [f"z_{f} - z_{base}" for f in range(n_labels) if f != base]
    theta_true = res.scenario.theta[site].reshape(-1)
    truth = dmap @ theta_true
    psi_true = float(res.psi[site])
    rows = []
    for agent, by_t in res.beliefs.items():
        for t, beliefs in by_t.items():
            b = beliefs[site]
            w = np.asarray(b.weights)
            mu = np.asarray(b.means) @ dmap.T  # (M, F-1)
            var = np.einsum("ij,mjk,ik->mi", dmap, np.asarray(b.covs), dmap)
            m = w @ mu
            v = w @ (var + (mu - m) ** 2)
            for j, name in enumerate(names):
                rows.append((agent, t, name, float(m[j]), float(np.sqrt(v[j])), float(truth[j])))
            draws = b.sample(np.random.default_rng(0), 4000)
            z = draws.reshape(-1, x.shape[0], n_labels).transpose(0, 2, 1) @ x
            z = z - z.max(axis=1, keepdims=True)
            p = np.exp(z[:, base]) / np.exp(z).sum(axis=1)
            rows.append((agent, t, "psi", float(p.mean()), float(p.std()), psi_true))
    frame = pd.DataFrame(rows, columns=["agent", "t", "quantity", "mean", "sd", "truth"])
    prior = next(iter(res.beliefs.values()))[0][site]
    s0 = np.asarray(prior.covs[0])
    gain = s0 @ dmap.T @ np.linalg.solve(dmap @ s0 @ dmap.T, dmap @ s0)
    floor = {int(p): float(np.sqrt(max(s0[p, p] - gain[p, p], 0.0))) for p in POSTERIOR_PARAMS}
    return frame, floor


FINAL_REGRETS = "final_regrets.parquet"
#: The steps at which ``final_regrets.parquet`` also holds the cumulative regret of the runs
#: longer than the last of them (statement 8: AIF's early lead in the long runs).
EARLY_STEPS = (50, 100)


def final_regrets_table(out: Path) -> pd.DataFrame:
    """One row per (experiment, scenario, agent, run) of every experiment stored in ``out``:
    the final cumulative regret, the horizon, and the seed of the run, which is
    ``SeedSequence(root_seed, spawn_key=(seed_index, run))``."""
    frames = []
    for name in present_experiments(out):
        d = out / name
        if EXPERIMENTS[name].kind == "dynamic":
            from .dynamic import final_regrets

            frames.append(final_regrets(d, name))
            continue
        if EXPERIMENTS[name].kind == "structure":
            from .structure import final_regrets as structure_final_regrets

            frames.append(structure_final_regrets(d))
            continue
        if name == POSTERIOR:
            meta = json.loads((d / "meta.json").read_text())
            st = pd.read_parquet(d / "steps.parquet")
            fin = final_regret(st)[["scenario", "agent", "run", "regret"]]
            frames.append(
                fin.assign(
                    experiment=name,
                    horizon=int(meta["horizon"]),
                    root_seed=int(meta["root_seed"]),
                    seed_index=0,
                    fp_rate=float(meta["fp_rate"]),
                )
            )
            continue
        final = sweep_final_regrets(d, name)
        if int(final.horizon.max()) > max(EARLY_STEPS):  # the long runs: early regret too
            steps = load_results(d)
            for t in EARLY_STEPS:
                at = final_regret(steps, t)[["scenario", "agent", "run", "regret"]]
                final = final.merge(
                    at.rename(columns={"regret": f"regret_t{t}"}),
                    on=["scenario", "agent", "run"],
                    how="left",
                )
        frames.append(final)
    cols = [
        "experiment",
        "scenario",
        "agent",
        "run",
        "final_regret",
        "horizon",
        "fp_rate",
        "root_seed",
        "seed_index",
        *(f"regret_t{t}" for t in EARLY_STEPS),
    ]
    if not frames:
        return pd.DataFrame(columns=cols)
    table = pd.concat(frames, ignore_index=True).rename(columns={"regret": "final_regret"})
    table = table.reindex(columns=cols)
    return table.astype(
        {"run": "int64", "horizon": "int64", "root_seed": "int64", "seed_index": "int64"}
    ).sort_values(["experiment", "scenario", "agent", "run"], ignore_index=True)


def write_final_regrets(out: Path) -> Path:
    """Write ``out/final_regrets.parquet`` atomically from the stored results."""
    table = final_regrets_table(out)
    path = out / FINAL_REGRETS
    tmp = path.with_name(path.name + ".tmp")
    table.to_parquet(tmp, index=False)
    os.replace(tmp, path)
    return path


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

    def new_executor() -> Any:
        """A fresh executor of the chosen kind (the experiments of several sweeps)."""
        return make_executor(executor.kind, workers=executor.workers, scheduler=executor.scheduler)

    runner = SweepRunner(new_executor, progress, stream, executor.batch_size)
    summary = ReproduceSummary()
    for exp_name in names:
        exp = EXPERIMENTS[exp_name]
        n_runs = runs if runs is not None else exp.runs
        n_steps = horizon if horizon is not None else exp.horizon
        tic = time.perf_counter()
        say(f"[{exp_name}] {n_runs} run(s), T = {n_steps} (Fig. {exp.figure})")
        if exp.kind == "sweep":
            report = runner.sweep(
                sweep_config(exp_name, n_runs, n_steps, root_seed), out / exp_name, exp_name
            )
            summary.computed[exp_name] = report.completed
            summary.kept[exp_name] = report.skipped
        elif exp.kind == "dynamic":  # oacmab.reproduce.dynamic (issue 11)
            from . import dynamic

            summary.computed[exp_name], summary.kept[exp_name] = dynamic.run(
                exp_name, out / exp_name, n_runs, horizon, root_seed + exp.seed_offset, runner
            )
        elif exp.kind == "structure":  # oacmab.reproduce.structure (issue 21)
            from . import structure

            summary.computed[exp_name], summary.kept[exp_name] = structure.run(
                out / exp_name, n_runs, n_steps, root_seed + exp.seed_offset, runner
            )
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
    from ..analysis import representative_run
    from ..plots import (
        plot_asymptotic,
        plot_final_histogram,
        plot_human_benefit,
        plot_posterior_transitions,
        plot_site_transitions,
        plot_varying_fp,
        save_figure,
    )
    from .guide import write_guide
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
    write_final_regrets(out)
    finals = pd.read_parquet(out / FINAL_REGRETS)
    for name in names:
        d = out / name
        if EXPERIMENTS[name].kind == "dynamic":
            from . import dynamic

            data[name] = dynamic.load(d, name)
            paths += dynamic.draw(name, data[name], figdir)
            continue
        if EXPERIMENTS[name].kind == "structure":  # its own report, structure.md; guide rows
            from . import structure

            data[name] = structure.load(d)
            structure.write(out, data[name])
            continue
        if name == POSTERIOR:
            details = json.loads((d / "details.json").read_text())
            marg = pd.read_parquet(d / "marginals.parquet")
            steps = pd.read_parquet(d / "steps.parquet")
            ident_path = d / "identified.parquet"
            ident = pd.read_parquet(ident_path) if ident_path.exists() else None
            data[name] = {
                "details": details,
                "marginals": marg,
                "steps": steps,
                "identified": ident,
            }
            fig = plot_posterior_transitions(
                marg,
                {int(k): v for k, v in details["truth"].items()},
                details["steps_shown"],
                "aif/psda",
                ["aif/none", "aif/naive", "aif/psda"],
                sd_floor={int(k): v for k, v in details.get("sd_floor", {}).items()},
                identified=ident,
            )
            paths += save_figure(fig, figdir / "estimates_transitions")
            continue
        steps = load_results(d)
        reports = load_reports(d)
        data[name] = {"steps": steps, "reports": reports}
        if required_files(read_manifest(d)["config"]):  # the estimation errors at t = T
            data[name]["estimates"] = load_estimates(d)
        scenarios = list(dict.fromkeys(steps.scenario))
        if name == "human-benefit":
            paths += save_figure(plot_human_benefit(steps, scenarios), figdir / "result_1")
        elif name == "varying-fp":
            paths += save_figure(plot_varying_fp(steps, scenarios), figdir / "varying_FP")
        elif name == "site-transitions":
            # the run of median gain in steps on the best site (AIF with minus without)
            run, _ = representative_run(steps, "aif/psda", "aif/none")
            run0 = steps[steps.run == run]
            rep0 = reports[reports.run == run]
            best = int(run0[run0.agent == "oracle/none"].arm.iloc[0])
            fig = plot_site_transitions(run0, rep0, "aif/psda", "aif/none", best, run=run)
            paths += save_figure(fig, figdir / "pulled_arm_transition")
        elif name == "asymptotic":
            paths += save_figure(
                plot_asymptotic(steps, "aif/psda", "ts/psda"), figdir / "asymptotic"
            )
            paths += save_figure(
                plot_final_histogram(finals[finals.experiment == name], ["aif/psda", "ts/psda"]),
                figdir / "hist",
            )
        elif name in ("reporters", "negative"):  # issue 10: oacmab.reproduce.human_reports
            from .human_reports import draw

            paths += draw(name, steps, reports, figdir)
    timings_path = out / TIMINGS
    timings = json.loads(timings_path.read_text()) if timings_path.exists() else {}
    report = write_report(out, data, timings)
    write_guide(out, data)
    return paths, report
