"""Analysis of stored results: regret curves, final-regret statistics, claim checks."""

from .inference import (
    HELD_SIGN,
    HELD_SIGNIFICANT,
    NOT_HELD,
    DirectionalTest,
    MixtureBIC,
    claim_verdict,
    dip_test,
    directional_test,
    gaussian_mixture_bic,
    holm,
    holm_family,
)
from .stats import (
    Comparison,
    best_site_fraction,
    bimodality_coefficient,
    compare_final,
    final_regret,
    final_regret_table,
    regret_curves,
    representative_run,
    two_means_split,
)

__all__ = [
    "HELD_SIGN",
    "HELD_SIGNIFICANT",
    "NOT_HELD",
    "Comparison",
    "DirectionalTest",
    "MixtureBIC",
    "best_site_fraction",
    "bimodality_coefficient",
    "claim_verdict",
    "compare_final",
    "dip_test",
    "directional_test",
    "final_regret",
    "final_regret_table",
    "gaussian_mixture_bic",
    "holm",
    "holm_family",
    "regret_curves",
    "representative_run",
    "two_means_split",
]
