"""The compiled layer against NumPy/SciPy, closed forms and the slow references.

The lane helpers of ``oacmab.update._kernel`` work on many problems at once, one problem per
lane (the last axis); each must agree with NumPy/SciPy and give every lane bitwise the result
it gets alone. The tests marked ``pure_python`` use small sizes and are also run with
``NUMBA_DISABLE_JIT=1`` by ``tests/test_compiled_layer.py``.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.linalg
import scipy.special

from oacmab import GaussianMixture, expected_free_energy
from oacmab import reference as ref
from oacmab.reduction import runnalls_cost, runnalls_reduce
from oacmab.update import LaplaceResult, LaplaceStatus, laplace_batch, solve_logits
from oacmab.update import _kernel as kn

SIZES = [1, 2, 3, 5, 12]
WIDTHS = [1, 5, 19]
pure_python = pytest.mark.pure_python


def _spd_batch(rng: np.random.Generator, n: int, w: int) -> np.ndarray:
    """w random SPD matrices (w, n, n) with condition numbers up to ~1e4."""
    basis = np.linalg.qr(rng.normal(size=(w, n, n)))[0]
    eig = 10 ** rng.uniform(-2, 2, size=(w, n))
    a = (basis * eig[:, None, :]) @ np.swapaxes(basis, -1, -2)
    return 0.5 * (a + np.swapaxes(a, -1, -2))


def _to_lanes(mats: np.ndarray) -> np.ndarray:
    """(w, ...) problems -> (..., w) lane layout (a copy: the helpers work in place)."""
    return np.moveaxis(mats, 0, -1).copy()  # a C-contiguous copy


def _factor(mats: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    w, n = mats.shape[:2]
    low = _to_lanes(mats)
    dinv = np.empty((n, w))
    ok = np.ones(w, dtype=bool)
    kn._cholesky(low, dinv, ok, w)
    return low, dinv, ok


# ------------------------------------------------------------------- lane linear algebra
@pure_python
@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("w", WIDTHS)
def test_cholesky_matches_numpy_and_is_lane_independent(n: int, w: int) -> None:
    rng = np.random.default_rng(100 * n + w)
    mats = _spd_batch(rng, n, w)
    low, dinv, ok = _factor(mats)
    assert np.all(ok)
    got = np.tril(np.moveaxis(low, -1, 0))
    want = np.linalg.cholesky(mats)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
    np.testing.assert_allclose(dinv.T, 1.0 / np.diagonal(want, axis1=1, axis2=2), rtol=1e-12)
    for b in (0, w - 1):  # each lane alone: bitwise the same factor
        alone, _, _ = _factor(mats[b : b + 1])
        np.testing.assert_array_equal(np.tril(alone[:, :, 0]), got[b])


@pure_python
def test_cholesky_flags_matrices_that_are_not_positive_definite() -> None:
    rng = np.random.default_rng(7)
    mats = _spd_batch(rng, 4, 6)
    mats[2] = -mats[2]  # negative definite
    mats[4, 3, 3] = np.nan
    mats[5] = np.outer(np.arange(1.0, 5.0), np.arange(1.0, 5.0))  # singular (rank 1)
    _, _, ok = _factor(mats)
    np.testing.assert_array_equal(ok, [True, True, False, True, False, False])


@pure_python
@pytest.mark.parametrize("n", SIZES)
def test_hessian_solves_inverses_gram_and_log_det(n: int) -> None:
    w = 7
    rng = np.random.default_rng(200 * n)
    prec = _spd_batch(rng, n, w)
    p = rng.dirichlet(np.ones(n), size=w)
    hess = prec + np.einsum("bi,ij->bij", p, np.eye(n)) - p[:, :, None] * p[:, None, :]
    h = np.zeros((n, n, w))
    kn._hessian(_to_lanes(np.tril(prec)), _to_lanes(p), h, w)
    np.testing.assert_allclose(np.moveaxis(h, -1, 0), np.tril(hess), rtol=1e-14, atol=1e-14)

    low, dinv, _ = _factor(hess)
    chol = np.linalg.cholesky(hess)
    scale = np.linalg.cond(hess).max()
    rhs = rng.normal(size=(w, n))
    x = np.zeros((n, w))
    kn._cho_solve(low, dinv, _to_lanes(rhs), x, w)
    want = np.stack([scipy.linalg.cho_solve((c, True), r) for c, r in zip(chol, rhs, strict=True)])
    np.testing.assert_allclose(x.T, want, rtol=0, atol=1e-13 * scale * np.abs(want).max())

    li = np.zeros((n, n, w))
    kn._tri_inverse(low, dinv, li, w)
    want_li = np.stack([scipy.linalg.solve_triangular(c, np.eye(n), lower=True) for c in chol])
    got_li = np.tril(np.moveaxis(li, -1, 0))
    np.testing.assert_allclose(got_li, want_li, rtol=0, atol=1e-13 * scale * np.abs(want_li).max())

    inv = np.zeros((n, n, w))
    kn._gram(li, inv, w)
    got_inv = np.moveaxis(inv, -1, 0)
    want_inv = np.linalg.inv(hess)
    tol = 1e-13 * scale * np.abs(want_inv).max()
    np.testing.assert_allclose(got_inv, want_inv, rtol=0, atol=tol)
    np.testing.assert_array_equal(got_inv, np.swapaxes(got_inv, -1, -2))  # exactly symmetric

    ld = np.zeros(w)
    kn._log_det(dinv, ld, w)
    np.testing.assert_allclose(ld, -np.linalg.slogdet(hess)[1], rtol=1e-13, atol=1e-12)


@pure_python
@pytest.mark.parametrize("n", [1, 2, 4, 12])
def test_softmax_matches_scipy_and_one_lane_is_all_lanes(n: int) -> None:
    rng = np.random.default_rng(n)
    w = 9
    logits = rng.normal(size=(w, n)) * 10 ** rng.uniform(-1, 2.5, size=(w, 1))
    z = _to_lanes(logits)
    e, tot, lse = np.zeros_like(z), np.zeros(w), np.zeros(w)
    kn._softmax(z, e, tot, lse, 0, w)
    want = scipy.special.logsumexp(logits, axis=1)
    np.testing.assert_allclose(lse, want, rtol=1e-14, atol=1e-15 * np.abs(logits).max())
    np.testing.assert_allclose((e / tot).T, scipy.special.softmax(logits, axis=1), rtol=1e-13)
    e1, tot1, lse1 = np.zeros_like(z), np.zeros(w), np.zeros(w)
    for lane in range(w):
        kn._softmax(z, e1, tot1, lse1, lane, lane + 1)
    np.testing.assert_array_equal(e1, e)
    np.testing.assert_array_equal(tot1, tot)
    np.testing.assert_array_equal(lse1, lse)


# ------------------------------------------------------------------------ the kernel
def _logit_problems(
    rng: np.random.Generator, n: int, n_prior: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """n_prior random logit priors, every label of each: m0, s0, degenerate, index, labels,
    warm (chains over the priors for each label, as the EFE orders them)."""
    s0 = _spd_batch(rng, n, n_prior) * 3.0
    m0 = rng.normal(size=(n_prior, n)) * 2.0
    degenerate = np.zeros(n_prior, dtype=bool)
    index = np.tile(np.arange(n_prior), n)
    labels = np.repeat(np.arange(n), n_prior)
    warm = np.tile(np.arange(n_prior), n) > 0
    return m0, s0, degenerate, index, labels, warm


def _run(args: tuple, n_lanes: int, want_cov: bool = True, max_iter: int = 100) -> tuple:
    m0, s0, degenerate, index, labels, warm = args
    return kn.laplace_logits_kernel(
        m0, s0, degenerate, index, labels, warm, 1e-10, max_iter, want_cov, n_lanes
    )


@pure_python
@pytest.mark.parametrize("n", [2, 4])
def test_kernel_results_do_not_depend_on_lanes_or_batch(n: int) -> None:
    rng = np.random.default_rng(40 + n)
    args = _logit_problems(rng, n, 5)
    want = _run(args, 1)
    for n_lanes in (3, 64):
        for got, w in zip(_run(args, n_lanes), want, strict=True):
            np.testing.assert_array_equal(got, w)
    # one chain alone (label 1 over all priors) gives bitwise its rows of the full batch
    m0, s0, degenerate, index, labels, warm = args
    rows = labels == 1
    alone = _run((m0, s0, degenerate, index[rows], labels[rows], warm[rows]), 32)
    for k in (0, 1, 3, 4, 5, 6):
        np.testing.assert_array_equal(alone[k], want[k][rows], err_msg=str(k))


@pure_python
@pytest.mark.parametrize("n", [2, 5])
def test_kernel_against_dense_newton_and_closed_forms(n: int) -> None:
    """Mode: optimality condition; Sz: inverse Hessian at the mode; log C and KL: their
    closed forms evaluated with NumPy; the mode against the theta-space reference."""
    rng = np.random.default_rng(60 + n)
    m0, s0, degenerate, index, labels, warm = _logit_problems(rng, n, 3)
    z, sz, p0, log_ev, kl, iterations, status = _run((m0, s0, degenerate, index, labels, warm), 32)
    assert np.all(status == LaplaceStatus.CONVERGED) and np.all(iterations > 0)
    np.testing.assert_allclose(p0, np.linalg.inv(s0), rtol=1e-10, atol=1e-12)
    for b in range(len(labels)):
        q, f = index[b], labels[b]
        p = scipy.special.softmax(z[b])
        grad = p.copy()
        grad[f] -= 1.0
        np.testing.assert_allclose((z[b] - m0[q]) + s0[q] @ grad, 0.0, atol=1e-9)
        hess = np.linalg.inv(s0[q]) + np.diag(p) - np.outer(p, p)
        np.testing.assert_allclose(sz[b], np.linalg.inv(hess), rtol=1e-9, atol=1e-12)
        r = z[b] - m0[q]
        quad = r @ np.linalg.solve(s0[q], r)
        ld_s0, ld_sz = np.linalg.slogdet(s0[q])[1], np.linalg.slogdet(sz[b])[1]
        want_ev = np.log(p[f]) - 0.5 * quad + 0.5 * (ld_sz - ld_s0)
        want_kl = 0.5 * (np.trace(np.linalg.solve(s0[q], sz[b])) + quad - n + ld_s0 - ld_sz)
        np.testing.assert_allclose(log_ev[b], want_ev, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(kl[b], want_kl, rtol=1e-9, atol=1e-10)
    # theta-space Laplace by SciPy (one context, the identity lift: theta = z)
    post_mean, post_cov, log_c = ref.laplace_theta(m0[0], s0[0], np.ones(1), 1)
    b = int(np.flatnonzero((index == 0) & (labels == 1))[0])
    np.testing.assert_allclose(z[b], post_mean, rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(sz[b], post_cov, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(log_ev[b], log_c, rtol=1e-8)
    # the EFE form (want_cov=False) gives bitwise the same evidences and KLs
    no_cov = _run((m0, s0, degenerate, index, labels, warm), 32, want_cov=False)
    assert no_cov[1].shape == (0, n, n)
    np.testing.assert_array_equal(no_cov[3], log_ev)
    np.testing.assert_array_equal(no_cov[4], kl)


@pure_python
def test_statuses_degenerate_max_iter_and_not_positive_definite() -> None:
    rng = np.random.default_rng(5)
    m0, s0, degenerate, index, labels, warm = _logit_problems(rng, 3, 3)
    degenerate[1] = True
    s0[2] = -s0[2]
    out = _run((m0, s0, degenerate, index, labels, warm), 32)
    z, sz, _, log_ev, kl, iterations, status = out
    codes = status.reshape(3, 3)  # (label, prior)
    assert np.all(codes[:, 0] == LaplaceStatus.CONVERGED)
    assert np.all(codes[:, 1] == LaplaceStatus.DEGENERATE)
    assert np.all(codes[:, 2] == LaplaceStatus.PRIOR_NOT_PD)
    deg = index == 1
    np.testing.assert_array_equal(z[deg], m0[index[deg]])
    np.testing.assert_array_equal(sz[deg], s0[index[deg]])
    np.testing.assert_allclose(log_ev[deg], -np.log(3), rtol=1e-15)
    assert np.all(kl[deg] == 0.0) and np.all(iterations[deg] == 0)
    assert np.all(np.isnan(log_ev[index == 2]))
    # one Newton step is not enough: not converged, or precision-limited when the iterate
    # happens to satisfy the optimality condition already
    one_prior = (m0[:1], s0[:1], degenerate[:1], np.zeros(3, int), np.arange(3), np.zeros(3, bool))
    capped = _run(one_prior, 32, max_iter=1)
    assert set(capped[6]) <= {LaplaceStatus.MAX_ITER, LaplaceStatus.PRECISION_LIMITED}
    assert np.all(capped[5] == 1)
    with pytest.raises(ValueError, match="positive definite"):
        solve_logits(m0, s0, degenerate, index, labels)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        good = solve_logits(m0[:2], s0[:2], degenerate[:2], index[:6] % 2, labels[:6])
    assert np.all(good.success)


def test_laplace_batch_returns_an_info_record() -> None:
    from helpers import random_spd

    rng = np.random.default_rng(9)
    n_context, n_labels, m = 2, 3, 4
    d = n_context * n_labels
    means = rng.normal(size=(m, d))
    covs = np.array([random_spd(rng, d, 0.5) for _ in range(m)])
    x = np.array([1.0, 0.5])
    res = laplace_batch(means, covs, x, np.array([0, 1, 2, 0]), n_labels)
    assert isinstance(res, LaplaceResult)
    assert res.mean.shape == (m, d) and res.cov.shape == (m, d, d)
    assert res.log_evidence.shape == res.iterations.shape == res.status.shape == (m,)
    assert res.status.dtype == np.int8
    assert np.all(res.success) and np.all(res.iterations > 0)
    assert list(res.message) == [LaplaceStatus.CONVERGED.message] * m
    deg = laplace_batch(means[:1], covs[:1], np.zeros(n_context), np.array([1]), n_labels)
    assert deg.status[0] == LaplaceStatus.DEGENERATE and deg.success[0]
    one = LaplaceResult(
        res.mean[0], res.cov[0], res.log_evidence[0], res.iterations[0], res.status[0]
    )
    assert one.message == "Newton iterations converged."
    assert bool(one.success)
    assert all(isinstance(s.message, str) and s.message for s in LaplaceStatus)


# ------------------------------------------- the EFE tail and the reduction, small sizes
@pure_python
def test_efe_against_the_theta_space_reference_loop() -> None:
    """The whole compiled path of one decision (moments, kernel, glue, tail) against
    ``reference.efe_loop`` (SciPy, theta space), two arms with 2 and 3 mixands."""
    from helpers import random_spd

    rng = np.random.default_rng(11)
    n_ctx, n_labels = 2, 3
    d = n_ctx * n_labels
    beliefs = []
    for m in (2, 3):
        w = rng.dirichlet(np.ones(m))
        means = rng.normal(size=(m, d))
        covs = np.array([random_spd(rng, d, 0.5) for _ in range(m)])
        beliefs.append(GaussianMixture(w, means, covs))
    xs = np.array([[1.0, 0.5], [0.0, 1.0]])
    pref = np.array([0.5, 0.3, 0.2])
    got = expected_free_energy(beliefs, xs, pref)
    for k, b in enumerate(beliefs):
        want = ref.efe_loop(b.weights, b.means, b.covs, xs[k], pref)
        np.testing.assert_allclose(got[k], want, rtol=1e-8)


@pure_python
def test_runnalls_against_the_brute_force_reference() -> None:
    from helpers import random_spd

    rng = np.random.default_rng(12)
    m, d = 5, 3
    mix = GaussianMixture(
        rng.dirichlet(np.ones(m)),
        rng.normal(size=(m, d)),
        np.array([random_spd(rng, d, 0.5) for _ in range(m)]),
    )
    cost = runnalls_cost(mix)
    for i in range(m):
        for j in range(i + 1, m):
            want = ref.runnalls_pair_cost(
                mix.weights[i], mix.means[i], mix.covs[i], mix.weights[j], mix.means[j],
                mix.covs[j],
            )  # fmt: skip
            np.testing.assert_allclose(cost[i, j], want, rtol=1e-10, atol=1e-12)
    got = runnalls_reduce(mix, 2)
    want_w, want_m, want_p = ref.runnalls_bruteforce(mix.weights, mix.means, mix.covs, 2)
    np.testing.assert_allclose(got.weights, want_w, rtol=1e-12)
    np.testing.assert_allclose(got.means, want_m, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(got.covs, want_p, rtol=1e-10, atol=1e-12)
