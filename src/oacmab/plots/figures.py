"""Paper-style figures: mean cumulative regret with a band of one standard error.

Every function takes tidy tables (the schema of :func:`oacmab.load_results`) and returns a
matplotlib Figure; :func:`save_figure` writes it as PNG and PDF. Nothing here simulates.

The figures are :class:`matplotlib.figure.Figure` objects made without pyplot (so no backend
is chosen or needed), and their style (:data:`STYLE`) is applied inside each function with
:func:`matplotlib.rc_context`: importing this module changes neither the backend nor
``matplotlib.rcParams``. Sites are labelled 1-based where the figure says so (as the paper
does); parameters theta_5, theta_6 are the paper's 1-based names of flat indices 4 and 5.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import matplotlib as mpl
import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from scipy.stats import norm

from ..analysis import final_regret, regret_curves, two_means_split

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
#: At FP = 0 PSDA is naive fusion: both are just "w/ human".
FUSION_LABELS_FP0 = {"none": "w/o human", "naive": "w/ human", "psda": "w/ human"}
FUSION_STYLES = {"none": "--", "naive": ":", "psda": "-"}

#: The figures' style, applied inside every plotting function (never at import).
STYLE: dict[Any, Any] = {
    "font.size": 8,
    "axes.titlesize": 8,
    "axes.labelsize": 8,
    "legend.fontsize": 6.5,
    "legend.title_fontsize": 6.5,
    "xtick.labelsize": 7,
    "ytick.labelsize": 7,
    "axes.grid": True,
    "grid.alpha": 0.3,
}
DPI = 200
BAND_NOTE = "mean ± 1 s.e."

_F = TypeVar("_F", bound=Callable[..., Figure])


def styled(func: _F) -> _F:
    """Run a plotting function inside ``matplotlib.rc_context(STYLE)``."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Figure:
        with mpl.rc_context(STYLE):
            return func(*args, **kwargs)

    return wrapper  # type: ignore[return-value]


def _figure(nrows: int, ncols: int, figsize: tuple[float, float], **kw: Any) -> tuple[Figure, Any]:
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(nrows, ncols, squeeze=False, **kw)


def save_figure(fig: Figure, path_stem: str | Path) -> list[Path]:
    """Write ``fig`` to ``<path_stem>.png`` and ``.pdf``; returns the paths."""
    stem = Path(path_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    out = []
    with mpl.rc_context(STYLE):
        for ext in FIGURE_FORMATS:
            path = stem.with_suffix(f".{ext}")
            fig.savefig(path, bbox_inches="tight", dpi=DPI)
            out.append(path)
    return out


def _band(ax: Axes, curve: pd.DataFrame, **kw: Any) -> None:
    t = curve.t.to_numpy()
    mean = curve["mean"].to_numpy()
    se = np.nan_to_num(curve["se"].to_numpy())
    (line,) = ax.plot(t, mean, **kw)
    ax.fill_between(t, mean - se, mean + se, color=line.get_color(), alpha=0.18, lw=0)


def _fusion_labels(steps: pd.DataFrame) -> dict[str, str]:
    fp = steps.fp_rate.unique() if "fp_rate" in steps.columns else np.array([np.nan])
    return FUSION_LABELS_FP0 if np.all(fp == 0) else FUSION_LABELS


def _agent_label(agent: str, fusion_labels: dict[str, str] | None = None) -> str:
    policy, _, fusion = agent.partition("/")
    return f"{LABELS.get(policy, policy)} ({(fusion_labels or FUSION_LABELS).get(fusion, fusion)})"


def _n_runs(steps: pd.DataFrame) -> str:
    n = steps.groupby(["scenario", "agent"]).run.nunique() if "scenario" in steps else None
    if n is None or n.empty:
        return ""
    return f"{int(n.min())}" if n.min() == n.max() else f"{int(n.min())}-{int(n.max())}"


def _regret_panels(
    steps: pd.DataFrame,
    panels: Sequence[tuple[str, str]],
    agents: Sequence[str],
    ncols: int,
    fusion_label: dict[str, str] | None = None,
) -> Figure:
    curves = regret_curves(steps)
    nrows = int(np.ceil(len(panels) / ncols))
    fig, axes = _figure(nrows, ncols, (3.4 * ncols, 2.5 * nrows), sharex=True)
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
    legend_frac = (0.2 * int(np.ceil(len(labels) / ncol)) + 0.22) / height
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 1.0 - legend_frac))
    fig.legend(
        handles,
        labels,
        loc="upper center",
        ncol=ncol,
        frameon=False,
        bbox_to_anchor=(0.5, 1.0),
        title=f"{BAND_NOTE} over {_n_runs(steps)} runs",
    )
    return fig


