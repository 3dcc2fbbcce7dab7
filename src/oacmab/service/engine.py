"""The mission's beliefs as a deterministic function of its event log.

The agent is built in one place, :meth:`MissionSpec.make_agent`: the mission's
:class:`~oacmab.sim.AgentSpec` makes it, as in a simulation, and the mission's reporters are
declared to it; it is asked for a decision only by :func:`decide`. Everything else goes
through :class:`MissionState`, which applies one event at a time and returns the digest of
what changed. Replaying the same events in the same order through a fresh state gives the
same beliefs bit for bit (the library is deterministic), hence the same digests: that is what
``oacmab mission replay`` checks.

Decision randomness: step t draws from ``np.random.default_rng([seed, t])``, so a decision
depends only on the mission seed, the step and the beliefs, and a replay reproduces it.
"""

from __future__ import annotations

import copy
import hashlib
import inspect
import io
import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.special import softmax

from ..agent import Agent
from ..agent.agent import LOG_ENTRIES, agent_checksum, read_hierarchy, restore_generator
from ..fusion import REPORTERS, FusionInfo
from ..mixture import GaussianMixture
from .mission import MissionSpec, parse_mission

__all__ = [
    "SNAPSHOT_FORMAT",
    "MissionState",
    "belief_summary",
    "decide",
    "decision_rng",
]

#: The format of a stored snapshot of the served state (:meth:`MissionState.to_snapshot`).
SNAPSHOT_FORMAT = "oacmab-mission-state/1"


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


def next_chain(chain: str, digest: str) -> str:
    """The running digest of the log after an event of ``digest`` (``chain`` before it)."""
    return hashlib.sha256((chain + digest).encode()).hexdigest()[:32]


def spec_digest(spec: MissionSpec) -> str:
    """SHA-256 of the mission file as stored (the snapshot of one mission fits no other)."""
    return hashlib.sha256(spec.to_json().encode()).hexdigest()


