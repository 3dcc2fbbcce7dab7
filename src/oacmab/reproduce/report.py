"""``report.md``: every statement of the paper's Sec. IV-C checked against the stored results.

Each statement gets a section whose heading names the horizon T and the number of runs
actually used, a verdict, and the table the verdict rests on. Every comparison is a one-sided
test in the direction the paper claims: the paired t test and the Wilcoxon signed-rank test
over the same runs (all agents of a run face the same sites and outcomes), with Holm's
correction over the comparisons of one statement. Verdicts (see :mod:`oacmab.analysis.inference`):

- "held (significant)": every comparison goes the claimed way and both Holm-adjusted
  one-sided p-values are below 0.05;
- "held in sign only": every comparison goes the claimed way, not all significantly;
- "did not hold": at least one comparison goes the other way.

Nothing here is tuned: the numbers are what the runs gave.
"""

from __future__ import annotations

import datetime as _dt
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .. import __version__
from ..analysis import (
    HELD_SIGN,
    HELD_SIGNIFICANT,
    NOT_HELD,
    DirectionalTest,
    best_site_fraction,
    bimodality_coefficient,
    claim_verdict,
    dip_test,
    directional_test,
    final_regret,
    gaussian_mixture_bic,
    holm_family,
    representative_run,
    standard_error,
    two_means_split,
)
from .experiments import EXPERIMENTS, HUMAN_BENEFIT_POLICIES

NAMES = {"aif": "AIF", "ts": "TS", "ucb": "UCB", "egreedy": "eps-greedy", "softmax": "softmax"}
ALTERNATIVES = tuple(p for p in HUMAN_BENEFIT_POLICIES if p not in ("aif", "ts"))

#: The statements of Sec. IV-C, in the paper's order: (key, heading without the run details).
STATEMENTS: tuple[tuple[str, str], ...] = (
    ("reports-lower-regret", "the scientists' reports lower the regret of every method at FP = 0"),
    ("best-site-more-often", "with the reports the best site is picked more often"),
    ("aif-ts-best", "AIF and TS are the best methods with the reports"),
    ("k5-most-competitive", "K = 5 is where the alternatives are most competitive with AIF"),
    ("psda", "PSDA beats naive fusion and no reports, for AIF and TS, at FP = 0.2, 0.4, 0.6"),
    ("assumed-fp", "the assumed FP need not be exact if it is above the true one (footnote)"),
    ("aif-beats-ts", "AIF beats TS (K = 5, C = 3, F = 4)"),
    ("aif-early-lead", "in the long runs AIF is ahead of TS at first"),
    ("ts-asymptotic", "in the long runs TS's mean regret ends below AIF's"),
    ("aif-bimodal", "AIF's final regrets in the long runs are bimodal"),
)
HEADINGS = dict(STATEMENTS)


def _fmt(mean: float, se: float) -> str:
    return f"{mean:.2f} ± {se:.2f}" if np.isfinite(se) else f"{mean:.2f}"


def _p(p: float) -> str:
    return f"{p:.2g}" if np.isfinite(p) else "n/a"


def _heading(number: int, key: str, detail: str) -> list[str]:
    return [f"## Statement {number}: {HEADINGS[key]} ({detail})", ""]


def _runs_detail(steps: pd.DataFrame) -> str:
    n = steps.groupby(["scenario", "agent"]).run.nunique()
    runs = f"{int(n.min())} runs" if n.min() == n.max() else f"{int(n.min())}-{int(n.max())} runs"
    return f"T = {int(steps.t.max())}, {runs}"


def _finals(steps: pd.DataFrame, scenario: str, t: int | None = None) -> pd.DataFrame:
    """Wide table run x agent of the cumulative regret at step t (default: the last)."""
    sub = steps[steps.scenario == scenario]
    if t is not None:
        sub = sub[sub.t == t]
        return sub.pivot(index="run", columns="agent", values="regret")
    return final_regret(sub).pivot(index="run", columns="agent", values="regret")


