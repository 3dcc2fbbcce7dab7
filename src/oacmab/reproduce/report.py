"""``report.md``: every statement of the paper's Sec. IV-C checked against the stored results.

Each statement gets a section whose heading names the horizon T and the number of runs
actually used, a verdict, and the table the verdict rests on. Every comparison is the paired
t test and the Wilcoxon signed-rank test over the same runs (all agents of a run face the
same sites and outcomes), two-sided, with Holm's correction over every comparison of the
report. Verdicts (see :mod:`oacmab.analysis.inference`):

- "supported": the difference is significant (both Holm-adjusted p < 0.05) and goes the
  claimed way;
- "contradicted": it is significant and goes the other way;
- "not detectable": it is not significant; the table gives the minimum detectable effect at
  the run count (80 % power), the size of an effect that could have gone unseen. Where the
  claim is equality, an equivalence test (TOST) with a stated margin decides "supported".

The statements are data (:data:`STATEMENTS`: what is compared, in which experiment, which
way, with which note and tables), and :func:`evaluate` writes every section the same way.
Nothing here is tuned: the numbers are what the runs gave.
"""

from __future__ import annotations

import datetime as _dt
import itertools
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd
from scipy import stats

from .. import __version__
from ..analysis import (
    CONTRADICTED,
    NOT_DETECTABLE,
    PARTLY,
    SUPPORTED,
    Comparison,
    best_site_fraction,
    bimodality_coefficient,
    claim_verdict,
    dip_test,
    final_regret,
    gaussian_mixture_bic,
    holm_family,
    paired_comparison,
    paired_runs,
    representative_run,
    standard_error,
    two_means_split,
    two_sample_comparison,
)
from ..analysis.inference import DecidedBy, Direction
from .experiments import EXPERIMENTS, HUMAN_BENEFIT_POLICIES
from .markdown import mean_se, p_value

NAMES = {"aif": "AIF", "ts": "TS", "ucb": "UCB", "egreedy": "eps-greedy", "softmax": "softmax"}
ALTERNATIVES = tuple(p for p in HUMAN_BENEFIT_POLICIES if p not in ("aif", "ts"))
Lines = list[str]
Data = dict[str, Any]


def _runs_detail(steps: pd.DataFrame) -> str:
    n = steps.groupby(["scenario", "agent"]).run.nunique()
    runs = f"{int(n.min())} runs" if n.min() == n.max() else f"{int(n.min())}-{int(n.max())} runs"
    return f"T = {int(steps.t.max())}, {runs}"


def _scenarios(steps: pd.DataFrame) -> list[str]:
    """The scenarios of ``steps`` in order of first appearance (vectorised: a sweep's steps
    are millions of rows)."""
    return [str(s) for s in pd.unique(steps.scenario)]


# ----------------------------------------------------------------------------- statements
@dataclass(frozen=True)
class Pairs:
    """The comparisons a statement makes in one experiment's results.

    For every selected scenario (those whose name starts with ``prefix``; only the first of
    them with ``first``), every step of ``at(T)`` (default: the final regret) and every
    combination of ``grid`` (name -> values, nested in the order given), agent ``a`` is
    compared with agent ``b`` over the same runs; the row is labelled ``label``. ``a``, ``b``
    and ``label`` are format strings of the grid names, ``<name>_name`` (the method's name in
    :data:`NAMES`), ``scen``, ``fp`` (the scenario's true FP), ``afp`` (its assumed FP), ``T``
    and ``t``. ``metric`` "best-site" compares the fraction of steps on the best site instead.
    """

    experiment: str
    a: str
    b: str
    label: str
    grid: tuple[tuple[str, tuple[str, ...]], ...] = ()
    prefix: str = ""
    first: bool = False
    metric: Literal["regret", "best-site"] = "regret"
    at: Callable[[int], list[int]] | None = None
    #: Which tests decide (:data:`~oacmab.analysis.inference.DecidedBy`): "t" where the claim
    #: is about means, which the rank test does not compare.
    decided_by: DecidedBy = "t and rank"

    def scenarios(self, steps: pd.DataFrame) -> list[str]:
        chosen = [s for s in _scenarios(steps) if s.startswith(self.prefix)]
        return chosen[:1] if self.first else chosen

    def comparisons(self, steps: pd.DataFrame, direction: Direction) -> list[Comparison]:
        horizon = int(steps.t.max())
        frac = best_site_fraction(steps) if self.metric == "best-site" else None
        out = []
        for scen in self.scenarios(steps):
            sub = steps[steps.scenario == scen]
            keys: dict[str, Any] = {
                "scen": scen,
                "fp": float(sub.fp_rate.iloc[0]),
                "afp": float(sub.assumed_fp_rate.iloc[0]),
                "T": horizon,
            }
            for t in self.at(horizon) if self.at is not None else [None]:
                if frac is not None:
                    rows, value = frac[frac.scenario == scen], "fraction"
                else:
                    rows, value = final_regret(sub, t), "regret"
                for combo in itertools.product(*(values for _, values in self.grid)):
                    names = dict(zip((name for name, _ in self.grid), combo, strict=True))
                    fields = {**keys, "t": t, **names}
                    fields |= {f"{k}_name": NAMES.get(v, v) for k, v in names.items()}
                    a, b = self.a.format(**fields), self.b.format(**fields)
                    label = self.label.format(**fields)
                    try:
                        xa, xb = paired_runs(rows, a, b, value)
                    except KeyError as exc:
                        raise KeyError(f"{exc.args[0]} ({label})") from None
                    out.append(
                        paired_comparison(
                            xa, xb, direction, label=label, names=(a, b), decided_by=self.decided_by
                        )
                    )
        return out


