"""``report.md``: each claim of the paper's Sec. IV-C checked against the stored results.

Every comparison is paired (all agents of a run face the same sites and outcomes): the table
gives each agent's mean final regret with its standard error and n, the mean paired
difference with its standard error, and the two-sided Wilcoxon signed-rank p-value. A claim
holds when every comparison it makes goes the stated way (point estimates); how many of them
are significant at the 5 % level is reported beside it. Nothing here is tuned: the numbers
are what the runs gave.
"""

from __future__ import annotations

import datetime as _dt
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .. import __version__
from ..analysis import Comparison, bimodality_coefficient, compare_final, two_means_split
from .experiments import EXPERIMENTS, HUMAN_BENEFIT_POLICIES

NAMES = {"aif": "AIF", "ts": "TS", "ucb": "UCB", "egreedy": "eps-greedy", "softmax": "softmax"}


def _fmt(mean: float, se: float) -> str:
    return f"{mean:.2f} ± {se:.2f}" if np.isfinite(se) else f"{mean:.2f}"


def _table(rows: list[tuple[str, Comparison]], a_name: str, b_name: str) -> list[str]:
    out = [
        f"| case | {a_name} | {b_name} | paired diff (a - b) | p | holds |",
        "| --- | ---: | ---: | ---: | ---: | :-: |",
    ]
    for label, c in rows:
        p = f"{c.p_value:.2g}" if np.isfinite(c.p_value) else "n/a"
        out.append(
            f"| {label} (n={c.n}) | {_fmt(c.mean_a, c.se_a)} | {_fmt(c.mean_b, c.se_b)} | "
            f"{_fmt(c.diff_mean, c.diff_se)} | {p} | {'yes' if c.better else '**no**'} |"
        )
    return out


def _verdict(comps: list[Comparison]) -> str:
    held = sum(c.better for c in comps)
    sig = sum(c.significant for c in comps)
    word = "**HELD**" if held == len(comps) else "**DID NOT HOLD**"
    return (
        f"{word}: {held} of {len(comps)} comparisons go the claimed way; {sig} of them are "
        "significant at the 5 % level (paired Wilcoxon)."
    )


def _missing(name: str) -> list[str]:
    return [f"_Not checked: the `{name}` experiment has no results in this directory._", ""]


def claim_human_benefit(data: dict[str, Any]) -> list[str]:
    lines = ["## Claim 1: the scientists' reports lower the regret of every method at FP = 0", ""]
    if "human-benefit" not in data:
        return lines + _missing("human-benefit")
    steps = data["human-benefit"]["steps"]
    rows = []
    for scen in dict.fromkeys(steps.scenario):
        for p in HUMAN_BENEFIT_POLICIES:
            rows.append(
                (f"{scen}, {NAMES[p]}", compare_final(steps, scen, f"{p}/psda", f"{p}/none"))
            )
    lines += [_verdict([c for _, c in rows]), ""]
    lines += _table(rows, "a = with reports", "b = without")
    return [*lines, ""]


def claim_psda(data: dict[str, Any]) -> list[str]:
    lines = [
        "## Claim 2: PSDA beats naive fusion and no reports, for AIF and TS, "
        "at FP = 0.2, 0.4 and 0.6",
        "",
    ]
    if "varying-fp" not in data:
        return lines + _missing("varying-fp")
    steps = data["varying-fp"]["steps"]
    rows = []
    for scen in dict.fromkeys(steps.scenario):
        fp = float(steps[steps.scenario == scen].fp_rate.iloc[0])
        for p in ("aif", "ts"):
            for other in ("naive", "none"):
                c = compare_final(steps, scen, f"{p}/psda", f"{p}/{other}")
                rows.append((f"FP={fp:g}, {NAMES[p]}: PSDA vs {other}", c))
    lines += [_verdict([c for _, c in rows]), ""]
    lines += _table(rows, "a = PSDA", "b = other")
    return [*lines, ""]


def claim_aif_vs_ts(data: dict[str, Any]) -> list[str]:
    lines = ["## Claim 3: AIF beats TS at T = 100 (K = 5, C = 3, F = 4)", ""]
    rows = []
    if "varying-fp" in data:
        steps = data["varying-fp"]["steps"]
        for scen in dict.fromkeys(steps.scenario):
            fp = float(steps[steps.scenario == scen].fp_rate.iloc[0])
            for f in ("none", "naive", "psda"):
                rows.append(
                    (f"FP={fp:g}, fusion {f}", compare_final(steps, scen, f"aif/{f}", f"ts/{f}"))
                )
    if "human-benefit" in data:
        steps = data["human-benefit"]["steps"]
        scen = next((s for s in dict.fromkeys(steps.scenario) if s.startswith("K5-C3-F4")), None)
        if scen is not None:
            for f in ("none", "psda"):
                rows.append(
                    (f"FP=0, fusion {f}", compare_final(steps, scen, f"aif/{f}", f"ts/{f}"))
                )
    if not rows:
        return lines + _missing("varying-fp or human-benefit")
    lines += [_verdict([c for _, c in rows]), ""]
    lines += _table(rows, "a = AIF", "b = TS")
    return [*lines, ""]