@styled
def plot_human_benefit(steps: pd.DataFrame, scenarios: Sequence[str]) -> Figure:
    """Fig. result_1: cumulative regret at FP = 0 for every method, with (solid) and without
    (dashed) the scientists' reports, one panel per (K, C, F)."""
    agents = sorted(steps.agent.unique(), key=lambda a: (a.split("/")[0], a.split("/")[1]))
    panels = []
    for s in scenarios:
        row = steps[steps.scenario == s].iloc[0]
        panels.append((s, f"K={row.K}, C={row.C}, F={row.F}"))
    return _regret_panels(steps, panels, agents, ncols=2, fusion_label=FUSION_LABELS_FP0)


@styled
def plot_varying_fp(steps: pd.DataFrame, scenarios: Sequence[str]) -> Figure:
    """Fig. varying_FP: AIF and TS with no, naive and PSDA fusion, one panel per FP rate
    (with ``seed_group`` set, run r of every panel has the same sites and outcome stream)."""
    agents = [f"{p}/{f}" for p in ("aif", "ts") for f in ("none", "naive", "psda")]
    panels = []
    for s in scenarios:
        row = steps[steps.scenario == s].iloc[0]
        panels.append((s, f"FP = {row.fp_rate:g} (K={row.K}, C={row.C}, F={row.F})"))
    return _regret_panels(steps, panels, agents, ncols=len(panels))


@styled
def plot_site_transitions(
    steps: pd.DataFrame,
    reports: pd.DataFrame,
    with_reports: str,
    without: str,
    best_site: int,
    run: int | None = None,
) -> Figure:
    """Fig. pulled_arm_transition: the site chosen at each step with (yellow) and without
    (gray) the reports; black triangles where reports were fused. Sites are shown 1-based
    (the axis says so); ``run`` is named in the title."""
    fig, axes = _figure(1, 1, (3.5, 2.5))
    ax = axes[0, 0]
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
    ax.set_ylabel("selected site $k$ (1-based)")
    if run is not None:
        ax.set_title(f"run {run} (median gain in steps on the best site)")
    fig.legend(loc="upper center", ncol=4, frameon=False, bbox_to_anchor=(0.5, 1.0))
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.86))
    return fig


def _mixture_pdf(comp: pd.DataFrame, grid: np.ndarray) -> np.ndarray:
    w = comp.weight.to_numpy()[:, None]
    mu = comp["mean"].to_numpy()[:, None]
    sd = np.sqrt(comp["var"].to_numpy())[:, None]
    return np.asarray((w * norm.pdf(grid[None, :], mu, sd)).sum(0))


def _mixture_sd(comp: pd.DataFrame) -> float:
    w = comp.weight.to_numpy()
    mu = comp["mean"].to_numpy()
    m = float(w @ mu)
    return float(np.sqrt(w @ (comp["var"].to_numpy() + (mu - m) ** 2)))


@styled
def plot_posterior_transitions(
    marginals: pd.DataFrame,
    truth: dict[int, float],
    steps_shown: Sequence[int],
    track_agent: str,
    final_agents: Sequence[str],
    sd_floor: dict[int, float] | None = None,
    identified: pd.DataFrame | None = None,
) -> Figure:
    """Fig. estimates_transitions: marginal posterior densities of two parameters.

    marginals : rows (agent, t, param, component, weight, mean, var), the 1-D marginal mixture
        of each parameter. Top row: ``track_agent`` at ``steps_shown``; middle row: the final
        marginals of ``final_agents``. Dashed vertical lines: the true values.
    sd_floor : {param: the identifiability floor of its posterior sd}; with it, a bottom-row
        panel shows the sd of each parameter over t against its floor (dotted).
    identified : rows (agent, t, quantity, mean, sd, truth) of the identified quantities (the
        logit differences and psi of the site); with it, bottom-row panels show them
        converging (mean ± 1 sd of the posterior) to their true values (dashed).
    """
    params = sorted(truth)
    colors = ["tab:blue", "tab:orange", "tab:green", "tab:red"]
    ncols = max(len(steps_shown), len(final_agents), 3)
    extra = sd_floor is not None or identified is not None
    nrows = 3 if extra else 2
    fig, axes = _figure(nrows, ncols, (1.9 * ncols, 1.85 * nrows))
    t_final = int(marginals.t.max())
    shown = marginals[marginals.t.isin([*steps_shown, t_final])]
    lo = min(min(truth.values()) - 2.0, float((shown["mean"] - 3 * np.sqrt(shown["var"])).min()))
    hi = max(max(truth.values()) + 2.0, float((shown["mean"] + 3 * np.sqrt(shown["var"])).max()))
    grid = np.linspace(max(lo, -8), min(hi, 9), 400)

    def draw(ax: Axes, sub: pd.DataFrame, title: str) -> None:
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
    axes[0, 0].legend(loc="upper left", title="1-based, as the paper")
    if extra:
        used = 0
        track = marginals[marginals.agent == track_agent]
        if sd_floor:
            ax = axes[2, used]
            for c, p in zip(colors, params, strict=False):
                sd = track[track.param == p].groupby("t").apply(_mixture_sd, include_groups=False)
                ax.plot(sd.index, sd.to_numpy(), color=c, lw=1.1, label=rf"$\theta_{{{p + 1}}}$")
                if p in sd_floor:
                    ax.axhline(sd_floor[p], color=c, ls=":", lw=1.0)
            ax.set_title("posterior sd\n(dotted: identifiability floor)")
            ax.set_xlabel("iteration $t$")
            ax.set_ylabel("sd")
            ax.legend(loc="upper right")
            used += 1
        if identified is not None and not identified.empty:
            sub = identified[identified.agent == track_agent]
            diffs = [q for q in dict.fromkeys(sub.quantity) if q != "psi"]
            ax = axes[2, used]
            for c, q in zip(colors, diffs, strict=False):
                cur = sub[sub.quantity == q].sort_values("t")
                ax.plot(cur.t, cur["mean"], color=c, lw=1.1, label=f"${q}$")
                ax.fill_between(
                    cur.t, cur["mean"] - cur.sd, cur["mean"] + cur.sd, color=c, alpha=0.15, lw=0
                )
                ax.axhline(float(cur.truth.iloc[0]), color=c, ls="--", lw=0.8)
            ax.set_title("logit differences (identified)\nmean ± 1 posterior sd")
            ax.set_xlabel("iteration $t$")
            ax.legend(loc="upper right", fontsize=5.5)
            used += 1
            cur = sub[sub.quantity == "psi"].sort_values("t")
            if not cur.empty and used < ncols:
                ax = axes[2, used]
                ax.plot(cur.t, cur["mean"], color="tab:purple", lw=1.1, label=r"$\psi$ of the site")
                ax.fill_between(
                    cur.t,
                    cur["mean"] - cur.sd,
                    cur["mean"] + cur.sd,
                    color="tab:purple",
                    alpha=0.15,
                    lw=0,
                )
                ax.axhline(float(cur.truth.iloc[0]), color="tab:purple", ls="--", lw=0.8)
                ax.set_ylim(0, 1)
                ax.set_title(r"$\psi$ (identified)" + "\nmean ± 1 posterior sd")
                ax.set_xlabel("iteration $t$")
                used += 1
        for ax in axes[2, used:]:
            ax.set_visible(False)
    fig.tight_layout()
    return fig


