"""The online agent that a mission loop embeds, and its prior and preference settings."""

from .agent import FORMAT, Agent
from .forgetting import Forgetting
from .settings import IsotropicPrior, Preference

__all__ = ["FORMAT", "Agent", "Forgetting", "IsotropicPrior", "Preference"]