def belief_summary(
    beliefs: tuple[GaussianMixture, ...],
    contexts: np.ndarray,
    preferred_label: int,
    seed: int,
    version: int,
    n_samples: int = 2000,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    r"""Posterior mean and 90 % credible interval of :math:`\psi_k` for every site, (K,)
    each, and every site's predicted label distribution :math:`E_q[p(o = f \mid \theta_k;
    x_k)]`, (K, F).

    Monte Carlo over :math:`\theta_k \sim q(\theta_k)` (``n_samples`` draws, a generator seeded
    by the mission seed and the state version, so the same state gives the same numbers).
    """
    rng = np.random.default_rng([int(seed), int(version), 1])
    c = contexts.shape[1]
    mean, low, high = (np.empty(len(beliefs)) for _ in range(3))
    predicted = np.empty((len(beliefs), beliefs[0].dim // c))
    for k, belief in enumerate(beliefs):
        theta = belief.sample(rng, n_samples).reshape(n_samples, c, belief.dim // c)
        psi = softmax(np.einsum("ncf,c->nf", theta, contexts[k]), axis=1)
        p = psi[:, preferred_label]
        mean[k] = float(p.mean())
        low[k], high[k] = np.quantile(p, [0.05, 0.95])
        predicted[k] = psi.mean(axis=0)
    return mean, low, high, predicted


def _snapshot_entries(data: bytes, checksum: str) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The arrays of a snapshot and its meta table, once its checksum and format are right
    (a ``ValueError`` saying why otherwise)."""
    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        entries = {name: np.array(npz[name]) for name in npz.files}
    if "checksum" not in entries or "meta" not in entries:
        raise ValueError("no checksum or meta entry")
    if str(entries["checksum"]) != checksum or agent_checksum(entries) != checksum:
        raise ValueError("checksum mismatch: the snapshot was changed or damaged")
    meta = json.loads(str(entries["meta"]))
    if meta.get("format") != SNAPSHOT_FORMAT:
        raise ValueError(f"format {meta.get('format')!r}, expected {SNAPSHOT_FORMAT!r}")
    return entries, meta


def _entry(
    entries: dict[str, np.ndarray], name: str, shape: tuple[int, ...], dtype: Any
) -> np.ndarray:
    """A C-contiguous copy of the snapshot array ``name``, which must have ``shape`` and
    ``dtype``."""
    arr = entries[name]
    if arr.shape != shape or arr.dtype != np.dtype(dtype):
        raise ValueError(f"{name}: {arr.dtype} {arr.shape}, expected {dtype} {shape}")
    return np.array(arr, order="C")


def _snapshot_beliefs(
    entries: dict[str, np.ndarray], n_sites: int, dim: int
) -> tuple[GaussianMixture, ...]:
    """The ``n_sites`` beliefs of a snapshot (mixtures of dimension ``dim``), validated and
    bit for bit as stored."""
    beliefs = []
    for k in range(n_sites):
        w = entries[f"weights_{k}"]
        m, c = entries[f"means_{k}"], entries[f"covs_{k}"]
        if m.ndim != 2 or m.shape[1] != dim:
            raise ValueError(f"means_{k}: shape {m.shape}, expected (M, {dim})")
        GaussianMixture(w, m, c)  # validates (shapes, weights, SPD) ...
        w, m, c = (np.array(x, dtype=np.float64, order="C") for x in (w, m, c))
        beliefs.append(GaussianMixture.unchecked(w, m, c))  # ... and keeps the exact bits
    return tuple(beliefs)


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
        """The state before the first event: every site at its prior."""
        k = spec.n_sites
        return cls(
            spec=spec,
            agent=spec.make_agent(),
            visits=np.zeros(k, dtype=np.int64),
            reports=np.zeros(k, dtype=np.int64),
            scores=np.full(k, np.nan),
        )

    def clone(self) -> MissionState:
        """An independent copy, cheap: beliefs are immutable mixtures (shared); the arrays
        updated in place (counts, tallies) are copied; the reporters' table is copied (its
        values are immutable and replaced, never changed); components are stateless."""
        agent = copy.copy(self.agent)
        for name, value in vars(agent).items():
            if isinstance(value, np.ndarray) and value.flags.writeable:
                setattr(agent, name, value.copy())
            elif isinstance(value, dict):
                setattr(agent, name, dict(value))
        new = copy.copy(self)
        new.agent = agent
        new.visits, new.reports, new.scores = (
            self.visits.copy(),
            self.reports.copy(),
            self.scores.copy(),
        )
        return new

    # ------------------------------------------------------------------ snapshots
    def to_snapshot(self) -> tuple[bytes, str]:
        """The state serialised without pickle (``np.savez`` of float64/int64 arrays and one
        JSON string; ``allow_pickle=False``) and the SHA-256 of its entries."""
        a = self.agent
        meta = {
            "format": SNAPSHOT_FORMAT,
            "spec": spec_digest(self.spec),
            "n_events": self.n_events,
            "n_decisions": self.n_decisions,
            "chain": self.chain,
            "last_site": self.last_site,
            "n_steps": a.n_steps,
            "preferred_label": a.preferred_label,
            "reporters": {n: r.to_dict() for n, r in a.reporters.items()},
        }
        if a.update_rng is not None:  # VB-IS: its generator, where it stopped
            meta["update_rng"] = a.update_rng.bit_generator.state
        arrays: dict[str, np.ndarray] = {
            "meta": np.array(json.dumps(meta, sort_keys=True)),
            "counts": a.counts,
            "successes": a.successes,
            "label_counts": a.label_counts,
            "label_trials": a.label_trials,
            **dict(zip(LOG_ENTRIES, a.evidence_log, strict=True)),
            "visits": self.visits,
            "reports": self.reports,
            "scores": self.scores,
        }
        for k, b in enumerate(a.beliefs):
            arrays[f"weights_{k}"] = np.asarray(b.weights)
            arrays[f"means_{k}"] = np.asarray(b.means)
            arrays[f"covs_{k}"] = np.asarray(b.covs)
        arrays.update(a.hierarchy_entries())  # the agent's state beside the site beliefs
        checksum = agent_checksum(arrays)
        arrays["checksum"] = np.array(checksum)
        buffer = io.BytesIO()
        np.savez(buffer, allow_pickle=False, **arrays)
        return buffer.getvalue(), checksum

    def load_snapshot(self, data: bytes, checksum: str) -> None:
        """Put the snapshot ``data`` (of :meth:`to_snapshot`) in place of this state, which
        must be the initial state of the same mission. Raises ``ValueError`` saying why on
        any problem (then this state must not be used: it may be half-changed)."""
        spec, a = self.spec, self.agent
        entries, meta = _snapshot_entries(data, checksum)
        if meta["spec"] != spec_digest(spec):
            raise ValueError("written for another mission file")
        if meta["preferred_label"] != a.preferred_label:
            raise ValueError("another preferred label")
        n_sites, n_labels = spec.n_sites, spec.n_labels
        a.counts = _entry(entries, "counts", (n_sites,), np.float64)
        a.successes = _entry(entries, "successes", (n_sites,), np.float64)
        a.label_counts = _entry(entries, "label_counts", (n_sites, n_labels), np.float64)
        a.label_trials = _entry(entries, "label_trials", (n_sites, n_labels), np.float64)
        if LOG_ENTRIES[0] in entries:  # snapshots written before the evidence log have none
            steps_, sites, evidence = (entries[name] for name in LOG_ENTRIES)
            a.evidence_log = (steps_, sites, evidence)
        self.visits = _entry(entries, "visits", (n_sites,), np.int64)
        self.reports = _entry(entries, "reports", (n_sites,), np.int64)
        self.scores = _entry(entries, "scores", (n_sites,), np.float64)
        a.beliefs = _snapshot_beliefs(entries, n_sites, a.beliefs[0].dim)
        if a.model.belief.hierarchical:
            a.set_hierarchy(*read_hierarchy(entries, n_sites))
        if set(meta["reporters"]) != set(a.reporters):
            raise ValueError("other reporters than the mission declares")
        a.reporters = {n: REPORTERS.from_dict(meta["reporters"][n]) for n in a.reporters}
        if (a.update_rng is None) != ("update_rng" not in meta):
            raise ValueError(
                "a VB-IS generator state where the mission has none, or none where it has"
            )
        if a.update_rng is not None:
            a.state = a.state.replace(update_rngs=(restore_generator(meta["update_rng"]),))
        for name in ("n_events", "n_decisions", "n_steps"):
            if not isinstance(meta[name], int) or meta[name] < 0:
                raise ValueError(f"{name} must be a non-negative integer")
        a.n_steps = meta["n_steps"]
        self.n_events, self.n_decisions = meta["n_events"], meta["n_decisions"]
        self.chain = str(meta["chain"])
        last = meta["last_site"]
        if last is not None and not (isinstance(last, int) and 0 <= last < n_sites):
            raise ValueError(f"last_site {last!r} is not a site")
        self.last_site = last

    def event_digest(self, kind: str, site: int, gamma1: float | None) -> str:
        """The digest the last event of ``kind`` at ``site`` had if nothing changed the site
        since (decision: the last decision's; ``gamma1`` of a report as stored; unless
        :attr:`sites_apart`, the digest the last event at any site had, as it covers them
        all)."""
        if kind == "decision":
            assert self.last_site is not None
            return _digest(self.n_decisions, self.last_site, self.scores)
        if kind == "observation":
            return self._site_digest(site)
        return _digest(gamma1, self._site_digest(site))

    @property
    def sites_apart(self) -> bool:
        """Whether an event changes the beliefs of its own site only (per-site beliefs); with
        any other ``belief.sharing`` (one shared Theta, ...) one site's reading may move every
        site's belief, and an event's digest covers them all (:meth:`_site_digest`)."""
        return self.agent.model.belief.sharing == "per-site"

    def _site_digest(self, k: int) -> str:
        """The digest of site ``k`` after an event there: its belief and counts, or, unless
        :attr:`sites_apart`, every site's beliefs and counts (what the event may change)."""
        a = self.agent
        if not self.sites_apart:
            parts = [np.asarray(x) for b in a.beliefs for x in (b.weights, b.means, b.covs)]
            return _digest(*parts, np.asarray(a.counts), np.asarray(a.successes))
        b = a.beliefs[k]
        return _digest(
            np.asarray(b.weights),
            np.asarray(b.means),
            np.asarray(b.covs),
            np.asarray([a.counts[k], a.successes[k]]),
        )

    def _advance(self, digest: str) -> str:
        self.n_events += 1
        self.chain = next_chain(self.chain, digest)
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
    spec = parse_mission(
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
