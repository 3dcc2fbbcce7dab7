"""The decision table of ``guide.md`` ("which method to fly") and of ``structure.md``'s
summary: the one code path of a row's best agent, runner-up and verdicts.

A :class:`Family` is data: a name, the experiment it needs, what it covers, and a function
from the loaded results to its rows (:class:`Row`, each a label and one row per agent and run,
every agent on the same runs). :func:`decision_table` writes, for every row, the agent of
lowest mean final regret with its 95 % t interval, the runner-up's mean, and each of the
paper's agents against the best: the paired comparison of the claim that the paper's agent
is lower, with both Holm-adjusted two-sided p-values (paired t, Wilcoxon signed-rank; Holm
over every comparison of the table) and its verdict (:data:`VERDICTS`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import pandas as pd

from ..analysis import HolmFamily, paired_comparison, paired_runs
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
