"""Figures of the changing-goals and switching-sites experiments (issue 11).

Mean cumulative regret with a band of one standard error ("mean ± 1 s.e." in the legends),
dotted vertical lines at the switches, and the distribution of AIF's and TS's regret in the
windows before and after a switch. Styles are applied inside each function (no pyplot, no
rcParams changes at import).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from ..analysis import regret_curves
from .figures import BAND_NOTE, COLORS, FUSION_STYLES, LABELS, _band, _figure, styled

FUSION_NAMES = {"none": "w/o human", "psda": "w/ human, PSDA"}


def _label(agent: str) -> str:
    policy, _, fusion = agent.partition("/")
    return f"{LABELS.get(policy, policy)} ({FUSION_NAMES.get(fusion, fusion)})"


def _switch_lines(ax: object, steps: Sequence[int]) -> None:
    for s in steps:
        ax.axvline(s - 0.5, color="0.4", ls=":", lw=0.8)  # type: ignore[attr-defined]


@styled
def plot_dynamic_preference(
    steps_by_setting: Mapping[str, pd.DataFrame], periods: Mapping[str, int]
) -> Figure:
    """One panel per setting: mean cumulative regret of every agent, switches marked."""
    settings = list(steps_by_setting)
    fig, axes = _figure(1, len(settings), (3.4 * len(settings), 2.8))
    for ax, setting in zip(axes[0], settings, strict=True):
        st = steps_by_setting[setting]
        curves = regret_curves(st)
        n = int(st.run.nunique())
        for agent in dict.fromkeys(st.agent):
            policy, _, fusion = agent.partition("/")
            cur = curves[curves.agent == agent]
            _band(
                ax,
                cur,
                color=COLORS.get(policy),
                ls=FUSION_STYLES.get(fusion, "-"),
                lw=1.1,
                label=_label(agent),
            )
        t_max = int(st.t.max())
        every = periods[setting]
        _switch_lines(ax, range(every + 1, t_max + 1, every))
        ax.set_title(f"preferred label switches every {every} steps ({n} runs)")
        ax.set_xlabel("step t")
        ax.set_ylabel("cumulative regret (preference in force)")
        ax.set_xlim(0, t_max)
    axes[0][-1].legend(title=BAND_NOTE, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.tight_layout()
    return fig


@styled
def plot_switching(
    steps: pd.DataFrame, chosen: Mapping[str, Mapping[str, float]], period: int = 50
) -> Figure:
    """One panel per variant: AIF and TS without and with their chosen forgetting rate."""
    variants = [v for v in ("every50", "hazard") if steps.scenario.str.startswith(v).any()]
    fig, axes = _figure(1, len(variants), (3.4 * len(variants), 2.8))
    for ax, variant in zip(axes[0], variants, strict=True):
        sub = steps[steps.scenario.str.startswith(variant + "-")]
        curves = regret_curves(sub)
        for agent in ("aif/none", "ts/none"):
            policy = agent.partition("/")[0]
            rates = sorted({0.0, float(chosen.get(variant, {}).get(agent, 0.0))})
            for rate in rates:
                scen = f"{variant}-forget{rate:g}"
                cur = curves[(curves.scenario == scen) & (curves.agent == agent)]
                if cur.empty:
                    continue
                _band(
                    ax,
                    cur,
                    color=COLORS.get(policy),
                    ls="-" if rate else "--",
                    lw=1.1,
                    label=f"{LABELS.get(policy, policy)}, forgetting r = {rate:g}",
                )
        t_max = int(sub.t.max())
        if variant == "every50":
            _switch_lines(ax, range(period + 1, t_max + 1, period))
            title = f"Theta redrawn every {period} steps"
        else:
            title = f"Theta redrawn with hazard 1/{period} per step"
        ax.set_title(f"{title} ({int(sub.run.nunique())} runs)")
        ax.set_xlabel("step t")
        ax.set_ylabel("cumulative regret (sites in force)")
        ax.set_xlim(0, t_max)
    axes[0][0].legend(title=BAND_NOTE, loc="upper left")
    fig.tight_layout()
    return fig


@styled
def plot_switch_windows(
    windows: Sequence[tuple[str, pd.DataFrame]], agents: Sequence[str], bins: int = 25
) -> Figure:
    """Histograms over runs of the regret in each window (columns), one row per agent: is
    the regret bimodal (some runs locked on a suboptimal site) before and after a switch?"""
    fig, axes = _figure(
        len(agents), len(windows), (2.3 * len(windows), 2.0 * len(agents)), sharex=True
    )
    top = max((float(w.regret.max()) for _, w in windows), default=1.0)
    edges = np.linspace(0.0, max(top, 1e-9), bins + 1)
    for i, agent in enumerate(agents):
        policy = agent.partition("/")[0]
        for j, (label, w) in enumerate(windows):
            ax = axes[i][j]
            x = w[w.agent == agent].regret.to_numpy()
            ax.hist(x, bins=edges, color=COLORS.get(policy), alpha=0.8)
            locked = float(w[w.agent == agent].locked_suboptimal.mean()) if x.size else 0.0
            where = label.replace(" (", "\n(")
            name = LABELS.get(policy, policy)
            ax.set_title(f"{name}, {where}\n{locked:.0%} locked on a suboptimal site", fontsize=5.5)
            if j == 0:
                ax.set_ylabel("runs")
            if i == len(agents) - 1:
                ax.set_xlabel("regret in window")
    fig.tight_layout()
    return fig


__all__ = ["plot_dynamic_preference", "plot_switch_windows", "plot_switching"]
