"""The online agent that a mission loop embeds."""

from .agent import FUSIONS, POLICIES, REDUCTIONS, Agent, default_prior

__all__ = ["FUSIONS", "POLICIES", "REDUCTIONS", "Agent", "default_prior"]
