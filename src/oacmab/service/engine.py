"""The mission's beliefs as a deterministic function of its event log.

The only places that know how the library's :class:`~oacmab.Agent` is built and asked for a
decision are :func:`build_agent` and :func:`decide`; everything else goes through
:class:`MissionState`, which applies one event at a time and returns the digest of what
changed. Replaying the same events in the same order through a fresh state gives the same
beliefs bit for bit (the library is deterministic), hence the same digests: that is what
``oacmab mission replay`` checks.

Decision randomness: step t draws from ``np.random.default_rng([seed, t])``, so a decision
depends only on the mission seed, the step and the beliefs, and a replay reproduces it.
"""

from __future__ import annotations

import hashlib
import inspect
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
from scipy.special import softmax

from ..agent import Agent, IsotropicPrior, Preference
from ..fusion import FUSIONS, REPORTERS, FusionInfo
from ..mixture import GaussianMixture
from ..policy import POLICIES, Policy
from ..reduction import REDUCERS
from .mission import MissionSpec

__all__ = ["MissionState", "build_agent", "decide", "decision_rng", "psi_summary"]


def make_policy(spec: MissionSpec) -> Policy:
    """The mission's policy component (its parameters validated by the library)."""
    return cast(Policy, POLICIES.create(spec.policy.name, **spec.policy.params))


def make_reporters(spec: MissionSpec, only: str | None = None) -> dict[str, Any]:
    """The declared reporters (token users) as the library's reporter components."""
    return {
        user: REPORTERS.create(r.name, **r.params)
        for user, r in spec.reporters.items()
        if only is None or user == only
    }


def build_agent(spec: MissionSpec) -> Agent:
    """The library agent of a mission, with every site at its prior."""
    fusion_params = {"fp_rate": spec.fusion.fp_rate} if spec.fusion.name == "psda" else {}
    return Agent(
        np.asarray(spec.contexts, dtype=float),
        spec.n_labels,
        spec.preferred_index,
        policy=make_policy(spec),
        fusion=FUSIONS.create(spec.fusion.name, **fusion_params),
        reducer=REDUCERS.create(spec.reduction.name, max_components=spec.reduction.max_components),
        prior=IsotropicPrior(mean=spec.prior.mean, cov_scale=spec.prior.cov_scale),
        preference=Preference(epsilon=spec.preference_epsilon),
        reporters=make_reporters(spec) or None,
    )


def supports_negative() -> bool:
    """Whether the library fuses negative reports (it does since issue 10; kept for the API's
    422 path, which a library without them would take)."""
    return "negative" in inspect.signature(Agent.report).parameters


def gamma1_of(result: FusionInfo) -> float | None:
    """PSDA's gamma1 of a fused report (None for the other fusion rules)."""
    return None if result.gamma1 is None else float(result.gamma1)


def decision_rng(seed: int, step: int) -> np.random.Generator:
    """The generator of the decision of ``step`` (1-based)."""
    return np.random.default_rng([int(seed), int(step)])


def decide(agent: Agent, rng: np.random.Generator) -> tuple[int, np.ndarray]:
    """The next site and the policy's scores of every site, shape (K,) (the policy's
    :class:`~oacmab.policy.Decision`: EFE for active inference, lower is better; the sampled
    psi for Thompson sampling; the UCB index; ...)."""
    d = agent.decide(rng)
    return int(d.site), np.asarray(d.scores, dtype=float)


def _digest(*parts: Any) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(
            np.ascontiguousarray(p).tobytes() if isinstance(p, np.ndarray) else repr(p).encode()
        )
    return h.hexdigest()[:32]


