"""The online agent that a mission loop embeds, and its prior and preference settings."""

from ..batch import Forgetting, IsotropicPrior, Preference
from .agent import FORMAT, Agent

__all__ = ["FORMAT", "Agent", "Forgetting", "IsotropicPrior", "Preference"]
