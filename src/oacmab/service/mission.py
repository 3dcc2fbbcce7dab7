"""The mission file (TOML): sites, labels, prior, policy and fusion of one mission.

Example (``examples/mission.toml``)::

    name = "europa-demo"
    labels = ["salts", "organics", "ice", "rock"]
    preferred_label = "salts"          # a label name or its index
    seed = 7
    x_common = [1.0, 0.0, 1.0]         # x_c, length C

    [[sites]]
    name = "ridge"
    x = [0.0, 1.0, 0.0]                # x_k, length C

    [prior]                            # N(mean * 1, cov_scale * I) for every site
    mean = 0.5
    cov_scale = 5.0

    [policy]
    name = "aif"                       # aif, ts, ucb, egreedy, softmax, random
    [policy.params]                    # the policy's own parameters (optional)

    [fusion]
    name = "psda"                      # none, naive, psda
    fp_rate = 0.2                      # the assumed FP of the scientists' reports

    [reduction]
    name = "runnalls"                  # runnalls, salmond
    max_components = 10

    [reporters.ana]                    # optional: the scientists (token users) as reporters,
    name = "learned"                   # each with a given FP ("given", params.fp_rate) or
                                       # one learned online ("learned", params a, b, quantile)

Every field is validated once, here; a mistake raises :class:`~oacmab.errors.ConfigError`
naming the field (``sites[2].x: ...``).
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    create_model,
    field_validator,
    model_validator,
)

from ..agent import IsotropicPrior, Preference
from ..config.schema import component_fields
from ..errors import ConfigError
from ..fusion import FUSIONS, PSDA
from ..policy import POLICIES
from ..reduction import REDUCERS, Runnalls

__all__ = ["MissionSpec", "load_mission", "parse_mission"]

_NAME = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Site(_Strict):
    name: str = Field(min_length=1, max_length=64)
    x: list[float] = Field(min_length=1)


# The sections' fields, defaults and bounds come from the components' own declarations
# (oacmab.component.param), and the names from the registries: nothing is declared twice.
Prior = create_model(
    "Prior",
    __base__=_Strict,
    __doc__="``[prior]``: the isotropic prior of every site (IsotropicPrior).",
    **component_fields(IsotropicPrior),
)


class PolicySection(_Strict):
    name: Literal[tuple(n for n in POLICIES.names() if n != "oracle")] = POLICIES.names()[0]
    params: dict[str, Any] = Field(default_factory=dict)


FusionSection = create_model(
    "FusionSection",
    __base__=_Strict,
    __doc__="``[fusion]``: the fusion rule of the scientists' reports and its assumed FP.",
    name=(Literal[FUSIONS.names()], "psda"),
    **component_fields(PSDA),
)
ReductionSection = create_model(
    "ReductionSection",
    __base__=_Strict,
    __doc__="``[reduction]``: the mixture reducer.",
    name=(Literal[REDUCERS.names()], REDUCERS.names()[0]),
    **component_fields(Runnalls),
)
_PREFERENCE = dict(component_fields(Preference))["epsilon"]


class ReporterSection(_Strict):
    name: Literal["given", "learned"] = "given"
    params: dict[str, Any] = Field(default_factory=dict)


class MissionSpec(_Strict):
    """A validated mission (what the database stores, as JSON)."""

    name: str = Field(pattern=_NAME)
    labels: list[str] = Field(min_length=2, max_length=64)
    preferred_label: int | str = 0
    seed: int = Field(default=0, ge=0)
    x_common: list[float] = Field(min_length=1, max_length=64)
    sites: list[Site] = Field(min_length=2, max_length=256)
    prior: Prior = Field(default_factory=Prior)
    policy: PolicySection = Field(default_factory=PolicySection)
    fusion: FusionSection = Field(default_factory=FusionSection)
    reduction: ReductionSection = Field(default_factory=ReductionSection)
    preference_epsilon: float = _PREFERENCE[1]
    reporters: dict[str, ReporterSection] = Field(default_factory=dict)

    @field_validator("labels")
    @classmethod
    def _distinct_labels(cls, v: list[str]) -> list[str]:
        if len(set(v)) != len(v) or any(not s for s in v):
            raise ValueError("labels must be distinct, non-empty names")
        return v

    @model_validator(mode="after")
    def _shapes(self) -> MissionSpec:
        c = len(self.x_common)
        for k, s in enumerate(self.sites):
            if len(s.x) != c:
                raise ValueError(
                    f"sites[{k}].x: must have length C = {c} (x_common), got {len(s.x)}"
                )
        names = [s.name for s in self.sites]
        if len(set(names)) != len(names):
            raise ValueError("sites[].name: must be distinct")
        values = [*self.x_common, *(v for s in self.sites for v in s.x)]
        values += [self.prior.mean, self.prior.cov_scale]
        if not all(math.isfinite(v) for v in values):
            raise ValueError("x_common: x_common, sites[].x and prior must be finite numbers")
        fp = self.preferred_label
        if isinstance(fp, str) and fp not in self.labels:
            raise ValueError(f"preferred_label: {fp!r} is not one of labels {self.labels}")
        if isinstance(fp, int) and not 0 <= fp < len(self.labels):
            raise ValueError(f"preferred_label: must be in 0..{len(self.labels) - 1}, got {fp}")
        if self.preference_epsilon >= 1 / len(self.labels):
            raise ValueError(f"preference_epsilon: must be < 1/F = {1 / len(self.labels):.4g}")
        return self

    # ------------------------------------------------------------------ derived values
    @property
    def n_sites(self) -> int:
        return len(self.sites)

    @property
    def n_labels(self) -> int:
        return len(self.labels)

    @property
    def n_context(self) -> int:
        return len(self.x_common)

    @property
    def preferred_index(self) -> int:
        fp = self.preferred_label
        return self.labels.index(fp) if isinstance(fp, str) else int(fp)

    @property
    def contexts(self) -> list[list[float]]:
        """:math:`x_c + x_k` of every site, (K, C) as lists."""
        return [[a + b for a, b in zip(self.x_common, s.x, strict=True)] for s in self.sites]

    def to_json(self) -> str:
        return json.dumps(self.model_dump(mode="json"), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> MissionSpec:
        return cls.model_validate_json(text)


def _field(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "mission"


def parse_mission(data: dict[str, Any], source: str = "mission") -> MissionSpec:
    """Validate a parsed mission table; :class:`ConfigError` names the first bad field."""
    try:
        spec = MissionSpec.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        msg = str(err["msg"]).removeprefix("Value error, ")
        loc = tuple(err["loc"])
        where = f"{_field(loc)}: " if loc else ""  # a model check names its field itself
        raise ConfigError(f"{source}: {where}{msg}") from None
    # the policy's own parameters are checked by the library's policy component
    from .engine import make_policy, make_reporters

    try:
        make_policy(spec)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{source}: policy.params: {exc}") from None
    for user in spec.reporters:
        try:
            make_reporters(spec, only=user)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{source}: reporters.{user}: {exc}") from None
    return spec


def load_mission(path: str | Path) -> MissionSpec:
    """Read and validate a mission file."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such mission file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: cannot read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    return parse_mission(data, str(p))
