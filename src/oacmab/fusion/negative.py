r"""Negative reports: "site k does not show label f" (docs/math.md, 'Negative reports').

The likelihood of a correct negative report naming the labels :math:`S` (usually one label
``f``) is proportional to :math:`1 - \sum_{f \in S}\mathrm{softmax}_f(z) = \sum_{g \notin S}
\mathrm{softmax}_g(z)`: a sum of positive likelihoods. A Gaussian prior mixand
:math:`w_u \mathcal{N}_u` therefore becomes :math:`F - |S|` mixands, one Laplace posterior per
label :math:`g \notin S` with weight :math:`\propto w_u \mathcal{C}_{u,g}` (the positive
evidence of ``g``); all :math:`M (F - |S|)` Laplace problems are solved in one batch.

The report model behind PSDA for negative reports (what the simulator draws, too):

* a correct report (:math:`\zeta = 1`): the site shows a label :math:`g \sim
  \mathrm{softmax}(z)` in a fresh draw and the reporter names a set :math:`S` of :math:`s`
  labels drawn uniformly from the :math:`\binom{F-1}{s}` sets that do not contain ``g``, so
  :math:`p(S \mid \theta, \zeta=1) = (1 - \sum_{f\in S} \mathrm{softmax}_f) / \binom{F-1}{s}`
  (for one label: :math:`(1 - \mathrm{softmax}_f)/(F-1)`);
* a wrong report (:math:`\zeta = 0`): :math:`S` uniform over the :math:`\binom{F}{s}` sets
  (one label: uniform over the F labels), whatever the site shows.

Both sum to 1 over the sets of size ``s``, so :math:`\gamma_0 \propto FP / \binom{F}{s}` and
:math:`\gamma_1 \propto (1 - FP)\Lambda^- / \binom{F-1}{s}` with the negative evidence
:math:`\Lambda^- = \sum_u w_u \sum_{g \notin S} \mathcal{C}_{u,g}`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._validate import FloatArray, check_labels, check_probability
from ..mixture import GaussianMixture, check_mixture
from ._common import check_context, first_belief, report_labels, solve_one
from .naive import naive_combine
from .psda import psda_combine

__all__ = [
    "check_negative_labels",
    "negative_posterior",
    "negative_update",
    "psda_negative_posterior",
    "psda_negative_update",
]


def check_negative_labels(label: Any, n_labels: int, name: str = "label") -> tuple[int, ...]:
    """The labels a negative report names, sorted: one label ``f`` or a sequence of distinct
    labels, each in ``0..F-1``, not all F of them (a report that the site shows none of the
    labels is impossible: every site shows one)."""
    arr = check_labels(label, n_labels, name)
    named = (int(arr),) if arr.ndim == 0 else tuple(int(v) for v in arr.ravel())
    if arr.ndim > 1:
        raise ValueError(f"{name} must be one label or a flat sequence of labels, got {label!r}")
    if not named:
        raise ValueError(f"{name} must name at least one label, got {label!r}")
    if len(set(named)) != len(named):
        raise ValueError(f"{name} must name distinct labels, got {label!r}")
    if len(named) >= n_labels:
        raise ValueError(
            f"{name} = {label!r} names every label 0..{n_labels - 1}: a negative report must "
            "leave at least one label possible (every site shows one of the F labels)"
        )
    return tuple(sorted(named))


def _validated(
    mixture: Any, x: Any, label: Any
) -> tuple[GaussianMixture, FloatArray, tuple[int, ...], int]:
    mix = check_mixture(mixture)
    ctx, n_labels = check_context(x, mix.dim)
    return mix, ctx, check_negative_labels(label, n_labels), n_labels


def negative_update(mixture: GaussianMixture, x: Any, label: Any) -> GaussianMixture:
    r"""Posterior mixture after a correct negative report "the site of context ``x`` does not
    show ``label``": :math:`p(\theta \mid o \ne f) \propto (1 - \mathrm{softmax}_f(\Theta^T x))
    \sum_u w_u \mathcal{N}_u(\theta)`.

    mixture: M mixands over theta (d = C F); x: context (C,); label: f in 0..F-1, or a
    sequence of distinct labels (the site shows none of them; not all F).
    Returns a mixture of :math:`M (F - |S|)` mixands (fewer if some weights are exactly 0),
    mixand u's labels g in increasing order, with weights :math:`\propto w_u \mathcal{C}_{u,g}`.
    The agent's reducer brings it back under its cap.
    """
    return negative_posterior(mixture, x, label)[0]


def negative_posterior(
    mixture: GaussianMixture, x: Any, label: Any
) -> tuple[GaussianMixture, float]:
    r""":func:`negative_update` and the log negative evidence :math:`\log\Lambda^- =
    \log\sum_u w_u \sum_{g \notin S}\mathcal{C}_{u,g}` (Laplace's estimate of
    :math:`\log E[1 - \sum_{f \in S}\mathrm{softmax}_f]`)."""
    mix, ctx, named, n_labels = _validated(mixture, x, label)
    post = solve_one(mix, ctx, report_labels(named, True, n_labels), n_labels)
    fused = naive_combine(mix.weights[None], *post)
    return first_belief(fused), float(fused.log_evidence[0])


def psda_negative_update(
    mixture: GaussianMixture, x: Any, label: Any, fp_rate: Any
) -> tuple[GaussianMixture, FloatArray]:
    r"""PSDA update by a possibly wrong negative report "the site does not show ``label``".

    A wrong report (probability ``fp_rate``) names labels uniformly, whatever the site shows;
    a correct one follows the model of the module docstring. Returns the mixture
    :math:`\gamma_0 \sum_u w_u \mathcal{N}_u` stacked with :math:`\gamma_1` times the
    :func:`negative_update` posterior (prior mixands first; exact-zero weights dropped, so
    ``fp_rate = 1`` gives the prior and ``fp_rate = 0`` the plain negative update) and
    :math:`[\gamma_0, \gamma_1]`.
    """
    post, gamma, _ = psda_negative_posterior(mixture, x, label, fp_rate)
    return post, gamma


def psda_negative_posterior(
    mixture: GaussianMixture, x: Any, label: Any, fp_rate: Any
) -> tuple[GaussianMixture, FloatArray, float]:
    r""":func:`psda_negative_update` and the report's log evidence
    :math:`\log\big(FP/\binom{F}{s} + (1-FP)\Lambda^-/\binom{F-1}{s}\big)`, ``s = |S|``."""
    mix, ctx, named, n_labels = _validated(mixture, x, label)
    fp = check_probability(fp_rate, "fp_rate")
    post = solve_one(mix, ctx, report_labels(named, True, n_labels), n_labels)
    fused = psda_combine(
        mix.weights[None],
        mix.means[None],
        mix.covs[None],
        *post,
        np.array([fp]),
        n_labels,
        len(named),
    )
    assert fused.gamma is not None
    return first_belief(fused), fused.gamma[0], float(fused.log_evidence[0])
