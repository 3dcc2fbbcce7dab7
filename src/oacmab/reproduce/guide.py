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
(:data:`oacmab.reproduce.structure.GUIDE_FAMILIES`), whose table also heads
``structure.md``; both are written by :func:`oacmab.reproduce.decision.decision_table`, the
one code path of best, runner-up and verdicts.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pandas as pd

from ..analysis import final_regret
from . import structure
from .decision import VERDICTS, Data, Family, Row, decision_table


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
    *structure.GUIDE_FAMILIES,
]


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
