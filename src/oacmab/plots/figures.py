"""Paper-style figures: mean cumulative regret with a standard-error band, labelled axes.

Every function takes tidy tables (the schema of :func:`oacmab.load_results`) and returns a
matplotlib Figure; :func:`save_figure` writes it as PNG and PDF. Nothing here simulates.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from scipy.stats import norm

from ..analysis import regret_curves, two_means_split

FIGURE_FORMATS = ("png", "pdf")

#: Colours of the paper's figures (AIF orange, TS blue) and for the other baselines.
COLORS = {
    "aif": "tab:orange",
    "ts": "tab:blue",
    "ucb": "tab:green",
    "egreedy": "tab:red",
    "softmax": "tab:purple",
    "random": "tab:gray",
    "oracle": "black",
}
LABELS = {
    "aif": "AIF",
    "ts": "TS",
    "ucb": "UCB",
    "egreedy": r"$\varepsilon$-greedy",
    "softmax": "softmax",
    "random": "random",
    "oracle": "oracle",
}
FUSION_LABELS = {"none": "w/o human", "naive": "w/ human, naive", "psda": "w/ human, PSDA"}
FUSION_STYLES = {"none": "--", "naive": ":", "psda": "-"}

plt.rcParams.update(
    {
        "font.size": 8,
        "axes.titlesize": 8,
        "axes.labelsize": 8,
        "legend.fontsize": 6.5,
        "xtick.labelsize": 7,
        "ytick.labelsize": 7,
        "axes.grid": True,
        "grid.alpha": 0.3,
        "savefig.dpi": 200,
    }
)


def save_figure(fig: Figure, path_stem: str | Path) -> list[Path]:
    """Write ``fig`` to ``<path_stem>.png`` and ``.pdf``; returns the paths."""
    stem = Path(path_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    out = []
    for ext in FIGURE_FORMATS:
        path = stem.with_suffix(f".{ext}")
        fig.savefig(path, bbox_inches="tight")
        out.append(path)
    plt.close(fig)
    return out


def _band(ax: plt.Axes, curve: pd.DataFrame, **kw: object) -> None:
    t = curve.t.to_numpy()
    mean = curve["mean"].to_numpy()
    se = np.nan_to_num(curve["se"].to_numpy())
    (line,) = ax.plot(t, mean, **kw)  # type: ignore[arg-type]
    ax.fill_between(t, mean - se, mean + se, color=line.get_color(), alpha=0.18, lw=0)


def _agent_label(agent: str) -> str:
    policy, _, fusion = agent.partition("/")
    return f"{LABELS.get(policy, policy)} ({FUSION_LABELS.get(fusion, fusion)})"


def _regret_panels(
    steps: pd.DataFrame,
    panels: Sequence[tuple[str, str]],
    agents: Sequence[str],
    ncols: int,
    fusion_label: dict[str, str] | None = None,
) -> Figure:
    curves = regret_curves(steps)
    nrows = int(np.ceil(len(panels) / ncols))
    fig, axes = plt.subplots(
        nrows, ncols, figsize=(3.4 * ncols, 2.5 * nrows), squeeze=False, sharex=True
    )
    for ax, (scenario, title) in zip(axes.flat, panels, strict=False):
        sub = curves[curves.scenario == scenario]
        for agent in agents:
            cur = sub[sub.agent == agent]
            if cur.empty:
                continue
            policy, _, fusion = agent.partition("/")
            label = f"{LABELS.get(policy, policy)} ({(fusion_label or FUSION_LABELS)[fusion]})"
            _band(ax, cur, color=COLORS.get(policy), ls=FUSION_STYLES[fusion], lw=1.2, label=label)
        ax.set_title(title)
        ax.set_xlabel("iteration $t$")
        ax.set_ylabel("cumulative regret")
    for ax in list(axes.flat)[len(panels) :]:
        ax.set_visible(False)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    ncol = min(len(labels), 5) or 1
    height = 2.5 * nrows
    legend_frac = (0.2 * int(np.ceil(len(labels) / ncol)) + 0.1) / height
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 1.0 - legend_frac))
    fig.legend(
        handles, labels, loc="upper center", ncol=ncol, frameon=False, bbox_to_anchor=(0.5, 1.0)
    )
    return fig


def plot_human_benefit(steps: pd.DataFrame, scenarios: Sequence[str]) -> Figure:
    """Fig. result_1: cumulative regret at FP = 0 for every method, with (solid) and without
    (dashed) the scientists' reports, one panel per (K, C, F)."""
    agents = sorted(steps.agent.unique(), key=lambda a: (a.split("/")[0], a.split("/")[1]))
    panels = []
    for s in scenarios:
        row = steps[steps.scenario == s].iloc[0]
        panels.append((s, f"K={row.K}, C={row.C}, F={row.F}"))
    return _regret_panels(
        steps,
        panels,
        agents,
        ncols=2,
        fusion_label={"none": "w/o human", "naive": "w/ human", "psda": "w/ human"},
    )