@dataclass(frozen=True)
class Found:
    """What a statement's comparisons found: the comparisons, the heading's detail (T, runs)
    and the values of the placeholders of its sample headers."""

    tests: list[Comparison]
    detail: str
    fields: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class Statement:
    """A statement of Sec. IV-C and how it is checked: the comparisons of ``pairs`` (or, for
    a statement checked otherwise, of ``compare``: data -> :class:`Found`, None when its
    results are missing) in the claimed ``direction``, tabled with the sample headers ``a``
    and ``b`` (format strings of :attr:`Found.fields`); ``note`` says what is compared;
    ``before`` and ``after`` add tables between the heading and the note, and after the
    comparisons. ``render`` writes a section that is not a comparison (the bimodality check).
    ``needs`` names the missing results when there are none (or says it from the data).
    :func:`evaluate` writes every statement's section the same way."""

    key: str
    heading: str
    a: str = ""
    b: str = ""
    note: str = ""
    direction: Direction = "less"
    pairs: tuple[Pairs, ...] = ()
    compare: Callable[[Data], Found | None] | None = None
    before: Callable[[Data], Lines] | None = None
    after: Callable[[Data], Lines] | None = None
    render: Callable[[Data, int], Lines] | None = None
    needs: str | Callable[[Data], str] = ""

    def comparisons(self, data: Data) -> Found | None:
        """The statement's comparisons and the heading's detail (T, runs), or None."""
        if self.compare is not None:
            return self.compare(data)
        tests: list[Comparison] = []
        details = []
        for pairs in self.pairs:
            if pairs.experiment not in data:
                continue
            steps = data[pairs.experiment]["steps"]
            found = pairs.comparisons(steps, self.direction)
            if found:
                tests += found
                detail = _runs_detail(steps)
                details.append(f"{pairs.experiment}: {detail}" if len(self.pairs) > 1 else detail)
        return Found(tests, "; ".join(details)) if tests else None


def _heading(number: int, statement: Statement, detail: str) -> Lines:
    return [f"## Statement {number}: {statement.heading} ({detail})", ""]


def _missing(number: int, statement: Statement, name: str) -> Lines:
    return [
        *_heading(number, statement, "not run"),
        f"_Not checked: the `{name}` experiment has no results in this directory._",
        "",
    ]


def _kind(tests: list[Comparison]) -> str:
    return (
        "paired t and Wilcoxon signed-rank"
        if all(t.paired for t in tests)
        else "Welch t and Mann-Whitney U"
    )


def verdict_line(tests: list[Comparison], family: int) -> str:
    """The verdict sentence of a claim checked by ``tests`` (Holm-adjusted over ``family``
    comparisons): the verdict, how many comparisons are of each kind, the minimum detectable
    effects of those not detectable."""
    verdict = claim_verdict(tests)
    kinds = [t.verdict() for t in tests]
    hidden = [t.mde for t in tests if t.verdict() == NOT_DETECTABLE and np.isfinite(t.mde)]
    span = f"{min(hidden):.2f}" if hidden and min(hidden) == max(hidden) else ""
    if hidden and not span:
        span = f"{min(hidden):.2f} to {max(hidden):.2f}"
    mde = (
        f" (at this run count an effect had to be {span} to be found with 80 % power)"
        if hidden
        else ""
    )
    return (
        f"**Verdict: {verdict}.** Of {len(tests)} comparisons {kinds.count(SUPPORTED)} "
        f"support the claim, {kinds.count(CONTRADICTED)} contradict it and "
        f"{kinds.count(NOT_DETECTABLE)} find no detectable difference{mde}; two-sided "
        f"{_kind(tests)} tests, Holm-adjusted over the {family} comparisons of this report."
    )


