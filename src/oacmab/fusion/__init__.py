"""Fusion of observations into mixture beliefs: naive Bayes and PSDA (Algorithm 1)."""

from .naive import naive_update
from .psda import association_probabilities, psda_update

__all__ = ["association_probabilities", "naive_update", "psda_update"]
