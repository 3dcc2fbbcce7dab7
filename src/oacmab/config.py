"""Experiment configuration: a TOML file validated by pydantic models.

One config describes a Monte Carlo sweep: a list of scenarios (sites K, context size C, labels F,
FP rate), the agents (``"<policy>/<fusion>"``) that all face the same sites and outcome stream in
each run, the number of runs and the horizon T, and one root seed from which every run's seed is
derived. Sections map one-to-one onto the simulation's value types:

=================  ==============================================
TOML               simulation type
=================  ==============================================
``[policy]``       :class:`oacmab.sim.PolicyParams`
``[belief]``       :class:`oacmab.sim.BeliefParams`
``[channel]``      :class:`oacmab.sim.ChannelSpec`
``[[scenarios]]``  :class:`oacmab.sim.ScenarioSpec` (+ FP overrides)
=================  ==============================================

Every model forbids unknown fields and is strict about types (``2.0`` is not an integer, ``"5"``
is not a number). :func:`load_config` reads and validates a file; every failure (missing file,
bad TOML, a field out of range) raises :class:`ConfigError` whose message is one line naming the
field, the value and what is allowed, e.g. ``config error: scenarios[0].n_sites = 1: must be >=
2``. :func:`config_hash` fingerprints the normalised config (defaults filled in) for the manifest
of a results directory.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import re
import textwrap
import tomllib
import types
import typing
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal, TypeVar

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic.fields import FieldInfo

if TYPE_CHECKING:  # pragma: no cover - typing only
    from oacmab.sim import ScenarioPlan

#: Policies and fusion modes of an agent string ``"<policy>/<fusion>"`` (paper Sec. IV-B).
POLICIES: tuple[str, ...] = ("aif", "ts", "ucb", "egreedy", "softmax", "random", "oracle")
FUSIONS: tuple[str, ...] = ("none", "naive", "psda")

_T = TypeVar("_T")

Probability = Annotated[float, Field(ge=0.0, le=1.0)]


class FieldError(ValueError):
    """A cross-field check failed: ``field`` (dotted, relative to the model) has a bad ``value``.

    Raised inside model validators; :func:`format_validation_error` recovers the field from it, so
    the one-line message names the field rather than the whole table.
    """

    def __init__(self, field: str, value: Any, allowed: str, shown: str | None = None) -> None:
        self.field = field
        self.value = value
        self.allowed = allowed
        self.shown = _show(value) if shown is None else shown
        super().__init__(f"{field} = {self.shown}: {allowed}")


from .errors import ConfigError  # noqa: E402  (re-exported)


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class PolicySection(_Section):
    """``[policy]``: parameters of the option-selection policies (``PolicyParams``)."""

    epsilon: Probability = Field(
        default=0.25,
        description="epsilon-greedy: probability of a uniformly random site (paper: 0.25).",
    )
    ucb_c: float = Field(
        default=0.8, ge=0.0, description="UCB1 exploration constant c (companion T-RO paper: 0.8)."
    )
    softmax_temperature: float = Field(
        default=0.1, gt=0.0, description="Softmax (Boltzmann) exploration temperature (paper: 0.1)."
    )
    aif_selection: Literal["argmin", "sample"] = Field(
        default="argmin",
        description="Active inference: 'argmin' picks argmin EFE (paper); 'sample' draws "
        "q(a) ~ exp(-gamma EFE) (companion paper).",
    )
    aif_gamma: float = Field(
        default=30.0, gt=0.0, description="Precision gamma of q(a) ~ exp(-gamma EFE) for 'sample'."
    )
    efe_renormalize: bool = Field(
        default=False,
        description="Renormalise q(o) over o in the EFE (Laplace evidences need not sum to 1); "
        "the paper does not.",
    )


class BeliefSection(_Section):
    """``[belief]``: the agents' Gaussian-mixture beliefs and preference (``BeliefParams``)."""

    prior_mean: float = Field(
        default=0.5, description="Prior mean of every element of Theta_k (companion paper: 0.5)."
    )
    prior_cov_scale: float = Field(
        default=5.0, gt=0.0, description="Prior covariance s*I of Theta_k (companion paper: s = 5)."
    )
    reduction: Literal["runnalls", "salmond"] = Field(
        default="runnalls", description="Mixture reduction once a belief exceeds max_components."
    )
    max_components: int = Field(
        default=10, ge=1, description="Mixands kept per site belief (paper: reduce above 10)."
    )
    assumed_fp_rate: Probability | None = Field(
        default=None,
        description="FP rate p(zeta=0) the agents assume in PSDA; unset: the true fp_rate.",
    )
    preference_epsilon: float = Field(
        default=0.01,
        gt=0.0,
        description="Preference p_ev(o) for every o != f_p (paper: 0.01); f_p gets the rest, "
        "so it must be < 1/F (f_p the most preferred).",
    )