def _test_table(tests: list[Comparison], a_name: str, b_name: str) -> Lines:
    paired = all(t.paired for t in tests)
    t_name, r_name = ("paired t", "Wilcoxon") if paired else ("Welch t", "Mann-Whitney")
    diff = "paired diff (a - b)" if paired else "diff (a - b)"
    tost = any(t.claim == "equivalence" for t in tests)
    out = [
        f"| case | n | {a_name} | {b_name} | {diff} | 95 % CI | p {t_name} / p {r_name} "
        "(two-sided) | Holm p (t / rank) | MDE (80 %) |"
        + (" margin | Holm p TOST |" if tost else "")
        + " verdict |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
        + (" ---: | ---: |" if tost else "")
        + " --- |",
    ]
    for t in tests:
        n = str(t.n_a) if t.n_a == t.n_b else f"{t.n_a} / {t.n_b}"
        verdict = t.verdict()
        shown = f"**{verdict}**" if verdict != NOT_DETECTABLE else verdict
        extra = f" ±{t.margin:.3g} | {p_value(t.p_tost_holm)} |" if tost else ""
        out.append(
            f"| {t.label} | {n} | {mean_se(t.mean_a, t.se_a)} | {mean_se(t.mean_b, t.se_b)} | "
            f"{mean_se(t.diff_mean, t.diff_se)} | {t.ci_low:.2f} .. {t.ci_high:.2f} | "
            f"{p_value(t.p_t2)} / {p_value(t.p_rank2)} | "
            f"{p_value(t.p_t2_holm)} / {p_value(t.p_rank2_holm)} | {t.mde:.2f} |{extra} "
            f"{shown} |"
        )
    return out


def evaluate(
    statement: Statement,
    data: Data,
    number: int,
    tests: list[Comparison] | None = None,
    family: int | None = None,
) -> Lines:
    """The report section of ``statement``: heading, the tables before, the note, the verdict
    over its Holm-corrected comparisons, their table, the tables after. ``tests``: its
    comparisons already Holm-adjusted over the ``family`` comparisons of the report
    (:func:`adjusted_comparisons`); None: adjusted over the statement's own."""
    if statement.render is not None:
        return statement.render(data, number)
    found = statement.comparisons(data)
    if found is None:
        needs = statement.needs
        return _missing(number, statement, needs if isinstance(needs, str) else needs(data))
    if tests is None:
        tests = holm_family(found.tests)
    lines = _heading(number, statement, found.detail)
    if statement.before is not None:
        lines += [*statement.before(data), ""]
    if statement.note:
        lines += [statement.note, ""]
    a, b = statement.a.format(**found.fields), statement.b.format(**found.fields)
    lines += [verdict_line(tests, family or len(tests)), "", *_test_table(tests, a, b), ""]
    if statement.after is not None:
        lines += statement.after(data)
    return lines


def adjusted_comparisons(data: Data) -> tuple[dict[str, list[Comparison]], int]:
    """Every statement's comparisons (by key), Holm-adjusted together over the report, and
    their number."""
    found = {s.key: s.comparisons(data) for s in STATEMENTS if s.render is None}
    keys = [k for k, f in found.items() if f is not None]
    tests = holm_family([t for k in keys for t in found[k].tests])  # type: ignore[union-attr]
    out: dict[str, list[Comparison]] = {}
    start = 0
    for k in keys:
        n = len(found[k].tests)  # type: ignore[union-attr]
        out[k], start = tests[start : start + n], start + n
    return out, len(tests)


# ---- what some statements add beside their comparisons ----------------------------------------
def _representative_run(data: Data) -> Lines:
    """Statement 2: the run Fig. pulled_arm_transition shows."""
    if "site-transitions" not in data:
        return []
    st = data["site-transitions"]["steps"]
    run, gain = representative_run(st, "aif/psda", "aif/none")
    f = best_site_fraction(st[st.run == run]).set_index("agent").fraction
    n_runs = st.run.nunique()
    return [
        f"Fig. pulled_arm_transition ({_runs_detail(st)} of the site-transitions study) "
        f"shows run {run}: the run whose gain in the fraction of steps on the best site "
        f"(AIF with minus without reports) is the (lower) median of the {n_runs} runs, "
        f"{gain:+.2f} (with {f['aif/psda']:.2f}, without {f['aif/none']:.2f}).",
        "",
    ]


def _with_reports_means(steps: pd.DataFrame) -> pd.DataFrame:
    fin = final_regret(steps)
    fin = fin[fin.agent.str.endswith("/psda")]
    return fin.groupby(["scenario", "agent"], sort=False).regret.mean().unstack()


def _ranks(data: Data) -> Lines:
    """Statement 3: every method's rank by mean final regret with the reports."""
    steps = data["human-benefit"]["steps"]
    means = _with_reports_means(steps)
    cols = [f"{p}/psda" for p in HUMAN_BENEFIT_POLICIES if f"{p}/psda" in means.columns]
    lines = [
        "Rank of each method by mean final regret with the reports (1 = lowest regret):",
        "",
        "| case | " + " | ".join(NAMES[c.split("/")[0]] for c in cols) + " |",
        "| --- |" + " ---: |" * len(cols),
    ]
    for scen in _scenarios(steps):
        row = means.loc[scen, cols]
        ranks = row.rank(method="min").astype(int)
        lines.append(f"| {scen} | " + " | ".join(f"{ranks[c]} ({row[c]:.2f})" for c in cols) + " |")
    return lines


