"""The statistics helpers of oacmab.analysis against scipy and hand computations."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from oacmab.analysis import (
    HELD_SIGN,
    HELD_SIGNIFICANT,
    NOT_HELD,
    best_site_fraction,
    bimodality_coefficient,
    claim_verdict,
    dip_test,
    directional_test,
    gaussian_mixture_bic,
    holm,
    holm_family,
)

# hand-made paired data: a is lower than b in 9 of 10 pairs
A = np.array([3.0, 4.5, 2.0, 6.0, 5.5, 1.0, 7.0, 3.5, 4.0, 2.5])
B = np.array([4.0, 6.0, 2.5, 8.0, 5.0, 3.0, 9.5, 4.0, 6.5, 3.0])


def test_paired_one_sided_matches_scipy_and_direction() -> None:
    t = directional_test(A, B, "less")
    assert t.paired and t.n == 10
    assert t.p_t == pytest.approx(stats.ttest_rel(A, B, alternative="less").pvalue, rel=1e-12)
    assert t.p_rank == pytest.approx(stats.wilcoxon(A, B, alternative="less").pvalue, rel=1e-12)
    assert t.diff_mean == pytest.approx(np.mean(A - B))
    assert t.diff_se == pytest.approx(np.std(A - B, ddof=1) / np.sqrt(10))
    assert t.mean_a == pytest.approx(A.mean()) and t.se_a == pytest.approx(stats.sem(A))
    # the claimed direction is true: small p; the reverse claim on the same data: large p
    assert t.p_t < 0.01 and t.p_rank < 0.01 and t.right_sign
    rev = directional_test(A, B, "greater")
    assert rev.p_t > 0.99 and rev.p_rank > 0.99 and not rev.right_sign
    assert rev.p_t == pytest.approx(1 - t.p_t, abs=1e-12)
    # swapping the samples and the direction is the same test
    sw = directional_test(B, A, "greater")
    assert sw.p_t == pytest.approx(t.p_t) and sw.p_rank == pytest.approx(t.p_rank)


def test_unpaired_one_sided_matches_scipy() -> None:
    t = directional_test(A, B + 1.0, "less", paired=False)
    assert not t.paired
    welch = stats.ttest_ind(A, B + 1.0, equal_var=False, alternative="less").pvalue
    assert t.p_t == pytest.approx(welch, rel=1e-12)
    mw = stats.mannwhitneyu(A, B + 1.0, alternative="less").pvalue
    assert t.p_rank == pytest.approx(mw, rel=1e-12)
    assert t.p_t < 0.05
    assert directional_test(A, B + 1.0, "greater", paired=False).p_t > 0.95


def test_undefined_tests_are_nan() -> None:
    t = directional_test([1.0, 2.0], [1.0, 2.0], "less")
    assert np.isnan(t.p_t) and np.isnan(t.p_rank) and t.verdict() == NOT_HELD
    with pytest.raises(ValueError, match="direction"):
        directional_test(A, B, "lower")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="same 1-D shape"):
        directional_test(A, B[:5])


def test_holm_against_hand_computation() -> None:
    p = [0.01, 0.04, 0.03, 0.005]
    # sorted: 0.005*4 = 0.02, 0.01*3 = 0.03, 0.03*2 = 0.06, 0.04*1 = 0.04 -> max-accumulated 0.06
    np.testing.assert_allclose(holm(p), [0.03, 0.06, 0.06, 0.02])
    np.testing.assert_allclose(holm([0.5, 0.6]), [1.0, 1.0])  # capped at 1
    out = holm([0.01, np.nan, 0.02])  # NaN counts as 1 (3 tests) and stays NaN
    np.testing.assert_allclose(out[[0, 2]], [0.03, 0.04])
    assert np.isnan(out[1])
    assert holm([]).size == 0


def test_verdicts_three_levels() -> None:
    rng = np.random.default_rng(3)
    n = 60
    base = rng.normal(10, 2, n)
    strong = directional_test(base - 2 + rng.normal(0, 0.5, n), base, "less", label="strong")
    noise = rng.normal(0, 2, n)
    weak_d = noise - noise.mean() - 0.05  # mean difference exactly -0.05, sd about 2
    weak = directional_test(base + weak_d, base, "less", label="weak")
    wrong = directional_test(base + 0.5 + rng.normal(0, 0.5, n), base, "less", label="wrong")
    fam = holm_family([strong])
    assert fam[0].verdict() == HELD_SIGNIFICANT and claim_verdict(fam) == HELD_SIGNIFICANT
    fam = holm_family([strong, weak])
    assert weak.right_sign and weak.p_t > 0.3
    assert fam[1].verdict() == HELD_SIGN
    assert claim_verdict(fam) == HELD_SIGN
    fam = holm_family([strong, wrong])
    assert fam[1].verdict() == NOT_HELD and claim_verdict(fam) == NOT_HELD
    # the Holm-adjusted p of a family is never below the raw p
    fam = holm_family([strong, weak, wrong])
    for t in fam:
        assert t.p_t_holm >= t.p_t - 1e-15 and t.p_rank_holm >= t.p_rank - 1e-15
    assert claim_verdict([]) == NOT_HELD


def test_bimodality_dip_and_bic_separate_skewed_from_bimodal() -> None:
    rng = np.random.default_rng(11)
    bimodal = np.concatenate([rng.normal(10, 3, 700), rng.normal(150, 20, 300)])
    skewed = rng.lognormal(2.5, 0.9, 1000)  # unimodal, strongly skewed
    normal = rng.normal(0, 1, 1000)
    # Sarle's coefficient is high for both the bimodal and the skewed sample ...
    assert bimodality_coefficient(bimodal) > 5 / 9
    assert bimodality_coefficient(skewed) > 5 / 9
    # ... the dip test is not: it rejects unimodality only for the bimodal one
    assert dip_test(bimodal)[1] < 0.01
    assert dip_test(skewed)[1] > 0.05
    assert dip_test(normal)[1] > 0.05
    fit = gaussian_mixture_bic(bimodal)
    assert fit.delta > 10
    assert fit.means[0] == pytest.approx(10, abs=1.0) and fit.means[1] == pytest.approx(150, abs=5)
    assert fit.weights[0] == pytest.approx(0.7, abs=0.05)
    assert gaussian_mixture_bic(normal).delta < 0
    # a 2-component Gaussian mixture also fits a skewed unimodal sample better: the BIC alone
    # does not show two modes (the report's verdict needs the dip test for "significant")
    assert gaussian_mixture_bic(skewed).delta > 10
    assert np.isnan(gaussian_mixture_bic([1.0, 1.0, 1.0, 1.0, 1.0]).bic1)
    # one outlier cannot make a component of its own (an unbounded likelihood)
    outlier = np.append(rng.normal(0, 1, 50), 30.0)
    assert not gaussian_mixture_bic(outlier).delta > 10


def test_bic_matches_single_gaussian_likelihood() -> None:
    x = np.random.default_rng(5).normal(3, 2, 200)
    fit = gaussian_mixture_bic(x)
    ll1 = stats.norm.logpdf(x, x.mean(), x.std()).sum()
    assert fit.bic1 == pytest.approx(-2 * ll1 + 2 * np.log(200))


def test_best_site_fraction_from_regret_increments() -> None:
    steps = pd.DataFrame(
        {
            "scenario": "s",
            "agent": ["a"] * 4 + ["b"] * 4,
            "run": 0,
            "t": [1, 2, 3, 4] * 2,
            "regret": [0.0, 0.3, 0.3, 0.3, 0.2, 0.2, 0.4, 0.4],
        }
    )
    out = best_site_fraction(steps).set_index("agent").fraction
    assert out["a"] == pytest.approx(0.75) and out["b"] == pytest.approx(0.5)


def test_regret_curves_mean_and_standard_error_per_step_equal_a_direct_computation() -> None:
    from scipy import stats as sps

    from oacmab.analysis import regret_curves

    rng = np.random.default_rng(4)
    rows = []
    for scenario in ("b", "a"):
        for agent, runs in (("ts/none", 5), ("aif/psda", 1)):  # one run: no standard error
            for run in range(runs):
                for t in range(1, 4):
                    rows.append((scenario, agent, run, t, float(rng.gamma(2.0, 3.0))))
    steps = pd.DataFrame(rows, columns=["scenario", "agent", "run", "t", "regret"])
    curves = regret_curves(steps)
    assert list(curves.columns) == ["scenario", "agent", "t", "mean", "se", "n"]
    for row in curves.itertuples():
        values = steps[
            (steps.scenario == row.scenario) & (steps.agent == row.agent) & (steps.t == row.t)
        ].regret.to_numpy()
        assert row.n == values.size
        assert row.mean == pytest.approx(values.mean(), rel=1e-13)
        if values.size > 1:
            assert row.se == pytest.approx(float(sps.sem(values)), rel=1e-12)
        else:
            assert np.isnan(row.se)
