r"""How far an agent's beliefs are from the truth: the estimation error of its last step.

With one context per site the labels see :math:`\Theta_k` only through the logits
:math:`z = \Theta_k^\top x_k`, so the parameters themselves are not identified (the posterior
study's floor) and an error in :math:`\Theta` space would mostly measure the prior. What the
beliefs can learn, and what every decision uses, is the label distribution at the site's
context. The primary measure is therefore the **total-variation distance** between the
belief's posterior-predictive label distribution and the true label probabilities
:math:`\psi_{k,\cdot} = \mathrm{softmax}(\Theta_k^\top x_k)`,

.. math::
    \mathrm{TV}_k = \tfrac12 \sum_o |q_k(o) - p_k(o)|, \qquad
    \mathrm{error} = \frac1K \sum_k \mathrm{TV}_k,

averaged over the K sites. TV is bounded in [0, 1], symmetric, finite when a true
probability is near zero (a KL divergence is not), and it is the largest error the belief
makes in the probability of any set of labels, so it covers the preferred label and the
others alike. The second measure is the preferred label's absolute error
:math:`|q_k(f_p) - \psi_k|`, averaged over the sites: the quantity the regret depends on.

:math:`q_k(o)` is the agent's own predictive, the one its expected free energy uses
(:func:`oacmab.policy.efe.mixand_outcome_terms`): :math:`q_k(o) = \sum_u w_u
\mathcal{C}_u(o)` with :math:`\mathcal{C}_u(o)` the Laplace evidence of mixand u, renormalised
over the F labels. It is deterministic (no draw from any generator), so recording it changes
no simulation stream. The beliefs are the Laplace/mixture beliefs the core keeps for every
agent; a count-based policy (``dts``, ``klucb``, ...) decides on its own counts, which this
does not measure.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from .._validate import FloatArray
from ..mixture import GaussianMixture
from ..policy.efe import mixand_outcome_terms
from .simulate import SimResult

#: The columns of an estimates table, after the agent: the step of the beliefs, the mean
#: predictive TV distance and the mean absolute error of the preferred label's probability.
ESTIMATE_COLUMNS = ["agent", "t", "predictive_tv", "preferred_error"]


def predictive_label_probs(
    beliefs: Sequence[GaussianMixture], contexts: FloatArray, n_labels: int
) -> FloatArray:
    r"""The posterior-predictive label distribution :math:`q_k(o)` of K site beliefs, (K, F).

    beliefs : K mixtures over the flat :math:`\Theta_k` (d = C F, row-major); contexts (K, C).
    Every mixand's Laplace evidence of every label, weighted by the mixture weights and
    renormalised over the labels (the Laplace evidences sum to about 1)."""
    log_w, log_c, _ = mixand_outcome_terms(beliefs, np.asarray(contexts, dtype=float), n_labels)
    q = np.exp(log_w[:, :, None] + log_c).sum(axis=1)  # (K, F); pads have log weight -inf
    return np.asarray(q / q.sum(axis=1, keepdims=True))


def estimate_errors(
    beliefs: Sequence[GaussianMixture],
    contexts: FloatArray,
    label_probs: FloatArray,
    preferred_label: int,
) -> tuple[float, float]:
    """(mean over the K sites of the predictive TV distance, mean over the sites of the
    preferred label's absolute error) of K site beliefs against the true ``label_probs``
    (K, F); contexts (K, C). See the module docstring."""
    truth = np.asarray(label_probs, dtype=float)
    q = predictive_label_probs(beliefs, contexts, truth.shape[1])
    tv = 0.5 * np.abs(q - truth).sum(axis=1)
    pref = np.abs(q[:, preferred_label] - truth[:, preferred_label])
    return float(tv.mean()), float(pref.mean())


def estimates_table(result: SimResult, t: int) -> pd.DataFrame:
    """One row per agent of ``result``: its estimation errors after step ``t`` against the
    sites, contexts and preferred label in force at t (columns :data:`ESTIMATE_COLUMNS`).
    ``result`` must hold the beliefs of step t (``simulate(..., record_beliefs=[t])``)."""
    if result.timeline is None:
        raise ValueError("the result has no timeline (not made by simulate)")
    timeline = result.timeline
    probs, contexts = timeline.label_probs(t), timeline.contexts(t)
    preferred = int(timeline.preferred[t])
    rows = []
    for agent, by_t in result.beliefs.items():
        if t not in by_t:
            raise ValueError(f"the result holds no beliefs of step {t} (record_beliefs)")
        tv, pref = estimate_errors(by_t[t], contexts, probs, preferred)
        rows.append((agent, t, tv, pref))
    return pd.DataFrame.from_records(rows, columns=ESTIMATE_COLUMNS).astype(
        {"t": "int64", "predictive_tv": "float64", "preferred_error": "float64"}
    )