class ChannelSection(_Section):
    """``[channel]``: the scientists' delayed, possibly wrong reports (``ChannelSpec``)."""

    enabled: bool = Field(default=True, description="Whether scientists' reports arrive at all.")
    downlink_interval: int = Field(
        default=4,
        ge=1,
        description="Delta: steps between downlinks of the lander's data (paper: 4).",
    )
    report_delay: int = Field(
        default=2,
        ge=0,
        description="delta: steps from a downlink to its reports' arrival (paper: 2).",
    )
    fp_rate: Probability = Field(
        default=0.0,
        description="True FP rate p(zeta=0): a report is uniform over the F labels with this "
        "probability, else drawn from the site's true label distribution.",
    )
    reports_per_visit: int = Field(default=1, ge=1, description="Reports per reported visit.")
    report_on: Literal["visited", "all"] = Field(
        default="visited",
        description="Which sites are reported on: 'visited' (each visit in the downlinked "
        "window, the paper) or 'all' (every site at each downlink).",
    )


class ScenarioSection(_Section):
    """One ``[[scenarios]]`` table: a ``ScenarioSpec`` plus optional FP overrides."""

    name: str | None = Field(
        default=None,
        min_length=1,
        description="Label of the scenario in the results; unset: 'K{K}-C{C}-F{F}-fp{fp}'.",
    )
    n_sites: int = Field(..., ge=2, description="K: number of candidate search sites (arms).")
    n_context: int = Field(..., ge=1, description="C: length of the context vectors.")
    n_labels: int = Field(..., ge=2, description="F: number of science categories (labels).")
    preferred_label: int = Field(
        default=0, ge=0, description="f_p: the label scientists want (reward 1), in 0..F-1."
    )
    theta_low: float = Field(
        default=0.0, description="True Theta_k entries ~ U(theta_low, theta_high)."
    )
    theta_high: float = Field(default=1.0, description="Upper end of the true Theta_k entries.")
    context_prob: Probability = Field(
        default=0.5, description="P(element = 1) of the binary contexts x_c and x_k (paper: 0.5)."
    )
    fp_rate: Probability | None = Field(
        default=None,
        description="Override of channel.fp_rate (the true FP rate) for this scenario.",
    )
    assumed_fp_rate: Probability | None = Field(
        default=None, description="Override of belief.assumed_fp_rate for this scenario."
    )
    seed_group: int | None = Field(
        default=None,
        ge=0,
        description="Seed key of the scenario's runs (unset: its index): scenarios with the same "
        "K, C, F and seed_group share sites and outcome streams (common random numbers).",
    )

    @model_validator(mode="after")
    def _check(self) -> ScenarioSection:
        if self.preferred_label >= self.n_labels:
            raise FieldError(
                "preferred_label",
                self.preferred_label,
                f"must be a label in 0..{self.n_labels - 1} (n_labels = {self.n_labels})",
            )
        if not self.theta_low <= self.theta_high:
            raise FieldError(
                "theta_high",
                self.theta_high,
                f"must be >= theta_low = {_show(self.theta_low)}",
            )
        return self


