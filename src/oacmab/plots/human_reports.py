"""Figures of the human-reports experiments (issue 10): regret curves per arm, and the learned
FP of each reporter over time against the truth. Bands are mean +- 1 s.e. over runs (stated
in the legends). Styles are applied inside the functions (no global matplotlib changes)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from .figures import styled

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure


def _subplots(n: int) -> tuple[Figure, np.ndarray]:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5.2 * n, 3.8))
    return fig, fig.subplots(1, n, squeeze=False)


def _band(ax: Any, x: Any, mean: Any, se: Any, label: str, **kw: Any) -> None:
    (line,) = ax.plot(x, mean, label=label, **kw)
    ax.fill_between(x, mean - se, mean + se, color=line.get_color(), alpha=0.2, lw=0)


@styled
def plot_regret_arms(
    steps: pd.DataFrame, arms: Sequence[tuple[str, str, str]], panels: Sequence[str], title: str
) -> Figure:
    """Mean cumulative regret (band: mean +- 1 s.e. over runs) of each arm (scenario, agent,
    label); one panel per policy prefix in ``panels`` (arms whose agent starts with it)."""
    fig, axes = _subplots(len(panels))
    for ax, prefix in zip(axes[0], panels, strict=True):
        for scen, agent, label in arms:
            if not agent.startswith(prefix + "/"):
                continue
            sel = steps[(steps.scenario == scen) & (steps.agent == agent)]
            g = sel.groupby("t")["regret"]
            mean, se = g.mean(), g.sem()
            _band(ax, mean.index.to_numpy(), mean.to_numpy(), se.to_numpy(), label)
        n = int(steps.run.nunique())
        ax.set_title(f"{prefix.upper()} ({n} runs)")
        ax.set_xlabel("step t")
        ax.set_ylabel("cumulative regret")
        ax.legend(title="mean ± 1 s.e.", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


@styled
def plot_learned_fp(reports: pd.DataFrame, truth: dict[str, float], scenario: str) -> Figure:
    """The learned FP of each reporter against the step the report arrived (mean +- 1 s.e.
    over runs of the value after each step's reports, carried forward), truth dashed."""
    rep = reports[reports.scenario == scenario]
    agents = list(dict.fromkeys(rep.agent))
    fig, axes = _subplots(len(agents))
    horizon = int(rep.step_arrive.max()) if len(rep) else 1
    steps = np.arange(1, horizon + 1)
    for ax, agent in zip(axes[0], agents, strict=True):
        sel = rep[rep.agent == agent]
        for i, (name, fp) in enumerate(truth.items()):
            one = sel[sel.reporter == name]
            last = one.groupby(["run", "step_arrive"])["learned_fp"].last().unstack("run")
            grid = last.reindex(steps).ffill()
            mean = grid.mean(axis=1).to_numpy()
            se = grid.sem(axis=1).to_numpy()
            color = f"C{i}"
            _band(ax, steps, mean, se, f"{name} (true FP {fp:g})", color=color)
            ax.axhline(fp, color=color, ls="--", lw=1)
        ax.set_ylim(0, 1)
        ax.set_title(f"{agent}: learned FP ({int(sel.run.nunique())} runs)")
        ax.set_xlabel("step t")
        ax.set_ylabel("FP PSDA assumes next")
        ax.legend(title="mean ± 1 s.e.; dashed: truth", fontsize=8)
    fig.tight_layout()
    return fig
