"""The served state of every mission, kept in memory as a cache of the log, never the only copy.

Under the mission's lock (and, for a write, its row lock) :meth:`StateCache.catch_up`
compares the cached state with the mission's committed counters (event count and the running
digest ``chain``): events written by another process (or before a restart) are replayed with
every stored digest checked, and a state that does not match is rebuilt from the newest
consistent snapshot (:mod:`.snapshots`) and the later events, or from the whole log when those
do not replay. The owner drops a mission's state (:meth:`StateCache.drop`) whenever a
transaction fails, so the cache never runs ahead of the log.
"""

from __future__ import annotations

import logging
import threading

from sqlalchemy import Connection

from .base import DivergedError, MissionInfo
from .engine import MissionState
from .replay import apply_events, committed_events
from .snapshots import newest_consistent
from .tracing import initial_state

__all__ = ["StateCache"]

log = logging.getLogger("oacmab.service")


class StateCache:
    """The cached state and the lock of every mission (thread-safe)."""

    def __init__(self) -> None:
        self.states: dict[int, MissionState] = {}
        #: per mission: the events replayed to bring the cached state up to the log, and the
        #: event of the snapshot its last rebuild started from (0: the whole log)
        self.replayed: dict[int, int] = {}
        self.rebuilt_from: dict[int, int] = {}
        self._locks: dict[int, threading.Lock] = {}
        self._guard = threading.Lock()

    def lock(self, mission_id: int) -> threading.Lock:
        """The lock held while the mission's state is read or changed."""
        with self._guard:
            return self._locks.setdefault(mission_id, threading.Lock())

    def drop(self, mission_id: int) -> None:
        """Forget the mission's state (it is rebuilt from the log when next needed)."""
        self.states.pop(mission_id, None)

    def catch_up(
        self, conn: Connection, info: MissionInfo, counters: tuple[int, int, str]
    ) -> MissionState:
        """The cached state brought to the committed log whose counters (events, decisions,
        chain) are ``counters`` (under the mission's locks)."""
        n_events, _, chain = counters
        state = self.states.get(info.id)
        start = None
        if (
            state is None
            or state.n_events > n_events
            or (state.n_events == n_events and state.chain != chain)
        ):
            state, start = newest_consistent(conn, info, n_events)
            self.states[info.id] = state
        if state.n_events < n_events:
            state, start = self._replay_or_rebuild(conn, info, state, start, n_events)
        if start is not None:
            self.rebuilt_from[info.id] = start
        if (state.n_events, state.n_decisions, state.chain) != counters:
            self.drop(info.id)
            raise DivergedError(f"mission {info.name!r}: the log does not give its counters")
        return state

    def _replay_or_rebuild(
        self,
        conn: Connection,
        info: MissionInfo,
        state: MissionState,
        start: int | None,
        upto: int,
    ) -> tuple[MissionState, int | None]:
        """``state`` (rebuilt from the snapshot of event ``start``, None: the cached one) with
        the committed events up to ``upto`` applied, and ``start``; when they do not replay
        after a snapshot, the whole log replayed instead (and 0)."""
        try:
            self._replay(conn, info, state, upto)
            return state, start
        except DivergedError:
            if not start:
                raise
        log.warning(
            "mission %r: the events after the snapshot of event %d do not replay; "
            "replaying the whole log",
            info.name,
            start,
        )
        state = self.states[info.id] = initial_state(info.spec)
        self._replay(conn, info, state, upto)
        return state, 0

    def _replay(self, conn: Connection, info: MissionInfo, state: MissionState, upto: int) -> None:
        """Apply the committed events after ``state`` up to ``upto``, checking every digest;
        the state is dropped when one does not replay."""
        rows = committed_events(conn, info.id, state.n_events, upto)
        self.replayed[info.id] = self.replayed.get(info.id, 0) + len(rows)
        try:
            apply_events(state, rows, info.name)
        except DivergedError:
            self.drop(info.id)
            raise
