"""The glue around the compiled Laplace solves of one EFE decision.

:func:`oacmab.update.laplace.solve_outcomes` runs the moments, then one compiled
``outcome_table`` (problem list, the kernel's three phases, scatter into (P, F)). It must give
(1) bit for bit the table of the kernel entry ``laplace_logits_kernel`` run on the problem list
built in NumPy, (2) the log evidence and KL of one-problem-at-a-time theta-space Laplace
updates, (3) the errors and the warning of ``solve_logits``, and (4) no state shared between
calls that a caller could alter.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from helpers import random_spd
from oacmab.errors import ConvergenceWarning
from oacmab.update import LaplaceStatus, laplace_update
from oacmab.update import laplace as lap
from oacmab.update._kernel import LANES, laplace_logits_kernel
from oacmab.update._moments import logit_moments_into


def _beliefs(
    rng: np.random.Generator, n_mix: list[int], n_ctx: int, n_labels: int, zero_arms: tuple = ()
) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    d = n_ctx * n_labels
    means = [rng.normal(size=(m, d)) for m in n_mix]
    covs = [np.array([random_spd(rng, d, 0.7) for _ in range(m)]) for m in n_mix]
    xs = rng.normal(size=(len(n_mix), n_ctx))
    xs[list(zero_arms)] = 0.0
    return means, covs, xs


def _numpy_problem_list(
    n_mix: tuple[int, ...], n_labels: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The problems of solve_outcomes built independently in NumPy, ordered (arm, outcome,
    mixand): prior_index, labels, warm (B,) and each problem's flat position in a (P, F) table."""
    counts = np.array(n_mix, dtype=np.int64)
    first = np.repeat(np.cumsum(counts) - counts, counts * n_labels)
    within = np.concatenate([np.tile(np.arange(m, dtype=np.int64), n_labels) for m in n_mix])
    labels = np.concatenate([np.repeat(np.arange(n_labels, dtype=np.int64), m) for m in n_mix])
    prior_index = first + within
    return prior_index, labels, within > 0, prior_index * n_labels + labels


def _logit_priors(means, covs, xs, n_labels):
    n_prior = sum(m.shape[0] for m in means)
    m0 = np.empty((n_prior, n_labels))
    s0 = np.empty((n_prior, n_labels, n_labels))
    degenerate = np.empty(n_prior, dtype=bool)
    start = 0
    for mu, sig, x in zip(means, covs, xs, strict=True):
        degenerate[start : start + mu.shape[0]] = logit_moments_into(mu, sig, x, m0, s0, start)
        start += mu.shape[0]
    return m0, s0, degenerate


CASES = [([3, 3, 3], 2, 4, ()), ([1, 4, 2, 5], 3, 3, (1,)), ([6], 1, 5, ()), ([2, 1], 2, 2, (0, 1))]


@pytest.mark.parametrize(("n_mix", "n_ctx", "n_labels", "zero_arms"), CASES)
def test_outcome_table_is_the_kernel_on_the_numpy_problem_list(
    n_mix: list[int], n_ctx: int, n_labels: int, zero_arms: tuple
) -> None:
    rng = np.random.default_rng(sum(n_mix) * 7 + n_labels)
    means, covs, xs = _beliefs(rng, n_mix, n_ctx, n_labels, zero_arms)
    m0, s0, degenerate = _logit_priors(means, covs, xs, n_labels)
    prior_index, labels, warm, flat = _numpy_problem_list(tuple(n_mix), n_labels)
    ref = laplace_logits_kernel(
        m0, s0, degenerate, prior_index, labels, warm, lap.NEWTON_TOL, lap.NEWTON_MAX_ITER,
        False, LANES,
    )  # fmt: skip
    arm_deg = np.array([not np.any(x) for x in xs])
    log_c, kl, status, worst = lap.outcome_table(
        m0, s0, arm_deg, np.array(n_mix, dtype=np.int64), lap.NEWTON_TOL, lap.NEWTON_MAX_ITER,
        LANES,
    )  # fmt: skip
    np.testing.assert_array_equal(log_c.ravel()[flat], ref[3])
    np.testing.assert_array_equal(kl.ravel()[flat], ref[4])
    np.testing.assert_array_equal(status, ref[6])
    assert worst == int(ref[6].max())
    assert log_c.shape == kl.shape == (sum(n_mix), n_labels)
    got = lap.solve_outcomes(means, covs, xs, n_labels)
    np.testing.assert_array_equal(got[0], log_c)
    np.testing.assert_array_equal(got[1], kl)


def _kl_gauss(m1, s1, m0, s0):
    """KL(N(m1, s1) || N(m0, s0)) in NumPy."""
    n = m0.shape[0]
    p0 = np.linalg.inv(s0)
    diff = m1 - m0
    return 0.5 * (
        np.trace(p0 @ s1)
        + diff @ p0 @ diff
        - n
        + np.linalg.slogdet(s0)[1]
        - np.linalg.slogdet(s1)[1]
    )


