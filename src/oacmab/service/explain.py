"""What the mission page explains: why the policy would pick each site now, and how the
beliefs and the reports came to be.

- :func:`explain_state`: for the served state, every site's predicted label distribution
  and, for active inference, its expected free energy split into risk (against the
  preference) and ambiguity, computed by the policy itself
  (:meth:`~oacmab.policy.ActiveInference.efe_terms_batch` on the state's own batch view, the
  computation its decisions make: the two terms sum to the score it would decide on now);
- :class:`MissionTrace`: the event log replayed incrementally (every event's stored digest
  checked, :func:`~oacmab.service.replay.apply_events`), keeping psi of every site at each
  decision and every report with the FP the agent assumed for it and the FP it assumes for
  that reporter after it (learned reporters change it).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..policy import ActiveInference
from .base import EventRecord
from .engine import MissionState, belief_summary
from .mission import MissionSpec
from .replay import apply_events

__all__ = ["MissionTrace", "ReportRow", "assumed_fp", "explain_state"]


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def assumed_fp(spec: MissionSpec, state: MissionState, user: str) -> float:
    """The FP the agent assumes for the next report of ``user``: its declared reporter's
    (given, or learned so far), else the fusion rule's assumed FP."""
    if spec.reporters and user in spec.reporters:
        return float(state.agent.reporter_fp_rates()[user])
    return float(spec.fusion.fp_rate)


def explain_state(state: MissionState) -> dict[str, Any]:
    """The policy's view of the served state (called under the state's lock): the state
    version ``n_events`` and, for active inference, risk, ambiguity and their sum, the EFE,
    (K,) each; None for the other policies."""
    agent = state.agent
    policy = agent.policy
    out: dict[str, Any] = {
        "n_events": state.n_events,
        "preference": [float(p) for p in agent.preference],
        "risk": None,
        "ambiguity": None,
        "efe": None,
    }
    if isinstance(policy, ActiveInference):
        terms = policy.efe_terms_batch(agent.state.view(agent.model.belief.shared))
        out["risk"] = [_num(v) for v in terms.risk[0]]
        out["ambiguity"] = [_num(v) for v in terms.ambiguity[0]]
        out["efe"] = [_num(v) for v in terms.efe[0]]
    return out


@dataclass(frozen=True)
class ReportRow:
    """One report of the log: its event, sender, site, label, polarity, PSDA's gamma1, the FP
    assumed for it and the FP the agent assumes for that sender's next report."""

    event_id: int
    time: float
    user: str
    site: int
    label: int
    negative: bool
    gamma1: float | None
    fp_assumed: float
    fp_after: float


@dataclass
class MissionTrace:
    """The log of one mission replayed up to event ``n_events``.

    Attributes
    ----------
    points : list of tuples
        One per decision: its step and psi's mean, low and high end (K,) each, of every site
        when it was taken (:func:`belief_summary` of that state, seeded by its version as the
        sites route is).
    decision_seqs : list of int
        The event number of each of those decisions.
    reports : list of ReportRow, in log order
    """

    spec: MissionSpec
    state: MissionState
    points: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)
    decision_seqs: list[int] = field(default_factory=list)
    reports: list[ReportRow] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    @classmethod
    def start(cls, spec: MissionSpec) -> MissionTrace:
        return cls(spec, MissionState.initial(spec))

    @property
    def n_events(self) -> int:
        return self.state.n_events

    def advance(self, events: list[EventRecord]) -> None:
        """Apply the next ``events`` of the log (call with :attr:`lock` held)."""
        spec, state = self.spec, self.state
        for ev in events:
            before = assumed_fp(spec, state, ev.user) if ev.kind == "report" else math.nan
            apply_events(state, [ev], spec.name)
            if ev.kind == "decision":
                agent = state.agent
                mean, low, high, _ = belief_summary(
                    agent.beliefs, agent.contexts, agent.preferred_label, spec.seed, ev.seq
                )
                assert ev.step is not None
                self.points.append((ev.step, mean, low, high))
                self.decision_seqs.append(ev.seq)
            elif ev.kind == "report":
                assert ev.label is not None
                self.reports.append(
                    ReportRow(
                        ev.seq,
                        ev.time,
                        ev.user,
                        ev.site,
                        ev.label,
                        bool(ev.negative),
                        ev.gamma1,
                        before,
                        assumed_fp(spec, state, ev.user),
                    )
                )
