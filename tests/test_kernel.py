"""The compiled lane helpers and the Laplace kernel, against NumPy/SciPy and against themselves.

Each helper of ``oacmab.update._lanes`` works on many problems at once, one problem per lane
(the last axis), and must (1) agree with NumPy/SciPy on random SPD inputs of several sizes and
(2) give every lane bitwise the result it gets when computed alone: the SIMD vector body and the
scalar order of operations are the same, so the lane count never changes a result.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.linalg
import scipy.special

from oacmab._simd import ALIGN, VW, lane_array
from oacmab.update import LaplaceResult, LaplaceStatus, laplace_batch, solve_logits
from oacmab.update import _lanes as ln
from oacmab.update._kernel import laplace_logits_kernel

SIZES = [1, 2, 3, 5, 12, 17]
WIDTHS = [1, 5, VW, 2 * VW + 3]


def _lanes(n_lanes: int) -> int:
    return int(ln.lane_count(n_lanes))


def _spd_batch(rng: np.random.Generator, n: int, w: int) -> np.ndarray:
    """w random SPD matrices (w, n, n) with condition numbers up to ~1e4."""
    basis = np.linalg.qr(rng.normal(size=(w, n, n)))[0]
    eig = 10 ** rng.uniform(-2, 2, size=(w, n))
    a = (basis * eig[:, None, :]) @ np.swapaxes(basis, -1, -2)
    return 0.5 * (a + np.swapaxes(a, -1, -2))


def _to_lanes(mats: np.ndarray, n_lanes: int) -> np.ndarray:
    """(w, ...) problems -> (..., L) lane layout, padded with copies of problem 0."""
    w = mats.shape[0]
    pad = np.concatenate([mats, np.repeat(mats[:1], n_lanes - w, axis=0)])
    return np.ascontiguousarray(np.moveaxis(pad, 0, -1))


def _factor(a: np.ndarray, w: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n, _, n_lanes = a.shape
    low = np.zeros_like(a)
    dinv = np.ones((n, n_lanes))
    ok = np.ones(n_lanes)
    ln.cholesky(a, low, dinv, ok, w)
    return low, dinv, ok


@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("w", WIDTHS)
def test_cholesky_matches_numpy_and_is_lane_independent(n: int, w: int) -> None:
    rng = np.random.default_rng(100 * n + w)
    mats = _spd_batch(rng, n, w)
    n_lanes = _lanes(w)
    a = _to_lanes(mats, n_lanes)
    low, dinv, ok = _factor(a, w)
    assert np.all(ok[:w] == 1.0)
    got = np.tril(np.moveaxis(low, -1, 0)[:w])
    ref = np.linalg.cholesky(mats)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
    np.testing.assert_allclose(dinv[:, :w].T, 1.0 / np.diagonal(ref, axis1=1, axis2=2), rtol=1e-12)
    # in place gives the same factor, and each lane alone gives bitwise the same factor
    inplace = a.copy()
    ln.cholesky(inplace, inplace, np.ones((n, n_lanes)), np.ones(n_lanes), w)
    np.testing.assert_array_equal(np.tril(np.moveaxis(inplace, -1, 0)[:w]), got)
    for b in (0, w - 1):
        alone, _, _ = _factor(_to_lanes(mats[b : b + 1], _lanes(1)), 1)
        np.testing.assert_array_equal(np.tril(alone[:, :, 0]), got[b])


def test_cholesky_flags_matrices_that_are_not_positive_definite() -> None:
    rng = np.random.default_rng(7)
    mats = _spd_batch(rng, 4, 6)
    mats[2] = -mats[2]  # negative definite
    mats[4, 3, 3] = np.nan
    mats[5] = np.outer(np.arange(1.0, 5.0), np.arange(1.0, 5.0))  # singular (rank 1)
    _, _, ok = _factor(_to_lanes(mats, _lanes(6)), 6)
    np.testing.assert_array_equal(ok[:6], [1.0, 1.0, 0.0, 1.0, 0.0, 0.0])


def test_log_and_vlog_are_within_one_ulp_and_equal() -> None:
    """The scalar and vector log (fdlibm's algorithm) against np.log in extended precision,
    bitwise equal to each other; outside the positive normal range, the C library's log."""
    from numba import njit

    from oacmab._simd import vload, vlog, vstore

    @njit(cache=False)
    def run(x: np.ndarray, out: np.ndarray, scalar: np.ndarray) -> None:
        for c in range(0, x.shape[0], VW):
            vstore(out, c, vlog(vload(x, c)))
        for i in range(x.shape[0]):
            scalar[i] = ln.log(x[i])

    rng = np.random.default_rng(11)
    special = [1.0, 2.0, 0.5, np.sqrt(2.0), np.nextafter(np.sqrt(2.0), 3.0), 12.0, 1e-308, 1e308]
    inside = np.concatenate(
        [10.0 ** rng.uniform(-307, 308, 40000), rng.uniform(1.0, 16.0, 40000), special]
    )
    x = np.concatenate([inside, np.ones((-inside.size) % VW)])
    out, scalar = np.empty_like(x), np.empty_like(x)
    run(x, out, scalar)
    assert np.array_equal(out, scalar)
    ref = np.log(x.astype(np.longdouble))
    ulp = np.abs((out - ref) / np.spacing(np.abs(ref).astype(np.float64) + 1e-300))
    assert float(ulp[ref != 0].max()) <= 1.0
    assert out[x == 1.0][0] == 0.0
    outside = np.array([0.0, -1.0, 1e-310, np.inf, -np.inf, np.nan])
    for lane, value in enumerate(outside):
        y = rng.uniform(1.0, 12.0, VW)
        y[lane] = value
        got, got_scalar = np.empty(VW), np.empty(VW)
        run(y, got, got_scalar)
        with np.errstate(divide="ignore", invalid="ignore"):
            want = np.log(y)
        np.testing.assert_array_equal(got, got_scalar)
        np.testing.assert_array_equal(got[lane], want[lane])
        others = np.delete(np.arange(VW), lane)
        alone, alone_scalar = np.empty(VW), np.empty(VW)
        run(np.where(np.arange(VW) == lane, 2.0, y), alone, alone_scalar)
        np.testing.assert_array_equal(got[others], alone[others])


def test_vrsqrt_is_within_two_ulp_and_exact_outside_its_range() -> None:
    """vrsqrt against 1/sqrt in extended precision (np.longdouble) over its whole range, and
    IEEE 1/sqrt (inf, NaN, 0) on lanes outside it, whatever the other lanes hold."""
    from numba import njit

    from oacmab._simd import RSQRT_HIGH, RSQRT_LOW, vload, vrsqrt, vstore

    @njit(cache=False)
    def run(x: np.ndarray, out: np.ndarray) -> None:
        for c in range(0, x.shape[0], VW):
            vstore(out, c, vrsqrt(vload(x, c)))

    rng = np.random.default_rng(7)
    inside = np.concatenate(
        [
            10.0 ** rng.uniform(-300, 300, 40000),
            rng.uniform(0.5, 4.0, 40000),
            [RSQRT_LOW, RSQRT_HIGH, 1.0, 4.0, 2.0, 0.25],
        ]
    )
    x = np.concatenate([inside, np.ones((-inside.size) % VW)])
    out = np.empty_like(x)
    run(x, out)
    ref = 1.0 / np.sqrt(x.astype(np.longdouble))
    ulp = np.abs((out - ref) / np.spacing(ref.astype(np.float64)))
    assert float(ulp.max()) <= 2.0
    outside = np.array([0.0, -0.0, -1.0, 1e-310, 1e-301, 1e301, np.inf, np.nan])
    for lane, value in enumerate(outside):  # one odd lane among ordinary ones
        y = rng.uniform(0.5, 2.0, VW)
        y[lane % VW] = value
        got = np.empty(VW)
        run(y, got)
        with np.errstate(divide="ignore", invalid="ignore"):
            want = 1.0 / np.sqrt(y)
        np.testing.assert_array_equal(got[lane % VW], want[lane % VW])
        others = np.delete(np.arange(VW), lane % VW)
        alone = np.empty(VW)
        run(np.where(np.arange(VW) == lane % VW, 1.0, y), alone)
        np.testing.assert_array_equal(got[others], alone[others])  # neighbours unaffected


def test_lane_array_is_filled_and_aligned_to_a_cache_line() -> None:
    from numba import njit

    @njit(cache=False)
    def make(n: int, n_lanes: int) -> tuple:
        return (
            lane_array((n, n, n_lanes), 0.0),
            lane_array((n, n_lanes), 1.5),
            lane_array((n_lanes,), -2.0),
        )

    for n, n_lanes in ((1, VW), (12, VW), (5, 3 * VW)):
        for _ in range(4):  # several allocations: the offset differs between them
            cube, square, row = make(n, n_lanes)
            for arr, shape, fill in (
                (cube, (n, n, n_lanes), 0.0),
                (square, (n, n_lanes), 1.5),
                (row, (n_lanes,), -2.0),
            ):
                assert arr.shape == shape and arr.flags.c_contiguous and arr.flags.writeable
                assert arr.ctypes.data % ALIGN == 0
                assert np.all(arr == fill)


@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("w", WIDTHS)
def test_hessian_cholesky_matches_numpy_and_is_lane_independent(n: int, w: int) -> None:
    """The factor of H = P0 + diag(p) - p p' (strict lower triangle and the reciprocals of
    its diagonal) against NumPy's Cholesky of H, and each lane bitwise as when alone."""
    rng = np.random.default_rng(100 * n + w)
    prec = _spd_batch(rng, n, w)
    p = rng.dirichlet(np.ones(n), size=w)
    hess = prec + np.einsum("bi,ij->bij", p, np.eye(n)) - p[:, :, None] * p[:, None, :]
    ref = np.linalg.cholesky(hess)
    n_lanes = _lanes(w)

    def factor(mats: np.ndarray, probs: np.ndarray, lanes: int, width: int) -> tuple:
        low = np.zeros((n, n, lanes))
        dinv = np.ones((n, lanes))
        ok = np.ones(lanes)
        ln.hessian_cholesky(_to_lanes(mats, lanes), _to_lanes(probs, lanes), low, dinv, ok, width)
        return low, dinv, ok

    low, dinv, ok = factor(prec, p, n_lanes, w)
    assert np.all(ok[:w] == 1.0)
    strict = np.tril(np.moveaxis(low, -1, 0)[:w], -1)
    diag = np.einsum("bii->bi", ref)
    np.testing.assert_allclose(strict, np.tril(ref, -1), rtol=1e-10, atol=1e-12 * np.abs(ref).max())
    np.testing.assert_allclose(dinv[:, :w].T, 1.0 / diag, rtol=1e-12)
    for b in range(w):
        alone_low, alone_dinv, _ = factor(prec[b : b + 1], p[b : b + 1], _lanes(1), 1)
        assert np.array_equal(np.tril(alone_low[..., 0], -1), strict[b])
        assert np.array_equal(alone_dinv[:, 0], dinv[:, b])


@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("w", WIDTHS)
def test_triangular_solves_inverses_and_log_det(n: int, w: int) -> None:
    rng = np.random.default_rng(200 * n + w)
    mats = _spd_batch(rng, n, w)
    n_lanes = _lanes(w)
    a = _to_lanes(mats, n_lanes)
    low, dinv, _ = _factor(a, w)
    chol = np.linalg.cholesky(mats)
    scale = np.linalg.cond(mats).max()

    rhs = rng.normal(size=(w, n))
    x = np.zeros((n, n_lanes))
    ln.cho_solve(low, dinv, _to_lanes(rhs, n_lanes), x, w)
    ref = np.stack([scipy.linalg.cho_solve((c, True), r) for c, r in zip(chol, rhs, strict=True)])
    np.testing.assert_allclose(x[:, :w].T, ref, rtol=0, atol=1e-13 * scale * np.abs(ref).max())
    # x may be b (in place)
    xb = _to_lanes(rhs, n_lanes)
    ln.cho_solve(low, dinv, xb, xb, w)
    np.testing.assert_array_equal(xb[:, :w], x[:, :w])

    li = np.zeros_like(a)
    ln.tri_inverse(low, dinv, li, w)
    ref_li = np.stack([scipy.linalg.solve_triangular(c, np.eye(n), lower=True) for c in chol])
    np.testing.assert_allclose(
        np.tril(np.moveaxis(li, -1, 0)[:w]),
        ref_li,
        rtol=0,
        atol=1e-13 * scale * np.abs(ref_li).max(),
    )

    inv = np.zeros_like(a)
    ln.cho_inverse(low, dinv, inv, np.zeros_like(a), w)
    got_inv = np.moveaxis(inv, -1, 0)[:w]
    ref_inv = np.linalg.inv(mats)
    np.testing.assert_allclose(got_inv, ref_inv, rtol=0, atol=1e-13 * scale * np.abs(ref_inv).max())
    np.testing.assert_array_equal(got_inv, np.swapaxes(got_inv, -1, -2))  # exactly symmetric

    gram = np.zeros_like(a)
    ln.gram_lower(_to_lanes(ref_li, n_lanes), gram, w)
    np.testing.assert_allclose(
        np.moveaxis(gram, -1, 0)[:w], np.swapaxes(ref_li, -1, -2) @ ref_li, rtol=1e-13, atol=1e-13
    )

    ld = np.zeros(n_lanes)
    ln.log_det(low, ld, w)
    np.testing.assert_allclose(ld[:w], np.linalg.slogdet(mats)[1], rtol=1e-13, atol=1e-12)
    ldi = np.zeros(n_lanes)
    ln.log_det_from_reciprocals(dinv, ldi, w)
    np.testing.assert_allclose(ldi[:w], -np.linalg.slogdet(mats)[1], rtol=1e-13, atol=1e-12)

    vec = rng.normal(size=(w, n))
    y = np.zeros((n, n_lanes))
    lower_only = np.tril(np.moveaxis(a, -1, 0))  # the upper triangle must not be read
    ln.sym_matvec(_to_lanes(lower_only[:w], n_lanes), _to_lanes(vec, n_lanes), y, w)
    np.testing.assert_allclose(
        y[:, :w].T, np.einsum("bij,bj->bi", mats, vec), rtol=1e-13, atol=1e-13 * scale
    )


def test_fused_multiply_adds_round_once() -> None:
    """vfma(a, b, c) = fl(a b + c) and vfnma(a, b, c) = fl(c - a b), each rounded once
    (against exact rational arithmetic), lane by lane."""
    from fractions import Fraction

    from numba import njit

    from oacmab._simd import vfma, vfnma, vload, vstore

    @njit
    def fused(a, b, c, out_fma, out_fnma):
        vstore(out_fma, 0, vfma(vload(a, 0), vload(b, 0), vload(c, 0)))
        vstore(out_fnma, 0, vfnma(vload(a, 0), vload(b, 0), vload(c, 0)))

    rng = np.random.default_rng(5)
    for _ in range(20):
        a, b = rng.normal(size=(2, VW))
        c = -a * b * (1 + rng.normal(size=VW) * 1e-9)  # cancellation: one rounding shows
        fma, fnma = np.empty(VW), np.empty(VW)
        fused(a, b, c, fma, fnma)
        for i in range(VW):
            fa, fb, fc = Fraction(a[i]), Fraction(b[i]), Fraction(c[i])
            assert fma[i] == float(fa * fb + fc)
            assert fnma[i] == float(fc - fa * fb)


def test_log_det_from_reciprocals_falls_back_to_a_sum_of_logs_out_of_range() -> None:
    """The one log of a product must give the sum of logs where the product would under- or
    overflow (or lose digits as a subnormal on the way), lane by lane, whatever the batch."""
    rng = np.random.default_rng(11)
    n, w = 12, 2 * VW + 3
    n_lanes = _lanes(w)
    logs = rng.uniform(-3.0, 3.0, size=(n, n_lanes))
    logs[:, 1] = -60.0  # product 1e-313: subnormal
    logs[:, 2] = 60.0  # product overflows
    logs[:6, 3], logs[6:, 3] = -100.0, 100.0  # the running product leaves the range, ends at 1
    logs[:, 4] = np.linspace(-700.0, 700.0, n)  # extreme single values
    dinv = np.exp(logs)
    out = np.zeros(n_lanes)
    ln.log_det_from_reciprocals(dinv, out, w)
    ref = 2.0 * np.log(dinv).sum(axis=0)
    np.testing.assert_allclose(out[:w], ref[:w], rtol=1e-14, atol=1e-13)
    for lane in range(5):
        alone = np.zeros(_lanes(1))
        ln.log_det_from_reciprocals(_to_lanes(dinv[:, lane : lane + 1].T, _lanes(1)), alone, 1)
        assert alone[0] == out[lane]
    nan = dinv.copy()
    nan[3, 0] = np.nan
    ln.log_det_from_reciprocals(nan, out, w)
    assert np.isnan(out[0]) and np.all(np.isfinite(out[1:w]))


def test_exp_is_within_one_ulp_of_numpy() -> None:
    rng = np.random.default_rng(3)
    x = np.concatenate(
        [
            rng.uniform(ln.EXP_LOW, ln.EXP_HIGH, 20000),
            rng.uniform(-1, 1, 20000),
            rng.uniform(-40, 0, 20000),
            [0.0, -0.0, 1.0, -1.0, ln.EXP_LOW, ln.EXP_HIGH, 1e-300, -1e-300],
        ]
    )
    z = _to_lanes(x[:, None], len(x) + (-len(x)) % VW).reshape(1, -1)
    e = np.zeros_like(z)
    tot, lse = np.zeros(z.shape[1]), np.zeros(z.shape[1])
    ln.softmax(z, e, tot, lse, z.shape[1])  # n = 1: e = exp(z - z) = 1, tot = 1
    np.testing.assert_array_equal(e, 1.0)
    got = np.array([ln.exp(v) for v in x])
    ref = np.exp(x)
    ulp = np.abs(got - ref) / np.spacing(ref)
    assert ulp.max() <= 1.0, ulp.max()
    assert ln.exp(0.0) == 1.0
    assert ln.exp(ln.EXP_LOW - 1.0) == 0.0
    assert ln.exp(ln.EXP_HIGH + 1.0) == np.inf
    assert np.isnan(ln.exp(np.nan))


@pytest.mark.parametrize("n", [1, 2, 4, 12, 17])
def test_softmax_and_lane_softmax_match_scipy_and_each_other(n: int) -> None:
    rng = np.random.default_rng(n)
    w = 2 * VW + 1
    n_lanes = _lanes(w)
    logits = rng.normal(size=(w, n)) * 10 ** rng.uniform(-1, 2.5, size=(w, 1))
    z = _to_lanes(logits, n_lanes)
    e = np.zeros_like(z)
    tot, lse = np.zeros(n_lanes), np.zeros(n_lanes)
    ln.softmax(z, e, tot, lse, w)
    np.testing.assert_allclose(lse[:w], scipy.special.logsumexp(logits, axis=1), rtol=1e-14)
    np.testing.assert_allclose(
        (e / tot)[:, :w].T, scipy.special.softmax(logits, axis=1), rtol=1e-13, atol=1e-300
    )
    e1 = np.zeros_like(z)
    for lane in range(w):
        tot1, lse1 = ln.lane_softmax(z, e1, lane)
        assert (tot1, lse1) == (tot[lane], lse[lane])
    np.testing.assert_array_equal(e1[:, :w], e[:, :w])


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
    return laplace_logits_kernel(
        m0, s0, degenerate, index, labels, warm, 1e-10, max_iter, want_cov, n_lanes
    )


@pytest.mark.parametrize("n", [2, 4, 12])
def test_kernel_results_do_not_depend_on_lanes_or_batch(n: int) -> None:
    rng = np.random.default_rng(40 + n)
    args = _logit_problems(rng, n, 9)
    ref = _run(args, 1)
    for n_lanes in (3, VW, 64):
        for got, want in zip(_run(args, n_lanes), ref, strict=True):
            np.testing.assert_array_equal(got, want)
    # one chain alone (label 1 over all priors) gives bitwise its rows of the full batch
    m0, s0, degenerate, index, labels, warm = args
    rows = labels == 1
    alone = _run((m0, s0, degenerate, index[rows], labels[rows], warm[rows]), 32)
    for name, got, want in zip(("z", "sz"), alone[:2], ref[:2], strict=True):
        np.testing.assert_array_equal(got, want[rows], err_msg=name)
    np.testing.assert_array_equal(alone[3], ref[3][rows])
    np.testing.assert_array_equal(alone[4], ref[4][rows])


@pytest.mark.parametrize("n", [2, 5, 12])
def test_kernel_against_dense_newton_and_closed_forms(n: int) -> None:
    """Mode: optimality condition; Sz: inverse Hessian at the mode; log C and KL: their
    closed forms evaluated with NumPy."""
    rng = np.random.default_rng(60 + n)
    m0, s0, degenerate, index, labels, warm = _logit_problems(rng, n, 4)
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
    # the EFE form (want_cov=False) gives bitwise the same evidences and KLs
    no_cov = _run((m0, s0, degenerate, index, labels, warm), 32, want_cov=False)
    assert no_cov[1].shape == (0, n, n)
    np.testing.assert_array_equal(no_cov[3], log_ev)
    np.testing.assert_array_equal(no_cov[4], kl)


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