def test_solve_outcomes_against_one_theta_space_laplace_update_per_problem() -> None:
    """Each (mixand, outcome) entry is the log evidence of laplace_update and the KL between
    the logit images of its theta-space posterior and prior; x = 0 gives log(1/F) and 0."""
    rng = np.random.default_rng(3)
    n_mix, n_ctx, n_labels = [2, 1, 3], 2, 3
    means, covs, xs = _beliefs(rng, n_mix, n_ctx, n_labels, zero_arms=(1,))
    log_c, kl = lap.solve_outcomes(means, covs, xs, n_labels)
    row = 0
    for mu, sig, x in zip(means, covs, xs, strict=True):
        a_mat = np.kron(x[None, :], np.eye(n_labels))  # z = A theta
        for u in range(mu.shape[0]):
            for o in range(n_labels):
                res = laplace_update(mu[u], sig[u], x, o)
                if not np.any(x):
                    assert log_c[row, o] == -np.log(n_labels) and kl[row, o] == 0.0
                    continue
                np.testing.assert_allclose(log_c[row, o], res.log_evidence, rtol=1e-9)
                post = (a_mat @ res.mean, a_mat @ res.cov @ a_mat.T)
                want = _kl_gauss(*post, a_mat @ mu[u], a_mat @ sig[u] @ a_mat.T)
                np.testing.assert_allclose(kl[row, o], want, rtol=1e-7, atol=1e-10)
            row += 1


def test_no_state_shared_between_calls() -> None:
    """What one call returns can be written to without changing the next call's results."""
    rng = np.random.default_rng(11)
    means, covs, xs = _beliefs(rng, [2, 3], 2, 3)
    first = lap.solve_outcomes(means, covs, xs, 3)
    keep = [a.copy() for a in first]
    for a in first:
        a[...] = np.nan
    again = lap.solve_outcomes(means, covs, xs, 3)
    for a, b in zip(again, keep, strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.shares_memory(first[0], again[0])


def test_non_positive_definite_logit_prior_raises_as_before() -> None:
    """A covariance singular along the context direction: the ValueError of solve_logits."""
    rng = np.random.default_rng(2)
    means, covs, xs = _beliefs(rng, [2, 2], 2, 3)
    covs[1][0, :3, :] = 0.0
    covs[1][0, :, :3] = 0.0  # Sigma's block of context feature 0 is zero
    xs[1] = [1.0, 0.0]
    with pytest.raises(ValueError, match=r"^cov must be positive definite: the logit covariance"):
        lap.solve_outcomes(means, covs, xs, 3)


def test_unconverged_solves_warn_at_the_caller(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(4)
    means, covs, xs = _beliefs(rng, [3, 2], 2, 4)
    monkeypatch.setattr(lap, "NEWTON_MAX_ITER", 1)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        lap.solve_outcomes(means, covs, xs, 4)
    assert len(caught) == 1 and caught[0].category is ConvergenceWarning
    assert str(caught[0].message).startswith("Laplace Newton solve did not converge for ")
    assert caught[0].filename == __file__  # stacklevel: the caller of solve_outcomes


def test_raise_or_warn_codes() -> None:
    ok = np.array([LaplaceStatus.CONVERGED, LaplaceStatus.DEGENERATE], dtype=np.int8)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        lap._raise_or_warn(ok)
    with pytest.raises(FloatingPointError, match="Hessian at the mode"):
        lap._raise_or_warn(np.array([LaplaceStatus.HESSIAN_NOT_PD, 0], dtype=np.int8))


# ------------------------------------------------------------------ the validation fast paths
@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({3: np.nan}, "preference must contain only finite numbers"),
        ({3: np.inf}, "preference must contain only finite numbers"),
        ({3: -np.inf}, "preference must contain only finite numbers"),
        ({3: 0.0}, r"preference must be strictly positive .* got min np.float64\(0.0\)"),
        ({3: -0.0}, r"preference must be strictly positive .* got min np.float64\(-0.0\)"),
        ({0: 0.5}, "preference must sum to 1"),
        ({0: 1e308, 1: 1e308}, "preference must sum to 1"),
        ({0: 1e308, 1: np.inf}, "preference must contain only finite numbers"),
        ({0: -1e308, 1: -1e308}, "preference must be strictly positive"),
    ],
)
def test_check_preference_errors_of_float64_vectors(change: dict, message: str) -> None:
    from oacmab._validate import check_preference

    pref = np.full(5, 0.2)
    for i, v in change.items():
        pref[i] = v
    for n_labels in (5, None):
        outcomes = []
        for arg in (pref, pref.tolist()):  # the float64 fast path, the general path
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                with pytest.raises(ValueError, match=message) as err:
                    check_preference(arg, n_labels)
            outcomes.append((str(err.value), [str(w.message) for w in caught]))
        assert outcomes[0] == outcomes[1]  # the same error, the same warnings


