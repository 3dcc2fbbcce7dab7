"""Option selection: expected free energy (active inference) and the baseline policies."""

# The import order is the registration order of POLICIES: aif, ts, then the count-based ones.
from .active_inference import EFE_TIE_TOLERANCE, ActiveInference, argmin_within_tolerance  # noqa: I001
from .thompson import ThompsonSampling
from .base import POLICIES, Decision, DecisionView, Policy, argmax_random_tie
from .counting import UCB1, EpsilonGreedy, SoftmaxExploration, RandomPolicy, Oracle
from .efe import EFETerms, expected_free_energy, preference_vector

__all__ = [
    "EFE_TIE_TOLERANCE",
    "POLICIES",
    "UCB1",
    "ActiveInference",
    "Decision",
    "DecisionView",
    "EFETerms",
    "EpsilonGreedy",
    "Oracle",
    "Policy",
    "RandomPolicy",
    "SoftmaxExploration",
    "ThompsonSampling",
    "argmax_random_tie",
    "argmin_within_tolerance",
    "expected_free_energy",
    "preference_vector",
]
