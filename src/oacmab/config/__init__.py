"""Experiment configuration: a TOML file validated by pydantic models derived from components.

:mod:`~oacmab.config.schema` holds the models (generated from the components' parameter
declarations), :func:`load_config` and :func:`config_hash`; :mod:`~oacmab.config.messages`
turns validation errors into one line naming the field; :mod:`~oacmab.config.docs` generates
the docs' config reference and ``oacmab run --help`` from the same models.
"""

from ..errors import ConfigError
from .docs import fields_help, fields_markdown, iter_fields
from .messages import MOVED, FieldError
from .schema import (
    SCENARIO_RESOLVED,
    BeliefSection,
    ChannelSection,
    ExperimentConfig,
    FusionSection,
    PolicySection,
    ReducerSection,
    ScenarioSection,
    component_fields,
    config_hash,
    load_config,
    parse_config,
)

__all__ = [
    "MOVED",
    "SCENARIO_RESOLVED",
    "BeliefSection",
    "ChannelSection",
    "ConfigError",
    "ExperimentConfig",
    "FieldError",
    "FusionSection",
    "PolicySection",
    "ReducerSection",
    "ScenarioSection",
    "component_fields",
    "config_hash",
    "fields_help",
    "fields_markdown",
    "iter_fields",
    "load_config",
    "parse_config",
]
