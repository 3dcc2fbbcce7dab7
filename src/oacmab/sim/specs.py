"""Frozen, picklable specifications of a simulated OA-CMAB experiment.

They are components (:mod:`oacmab.component`): every parameter is declared once, with its
default, constraint and doc, and checked on construction (``ParamError``, a ``ValueError``
naming the field). The config schema of ``oacmab run`` is derived from these declarations.
A process pool or a Dask worker receives them as they are.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from ..agent import Agent, IsotropicPrior, Preference
from ..component import Component, ParamError, param
from ..fusion import FUSIONS, Fusion, NoFusion
from ..policy import POLICIES, Policy
from ..reduction import Reducer, Runnalls


@dataclass(frozen=True)
class ScenarioSpec(Component):
    r"""How the true sites are drawn (Sec. IV-B): :math:`\Theta_k` entries uniform on
    ``[theta_low, theta_high]``, binary contexts :math:`x_c`, :math:`x_k`."""

    n_sites: int = param(doc="K: number of candidate search sites (arms).", ge=2)
    n_context: int = param(doc="C: length of the context vectors.", ge=1)
    n_labels: int = param(doc="F: number of science categories (labels).", ge=2)
    preferred_label: int = param(0, "f_p: the label scientists want (reward 1), in 0..F-1.", ge=0)
    theta_low: float = param(0.0, "True Theta_k entries ~ U(theta_low, theta_high).")
    theta_high: float = param(1.0, "Upper end of the true Theta_k entries.")
    context_prob: float = param(
        0.5, "P(element = 1) of the binary contexts x_c and x_k (paper: 0.5).", ge=0.0, le=1.0
    )

    def validate(self) -> None:
        if self.preferred_label >= self.n_labels:
            raise ParamError(
                "preferred_label",
                self.preferred_label,
                f"must be a label in 0..{self.n_labels - 1} (n_labels = {self.n_labels})",
            )
        if not self.theta_low <= self.theta_high:
            raise ParamError(
                "theta_high", self.theta_high, f"must be >= theta_low = {self.theta_low!r}"
            )


@dataclass(frozen=True)
class ChannelSpec(Component):
    r"""The scientists' channel (Sec. IV-B): after every :math:`\Delta`-th step the visits of
    the last :math:`\Delta` steps are downlinked; :math:`\delta` steps later one report per
    visit arrives, wrong (uniform over the F labels) with probability ``fp_rate``."""

    enabled: bool = param(True, "Whether scientists' reports arrive at all.")
    downlink_interval: int = param(
        4, "Delta: steps between downlinks of the lander's data (paper: 4).", ge=1
    )
    report_delay: int = param(
        2, "delta: steps from a downlink to its reports' arrival (paper: 2).", ge=0
    )
    fp_rate: float = param(
        0.0,
        "True FP rate p(zeta=0): a report is uniform over the F labels with this probability, "
        "else drawn from the site's true label distribution.",
        ge=0.0,
        le=1.0,
    )
    reports_per_visit: int = param(1, "Reports per reported visit.", ge=1)
    report_on: str = param(
        "visited",
        "Which sites are reported on: 'visited' (each visit in the downlinked window, the "
        "paper) or 'all' (every site at each downlink).",
        choices=("visited", "all"),
    )


@dataclass(frozen=True)
class AgentSpec:
    """An agent of a simulation: its components and settings, all frozen values.

    ``assumed_fp_rate`` is the report FP rate the fusion rule assumes; None means the
    channel's true rate (resolved when the agent is made).
    """

    policy: Policy
    fusion: Fusion = field(default_factory=NoFusion)
    reducer: Reducer = field(default_factory=Runnalls)
    prior: IsotropicPrior = field(default_factory=IsotropicPrior)
    preference: Preference = field(default_factory=Preference)
    assumed_fp_rate: float | None = None

    def __post_init__(self) -> None:
        for role, value, base in (
            ("policy", self.policy, Policy),
            ("fusion", self.fusion, Fusion),
            ("reducer", self.reducer, Reducer),
            ("prior", self.prior, IsotropicPrior),
            ("preference", self.preference, Preference),
        ):
            if not isinstance(value, base):
                raise TypeError(f"{role} must be a {base.__name__}, got {value!r}")

    @property
    def name(self) -> str:
        """``'<policy>/<fusion>'``, e.g. ``'aif/psda'``."""
        return f"{self.policy.name}/{self.fusion.name}"

    @classmethod
    def parse(cls, name: str, **settings: Any) -> AgentSpec:
        """``AgentSpec.parse('aif/psda')``: the registered policy and fusion rule with their
        default parameters (a bare policy name means fusion ``none``). ``settings`` are the
        other fields (reducer, prior, preference, assumed_fp_rate)."""
        policy, fusion = parse_agent_name(name)
        return cls(POLICIES.get(policy)(), FUSIONS.get(fusion)(), **settings)

    def make_agent(
        self,
        contexts: Any,
        n_labels: int,
        preferred_label: int,
        true_fp_rate: float,
        true_psi: Any = None,
    ) -> Agent:
        """The online agent this spec describes, for sites with ``contexts`` (K, C)."""
        fp = true_fp_rate if self.assumed_fp_rate is None else self.assumed_fp_rate
        return Agent(
            contexts,
            n_labels,
            preferred_label,
            self.policy,
            fusion=self.fusion.assuming_fp_rate(fp),
            reducer=self.reducer,
            prior=self.prior,
            preference=self.preference,
            true_psi=true_psi,
        )


def parse_agent_name(name: Any) -> tuple[str, str]:
    """``'aif/psda'`` -> ``('aif', 'psda')``; ``'ts'`` -> ``('ts', 'none')``.

    A ``ValueError`` names the registered policies and fusion rules when either is unknown.
    """
    if not isinstance(name, str):
        raise ValueError(f"agent = {name!r}: must be a string '<policy>/<fusion>'")
    policy, _, fusion = name.strip().partition("/")
    fusion = fusion or "none"
    if policy not in POLICIES or fusion not in FUSIONS:
        raise ValueError(
            f"agent = {name!r}: must be '<policy>/<fusion>' with policy one of "
            f"{', '.join(POLICIES.names())} and fusion one of {', '.join(FUSIONS.names())}"
        )
    return policy, fusion
