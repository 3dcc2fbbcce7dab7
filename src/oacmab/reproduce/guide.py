"""``guide.md``: which method to fly, a decision table generated from the stored results.

For every scenario family the project runs (:data:`FAMILIES`) and every row of it (a case of
the family: a site count, an FP rate, a switching variant, ...), the agent of lowest mean
final regret, its mean with the 95 % t interval, the runner-up, and the verdict of the
paper's agents (AIF and TS) against the best: the paired comparison of the claim that the
paper's agent is lower (the paper's thesis), Holm-adjusted over every comparison of the
guide, with both adjusted two-sided p-values (paired t, Wilcoxon signed-rank: a verdict other
than "not detectable" needs both below 0.05); "supported" would mean it beats the best,
"contradicted" that it is significantly worse, "not detectable" that the runs cannot tell
them apart (with the minimum detectable effect).

A family is data: a name, what it covers, and a function from the loaded results to its rows
(each a label and one row per agent and run, every agent on the same runs). Another study
adds its families by appending to :data:`FAMILIES`: the structure study
(:mod:`oacmab.reproduce.structure`) adds one per family of its own
(:data:`STRUCTURE_FAMILIES`), whose table also heads ``structure.md``
(:func:`decision_table`, the one code path of best, runner-up and verdicts).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from ..analysis import HolmFamily, final_regret, paired_comparison, paired_runs
from . import structure
from .markdown import mean_ci, p_value

Data = dict[str, Any]


@dataclass(frozen=True)
class Row:
    """One row of the table: ``label`` and ``finals`` (columns agent, run, regret; one row per
    agent and run, all agents over the same runs); ``paper``: the paper's agents compared
    with the best."""

    label: str
    finals: pd.DataFrame
    paper: tuple[str, ...]


@dataclass(frozen=True)
class Family:
    """A scenario family: its ``name``, the ``experiment`` it needs, what it ``covers`` (one
    line) and ``rows``: loaded results -> its rows."""

    name: str
    experiment: str
    covers: str
    rows: Callable[[Data], list[Row]]


def _sweep_rows(
    prefix_fp: tuple[tuple[str, str], ...], fusions: tuple[str, ...], paper: tuple[str, ...]
) -> Callable[[Data], list[Row]]:
    """Rows of the baselines study: (label, scenario) pairs, the agents of ``fusions``."""

    def rows(data: Data) -> list[Row]:
        steps = data["baselines"]["steps"]
        fin = final_regret(steps)
        out = []
        for label, scen in prefix_fp:
            sel = fin[(fin.scenario == scen) & fin.agent.str.endswith(fusions)]
            if not sel.empty:
                out.append(Row(label, sel[["agent", "run", "regret"]], paper))
        return out

    return rows


_CASES = (
    ("K=5, C=3, F=4", "K5-C3-F4-FP0"),
    ("K=10, C=3, F=4", "K10-C3-F4-FP0"),
    ("K=10, C=6, F=8", "K10-C6-F8-FP0"),
    ("K=15, C=3, F=12", "K15-C3-F12-FP0"),
)
_FP = tuple((f"K=5, C=3, F=4, FP {fp:g}", f"K5-C3-F4-FP{fp:g}") for fp in (0.2, 0.4, 0.6))


def _switching_rows(data: Data) -> list[Row]:
    from .dynamic import SWITCH_VARIANTS, _rate_name

    d = data["switching"]
    frames = [d["steps"][s] for s in ("main", "baselines") if s in d["steps"]]
    steps = pd.concat(frames, ignore_index=True)
    chosen = d["meta"].get("chosen", {})
    fin = final_regret(steps)
    out = []
    for variant, _ in SWITCH_VARIANTS:
        rows = [fin[fin.scenario == _rate_name(variant, 0.0)]]
        for agent, rate in chosen.get(variant, {}).items():
            if rate > 0:
                sel = fin[(fin.scenario == _rate_name(variant, rate)) & (fin.agent == agent)]
                rows.append(sel.assign(agent=f"{agent} + forgetting {rate:g}"))
        both = pd.concat(rows)
        if not both.empty:
            out.append(Row(f"{variant}", both[["agent", "run", "regret"]], ("aif/none", "ts/none")))
    return out


def _preference_rows(data: Data) -> list[Row]:
    out = []
    for sub, steps in data["dynamic-preference"]["steps"].items():
        fin = final_regret(steps)
        out.append(Row(sub, fin[["agent", "run", "regret"]], ("aif/psda", "ts/psda")))
    return out


def _structure_rows(fam: structure.Family) -> Callable[[Data], list[Row]]:
    """The row of structure family ``fam``: every agent of every variant (run r of each faces
    the same world), the paper's agents (:func:`oacmab.reproduce.structure.paper_agents`)."""

    def rows(data: Data) -> list[Row]:
        finals = data["structure"]["finals"]
        if finals.empty:
            return []
        sel = finals[finals.family == fam.name]
        if sel.empty:
            return []
        label = f"K = {fam.scenario['n_sites']:,}"
        return [Row(label, sel[["agent", "run", "regret"]], structure.paper_agents(fam))]

    return rows


#: The structure study's families (``oacmab reproduce structure``), one row each.
STRUCTURE_FAMILIES: list[Family] = [
    Family(f.name, structure.NAME, f.description, _structure_rows(f)) for f in structure.FAMILIES
]

