"""Option selection: expected free energy (active inference) and the baseline policies."""

from .active_inference import ActiveInference
from .base import DecisionView, Policy
from .counting import UCB1, EpsilonGreedy, Oracle, RandomPolicy, SoftmaxExploration
from .efe import EFETerms, expected_free_energy, preference_vector
from .thompson import ThompsonSampling

__all__ = [
    "UCB1",
    "ActiveInference",
    "DecisionView",
    "EFETerms",
    "EpsilonGreedy",
    "Oracle",
    "Policy",
    "RandomPolicy",
    "SoftmaxExploration",
    "ThompsonSampling",
    "expected_free_energy",
    "preference_vector",
]