def psi_summary(
    beliefs: tuple[GaussianMixture, ...],
    contexts: np.ndarray,
    preferred_label: int,
    seed: int,
    version: int,
    n_samples: int = 2000,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""Posterior mean and 90 % credible interval of :math:`\psi_k` for every site.

    Monte Carlo over :math:`\theta_k \sim q(\theta_k)` (``n_samples`` draws, a generator seeded
    by the mission seed and the state version, so the same state gives the same numbers).
    Returns (mean, low, high), each (K,).
    """
    rng = np.random.default_rng([int(seed), int(version), 1])
    c = contexts.shape[1]
    mean, low, high = (np.empty(len(beliefs)) for _ in range(3))
    for k, belief in enumerate(beliefs):
        theta = belief.sample(rng, n_samples).reshape(n_samples, c, belief.dim // c)
        psi = softmax(np.einsum("ncf,c->nf", theta, contexts[k]), axis=1)
        p = psi[:, preferred_label]
        mean[k] = float(p.mean())
        low[k], high[k] = np.quantile(p, [0.05, 0.95])
    return mean, low, high


@dataclass
class MissionState:
    """The served state of one mission: the agent after ``n_events`` events, and tallies."""

    spec: MissionSpec
    agent: Agent
    n_events: int = 0
    n_decisions: int = 0
    chain: str = ""
    visits: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    reports: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    scores: np.ndarray = field(default_factory=lambda: np.zeros(0))
    last_site: int | None = None

    @classmethod
    def initial(cls, spec: MissionSpec) -> MissionState:
        k = spec.n_sites
        return cls(
            spec=spec,
            agent=build_agent(spec),
            visits=np.zeros(k, dtype=np.int64),
            reports=np.zeros(k, dtype=np.int64),
            scores=np.full(k, np.nan),
        )

    def _site_digest(self, k: int) -> str:
        b = self.agent.beliefs[k]
        a = self.agent
        return _digest(
            np.asarray(b.weights),
            np.asarray(b.means),
            np.asarray(b.covs),
            np.asarray([a.counts[k], a.successes[k]]),
        )

    def _advance(self, digest: str) -> str:
        self.n_events += 1
        self.chain = hashlib.sha256((self.chain + digest).encode()).hexdigest()[:32]
        return digest

    def decide(self) -> tuple[int, int, np.ndarray, str]:
        """Make the next decision: (step, site, scores, digest); counts as one event."""
        step = self.n_decisions + 1
        site, scores = decide(self.agent, decision_rng(self.spec.seed, step))
        self.n_decisions = step
        self.scores = scores
        self.last_site = site
        return step, site, scores, self._advance(_digest(step, site, scores))

    def observe(self, site: int, label: int) -> str:
        self.agent.observe(site, label)
        self.visits[site] += 1
        return self._advance(self._site_digest(site))

    def report(
        self, site: int, label: int, negative: bool = False, user: str | None = None
    ) -> tuple[float | None, str]:
        """Fuse a scientist's report ("site shows label", or with ``negative`` "does not");
        ``user`` is passed as the reporter when the mission declares reporters."""
        kwargs: dict[str, Any] = {"negative": True} if negative else {}
        if self.spec.reporters:
            kwargs["reporter"] = user
        report: Any = self.agent.report
        result = report(site, label, **kwargs)
        gamma1 = gamma1_of(result)
        self.reports[site] += 1
        return gamma1, self._advance(_digest(gamma1, self._site_digest(site)))

    def apply(
        self,
        kind: str,
        site: int,
        label: int | None,
        negative: bool = False,
        user: str | None = None,
    ) -> tuple[Any, str]:
        """Apply a stored event; returns (its result, its digest)."""
        if kind == "decision":
            step, k, scores, d = self.decide()
            return (step, k, scores), d
        if kind == "observation":
            assert label is not None
            return None, self.observe(site, label)
        if kind == "report":
            assert label is not None
            return self.report(site, label, negative, user)
        raise ValueError(f"unknown event kind {kind!r}")


def warm_up() -> None:
    """Run every compiled kernel once (decision, reading, report) so that the first request
    does not wait for the JIT compiler."""
    from .mission import MissionSpec

    spec = MissionSpec.model_validate(
        {
            "name": "warm-up",
            "labels": ["a", "b", "c"],
            "x_common": [1.0, 0.0],
            "sites": [{"name": "s0", "x": [0.0, 1.0]}, {"name": "s1", "x": [1.0, 0.0]}],
            "reduction": {"max_components": 2},
        }
    )
    state = MissionState.initial(spec)
    for _ in range(2):
        _, site, _, _ = state.decide()
        state.observe(site, 0)
        state.report(site, 1)
        if supports_negative():
            state.report(site, 2, negative=True)