def plot_varying_fp(steps: pd.DataFrame, scenarios: Sequence[str]) -> Figure:
    """Fig. varying_FP: AIF and TS with no, naive and PSDA fusion, one panel per FP rate."""
    agents = [f"{p}/{f}" for p in ("aif", "ts") for f in ("none", "naive", "psda")]
    panels = []
    for s in scenarios:
        row = steps[steps.scenario == s].iloc[0]
        panels.append((s, f"FP = {row.fp_rate:g} (K={row.K}, C={row.C}, F={row.F})"))
    return _regret_panels(steps, panels, agents, ncols=len(panels))


def plot_site_transitions(
    steps: pd.DataFrame,
    reports: pd.DataFrame,
    with_reports: str,
    without: str,
    best_site: int,
) -> Figure:
    """Fig. pulled_arm_transition: the site chosen at each step with (yellow) and without
    (gray) the reports; black triangles where reports were fused."""
    fig, ax = plt.subplots(figsize=(3.5, 2.4))
    for agent, color, marker, label in (
        (without, "0.55", "s", "w/o $o_E$"),
        (with_reports, "goldenrod", "o", "w/ $o_E$"),
    ):
        cur = steps[steps.agent == agent].sort_values("t")
        ax.plot(cur.t, cur.arm + 1, color=color, lw=0.6, alpha=0.7)
        ax.plot(cur.t, cur.arm + 1, ls="none", marker=marker, ms=2.6, color=color, label=label)
    fused = np.unique(reports[reports.agent == with_reports].step_arrive.to_numpy())
    if fused.size:
        ax.plot(fused, np.full(fused.size, 0.3), "k^", ms=3.5, label="fusion of $o_E$")
    ax.axhline(
        best_site + 1, color="tab:red", lw=0.6, ls=":", label=f"best site ($k$={best_site + 1})"
    )
    k = int(steps.K.iloc[0])
    ax.set_ylim(0, k + 1)
    ax.set_yticks(range(1, k + 1, max(1, k // 8)))
    ax.set_xlabel("iteration $t$")
    ax.set_ylabel("selected site $k$")
    fig.legend(loc="upper center", ncol=4, frameon=False, bbox_to_anchor=(0.5, 1.0))
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.9))
    return fig


def _mixture_pdf(comp: pd.DataFrame, grid: np.ndarray) -> np.ndarray:
    w = comp.weight.to_numpy()[:, None]
    mu = comp["mean"].to_numpy()[:, None]
    sd = np.sqrt(comp["var"].to_numpy())[:, None]
    return np.asarray((w * norm.pdf(grid[None, :], mu, sd)).sum(0))


def plot_posterior_transitions(
    marginals: pd.DataFrame,
    truth: dict[int, float],
    steps_shown: Sequence[int],
    track_agent: str,
    final_agents: Sequence[str],
) -> Figure:
    """Fig. estimates_transitions: marginal posterior densities of two parameters.

    marginals : rows (agent, t, param, component, weight, mean, var), the 1-D marginal mixture
        of each parameter. Top row: ``track_agent`` at ``steps_shown``; bottom row: the final
        marginals of ``final_agents``. Dashed vertical lines: the true values.
    """
    params = sorted(truth)
    colors = ["tab:blue", "tab:orange", "tab:green", "tab:red"]
    ncols = max(len(steps_shown), len(final_agents))
    fig, axes = plt.subplots(2, ncols, figsize=(1.9 * ncols, 3.6), squeeze=False)
    t_final = int(marginals.t.max())
    lo = min(
        min(truth.values()) - 2.0, float((marginals["mean"] - 3 * np.sqrt(marginals["var"])).min())
    )
    hi = max(
        max(truth.values()) + 2.0, float((marginals["mean"] + 3 * np.sqrt(marginals["var"])).max())
    )
    grid = np.linspace(max(lo, -8), min(hi, 9), 400)

    def draw(ax: plt.Axes, sub: pd.DataFrame, title: str) -> None:
        for c, p in zip(colors, params, strict=False):
            comp = sub[sub.param == p]
            if not comp.empty:
                ax.plot(
                    grid, _mixture_pdf(comp, grid), color=c, lw=1.2, label=rf"$\theta_{{{p + 1}}}$"
                )
            ax.axvline(truth[p], color=c, ls="--", lw=0.8)
        ax.set_title(title)
        ax.set_xlabel(r"$\theta$")

    for j, t in enumerate(steps_shown):
        draw(
            axes[0, j],
            marginals[(marginals.agent == track_agent) & (marginals.t == t)],
            f"{_agent_label(track_agent)}\n$t$ = {t}",
        )
    for j, agent in enumerate(final_agents):
        draw(
            axes[1, j],
            marginals[(marginals.agent == agent) & (marginals.t == t_final)],
            f"{FUSION_LABELS.get(agent.partition('/')[2], agent)}, $t$ = {t_final}",
        )
    for ax in list(axes[0, len(steps_shown) :]) + list(axes[1, len(final_agents) :]):
        ax.set_visible(False)
    axes[0, 0].set_ylabel("density")
    axes[1, 0].set_ylabel("density")
    axes[0, 0].legend(loc="upper left")
    fig.tight_layout()
    return fig


def plot_asymptotic(steps: pd.DataFrame, aif: str, ts: str) -> Figure:
    """Fig. asymptotic: mean regret of AIF (orange) and TS (blue) over a long horizon, and the
    means of AIF's two clusters of runs (magenta: low final regret, green: high)."""
    curves = regret_curves(steps)
    fig, ax = plt.subplots(figsize=(3.4, 2.5))
    _band(ax, curves[curves.agent == ts], color=COLORS["ts"], lw=1.3, label=_agent_label(ts))
    _band(ax, curves[curves.agent == aif], color=COLORS["aif"], lw=1.3, label=_agent_label(aif))
    a = steps[steps.agent == aif]
    final = a[a.t == a.t.max()].set_index("run").regret
    _, high = two_means_split(final.to_numpy())
    for mask, color, name in (
        (~high, "magenta", "AIF, low cluster"),
        (high, "green", "AIF, high cluster"),
    ):
        runs = final.index[mask]
        if len(runs) == 0:
            continue
        sub = a[a.run.isin(runs)]
        cur = sub.groupby("t").regret.agg(["mean", "std", "size"]).reset_index()
        cur["se"] = cur["std"] / np.sqrt(cur["size"])
        _band(ax, cur, color=color, lw=0.9, ls="-", label=f"{name} (n={len(runs)})")
    ax.set_xlabel("iteration $t$")
    ax.set_ylabel("cumulative regret")
    ax.legend(loc="upper left")
    fig.tight_layout()
    return fig


def plot_final_histogram(steps: pd.DataFrame, agents: Sequence[str], bins: int = 40) -> Figure:
    """Fig. hist: histogram of the final cumulative regrets of each agent."""
    fig, ax = plt.subplots(figsize=(3.4, 2.4))
    last = steps[steps.t == steps.t.max()]
    edges = np.histogram_bin_edges(last.regret, bins=bins)
    for agent in agents:
        policy = agent.partition("/")[0]
        vals = last[last.agent == agent].regret
        ax.hist(
            vals, bins=list(edges), alpha=0.55, color=COLORS.get(policy), label=_agent_label(agent)
        )
    ax.set_xlabel(f"cumulative regret at $T$ = {int(steps.t.max())}")
    ax.set_ylabel("number of runs")
    ax.legend()
    fig.tight_layout()
    return fig
