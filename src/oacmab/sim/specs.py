"""Frozen, picklable specifications of a simulated OA-CMAB experiment.

They are plain values, validated on construction (``ValueError`` naming the field), so a
process pool or a Dask worker can receive them as they are.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal, get_args

from ..agent import FUSIONS, REDUCTIONS, Agent, default_prior
from ..policy import (
    UCB1,
    ActiveInference,
    EpsilonGreedy,
    Oracle,
    Policy,
    RandomPolicy,
    SoftmaxExploration,
    ThompsonSampling,
)

PolicyName = Literal["aif", "ts", "ucb", "egreedy", "softmax", "random", "oracle"]
FusionName = Literal["none", "naive", "psda"]
POLICY_NAMES: tuple[str, ...] = get_args(PolicyName)


def _require(ok: bool, name: str, value: Any, allowed: str) -> None:
    if not ok:
        raise ValueError(f"{name} = {value!r}: must be {allowed}")


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_real(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


@dataclass(frozen=True)
class ScenarioSpec:
    r"""How the true sites are drawn (Sec. IV-B).

    Attributes
    ----------
    n_sites, n_context, n_labels
        K >= 2. C >= 1. F >= 2.
    preferred_label
        :math:`f_p` in 0..F-1.
    theta_low, theta_high
        :math:`\Theta_k` entries ~ U(theta_low, theta_high) (paper: 0, 1).
    context_prob
        each element of :math:`x_c` and :math:`x_k` is 1 with this probability,
        else 0 (paper: 0.5, "binary with uniform probability").
    """

    n_sites: int
    n_context: int
    n_labels: int
    preferred_label: int = 0
    theta_low: float = 0.0
    theta_high: float = 1.0
    context_prob: float = 0.5

    def __post_init__(self) -> None:
        _require(_is_int(self.n_sites) and self.n_sites >= 2, "n_sites", self.n_sites, ">= 2")
        _require(
            _is_int(self.n_context) and self.n_context >= 1, "n_context", self.n_context, ">= 1"
        )
        _require(_is_int(self.n_labels) and self.n_labels >= 2, "n_labels", self.n_labels, ">= 2")
        _require(
            _is_int(self.preferred_label) and 0 <= self.preferred_label < self.n_labels,
            "preferred_label",
            self.preferred_label,
            f"in 0..{self.n_labels - 1}",
        )
        _require(
            _is_real(self.theta_low)
            and _is_real(self.theta_high)
            and self.theta_low <= self.theta_high,
            "theta_high",
            self.theta_high,
            f"a finite number >= theta_low = {self.theta_low!r}",
        )
        _require(
            _is_real(self.context_prob) and 0 <= self.context_prob <= 1,
            "context_prob",
            self.context_prob,
            "in [0, 1]",
        )


@dataclass(frozen=True)
class ChannelSpec:
    r"""The scientists' channel (Sec. IV-B, docs/math.md, 'Where the paper is silent').

    Attributes
    ----------
    enabled
        whether any report is sent.
    downlink_interval
        :math:`\Delta`, the lander downlinks after every :math:`\Delta`-th step.
    report_delay
        :math:`\delta`, reports arrive :math:`\delta` steps after the downlink.
    fp_rate
        the true probability that a report is wrong (then uniform over the F labels).
    reports_per_visit
        reports per downlinked visit (or per site, with report_on = "all").
    report_on
        "visited" (one report per visit in the downlinked window) or "all" (every
        site, at every downlink).
    """

    enabled: bool = True
    downlink_interval: int = 4
    report_delay: int = 2
    fp_rate: float = 0.0
    reports_per_visit: int = 1
    report_on: Literal["visited", "all"] = "visited"

    def __post_init__(self) -> None:
        _require(isinstance(self.enabled, bool), "enabled", self.enabled, "true or false")
        _require(
            _is_int(self.downlink_interval) and self.downlink_interval >= 1,
            "downlink_interval",
            self.downlink_interval,
            ">= 1",
        )
        _require(
            _is_int(self.report_delay) and self.report_delay >= 0,
            "report_delay",
            self.report_delay,
            ">= 0",
        )
        _require(
            _is_real(self.fp_rate) and 0 <= self.fp_rate <= 1, "fp_rate", self.fp_rate, "in [0, 1]"
        )
        _require(
            _is_int(self.reports_per_visit) and self.reports_per_visit >= 1,
            "reports_per_visit",
            self.reports_per_visit,
            ">= 1",
        )
        _require(
            self.report_on in ("visited", "all"), "report_on", self.report_on, "visited or all"
        )


@dataclass(frozen=True)
class PolicyParams:
    """Parameters of the policies (defaults: the paper and docs/math.md,
    'Where the paper is silent')."""

    epsilon: float = 0.25
    ucb_c: float = 0.8
    softmax_temperature: float = 0.1
    aif_selection: Literal["argmin", "sample"] = "argmin"
    aif_gamma: float = 30.0
    efe_renormalize: bool = False

    def __post_init__(self) -> None:
        _require(
            _is_real(self.epsilon) and 0 <= self.epsilon <= 1, "epsilon", self.epsilon, "in [0, 1]"
        )
        _require(_is_real(self.ucb_c) and self.ucb_c >= 0, "ucb_c", self.ucb_c, ">= 0")
        _require(
            _is_real(self.softmax_temperature) and self.softmax_temperature > 0,
            "softmax_temperature",
            self.softmax_temperature,
            "> 0",
        )
        _require(
            self.aif_selection in ("argmin", "sample"),
            "aif_selection",
            self.aif_selection,
            "argmin or sample",
        )
        _require(
            _is_real(self.aif_gamma) and self.aif_gamma > 0, "aif_gamma", self.aif_gamma, "> 0"
        )
        _require(
            isinstance(self.efe_renormalize, bool),
            "efe_renormalize",
            self.efe_renormalize,
            "true or false",
        )


@dataclass(frozen=True)
class BeliefParams:
    """Priors, reduction and the assumed FP of the agents' beliefs.

    prior_mean, prior_cov_scale : every site's prior :math:`N(m 1, s I)` (default 0.5, 5).
    reduction : "runnalls" or "salmond"; max_components : the reduction threshold (10).
    assumed_fp_rate : the FP the agent assumes; None means the channel's true fp_rate.
    preference_epsilon : :math:`p_{ev}(o)` for :math:`o \\ne f_p` (0.01).
    """

    prior_mean: float = 0.5
    prior_cov_scale: float = 5.0
    reduction: Literal["runnalls", "salmond"] = "runnalls"
    max_components: int = 10
    assumed_fp_rate: float | None = None
    preference_epsilon: float = 0.01

    def __post_init__(self) -> None:
        _require(_is_real(self.prior_mean), "prior_mean", self.prior_mean, "a finite number")
        _require(
            _is_real(self.prior_cov_scale) and self.prior_cov_scale > 0,
            "prior_cov_scale",
            self.prior_cov_scale,
            "> 0",
        )
        _require(self.reduction in REDUCTIONS, "reduction", self.reduction, "runnalls or salmond")
        _require(
            _is_int(self.max_components) and self.max_components >= 1,
            "max_components",
            self.max_components,
            ">= 1",
        )
        if self.assumed_fp_rate is not None:
            _require(
                _is_real(self.assumed_fp_rate) and 0 <= self.assumed_fp_rate <= 1,
                "assumed_fp_rate",
                self.assumed_fp_rate,
                "in [0, 1] (or unset: the true fp_rate)",
            )
        # The exact bound, epsilon < 1/F, depends on F: checked when an agent is built.
        _require(
            _is_real(self.preference_epsilon) and 0 < self.preference_epsilon < 1,
            "preference_epsilon",
            self.preference_epsilon,
            "in (0, 1/F)",
        )


@dataclass(frozen=True)
class AgentSpec:
    """An agent of a simulation: a policy, a fusion rule, and their parameters."""

    policy: PolicyName
    fusion: FusionName = "none"
    policy_params: PolicyParams = field(default_factory=PolicyParams)
    belief_params: BeliefParams = field(default_factory=BeliefParams)

    def __post_init__(self) -> None:
        _require(self.policy in POLICY_NAMES, "policy", self.policy, f"one of {POLICY_NAMES}")
        _require(self.fusion in FUSIONS, "fusion", self.fusion, f"one of {FUSIONS}")

    @property
    def name(self) -> str:
        """``'<policy>/<fusion>'``, e.g. ``'aif/psda'``."""
        return f"{self.policy}/{self.fusion}"

    @classmethod
    def parse(
        cls,
        name: str,
        policy_params: PolicyParams | None = None,
        belief_params: BeliefParams | None = None,
    ) -> AgentSpec:
        """``AgentSpec.parse('aif/psda')``; a bare policy name means fusion ``none``."""
        if not isinstance(name, str):
            raise ValueError(f"agent = {name!r}: must be a string '<policy>/<fusion>'")
        policy, _, fusion = name.strip().partition("/")
        fusion = fusion or "none"
        if policy not in POLICY_NAMES or fusion not in FUSIONS:
            raise ValueError(
                f"agent = {name!r}: must be '<policy>/<fusion>' with policy one of "
                f"{', '.join(POLICY_NAMES)} and fusion one of {', '.join(FUSIONS)}"
            )
        return cls(
            policy,  # type: ignore[arg-type]
            fusion,  # type: ignore[arg-type]
            policy_params or PolicyParams(),
            belief_params or BeliefParams(),
        )

    def make_policy(self) -> Policy:
        p = self.policy_params
        policy: Policy
        if self.policy == "aif":
            policy = ActiveInference(p.aif_selection, p.aif_gamma, p.efe_renormalize)
        elif self.policy == "ts":
            policy = ThompsonSampling()
        elif self.policy == "ucb":
            policy = UCB1(p.ucb_c)
        elif self.policy == "egreedy":
            policy = EpsilonGreedy(p.epsilon)
        elif self.policy == "softmax":
            policy = SoftmaxExploration(p.softmax_temperature)
        elif self.policy == "random":
            policy = RandomPolicy()
        else:
            policy = Oracle()
        return policy

    def make_agent(
        self,
        contexts: Any,
        n_labels: int,
        preferred_label: int,
        true_fp_rate: float,
        true_psi: Any = None,
    ) -> Agent:
        """The online agent this spec describes, for sites with ``contexts`` (K, C)."""
        b = self.belief_params
        fp = true_fp_rate if b.assumed_fp_rate is None else b.assumed_fp_rate
        return Agent(
            contexts,
            n_labels,
            preferred_label,
            self.make_policy(),
            fusion=self.fusion,
            fp_rate=fp,
            prior=default_prior(contexts.shape[1] * n_labels, b.prior_mean, b.prior_cov_scale),
            reduction=b.reduction,
            max_components=b.max_components,
            preference_epsilon=b.preference_epsilon,
            true_psi=true_psi,
        )