def _margins(steps: pd.DataFrame) -> tuple[dict[str, np.ndarray], Lines]:
    """Statement 4: per case, AIF's paired margin over the best alternative, and its table."""
    means = _with_reports_means(steps)
    fin = final_regret(steps)
    table = [
        "AIF's margin over the best alternative (the non-AIF method of lowest mean final "
        "regret, with the reports): margin = regret(best alternative) - regret(AIF), paired "
        "over runs; positive means AIF is ahead.",
        "",
        "| case | AIF | best alternative | its regret | margin |",
        "| --- | ---: | --- | ---: | ---: |",
    ]
    margins: dict[str, np.ndarray] = {}
    for scen in _scenarios(steps):
        alts = [f"{p}/psda" for p in HUMAN_BENEFIT_POLICIES if p != "aif"]
        best = str(means.loc[scen, alts].idxmin())
        aif, alt = paired_runs(fin, (scen, "aif/psda"), (scen, best))
        margins[scen] = m = alt - aif
        table.append(
            f"| {scen} | {mean_se(float(aif.mean()), standard_error(aif))} | "
            f"{NAMES[best.split('/')[0]]} | {mean_se(float(alt.mean()), standard_error(alt))} | "
            f"{mean_se(float(m.mean()), standard_error(m))} |"
        )
    return margins, table


def _k5(steps: pd.DataFrame) -> str | None:
    return next((s for s in _scenarios(steps) if s.startswith("K5-")), None)


def _margin_comparisons(data: Data) -> Found | None:
    """Statement 4: the margin at K = 5 against each other case's (independent runs)."""
    steps = data["human-benefit"]["steps"] if "human-benefit" in data else None
    k5 = None if steps is None else _k5(steps)
    if steps is None or k5 is None:
        return None
    margins, _ = _margins(steps)
    tests = [
        two_sample_comparison(margins[k5], margins[s], "less", label=f"margin {k5} vs {s}")
        for s in margins
        if s != k5
    ]
    return Found(tests, _runs_detail(steps), {"k5": k5})


def _margin_table(data: Data) -> Lines:
    return _margins(data["human-benefit"]["steps"])[1]


#: Statement 6's equivalence margin: PSDA assuming too high an FP "need not be exact" if its
#: final regret is within this many regret units of PSDA assuming the true FP (T = 100 steps;
#: about the minimum detectable effect of AIF contrasts at 100 runs).
ASSUMED_FP_EQUIVALENCE = 2.0


def _assumed_pairs(data: Data) -> tuple[list[Comparison], bool] | None:
    """Statement 6: PSDA assuming FP + 0.2 against PSDA assuming the true FP, run by run
    (equivalence within :data:`ASSUMED_FP_EQUIVALENCE`), and whether both studies have the
    same runs (AIF without reports identical run by run)."""
    if "assumed-fp" not in data or "varying-fp" not in data:
        return None
    steps, exact = data["assumed-fp"]["steps"], data["varying-fp"]["steps"]
    tests = []
    same_runs = True
    for scen, scen_exact in zip(_scenarios(steps), _scenarios(exact), strict=False):
        sub = steps[steps.scenario == scen]
        both = pd.concat(
            [
                final_regret(sub).assign(scenario="assumed"),
                final_regret(exact[exact.scenario == scen_exact]).assign(scenario="exact"),
            ]
        )
        agents = set(both[both.scenario == "assumed"].agent) & set(
            both[both.scenario == "exact"].agent
        )
        if "aif/none" in agents:
            wa, we = paired_runs(both, ("assumed", "aif/none"), ("exact", "aif/none"))
            same_runs &= bool(np.allclose(wa, we))
        fp, afp = float(sub.fp_rate.iloc[0]), float(sub.assumed_fp_rate.iloc[0])
        for p in ("aif", "ts"):
            agent = f"{p}/psda"
            xa, xb = paired_runs(both, ("assumed", agent), ("exact", agent))
            tests.append(
                paired_comparison(
                    xa,
                    xb,
                    label=f"FP={fp:g} (assumed {afp:g}), {NAMES[p]}",
                    names=(f"{agent} assumed {afp:g}", f"{agent} exact"),
                    margin=ASSUMED_FP_EQUIVALENCE,
                )
            )
    return tests, same_runs


def _assumed_vs_exact(data: Data) -> Found | None:
    got = _assumed_pairs(data)
    if got is None:
        return None
    return Found(got[0], _runs_detail(data["assumed-fp"]["steps"]))


def _same_runs(data: Data) -> Lines:
    got = _assumed_pairs(data)
    same = got is not None and got[1]
    return [
        "Same runs in both studies (AIF without reports identical run by run): "
        + ("yes." if same else "**no** (the pairing above is not valid)."),
        "",
    ]


def _first_asymptotic(data: Data) -> pd.DataFrame:
    steps = data["asymptotic"]["steps"]
    return steps[steps.scenario == _scenarios(steps)[0]]


def _medians(data: Data) -> Lines:
    """Statement 9: what the mean hides (the medians, and in how many runs AIF is lower)."""
    if "asymptotic" not in data:
        return []
    fin = final_regret(_first_asymptotic(data))
    ts, aif = paired_runs(fin, "ts/psda", "aif/psda")
    lower, ties = int((aif < ts).sum()), int((aif == ts).sum())
    sign = stats.binomtest(lower, int(aif.size - ties), 0.5).pvalue if aif.size > ties else np.nan
    return [
        f"What the mean hides: the median final regret is {np.median(aif):.2f} for AIF and "
        f"{np.median(ts):.2f} for TS, and AIF ends lower than TS in {lower} of {aif.size} runs "
        f"({lower / aif.size:.0%}; ties {ties}; two-sided sign test p = {p_value(sign)}). TS's "
        "mean is lower because a minority of AIF runs lock on a suboptimal site and keep "
        "paying (statements 10 and 12).",
        "",
    ]


