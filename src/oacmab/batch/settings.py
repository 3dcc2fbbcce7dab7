"""The agent's settings that are not policies, fusion rules or reducers: prior and preference."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validate import FloatArray
from ..component import Component, ParamError, param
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


#: Belief updates: the Laplace approximation (the paper's) or VB-IS (:mod:`oacmab.update.vbis`).
BELIEF_UPDATES = ("laplace", "vbis")
#: What a belief is over: every site its own Theta_k, one Theta shared by all sites, or site
#: Thetas around a common one (Theta_k = Theta_0 + theta_spread E_k).
BELIEF_SHARINGS = ("per-site", "shared", "hierarchical")


@dataclass(frozen=True)
class BeliefModel(Component):
    r"""How the agent's beliefs are updated and what they are over.

    ``sharing = "shared"``: one mixture over one :math:`\Theta` for every site, updated by each
    site's readings and reports with that site's context (so a reading of one site informs
    every other); each site's belief slot holds that same mixture.

    ``sharing = "hierarchical"``: the sites' :math:`\Theta_k = \Theta_0 + s E_k` (s =
    ``theta_spread``, :math:`E_k` standard normal). The agent keeps the shared belief above
    (every reading and report updates it, as an observation of :math:`\Theta_0`) and a belief
    of each site. A site never yet observed is predicted from the shared belief with every
    mixand's covariance inflated by :math:`s^2 I` (the prior of :math:`\Theta_k` given
    :math:`\Theta_0`'s posterior); at its first reading or report that inflated belief
    becomes its own, and from then on only its own data update it. The approximation: the
    shared belief treats each observation as one of :math:`\Theta_0` itself (it ignores the
    spread, so it is more certain of :math:`\Theta_0` than the hierarchical posterior), and
    a site's own belief stops borrowing from the other sites once it is handed off.

    ``update = "vbis"``: every
    mixand's update by VB-IS (:func:`oacmab.update.vbis_update`) with ``vbis_samples`` draws per
    stage from the run's own generator, instead of Laplace.
    """

    update: str = param(
        "laplace",
        "Belief update of a softmax reading: 'laplace' (the paper's) or 'vbis' (variational "
        "Gaussian corrected by importance sampling).",
        choices=BELIEF_UPDATES,
    )
    sharing: str = param(
        "per-site",
        "'per-site': a belief over each site's own Theta_k; 'shared': one belief over one Theta "
        "for all sites, updated by every site's readings with that site's context; "
        "'hierarchical': that shared belief over Theta_0, and each site's own belief, handed "
        "off at its first observation from the shared one with covariances + theta_spread^2 I.",
        choices=BELIEF_SHARINGS,
    )
    theta_spread: float | None = param(
        None,
        "The spread s the agent assumes of Theta_k = Theta_0 + s E_k (sharing = "
        "'hierarchical', required there and only there).",
        gt=0.0,
        optional=True,
    )
    vbis_samples: int = param(
        256, "Draws per stage (VB, IS) of one VB-IS update (update = 'vbis').", ge=2
    )

    def validate(self) -> None:
        hierarchical = self.sharing == "hierarchical"
        if hierarchical and self.theta_spread is None:
            raise ParamError(
                "theta_spread", None, "must be set (> 0) with sharing = 'hierarchical'"
            )
        if not hierarchical and self.theta_spread is not None:
            raise ParamError(
                "theta_spread",
                self.theta_spread,
                f"is only used with sharing = 'hierarchical' (sharing is {self.sharing!r}); "
                "leave it unset",
            )

    def inflation(self, dim: int) -> FloatArray:
        """:math:`s^2 I`, shape (d, d), that a site's prior adds to the shared belief."""
        if self.theta_spread is None:
            raise ValueError("the inflation s^2 I needs theta_spread (sharing = 'hierarchical')")
        return self.theta_spread**2 * np.eye(dim)

    @property
    def shared(self) -> bool:
        """One belief over one Theta in every site's slot (``sharing = "shared"``)."""
        return self.sharing == "shared"

    @property
    def hierarchical(self) -> bool:
        """A shared belief over Theta_0 beside each site's own (``sharing = "hierarchical"``)."""
        return self.sharing == "hierarchical"
