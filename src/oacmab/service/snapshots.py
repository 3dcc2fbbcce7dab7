"""Snapshots of the served state, so that a restart replays only the recent events.

Every ``snapshot_every`` events the group commit that reaches a multiple of it also stores the
state after its last event (:func:`write_snapshot`; table ``snapshots``,
:meth:`~.engine.MissionState.to_snapshot`, no pickle) in the same transaction as those events;
the two newest are kept. A state rebuilt (at a restart, or when the cache does not match the
log) starts from the newest snapshot that passes every check against the log
(:func:`newest_consistent`, :func:`check_snapshot`): its checksum; its running digest equal to
the one the log's event digests give; every site's beliefs and counts giving the digest of the
last event that changed that site (and the prior's where none did; where one site's event may
change every site's belief, as a shared belief's does, its digest covers every site and the
last event's is checked); the last decision's
digest; the visit, report and decision counts of the log. A snapshot that fails any check is
logged and ignored: never trusted over the log.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from sqlalchemy import Connection, delete, func, insert, select

from .base import MissionInfo
from .engine import SNAPSHOT_FORMAT, MissionState, next_chain
from .models import Event, Snapshot
from .tracing import initial_state

__all__ = ["check_snapshot", "newest_consistent", "snapshot_due", "write_snapshot"]

log = logging.getLogger("oacmab.service")


def snapshot_due(every: int, before: int, after: int) -> bool:
    """Whether a group taking the log from ``before`` to ``after`` events stores a snapshot
    (``every``: events between snapshots, 0: never)."""
    return bool(every) and after // every > before // every


def write_snapshot(conn: Connection, info: MissionInfo, state: MissionState) -> None:
    """Store ``state`` as the snapshot of its last event (in the group's transaction) and
    drop the snapshots before the previous one."""
    try:
        data, checksum = state.to_snapshot()
    except Exception:  # pragma: no cover - a bug: the events are committed without it
        log.exception("mission %r: no snapshot of event %d", info.name, state.n_events)
        return
    conn.execute(
        insert(Snapshot).values(
            mission_id=info.id,
            seq=state.n_events,
            chain=state.chain,
            checksum=checksum,
            format=SNAPSHOT_FORMAT,
            data=data,
            created=time.time(),
        )
    )
    previous = conn.execute(
        select(func.max(Snapshot.seq)).where(
            Snapshot.mission_id == info.id, Snapshot.seq < state.n_events
        )
    ).scalar()
    if previous is not None:
        conn.execute(
            delete(Snapshot).where(Snapshot.mission_id == info.id, Snapshot.seq < previous)
        )


def newest_consistent(conn: Connection, info: MissionInfo, upto: int) -> tuple[MissionState, int]:
    """A state to replay the log from: the newest stored snapshot at or before event
    ``upto`` that passes every check against the log, or the initial state; and the event
    it is at (0: the initial state)."""
    seqs = (
        conn.execute(
            select(Snapshot.seq)
            .where(Snapshot.mission_id == info.id, Snapshot.seq <= upto)
            .order_by(Snapshot.seq.desc())
            .limit(3)
        )
        .scalars()
        .all()
    )
    if not seqs:
        return initial_state(info.spec), 0
    rows = conn.execute(
        select(Event.seq, Event.kind, Event.site, Event.gamma1, Event.digest)
        .where(Event.mission_id == info.id, Event.seq <= seqs[0])
        .order_by(Event.seq)
    ).all()
    for seq in seqs:
        try:
            return _load(conn, info, seq, rows), seq
        except Exception as exc:  # any failure: this snapshot is not used
            log.warning("mission %r: the snapshot of event %d is ignored: %s", info.name, seq, exc)
    return initial_state(info.spec), 0


def _load(conn: Connection, info: MissionInfo, seq: int, rows: Sequence[Any]) -> MissionState:
    """The snapshot of event ``seq``, checked against the log ``rows``; raises on any
    problem."""
    snap = conn.execute(
        select(Snapshot.chain, Snapshot.checksum, Snapshot.format, Snapshot.data).where(
            Snapshot.mission_id == info.id, Snapshot.seq == seq
        )
    ).one()
    if snap.format != SNAPSHOT_FORMAT:
        raise ValueError(f"format {snap.format!r}, expected {SNAPSHOT_FORMAT!r}")
    state = initial_state(info.spec)
    priors = [state._site_digest(k) for k in range(info.spec.n_sites)]
    state.load_snapshot(bytes(snap.data), snap.checksum)
    check_snapshot(state, seq, snap.chain, rows, priors)
    return state


def check_snapshot(
    state: MissionState, seq: int, chain: str, rows: Sequence[Any], priors: list[str]
) -> None:
    """Raise ``ValueError`` unless the loaded snapshot ``state`` of event ``seq`` (stored with
    ``chain``) agrees with the log ``rows`` (seq, kind, site, gamma1, digest from event 1 on)
    and ``priors`` (every site's digest at its prior)."""
    if state.n_events != seq or state.chain != chain:
        raise ValueError("its counters are not those of its row")
    n_sites = len(priors)
    tally = _LogTally(n_sites)
    for i, (s, kind, site, gamma1, digest) in enumerate(rows, start=1):
        if s > seq:
            break
        if s != i or not 0 <= site < n_sites:
            raise ValueError(f"the log has a gap or a bad site at event {i}")
        tally.add(kind, site, gamma1, digest)
    if tally.chain != chain:
        raise ValueError("its running digest is not the log's")
    decided = tally.last_decision is not None
    if tally.n_decisions != state.n_decisions or decided != (state.last_site is not None):
        raise ValueError("its decisions are not the log's")
    if decided and state.event_digest("decision", 0, None) != tally.last_decision:
        raise ValueError("its last decision is not the log's")
    if not (
        np.array_equal(tally.visits, state.visits) and np.array_equal(tally.reports, state.reports)
    ):
        raise ValueError("its visit or report counts are not the log's")
    if state.agent.n_steps != int(tally.visits.sum()):
        raise ValueError("its step count is not the log's")
    # per-site beliefs: each site's last event; otherwise an event's digest covers every
    # site, and the last event's (or the prior's) checks them all
    sites = range(n_sites) if state.sites_apart else [tally.last_site]
    for k in sites:
        kind, gamma1, digest = tally.last.get(k, ("observation", None, priors[k]))
        if state.event_digest(kind, k, gamma1) != digest:
            raise ValueError(f"site {k}: its beliefs do not give the log's digest")


class _LogTally:
    """What the log's events up to a snapshot give: the running digest, the visit, report
    and decision counts, the last decision's digest and every site's last event."""

    def __init__(self, n_sites: int) -> None:
        self.visits = np.zeros(n_sites, dtype=np.int64)
        self.reports = np.zeros(n_sites, dtype=np.int64)
        self.last: dict[int, tuple[str, float | None, str]] = {}
        self.last_decision: str | None = None
        self.last_site = 0  # the site of the last reading or report (0: none yet)
        self.n_decisions = 0
        self.chain = ""

    def add(self, kind: str, site: int, gamma1: float | None, digest: str) -> None:
        self.chain = next_chain(self.chain, digest)
        if kind == "decision":
            self.n_decisions += 1
            self.last_decision = digest
        else:
            (self.visits if kind == "observation" else self.reports)[site] += 1
            self.last[site] = (kind, gamma1, digest)
            self.last_site = site