def claim_asymptotic(data: dict[str, Any]) -> list[str]:
    lines = [
        "## Claim 4: at T = 1000 TS's mean regret is below AIF's, and AIF's final regrets "
        "are bimodal",
        "",
    ]
    if "asymptotic" not in data:
        return lines + _missing("asymptotic")
    steps = data["asymptotic"]["steps"]
    scen = steps.scenario.iloc[0]
    t_max = int(steps.t.max())
    c = compare_final(steps, scen, "ts/psda", "aif/psda")
    final = steps[steps.t == t_max]
    aif = final[final.agent == "aif/psda"].regret.to_numpy()
    ts = final[final.agent == "ts/psda"].regret.to_numpy()
    bc_aif, bc_ts = bimodality_coefficient(aif), bimodality_coefficient(ts)
    threshold, high = two_means_split(aif)
    n_hi, n_lo = int(high.sum()), int((~high).sum())
    bimodal = bool(bc_aif > 5 / 9 and min(n_hi, n_lo) >= 0.05 * aif.size)
    early = steps[steps.t == min(100, t_max)]
    ce = compare_final(early.assign(t=early.t), scen, "aif/psda", "ts/psda")
    lo_mean = aif[~high].mean() if n_lo else float("nan")
    hi_mean = aif[high].mean() if n_hi else float("nan")
    held = c.better and bimodal
    lines += [
        f"{'**HELD**' if held else '**DID NOT HOLD**'} (T = {t_max}, n = {c.n} runs).",
        "",
        f"- (a) TS below AIF at T = {t_max}: TS {_fmt(c.mean_a, c.se_a)}, AIF "
        f"{_fmt(c.mean_b, c.se_b)}; paired TS - AIF {_fmt(c.diff_mean, c.diff_se)}, "
        f"p = {c.p_value:.2g}: {'yes' if c.better else '**no**'}.",
        f"- (b) AIF bimodal: Sarle's bimodality coefficient {bc_aif:.3f} (TS: {bc_ts:.3f}; "
        f"> 5/9 = 0.556 suggests bimodality); best two-cluster split at regret "
        f"{threshold:.1f}: {n_lo} runs with mean {lo_mean:.1f} and {n_hi} runs with mean "
        f"{hi_mean:.1f}: {'yes' if bimodal else '**no**'} (criterion: coefficient > 5/9 and "
        "each cluster >= 5 % of the runs).",
        f"- The paper also says AIF starts better: at t = {min(100, t_max)} AIF "
        f"{_fmt(ce.mean_a, ce.se_a)} vs TS {_fmt(ce.mean_b, ce.se_b)} "
        f"(paired AIF - TS {_fmt(ce.diff_mean, ce.diff_se)}, p = {ce.p_value:.2g}).",
        "",
    ]
    return lines


def decision_times(data: dict[str, Any]) -> list[str]:
    if "human-benefit" not in data:
        return []
    steps = data["human-benefit"]["steps"]
    g = steps.groupby(["scenario", "agent"]).decision_seconds.mean().unstack()
    cols = [c for c in ("aif/psda", "aif/none", "ts/psda", "ts/none") if c in g.columns]
    lines = [
        "## Decision time",
        "",
        "Mean seconds per decision (paper, footnote: 32.3 s for AIF at K=15, C=3, F=12 on an "
        "i7-8550U).",
        "",
        "| scenario | " + " | ".join(cols) + " |",
        "| --- |" + " ---: |" * len(cols),
    ]
    for scen, row in g.iterrows():
        lines.append(f"| {scen} | " + " | ".join(f"{row[c] * 1e3:.2f} ms" for c in cols) + " |")
    return [*lines, ""]


def write_report(out: Path, data: dict[str, Any], timings: dict[str, dict[str, Any]]) -> Path:
    """Write ``out/report.md`` from the loaded results ``data`` (per experiment)."""
    lines = [
        "# Reproduction of Sec. IV of Wakayama & Ahmed (RA-L 2024)",
        "",
        f"Generated by oacmab {__version__} on {_dt.date.today().isoformat()} from the results "
        f"stored in this directory (experiments: {', '.join(data) or 'none'}).",
        "Comparisons are paired over runs (common random numbers); a claim holds when every "
        "comparison goes the claimed way.",
        "",
    ]
    if timings:
        lines += [
            "Wall time of the last `oacmab reproduce` call that computed each experiment "
            "(runs computed / kept from earlier calls):",
            "",
            "| experiment | figure | runs computed | kept | executor | wall time |",
            "| --- | --- | ---: | ---: | --- | ---: |",
        ]
        for name, t in timings.items():
            lines.append(
                f"| {name} | {EXPERIMENTS[name].figure} | {t['computed']} | {t['kept']} | "
                f"{t['executor']} x {t['workers']} | {t['seconds']:.1f} s |"
            )
        total = sum(t["seconds"] for t in timings.values())
        lines += [f"| total | | | | | {total:.1f} s ({total / 60:.1f} min) |", ""]
    for part in (claim_human_benefit, claim_psda, claim_aif_vs_ts, claim_asymptotic):
        lines += part(data)
    lines += decision_times(data)
    if "posterior-transitions" in data:
        d = data["posterior-transitions"]["details"]
        marg: pd.DataFrame = data["posterior-transitions"]["marginals"]
        last = marg[marg.t == marg.t.max()]
        lines += ["## Final posterior of theta_5, theta_6 (Fig. estimates_transitions)", ""]
        lines += [
            f"Site {d['site']} (K = 2, FP = {d['fp_rate']}), true values "
            + ", ".join(f"theta_{int(k) + 1} = {v:.3f}" for k, v in d["truth"].items())
            + ".",
            "",
            "| agent | param | mean | sd | mixands |",
            "| --- | --- | ---: | ---: | ---: |",
        ]
        for (agent, p), grp in last.groupby(["agent", "param"]):
            w = grp.weight.to_numpy()
            m = float(w @ grp["mean"].to_numpy())
            v = float(w @ (grp["var"].to_numpy() + (grp["mean"].to_numpy() - m) ** 2))
            lines.append(
                f"| {agent} | theta_{int(p) + 1} | {m:.3f} | {np.sqrt(v):.3f} | {len(grp)} |"
            )
        lines.append("")
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
