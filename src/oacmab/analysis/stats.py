"""Statistics of Monte Carlo results in the tidy schema of :func:`oacmab.load_results`.

Every run of a scenario pits all agents against the same sites and outcome stream (common
random numbers), so agents are compared by *paired* differences of final regret, run by run.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike
from scipy import stats

_RUN = ["scenario", "agent", "run"]


def final_regret(steps: pd.DataFrame, t: int | None = None) -> pd.DataFrame:
    """One row per (scenario, agent, run) of a steps table: columns scenario, agent, run, t,
    regret, the cumulative regret at the run's last step (its final regret), or at step ``t``.
    The one extractor of final regrets from loaded tables
    (:func:`oacmab.storage.load_final_regret` reads the same rows from disk)."""
    if t is not None:
        at = steps[steps.t == t]
    else:
        at = steps.sort_values("t").groupby(_RUN, sort=True).tail(1)
    return at[[*_RUN, "t", "regret"]].sort_values(_RUN).reset_index(drop=True)


def paired_runs(
    rows: pd.DataFrame, a: str | tuple[str, str], b: str | tuple[str, str], value: str = "regret"
) -> tuple[np.ndarray, np.ndarray]:
    """The ``value`` of samples ``a`` and ``b`` over the runs both have, in run order: two
    (n,) arrays for :func:`~oacmab.analysis.paired_comparison`.

    ``rows`` has one row per (agent, run), or per (scenario, agent, run); a sample is an agent
    name or a ``(scenario, agent)`` pair. A ``KeyError`` names a sample without rows.
    """

    def sample(key: str | tuple[str, str]) -> pd.Series:
        if isinstance(key, tuple):
            sel = rows[(rows.scenario == key[0]) & (rows.agent == key[1])]
        else:
            sel = rows[rows.agent == key]
        if sel.empty:
            raise KeyError(f"no results for {key!r}")
        return sel.set_index("run")[value]

    both = pd.concat([sample(a), sample(b)], axis=1, join="inner").dropna().sort_index()
    return both.iloc[:, 0].to_numpy(dtype=float), both.iloc[:, 1].to_numpy(dtype=float)


def standard_error(x: ArrayLike) -> float:
    """The standard error of the mean, sample s.d. / sqrt(n) (``scipy.stats.sem``); NaN for
    fewer than two values. The one implementation every table and figure uses."""
    values = np.asarray(x, dtype=float)
    return float(stats.sem(values)) if values.size > 1 else float("nan")


def final_regret_table(steps: pd.DataFrame) -> pd.DataFrame:
    """Final regret mean, standard error and n per (scenario, agent)."""
    fin = final_regret(steps)
    out = fin.groupby(["scenario", "agent"], sort=True).regret.agg(
        mean="mean", se=standard_error, n="size"
    )
    return out.reset_index()


def regret_curves(steps: pd.DataFrame) -> pd.DataFrame:
    """Mean cumulative regret and its standard error per (scenario, agent, t).

    The standard error is the sample s.d. over sqrt(n) as :func:`standard_error`, computed by
    pandas for all groups at once (the curves have one group per step: a per-group Python
    call took seconds); it agrees with ``scipy.stats.sem`` to rounding (tested)."""
    out = steps.groupby(["scenario", "agent", "t"], sort=True).regret.agg(
        mean="mean", sd="std", n="size"
    )
    out["se"] = out.pop("sd") / np.sqrt(out["n"])
    return out[["mean", "se", "n"]].reset_index()


def bimodality_coefficient(values: np.ndarray) -> float:
    """Sarle's bimodality coefficient (sample-size corrected); > 5/9 suggests bimodality.

    ``b = (g^2 + 1) / (k + 3 (n-1)^2 / ((n-2)(n-3)))`` with g the sample skewness and k the
    sample excess kurtosis (both bias-corrected). A uniform distribution gives 5/9.
    """
    x = np.asarray(values, dtype=float)
    n = x.size
    if n < 4 or np.ptp(x) == 0:
        return float("nan")
    g = stats.skew(x, bias=False)
    k = stats.kurtosis(x, bias=False)
    return float((g**2 + 1) / (k + 3 * (n - 1) ** 2 / ((n - 2) * (n - 3))))


def two_means_split(values: np.ndarray) -> tuple[float, np.ndarray]:
    """The threshold of the best 1-D two-cluster split (least within-cluster sum of squares,
    exact over all cut points) and the boolean mask of the upper cluster."""
    x = np.asarray(values, dtype=float)
    order = np.sort(x)
    n = order.size
    if n < 2 or order[0] == order[-1]:
        return float(order[-1]) if n else float("nan"), np.zeros(n, dtype=bool)
    csum = np.cumsum(order)
    csq = np.cumsum(order**2)
    best, cut = np.inf, 1
    for i in range(1, n):
        left = csq[i - 1] - csum[i - 1] ** 2 / i
        rs, rq = csum[-1] - csum[i - 1], csq[-1] - csq[i - 1]
        right = rq - rs**2 / (n - i)
        if left + right < best:
            best, cut = left + right, i
    threshold = 0.5 * (order[cut - 1] + order[cut])
    return float(threshold), x > threshold


def best_site_fraction(steps: pd.DataFrame, atol: float = 1e-12) -> pd.DataFrame:
    """One row per (scenario, agent, run): the fraction of steps spent on the best site.

    A step is on the best site when its regret increment is 0 (``psi* - psi_k``; a tie of two
    sites' psi has probability 0 under the paper's generators).
    """
    s = steps.sort_values(["scenario", "agent", "run", "t"])
    inc = s.groupby(["scenario", "agent", "run"], sort=False).regret.diff()
    inc = inc.fillna(s.regret)
    on_best = (inc.abs() <= atol).astype(float)
    out = on_best.groupby([s.scenario, s.agent, s.run], sort=True).mean()
    return out.rename("fraction").reset_index()


def representative_run(steps: pd.DataFrame, with_reports: str, without: str) -> tuple[int, float]:
    """The run of median gain (fraction of steps on the best site with ``with_reports`` minus
    without): runs sorted by (gain, run), the lower median taken. Returns (run, gain)."""
    frac = best_site_fraction(steps)
    wide = frac.pivot_table(index="run", columns="agent", values="fraction")
    gain = (wide[with_reports] - wide[without]).dropna()
    order = sorted(zip(gain.to_numpy(), gain.index.to_numpy(), strict=True))
    value, run = order[(len(order) - 1) // 2]
    return int(run), float(value)
