"""Replay and export of a mission's event log.

Two replays: the server's, which brings its cached state up to the committed log
(:func:`committed_events`, :func:`apply_events`, every stored digest checked), and
``oacmab mission replay`` (:func:`replay`), which recomputes a whole mission from its events
with the library, without snapshots, and also checks every decision and gamma1.
"""

from __future__ import annotations

import io
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import Connection, select

from ..atomic import atomic_write
from .base import DivergedError, EventRecord, MissionStorage
from .engine import MissionState
from .models import EVENT_RECORD, Event

__all__ = ["ReplayResult", "apply_events", "committed_events", "export_events", "replay"]


def committed_events(conn: Connection, mission_id: int, after: int, upto: int) -> list[EventRecord]:
    """The committed events ``after < seq <= upto`` of the mission, in order."""
    rows = conn.execute(
        select(*EVENT_RECORD)
        .where(Event.mission_id == mission_id, Event.seq > after, Event.seq <= upto)
        .order_by(Event.seq)
    ).all()
    return [EventRecord(*row) for row in rows]


def apply_events(state: MissionState, events: Sequence[EventRecord], mission: str) -> None:
    """Apply ``events`` (the next ones of the log) to ``state``; a :class:`DivergedError`
    when one does not give its stored digest (``state`` is then half-changed and must be
    dropped)."""
    for ev in events:
        _, digest = state.apply(ev.kind, ev.site, ev.label, ev.negative, ev.user)
        if digest != ev.digest or state.n_events != ev.seq:
            raise DivergedError(f"event {ev.seq} of mission {mission!r} does not replay")


@dataclass(frozen=True)
class ReplayResult:
    """``ok`` when every event's recomputed digest, gamma1 and decision equal the stored ones
    and the final state equals the mission's served counters."""

    ok: bool
    n_events: int
    message: str


def replay(store: MissionStorage, name: str) -> ReplayResult:
    """Recompute the beliefs of mission ``name`` from its events with the library."""
    info = store.require_mission(name)
    state = MissionState.initial(info.spec)
    events = store.events(info, 0, limit=10**9)
    for ev in events:
        result, digest = state.apply(ev.kind, ev.site, ev.label, ev.negative, ev.user)
        where = f"event {ev.seq} ({ev.kind})"
        if ev.seq != state.n_events:
            return ReplayResult(False, state.n_events, f"{where}: gap in the log")
        if ev.kind == "decision":
            step, site, scores = result
            stored = json.loads(ev.scores or "null")
            same = [None if s != s else float(s) for s in scores] == stored  # NaN -> None
            if (step, site) != (ev.step, ev.site) or not same:
                return ReplayResult(False, ev.seq, f"{where}: decision differs")
        if ev.kind == "report":
            gamma1 = result
            if gamma1 != ev.gamma1:
                return ReplayResult(False, ev.seq, f"{where}: gamma1 {gamma1} != {ev.gamma1}")
        if digest != ev.digest:
            return ReplayResult(False, ev.seq, f"{where}: beliefs differ from the served state")
    n_events, n_decisions, chain = store.counters(info)
    if (state.n_events, state.n_decisions, state.chain) != (n_events, n_decisions, chain):
        return ReplayResult(False, state.n_events, "final state differs from the served state")
    return ReplayResult(
        True,
        state.n_events,
        f"mission {name!r}: {state.n_events} events replayed; beliefs equal the served state",
    )


def export_events(store: MissionStorage, name: str, out: Path) -> Path:
    """Write the events of mission ``name`` to ``out/events.parquet`` (atomically)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    info = store.require_mission(name)
    events = store.events(info, 0, limit=10**9)
    table = pa.table(
        {
            "event_id": pa.array([e.seq for e in events], pa.int64()),
            "kind": pa.array([e.kind for e in events], pa.string()),
            "site": pa.array([e.site for e in events], pa.int64()),
            "site_name": pa.array([info.spec.sites[e.site].name for e in events], pa.string()),
            "label": pa.array([e.label for e in events], pa.int64()),
            "negative": pa.array([e.negative for e in events], pa.bool_()),
            "user": pa.array([e.user for e in events], pa.string()),
            "time": pa.array([e.time for e in events], pa.float64()),
            "step": pa.array([e.step for e in events], pa.int64()),
            "gamma1": pa.array([e.gamma1 for e in events], pa.float64()),
            "scores": pa.array([e.scores for e in events], pa.string()),
            "digest": pa.array([e.digest for e in events], pa.string()),
        }
    )
    buf = io.BytesIO()
    pq.write_table(table, buf)
    out.mkdir(parents=True, exist_ok=True)
    return atomic_write(out / "events.parquet", buf.getvalue())