class ExperimentConfig(_Section):
    """A whole Monte Carlo sweep: every scenario x every run x every agent."""

    root_seed: int = Field(
        ...,
        ge=0,
        description="Root seed; run r of scenario s uses SeedSequence(root_seed, "
        "spawn_key=(s, r)).",
    )
    runs: int = Field(..., ge=1, description="Monte Carlo runs per scenario (paper: 100).")
    horizon: int = Field(..., ge=1, description="T: steps per run (paper: 100).")
    agents: list[str] = Field(
        ...,
        min_length=1,
        description="Agents as '<policy>/<fusion>' (a bare policy means fusion none); policy "
        "one of " + ", ".join(POLICIES) + "; fusion one of " + ", ".join(FUSIONS) + ".",
    )
    policy: PolicySection = Field(default=PolicySection(), description="Policy parameters.")
    belief: BeliefSection = Field(default=BeliefSection(), description="Belief parameters.")
    channel: ChannelSection = Field(
        default=ChannelSection(), description="Scientists' report channel."
    )
    scenarios: list[ScenarioSection] = Field(
        ..., min_length=1, description="The scenarios of the sweep (one table each)."
    )

    @field_validator("agents", mode="after")
    @classmethod
    def _normalise_agents(cls, agents: list[str]) -> list[str]:
        """``"ts"`` means ``"ts/none"``; every entry must name a known policy and fusion."""
        out = []
        for i, agent in enumerate(agents):
            policy, _, fusion = agent.strip().partition("/")
            fusion = fusion or "none"
            if policy not in POLICIES or fusion not in FUSIONS:
                raise FieldError(
                    f"[{i}]",
                    agent,
                    "must be '<policy>/<fusion>' with policy one of "
                    + ", ".join(POLICIES)
                    + " and fusion one of "
                    + ", ".join(FUSIONS),
                )
            out.append(f"{policy}/{fusion}")
        return out

    @model_validator(mode="after")
    def _check(self) -> ExperimentConfig:
        for i, agent in enumerate(self.agents):
            if agent in self.agents[:i]:
                raise FieldError(f"agents[{i}]", agent, "is listed twice; agents must be unique")
        names = [self.scenario_name(i) for i in range(len(self.scenarios))]
        for i, name in enumerate(names):
            if name in names[:i]:
                raise FieldError(
                    f"scenarios[{i}].name",
                    name,
                    "is used by an earlier scenario; scenario names must be unique",
                )
        eps = self.belief.preference_epsilon
        for i, scen in enumerate(self.scenarios):
            rest = 1.0 - eps * (scen.n_labels - 1)
            if rest <= eps:
                raise FieldError(
                    "belief.preference_epsilon",
                    eps,
                    f"with F = {scen.n_labels} (scenarios[{i}]) the preference p_ev(o) would "
                    f"give f_p {rest:.6g}, no more than the other labels: p_ev sums to 1 and "
                    "f_p must be the most preferred, so preference_epsilon must be < 1/F = "
                    f"{1.0 / scen.n_labels:.6g}",
                )
        for i in range(len(self.scenarios)):
            self.plan(i)  # the simulation's own checks; raises FieldError
        return self

    # ---- derived values ----------------------------------------------------------------------

    def scenario_name(self, index: int) -> str:
        """The scenario's ``name``, or ``'K{K}-C{C}-F{F}-fp{fp}'`` when it has none."""
        scen = self.scenarios[index]
        if scen.name is not None:
            return scen.name
        return f"K{scen.n_sites}-C{scen.n_context}-F{scen.n_labels}-fp{self.fp_rate(index):g}"

    def fp_rate(self, index: int) -> float:
        """The true FP rate of scenario ``index`` (its override, else ``channel.fp_rate``)."""
        scen = self.scenarios[index]
        return self.channel.fp_rate if scen.fp_rate is None else scen.fp_rate

    def assumed_fp_rate(self, index: int) -> float:
        """The FP rate the agents assume in scenario ``index`` (resolved: never ``None``)."""
        scen = self.scenarios[index]
        if scen.assumed_fp_rate is not None:
            return scen.assumed_fp_rate
        if self.belief.assumed_fp_rate is not None:
            return self.belief.assumed_fp_rate
        return self.fp_rate(index)

    def plan(self, index: int) -> ScenarioPlan:
        """The simulation inputs of scenario ``index`` (builds and validates the sim's specs)."""
        from oacmab.sim import (
            AgentSpec,
            BeliefParams,
            ChannelSpec,
            PolicyParams,
            ScenarioPlan,
            ScenarioSpec,
        )

        scen = self.scenarios[index]
        where = f"scenarios[{index}]"
        channel_where = where if scen.fp_rate is not None else "channel"
        belief_where = where if scen.assumed_fp_rate is not None else "belief"
        scenario = _build(
            ScenarioSpec,
            where,
            n_sites=scen.n_sites,
            n_context=scen.n_context,
            n_labels=scen.n_labels,
            preferred_label=scen.preferred_label,
            theta_low=scen.theta_low,
            theta_high=scen.theta_high,
            context_prob=scen.context_prob,
        )
        channel = _build(
            ChannelSpec,
            channel_where,
            **{**self.channel.model_dump(), "fp_rate": self.fp_rate(index)},
        )
        policy_params = _build(PolicyParams, "policy", **self.policy.model_dump())
        belief_params = _build(
            BeliefParams,
            belief_where,
            **{**self.belief.model_dump(), "assumed_fp_rate": self.assumed_fp_rate(index)},
        )
        agents = tuple(
            _build(
                AgentSpec.parse,
                f"agents[{i}]",
                a,
                policy_params=policy_params,
                belief_params=belief_params,
            )
            for i, a in enumerate(self.agents)
        )
        columns = {
            "scenario": self.scenario_name(index),
            "K": scen.n_sites,
            "C": scen.n_context,
            "F": scen.n_labels,
            "preferred_label": scen.preferred_label,
            "fp_rate": float(self.fp_rate(index)),
            "assumed_fp_rate": float(self.assumed_fp_rate(index)),
            "downlink_interval": self.channel.downlink_interval,
            "report_delay": self.channel.report_delay,
        }
        seed_index = index if scen.seed_group is None else scen.seed_group
        return ScenarioPlan(index, scenario, channel, agents, columns, seed_index)

    def normalised(self) -> dict[str, Any]:
        """The config as plain JSON data with every default filled in."""
        return self.model_dump(mode="json")