def _bimodality(data: Data, number: int) -> Lines:
    """Statement 10: not a comparison; the dip test of AIF's log final regrets, with the dip
    test on the linear scale and the mixture BIC beside it."""
    statement = STATEMENTS[number - 1]
    if "asymptotic" not in data:
        return _missing(number, statement, "asymptotic")
    steps = data["asymptotic"]["steps"]
    fin = final_regret(_first_asymptotic(data))
    rows = [
        "| agent | n | Sarle's b | dip p, log(1 + regret) | dip p, regret | BIC 1 comp. | "
        "BIC 2 comp. | ΔBIC (1 - 2) | 2-comp. fit: weight, mean (sd) | two-means split |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- | --- |",
    ]
    result: dict[str, float] = {}
    for agent in ("aif/psda", "ts/psda"):
        x = fin[fin.agent == agent].regret.dropna().to_numpy()
        bc = bimodality_coefficient(x)
        _, p = dip_test(x)
        _, p_log = dip_test(np.log1p(np.maximum(x, 0.0)))
        fit = gaussian_mixture_bic(x)
        thr, high = two_means_split(x)
        result[agent] = p_log
        comps = ", ".join(
            f"{w:.2f} at {m:.1f} ({s:.1f})"
            for w, m, s in zip(fit.weights, fit.means, fit.sds, strict=True)
        )
        lo = x[~high].mean() if (~high).any() else float("nan")
        hi = x[high].mean() if high.any() else float("nan")
        rows.append(
            f"| {agent} | {x.size} | {bc:.3f} | {p_value(p_log)} | {p_value(p)} | "
            f"{fit.bic1:.1f} | {fit.bic2:.1f} | {fit.delta:.1f} | {comps} | at {thr:.1f}: "
            f"{int((~high).sum())} runs mean {lo:.1f}, {int(high.sum())} runs mean {hi:.1f} |"
        )
    p_aif = result["aif/psda"]
    verdict = SUPPORTED if np.isfinite(p_aif) and p_aif < 0.05 else NOT_DETECTABLE
    return [
        *_heading(number, statement, _runs_detail(steps)),
        "Final regrets of AIF (and of TS for comparison). The runs that find the best site "
        "end near zero regret and those that lock on another keep paying, a spike near zero "
        "beside a broad plateau: on the linear scale Hartigan's dip test hardly sees the "
        "spike, so it is applied to log(1 + regret), where the two groups are two modes. "
        "Supported when that dip test rejects unimodality (p < 0.05); not detectable "
        "otherwise (a dip test cannot show unimodality). Sarle's coefficient, the mixture BIC "
        "and the two-means split describe the shape; they also favour two groups for skewed "
        "unimodal samples, so they do not decide.",
        "",
        f"**Verdict: {verdict}.** AIF: dip test on log(1 + regret) p = {p_value(p_aif)}.",
        "",
        *rows,
        "",
    ]


#: Statement 12: a run is locked when its most visited site of the last tenth of the steps
#: holds at least this share of them (the switching study's LOCK_SHARE).
LOCK_SHARE = 0.9


