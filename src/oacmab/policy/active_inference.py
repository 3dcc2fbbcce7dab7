"""Active inference: pick the site of least expected free energy (Algorithm 2)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.special import softmax

from .base import DecisionView
from .efe import efe_terms_laplace


@dataclass(frozen=True)
class ActiveInference:
    r"""Expected-free-energy option selection.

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

    selection: Literal["argmin", "sample"] = "argmin"
    gamma: float = 30.0
    renormalize: bool = False
    name: str = "aif"

    def __post_init__(self) -> None:
        if self.selection not in ("argmin", "sample"):
            raise ValueError(f"selection must be 'argmin' or 'sample', got {self.selection!r}")
        if not np.isfinite(self.gamma) or self.gamma <= 0:
            raise ValueError(f"gamma must be a positive number, got {self.gamma!r}")

    def efe(self, view: DecisionView) -> np.ndarray:
        """EFE of every site, shape (K,)."""
        return efe_terms_laplace(
            view.beliefs, view.contexts, view.preference, renormalize=self.renormalize
        ).efe

    def select(self, rng: np.random.Generator, view: DecisionView) -> int:
        efe = self.efe(view)
        if self.selection == "argmin":
            return int(np.argmin(efe))
        return int(rng.choice(efe.shape[0], p=softmax(-self.gamma * efe)))
