"""Gaussian-mixture beliefs over a site's flat parameter vector ``theta`` (length ``d = C*F``)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._numeric import logsumexp
from ._validate import FloatArray, as_float_array, check_int, check_spd, check_weights

_LOG_2PI = float(np.log(2.0 * np.pi))


def _readonly(arr: FloatArray) -> FloatArray:
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    arr.setflags(write=False)
    return arr


def symmetrize(mats: FloatArray) -> FloatArray:
    """``0.5 (P + P^T)`` over the last two axes."""
    return 0.5 * (mats + np.swapaxes(mats, -1, -2))


@dataclass(frozen=True, eq=False, repr=False)
class GaussianMixture:
    r"""A Gaussian mixture :math:`p(\theta) = \sum_u w_u \mathcal{N}(\theta; \mu_u, \Sigma_u)`.

    Immutable: its arrays are read-only, and every update returns a new mixture.

    Parameters
    ----------
    weights : array (M,)
        Mixture weights :math:`w_u = p(u)`, non-negative, summing to 1 (within 1e-6; they are
        renormalised exactly on construction).
    means : array (M, d)
        Mixand means :math:`\mu_u`.
    covs : array (M, d, d)
        Mixand covariances :math:`\Sigma_u`, symmetric positive definite.
    """

    weights: FloatArray
    means: FloatArray
    covs: FloatArray

    def __init__(self, weights: Any, means: Any, covs: Any) -> None:
        w = as_float_array(weights, "weights", ndim=1)
        m = as_float_array(means, "means", ndim=2)
        c = as_float_array(covs, "covs", ndim=3)
        n = w.shape[0]
        if n < 1:
            raise ValueError("weights must hold at least one mixand, got length 0")
        if m.shape[0] != n:
            raise ValueError(f"means must have shape (M, d) with M = {n}, got shape {m.shape}")
        d = m.shape[1]
        if d < 1:
            raise ValueError(f"means must have shape (M, d) with d >= 1, got shape {m.shape}")
        if c.shape != (n, d, d):
            raise ValueError(f"covs must have shape (M, d, d) = {(n, d, d)}, got {c.shape}")
        check_weights(w)
        check_spd(c, "covs")
        # copies: the caller's arrays stay writable and cannot alias the frozen mixture
        self._set(w / w.sum(), np.array(m, dtype=np.float64, order="C"), symmetrize(c))

    def _set(self, w: FloatArray, m: FloatArray, c: FloatArray) -> None:
        object.__setattr__(self, "weights", _readonly(w))
        object.__setattr__(self, "means", _readonly(m))
        object.__setattr__(self, "covs", _readonly(c))

    @classmethod
    def unchecked(cls, weights: FloatArray, means: FloatArray, covs: FloatArray) -> GaussianMixture:
        """Build without validation, taking the arrays as they are (no copy).

        For the library's own kernels, whose outputs are valid by construction: weights
        (M,) summing to 1, means (M, d), symmetric positive definite covs (M, d, d). Use the
        constructor for anything else.
        """
        obj = object.__new__(cls)
        obj._set(weights, means, covs)
        return obj

    @classmethod
    def from_gaussian(cls, mean: Any, cov: Any) -> GaussianMixture:
        """A single-mixand mixture ``N(mean, cov)``; mean (d,), cov (d, d)."""
        mu = as_float_array(mean, "mean", ndim=1)
        sigma = as_float_array(cov, "cov", ndim=2)
        if sigma.shape != (mu.shape[0], mu.shape[0]):
            raise ValueError(
                f"cov must have shape (d, d) = {(mu.shape[0], mu.shape[0])}, got {sigma.shape}"
            )
        return cls(np.ones(1), mu[None, :], sigma[None, :, :])

    # ----------------------------------------------------------------------------- shape
    @property
    def n_components(self) -> int:
        """Number of mixands ``M``."""
        return int(self.weights.shape[0])

    @property
    def dim(self) -> int:
        """Dimension ``d`` of ``theta``."""
        return int(self.means.shape[1])

    def __len__(self) -> int:
        return self.n_components

    def __repr__(self) -> str:
        return f"GaussianMixture(n_components={self.n_components}, dim={self.dim})"

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, GaussianMixture):
            return NotImplemented
        return (
            np.array_equal(self.weights, other.weights)
            and np.array_equal(self.means, other.means)
            and np.array_equal(self.covs, other.covs)
        )

    __hash__ = None  # type: ignore[assignment]

    # --------------------------------------------------------------------------- moments
    def mean(self) -> FloatArray:
        r"""Mean of the whole mixture, :math:`\sum_u w_u \mu_u`, shape (d,)."""
        return np.asarray(self.weights @ self.means)

    def cov(self) -> FloatArray:
        r"""Covariance of the whole mixture, shape (d, d):
        :math:`\sum_u w_u [\Sigma_u + (\mu_u - \bar\mu)(\mu_u - \bar\mu)^T]`."""
        diff = self.means - self.mean()
        out = np.einsum("u,uij->ij", self.weights, self.covs) + np.einsum(
            "u,ui,uj->ij", self.weights, diff, diff
        )
        return np.asarray(symmetrize(out))

    # -------------------------------------------------------------------------- density
    def logpdf(self, points: Any) -> FloatArray:
        """Log density at ``points`` of shape (..., d); returns shape (...)."""
        pts = as_float_array(points, "points")
        if pts.ndim < 1 or pts.shape[-1] != self.dim:
            raise ValueError(
                f"points must have shape (..., d) with d = {self.dim}, got {pts.shape}"
            )
        chol = np.linalg.cholesky(self.covs)  # (M, d, d)
        half_logdet = np.log(np.diagonal(chol, axis1=-2, axis2=-1)).sum(-1)  # (M,)
        flat = pts.reshape(-1, self.dim)  # (N, d)
        diff = flat[:, None, :] - self.means[None, :, :]  # (N, M, d)
        # Solve L y = diff for every (n, u): move N to the last axis.
        sol = np.linalg.solve(chol[None, :, :, :], diff[..., None])[..., 0]  # (N, M, d)
        maha = np.einsum("nud,nud->nu", sol, sol)
        with np.errstate(divide="ignore"):
            logw = np.log(self.weights)
        comp = logw - half_logdet - 0.5 * (self.dim * _LOG_2PI + maha)  # (N, M)
        return np.asarray(logsumexp(comp, axis=-1).reshape(pts.shape[:-1]))

    def pdf(self, points: Any) -> FloatArray:
        """Density at ``points`` of shape (..., d); returns shape (...)."""
        return np.exp(self.logpdf(points))

    def sample(self, rng: np.random.Generator, n: int) -> FloatArray:
        """``n`` draws, shape (n, d): a mixand index from ``weights``, then a Gaussian draw."""
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        n = check_int(n, "n", minimum=0)
        idx = rng.choice(self.n_components, size=n, p=self.weights)
        chol = np.linalg.cholesky(self.covs)
        eps = rng.standard_normal((n, self.dim))
        return np.asarray(self.means[idx] + np.einsum("nij,nj->ni", chol[idx], eps))

    def marginal(self, indices: int | Sequence[int] | Any) -> GaussianMixture:
        """The marginal mixture over the coordinates ``indices`` of ``theta``."""
        idx = np.atleast_1d(np.asarray(indices))
        if idx.size == 0 or not np.issubdtype(idx.dtype, np.integer) or idx.ndim != 1:
            raise ValueError(f"indices must be a non-empty list of integers, got {indices!r}")
        if np.any(idx < 0) or np.any(idx >= self.dim) or len(set(idx.tolist())) != idx.size:
            raise ValueError(f"indices must be distinct integers in 0..{self.dim - 1}")
        return GaussianMixture.unchecked(
            self.weights.copy(), self.means[:, idx], self.covs[:, idx][:, :, idx]
        )

    def prune(self) -> GaussianMixture:
        """Drop mixands of exactly zero weight (never all of them)."""
        keep = self.weights > 0
        if keep.all():
            return self
        return GaussianMixture.unchecked(self.weights[keep], self.means[keep], self.covs[keep])


def check_mixture(mixture: Any, name: str = "mixture") -> GaussianMixture:
    """``mixture`` if it is a :class:`GaussianMixture`; a ``TypeError`` naming ``name`` else."""
    if not isinstance(mixture, GaussianMixture):
        raise TypeError(f"{name} must be a GaussianMixture, got {type(mixture).__name__}")
    return mixture


@dataclass(frozen=True, eq=False, repr=False)
class MixtureBatch:
    r"""Many Gaussian-mixture beliefs as one padded array value (the agents' batch form).

    A leading batch shape ``B`` (the simulator's ``(R, K)``: runs, sites) and a mixand axis
    ``M``, the largest mixand count held; a belief of ``n < M`` mixands has ``M - n`` pads of
    weight 0 after its mixands, copies of its mixand 0 (so every covariance stays SPD).

    The arrays are owned by the batch and updated in place by :meth:`put` (the batch steps of
    :mod:`oacmab.batch` donate their input state, as JAX donates buffers); :meth:`mixture`
    returns copies.

    Attributes
    ----------
    weights : array (B..., M)
        Mixand weights, 0 on the pads.
    means : array (B..., M, d)
    covs : array (B..., M, d, d)
    n_mix : int array (B...)
        Mixands of each belief (``>= 1``).
    """

    weights: FloatArray
    means: FloatArray
    covs: FloatArray
    n_mix: np.ndarray

    @classmethod
    def of(cls, mixtures: Sequence[Any]) -> MixtureBatch:
        """A batch of nested sequences of mixtures (e.g. R runs of K sites): shape ``B`` is the
        nesting's; every mixture must have the same dimension d."""
        arr = np.empty(_nested_shape(mixtures), dtype=object)
        flat = arr.reshape(-1)
        for i, mix in enumerate(_flatten(mixtures)):
            flat[i] = check_mixture(mix, "mixtures[]")
        if flat.size == 0:
            raise ValueError("a MixtureBatch needs at least one mixture")
        dims = {m.dim for m in flat}
        if len(dims) != 1:
            raise ValueError(f"mixtures must all have the same dimension d, got {sorted(dims)}")
        d = dims.pop()
        n_mix = np.array([m.n_components for m in flat], dtype=np.int64)
        m_max = int(n_mix.max())
        batch = cls(
            np.zeros((flat.size, m_max)),
            np.empty((flat.size, m_max, d)),
            np.empty((flat.size, m_max, d, d)),
            np.zeros(flat.size, dtype=np.int64),
        )
        batch = batch.put_mixtures((np.arange(flat.size),), list(flat))
        shape = arr.shape
        return cls(
            batch.weights.reshape(*shape, m_max),
            batch.means.reshape(*shape, m_max, d),
            batch.covs.reshape(*shape, m_max, d, d),
            batch.n_mix.reshape(shape),
        )

    @property
    def shape(self) -> tuple[int, ...]:
        """The batch shape ``B``."""
        return tuple(self.n_mix.shape)

    @property
    def dim(self) -> int:
        return int(self.means.shape[-1])

    @property
    def max_components(self) -> int:
        """M, the mixand axis' length."""
        return int(self.weights.shape[-1])

    def mixture(self, index: Any) -> GaussianMixture:
        """The belief at ``index`` (a tuple into ``B``), as a new :class:`GaussianMixture`."""
        n = int(self.n_mix[index])
        return GaussianMixture.unchecked(
            self.weights[index][:n].copy(),
            self.means[index][:n].copy(),
            self.covs[index][:n].copy(),
        )

    def row(self, r: int) -> tuple[GaussianMixture, ...]:
        """The beliefs ``(r, 0), (r, 1), ...`` of a 2-d batch (run r's K sites), as copies."""
        return tuple(self.mixture((r, k)) for k in range(self.shape[1]))

    def put(
        self, index: tuple[Any, ...], weights: FloatArray, means: FloatArray, covs: FloatArray
    ) -> MixtureBatch:
        """Write g beliefs of m mixands each, weights (g, m), means (g, m, d), covs
        (g, m, d, d), at ``index`` (a tuple of g-arrays into ``B``, distinct), in place; M
        grows when m exceeds it. Returns the batch (a new value when M grew)."""
        m = weights.shape[1]
        out = self._grown(m) if m > self.max_components else self
        at: tuple[Any, ...] = tuple(np.asarray(ix) for ix in index)
        head: Any = (*at, slice(None, m))
        pads: Any = (*at, slice(m, None))
        out.weights[head], out.weights[pads] = weights, 0.0
        out.means[head], out.means[pads] = means, means[:, :1]
        out.covs[head], out.covs[pads] = covs, covs[:, :1]
        out.n_mix[at] = m
        return out

    def put_mixtures(
        self, index: tuple[Any, ...], mixtures: Sequence[GaussianMixture]
    ) -> MixtureBatch:
        """:meth:`put` of ``mixtures[i]`` at ``index[i]``, mixtures of any sizes."""
        out = self
        for i, mix in enumerate(mixtures):
            at = tuple(np.asarray(ix)[i : i + 1] for ix in index)
            out = out.put(at, mix.weights[None], mix.means[None], mix.covs[None])
        return out

    def _grown(self, m_new: int) -> MixtureBatch:
        """A copy with M = ``m_new`` (the new pads copies of each belief's mixand 0)."""
        m = self.max_components
        pad = m_new - m
        return MixtureBatch(
            np.concatenate([self.weights, np.zeros((*self.shape, pad))], axis=-1),
            np.concatenate([self.means, np.repeat(self.means[..., :1, :], pad, axis=-2)], axis=-2),
            np.concatenate([self.covs, np.repeat(self.covs[..., :1, :, :], pad, axis=-3)], axis=-3),
            self.n_mix.copy(),
        )

    def copy(self) -> MixtureBatch:
        return MixtureBatch(
            self.weights.copy(), self.means.copy(), self.covs.copy(), self.n_mix.copy()
        )


def _nested_shape(items: Any) -> tuple[int, ...]:
    if isinstance(items, GaussianMixture):
        return ()
    seq = list(items)
    return (len(seq), *(_nested_shape(seq[0]) if seq else ()))


def _flatten(items: Any) -> list[Any]:
    if isinstance(items, GaussianMixture):
        return [items]
    return [m for item in items for m in _flatten(item)]
