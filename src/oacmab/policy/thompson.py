"""Thompson sampling over Gaussian-mixture beliefs."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import softmax

from .base import DecisionView, argmax_random_tie


@dataclass(frozen=True)
class ThompsonSampling:
    r"""For every site draw a mixand :math:`u \sim w`, then :math:`\theta \sim \mathcal{N}(\mu_u,
    \Sigma_u)`, and pick the site of largest :math:`\psi = \mathrm{softmax}(\Theta^T x)_{f_p}`."""

    name: str = "ts"

    def sample_psi(self, rng: np.random.Generator, view: DecisionView) -> np.ndarray:
        """One posterior draw of :math:`\\psi_k` for every site, shape (K,)."""
        n_ctx = view.contexts.shape[1]
        out = np.empty(view.n_sites)
        for k, belief in enumerate(view.beliefs):
            theta = belief.sample(rng, 1)[0].reshape(n_ctx, -1)
            out[k] = softmax(theta.T @ view.contexts[k])[view.preferred_label]
        return out

    def select(self, rng: np.random.Generator, view: DecisionView) -> int:
        return argmax_random_tie(rng, self.sample_psi(rng, view))