def _paired(
    wide: pd.DataFrame, a: str, b: str, label: str, direction: str = "less"
) -> DirectionalTest:
    missing = [x for x in (a, b) if x not in wide.columns]
    if missing:
        raise KeyError(f"no results for agent(s) {missing} ({label})")
    pair = wide[[a, b]].dropna()
    return directional_test(
        pair[a].to_numpy(),
        pair[b].to_numpy(),
        direction,  # type: ignore[arg-type]
        label=label,
    )


def _verdict_line(tests: list[DirectionalTest]) -> str:
    verdict = claim_verdict(tests)
    sign = sum(t.right_sign for t in tests)
    sig = sum(t.verdict() == HELD_SIGNIFICANT for t in tests)
    kind = (
        "paired t and Wilcoxon signed-rank"
        if all(t.paired for t in tests)
        else "Welch t and Mann-Whitney U"
    )
    return (
        f"**Verdict: {verdict}.** {sign} of {len(tests)} comparisons go the claimed way; {sig} "
        f"of them are significant after Holm's correction over this statement (one-sided {kind} "
        "tests, both adjusted p < 0.05)."
    )


def _test_table(tests: list[DirectionalTest], a_name: str, b_name: str) -> list[str]:
    paired = all(t.paired for t in tests)
    t_name, r_name = ("paired t", "Wilcoxon") if paired else ("Welch t", "Mann-Whitney")
    diff = "paired diff (a - b)" if paired else "diff (a - b)"
    out = [
        f"| case | n | {a_name} | {b_name} | {diff} | p {t_name} | p {r_name} | "
        "Holm p (t / rank) | verdict |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for t in tests:
        n = str(t.n_a) if t.n_a == t.n_b else f"{t.n_a} / {t.n_b}"
        verdict = t.verdict()
        shown = f"**{verdict}**" if verdict == NOT_HELD else verdict
        out.append(
            f"| {t.label} | {n} | {_fmt(t.mean_a, t.se_a)} | {_fmt(t.mean_b, t.se_b)} | "
            f"{_fmt(t.diff_mean, t.diff_se)} | {_p(t.p_t)} | {_p(t.p_rank)} | "
            f"{_p(t.p_t_holm)} / {_p(t.p_rank_holm)} | {shown} |"
        )
    return out


def _claim(
    number: int, key: str, detail: str, tests: list[DirectionalTest], a: str, b: str, note: str
) -> list[str]:
    tests = holm_family(tests)
    lines = _heading(number, key, detail)
    if note:
        lines += [note, ""]
    lines += [_verdict_line(tests), ""]
    return [*lines, *_test_table(tests, a, b), ""]


def _missing(number: int, key: str, name: str) -> list[str]:
    return [
        *_heading(number, key, "not run"),
        f"_Not checked: the `{name}` experiment has no results in this directory._",
        "",
    ]


def _scenarios(steps: pd.DataFrame) -> list[str]:
    """The scenarios of ``steps`` in order of first appearance (vectorised: a sweep's steps
    are millions of rows)."""
    return [str(s) for s in pd.unique(steps.scenario)]


def _fp_of(steps: pd.DataFrame, scen: str) -> float:
    return float(steps[steps.scenario == scen].fp_rate.iloc[0])


# ----------------------------------------------------------------------------- statements
def s_reports_lower_regret(data: dict[str, Any], number: int) -> list[str]:
    key = "reports-lower-regret"
    if "human-benefit" not in data:
        return _missing(number, key, "human-benefit")
    steps = data["human-benefit"]["steps"]
    tests = []
    for scen in _scenarios(steps):
        wide = _finals(steps, scen)
        for p in HUMAN_BENEFIT_POLICIES:
            tests.append(_paired(wide, f"{p}/psda", f"{p}/none", f"{scen}, {NAMES[p]}"))
    return _claim(
        number,
        key,
        _runs_detail(steps),
        tests,
        "a = with reports",
        "b = without",
        "Final regret with the reports (PSDA assuming FP = 0, i.e. naive fusion) against "
        "without, per case and method; claimed direction a < b.",
    )


def s_best_site(data: dict[str, Any], number: int) -> list[str]:
    key = "best-site-more-often"
    if "human-benefit" not in data:
        return _missing(number, key, "human-benefit")
    steps = data["human-benefit"]["steps"]
    frac = best_site_fraction(steps)
    tests = []
    for scen in _scenarios(steps):
        wide = frac[frac.scenario == scen].pivot(index="run", columns="agent", values="fraction")
        for p in ("aif", "ts"):
            tests.append(_paired(wide, f"{p}/psda", f"{p}/none", f"{scen}, {NAMES[p]}", "greater"))
    lines = _claim(
        number,
        key,
        _runs_detail(steps),
        tests,
        "a = with reports",
        "b = without",
        "Fraction of the T steps spent on the best site (regret increment 0), over all runs "
        "of the human-benefit study, with against without the reports; claimed direction "
        "a > b.",
    )
    if "site-transitions" in data:
        st = data["site-transitions"]["steps"]
        run, gain = representative_run(st, "aif/psda", "aif/none")
        f = best_site_fraction(st[st.run == run]).set_index("agent").fraction
        n_runs = st.run.nunique()
        lines += [
            f"Fig. pulled_arm_transition ({_runs_detail(st)} of the site-transitions study) "
            f"shows run {run}: the run whose gain in the fraction of steps on the best site "
            f"(AIF with minus without reports) is the (lower) median of the {n_runs} runs, "
            f"{gain:+.2f} (with {f['aif/psda']:.2f}, without {f['aif/none']:.2f}).",
            "",
        ]
    return lines


def _with_reports_means(steps: pd.DataFrame) -> pd.DataFrame:
    fin = final_regret(steps)
    fin = fin[fin.agent.str.endswith("/psda")]
    return fin.groupby(["scenario", "agent"], sort=False).regret.mean().unstack()


def s_aif_ts_best(data: dict[str, Any], number: int) -> list[str]:
    key = "aif-ts-best"
    if "human-benefit" not in data:
        return _missing(number, key, "human-benefit")
    steps = data["human-benefit"]["steps"]
    means = _with_reports_means(steps)
    cols = [f"{p}/psda" for p in HUMAN_BENEFIT_POLICIES if f"{p}/psda" in means.columns]
    rank_lines = [
        "Rank of each method by mean final regret with the reports (1 = lowest regret):",
        "",
        "| case | " + " | ".join(NAMES[c.split("/")[0]] for c in cols) + " |",
        "| --- |" + " ---: |" * len(cols),
    ]
    for scen in _scenarios(steps):
        row = means.loc[scen, cols]
        ranks = row.rank(method="min").astype(int)
        rank_lines.append(
            f"| {scen} | " + " | ".join(f"{ranks[c]} ({row[c]:.2f})" for c in cols) + " |"
        )
    tests = []
    for scen in _scenarios(steps):
        wide = _finals(steps, scen)
        for p in ("aif", "ts"):
            for alt in ALTERNATIVES:
                tests.append(
                    _paired(wide, f"{p}/psda", f"{alt}/psda", f"{scen}, {NAMES[p]} vs {NAMES[alt]}")
                )
    lines = _claim(
        number,
        key,
        _runs_detail(steps),
        tests,
        "a = AIF or TS",
        "b = alternative",
        "AIF and TS against each alternative (eps-greedy, UCB, softmax), all with the "
        "reports; claimed direction a < b.",
    )
    return [*lines[:2], *rank_lines, "", *lines[2:]]


def s_k5_competitive(data: dict[str, Any], number: int) -> list[str]:
    key = "k5-most-competitive"
    if "human-benefit" not in data:
        return _missing(number, key, "human-benefit")
    steps = data["human-benefit"]["steps"]
    scens = _scenarios(steps)
    k5 = next((s for s in scens if s.startswith("K5-")), None)
    if k5 is None:
        return _missing(number, key, "human-benefit (K = 5)")
    means = _with_reports_means(steps)
    table = [
        "AIF's margin over the best alternative (the non-AIF method of lowest mean final "
        "regret, with the reports): margin = regret(best alternative) - regret(AIF), paired "
        "over runs; positive means AIF is ahead.",
        "",
        "| case | AIF | best alternative | its regret | margin |",
        "| --- | ---: | --- | ---: | ---: |",
    ]
    margins: dict[str, np.ndarray] = {}
    for scen in scens:
        alts = [f"{p}/psda" for p in HUMAN_BENEFIT_POLICIES if p != "aif"]
        best = str(means.loc[scen, alts].idxmin())
        wide = _finals(steps, scen)
        pair = wide[["aif/psda", best]].dropna()
        m = (pair[best] - pair["aif/psda"]).to_numpy()
        margins[scen] = m
        se = standard_error(m)
        table.append(
            f"| {scen} | {_fmt(pair['aif/psda'].mean(), pair['aif/psda'].sem())} | "
            f"{NAMES[best.split('/')[0]]} | {_fmt(pair[best].mean(), pair[best].sem())} | "
            f"{_fmt(float(m.mean()), se)} |"
        )
    tests = [
        directional_test(margins[k5], margins[s], "less", paired=False, label=f"margin {k5} vs {s}")
        for s in scens
        if s != k5
    ]
    lines = _claim(
        number,
        key,
        _runs_detail(steps),
        tests,
        f"a = margin at {k5}",
        "b = margin elsewhere",
        "The cases have independent runs, so the margins are compared unpaired (Welch's t, "
        "Mann-Whitney U); claimed direction: the margin at K = 5 is the smallest (a < b).",
    )
    return [*lines[:2], *table, "", *lines[2:]]


def s_psda(data: dict[str, Any], number: int) -> list[str]:
    key = "psda"
    if "varying-fp" not in data:
        return _missing(number, key, "varying-fp")
    steps = data["varying-fp"]["steps"]
    tests = []
    for scen in _scenarios(steps):
        fp = _fp_of(steps, scen)
        wide = _finals(steps, scen)
        for p in ("aif", "ts"):
            for other in ("naive", "none"):
                tests.append(
                    _paired(wide, f"{p}/psda", f"{p}/{other}", f"FP={fp:g}, {NAMES[p]}: vs {other}")
                )
    return _claim(
        number,
        key,
        _runs_detail(steps),
        tests,
        "a = PSDA",
        "b = other",
        "Final regret of PSDA against naive fusion and no reports; claimed direction a < b.",
    )


def s_assumed_fp(data: dict[str, Any], number: int) -> list[str]:
    key = "assumed-fp"
    if "assumed-fp" not in data:
        return _missing(number, key, "assumed-fp")
    steps = data["assumed-fp"]["steps"]
    tests = []
    for scen in _scenarios(steps):
        sub = steps[steps.scenario == scen]
        fp, afp = float(sub.fp_rate.iloc[0]), float(sub.assumed_fp_rate.iloc[0])
        wide = _finals(steps, scen)
        for p in ("aif", "ts"):
            for other in ("naive", "none"):
                tests.append(
                    _paired(
                        wide,
                        f"{p}/psda",
                        f"{p}/{other}",
                        f"FP={fp:g} (assumed {afp:g}), {NAMES[p]}: vs {other}",
                    )
                )
    lines = _claim(
        number,
        key,
        _runs_detail(steps),
        tests,
        "a = PSDA, assumed FP too high",
        "b = other",
        "The paper's footnote: agents need not know the FP rate exactly as long as the "
        "assumed rate is above the true one. Checked as: PSDA assuming an FP 0.2 above the "
        "truth still beats naive fusion and no reports; claimed direction a < b.",
    )
    if "varying-fp" in data:
        exact = data["varying-fp"]["steps"]
        rows = [
            "What the wrong assumed FP costs: PSDA assuming FP + 0.2 against PSDA assuming the "
            "true FP, paired run by run (both studies draw the same sites, outcomes and reports "
            "for run r). Two-sided tests; this is a description, not part of the verdict.",
            "",
            "| case | n | assumed FP + 0.2 | exact FP | paired diff | p paired t (two-sided) |",
            "| --- | ---: | ---: | ---: | ---: | ---: |",
        ]
        same_runs = True
        for scen, scen_exact in zip(_scenarios(steps), _scenarios(exact), strict=False):
            wa, we = _finals(steps, scen), _finals(exact, scen_exact)
            if "aif/none" in wa and "aif/none" in we:
                joined = pd.merge(
                    wa[["aif/none"]], we[["aif/none"]], left_index=True, right_index=True
                )
                same_runs &= bool(np.allclose(joined.iloc[:, 0], joined.iloc[:, 1]))
            for p in ("aif", "ts"):
                a = pd.merge(
                    wa[[f"{p}/psda"]], we[[f"{p}/psda"]], left_index=True, right_index=True
                )
                t = directional_test(a.iloc[:, 0], a.iloc[:, 1], "less")
                p2 = min(1.0, 2 * min(t.p_t, 1 - t.p_t)) if np.isfinite(t.p_t) else float("nan")
                rows.append(
                    f"| FP={_fp_of(steps, scen):g}, {NAMES[p]} | {t.n} | "
                    f"{_fmt(t.mean_a, t.se_a)} | {_fmt(t.mean_b, t.se_b)} | "
                    f"{_fmt(t.diff_mean, t.diff_se)} | {_p(p2)} |"
                )
        rows += [
            "",
            "Same runs in both studies (AIF without reports identical run by run): "
            + ("yes." if same_runs else "**no** (the pairing above is not valid)."),
            "",
        ]
        lines += rows
    return lines


def s_aif_beats_ts(data: dict[str, Any], number: int) -> list[str]:
    key = "aif-beats-ts"
    tests: list[DirectionalTest] = []
    details = []
    if "varying-fp" in data:
        steps = data["varying-fp"]["steps"]
        details.append(f"varying-fp: {_runs_detail(steps)}")
        for scen in _scenarios(steps):
            fp = _fp_of(steps, scen)
            wide = _finals(steps, scen)
            for f in ("none", "naive", "psda"):
                tests.append(_paired(wide, f"aif/{f}", f"ts/{f}", f"FP={fp:g}, fusion {f}"))
    if "human-benefit" in data:
        steps = data["human-benefit"]["steps"]
        k5 = next((s for s in _scenarios(steps) if s.startswith("K5-C3-F4")), None)
        if k5 is not None:
            details.append(f"human-benefit: {_runs_detail(steps)}")
            wide = _finals(steps, k5)
            for f in ("none", "psda"):
                tests.append(_paired(wide, f"aif/{f}", f"ts/{f}", f"FP=0, fusion {f}"))
    if not tests:
        return _missing(number, key, "varying-fp or human-benefit")
    return _claim(
        number,
        key,
        "; ".join(details),
        tests,
        "a = AIF",
        "b = TS",
        "Final regret of AIF against TS with the same fusion; claimed direction a < b.",
    )


def s_early_lead(data: dict[str, Any], number: int) -> list[str]:
    key = "aif-early-lead"
    if "asymptotic" not in data:
        return _missing(number, key, "asymptotic")
    steps = data["asymptotic"]["steps"]
    scen = _scenarios(steps)[0]
    horizon = int(steps.t.max())
    points = sorted({max(1, horizon // 20), max(1, horizon // 10)})
    tests = [
        _paired(_finals(steps, scen, t), "aif/psda", "ts/psda", f"{scen}, t = {t}") for t in points
    ]
    return _claim(
        number,
        key,
        _runs_detail(steps),
        tests,
        "a = AIF",
        "b = TS",
        "Cumulative regret of AIF against TS early in the long runs, at t = T/20 and T/10; "
        "claimed direction a < b.",
    )


def s_ts_asymptotic(data: dict[str, Any], number: int) -> list[str]:
    key = "ts-asymptotic"
    if "asymptotic" not in data:
        return _missing(number, key, "asymptotic")
    steps = data["asymptotic"]["steps"]
    scen = _scenarios(steps)[0]
    test = _paired(_finals(steps, scen), "ts/psda", "aif/psda", f"{scen}, t = {steps.t.max()}")
    return _claim(
        number,
        key,
        _runs_detail(steps),
        [test],
        "a = TS",
        "b = AIF",
        "Final regret of TS against AIF; claimed direction a < b.",
    )


def s_bimodal(data: dict[str, Any], number: int) -> list[str]:
    key = "aif-bimodal"
    if "asymptotic" not in data:
        return _missing(number, key, "asymptotic")
    steps = data["asymptotic"]["steps"]
    scen = _scenarios(steps)[0]
    wide = _finals(steps, scen)
    rows = [
        "| agent | n | Sarle's b | dip | dip p (null: unimodal) | BIC 1 comp. | BIC 2 comp. | "
        "ΔBIC (1 - 2) | 2-comp. fit: weight, mean (sd) | two-means split |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- | --- |",
    ]
    result: dict[str, tuple[float, float]] = {}
    for agent in ("aif/psda", "ts/psda"):
        x = wide[agent].dropna().to_numpy()
        bc = bimodality_coefficient(x)
        dip, p = dip_test(x)
        fit = gaussian_mixture_bic(x)
        thr, high = two_means_split(x)
        result[agent] = (p, fit.delta)
        comps = ", ".join(
            f"{w:.2f} at {m:.1f} ({s:.1f})"
            for w, m, s in zip(fit.weights, fit.means, fit.sds, strict=True)
        )
        lo = x[~high].mean() if (~high).any() else float("nan")
        hi = x[high].mean() if high.any() else float("nan")
        rows.append(
            f"| {agent} | {x.size} | {bc:.3f} | {dip:.4f} | {_p(p)} | {fit.bic1:.1f} | "
            f"{fit.bic2:.1f} | {fit.delta:.1f} | {comps} | at {thr:.1f}: {int((~high).sum())} "
            f"runs mean {lo:.1f}, {int(high.sum())} runs mean {hi:.1f} |"
        )
    p_aif, delta_aif = result["aif/psda"]
    if np.isfinite(p_aif) and p_aif < 0.05 and delta_aif > 10:
        verdict = HELD_SIGNIFICANT
    elif (np.isfinite(p_aif) and p_aif < 0.05) or delta_aif > 0:
        verdict = HELD_SIGN
    else:
        verdict = NOT_HELD
    return [
        *_heading(number, key, _runs_detail(steps)),
        "Final regrets of AIF (and of TS for comparison). Sarle's coefficient above 5/9 "
        "suggests bimodality but is also high for skewed unimodal samples; the two-means split "
        "always finds two clusters, and a 2-component Gaussian mixture (ΔBIC > 0) also fits "
        "skewed unimodal samples better than one Gaussian. So only Hartigan's dip test can "
        "reject unimodality: held (significant) when the dip test rejects it (p < 0.05) and "
        "ΔBIC > 10; held in sign only when just one of the two favours two modes; did not hold "
        "otherwise.",
        "",
        f"**Verdict: {verdict}.** AIF: dip p = {_p(p_aif)}, ΔBIC = {delta_aif:.1f}.",
        "",
        *rows,
        "",
    ]


STATEMENT_FUNCS: tuple[Callable[[dict[str, Any], int], list[str]], ...] = (
    s_reports_lower_regret,
    s_best_site,
    s_aif_ts_best,
    s_k5_competitive,
    s_psda,
    s_assumed_fp,
    s_aif_beats_ts,
    s_early_lead,
    s_ts_asymptotic,
    s_bimodal,
)


def decision_times(data: dict[str, Any]) -> list[str]:
    if "human-benefit" not in data:
        return []
    steps = data["human-benefit"]["steps"]
    g = steps.groupby(["scenario", "agent"]).decision_seconds.mean().unstack()
    cols = [c for c in ("aif/psda", "aif/none", "ts/psda", "ts/none") if c in g.columns]
    lines = [
        f"## Decision time ({_runs_detail(steps)})",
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


def posterior_section(data: dict[str, Any]) -> list[str]:
    if "posterior-transitions" not in data:
        return []
    d = data["posterior-transitions"]["details"]
    marg: pd.DataFrame = data["posterior-transitions"]["marginals"]
    t_final = int(marg.t.max())
    last = marg[marg.t == t_final]
    floor = {int(k): v for k, v in d.get("sd_floor", {}).items()}
    lines = [
        f"## The posterior figure: estimates_transitions (T = {t_final}, 1 run)",
        "",
        "The paper: the PSDA posteriors of theta_5 and theta_6 approach the true values and "
        "end closer to them than naive fusion. One run cannot carry a statistical verdict; "
        "these are its numbers. theta_5, theta_6 (1-based, as in the paper) are the 0-based "
        "flat indices 4 and 5, Theta[1, 0] and Theta[1, 1].",
        "",
        f"Site {d['site']} (0-based; K = 2, FP = {d['fp_rate']}), context x = "
        f"{tuple(d.get('context', []))}, true values "
        + ", ".join(f"theta_{int(k) + 1} = {v:.3f}" for k, v in d["truth"].items())
        + ".",
        "",
        "| agent | param | mean | sd | identifiability floor of the sd | mixands |",
        "| --- | --- | ---: | ---: | ---: | ---: |",
    ]
    for (agent, p), grp in last.groupby(["agent", "param"]):
        w = grp.weight.to_numpy()
        m = float(w @ grp["mean"].to_numpy())
        v = float(w @ (grp["var"].to_numpy() + (grp["mean"].to_numpy() - m) ** 2))
        fl = floor.get(int(p), float("nan"))
        lines.append(
            f"| {agent} | theta_{int(p) + 1} | {m:.3f} | {np.sqrt(v):.3f} | {fl:.3f} | {len(grp)} |"
        )
    lines += [
        "",
        "With one context vector per site the likelihood sees theta only through the logit "
        "differences z_f - z_0 (F - 1 directions), so the sd of a single parameter cannot "
        "fall below the floor (the prior variance left orthogonal to those directions).",
        "",
    ]
    ident = data["posterior-transitions"].get("identified")
    if ident is not None and not ident.empty:
        fin = ident[ident.t == ident.t.max()]
        lines += [
            "The identified quantities at the last step (posterior mean ± sd; truth):",
            "",
            "| agent | quantity | posterior | truth | |error| / sd |",
            "| --- | --- | ---: | ---: | ---: |",
        ]
        for _, r in fin.iterrows():
            z = abs(r["mean"] - r["truth"]) / r["sd"] if r["sd"] > 0 else float("nan")
            lines.append(
                f"| {r['agent']} | {r['quantity']} | {r['mean']:.3f} ± {r['sd']:.3f} | "
                f"{r['truth']:.3f} | {z:.2f} |"
            )
        lines.append("")
    return lines


def write_report(out: Path, data: dict[str, Any], timings: dict[str, dict[str, Any]]) -> Path:
    """Write ``out/report.md`` from the loaded results ``data`` (per experiment)."""
    lines = [
        "# Reproduction of Sec. IV of Wakayama & Ahmed (RA-L 2024)",
        "",
        f"Generated by oacmab {__version__} on {_dt.date.today().isoformat()} from the results "
        f"stored in this directory (experiments: {', '.join(data) or 'none'}).",
        "",
        "Every statement of Sec. IV-C has a section; its heading gives the horizon T and the "
        "runs actually used. Comparisons are one-sided in the claimed direction (paired t and "
        "Wilcoxon signed-rank over the same runs, common random numbers), with Holm's "
        "correction within a statement. Verdicts: "
        f"*{HELD_SIGNIFICANT}* (every comparison goes the claimed way and is significant after "
        f"Holm, alpha = 0.05), *{HELD_SIGN}* (every comparison goes the claimed way), "
        f"*{NOT_HELD}* (at least one goes the other way). Means are ± 1 standard error.",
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
            fig = EXPERIMENTS[name].figure if name in EXPERIMENTS else ""
            lines.append(
                f"| {name} | {fig} | {t['computed']} | {t['kept']} | "
                f"{t['executor']} x {t['workers']} | {t['seconds']:.1f} s |"
            )
        total = sum(t["seconds"] for t in timings.values())
        lines += [f"| total | | | | | {total:.1f} s ({total / 60:.1f} min) |", ""]
    summary = ["## Summary", "", "| # | statement | verdict |", "| ---: | --- | --- |"]
    body: list[str] = []
    for number, func in enumerate(STATEMENT_FUNCS, start=1):
        part = func(data, number)
        verdict = next(
            (ln.split("**Verdict: ")[1].split(".**")[0] for ln in part if "**Verdict: " in ln),
            "not checked",
        )
        summary.append(f"| {number} | {STATEMENTS[number - 1][1]} | {verdict} |")
        body += part
    lines += [*summary, "", *body]
    lines += decision_times(data)
    lines += posterior_section(data)
    from .dynamic import report_sections  # changing goals and switching sites (issue 11)

    lines += report_sections(data)
    from .human_reports import report_sections as human_report_sections  # issue 10

    lines += human_report_sections(data)
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