def _lock_in(data: Data, number: int) -> Lines:
    """Statement 12: not a comparison of agents. Of AIF's long runs locked on a suboptimal
    site, how many lock on the second-best site of the run (a good, not the best, site),
    against chance (one of the K - 1 suboptimal sites): a one-sided binomial test."""
    statement = STATEMENTS[number - 1]
    if "asymptotic" not in data:
        return _missing(number, statement, "asymptotic")
    st = _first_asymptotic(data).sort_values(["agent", "run", "t"])
    horizon = int(st.t.max())
    st = st.assign(inc=st.groupby(["agent", "run"]).regret.diff().fillna(st.regret))
    gaps = st.groupby(["run", "arm"]).inc.median()  # pseudo-regret: the site's gap
    tail = st[(st.agent == "aif/psda") & (st.t > horizon - max(1, horizon // 10))]
    n_sites = int(st.arm.max()) + 1
    good, n_runs = [], tail.run.nunique()
    for run, g in tail.groupby("run"):
        counts = g.arm.value_counts()
        top = int(counts.index[0])
        known = gaps.loc[run]
        if counts.iloc[0] / len(g) >= LOCK_SHARE and known.get(top, 0.0) > 1e-12:
            good.append(known.sort_values().index.tolist().index(top) == 1)
    locked, k = len(good), int(sum(good))
    chance = 1.0 / (n_sites - 1)
    p = float(stats.binomtest(k, locked, chance, alternative="greater").pvalue) if locked else 1.0
    verdict = SUPPORTED if p < 0.05 else NOT_DETECTABLE
    return [
        *_heading(number, statement, _runs_detail(st)),
        "Sec. IV-C-3 explains AIF's high-regret runs: AIF locks on a good, not the best, "
        f"site. A run counts as locked when its most visited site of the last {horizon // 10} "
        f"steps holds at least {LOCK_SHARE:.0%} of them and is not the best; the site's rank "
        "is by its regret gap (the pseudo-regret of a visit, seen in the run's steps of either "
        f"agent). Chance: a locked run's site is the second best with probability 1/(K - 1) = "
        f"{chance:.2f}. Supported when the binomial test rejects chance (one-sided p < 0.05); "
        "not detectable otherwise.",
        "",
        f"**Verdict: {verdict}.** {locked} of {n_runs} AIF runs are locked on a suboptimal "
        f"site; {k} of them ({(k / locked if locked else 0):.0%}) on the second-best site "
        f"(binomial p = {p_value(p)}).",
        "",
        "| AIF runs | locked on a suboptimal site | on the second best | chance | p |",
        "| ---: | ---: | ---: | ---: | ---: |",
        f"| {n_runs} | {locked} | {k} | {chance:.2f} | {p_value(p)} |",
        "",
    ]


def _near_random(data: Data) -> Found | None:
    """Statement 13: at (15, 3, 12) AIF's final regret within 10 % of the random policy's
    (equivalence, paired over the baselines study's runs)."""
    if "baselines" not in data:
        return None
    steps = data["baselines"]["steps"]
    scen = next((s for s in _scenarios(steps) if s.startswith("K15-C3-F12")), None)
    if scen is None:
        return None
    fin = final_regret(steps[steps.scenario == scen])
    rand = fin[fin.agent == "random/none"].regret
    margin = NEAR_RANDOM_SHARE * float(rand.mean())
    tests = []
    for agent in ("aif/none", "aif/psda"):
        xa, xb = paired_runs(fin, agent, "random/none")
        tests.append(
            paired_comparison(
                xa,
                xb,
                label=f"{scen}, {agent} vs random (margin {margin:.2f})",
                names=(agent, "random/none"),
                margin=margin,
            )
        )
    return Found(tests, _runs_detail(steps))


#: Statement 13's margin: within this share of the random policy's mean final regret.
NEAR_RANDOM_SHARE = 0.1


#: The estimates statement's measures (:mod:`oacmab.sim.estimates`), in percentage points
#: (x 100): the first decides, the second is shown beside it.
ESTIMATE_MEASURES = (
    ("predictive_tv", "mean predictive TV distance"),
    ("preferred_error", "mean |error| of the preferred label's probability"),
)


def _estimates(data: Data) -> pd.DataFrame | None:
    """The varying-fp study's estimation errors at t = T (x 100), or None when not recorded."""
    got = data.get("varying-fp", {}).get("estimates")
    if got is None or got.empty:
        return None
    return got.assign(**{m: 100.0 * got[m] for m, _ in ESTIMATE_MEASURES})


def _estimate_comparisons(data: Data) -> Found | None:
    """The estimates statement: PSDA's predictive TV distance at t = T against naive fusion's and no
    reports', paired over the runs, for AIF and TS at every FP."""
    est = _estimates(data)
    if est is None:
        return None
    measure = ESTIMATE_MEASURES[0][0]
    tests = []
    for scen in _scenarios(est):
        sub = est[est.scenario == scen]
        fp = float(sub.fp_rate.iloc[0])
        for p in ("aif", "ts"):
            for other in ("naive", "none"):
                a, b = f"{p}/psda", f"{p}/{other}"
                xa, xb = paired_runs(sub, a, b, measure)
                tests.append(
                    paired_comparison(
                        xa, xb, label=f"FP={fp:g}, {NAMES[p]}: vs {other}", names=(a, b)
                    )
                )
    return Found(tests, _runs_detail(est))  # its t is T: one row per (agent, run)


def _estimate_means(data: Data) -> Lines:
    """The estimates statement: every agent's mean errors at t = T with 95 % intervals."""
    est = _estimates(data)
    if est is None:
        return []
    lines = [
        "Each agent's errors at t = T, in percentage points: mean [95 % CI] over the runs "
        "(t interval).",
        "",
        "| case | agent | n | " + " | ".join(name for _, name in ESTIMATE_MEASURES) + " |",
        "| --- | --- | ---: |" + " ---: |" * len(ESTIMATE_MEASURES),
    ]
    for (scen, agent), g in est.groupby(["scenario", "agent"], sort=False):
        cells = []
        for m, _ in ESTIMATE_MEASURES:
            x = g[m].to_numpy(dtype=float)
            half = stats.t.ppf(0.975, x.size - 1) * standard_error(x) if x.size > 1 else np.nan
            ci = f" [{x.mean() - half:.2f}, {x.mean() + half:.2f}]" if np.isfinite(half) else ""
            cells.append(f"{x.mean():.2f}{ci}")
        lines.append(f"| {scen} | {agent} | {len(g)} | " + " | ".join(cells) + " |")
    return lines


def _early(horizon: int) -> list[int]:
    return sorted({max(1, horizon // 20), max(1, horizon // 10)})


_POLICY = ("p", HUMAN_BENEFIT_POLICIES)
_AIF_TS = ("p", ("aif", "ts"))
_VS_OTHER = ("other", ("naive", "none"))

#: The statements of Sec. IV-C, in the paper's order.
STATEMENTS: tuple[Statement, ...] = (
    Statement(
        "reports-lower-regret",
        "the scientists' reports lower the regret of every method at FP = 0",
        "a = with reports",
        "b = without",
        "Final regret with the reports (PSDA assuming FP = 0, i.e. naive fusion) against "
        "without, per case and method; claimed direction a < b.",
        pairs=(Pairs("human-benefit", "{p}/psda", "{p}/none", "{scen}, {p_name}", (_POLICY,)),),
        needs="human-benefit",
    ),
    Statement(
        "best-site-more-often",
        "with the reports the best site is picked more often",
        "a = with reports",
        "b = without",
        "Fraction of the T steps spent on the best site (regret increment 0), over all runs "
        "of the human-benefit study, with against without the reports; claimed direction "
        "a > b.",
        direction="greater",
        pairs=(
            Pairs(
                "human-benefit",
                "{p}/psda",
                "{p}/none",
                "{scen}, {p_name}",
                (_AIF_TS,),
                metric="best-site",
            ),
        ),
        after=_representative_run,
        needs="human-benefit",
    ),
    Statement(
        "aif-ts-best",
        "AIF and TS are the best methods with the reports",
        "a = AIF or TS",
        "b = alternative",
        "AIF and TS against each alternative (eps-greedy, UCB, softmax), all with the "
        "reports; claimed direction a < b.",
        pairs=(
            Pairs(
                "human-benefit",
                "{p}/psda",
                "{alt}/psda",
                "{scen}, {p_name} vs {alt_name}",
                (_AIF_TS, ("alt", ALTERNATIVES)),
            ),
        ),
        before=_ranks,
        needs="human-benefit",
    ),
    Statement(
        "k5-most-competitive",
        "K = 5 is where the alternatives are most competitive with AIF",
        "a = margin at {k5}",
        "b = margin elsewhere",
        "The cases have independent runs, so the margins are compared unpaired (Welch's t, "
        "Mann-Whitney U); claimed direction: the margin at K = 5 is the smallest (a < b).",
        compare=_margin_comparisons,
        before=_margin_table,
        needs=lambda data: "human-benefit (K = 5)" if "human-benefit" in data else "human-benefit",
    ),
    Statement(
        "psda",
        "PSDA beats naive fusion and no reports, for AIF and TS, at FP = 0.2, 0.4, 0.6",
        "a = PSDA",
        "b = other",
        "Final regret of PSDA against naive fusion and no reports; claimed direction a < b.",
        pairs=(
            Pairs(
                "varying-fp",
                "{p}/psda",
                "{p}/{other}",
                "FP={fp:g}, {p_name}: vs {other}",
                (_AIF_TS, _VS_OTHER),
            ),
        ),
        needs="varying-fp",
    ),
    Statement(
        "assumed-fp",
        "the assumed FP need not be exact if it is above the true one (footnote)",
        "a = PSDA, assumed FP too high",
        "b = PSDA, exact FP",
        "The paper's footnote: agents need not know the FP rate exactly as long as the "
        "assumed rate is above the true one. The direct test: PSDA assuming an FP 0.2 above "
        "the truth against PSDA assuming the true FP, paired run by run (both studies draw "
        "the same sites, outcomes and reports for run r). The claim is equality, so it is "
        f"supported when the equivalence test (TOST) puts the difference within ±"
        f"{ASSUMED_FP_EQUIVALENCE:g} regret units (about the minimum detectable effect of "
        "these contrasts at 100 runs), contradicted when the over-assumed FP is "
        "significantly worse or better.",
        compare=_assumed_vs_exact,
        after=_same_runs,
        needs=lambda data: "assumed-fp" if "assumed-fp" not in data else "varying-fp",
    ),
    Statement(
        "aif-beats-ts",
        "AIF beats TS (K = 5, C = 3, F = 4)",
        "a = AIF",
        "b = TS",
        "Final regret of AIF against TS with the same fusion; claimed direction a < b.",
        pairs=(
            Pairs(
                "varying-fp",
                "aif/{f}",
                "ts/{f}",
                "FP={fp:g}, fusion {f}",
                (("f", ("none", "naive", "psda")),),
            ),
            Pairs(
                "human-benefit",
                "aif/{f}",
                "ts/{f}",
                "FP=0, fusion {f}",
                (("f", ("none", "psda")),),
                prefix="K5-C3-F4",
                first=True,
            ),
        ),
        needs="varying-fp or human-benefit",
    ),
    Statement(
        "aif-early-lead",
        "in the long runs AIF is ahead of TS at first",
        "a = AIF",
        "b = TS",
        "Cumulative regret of AIF against TS early in the long runs, at t = T/20 and T/10; "
        "claimed direction a < b.",
        pairs=(
            Pairs("asymptotic", "aif/psda", "ts/psda", "{scen}, t = {t}", first=True, at=_early),
        ),
        needs="asymptotic",
    ),
    Statement(
        "ts-asymptotic",
        "in the long runs TS's mean regret ends below AIF's",
        "a = TS",
        "b = AIF",
        "Final regret of TS against AIF; claimed direction a < b. The claim is about the means, "
        "so the t test decides (the Wilcoxon test compares locations, which the medians below "
        "show go the other way).",
        pairs=(
            Pairs(
                "asymptotic", "ts/psda", "aif/psda", "{scen}, t = {T}", first=True, decided_by="t"
            ),
        ),
        after=_medians,
        needs="asymptotic",
    ),
    Statement(
        "aif-bimodal",
        "AIF's final regrets in the long runs are bimodal",
        render=_bimodality,
        needs="asymptotic",
    ),
    Statement(
        "aif-beats-conventional-with-errors",
        "AIF beats the conventional bandits even with erroneous reports (conclusion)",
        "a = AIF",
        "b = conventional",
        "The conclusion: AIF with PSDA beats the conventional bandits (eps-greedy, UCB, "
        "softmax, fed the same reports) even when the reports are wrong at FP > 0; every "
        "agent with PSDA assuming the true FP, in the baselines study; claimed direction "
        "a < b.",
        pairs=(
            Pairs(
                "baselines",
                "aif/psda",
                "{alt}/psda",
                "{scen}, AIF vs {alt_name}",
                (("alt", ALTERNATIVES),),
                prefix="K5-C3-F4-FP0.",
            ),
        ),
        needs="baselines",
    ),
    Statement(
        "aif-lock-in",
        "AIF's high-regret long runs lock on a good, not the best, site (Sec. IV-C-3)",
        render=_lock_in,
        needs="asymptotic",
    ),
    Statement(
        "k15-near-random",
        "at (K, C, F) = (15, 3, 12) AIF's regret is near the random policy's",
        "a = AIF",
        "b = random",
        "A review's finding, checked: with 15 sites of 12 labels in 100 steps AIF barely "
        "learns. Equality claim: supported when the equivalence test (TOST) puts AIF's mean "
        f"final regret within {NEAR_RANDOM_SHARE:.0%} of the random policy's (the margin "
        "below), paired over the baselines study's runs.",
        compare=_near_random,
        needs="baselines (K = 15)",
    ),
    Statement(
        "psda-estimates",
        "PSDA's final estimates are closer to the truth than naive fusion's and no reports', "
        "for AIF and TS, at FP = 0.2, 0.4, 0.6",
        "a = PSDA",
        "b = other",
        "The paper shows it for one run (the posterior figure below); here over every run of "
        "the varying-fp study. The error of an agent's beliefs at t = T is the mean over the K "
        "sites of the total-variation distance between its posterior-predictive label "
        "distribution at the site's context (the Laplace predictive its EFE uses) and the true "
        "label probabilities, in percentage points: what the beliefs can learn from one "
        "context per site, unlike Theta itself. PSDA against naive fusion and no reports, "
        "paired over the runs; claimed direction a < b. The second measure (the preferred "
        "label's probability) is shown, not tested.",
        compare=_estimate_comparisons,
        before=_estimate_means,
        needs=lambda data: (
            "varying-fp (with record_estimates)" if "varying-fp" in data else "varying-fp"
        ),
    ),
)


def statement_number(key: str) -> int:
    """The number of statement ``key`` in the report (its position in :data:`STATEMENTS`)."""
    return next(i for i, s in enumerate(STATEMENTS, start=1) if s.key == key)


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
        f"these are its numbers (statement {statement_number('psda-estimates')} checks the "
        "claim over the runs of the varying-fp study). theta_5, theta_6 (1-based, as in the "
        "paper) are the 0-based flat indices 4 and 5, Theta[1, 0] and Theta[1, 1].",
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
        "runs actually used. Comparisons are paired over the same runs (common random "
        "numbers: paired t and Wilcoxon signed-rank tests, two-sided), with Holm's correction "
        "over every comparison of this report. What the verdicts mean:",
        "",
        f"- *{SUPPORTED}*: the data show the claimed difference (both tests significant "
        "after Holm, alpha = 0.05, and the difference goes the claimed way);",
        f"- *{CONTRADICTED}*: the data show a significant difference the other way;",
        f"- *{NOT_DETECTABLE}*: no significant difference. This is absence of evidence, not "
        "evidence of absence: the MDE column gives the smallest true difference the t test "
        "would have found with 80 % power at this run count, so smaller effects may hide "
        "there;",
        f"- *{PARTLY}* (a statement of several comparisons): some comparisons support it, "
        "none contradicts it.",
        "",
        "Where the claim is equality, the equivalence test (TOST) with the stated margin "
        "decides *supported*. Means are ± 1 standard error.",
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
    adjusted, family = adjusted_comparisons(data)
    for number, statement in enumerate(STATEMENTS, start=1):
        part = evaluate(statement, data, number, adjusted.get(statement.key), family)
        verdict = next(
            (ln.split("**Verdict: ")[1].split(".**")[0] for ln in part if "**Verdict: " in ln),
            "not checked",
        )
        summary.append(f"| {number} | {statement.heading} | {verdict} |")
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