#: The scenario families of the guide, in table order.
FAMILIES: list[Family] = [
    Family(
        "independent sites, no reports",
        "baselines",
        "the paper's four (K, C, F) cases, FP 0, every agent without reports",
        _sweep_rows(_CASES, ("/none",), ("aif/none", "ts/none")),
    ),
    Family(
        "independent sites, correct reports",
        "baselines",
        "the four cases with the scientists' reports at FP 0; every agent, with or without them",
        _sweep_rows(_CASES, ("/none", "/psda"), ("aif/psda", "ts/psda")),
    ),
    Family(
        "uniform reporter errors",
        "baselines",
        "K=5, C=3, F=4, reports wrong with probability FP (PSDA assumes the true FP)",
        _sweep_rows(_FP, ("/none", "/psda"), ("aif/psda", "ts/psda")),
    ),
    Family(
        "switching sites",
        "switching",
        "every site's Theta redrawn every 50 steps or with hazard 0.02, T = 300, no reports",
        _switching_rows,
    ),
    Family(
        "changing preferences",
        "dynamic-preference",
        "the preferred label switches every 20 (T = 100) or 50 (T = 200) steps, FP 0.2",
        _preference_rows,
    ),
    *STRUCTURE_FAMILIES,
]


def _table(families: list[Family], data: Data, holm: HolmFamily) -> list[str]:
    """One pass over the rows of ``families``: their comparisons taken by ``holm``."""
    lines = [
        "| family | case | runs | best agent: final regret [95 % CI] | runner-up | "
        "paper's agents against the best (diff; Holm p: t, Wilcoxon; MDE): verdict |",
        "| --- | --- | ---: | --- | --- | --- |",
    ]
    for fam in families:
        if fam.experiment not in data:
            lines.append(f"| {fam.name} | _not run_ (`{fam.experiment}`) | | | | |")
            continue
        for row in fam.rows(data):
            means = row.finals.groupby("agent").regret.mean().sort_values()
            best, runner = str(means.index[0]), str(means.index[1])
            xb = row.finals[row.finals.agent == best].regret.to_numpy()
            tests = [
                paired_comparison(
                    *paired_runs(row.finals, agent, best),
                    "less",
                    label=f"{fam.name}, {row.label}: {agent} vs {best}",
                    names=(agent, best),
                )
                for agent in row.paper
                if agent != best and agent in means.index
            ]
            verdicts = [
                f"{t.a}: {t.diff_mean:+.2f}; p {p_value(t.p_t2_holm)}, "
                f"{p_value(t.p_rank2_holm)}; MDE {t.mde:.2f}: {t.verdict()}"
                for t in holm.take(tests)
            ]
            verdicts += [f"{a}: is the best" for a in row.paper if a == best]
            lines.append(
                f"| {fam.name} | {row.label} | {xb.size} | {best}: {mean_ci(xb)} | "
                f"{runner}: {means[runner]:.2f} | {'; '.join(verdicts)} |"
            )
    return lines


def decision_table(families: list[Family], data: Data) -> tuple[list[str], int]:
    """The decision table of ``families`` from the loaded results ``data`` and the number of
    its comparisons, Holm-adjusted together (two passes over the rows)."""
    holm = HolmFamily()
    _table(families, data, holm)
    holm.adjust()
    return _table(families, data, holm), holm.size


#: How the table's verdicts are read; guide.md and structure.md say it alike.
VERDICTS = (
    "Verdicts: *supported* would mean the paper's agent beats the best; *contradicted*: it is "
    "significantly worse; *not detectable*: the runs cannot tell them apart (MDE: the "
    "difference the t test would find with 80 % power). A verdict other than not detectable "
    "needs both Holm-adjusted p-values, the paired t test's and the Wilcoxon signed-rank "
    "test's (shown in that order), below 0.05."
)


def guide_lines(data: Data) -> list[str]:
    """The lines of guide.md from the loaded results ``data`` (Holm over the guide)."""
    rows, size = decision_table(FAMILIES, data)
    return [
        "# Which method to fly",
        "",
        "Generated by `oacmab reproduce` (`oacmab plot DIR` redraws it) from the results in "
        "this directory. For each scenario family the project runs and each case of it: the "
        "agent of lowest mean final regret with its 95 % t interval, the runner-up's mean, and "
        "the paper's agents (AIF and TS; with PSDA where reports arrive) against the best, "
        "paired over the same runs (paired t and Wilcoxon tests, two-sided, Holm-adjusted over "
        f"the {size} comparisons of this guide). {VERDICTS} Agents: `<policy>/<fusion>`, "
        "`none` without reports, `psda` with PSDA fusion; in the structure study's families "
        "(`oacmab reproduce structure`, structure.md) `<policy>[variant]/<fusion>`, plain names "
        "being the paper's per-site beliefs with Laplace updates.",
        "",
        "Families: " + "; ".join(f"**{f.name}**: {f.covers}" for f in FAMILIES) + ".",
        "",
        *rows,
        "",
    ]


def write_guide(out: Path, data: Data) -> Path:
    """Write ``out/guide.md`` from the loaded results."""
    path = out / "guide.md"
    path.write_text("\n".join(guide_lines(data)))
    return path
