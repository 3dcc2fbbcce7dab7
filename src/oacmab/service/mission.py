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
    name = "learned"                   # each with a given FP ("given", params.fp_rate), one
                                       # learned online ("learned", params a, b, quantile) or
                                       # refitted by EM over its reports ("em", params a, b)

    [belief]                           # optional: what the beliefs are over and their update
    sharing = "per-site"               # per-site: each site its own Theta_k; shared: one Theta
    update = "laplace"                 # laplace, or vbis (VB-IS, vbis_samples draws a stage)

Every field is validated once, here; a mistake raises :class:`~oacmab.errors.ConfigError`
naming the field (``sites[2].x: ...``). The component sections are not declared here: the
parameters of ``[policy]``, ``[fusion]``, ``[reduction]`` and ``[reporters.*]`` are validated
by the models the sweep config's schema builder derives from the registered components
(:func:`oacmab.config.schema.registry_section`), and ``[prior]`` and ``[belief]`` by the models
it derives from :class:`~oacmab.agent.IsotropicPrior` and :class:`~oacmab.batch.BeliefModel`
(the sweep config's ``belief.prior_*``, ``belief.update``, ``belief.sharing``,
``belief.vbis_samples``), so a default, bound or doc exists once, on the component. A
validated mission is an :class:`~oacmab.sim.AgentSpec` (:meth:`MissionSpec.agent_spec`) plus
its sites and declared reporters.
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar, Literal, TypeVar

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    create_model,
    field_validator,
    model_validator,
)

from ..agent import Agent, IsotropicPrior, Preference
from ..batch import BeliefModel
from ..component import ParamError
from ..config.messages import FieldError, format_validation_error
from ..config.schema import SCENARIO_RESOLVED, component_fields, registry_section
from ..errors import ConfigError
from ..fusion import FUSIONS, PSDA, REPORTERS, Reporter
from ..policy import POLICIES
from ..reduction import REDUCERS
from ..runner.resources import MISSION_MEMORY_MAX, belief_bytes, format_bytes, vbis_bytes
from ..sim.simulate import update_seed
from ..sim.specs import AgentSpec

__all__ = ["MissionSpec", "load_mission", "load_stored", "parse_mission"]

_NAME = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"
_T = TypeVar("_T")


class _Strict(BaseModel):
    # strict as the sweep config: true is not a label index, "1" is not a number
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class Site(_Strict):
    name: str = Field(min_length=1, max_length=64)
    x: list[float] = Field(min_length=1)


