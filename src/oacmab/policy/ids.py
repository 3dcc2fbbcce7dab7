r"""Information-directed sampling (Russo and Van Roy 2014, 2018) on the mixture beliefs.

The variant is the original one: the information gain of site k is the mutual information
:math:`g_k = I(A^*; Y_k)` between the identity of the best site :math:`A^*` and the label
:math:`Y_k` a reading of site k would show; the expected regret is
:math:`\Delta_k = E[\max_j \psi_j] - E[\psi_k]`; the policy is the distribution :math:`\pi`
over sites minimising the information ratio :math:`(\pi^T\Delta)^2 / \pi^T g`, which is
supported on at most two sites (their Prop. 6): every pair (i, j) with its best mixing
probability in closed form (:func:`pair_ratio`), the pair of least ratio (ties to the lowest
index pair), and one uniform draw picks i or j.

The expectations are Monte Carlo over ``n_samples`` joint posterior draws (the sample-based
IDS of Russo and Van Roy, Sec. 6): for every site a mixand :math:`u \sim w` and logits
:math:`z \sim \mathcal{N}(A\mu_u, A\Sigma_u A^T)`, exactly as :class:`~oacmab.policy.
ThompsonSampling` draws one; each draw s gives label distributions :math:`p^{(s)}_k =
\mathrm{softmax}(z)` and :math:`A^{*(s)} = \arg\max_k p^{(s)}_{k f_p}`. Then with
:math:`\alpha_a` the share of draws with :math:`A^* = a`,
:math:`g_k = \sum_a \alpha_a\,\mathrm{KL}(\bar p_k^{(a)} \,\|\, \bar p_k)`, the mean of
:math:`p_k` over the draws with :math:`A^* = a` against the mean over all draws.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .._validate import FloatArray, IntArray
from ..component import param
from ..update.laplace import logit_prior
from .base import POLICIES, BatchView, Policy, best_sites

#: Information gains below this are none (a site whose reading cannot tell the best site).
_TINY = 1e-300


def label_draws(rngs: Sequence[np.random.Generator], view: BatchView, n_samples: int) -> FloatArray:
    """``n_samples`` joint posterior draws of every site's label distribution, (R, S, K, F):
    run r draws S x K uniforms (the mixands), then S x K x F standard normals."""
    beliefs = view.beliefs
    n_runs, n_sites = beliefs.shape
    n_labels = view.preference.shape[1]
    prior = logit_prior(
        beliefs.means, beliefs.covs, view.contexts[:, :, None, :], n_labels
    )  # every mixand: m0 (R, K, M, F), s0 (R, K, M, F, F)
    s0 = np.where(prior.degenerate[..., None, None], np.eye(n_labels), prior.s0)
    chol = np.where(prior.degenerate[..., None, None], 0.0, np.linalg.cholesky(s0))
    cdf = np.cumsum(beliefs.weights, axis=-1)  # (R, K, M)
    out = np.empty((n_runs, n_samples, n_sites, n_labels))
    sites = np.arange(n_sites)
    for r, rng in enumerate(rngs):
        u = rng.random((n_samples, n_sites)) * cdf[r, :, -1]
        eps = rng.standard_normal((n_samples, n_sites, n_labels))
        comp = np.minimum((u[..., None] >= cdf[r]).sum(axis=-1), beliefs.n_mix[r] - 1)
        z = prior.m0[r][sites, comp] + np.einsum("skij,skj->ski", chol[r][sites, comp], eps)
        z -= z.max(axis=-1, keepdims=True)
        p = np.exp(z)
        out[r] = p / p.sum(axis=-1, keepdims=True)
    return out


def regret_and_gain(draws: FloatArray, preferred: IntArray) -> tuple[FloatArray, FloatArray]:
    r"""(:math:`\Delta`, g), each (R, K), from draws (R, S, K, F) of the label distributions
    and the preferred labels (R,) (module docstring)."""
    n_runs, _, n_sites, _ = draws.shape
    psi = draws[np.arange(n_runs), :, :, preferred]  # (R, S, K)
    best = np.argmax(psi, axis=2)  # (R, S)
    onehot = np.eye(n_sites)[best]  # (R, S, K)
    alpha = onehot.mean(axis=1)  # (R, K): P(A* = a)
    regret = np.take_along_axis(psi, best[..., None], axis=2)[..., 0].mean(axis=1)[
        :, None
    ] - psi.mean(axis=1)
    mean = draws.mean(axis=1)  # (R, K, F)
    # only the sites a that are the best in some draw have alpha_a > 0: the sum over a runs
    # over those A <= min(K, R S) candidates, so the cost is O(S A K F), not O(S K^2 F)
    cand = np.flatnonzero(alpha.any(axis=0))  # (A,)
    won = onehot[:, :, cand]  # (R, S, A)
    given = (
        np.einsum("rsa,rskf->rakf", won, draws) / np.maximum(won.sum(axis=1), 1.0)[:, :, None, None]
    )  # (R, A, K, F)
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(given > 0, given * np.log(given / mean[:, None]), 0.0)
    gain = np.einsum("ra,rak->rk", alpha[:, cand], terms.sum(axis=-1))
    return np.maximum(regret, 0.0), np.maximum(gain, 0.0)


def pair_ratio(
    d_i: FloatArray, d_j: FloatArray, g_i: FloatArray, g_j: FloatArray
) -> tuple[FloatArray, FloatArray]:
    r"""The least information ratio :math:`((q d_i + (1-q) d_j)^2 / (q g_i + (1-q) g_j))`
    over :math:`q \in [0, 1]` and its q, elementwise: the stationary point
    :math:`q^* = (b d_j - 2 a g_j) / (a b)` (a = d_i - d_j, b = g_i - g_j) clipped to
    [0, 1], compared with the ends. A zero regret has ratio 0; a positive regret with no
    information, :math:`+\infty`."""

    def ratio(q: FloatArray) -> FloatArray:
        d = q * d_i + (1.0 - q) * d_j
        g = q * g_i + (1.0 - q) * g_j
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(d <= 0.0, 0.0, np.where(g > _TINY, d * d / g, np.inf))

    a, b = d_i - d_j, g_i - g_j
    with np.errstate(divide="ignore", invalid="ignore"):
        star = np.clip(np.where(a * b != 0.0, (b * d_j - 2.0 * a * g_j) / (a * b), 0.0), 0, 1)
    cands = np.stack([np.zeros_like(star), np.ones_like(star), star])
    values = np.stack([ratio(q) for q in cands])
    pick = np.argmin(values, axis=0)
    return np.take_along_axis(values, pick[None], 0)[0], np.take_along_axis(cands, pick[None], 0)[0]


@POLICIES.register("ids")
@dataclass(frozen=True)
class InformationDirected(Policy):
    r"""Information-directed sampling (module docstring): the two-site distribution of least
    information ratio :math:`(\pi^T\Delta)^2/\pi^T g`, estimated from ``n_samples`` posterior
    draws of the mixture beliefs; run r draws S x K uniforms, S x K x F normals, then one
    uniform to pick between the pair.

    Scores: the information ratio :math:`\Delta_k^2 / g_k` of each site alone (lower is
    better).
    """

    n_samples: int = param(
        200, "S: posterior draws per decision for the regret and information gain.", ge=2
    )

    score_name = "information_ratio"
    lower_is_better = True

    def decide_batch(
        self, rngs: Sequence[np.random.Generator], view: BatchView
    ) -> tuple[IntArray, FloatArray]:
        draws = label_draws(rngs, view, self.n_samples)
        regret, gain = regret_and_gain(draws, view.preferred_label)
        single, _ = pair_ratio(regret, regret, gain, gain)
        pair, q = pair_ratio(
            regret[:, :, None], regret[:, None, :], gain[:, :, None], gain[:, None, :]
        )  # (R, K, K): i, j
        n_runs, n_sites = regret.shape
        flat = pair.reshape(n_runs, -1)
        finite = np.where(np.isfinite(flat), flat, np.finfo(float).max)
        which = np.argmax(best_sites(finite, lower_is_better=True), axis=1)
        i, j = np.divmod(which, n_sites)
        q_best = q.reshape(n_runs, -1)[np.arange(n_runs), which]
        pick_i = np.array([rng.random() for rng in rngs]) < q_best
        return np.asarray(np.where(pick_i, i, j), dtype=np.int64), single