_SIM_MESSAGE = re.compile(r"^(?P<field>\w+) = (?P<value>.*?): (?P<allowed>.*)$")


def _build(factory: Callable[..., _T], where: str, *args: Any, **kwargs: Any) -> _T:
    """Call a simulation constructor; turn its ``ValueError`` into a :class:`FieldError`.

    The simulation's messages read ``"<field> = <value>: must be ..."``; the field is put under
    ``where`` (the config section it came from), e.g. ``channel.fp_rate``.
    """
    try:
        return factory(*args, **kwargs)
    except (ValueError, TypeError) as exc:
        match = _SIM_MESSAGE.match(str(exc))
        if match is None or where.startswith("agents"):
            raise FieldError(where, args[0] if args else None, str(exc)) from None
        raise FieldError(
            f"{where}.{match['field']}", None, match["allowed"], shown=match["value"]
        ) from None


# ---- loading ---------------------------------------------------------------------------------


def parse_config(data: dict[str, Any], source: str | None = None) -> ExperimentConfig:
    """Validate a decoded TOML document (or the ``config`` of a manifest)."""
    try:
        return ExperimentConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, source)) from None


def load_config(path: str | Path) -> ExperimentConfig:
    """Read and validate a TOML experiment config; raise :class:`ConfigError` on any mistake."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"config error: {path}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"config error: {path}: is a directory, not a TOML file") from None
    except OSError as exc:
        raise ConfigError(f"config error: {path}: cannot read: {exc.strerror}") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise ConfigError(f"config error: {path}: not UTF-8 text, so not TOML") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config error: {path}: invalid TOML: {exc}") from None
    return parse_config(data, str(path))


def config_hash(config: ExperimentConfig) -> str:
    """SHA-256 (hex) of the normalised config as canonical JSON: equal configs, equal hashes."""
    text = json.dumps(config.normalised(), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


# ---- error messages --------------------------------------------------------------------------


def _show(value: Any) -> str:
    """A value as it would be written in TOML, cut to 60 characters."""
    if isinstance(value, dict):
        text = "{" + ", ".join(f"{k} = {_show(v)}" for k, v in value.items()) + "}"
    else:
        try:
            text = json.dumps(value)
        except (TypeError, ValueError):
            text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _loc_str(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + part
    return out


def _model_at(loc: tuple[int | str, ...]) -> type[BaseModel] | None:
    """The pydantic model class holding the field at ``loc`` (for 'unknown field' hints)."""
    model: Any = ExperimentConfig
    for part in loc[:-1]:
        if isinstance(part, int):
            continue
        field = model.model_fields.get(part)
        if field is None:
            return None
        model = _inner_model(field.annotation)
        if model is None:
            return None
    return model if isinstance(model, type) and issubclass(model, BaseModel) else None


def _inner_model(annotation: Any) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in typing.get_args(annotation):
        found = _inner_model(arg)
        if found is not None:
            return found
    return None


_MESSAGES: dict[str, str] = {
    "int_type": "must be an integer",
    "int_parsing": "must be an integer",
    "int_from_float": "must be an integer",
    "float_type": "must be a number",
    "float_parsing": "must be a number",
    "finite_number": "must be a finite number",
    "bool_type": "must be true or false",
    "bool_parsing": "must be true or false",
    "string_type": "must be a string",
    "list_type": "must be an array",
    "model_type": "must be a table",
    "model_attributes_type": "must be a table",
    "dict_type": "must be a table",
}


def _describe(err: Any) -> str:
    """``field = value: what is allowed`` for one pydantic error dict."""
    kind = err["type"]
    loc = tuple(err["loc"])
    ctx = err.get("ctx") or {}
    if kind == "value_error" and isinstance(ctx.get("error"), FieldError):
        fe = ctx["error"]
        base = _loc_str(loc)
        sep = "" if not base or fe.field.startswith("[") else "."
        return f"{base}{sep}{fe.field} = {fe.shown}: {fe.allowed}"
    field = _loc_str(loc) or "(top level)"
    if kind == "missing":
        model = _model_at(loc)
        desc = model.model_fields[str(loc[-1])].description if model is not None else None
        return f"{field}: required field missing" + (f" ({desc.rstrip('.')})" if desc else "")
    shown = f"{field} = {_show(err.get('input'))}"
    if kind == "extra_forbidden":
        model = _model_at(loc)
        if model is None:
            return f"{shown}: unknown field"
        known = list(model.model_fields)
        hint = difflib.get_close_matches(str(loc[-1]), known, n=1)
        where = _loc_str(loc[:-1]) or "the top level"
        return (
            f"{shown}: unknown field"
            + (f" (did you mean {hint[0]}?)" if hint else "")
            + f"; allowed in {where}: "
            + ", ".join(known)
        )
    if kind in _BOUNDS:
        model = _model_at(loc)
        field_info = model.model_fields.get(str(loc[-1])) if model is not None else None
        rule = _range_text(field_info) if field_info is not None else None
        if rule is None:
            rule = f"{_BOUNDS[kind]} {_show(next(iter(ctx.values())))}"
        return f"{shown}: must be {rule}"
    if kind == "literal_error":
        return f"{shown}: must be {ctx.get('expected')}"
    if kind == "too_short":
        return f"{shown}: must have at least {ctx.get('min_length')} item(s)"
    if kind == "string_too_short":
        return f"{shown}: must not be empty"
    if kind in _MESSAGES:
        return f"{shown}: {_MESSAGES[kind]}"
    msg = str(err.get("msg", kind))
    return f"{shown}: {msg[:1].lower()}{msg[1:]}"


def _range_text(field_info: Any) -> str | None:
    """``"in [0, 1]"``, ``"> 0"``...: the numeric constraints of a field, or None."""
    found: dict[str, Any] = {}

    def collect(items: Any) -> None:
        for item in items:
            if isinstance(item, FieldInfo):
                collect(item.metadata)
            for attr in ("ge", "gt", "le", "lt"):
                if getattr(item, attr, None) is not None:
                    found[attr] = getattr(item, attr)

    collect(field_info.metadata)
    stack = [field_info.annotation]
    while stack:
        annotation = stack.pop()
        if typing.get_origin(annotation) is Annotated:
            collect(typing.get_args(annotation)[1:])
        stack.extend(typing.get_args(annotation))
    low = ("[", found["ge"]) if "ge" in found else ("(", found["gt"]) if "gt" in found else None
    high = ("]", found["le"]) if "le" in found else (")", found["lt"]) if "lt" in found else None
    if low and high:
        return f"in {low[0]}{low[1]:g}, {high[1]:g}{high[0]}"
    if low:
        return f"{'>=' if low[0] == '[' else '>'} {low[1]:g}"
    if high:
        return f"{'<=' if high[0] == ']' else '<'} {high[1]:g}"
    return None


_BOUNDS = {
    "greater_than_equal": ">=",
    "greater_than": ">",
    "less_than_equal": "<=",
    "less_than": "<",
}


def format_validation_error(exc: ValidationError, source: str | None = None) -> str:
    """One line for the first error of ``exc``: field, value and what is allowed."""
    errors = exc.errors()
    where = f" (in {source})" if source else ""
    more = f" [and {len(errors) - 1} more error(s)]" if len(errors) > 1 else ""
    return f"config error: {_describe(errors[0])}{where}{more}"


# ---- documentation ---------------------------------------------------------------------------

_SECTIONS: tuple[tuple[str, type[BaseModel]], ...] = (
    ("", ExperimentConfig),
    ("policy", PolicySection),
    ("belief", BeliefSection),
    ("channel", ChannelSection),
    ("scenarios", ScenarioSection),
)


def _type_name(annotation: Any) -> str:
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is Annotated:
        return _type_name(args[0])
    if origin is Literal:
        return "|".join(f"'{a}'" for a in args)
    if origin in (types.UnionType, typing.Union):
        inner = [a for a in args if a is not type(None)]
        return " or ".join(_type_name(a) for a in inner)
    if origin is list:
        return f"array of {_type_name(args[0])}"
    if isinstance(annotation, type):
        if issubclass(annotation, BaseModel):
            return "table"
        return {"int": "integer", "float": "number", "bool": "boolean", "str": "string"}.get(
            annotation.__name__, annotation.__name__
        )
    return str(annotation)


def iter_fields() -> Iterator[tuple[str, str, str, str]]:
    """``(key, type, default, description)`` of every config field, sections in file order.

    Keys are written as in the TOML file: ``horizon``, ``channel.fp_rate``,
    ``scenarios[].n_sites``. Sub-tables themselves are skipped (their fields are listed).
    """
    for section, model in _SECTIONS:
        for name, field in model.model_fields.items():
            if section == "" and name in {"policy", "belief", "channel", "scenarios"}:
                continue
            key = (
                name
                if not section
                else (f"{section}[].{name}" if section == "scenarios" else f"{section}.{name}")
            )
            if field.is_required():
                default = "required"
            elif field.default_factory is not None:
                default = ""
            else:
                default = "unset" if field.default is None else _show(field.default)
            yield key, _type_name(field.annotation), default, field.description or ""


def fields_markdown() -> str:
    """The config field table of the documentation (markdown)."""
    lines = ["| field | type | default | meaning |", "| --- | --- | --- | --- |"]
    for key, kind, default, desc in iter_fields():
        kind_md = kind.replace("|", " \\| ")
        lines.append(f"| `{key}` | {kind_md} | {default} | {desc} |")
    return "\n".join(lines) + "\n"


def fields_help() -> str:
    """Plain-text description of every config field, for ``oacmab run --help``."""
    out = ["config file fields (TOML; [[scenarios]] is an array of tables):"]
    current = None
    for key, kind, default, desc in iter_fields():
        section = key.split(".")[0] if "." in key else ""
        if section != current:
            current = section
            out.append(f"  [{section.rstrip('[]')}]" if section else "  top level")
            if section == "scenarios[]":
                out[-1] = "  [[scenarios]] (one table per scenario)"
        short = key.split(".", 1)[1] if "." in key else key
        out.append(f"    {short} ({kind}; {default})")
        out += textwrap.wrap(desc, width=88, initial_indent=" " * 8, subsequent_indent=" " * 8)
    return "\n".join(out)
