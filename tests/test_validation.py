"""Bad input raises ValueError/TypeError whose message names the offending argument."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import preference, random_mixture, random_spd
from oacmab import (
    GaussianMixture,
    expected_free_energy,
    laplace_update,
    naive_update,
    preference_vector,
    psda_update,
    runnalls_reduce,
    salmond_reduce,
)
from oacmab.reduction import runnalls_cost

RNG = np.random.default_rng(0)
W = np.array([0.3, 0.7])
MEANS = RNG.normal(size=(2, 6))
COVS = np.array([random_spd(RNG, 6), random_spd(RNG, 6)])
MIX = GaussianMixture(W, MEANS, COVS)  # d = 6 = C*F with C = 2, F = 3
X = np.array([1.0, 2.0])
PREF = preference(3)

NOT_SPD = COVS.copy()
NOT_SPD[1] = -NOT_SPD[1]
NOT_SYMMETRIC = COVS.copy()
NOT_SYMMETRIC[0, 0, 1] += 0.5
NAN_MEANS = MEANS.copy()
NAN_MEANS[1, 2] = np.nan
INF_COVS = COVS.copy()
INF_COVS[0, 0, 0] = np.inf


def _bad(**kw):
    return {"weights": W, "means": MEANS, "covs": COVS} | kw


MIXTURE_CASES = [
    (_bad(weights=W[None, :]), ValueError, r"\bweights\b"),  # wrong ndim
    (_bad(weights=np.array([0.2, 0.3, 0.5])), ValueError, r"\bmeans\b|\bweights\b"),
    (_bad(weights=np.array([])), ValueError, r"\bweights\b"),
    (_bad(means=MEANS[:, :5]), ValueError, r"\bcovs\b|\bmeans\b"),
    (_bad(means=MEANS[0]), ValueError, r"\bmeans\b"),
    (_bad(covs=COVS[0]), ValueError, r"\bcovs\b"),
    (_bad(covs=COVS[:, :5, :5]), ValueError, r"\bcovs\b"),
    (_bad(weights=np.array([np.nan, 0.7])), ValueError, r"\bweights\b"),
    (_bad(means=NAN_MEANS), ValueError, r"\bmeans\b"),
    (_bad(covs=INF_COVS), ValueError, r"\bcovs\b"),
    (_bad(weights=np.array([-0.3, 1.3])), ValueError, r"\bweights\b"),
    (_bad(weights=np.array([0.3, 0.6])), ValueError, r"\bweights\b"),  # sums to 0.9
    (_bad(weights=np.array([0.5, 0.6])), ValueError, r"\bweights\b"),  # sums to 1.1
    (_bad(covs=NOT_SPD), ValueError, r"\bcovs\b"),
    (_bad(covs=NOT_SYMMETRIC), ValueError, r"\bcovs\b"),
    (_bad(covs=np.zeros((2, 6, 6))), ValueError, r"\bcovs\b"),  # singular
    (_bad(weights="0.3 0.7"), TypeError, r"\bweights\b"),
    (_bad(means=None), TypeError, r"\bmeans\b"),
    (_bad(covs=COVS.astype(complex)), TypeError, r"\bcovs\b"),
    (_bad(means=[["a"] * 6] * 2), TypeError, r"\bmeans\b"),
]


@pytest.mark.parametrize(("kwargs", "error", "match"), MIXTURE_CASES)
def test_mixture_construction(kwargs, error, match) -> None:
    with pytest.raises(error, match=match):
        GaussianMixture(**kwargs)


def test_mixture_methods() -> None:
    with pytest.raises(ValueError, match=r"\bmean\b"):
        GaussianMixture.from_gaussian(np.zeros((2, 2)), np.eye(2))
    with pytest.raises(ValueError, match=r"\bcov\b"):
        GaussianMixture.from_gaussian(np.zeros(2), np.eye(3))
    with pytest.raises(ValueError, match=r"\bcovs?\b"):
        GaussianMixture.from_gaussian(np.zeros(2), -np.eye(2))
    with pytest.raises(ValueError, match=r"\bpoints\b"):
        MIX.logpdf(np.zeros((3, 5)))
    with pytest.raises(ValueError, match=r"\bpoints\b"):
        MIX.logpdf(np.full(6, np.nan))
    with pytest.raises(ValueError, match=r"\bn\b"):
        MIX.sample(np.random.default_rng(0), -1)
    with pytest.raises(TypeError, match=r"\brng\b"):
        MIX.sample(0, 3)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"\bindices\b"):
        MIX.marginal([6])
    with pytest.raises(ValueError, match=r"\bindices\b"):
        MIX.marginal([])


LAPLACE_CASES = [
    (dict(mean=np.float64(1.0)), ValueError, r"\bmean\b"),
    (dict(mean=MEANS[0, :5]), ValueError, r"\bcov\b|\bmean\b"),
    (dict(cov=COVS[0, :5, :5]), ValueError, r"\bcov\b"),
    (dict(cov=COVS[0, 0]), ValueError, r"\bcov\b"),
    (dict(x=np.ones(4)), ValueError, r"\bx\b"),  # 4 does not divide d = 6
    (dict(x=np.float64(1.0)), ValueError, r"\bx\b"),  # 0-d: no context axis
    # batch shapes (3,) and (2,) do not broadcast
    (dict(x=np.ones((3, 2)), mean=np.ones((2, 6))), ValueError, r"\bx\b|\bmean\b"),
    (dict(label=3), ValueError, r"\blabel\b"),
    (dict(label=-1), ValueError, r"\blabel\b"),
    (dict(label=np.array([0, 5])), ValueError, r"\blabel\b"),
    (dict(label=1.5), (TypeError, ValueError), r"\blabel\b"),
    (dict(label="1"), (TypeError, ValueError), r"\blabel\b"),
    (dict(mean=NAN_MEANS[1]), ValueError, r"\bmean\b"),
    (dict(cov=INF_COVS[0]), ValueError, r"\bcov\b"),
    (dict(x=np.array([1.0, np.nan])), ValueError, r"\bx\b"),
    (dict(cov=NOT_SPD[1]), ValueError, r"\bcov\b"),
    (dict(cov=NOT_SYMMETRIC[0]), ValueError, r"\bcov\b"),
]


@pytest.mark.parametrize(("kwargs", "error", "match"), LAPLACE_CASES)
def test_laplace_update(kwargs, error, match) -> None:
    args = {"mean": MEANS[0], "cov": COVS[0], "x": X, "label": 1} | kwargs
    with pytest.raises(error, match=match):
        laplace_update(**args)


FUSION_CASES = [
    (dict(mixture="not a mixture"), TypeError, r"\bmixture\b"),
    (dict(x=np.ones(4)), ValueError, r"\bx\b"),
    (dict(x=np.ones((1, 2))), ValueError, r"\bx\b"),
    (dict(x=np.array([np.inf, 1.0])), ValueError, r"\bx\b"),
    (dict(label=3), ValueError, r"\blabel\b"),
    (dict(label=-1), ValueError, r"\blabel\b"),
    (dict(label=0.5), (TypeError, ValueError), r"\blabel\b"),
]


@pytest.mark.parametrize(("kwargs", "error", "match"), FUSION_CASES)
def test_naive_and_psda_update(kwargs, error, match) -> None:
    args = {"mixture": MIX, "x": X, "label": 1} | kwargs
    with pytest.raises(error, match=match):
        naive_update(**args)
    with pytest.raises(error, match=match):
        psda_update(**args, fp_rate=0.1)


@pytest.mark.parametrize(
    ("fp_rate", "error"),
    [
        (-0.1, ValueError),
        (1.1, ValueError),
        (np.nan, ValueError),
        (np.inf, ValueError),
        ("0.1", TypeError),
        (None, TypeError),
    ],
)
def test_psda_fp_rate(fp_rate, error) -> None:
    with pytest.raises(error, match=r"\bfp_rate\b"):
        psda_update(MIX, X, 1, fp_rate)


@pytest.mark.parametrize("reduce", [runnalls_reduce, salmond_reduce])
def test_reduction(reduce) -> None:
    for bad in (0, -3):
        with pytest.raises(ValueError, match=r"\bmax_components\b"):
            reduce(MIX, bad)
    with pytest.raises(TypeError, match=r"\bmax_components\b"):
        reduce(MIX, 2.5)
    with pytest.raises(TypeError, match=r"\bmixture\b"):
        reduce((W, MEANS, COVS), 1)
    with pytest.raises(TypeError, match=r"\bmixture\b"):
        runnalls_cost((W, MEANS, COVS))


BAD_PREFERENCES = [
    np.array([-0.1, 0.6, 0.5]),  # negative
    np.array([0.2, 0.2, 0.2]),  # does not sum to 1
    np.array([0.5, 0.5]),  # wrong length (F = 3)
    np.array([0.25, 0.25, 0.25, 0.25]),  # wrong length
    np.array([0.0, 0.5, 0.5]),  # a zero: log p_ev(o) is needed
    np.array([np.nan, 0.5, 0.5]),
    np.array([[0.2, 0.3, 0.5]]),  # wrong ndim
]


@pytest.mark.parametrize("pref", BAD_PREFERENCES)
def test_efe_preference(pref) -> None:
    with pytest.raises(ValueError, match=r"\bpreference\b"):
        expected_free_energy(MIX, X, pref)
    with pytest.raises(ValueError, match=r"\bpreference\b"):
        expected_free_energy([MIX, MIX], np.stack([X, X]), pref)


def test_efe_other_arguments() -> None:
    other = random_mixture(np.random.default_rng(1), 2, 4)
    with pytest.raises(ValueError, match=r"\bxs?\b"):
        expected_free_energy(MIX, np.ones(4), PREF)
    with pytest.raises(ValueError, match=r"\bxs?\b"):
        expected_free_energy(MIX, np.array([1.0, np.nan]), PREF)
    with pytest.raises(ValueError, match=r"\bxs?\b"):
        expected_free_energy([MIX, MIX], np.ones((3, 2)), PREF)  # K = 2 mixtures, 3 contexts
    with pytest.raises(ValueError, match=r"\bxs?\b"):
        expected_free_energy([MIX, MIX], X, PREF)
    with pytest.raises(ValueError, match=r"\bmixtures?\b"):
        expected_free_energy([MIX, other], np.stack([X, X]), PREF)  # different d
    with pytest.raises(ValueError, match=r"\bmixtures?\b"):
        expected_free_energy([], np.ones((0, 2)), PREF)
    with pytest.raises(TypeError, match=r"\bmixtures?\b"):
        expected_free_energy("mixture", X, PREF)
    with pytest.raises(TypeError, match=r"\bmixtures?\b"):
        expected_free_energy([MIX, "mixture"], np.stack([X, X]), PREF)
    with pytest.raises(ValueError, match=r"\bmethod\b"):
        expected_free_energy(MIX, X, PREF, method="exact")  # type: ignore[call-overload]
    with pytest.raises((TypeError, ValueError), match=r"\brng\b"):
        expected_free_energy(MIX, X, PREF, method="monte_carlo")
    with pytest.raises(ValueError, match=r"\bn_samples\b"):
        expected_free_energy(
            MIX, X, PREF, method="monte_carlo", rng=np.random.default_rng(0), n_samples=0
        )


def test_preference_vector_arguments() -> None:
    with pytest.raises(ValueError, match=r"\bpreferred\b"):
        preference_vector(4, 4)
    with pytest.raises(ValueError, match=r"\bpreferred\b"):
        preference_vector(4, -1)
    with pytest.raises(TypeError, match=r"\bpreferred\b"):
        preference_vector(4, 1.0)
    for eps in (0.0, -0.01, 0.25, 0.5, np.nan):  # F = 4: need 0 < epsilon < 1/F
        with pytest.raises(ValueError, match=r"\bepsilon\b"):
            preference_vector(4, 0, epsilon=eps)
    with pytest.raises(ValueError, match=r"\bn_labels\b|\bF\b"):
        preference_vector(1, 0)
