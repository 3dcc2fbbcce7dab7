"""Fusion of observations into mixture beliefs: naive Bayes and PSDA (Algorithm 1).

The rules as components (:data:`FUSIONS`: ``none``, ``naive``, ``psda``) and as plain
functions (:func:`naive_update`, :func:`psda_update`).
"""

from .naive import naive_posterior, naive_update
from .psda import association_probabilities, psda_posterior, psda_update
from .rules import FUSIONS, PSDA, Fusion, FusionInfo, NaiveFusion, NoFusion

__all__ = [
    "FUSIONS",
    "PSDA",
    "Fusion",
    "FusionInfo",
    "NaiveFusion",
    "NoFusion",
    "association_probabilities",
    "naive_posterior",
    "naive_update",
    "psda_posterior",
    "psda_update",
]
