"""Option selection: expected free energy (active inference) and the baseline policies."""

from .efe import EFETerms, expected_free_energy, preference_vector

__all__ = ["EFETerms", "expected_free_energy", "preference_vector"]
