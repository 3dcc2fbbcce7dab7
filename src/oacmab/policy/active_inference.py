"""Active inference: pick the site of least expected free energy (Algorithm 2)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.special import softmax

from .._validate import FloatArray
from ..component import param
from .base import POLICIES, Decision, DecisionView, Policy
from .efe import efe_terms_laplace

#: EFEs closer than this (relative to 1 + |EFE|) are ties: the Newton solves behind them are
#: accurate to about 1e-12, so smaller differences are rounding, not information.
EFE_TIE_TOLERANCE = 1e-9


def argmin_within_tolerance(efe: FloatArray, tol: float = EFE_TIE_TOLERANCE) -> Any:
    """The lowest index whose EFE is within ``tol * (1 + |min|)`` of the minimum; efe (K,)
    gives an int, efe (R, K) an int array (R,), one per row.

    Sites with identical beliefs and contexts (unvisited sites sharing a context) have equal
    EFEs up to rounding; which of them the solver's rounding makes smallest depends on how the
    batch was laid out, so a plain ``argmin`` would break such ties arbitrarily. Ties go to the
    lowest index, as ``argmin`` does for exact ties.
    """
    values = np.asarray(efe)
    best = values.min(axis=-1, keepdims=True)
    within = values <= best + tol * (1.0 + np.abs(best))
    first = np.argmax(within, axis=-1)  # the first True of each row
    return int(first) if values.ndim == 1 else first


@POLICIES.register("aif")
@dataclass(frozen=True)
class ActiveInference(Policy):
    r"""Expected-free-energy option selection. Scores: :math:`\mathrm{EFE}(a_k)` (lower is
    better).

    Attributes
    ----------
    selection
        "argmin" (the paper) picks :math:`\arg\min_k \mathrm{EFE}(a_k)` (EFEs within
        :data:`EFE_TIE_TOLERANCE` of the minimum are ties, which go to the lowest index);
        "sample" draws :math:`q(a) \propto \exp(-\gamma\,\mathrm{EFE}(a))` (the authors'
        companion paper).
    gamma
        :math:`\gamma`, the precision of the "sample" rule (default 30).
    renormalize
        renormalise :math:`q(o)` over o (default False: the paper's eq. qo).
    """

    selection: str = param(
        "argmin",
        "'argmin' picks argmin EFE (paper); 'sample' draws q(a) ~ exp(-gamma EFE) "
        "(companion paper).",
        choices=("argmin", "sample"),
    )
    gamma: float = param(30.0, "Precision gamma of q(a) ~ exp(-gamma EFE) for 'sample'.", gt=0.0)
    renormalize: bool = param(
        False,
        "Renormalise q(o) over o in the EFE (Laplace evidences need not sum to 1); the paper "
        "does not.",
    )

    score_name = "efe"
    lower_is_better = True

    def efe(self, view: DecisionView) -> FloatArray:
        """EFE of every site, shape (K,)."""
        return efe_terms_laplace(
            view.beliefs, view.contexts, view.preference, renormalize=self.renormalize
        ).efe

    def decide(self, rng: np.random.Generator, view: DecisionView) -> Decision:
        efe = self.efe(view)
        if self.selection == "argmin":
            return self._decision(argmin_within_tolerance(efe), efe)
        return self._decision(int(rng.choice(efe.shape[0], p=softmax(-self.gamma * efe))), efe)