@styled
def plot_asymptotic(steps: pd.DataFrame, aif: str, ts: str) -> Figure:
    """Fig. asymptotic: mean regret of AIF (orange) and TS (blue) over a long horizon, and the
    means of AIF's two clusters of runs (magenta: low final regret, green: high)."""
    curves = regret_curves(steps)
    labels = _fusion_labels(steps)
    fig, axes = _figure(1, 1, (3.4, 2.5))
    ax = axes[0, 0]
    _band(
        ax, curves[curves.agent == ts], color=COLORS["ts"], lw=1.3, label=_agent_label(ts, labels)
    )
    _band(
        ax,
        curves[curves.agent == aif],
        color=COLORS["aif"],
        lw=1.3,
        label=_agent_label(aif, labels),
    )
    a = steps[steps.agent == aif]
    final = final_regret(a).set_index("run").regret
    _, high = two_means_split(final.to_numpy())
    for mask, color, name in (
        (~high, "magenta", "AIF, low cluster"),
        (high, "green", "AIF, high cluster"),
    ):
        runs = final.index[mask]
        if len(runs) == 0:
            continue
        sub = a[a.run.isin(runs)]
        cur = sub.groupby("t").regret.agg(["mean", "sem"]).reset_index()
        cur = cur.rename(columns={"sem": "se"})
        _band(ax, cur, color=color, lw=0.9, ls="-", label=f"{name} (n={len(runs)})")
    ax.set_xlabel("iteration $t$")
    ax.set_ylabel("cumulative regret")
    ax.legend(loc="upper left", title=f"{BAND_NOTE} over {_n_runs(steps)} runs")
    fig.tight_layout()
    return fig


@styled
def plot_final_histogram(finals: pd.DataFrame, agents: Sequence[str], bins: int = 40) -> Figure:
    """Fig. hist: histogram of the final cumulative regrets of each agent.

    ``finals``: the rows of ``final_regrets.parquet`` of one experiment (columns agent,
    final_regret, horizon, fp_rate), one per run and agent.
    """
    fig, axes = _figure(1, 1, (3.4, 2.4))
    ax = axes[0, 0]
    edges = np.histogram_bin_edges(finals.final_regret, bins=bins)
    at_fp0 = "fp_rate" in finals.columns and bool((finals.fp_rate == 0).all())
    labels = FUSION_LABELS_FP0 if at_fp0 else None
    for agent in agents:
        policy = agent.partition("/")[0]
        vals = finals[finals.agent == agent].final_regret
        ax.hist(
            vals,
            bins=list(edges),
            alpha=0.55,
            color=COLORS.get(policy),
            label=f"{_agent_label(agent, labels)}, n={len(vals)}",
        )
    ax.set_xlabel(f"cumulative regret at $T$ = {int(finals.horizon.max())}")
    ax.set_ylabel("number of runs")
    ax.legend()
    fig.tight_layout()
    return fig
