"""Comparisons that fit directional claims, multiple-comparison correction, bimodality checks.

A claim of the paper says one thing is *lower* (or higher) than another, so every comparison
is a one-sided test in the claimed direction, and every report states it as one
:class:`Comparison`: :func:`paired_comparison` (the same runs: the paired t test and the
Wilcoxon signed-rank test) or :func:`two_sample_comparison` (independent runs: Welch's t test
and the Mann-Whitney U test), both by scipy; Holm's step-down correction within the
comparisons of one claim (:func:`holm_family`); and a verdict with three levels
(:meth:`Comparison.verdict`, :func:`claim_verdict`):

- ``"held (significant)"``: the mean goes the claimed way and the deciding one-sided tests
  reject the null at the family-wise level alpha (Holm-adjusted p < alpha);
- ``"held in sign only"``: the mean goes the claimed way, but not significantly;
- ``"did not hold"``: the mean does not go the claimed way (or is exactly 0).

Bimodality: Hartigan's dip test (the ``diptest`` package) and the BIC of a 1- against a
2-component Gaussian mixture (EM in numpy), to report beside Sarle's coefficient, which is
also high for skewed unimodal samples.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from math import inf
from typing import Literal

import numpy as np
from scipy import stats

from .stats import standard_error

Direction = Literal["less", "greater"]
#: How the two samples are related: "paired" (the same runs: run-wise differences) or
#: "two-sample" (independent runs).
TestKind = Literal["paired", "two-sample"]
#: Which Holm-adjusted one-sided p-values must be below alpha for a significant verdict: both
#: the t test's and the rank test's, or the t test's alone.
DecidedBy = Literal["t and rank", "t"]

HELD_SIGNIFICANT = "held (significant)"
HELD_SIGN = "held in sign only"
NOT_HELD = "did not hold"
ALPHA = 0.05
#: The level of :attr:`Comparison.ci_low` .. :attr:`Comparison.ci_high`.
CONFIDENCE = 0.95


@dataclass(frozen=True)
class Comparison:
    """Sample ``a`` against sample ``b`` in the claimed ``direction`` ("less": a < b): the one
    type every report's comparisons are.

    ``label`` names the case, ``a`` and ``b`` the samples. ``kind`` is the test used:
    "paired" (the same runs, in the same order: ``diff_mean``/``diff_se`` are of the run-wise
    differences a - b, ``p_t`` the one-sided paired t test, ``p_rank`` the one-sided Wilcoxon
    signed-rank test) or "two-sample" (independent runs: ``diff_mean`` = mean(a) - mean(b),
    ``diff_se`` its Welch standard error, Welch's t test and the Mann-Whitney U test).
    ``ci_low``..``ci_high`` is the two-sided :data:`CONFIDENCE` t interval of ``diff_mean``
    (n - 1 degrees of freedom paired, Welch-Satterthwaite's two-sample). NaN p-values or
    interval where a test is undefined (fewer than 2 runs, or every paired difference 0).
    ``p_t_holm`` and ``p_rank_holm`` are Holm-adjusted within the claim (:func:`holm_family`;
    NaN until then). ``decided_by`` says which adjusted p-values decide :meth:`verdict`.
    """

    label: str
    a: str
    b: str
    direction: Direction
    kind: TestKind
    n_a: int
    n_b: int
    mean_a: float
    se_a: float
    mean_b: float
    se_b: float
    diff_mean: float
    diff_se: float
    ci_low: float
    ci_high: float
    p_t: float
    p_rank: float
    p_t_holm: float = float("nan")
    p_rank_holm: float = float("nan")
    decided_by: DecidedBy = "t and rank"

    @property
    def paired(self) -> bool:
        return self.kind == "paired"

    @property
    def n(self) -> int:
        return self.n_a

    @property
    def right_sign(self) -> bool:
        """The mean difference goes the claimed way."""
        return bool(self.diff_mean < 0) if self.direction == "less" else bool(self.diff_mean > 0)

    def verdict(self, alpha: float = ALPHA) -> str:
        """:data:`NOT_HELD` unless the mean goes the claimed way; then
        :data:`HELD_SIGNIFICANT` when every deciding Holm-adjusted p is below ``alpha``, else
        :data:`HELD_SIGN`. The one place a comparison's verdict is made."""
        if not self.right_sign:
            return NOT_HELD
        adjusted = (self.p_t_holm,) if self.decided_by == "t" else (self.p_t_holm, self.p_rank_holm)
        if all(np.isfinite(p) and p < alpha for p in adjusted):
            return HELD_SIGNIFICANT
        return HELD_SIGN


def _check_direction(direction: str) -> None:
    if direction not in ("less", "greater"):
        raise ValueError(f"direction must be 'less' or 'greater', got {direction!r}")


def _t_interval(estimate: float, se: float, df: float) -> tuple[float, float]:
    """``estimate`` ± the two-sided :data:`CONFIDENCE` t quantile with ``df`` degrees of
    freedom times ``se``; NaN where ``se`` or ``df`` is undefined."""
    if not (np.isfinite(se) and df > 0):  # NaN df (undefined) fails df > 0
        return float("nan"), float("nan")
    half = float(stats.t.ppf(0.5 + CONFIDENCE / 2, df)) * se
    return estimate - half, estimate + half


def _mean(x: np.ndarray) -> float:
    return float(x.mean()) if x.size else float("nan")


def _comparison(
    kind: TestKind,
    xa: np.ndarray,
    xb: np.ndarray,
    estimate: tuple[float, float, float],
    p_t: float,
    p_rank: float,
    direction: Direction,
    label: str,
    names: tuple[str, str],
    decided_by: DecidedBy,
) -> Comparison:
    """The :class:`Comparison` of samples ``xa``, ``xb`` whose test found ``estimate`` =
    (mean difference, its standard error, degrees of freedom) and the p-values."""
    diff_mean, diff_se, df = estimate
    ci_low, ci_high = _t_interval(diff_mean, diff_se, df)
    return Comparison(
        label=label,
        a=names[0],
        b=names[1],
        direction=direction,
        kind=kind,
        n_a=int(xa.size),
        n_b=int(xb.size),
        mean_a=_mean(xa),
        se_a=standard_error(xa),
        mean_b=_mean(xb),
        se_b=standard_error(xb),
        diff_mean=diff_mean,
        diff_se=diff_se,
        ci_low=ci_low,
        ci_high=ci_high,
        p_t=p_t,
        p_rank=p_rank,
        decided_by=decided_by,
    )


def paired_comparison(
    a: Sequence[float] | np.ndarray,
    b: Sequence[float] | np.ndarray,
    direction: Direction = "less",
    *,
    label: str = "",
    names: tuple[str, str] = ("a", "b"),
    decided_by: DecidedBy = "t and rank",
) -> Comparison:
    """One-sided paired comparison that ``a`` is ``direction`` than ``b``: ``a`` and ``b``
    (n,) are the two samples of the same n runs, in the same order. Paired t test and
    Wilcoxon signed-rank test of the differences a - b (scipy); when every difference is the
    same nonzero value the t test is degenerate and its p is 0 (the claimed sign) or 1."""
    _check_direction(direction)
    xa = np.asarray(a, dtype=float)
    xb = np.asarray(b, dtype=float)
    if xa.shape != xb.shape or xa.ndim != 1:
        raise ValueError(f"paired samples need the same 1-D shape, got {xa.shape}, {xb.shape}")
    d = xa - xb
    diff_mean = _mean(d)
    if d.size > 1 and np.any(d != 0):
        p_rank = float(stats.wilcoxon(xa, xb, alternative=direction).pvalue)
        p_t = (
            float(stats.ttest_rel(xa, xb, alternative=direction).pvalue)
            if np.ptp(d) > 0
            else (0.0 if (diff_mean < 0) == (direction == "less") else 1.0)
        )
    else:
        p_t = p_rank = float("nan")
    estimate = (diff_mean, standard_error(d), float(d.size - 1))
    return _comparison("paired", xa, xb, estimate, p_t, p_rank, direction, label, names, decided_by)


def two_sample_comparison(
    a: Sequence[float] | np.ndarray,
    b: Sequence[float] | np.ndarray,
    direction: Direction = "less",
    *,
    label: str = "",
    names: tuple[str, str] = ("a", "b"),
    decided_by: DecidedBy = "t and rank",
) -> Comparison:
    """One-sided comparison of independent samples ``a`` (n_a,) and ``b`` (n_b,): that a's
    mean is ``direction`` than b's. Welch's t test and the Mann-Whitney U test (scipy)."""
    _check_direction(direction)
    xa = np.asarray(a, dtype=float).ravel()
    xb = np.asarray(b, dtype=float).ravel()
    va, vb = standard_error(xa) ** 2, standard_error(xb) ** 2
    if xa.size > 1 and xb.size > 1:
        p_t = float(stats.ttest_ind(xa, xb, equal_var=False, alternative=direction).pvalue)
        p_rank = float(stats.mannwhitneyu(xa, xb, alternative=direction).pvalue)
        # Welch-Satterthwaite degrees of freedom (any, for two constant samples: se 0)
        df = (va + vb) ** 2 / (va**2 / (xa.size - 1) + vb**2 / (xb.size - 1)) if va + vb else inf
    else:
        p_t = p_rank = df = float("nan")
    estimate = (_mean(xa) - _mean(xb), float(np.hypot(standard_error(xa), standard_error(xb))), df)
    return _comparison(
        "two-sample", xa, xb, estimate, p_t, p_rank, direction, label, names, decided_by
    )


def holm(p_values: Sequence[float] | np.ndarray) -> np.ndarray:
    """Holm's step-down adjusted p-values (family-wise error), in the input order.

    With the m p-values sorted ascending, ``p_(i) * (m - i + 1)`` made non-decreasing and capped
    at 1. A NaN p-value (a test that could not be made) counts as 1 and stays NaN.
    """
    p = np.asarray(p_values, dtype=float)
    m = p.size
    filled = np.where(np.isfinite(p), p, 1.0)
    order = np.argsort(filled, kind="stable")
    scaled = filled[order] * (m - np.arange(m))
    adjusted_sorted = np.minimum(np.maximum.accumulate(scaled), 1.0)
    out = np.empty(m)
    out[order] = adjusted_sorted
    return np.where(np.isfinite(p), out, np.nan)


def holm_family(tests: Sequence[Comparison]) -> list[Comparison]:
    """The tests of one claim with their Holm-adjusted p-values (t and rank tests separately)."""
    pt = holm([t.p_t for t in tests])
    pr = holm([t.p_rank for t in tests])
    return [
        replace(t, p_t_holm=float(a), p_rank_holm=float(b))
        for t, a, b in zip(tests, pt, pr, strict=True)
    ]


def claim_verdict(tests: Sequence[Comparison], alpha: float = ALPHA) -> str:
    """``"held (significant)"`` when every comparison is, ``"held in sign only"`` when every
    one goes the claimed way, else ``"did not hold"`` (tests must be Holm-adjusted)."""
    if not tests:
        return NOT_HELD
    verdicts = [t.verdict(alpha) for t in tests]
    if all(v == HELD_SIGNIFICANT for v in verdicts):
        return HELD_SIGNIFICANT
    if all(v != NOT_HELD for v in verdicts):
        return HELD_SIGN
    return NOT_HELD


# ----------------------------------------------------------------------------- bimodality
def dip_test(values: Sequence[float] | np.ndarray) -> tuple[float, float]:
    """Hartigan's dip statistic and its p-value (null: unimodal), by the ``diptest`` package."""
    import diptest

    x = np.asarray(values, dtype=float)
    if x.size < 4 or np.ptp(x) == 0:
        return float("nan"), float("nan")
    dip, p = diptest.diptest(x)
    return float(dip), float(p)


@dataclass(frozen=True)
class MixtureBIC:
    """BIC of a 1- and a 2-component Gaussian mixture fitted by maximum likelihood.

    ``delta = bic1 - bic2`` > 0 favours two components (> 10: very strong evidence, Kass &
    Raftery). ``weights``, ``means``, ``sds`` are the 2-component fit (ascending means).
    """

    bic1: float
    bic2: float
    weights: tuple[float, float]
    means: tuple[float, float]
    sds: tuple[float, float]

    @property
    def delta(self) -> float:
        return self.bic1 - self.bic2


def _normal_logpdf(x: np.ndarray, mu: np.ndarray, sd: np.ndarray) -> np.ndarray:
    z = (x[:, None] - mu[None, :]) / sd[None, :]
    return np.asarray(-0.5 * z**2 - np.log(sd)[None, :] - 0.5 * np.log(2 * np.pi))


def gaussian_mixture_bic(
    values: Sequence[float] | np.ndarray, *, n_iter: int = 500, tol: float = 1e-10
) -> MixtureBIC:
    """Fit 1 and 2 univariate Gaussian components by EM (deterministic starts at several
    quantile splits, the best likelihood kept); BIC = -2 log L + p log n with p = 2 and 5.

    A component cannot collapse onto a point (an unbounded likelihood): the component
    variances are floored at 1e-2 of the sample variance, and a fit in which a component
    holds fewer than 2 effective points is discarded (if every start ends so, ``bic2`` is NaN).
    """
    x = np.asarray(values, dtype=float)
    n = x.size
    if n < 5 or np.ptp(x) == 0:
        nan = float("nan")
        return MixtureBIC(nan, nan, (nan, nan), (nan, nan), (nan, nan))
    var_floor = 1e-2 * float(x.var())
    sd1 = float(x.std())
    ll1 = float(_normal_logpdf(x, np.array([x.mean()]), np.array([sd1])).sum())
    bic1 = -2 * ll1 + 2 * np.log(n)
    best: tuple[float, np.ndarray, np.ndarray, np.ndarray] | None = None
    xs = np.sort(x)
    for q in (0.1, 0.25, 0.5, 0.75, 0.9):
        cut = xs[min(max(int(q * n), 1), n - 1)]
        lo, hi = x[x < cut], x[x >= cut]
        if lo.size == 0 or hi.size == 0:
            continue
        w = np.array([lo.size, hi.size], dtype=float) / n
        mu = np.array([lo.mean(), hi.mean()])
        var = np.maximum(np.array([lo.var(), hi.var()]), var_floor)
        prev = -np.inf
        ll = -np.inf
        for _ in range(n_iter):
            logp = _normal_logpdf(x, mu, np.sqrt(var)) + np.log(w)[None, :]
            mx = logp.max(axis=1, keepdims=True)
            lse = mx[:, 0] + np.log(np.exp(logp - mx).sum(axis=1))
            ll = float(lse.sum())
            r = np.exp(logp - lse[:, None])
            nk = r.sum(axis=0)
            if np.any(nk < 2.0):
                ll = -np.inf
                break
            w = nk / n
            mu = (r * x[:, None]).sum(axis=0) / nk
            var = np.maximum((r * (x[:, None] - mu[None, :]) ** 2).sum(axis=0) / nk, var_floor)
            if ll - prev < tol * max(1.0, abs(ll)):
                break
            prev = ll
        if np.isfinite(ll) and (best is None or ll > best[0]):
            best = (ll, w.copy(), mu.copy(), np.sqrt(var))
    if best is None:
        nan = float("nan")
        return MixtureBIC(bic1, nan, (nan, nan), (nan, nan), (nan, nan))
    ll2, w, mu, sd = best
    order = np.argsort(mu)
    return MixtureBIC(
        bic1=float(bic1),
        bic2=float(-2 * ll2 + 5 * np.log(n)),
        weights=(float(w[order[0]]), float(w[order[1]])),
        means=(float(mu[order[0]]), float(mu[order[1]])),
        sds=(float(sd[order[0]]), float(sd[order[1]])),
    )
