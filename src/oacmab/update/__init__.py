"""Belief updates: the Laplace approximation of softmax likelihoods."""

from ..errors import ConvergenceWarning
from .laplace import (
    LogitPrior,
    LogitSolution,
    laplace_batch,
    laplace_update,
    logit_prior,
    solve_logits,
    solve_outcomes,
)
from .result import LaplaceResult, LaplaceStatus

__all__ = [
    "ConvergenceWarning",
    "LaplaceResult",
    "LaplaceStatus",
    "LogitPrior",
    "LogitSolution",
    "laplace_batch",
    "laplace_update",
    "logit_prior",
    "solve_logits",
    "solve_outcomes",
]
