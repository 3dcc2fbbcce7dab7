"""Belief updates: the Laplace approximation of softmax likelihoods."""

from .laplace import ConvergenceWarning, LogitPrior, laplace_update, logit_prior

__all__ = ["ConvergenceWarning", "LogitPrior", "laplace_update", "logit_prior"]
