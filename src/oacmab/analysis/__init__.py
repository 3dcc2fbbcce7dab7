"""Analysis of stored results: regret curves, final-regret statistics, claim checks."""

from .stats import (
    Comparison,
    bimodality_coefficient,
    compare_final,
    final_regret,
    final_regret_table,
    regret_curves,
    two_means_split,
)

__all__ = [
    "Comparison",
    "bimodality_coefficient",
    "compare_final",
    "final_regret",
    "final_regret_table",
    "regret_curves",
    "two_means_split",
]
