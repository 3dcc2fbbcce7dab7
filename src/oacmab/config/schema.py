"""The config schema: pydantic models derived from the components, loading and hashing.

One config describes a Monte Carlo sweep: a list of scenarios (sites K, context size C, labels F,
FP rate), the agents (``"<policy>/<fusion>"``) that all face the same sites and outcome stream in
each run, the number of runs and the horizon T, and one root seed from which every run's seed is
derived. The schema is not written here: every section is generated from the parameter
declarations of the components it configures (:mod:`oacmab.component`), so a default, a
constraint or a doc exists once, on the component:

=========================  ================================================================
TOML                       derived from
=========================  ================================================================
``[policy.<name>]``        each registered policy (:data:`oacmab.policy.POLICIES`)
``[fusion.<name>]``        each registered fusion rule (:data:`oacmab.fusion.FUSIONS`)
``[reducer.<name>]``       each registered reducer (:data:`oacmab.reduction.REDUCERS`)
``[belief]``               :class:`~oacmab.agent.IsotropicPrior` (``prior_*``),
                           :class:`~oacmab.agent.Preference` (``preference_*``),
                           :class:`~oacmab.batch.BeliefModel` (``update``, ``sharing``,
                           ``theta_spread``, ``vbis_samples``), the reducer in use and the
                           assumed FP rate
``[channel]``              :class:`oacmab.sim.ChannelSpec`
``[[scenarios]]``          :class:`oacmab.sim.ScenarioSpec` (+ FP overrides, ``seed_group``)
=========================  ================================================================

Every model forbids unknown fields and is strict about types (``2.0`` is not an integer, ``"5"``
is not a number). :func:`load_config` reads and validates a file; every failure (missing file,
bad TOML, a field out of range) raises :class:`ConfigError` whose message is one line naming the
field, the value and what is allowed, e.g. ``config error: scenarios[0].n_sites = 1: must be >=
2``. :func:`config_hash` fingerprints the normalised config (defaults filled in) for the manifest
of a results directory.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal, TypeVar

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    create_model,
    field_validator,
    model_validator,
)

from ..agent import Forgetting, IsotropicPrior, Preference
from ..batch import BeliefModel
from ..component import ParamError, params_of
from ..errors import ConfigError
from ..fusion import EMFP, FUSIONS, GivenFP, LearnedFP
from ..policy import POLICIES
from ..reduction import REDUCERS
from ..sim.specs import ChannelSpec, ReporterSpec, ScenarioSpec, parse_agent_name
from ..update.domain import LOGIT_VARIANCE_MAX
from .messages import FieldError, format_validation_error

if TYPE_CHECKING:  # pragma: no cover - typing only
    from oacmab.sim import ScenarioPlan

__all__ = [
    "ConfigError",
    "ExperimentConfig",
    "config_hash",
    "load_config",
    "parse_config",
    "registry_section",
]

_T = TypeVar("_T")

#: Parameters a fusion rule takes from the scenario, not from ``[fusion.<name>]``: the FP rate
#: it assumes (each rule's ``assumed_fp_param``), picked per scenario by
#: :meth:`ExperimentConfig.assumed_fp_rate` and resolved by the agent's spec.
SCENARIO_RESOLVED = frozenset(
    cls.assumed_fp_param for _, cls in FUSIONS.items() if cls.assumed_fp_param is not None
)


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


def _annotation(kind: type | None, choices: tuple[Any, ...] | None, optional: bool) -> Any:
    ann: Any = Literal[choices] if choices is not None else (kind or Any)
    return ann | None if optional else ann


def component_fields(
    cls: type, prefix: str = "", exclude: frozenset[str] = frozenset()
) -> dict[str, Any]:
    """pydantic field definitions of a component's declared parameters (for ``create_model``).

    Type, default, bounds, choices and description all come from the :func:`~oacmab.component.
    param` declarations; ``prefix`` is put before each name, ``exclude`` names are skipped.
    """
    out: dict[str, Any] = {}
    for f, decl, kind in params_of(cls):
        if f.name in exclude:
            continue
        default = ... if f.default is dataclasses.MISSING else f.default
        info = Field(default, ge=decl.ge, gt=decl.gt, le=decl.le, lt=decl.lt, description=decl.doc)
        out[prefix + f.name] = (_annotation(kind, decl.choices, decl.optional), info)
    return out


def registry_section(title: str, registry: Any, exclude: frozenset[str] = frozenset()) -> Any:
    """A section with one sub-table per registered component: ``[policy.ucb] c = 0.8``."""
    fields: dict[str, Any] = {}
    for name, cls in registry.items():
        model = create_model(
            f"{title.capitalize()}{cls.__name__}Section",
            __base__=_Section,
            __doc__=f"``[{title}.{name}]``: parameters of {cls.__name__}.",
            **component_fields(cls, exclude=exclude),
        )
        fields[name] = (model, Field(default=model(), description=f"{cls.__name__} parameters."))
    return create_model(
        f"{title.capitalize()}Section",
        __base__=_Section,
        __doc__=f"``[{title}]``: one sub-table per {registry.role}.",
        **fields,
    )


PolicySection = registry_section("policy", POLICIES)
FusionSection = registry_section("fusion", FUSIONS, exclude=SCENARIO_RESOLVED)
ReducerSection = registry_section("reducer", REDUCERS)
ReporterSection = create_model(
    "ReporterSection",
    __base__=_Section,
    __doc__="One ``[[channel.reporters]]`` table: a simulated scientist (ReporterSpec).",
    **component_fields(ReporterSpec),
    confusion=(
        list[list[float]],
        Field(
            default=[],
            description="F x F row-stochastic matrix: a wrong report of a site that showed "
            "label g names label f with probability confusion[g][f]; unset: uniform over the F "
            "labels (or favourite).",
        ),
    ),
)
ChannelSection = create_model(
    "ChannelSection",
    __base__=_Section,
    __doc__="``[channel]``: the scientists' delayed, possibly wrong reports (ChannelSpec).",
    **component_fields(ChannelSpec),
    reporters=(
        list[ReporterSection],
        Field(
            default_factory=list,
            description="The scientists, one [[channel.reporters]] table each (name, fp_rate, "
            "share); none: one anonymous source with channel.fp_rate.",
        ),
    ),
)
#: How the agents model the channel's reporters: one anonymous source with the assumed FP,
#: each reporter's true FP, or a learned FP per reporter (LearnedFP, ``belief.learned_*``).
REPORTER_MODELS = ("anonymous", "true", "learned", "em")
Probability = Annotated[float, Field(ge=0.0, le=1.0)]
BeliefSection = create_model(
    "BeliefSection",
    __base__=_Section,
    __doc__="``[belief]``: the agents' prior, preference, reducer and assumed FP rate.",
    **component_fields(IsotropicPrior, prefix="prior_"),
    **component_fields(Preference, prefix="preference_"),
    **component_fields(Forgetting, prefix="forgetting_"),
    **component_fields(LearnedFP, prefix="learned_"),
    **component_fields(BeliefModel),
    reporter_model=(
        Literal[REPORTER_MODELS],
        Field(
            default="anonymous",
            description="How agents model channel.reporters: 'anonymous' (one FP, the assumed "
            "one, for all), 'true' (each reporter's true FP), 'learned' (a Beta-learned FP "
            "per reporter, prior learned_a, learned_b) or 'em' (per reporter, the FP refitted "
            "by EM over all its reports with the site beliefs held fixed, prior learned_a, "
            "learned_b).",
        ),
    ),
    reducer=(
        Literal[REDUCERS.names()],
        Field(
            default=REDUCERS.names()[0],
            description="Mixture reduction once a belief exceeds its reducer's max_components "
            "(one of " + ", ".join(REDUCERS.names()) + ").",
        ),
    ),
    assumed_fp_rate=(
        Probability | None,
        Field(
            default=None,
            description="FP rate p(zeta=0) the agents assume in PSDA; unset: the true fp_rate.",
        ),
    ),
)
ScenarioSection = create_model(
    "ScenarioSection",
    __base__=_Section,
    __doc__="One ``[[scenarios]]`` table: a ScenarioSpec plus FP overrides and its seed group.",
    name=(
        str | None,
        Field(
            default=None,
            min_length=1,
            description="Label of the scenario in the results; unset: 'K{K}-C{C}-F{F}-fp{fp}'.",
        ),
    ),
    **component_fields(ScenarioSpec),
    fp_rate=(
        Probability | None,
        Field(
            default=None,
            description="Override of channel.fp_rate (the true FP rate) for this scenario.",
        ),
    ),
    assumed_fp_rate=(
        Probability | None,
        Field(default=None, description="Override of belief.assumed_fp_rate for this scenario."),
    ),
    negative_prob=(
        Probability | None,
        Field(default=None, description="Override of channel.negative_prob for this scenario."),
    ),
    reporter_model=(
        Literal[REPORTER_MODELS] | None,
        Field(default=None, description="Override of belief.reporter_model for this scenario."),
    ),
    forgetting_rate=(
        Annotated[float, Field(ge=0.0, lt=1.0)] | None,
        Field(default=None, description="Override of belief.forgetting_rate for this scenario."),
    ),
    preference_schedule=(
        list[Annotated[list[int], Field(min_length=2, max_length=2)]],
        Field(
            default=[],
            description="[[step, label], ...]: label becomes the preferred label from step on "
            "(steps in 1..T, increasing; labels in 0..F-1); unset: preferred_label throughout.",
        ),
    ),
    preference_order=(
        list[int],
        Field(
            default=[],
            description="The labels preference_every cycles through (default f_p, f_p+1, ... "
            "mod F).",
        ),
    ),
    site_switch_steps=(
        list[int],
        Field(
            default=[],
            description="Steps (in 1..T, increasing) from which every site's Theta is redrawn.",
        ),
    ),
    seed_group=(
        int | None,
        Field(
            default=None,
            ge=0,
            description="Seed key of the scenario's runs (unset: its index): scenarios with the "
            "same K, C, F and seed_group share sites and outcome streams (common random "
            "numbers).",
        ),
    ),
)


def _agents_doc() -> str:
    return (
        "Agents as '<policy>/<fusion>' (a bare policy means fusion none); policy one of "
        + ", ".join(POLICIES.names())
        + "; fusion one of "
        + ", ".join(FUSIONS.names())
        + "."
    )


class ExperimentConfig(_Section):
    """A whole Monte Carlo sweep: every scenario x every run x every agent."""

    root_seed: int = Field(
        ...,
        ge=0,
        description="Root seed; run r of scenario s uses SeedSequence(root_seed, "
        "spawn_key=(s, r)) (s: the scenario's seed_group if set).",
    )
    runs: int = Field(..., ge=1, description="Monte Carlo runs per scenario (paper: 100).")
    horizon: int = Field(..., ge=1, description="T: steps per run (paper: 100).")
    agents: list[str] = Field(..., min_length=1, description=_agents_doc())
    policy: PolicySection = Field(default=PolicySection(), description="Policy parameters.")
    fusion: FusionSection = Field(default=FusionSection(), description="Fusion rule parameters.")
    reducer: ReducerSection = Field(default=ReducerSection(), description="Reducer parameters.")
    belief: BeliefSection = Field(default=BeliefSection(), description="Belief parameters.")
    channel: ChannelSection = Field(
        default=ChannelSection(), description="Scientists' report channel."
    )
    scenarios: list[ScenarioSection] = Field(
        ..., min_length=1, description="The scenarios of the sweep (one table each)."
    )
    record_estimates: bool = Field(
        default=False,
        description="Also store every agent's estimation error at t = T in each run "
        "(estimates.parquet: the predictive label distribution against the true one, "
        "oacmab.sim.estimates); draws nothing, so the regrets are the same.",
    )

    @field_validator("agents", mode="after")
    @classmethod
    def _normalise_agents(cls, agents: list[str]) -> list[str]:
        """``"ts"`` means ``"ts/none"``; every entry must name a known policy and fusion."""
        out = []
        for i, agent in enumerate(agents):
            try:
                policy, fusion = parse_agent_name(agent)
            except ValueError:
                raise FieldError(
                    f"[{i}]",
                    agent,
                    "must be '<policy>/<fusion>' with policy one of "
                    + ", ".join(POLICIES.names())
                    + " and fusion one of "
                    + ", ".join(FUSIONS.names()),
                ) from None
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
        for i, scen in enumerate(self.scenarios):
            # binary contexts x = x_c + x_k have |x|^2 <= 4 C: the numerical domain's bound
            bound = self.belief.prior_cov_scale * 4.0 * scen.n_context
            if bound > LOGIT_VARIANCE_MAX:
                raise FieldError(
                    "belief.prior_cov_scale",
                    self.belief.prior_cov_scale,
                    f"with C = {scen.n_context} (scenarios[{i}]) the logit prior variance "
                    f"s |x|^2 can reach {bound:.3g}, beyond the numerical domain of the Laplace "
                    f"kernel (<= {LOGIT_VARIANCE_MAX:.0e}): must be <= "
                    f"{LOGIT_VARIANCE_MAX / (4.0 * scen.n_context):.6g}",
                )
        for i, scen in enumerate(self.scenarios):  # reporter error models must fit F
            for j, rep in enumerate(self.plan(i).channel.reporters):
                try:
                    rep.check_labels(scen.n_labels)
                except ParamError as exc:
                    raise FieldError(
                        f"channel.reporters[{j}].{exc.field}",
                        exc.value,
                        f"{exc.allowed} (scenarios[{i}])",
                    ) from None
        for i in range(len(self.scenarios)):
            self.plan(i)  # the components' own cross-field checks; raises FieldError
            try:  # scheduled steps (preferences, site switches) must be in 1..T
                self.plan(i).scenario.check_horizon(self.horizon)
            except ParamError as exc:
                raise FieldError(f"scenarios[{i}].{exc.field}", exc.value, exc.allowed) from None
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

    def assumed_fp_rate(self, index: int) -> float | None:
        """The FP rate configured for the agents to assume in scenario ``index``: its override,
        else ``belief.assumed_fp_rate``; None (the true rate) when neither is set. The agent's
        spec resolves it (:meth:`oacmab.sim.AgentSpec.resolved_fp_rate`)."""
        scen = self.scenarios[index]
        return self.belief.assumed_fp_rate if scen.assumed_fp_rate is None else scen.assumed_fp_rate

    def plan(self, index: int) -> ScenarioPlan:
        """The simulation inputs of scenario ``index``: the components, built from the config."""
        from oacmab.sim import AgentSpec, ScenarioPlan

        scen = self.scenarios[index]
        where = f"scenarios[{index}]"
        channel_where = (
            where if scen.fp_rate is not None or scen.negative_prob is not None else "channel"
        )
        negative_prob = (
            self.channel.negative_prob if scen.negative_prob is None else scen.negative_prob
        )
        scenario = _build(
            ScenarioSpec,
            where,
            **{f.name: getattr(scen, f.name) for f, _, _ in params_of(ScenarioSpec)},
            preference_schedule=tuple(tuple(p) for p in scen.preference_schedule),
            preference_order=tuple(scen.preference_order),
            site_switch_steps=tuple(scen.site_switch_steps),
        )
        channel = _build(
            ChannelSpec,
            channel_where,
            **{
                **self.channel.model_dump(),
                "fp_rate": self.fp_rate(index),
                "negative_prob": negative_prob,
            },
        )
        reporter_model = scen.reporter_model or self.belief.reporter_model
        reporter = {
            "anonymous": None,
            "true": GivenFP(),
            "learned": _build(
                LearnedFP,
                "belief",
                a=self.belief.learned_a,
                b=self.belief.learned_b,
                quantile=self.belief.learned_quantile,
            ),
            "em": _build(EMFP, "belief", a=self.belief.learned_a, b=self.belief.learned_b),
        }[reporter_model]
        belief = self.belief
        reducer_name = belief.reducer
        reducer = _build(
            REDUCERS.get(reducer_name),
            f"reducer.{reducer_name}",
            **getattr(self.reducer, reducer_name).model_dump(),
        )
        prior = _build(
            IsotropicPrior, "belief", mean=belief.prior_mean, cov_scale=belief.prior_cov_scale
        )
        preference = _build(Preference, "belief", epsilon=belief.preference_epsilon)
        belief_model = _build(
            BeliefModel,
            "belief",
            update=belief.update,
            sharing=belief.sharing,
            theta_spread=belief.theta_spread,
            vbis_samples=belief.vbis_samples,
        )
        forgetting = _build(
            Forgetting,
            where if scen.forgetting_rate is not None else "belief",
            rate=belief.forgetting_rate if scen.forgetting_rate is None else scen.forgetting_rate,
        )
        assumed_fp_rate = self.assumed_fp_rate(index)
        agents = []
        for name in self.agents:
            policy_name, fusion_name = parse_agent_name(name)
            policy = _build(
                POLICIES.get(policy_name),
                f"policy.{policy_name}",
                **getattr(self.policy, policy_name).model_dump(),
            )
            fusion = _build(
                FUSIONS.get(fusion_name),
                f"fusion.{fusion_name}",
                **getattr(self.fusion, fusion_name).model_dump(),
            )
            agents.append(
                AgentSpec(
                    policy,
                    fusion,
                    reducer,
                    prior,
                    preference,
                    assumed_fp_rate=assumed_fp_rate,
                    forgetting=forgetting,
                    reporter=reporter,
                    belief=belief_model,
                )
            )
        columns = {
            "scenario": self.scenario_name(index),
            "K": scen.n_sites,
            "C": scen.n_context,
            "F": scen.n_labels,
            "preferred_label": scen.preferred_label,
            "fp_rate": float(self.fp_rate(index)),
            # every agent of the scenario assumes the same FP
            "assumed_fp_rate": float(agents[0].resolved_fp_rate(self.fp_rate(index))),
            "downlink_interval": self.channel.downlink_interval,
            "report_delay": self.channel.report_delay,
        }
        seed_index = index if scen.seed_group is None else scen.seed_group
        return ScenarioPlan(
            index, scenario, channel, tuple(agents), columns, seed_index, self.record_estimates
        )

    def normalised(self) -> dict[str, Any]:
        """The config as plain JSON data with every default filled in, except
        ``record_estimates`` when false: an output added later keeps the hash of every config
        that does not ask for it (their results directories resume)."""
        data = self.model_dump(mode="json")
        if not self.record_estimates:
            del data["record_estimates"]
        return data


def _build(factory: Callable[..., _T], where: str, **kwargs: Any) -> _T:
    """Build a component; its :class:`~oacmab.component.ParamError` becomes a
    :class:`FieldError` under ``where`` (the config section it came from), e.g.
    ``scenarios[0].theta_high``."""
    try:
        return factory(**kwargs)
    except ParamError as exc:
        raise FieldError(f"{where}.{exc.field}", exc.value, exc.allowed) from None


# ---- loading ---------------------------------------------------------------------------------


def parse_config(data: dict[str, Any], source: str | None = None) -> ExperimentConfig:
    """Validate a decoded TOML document (or the ``config`` of a manifest)."""
    try:
        return ExperimentConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, ExperimentConfig, source)) from None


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