def _field(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _params(models: Any, name: Any, params: Any, table: str | None) -> BaseModel | None:
    """The parameters ``params`` of component ``name`` validated by its model in ``models``
    (a section of :func:`registry_section`: one model per registered component, built by the
    sweep config's schema builder from the components' declarations), or None for an
    unknown name (left to the section's ``name`` field). An error is a :class:`FieldError`
    naming the sub-table ``table`` (in the sweep config's words: ``c = -1.0: must be >=
    0``), or, with ``table`` None (parameters beside ``name``), the parameter itself."""
    field = models.model_fields.get(name) if isinstance(name, str) else None
    if field is None:
        return None
    model = field.annotation
    if table is not None and not isinstance(params, dict):
        raise FieldError(table, params, "must be a table")
    try:
        return model.model_validate(params)
    except ValidationError as exc:
        err = exc.errors()[0]
        if table is not None:
            what = format_validation_error(exc, model).removeprefix("config error: ")
            raise FieldError(table, params, what) from None
        raise FieldError(_field(tuple(err["loc"])), err.get("input"), str(err["msg"])) from None


class _ComponentSection(_Strict):
    """A section naming a registered component (``name``) and its parameters, validated by
    the component's model in :attr:`component_models`: in ``params``, kept as given (the
    unset ones take the component's defaults when it is built), or, with :attr:`flat`,
    beside ``name`` and the section's own fields (extra fields, stored with their
    defaults)."""

    component_models: ClassVar[Any]
    flat: ClassVar[bool] = False

    @model_validator(mode="before")
    @classmethod
    def _check_params(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        data = {"name": cls.model_fields["name"].default, **data}
        if not cls.flat:
            params = _params(cls.component_models, data["name"], data.get("params", {}), "params")
            return (
                data
                if params is None
                else {**data, "params": params.model_dump(exclude_unset=True)}
            )
        own = {k: v for k, v in data.items() if k in cls.model_fields}
        rest = {k: v for k, v in data.items() if k not in own}
        params = _params(cls.component_models, data["name"], rest, None)
        return data if params is None else {**own, **params.model_dump()}


class _FlatSection(_ComponentSection):
    model_config = ConfigDict(extra="allow", frozen=True)
    flat: ClassVar[bool] = True

    @property
    def params(self) -> dict[str, Any]:
        """The component's parameters (every one, defaults filled in)."""
        return dict(self.model_extra or {})


class PolicySection(_ComponentSection):
    """``[policy]``: the policy's name and its own parameters (``[policy.params]``)."""

    component_models: ClassVar[Any] = registry_section("policy", POLICIES)
    name: Literal[tuple(n for n in POLICIES.names() if n != "oracle")] = POLICIES.names()[0]
    params: dict[str, Any] = Field(default_factory=dict)


class ReporterSection(_ComponentSection):
    """``[reporters.<user>]``: the reporter model of one scientist (a token user) and its
    parameters; ``given`` needs its ``fp_rate`` (a mission has no true FP to fall back on)."""

    component_models: ClassVar[Any] = registry_section("reporter", REPORTERS)
    name: Literal[REPORTERS.names()] = "given"
    params: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _given_fp(self) -> ReporterSection:
        if self.name == "given" and self.params.get("fp_rate") is None:
            raise FieldError(
                "params", self.params, "fp_rate = unset: a given reporter needs its FP"
            )
        return self

    def make(self) -> Reporter:
        """The reporter component."""
        return REPORTERS.get(self.name)(**self.params)


class FusionSection(_FlatSection):
    """``[fusion]``: the fusion rule of the scientists' reports, its parameters, and the FP
    it assumes (``fp_rate``, PSDA's declaration: the agent spec's ``assumed_fp_rate``, not a
    parameter of the rule)."""

    # the assumed FP parameter of the rules (assumed_fp_param) is the section's fp_rate
    component_models: ClassVar[Any] = registry_section("fusion", FUSIONS, exclude=SCENARIO_RESOLVED)
    name: Literal[FUSIONS.names()] = "psda"
    fp_rate: float = component_fields(PSDA)["fp_rate"][1]


class ReductionSection(_FlatSection):
    """``[reduction]``: the mixture reducer and its parameters."""

    component_models: ClassVar[Any] = registry_section("reducer", REDUCERS)
    name: Literal[REDUCERS.names()] = REDUCERS.names()[0]


Prior = create_model(
    "Prior",
    __base__=_Strict,
    __doc__="``[prior]``: the isotropic prior of every site (IsotropicPrior).",
    **component_fields(IsotropicPrior),
)
Belief = create_model(
    "Belief",
    __base__=_Strict,
    __doc__="``[belief]``: what the beliefs are over and how they are updated (BeliefModel).",
    **component_fields(BeliefModel),
)
_PREFERENCE = component_fields(Preference)["epsilon"]


def _build(where: str, factory: Callable[..., _T], **params: Any) -> _T:
    """A component; its own cross-parameter check's :class:`ParamError` names ``where``."""
    try:
        return factory(**params)
    except ParamError as exc:
        raise ParamError(where, exc.value, f"{exc.field} = {exc.value!r}: {exc.allowed}") from None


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
    #: unset (files before it): BeliefModel's defaults, per-site beliefs updated by Laplace
    belief: Belief = Field(default_factory=Belief)
    reporters: dict[str, ReporterSection] = Field(default_factory=dict)
    #: token users whose reports come from a simulator (``oacmab mission simulate``); the page
    #: names them as simulated
    simulated_users: list[str] = Field(default_factory=list, max_length=256)

    @field_validator("labels")
    @classmethod
    def _distinct_labels(cls, v: list[str]) -> list[str]:
        if len(set(v)) != len(v) or any(not s for s in v):
            raise ValueError("labels must be distinct, non-empty names")
        return v

    @field_validator("reporters")
    @classmethod
    def _reporter_names(cls, v: dict[str, ReporterSection]) -> dict[str, ReporterSection]:
        if any(not 1 <= len(user) <= 64 for user in v):
            raise ValueError("every reporter is a token user: a name of 1 to 64 characters")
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

    def agent_spec(self) -> AgentSpec:
        """The mission's agent as the simulator's :class:`~oacmab.sim.AgentSpec`: its
        components, and ``fusion.fp_rate`` as the assumed FP (``assumed_fp_rate``). A
        component's own cross-parameter check raises :class:`ParamError` naming its section."""
        return AgentSpec(
            _build("policy.params", POLICIES.get(self.policy.name), **self.policy.params),
            _build("fusion", FUSIONS.get(self.fusion.name), **self.fusion.params),
            _build("reduction", REDUCERS.get(self.reduction.name), **self.reduction.params),
            _build("prior", IsotropicPrior, **self.prior.model_dump()),
            _build("preference_epsilon", Preference, epsilon=self.preference_epsilon),
            assumed_fp_rate=self.fusion.fp_rate,
            belief=_build("belief", BeliefModel, **self.belief.model_dump()),
        )

    def declared_reporters(self) -> dict[str, Reporter]:
        """The scientists (token users) as the library's reporter components; empty: one
        anonymous source with the assumed FP."""
        return {user: r.make() for user, r in self.reporters.items()}

    def make_agent(self) -> Agent:
        """The mission's agent, every site at its prior: made by :meth:`agent_spec` as in a
        simulation (a mission knows no true FP: the assumed one stands in for it), with each
        scientist declared with their own reporter model (an AgentSpec declares one model
        for all). Its VB-IS draws (``belief.update = "vbis"``) come from the generator the
        simulator gives the same agent in the run of ``SeedSequence(seed)``
        (:func:`~oacmab.sim.simulate.update_seed`), so a mission flown with the simulator's
        readings and reports reproduces its beliefs bit for bit."""
        spec = self.agent_spec()
        rng = (
            np.random.default_rng(update_seed(np.random.SeedSequence(self.seed), spec.name))
            if spec.belief.update == "vbis"
            else None
        )
        agent = spec.make_agent(
            np.asarray(self.contexts, dtype=float),
            self.n_labels,
            self.preferred_index,
            self.fusion.fp_rate,
            update_rng=rng,
        )
        agent.reporters = self.declared_reporters()
        return agent

    def to_json(self) -> str:
        """The mission file as stored: every field with its defaults filled in (so a default
        changed later does not change a stored mission), except a ``belief`` at its defaults,
        left out: the JSON of a mission before the section existed, so its digest and
        snapshots stay valid."""
        data = self.model_dump(mode="json")
        if self.belief == Belief():
            del data["belief"]
        return json.dumps(data, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> MissionSpec:
        return cls.model_validate_json(text)


def _message(exc: ValidationError) -> str:
    """``field: what is wrong`` for the first error of ``exc`` (a component section's
    :class:`FieldError` names the parameter inside the section)."""
    err = exc.errors()[0]
    msg = str(err["msg"]).removeprefix("Value error, ")
    loc = _field(tuple(err["loc"]))
    inner = (err.get("ctx") or {}).get("error")
    if isinstance(inner, FieldError):
        loc = f"{loc}.{inner.field}" if loc and inner.field else loc or inner.field
        msg = inner.allowed
    return f"{loc}: {msg}" if loc else msg  # a model check names its field itself


def parse_mission(data: dict[str, Any], source: str = "mission") -> MissionSpec:
    """Validate a parsed mission table; :class:`ConfigError` names the first bad field."""
    try:
        spec = MissionSpec.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"{source}: {_message(exc)}") from None
    _check_memory(spec, source)  # before any belief is made
    try:  # the components' own cross-parameter checks
        spec.agent_spec()
        for user, reporter in spec.reporters.items():
            _build(f"reporters.{user}.params", reporter.make)
    except ParamError as exc:
        raise ConfigError(f"{source}: {exc.field}: {exc.allowed}") from None
    try:  # the agent's own checks (the prior within the numerical domain, ...)
        spec.make_agent()
    except ValueError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    return spec


def _check_memory(spec: MissionSpec, source: str) -> None:
    """A :class:`ConfigError` when the mission's beliefs could outgrow
    :data:`~oacmab.runner.resources.MISSION_MEMORY_MAX` (the sweep runner's estimate,
    :func:`~oacmab.runner.resources.belief_bytes`)."""
    m = spec.reduction.params.get("max_components")
    held = spec.n_sites + (spec.belief.sharing == "hierarchical")  # + the belief over Theta_0
    beliefs = belief_bytes(held, spec.n_context, spec.n_labels, m)
    d = spec.n_context * spec.n_labels
    if beliefs > MISSION_MEMORY_MAX:
        raise ConfigError(
            f"{source}: reduction.max_components = {m}: K = {spec.n_sites} sites of up to "
            f"{2 * m if m else 1} mixands of dimension C F = {d} need an "
            f"estimated {format_bytes(beliefs)}, above the limit of "
            f"{format_bytes(MISSION_MEMORY_MAX)} per mission: use a smaller max_components, "
            "fewer sites, labels or context features"
        )
    n = spec.belief.vbis_samples if spec.belief.update == "vbis" else None
    update = vbis_bytes(spec.n_labels, m, n)
    if beliefs + update > MISSION_MEMORY_MAX:
        raise ConfigError(
            f"{source}: belief.vbis_samples = {n}: one VB-IS update of up to "
            f"{m or 1} mixands and F = {spec.n_labels} labels needs an estimated "
            f"{format_bytes(update)} beside the beliefs' {format_bytes(beliefs)}, above the "
            f"limit of {format_bytes(MISSION_MEMORY_MAX)} per mission: use fewer vbis_samples "
            "or a smaller max_components"
        )


def load_stored(text: str, source: str) -> MissionSpec:
    """A mission file as stored (its JSON), validated again as :func:`parse_mission` does:
    a mission stored by an older version, or changed in the database, that is now outside
    the numerical domain or the resource bounds raises :class:`ConfigError`."""
    try:
        data = json.loads(text)
    except ValueError:
        raise ConfigError(f"{source}: the stored mission file is not JSON") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: the stored mission file is not a JSON object")
    return parse_mission(data, source)


def read_toml(path: Path, kind: str) -> dict[str, Any]:
    """The table of the TOML file ``path`` (a ``kind``, for the message); a missing,
    unreadable or invalid file raises :class:`ConfigError` saying which."""
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such {kind}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None


def load_mission(path: str | Path) -> MissionSpec:
    """Read and validate a mission file."""
    p = Path(path)
    return parse_mission(read_toml(p, "mission file"), str(p))
