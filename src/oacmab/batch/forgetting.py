r"""Forgetting: the Bayesian agents' beliefs lose information once per step (switching sites).

When the sites' :math:`\Theta_k` may change (a switching bandit), a belief that only ever
concentrates locks onto the past. :class:`Forgetting` applies exponential (stabilised)
forgetting toward the prior :math:`\mathcal{N}(\mu_0, \Sigma_0)`, :math:`\Sigma_0 = sI`, to
every mixand of every site's belief after each step (docs/math.md, "Changing goals and
switching sites"):

.. math::

    \Lambda' = (1 - r)\Lambda + r\Lambda_0, \qquad
    \Lambda'\mu' = (1 - r)\Lambda\mu + r\Lambda_0\mu_0,

with :math:`\Lambda = \Sigma^{-1}` and the mixture weights unchanged. It is the Gaussian
:math:`q^{1-r} p_0^{r}` (renormalised) of each mixand. It is computed without inverting
:math:`\Sigma`: with :math:`B = (1 - r)I + (r/s)\Sigma`,

.. math::

    \Sigma' = B^{-1}\Sigma, \qquad \mu' = B^{-1}\big((1 - r)\mu + (r/s)\Sigma\mu_0\big).

Every eigenvalue :math:`\lambda` of :math:`\Sigma` becomes :math:`\lambda / ((1 - r) +
r\lambda/s)`, which is positive and below :math:`s/r`, so the covariance stays SPD and bounded
however many steps pass; with no data it returns to the prior. For :math:`\lambda \ll s` this
is the covariance inflation :math:`\Sigma/(1 - r)`. ``rate = 0`` (the default) is no
forgetting: the beliefs are left untouched, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .._validate import FloatArray
from ..component import Component, param
from ..mixture import GaussianMixture, symmetrize
from .settings import IsotropicPrior


@dataclass(frozen=True)
class Forgetting(Component):
    r"""Exponential forgetting toward the prior at rate :math:`r` per step (0: none)."""

    rate: float = param(
        0.0,
        "Forgetting rate r per step of the Bayesian beliefs (0: none, the paper): every "
        "mixand's precision becomes (1-r) Lambda + r Lambda_0, toward the prior (switching "
        "sites).",
        ge=0.0,
        lt=1.0,
    )

    @property
    def active(self) -> bool:
        """Whether this forgets at all (``rate > 0``)."""
        return self.rate > 0.0

    def apply(self, belief: GaussianMixture, prior: IsotropicPrior) -> GaussianMixture:
        """The belief after one step of forgetting toward ``prior`` (the same object when
        ``rate == 0``)."""
        if not self.active:
            return belief
        means, covs = self.apply_arrays(belief.means, belief.covs, prior)
        # SPD by construction (eigenvalues lambda / ((1 - r) + r lambda / s) > 0)
        return GaussianMixture.unchecked(belief.weights, means, covs)

    def apply_arrays(
        self, means: ArrayLike, covs: ArrayLike, prior: IsotropicPrior
    ) -> tuple[FloatArray, FloatArray]:
        """One step of forgetting of Gaussians given by ``means`` (..., d) and ``covs``
        (..., d, d), any leading shape: the mixands of one belief (what :meth:`apply` does)
        or of many beliefs at once (the batch steps'). Every Gaussian gets the same
        bits whatever shares the call (one LAPACK solve per matrix, one product per matrix on
        contiguous inputs). Returns new C-contiguous arrays (the inputs when ``rate == 0``)."""
        if not self.active:
            return np.asarray(means, dtype=np.float64), np.asarray(covs, dtype=np.float64)
        r, s = self.rate, prior.cov_scale
        covs = np.ascontiguousarray(covs, dtype=np.float64)
        means = np.ascontiguousarray(means, dtype=np.float64)
        dim = covs.shape[-1]
        b = (1.0 - r) * np.eye(dim) + (r / s) * covs  # (..., d, d), commutes with covs
        new_covs: np.ndarray = np.asarray(np.linalg.solve(b, covs), dtype=np.float64)
        new_covs = symmetrize(new_covs)
        rhs = (1.0 - r) * means + (r / s) * (covs @ np.full(dim, prior.mean))
        new_means = np.linalg.solve(b, rhs[..., None])[..., 0]
        return np.ascontiguousarray(new_means), np.ascontiguousarray(new_covs)


__all__ = ["Forgetting"]