def test_check_preference_value_is_that_of_the_general_path() -> None:
    """float64 vectors (the fast path) and lists or float32 (the general one) give the same
    bits: the vector divided by its sum."""
    from oacmab._validate import check_preference

    rng = np.random.default_rng(8)
    for n in (2, 3, 12, 40):
        pref = rng.random(n) + 0.01
        pref /= pref.sum()
        pref[0] *= 1 + 5e-7  # within the tolerance, so the division changes bits
        got = check_preference(pref, n)
        assert got is not pref
        np.testing.assert_array_equal(got, pref / float(pref.sum()))
        np.testing.assert_array_equal(got, check_preference(pref.tolist(), n))
    with pytest.raises(ValueError, match="length F = 4"):
        check_preference(np.full(5, 0.2), 4)
    with pytest.raises(ValueError, match="at least 2 entries"):
        check_preference(np.ones(1))


def test_efe_accepts_tuples_and_subclasses_like_lists() -> None:
    from helpers import preference, random_mixture
    from oacmab import GaussianMixture, expected_free_energy

    class Belief(GaussianMixture):
        pass

    rng = np.random.default_rng(6)
    mixtures = [random_mixture(rng, 2, 6, scale=0.5) for _ in range(3)]
    sub = Belief(mixtures[1].weights, mixtures[1].means, mixtures[1].covs)
    xs = rng.normal(size=(3, 2))
    pref = preference(3)
    want = expected_free_energy(mixtures, xs, pref)
    np.testing.assert_array_equal(expected_free_energy(tuple(mixtures), xs, pref), want)
    np.testing.assert_array_equal(
        expected_free_energy([mixtures[0], sub, mixtures[2]], xs, pref), want
    )
    with pytest.raises(TypeError, match=r"mixtures\[2\] must be a GaussianMixture, got int"):
        expected_free_energy([mixtures[0], sub, 3], xs, pref)  # type: ignore[list-item]
    with pytest.raises(ValueError, match=r"same dimension d, got \[4, 6\]"):
        other = random_mixture(rng, 1, 4)
        expected_free_energy([mixtures[0], sub, other], xs, pref)


# ------------------------------------------------------------------------ the logit moments
def _moments_loop(means, covs, x):
    """The documented order of operations, in Python floats (IEEE doubles, like the kernel)."""
    n_mix, d = means.shape
    n_ctx = x.shape[0]
    n = d // n_ctx
    m0 = np.empty((n_mix, n))
    s0 = np.empty((n_mix, n, n))
    for u in range(n_mix):
        for f in range(n):
            s = 0.0
            for c in range(n_ctx):
                s += float(x[c]) * float(means[u, c * n + f])
            m0[u, f] = s
            for g in range(n):
                acc = 0.0
                for a in range(n_ctx):
                    t = 0.0
                    for c in range(n_ctx):
                        t += float(covs[u, a * n + f, c * n + g]) * float(x[c])
                    acc += float(x[a]) * t
                s0[u, f, g] = acc
        for f in range(n):
            for g in range(f):
                s0[u, f, g] = s0[u, g, f] = 0.5 * (s0[u, f, g] + s0[u, g, f])
    return m0, s0


@pytest.mark.parametrize(
    ("n_ctx", "n_labels", "n_mix"),
    [(3, 12, 4), (1, 2, 3), (2, 16, 2), (2, 17, 2), (4, 5, 1), (1, 1, 2)],
)
def test_logit_moments_are_the_plain_loop_bit_for_bit(
    n_ctx: int, n_labels: int, n_mix: int
) -> None:
    """The compiled loops and the documented order of operations in Python floats agree
    bitwise (nothing reassociated), also on read-only and non-contiguous stacks; NumPy's
    A Sigma A' agrees to rounding."""
    rng = np.random.default_rng(n_ctx * 100 + n_labels)
    d = n_ctx * n_labels
    means = rng.normal(size=(n_mix, d))
    g = rng.normal(size=(n_mix, d, d))
    covs = g @ np.swapaxes(g, 1, 2)
    x = rng.normal(size=n_ctx)
    want_m0, want_s0 = _moments_loop(means, covs, x)
    exact = np.frombuffer(covs.tobytes(), dtype=np.float64).reshape(covs.shape)  # read-only
    strided = np.zeros((n_mix, d, 2 * d))
    strided[:, :, ::2] = covs
    for stack in (covs, exact, strided[:, :, ::2]):
        m0 = np.full((n_mix + 2, n_labels), np.nan)
        s0 = np.full((n_mix + 2, n_labels, n_labels), np.nan)
        assert not logit_moments_into(means, stack, x, m0, s0, 1)
        np.testing.assert_array_equal(m0[1:-1], want_m0)
        np.testing.assert_array_equal(s0[1:-1], want_s0)
        assert np.all(np.isnan(m0[[0, -1]])) and np.all(np.isnan(s0[[0, -1]]))
    a_mat = np.kron(x[None, :], np.eye(n_labels))
    np.testing.assert_allclose(want_s0, a_mat @ covs @ a_mat.T, rtol=1e-12, atol=1e-12 * d)
    np.testing.assert_allclose(want_m0, means @ a_mat.T, rtol=1e-12, atol=1e-12 * d)
    m0, s0 = np.empty((n_mix, n_labels)), np.empty((n_mix, n_labels, n_labels))
    assert logit_moments_into(means, covs, np.zeros(n_ctx), m0, s0, 0)
    assert np.all(m0 == 0.0) and np.all(s0 == 0.0)
