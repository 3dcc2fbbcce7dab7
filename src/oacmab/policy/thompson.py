"""Thompson sampling over Gaussian-mixture beliefs."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..update.laplace import logit_prior
from .base import POLICIES, Decision, DecisionView, Policy, argmax_random_tie
from .efe import _stack


@POLICIES.register("ts")
@dataclass(frozen=True)
class ThompsonSampling(Policy):
    r"""For every site draw a mixand :math:`u \sim w`, then :math:`\theta \sim \mathcal{N}(\mu_u,
    \Sigma_u)`, and pick the site of largest :math:`\psi = \mathrm{softmax}(\Theta^T x)_{f_p}`.

    :math:`\psi` depends on :math:`\theta` only through the logits :math:`z = A\theta`, so the
    draw is made exactly in logit space, :math:`z \sim \mathcal{N}(A\mu_u, A\Sigma_u A^T)`
    (F-dimensional), for all sites at once. Scores: the drawn :math:`\psi_k`.
    """

    score_name = "psi_sample"

    def sample_psi(self, rng: np.random.Generator, view: DecisionView) -> np.ndarray:
        """One posterior draw of :math:`\\psi_k` for every site, shape (K,)."""
        log_w, means, covs = _stack(view.beliefs)  # (K, M), (K, M, d), (K, M, d, d)
        n_sites, n_mix = log_w.shape
        n_labels = view.preference.shape[0]
        cdf = np.cumsum(np.exp(log_w), axis=1)
        u = rng.random(n_sites) * cdf[:, -1]
        comp = np.minimum((u[:, None] >= cdf).sum(axis=1), n_mix - 1)  # (K,)
        rows = np.arange(n_sites)
        prior = logit_prior(means[rows, comp], covs[rows, comp], view.contexts, n_labels)
        s0 = np.where(prior.degenerate[:, None, None], np.eye(n_labels), prior.s0)
        chol = np.linalg.cholesky(s0)
        eps = rng.standard_normal((n_sites, n_labels))
        z = prior.m0 + np.where(prior.degenerate[:, None], 0.0, np.einsum("kij,kj->ki", chol, eps))
        z = z - z.max(axis=1, keepdims=True)
        p = np.exp(z)
        return np.asarray(p[:, view.preferred_label] / p.sum(axis=1))

    def decide(self, rng: np.random.Generator, view: DecisionView) -> Decision:
        psi = self.sample_psi(rng, view)
        return self._decision(argmax_random_tie(rng, psi), psi)
