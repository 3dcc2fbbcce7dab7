"""Replay and export of a mission's event log."""

from __future__ import annotations

import io
import json
from dataclasses import dataclass
from pathlib import Path

from ..atomic import atomic_write
from .engine import MissionState
from .store import Store

__all__ = ["ReplayResult", "export_events", "replay"]


@dataclass(frozen=True)
class ReplayResult:
    """``ok`` when every event's recomputed digest, gamma1 and decision equal the stored ones
    and the final state equals the mission's served counters."""

    ok: bool
    n_events: int
    message: str


def replay(store: Store, name: str) -> ReplayResult:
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


def export_events(store: Store, name: str, out: Path) -> Path:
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
