"""Figures of the paper's Sec. IV, drawn from stored results (matplotlib, Agg backend)."""

from .figures import (
    FIGURE_FORMATS,
    plot_asymptotic,
    plot_final_histogram,
    plot_human_benefit,
    plot_posterior_transitions,
    plot_site_transitions,
    plot_varying_fp,
    save_figure,
)

__all__ = [
    "FIGURE_FORMATS",
    "plot_asymptotic",
    "plot_final_histogram",
    "plot_human_benefit",
    "plot_posterior_transitions",
    "plot_site_transitions",
    "plot_varying_fp",
    "save_figure",
]
