"""How the reports write numbers: the one set of formatting helpers of report.md's sections."""

from __future__ import annotations

import math

import numpy as np

#: p-values below this are written ``< 1e-4`` where a table asks for a floor.
P_FLOOR = 1e-4


def mean_se(mean: float, se: float) -> str:
    """``"12.34 ± 0.56"``; the mean alone where the standard error is undefined (one run)."""
    return f"{mean:.2f} ± {se:.2f}" if math.isfinite(se) else f"{mean:.2f}"


def p_value(p: float, floor: bool = False) -> str:
    """Two significant digits (``"0.012"``, ``"3.4e-05"``); ``"n/a"`` for an undefined test;
    with ``floor``, ``"< 1e-4"`` below :data:`P_FLOOR`."""
    if not math.isfinite(p):
        return "n/a"
    if floor and p < P_FLOOR:
        return f"< 1e{round(math.log10(P_FLOOR))}"
    return f"{p:.2g}"


def mean_ci(x: np.ndarray) -> str:
    """``"12.34 [11.02, 13.66]"``: the mean of the sample ``x`` (n,) with its 95 % t interval;
    the mean alone where the interval is undefined (fewer than 2 values, or no spread)."""
    from scipy import stats

    from ..analysis import standard_error

    se = standard_error(x)
    if x.size < 2 or not np.isfinite(se):
        return f"{x.mean():.2f}"
    half = float(stats.t.ppf(0.975, x.size - 1)) * se
    return f"{x.mean():.2f} [{x.mean() - half:.2f}, {x.mean() + half:.2f}]"
