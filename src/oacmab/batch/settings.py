"""The agent's settings that are not policies, fusion rules or reducers: prior and preference."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validate import FloatArray
from ..component import Component, param
from ..mixture import GaussianMixture
from ..policy.efe import PREFERENCE_EPSILON, preference_vector


@dataclass(frozen=True)
class IsotropicPrior(Component):
    r"""The prior :math:`\mathcal{N}(m\,\mathbf{1}, s I)` of every site's :math:`\theta`.

    The paper does not state its prior; the authors' companion T-RO paper uses
    :math:`m = 0.5`, :math:`s = 5`.
    """

    mean: float = param(0.5, "Prior mean m of every element of Theta_k (companion paper: 0.5).")
    cov_scale: float = param(
        5.0, "Prior covariance s*I of Theta_k (companion paper: s = 5).", gt=0.0
    )

    def mixture(self, dim: int) -> GaussianMixture:
        """The prior as a one-mixand :class:`GaussianMixture` of dimension ``dim = C F``."""
        return GaussianMixture.unchecked(
            np.ones(1), np.full((1, dim), self.mean), self.cov_scale * np.eye(dim)[None]
        )


@dataclass(frozen=True)
class Preference(Component):
    r"""The evolutionary prior :math:`p_{ev}(o)` over labels: ``epsilon`` on every
    :math:`o \ne f_p`, the rest on :math:`f_p` (so it sums to 1)."""

    epsilon: float = param(
        PREFERENCE_EPSILON,
        "p_ev(o) for every o != f_p (paper: 0.01); f_p gets the rest, so it must be < 1/F "
        "(f_p the most preferred).",
        gt=0.0,
        lt=1.0,
    )

    def vector(self, n_labels: int, preferred_label: int) -> FloatArray:
        """:math:`p_{ev}(o)`, shape (F,); a ``ValueError`` if ``epsilon >= 1/F``."""
        return preference_vector(n_labels, preferred_label, self.epsilon)
