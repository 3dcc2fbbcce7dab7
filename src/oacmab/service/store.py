"""The mission store: missions, tokens and the event log, and the served state kept in step.

Every write goes through :meth:`Store.write`: under the mission's lock (a process lock, and the
database lock of :mod:`.db`), it checks the Idempotency-Key, brings the cached state up to the
last committed event (replaying any events it has not seen, e.g. after a restart or written by
another process), applies the new event, and commits the event, the key's record and the
mission's counters in one transaction. The cache is dropped whenever a transaction fails, so
it never runs ahead of the log.
"""

from __future__ import annotations

import hashlib
import json
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from sqlalchemy import Engine, func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from ..errors import UserError
from .db import make_engine, migrate
from .engine import MissionState
from .mission import MissionSpec
from .models import Event, Idempotency, Mission, Token

__all__ = ["ROLES", "Applied", "Conflict", "Principal", "Store", "hash_token"]

ROLES = ("robot", "scientist", "viewer")


def hash_token(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


@dataclass(frozen=True)
class Principal:
    token_id: int
    mission_id: int
    mission: str
    role: str
    user: str


@dataclass(frozen=True)
class MissionInfo:
    id: int
    name: str
    spec: MissionSpec


@dataclass(frozen=True)
class Applied:
    """What a write function returns: the event to append and the answer to give."""

    kind: str
    site: int
    label: int | None
    body: dict[str, Any]
    digest: str
    step: int | None = None
    scores: str | None = None
    gamma1: float | None = None
    negative: bool = False


class Conflict(Exception):
    """The Idempotency-Key was used before with another request."""


class DivergedError(RuntimeError):
    """Replaying the stored events did not reproduce their stored digests."""


class Store:
    """The service's view of one database (thread-safe)."""

    def __init__(self, url: str, *, create: bool = True) -> None:
        self.url = url
        self.engine: Engine = make_engine(url)
        self.write_engine = self.engine.execution_options(immediate=True)
        if create:
            migrate(self.engine)
        self._states: dict[int, MissionState] = {}
        self._locks: dict[int, threading.Lock] = {}
        self._guard = threading.Lock()
        self._missions: dict[str, MissionInfo] = {}
        self._tokens: dict[str, Principal] = {}

    def close(self) -> None:
        self.engine.dispose()

    # --------------------------------------------------------------- missions, tokens
    def create_mission(self, spec: MissionSpec) -> int:
        with Session(self.write_engine) as s, s.begin():
            if s.scalar(select(Mission.id).where(Mission.name == spec.name)) is not None:
                raise UserError(f"mission {spec.name!r} already exists in this database")
            m = Mission(
                name=spec.name,
                spec=spec.to_json(),
                created=time.time(),
                n_events=0,
                n_decisions=0,
                chain="",
            )
            s.add(m)
            s.flush()
            return int(m.id)

    def mission(self, name: str) -> MissionInfo | None:
        info = self._missions.get(name)
        if info is None:
            with Session(self.engine) as s:
                m = s.execute(select(Mission).where(Mission.name == name)).scalar_one_or_none()
                if m is None:
                    return None
                info = MissionInfo(int(m.id), m.name, MissionSpec.from_json(m.spec))
            self._missions[name] = info
        return info

    def require_mission(self, name: str) -> MissionInfo:
        info = self.mission(name)
        if info is None:
            raise UserError(f"no mission {name!r} in this database")
        return info

    def create_token(self, mission: str, role: str, user: str) -> str:
        """A new token for ``user`` with ``role`` on ``mission``; only its hash is stored."""
        if role not in ROLES:
            raise UserError(f"--role must be one of {', '.join(ROLES)}, got {role!r}")
        if not user or len(user) > 64:
            raise UserError("--user must be a name of 1 to 64 characters")
        info = self.require_mission(mission)
        if role == "scientist" and info.spec.reporters and user not in info.spec.reporters:
            names = ", ".join(sorted(info.spec.reporters))
            raise UserError(f"--user {user!r}: mission {mission!r} declares the reporters {names}")
        token = secrets.token_urlsafe(32)
        with Session(self.write_engine) as s, s.begin():
            s.add(
                Token(
                    mission_id=info.id,
                    token_hash=hash_token(token),
                    role=role,
                    user=user,
                    created=time.time(),
                )
            )
        return token

    def authenticate(self, token: str) -> Principal | None:
        h = hash_token(token)
        p = self._tokens.get(h)
        if p is None:
            with Session(self.engine) as s:
                row = s.execute(
                    select(Token, Mission.name)
                    .join(Mission, Mission.id == Token.mission_id)
                    .where(Token.token_hash == h)
                ).one_or_none()
                if row is None:
                    return None
                t, name = row
                p = Principal(int(t.id), int(t.mission_id), name, t.role, t.user)
            self._tokens[h] = p
        return p

    # -------------------------------------------------------------------- the state
    def _lock(self, mission_id: int) -> threading.Lock:
        with self._guard:
            return self._locks.setdefault(mission_id, threading.Lock())

    def _catch_up(self, s: Session, m: Mission, spec: MissionSpec) -> MissionState:
        state = self._states.get(m.id)
        if state is None or state.n_events > m.n_events:
            state = MissionState.initial(spec)
            self._states[m.id] = state
        if state.n_events < m.n_events:
            rows = s.scalars(
                select(Event)
                .where(Event.mission_id == m.id, Event.seq > state.n_events)
                .order_by(Event.seq)
            ).all()
            for ev in rows:
                _, digest = state.apply(ev.kind, ev.site, ev.label, ev.negative, ev.user)
                if digest != ev.digest or state.n_events != ev.seq:
                    self._states.pop(m.id, None)
                    raise DivergedError(f"event {ev.seq} of mission {m.name!r} does not replay")
        return state

    def read(self, info: MissionInfo, fn: Callable[[MissionState], Any]) -> Any:
        """``fn(state)`` on the state after the last committed event (under the lock)."""
        with self._lock(info.id), Session(self.engine) as s:
            m = s.get_one(Mission, info.id)
            try:
                return fn(self._catch_up(s, m, info.spec))
            except BaseException:
                self._states.pop(info.id, None)
                raise

    def write(
        self,
        info: MissionInfo,
        principal: Principal,
        key: str | None,
        request_hash: str,
        apply: Callable[[MissionState], Applied],
        status: int,
    ) -> tuple[int, dict[str, Any]]:
        """Apply one event, exactly once per Idempotency-Key; returns (status, body)."""
        with self._lock(info.id):
            try:
                return self._write(info, principal, key, request_hash, apply, status)
            except Conflict:  # found before anything was applied: the state is intact
                raise
            except BaseException:
                self._states.pop(info.id, None)
                raise

    def _write(
        self,
        info: MissionInfo,
        principal: Principal,
        key: str | None,
        request_hash: str,
        apply: Callable[[MissionState], Applied],
        status: int,
    ) -> tuple[int, dict[str, Any]]:
        with Session(self.write_engine) as s, s.begin():
            m = s.execute(
                select(Mission).where(Mission.id == info.id).with_for_update()
            ).scalar_one()
            if key is not None:
                old = s.execute(
                    select(Idempotency).where(
                        Idempotency.mission_id == info.id, Idempotency.key == key
                    )
                ).scalar_one_or_none()
                if old is not None:
                    if old.request_hash != request_hash:
                        raise Conflict(key)
                    return int(old.status), json.loads(old.response)
            state = self._catch_up(s, m, info.spec)
            out = apply(state)
            body = dict(out.body)
            body.setdefault("event_id", state.n_events)
            s.add(
                Event(
                    mission_id=info.id,
                    seq=state.n_events,
                    kind=out.kind,
                    site=out.site,
                    label=out.label,
                    negative=out.negative,
                    user=principal.user,
                    time=time.time(),
                    step=out.step,
                    scores=out.scores,
                    gamma1=out.gamma1,
                    digest=out.digest,
                )
            )
            m.n_events, m.n_decisions, m.chain = state.n_events, state.n_decisions, state.chain
            if key is not None:
                s.add(
                    Idempotency(
                        mission_id=info.id,
                        key=key,
                        request_hash=request_hash,
                        status=status,
                        response=json.dumps(body),
                    )
                )
            try:
                s.flush()
            except IntegrityError as exc:  # pragma: no cover - the lock makes this impossible
                raise DivergedError(f"concurrent write on mission {info.name!r}") from exc
        return status, body

    # ---------------------------------------------------------------------- reading
    def events(self, info: MissionInfo, after: int = 0, limit: int = 10_000) -> list[Event]:
        with Session(self.engine) as s:
            return list(
                s.scalars(
                    select(Event)
                    .where(Event.mission_id == info.id, Event.seq > after)
                    .order_by(Event.seq)
                    .limit(limit)
                ).all()
            )

    def counters(self, info: MissionInfo) -> tuple[int, int, str]:
        with Session(self.engine) as s:
            m = s.get_one(Mission, info.id)
            return int(m.n_events), int(m.n_decisions), m.chain

    def count_events(self, info: MissionInfo, kind: str | None = None) -> int:
        with Session(self.engine) as s:
            q = select(func.count()).select_from(Event).where(Event.mission_id == info.id)
            if kind is not None:
                q = q.where(Event.kind == kind)
            return int(s.scalar(q) or 0)
