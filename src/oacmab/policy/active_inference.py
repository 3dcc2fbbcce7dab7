"""Active inference: pick the site of least expected free energy (Algorithm 2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import softmax

from .._validate import FloatArray
from ..component import param
from .base import POLICIES, Decision, DecisionView, Policy
from .efe import efe_terms_laplace


@POLICIES.register("aif")
@dataclass(frozen=True)
class ActiveInference(Policy):
    r"""Expected-free-energy option selection. Scores: :math:`\mathrm{EFE}(a_k)` (lower is
    better).

    Attributes
    ----------
    selection
        "argmin" (the paper) picks :math:`\arg\min_k \mathrm{EFE}(a_k)`; "sample" draws
        :math:`q(a) \propto \exp(-\gamma\,\mathrm{EFE}(a))` (the authors' companion paper).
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
            return self._decision(int(np.argmin(efe)), efe)
        return self._decision(int(rng.choice(efe.shape[0], p=softmax(-self.gamma * efe))), efe)
