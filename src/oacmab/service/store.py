"""The mission store: missions, tokens and the event log, and the served state kept in step.

Writes go through one **writer thread per mission** (:class:`_Writer`), which applies them one
at a time in the order they reached it and commits them in groups (**group commit**): it takes
every request waiting for the mission (at most :data:`MAX_BATCH`), opens one transaction, locks
the mission's row (``SELECT ... FOR UPDATE``; ``BEGIN IMMEDIATE`` on SQLite), looks up their
Idempotency-Keys in one query, brings the in-memory state up to the last committed event,
applies the requests in order, inserts their events and key records in one statement each,
updates the mission's counters and commits. Only then is any of them answered: a 2xx answer
always names a committed event (``synchronous=FULL`` on SQLite: durable against power loss),
and one fsync is shared by the whole group.

Per-request isolation: a request that fails while being applied (a library error) gets its
own error; the state is restored from a copy taken at the start of the group and the requests
before it are applied again (deterministically, their digests are checked), so the others of
the group are committed and answered as if it had not been sent. A key used with another body
(:class:`Conflict`) or already answered is settled before anything is applied.

The in-memory state is a cache of the log, never the only copy: under the row lock it is
compared with the mission's committed counters (event count and the running digest ``chain``);
events written by another process (or before a restart) are replayed, with every stored digest
checked, and a state that does not match is rebuilt from the log. The cache is dropped whenever
a transaction fails, so it never runs ahead of the log.

Snapshots (a restart replays only the recent events): every ``snapshot_every`` events (default
:data:`SNAPSHOT_EVERY`) the group that reaches a multiple of it also stores the state after its
last event (table ``snapshots``; :meth:`MissionState.to_snapshot`, no pickle), in the same
transaction as those events; the two newest are kept. A state rebuilt (at a restart, or when
the cache does not match) starts from the newest snapshot that passes every check against the
log: its checksum; its running digest equal to the one the log's event digests give; every
site's beliefs and counts giving the digest of the last event that changed that site (and the
prior's where none did); the last decision's digest; the visit, report and decision counts of
the log. Then the later events are replayed with every digest checked (a failure there
replays the whole log). A snapshot that fails any check is logged and ignored: never trusted
over the log. ``oacmab mission replay`` does not read snapshots.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import secrets
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from sqlalchemy import Connection, Engine, Select, delete, func, insert, select, update
from sqlalchemy.orm import Session

from ..errors import UserError
from .db import make_engine, migrate
from .engine import SNAPSHOT_FORMAT, MissionState, next_chain
from .mission import MissionSpec
from .models import Event, Idempotency, Mission, Snapshot, Token

__all__ = [
    "MAX_BATCH",
    "ROLES",
    "SNAPSHOT_EVERY",
    "Applied",
    "Conflict",
    "DivergedError",
    "Principal",
    "Spans",
    "Store",
    "hash_token",
]

ROLES = ("robot", "scientist", "viewer")
#: Most requests of one mission committed in one transaction.
MAX_BATCH = 64
#: A snapshot of the served state is stored every this many events (a restart replays fewer:
#: a report costs ~2-4 ms to replay; a snapshot of K = 15 sites at 10 mixands of dimension 36
#: is 1.6 MB, ~5 ms CPU to serialise and ~9 ms to load and check, so 200 bounds the replay of
#: a restart at ~1 s and costs ~8 KB of database per event).
SNAPSHOT_EVERY = 200
log = logging.getLogger("oacmab.service")
Answer = tuple[int, dict[str, Any]]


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


#: The columns of an event that replaying it needs.
_REPLAYED = (
    Event.seq,
    Event.kind,
    Event.site,
    Event.label,
    Event.negative,
    Event.user,
    Event.digest,
)


def _counters(mission_id: int) -> Select[int, int, str]:
    return select(Mission.n_events, Mission.n_decisions, Mission.chain).where(
        Mission.id == mission_id
    )


class Spans:
    """Optional timing spans: with ``OACMAB_SERVICE_SPANS=FILE`` the server appends one JSON
    line per request (``"kind": "request"``, from the app) and per group commit (``"kind":
    "batch"``) to FILE; ``benchmarks/service.py --profile`` summarises them. Off by default."""

    def __init__(self, path: str | None) -> None:
        self.enabled = bool(path)
        self._fh = open(path, "a", buffering=1, encoding="utf-8") if path else None
        self._lock = threading.Lock()
        self.local = threading.local()

    @classmethod
    def from_env(cls) -> Spans:
        return cls(os.environ.get("OACMAB_SERVICE_SPANS") or None)

    def emit(self, record: dict[str, Any]) -> None:
        if self._fh is not None:
            line = json.dumps(record)
            with self._lock:
                self._fh.write(line + "\n")

    def reduction_time(self) -> float:
        """Seconds spent in the reducer by this thread so far (with spans on)."""
        return float(getattr(self.local, "reduce", 0.0))


SPANS = Spans.from_env()


class _TimedReducer:
    """The mission's reducer, timed (installed only with spans on)."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner

    def __getattr__(self, name: str) -> Any:
        if name == "inner":  # not set yet (copy, pickle)
            raise AttributeError(name)
        return getattr(self.inner, name)

    def reduce(self, mixture: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return self.inner.reduce(mixture)
        finally:
            loc = SPANS.local
            loc.reduce = getattr(loc, "reduce", 0.0) + time.perf_counter() - t0


def _initial(spec: MissionSpec) -> MissionState:
    state = MissionState.initial(spec)
    if SPANS.enabled:
        state.agent.reducer = _TimedReducer(state.agent.reducer)  # type: ignore[assignment]
    return state


@dataclass(eq=False)
class _Job:
    principal: Principal
    key: str | None
    request_hash: str
    apply: Callable[[MissionState], Applied]
    status: int
    future: Future[Answer] = field(default_factory=Future)
    submitted: float = field(default_factory=time.perf_counter)
    started: bool = False


@dataclass
class _Done:
    """A request applied in the current group (not committed yet)."""

    index: int
    job: _Job
    applied: Applied
    seq: int
    body: dict[str, Any]


class _Writer:
    """The writer thread of one mission: group commits of the requests queued for it.

    The order of application: the robot's requests (decisions, observations) before the
    scientists' reports waiting at the same time, each kind in the order it arrived. A group of
    reports stops early (what it applied is committed, the rest waits for the next group) when
    a robot request arrives, so that a decision waits for at most one report, not a group.
    """

    def __init__(self, store: Store, info: MissionInfo) -> None:
        self.store, self.info = store, info
        self.robot: deque[_Job] = deque()
        self.others: deque[_Job] = deque()
        self.cond = threading.Condition()
        self.closed = False
        self.thread = threading.Thread(
            target=self._run, name=f"oacmab-writer-{info.name}", daemon=True
        )
        self.thread.start()

    def submit(self, job: _Job) -> None:
        with self.cond:
            if self.closed:
                raise RuntimeError("the store is closed")
            (self.robot if job.principal.role == "robot" else self.others).append(job)
            self.cond.notify()

    def urgent(self) -> bool:
        """Whether a robot request is waiting."""
        return bool(self.robot)

    def close(self) -> None:
        with self.cond:
            self.closed = True
            self.cond.notify()
        self.thread.join(60)

    def _run(self) -> None:
        while True:
            with self.cond:
                while not self.robot and not self.others and not self.closed:
                    self.cond.wait()
                queue = self.robot or self.others
                if not queue:
                    return
                batch = [queue.popleft() for _ in range(min(len(queue), MAX_BATCH))]
            urgent = self.urgent if queue is self.others else None
            # a request whose caller went away before it was first taken is not applied
            batch = [j for j in batch if j.started or j.future.set_running_or_notify_cancel()]
            for j in batch:
                j.started = True
            try:
                rest = self.store._group(self.info, batch, urgent) if batch else []
            except Exception as exc:  # pragma: no cover - a bug: fail the group, keep serving
                self.store._states.pop(self.info.id, None)
                for j in batch:
                    if not j.future.done():
                        j.future.set_exception(exc)
                rest = []
            if rest:
                with self.cond:
                    self.others.extendleft(reversed(rest))


def _check_snapshot(
    state: MissionState, seq: int, chain: str, rows: Any, priors: list[str]
) -> None:
    """Raise ``ValueError`` unless the loaded snapshot ``state`` of event ``seq`` (stored with
    ``chain``) agrees with the log ``rows`` (seq, kind, site, gamma1, digest from event 1 on)
    and ``priors`` (every site's digest at its prior)."""
    if state.n_events != seq or state.chain != chain:
        raise ValueError("its counters are not those of its row")
    n_sites = len(priors)
    visits = np.zeros(n_sites, dtype=np.int64)
    reports = np.zeros(n_sites, dtype=np.int64)
    last: dict[int, tuple[str, float | None, str]] = {}
    last_decision, n_decisions, running = None, 0, ""
    for i, (s, kind, site, gamma1, digest) in enumerate(rows, start=1):
        if s > seq:
            break
        if s != i or not 0 <= site < n_sites:
            raise ValueError(f"the log has a gap or a bad site at event {i}")
        running = next_chain(running, digest)
        if kind == "decision":
            n_decisions += 1
            last_decision = digest
        else:
            (visits if kind == "observation" else reports)[site] += 1
            last[site] = (kind, gamma1, digest)
    if running != chain:
        raise ValueError("its running digest is not the log's")
    if n_decisions != state.n_decisions or (last_decision is None) != (state.last_site is None):
        raise ValueError("its decisions are not the log's")
    if last_decision is not None and state.event_digest("decision", 0, None) != last_decision:
        raise ValueError("its last decision is not the log's")
    if not (np.array_equal(visits, state.visits) and np.array_equal(reports, state.reports)):
        raise ValueError("its visit or report counts are not the log's")
    if state.agent.n_steps != int(visits.sum()):
        raise ValueError("its step count is not the log's")
    for k in range(n_sites):
        kind, gamma1, digest = last.get(k, ("observation", None, priors[k]))
        if state.event_digest(kind, k, gamma1) != digest:
            raise ValueError(f"site {k}: its beliefs do not give the log's digest")


class Store:
    """The service's view of one database (thread-safe)."""

    def __init__(
        self,
        url: str,
        *,
        create: bool = True,
        sqlite_synchronous: str = "full",
        snapshot_every: int = SNAPSHOT_EVERY,
    ) -> None:
        if isinstance(snapshot_every, bool) or not isinstance(snapshot_every, int):
            raise UserError(f"snapshot_every must be an integer >= 0, got {snapshot_every!r}")
        if snapshot_every < 0:
            raise UserError(f"snapshot_every must be >= 0 (0: none), got {snapshot_every}")
        self.snapshot_every = snapshot_every
        #: per mission: the events replayed to bring the cached state up to the log, and the
        #: event of the snapshot its last rebuild started from (0: the whole log)
        self.replayed: dict[int, int] = {}
        self.rebuilt_from: dict[int, int] = {}
        self.url = url
        self.engine: Engine = make_engine(url, sqlite_synchronous)
        self.write_engine = self.engine.execution_options(immediate=True)
        if create:
            migrate(self.engine)
        self._states: dict[int, MissionState] = {}
        self._locks: dict[int, threading.Lock] = {}
        self._writers: dict[int, _Writer] = {}
        self._guard = threading.Lock()
        self._missions: dict[str, MissionInfo] = {}
        self._tokens: dict[str, Principal] = {}

    def close(self) -> None:
        with self._guard:
            writers = list(self._writers.values())
            self._writers.clear()
        for w in writers:
            w.close()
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
        """The token's principal: one sha256 (tokens are random, 256 bits: no KDF needed) and,
        the first time, one indexed lookup of the hash; known hashes are kept in memory (tokens
        are never revoked or changed)."""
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

    def _catch_up(
        self, conn: Connection, info: MissionInfo, counters: tuple[int, int, str]
    ) -> MissionState:
        """The cached state brought to the committed log whose counters (events, decisions,
        chain) are ``counters`` (under the mission's locks)."""
        n_events = counters[0]
        state = self._states.get(info.id)
        start = None
        if (
            state is None
            or state.n_events > n_events
            or (state.n_events == n_events and state.chain != counters[2])
        ):
            state, start = self._rebuild(conn, info, n_events)
            self._states[info.id] = state
        if state.n_events < n_events:
            try:
                self._replay(conn, info, state, n_events)
            except DivergedError:
                if not start:
                    raise
                log.warning(
                    "mission %r: the events after the snapshot of event %d do not replay; "
                    "replaying the whole log",
                    info.name,
                    start,
                )
                state, start = _initial(info.spec), 0
                self._states[info.id] = state
                self._replay(conn, info, state, n_events)
        if start is not None:
            self.rebuilt_from[info.id] = start
        if (state.n_events, state.n_decisions, state.chain) != counters:
            self._states.pop(info.id, None)
            raise DivergedError(f"mission {info.name!r}: the log does not give its counters")
        return state

    def _replay(self, conn: Connection, info: MissionInfo, state: MissionState, upto: int) -> None:
        """Apply the committed events after ``state`` up to ``upto``, checking every digest."""
        rows = conn.execute(
            select(*_REPLAYED)
            .where(
                Event.mission_id == info.id,
                Event.seq > state.n_events,
                Event.seq <= upto,
            )
            .order_by(Event.seq)
        ).all()
        self.replayed[info.id] = self.replayed.get(info.id, 0) + len(rows)
        for seq, kind, site, label, negative, user, stored in rows:
            _, digest = state.apply(kind, site, label, negative, user)
            if digest != stored or state.n_events != seq:
                self._states.pop(info.id, None)
                raise DivergedError(f"event {seq} of mission {info.name!r} does not replay")

    def _rebuild(self, conn: Connection, info: MissionInfo, upto: int) -> tuple[MissionState, int]:
        """A state to replay the log from: the newest stored snapshot at or before event
        ``upto`` that passes every check against the log (see the module's docstring), or
        the initial state; and the event it is at."""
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
            return _initial(info.spec), 0
        rows = conn.execute(
            select(Event.seq, Event.kind, Event.site, Event.gamma1, Event.digest)
            .where(Event.mission_id == info.id, Event.seq <= seqs[0])
            .order_by(Event.seq)
        ).all()
        for seq in seqs:
            try:
                snap = conn.execute(
                    select(Snapshot.chain, Snapshot.checksum, Snapshot.format, Snapshot.data).where(
                        Snapshot.mission_id == info.id, Snapshot.seq == seq
                    )
                ).one()
                if snap.format != SNAPSHOT_FORMAT:
                    raise ValueError(f"format {snap.format!r}, expected {SNAPSHOT_FORMAT!r}")
                state = _initial(info.spec)
                priors = [state._site_digest(k) for k in range(info.spec.n_sites)]
                state.load_snapshot(bytes(snap.data), snap.checksum)
                _check_snapshot(state, seq, snap.chain, rows, priors)
            except Exception as exc:  # any failure: this snapshot is not used
                log.warning(
                    "mission %r: the snapshot of event %d is ignored: %s", info.name, seq, exc
                )
                continue
            return state, seq
        return _initial(info.spec), 0

    def _write_snapshot(self, conn: Connection, info: MissionInfo, state: MissionState) -> None:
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

    def read(self, info: MissionInfo, fn: Callable[[MissionState], Any]) -> Any:
        """``fn(state)`` on the state after the last committed event (under the lock)."""
        with self._lock(info.id), self.engine.connect() as conn:
            counters = conn.execute(_counters(info.id)).one()
            try:
                return fn(self._catch_up(conn, info, tuple(counters)))
            except BaseException:
                self._states.pop(info.id, None)
                raise

    def _writer(self, info: MissionInfo) -> _Writer:
        with self._guard:
            w = self._writers.get(info.id)
            if w is None:
                w = self._writers[info.id] = _Writer(self, info)
            return w

    def submit(
        self,
        info: MissionInfo,
        principal: Principal,
        key: str | None,
        request_hash: str,
        apply: Callable[[MissionState], Applied],
        status: int,
    ) -> Future[Answer]:
        """Queue one write for the mission's writer; the future gives (status, body) once the
        group holding it is committed, or raises (:class:`Conflict`, a library error, a
        database error)."""
        job = _Job(principal, key, request_hash, apply, status)
        self._writer(info).submit(job)
        return job.future

    def write(
        self,
        info: MissionInfo,
        principal: Principal,
        key: str | None,
        request_hash: str,
        apply: Callable[[MissionState], Applied],
        status: int,
    ) -> Answer:
        """Apply one event, exactly once per Idempotency-Key; returns (status, body)."""
        return self.submit(info, principal, key, request_hash, apply, status).result()

    def _group(
        self, info: MissionInfo, jobs: list[_Job], urgent: Callable[[], bool] | None = None
    ) -> list[_Job]:
        """Apply and commit ``jobs`` in one transaction, then settle their futures; returns
        the jobs left for the next group (when ``urgent()`` said to stop early)."""
        t0 = time.perf_counter()
        with self._lock(info.id):
            try:
                answers, spans = self._transaction(info, jobs, urgent)
            except Exception as exc:  # nothing of the group is committed
                self._states.pop(info.id, None)
                for j in jobs:
                    j.future.set_exception(exc)
                return []
        t1 = time.perf_counter()
        rest = []
        for j, a in zip(jobs, answers, strict=True):
            if a is None:
                rest.append(j)
            elif isinstance(a, BaseException):
                j.future.set_exception(a)
            else:
                j.future.set_result(a)
        if SPANS.enabled:
            n = len(jobs) - len(rest)
            spans["total"] = t1 - t0
            spans["queued"] = [t0 - j.submitted for j in jobs]
            SPANS.emit({"kind": "batch", "n": n, "left": len(rest), **spans})
        return rest

    def _restore(self, info: MissionInfo, backup: MissionState, done: list[_Done]) -> MissionState:
        """The state before the group with the group's applied requests applied again."""
        state = backup.clone()
        self._states[info.id] = state
        for d in done:
            if d.job.apply(state).digest != d.applied.digest or state.n_events != d.seq:
                raise DivergedError(f"mission {info.name!r}: a request did not apply again")
        return state

    def _transaction(
        self, info: MissionInfo, jobs: list[_Job], urgent: Callable[[], bool] | None
    ) -> tuple[list[Answer | Exception | None], dict[str, Any]]:
        """The answers of ``jobs`` (None: not applied, left for the next group) and the
        group's timing spans."""
        spans: dict[str, Any] = {}
        clock = time.perf_counter
        t = clock()
        out: list[Answer | Exception | None] = [None] * len(jobs)
        done: list[_Done] = []
        with self.write_engine.connect() as conn:
            with conn.begin():
                counters = conn.execute(_counters(info.id).with_for_update()).one()
                spans["lock"], t = clock() - t, clock()
                keys = {j.key for j in jobs if j.key is not None}
                stored: dict[str, tuple[str, int, str]] = {}
                if keys:
                    rows = conn.execute(
                        select(
                            Idempotency.key,
                            Idempotency.request_hash,
                            Idempotency.status,
                            Idempotency.response,
                        ).where(Idempotency.mission_id == info.id, Idempotency.key.in_(keys))
                    ).all()
                    stored = {r[0]: (r[1], int(r[2]), r[3]) for r in rows}
                spans["idempotency"], t = clock() - t, clock()
                todo: list[int] = []
                for i, j in enumerate(jobs):  # keys answered before: settled, nothing applied
                    if j.key is not None and j.key in stored:
                        h, status, response = stored[j.key]
                        same = h == j.request_hash
                        out[i] = (status, json.loads(response)) if same else Conflict(j.key)
                    else:
                        todo.append(i)
                if not todo:
                    return out, spans
                state = self._catch_up(conn, info, tuple(counters))
                spans["catch_up"], t = clock() - t, clock()
                backup = state.clone()
                spans["backup"], t = clock() - t, clock()
                fresh: dict[str, tuple[str, Answer]] = {}  # keys applied in this group
                apply_t: list[float] = []
                reduce_t: list[float] = []
                for i in todo:
                    j = jobs[i]
                    if done and urgent is not None and urgent():
                        break  # out[i] stays None: this job and the later ones wait
                    if j.key is not None and j.key in fresh:
                        h, answer = fresh[j.key]
                        out[i] = answer if h == j.request_hash else Conflict(j.key)
                        continue
                    r0 = SPANS.reduction_time()
                    try:
                        a = j.apply(state)
                    except Exception as exc:  # this request only: the others go on
                        out[i] = exc
                        state = self._restore(info, backup, done)
                        continue
                    finally:
                        apply_t.append(clock() - t)
                        reduce_t.append(SPANS.reduction_time() - r0)
                        t = clock()
                    body = dict(a.body)
                    body.setdefault("event_id", state.n_events)
                    done.append(_Done(i, j, a, state.n_events, body))
                    out[i] = (j.status, body)
                    if j.key is not None:
                        fresh[j.key] = (j.request_hash, (j.status, body))
                spans["apply"], spans["reduce"] = apply_t, reduce_t
                if done:
                    now = time.time()
                    conn.execute(
                        insert(Event),
                        [
                            {
                                "mission_id": info.id,
                                "seq": d.seq,
                                "kind": d.applied.kind,
                                "site": d.applied.site,
                                "label": d.applied.label,
                                "negative": d.applied.negative,
                                "user": d.job.principal.user,
                                "time": now,
                                "step": d.applied.step,
                                "scores": d.applied.scores,
                                "gamma1": d.applied.gamma1,
                                "digest": d.applied.digest,
                            }
                            for d in done
                        ],
                    )
                    records = [
                        {
                            "mission_id": info.id,
                            "key": d.job.key,
                            "request_hash": d.job.request_hash,
                            "status": d.job.status,
                            "response": json.dumps(d.body),
                        }
                        for d in done
                        if d.job.key is not None
                    ]
                    if records:
                        conn.execute(insert(Idempotency), records)
                    conn.execute(
                        update(Mission)
                        .where(Mission.id == info.id)
                        .values(
                            n_events=state.n_events,
                            n_decisions=state.n_decisions,
                            chain=state.chain,
                        )
                    )
                    every = self.snapshot_every
                    if every and state.n_events // every > counters[0] // every:
                        spans["insert"], t = clock() - t, clock()
                        self._write_snapshot(conn, info, state)
                        spans["snapshot"], t = clock() - t, clock()
                spans["insert"] = spans.get("insert", 0.0) + clock() - t
                t = clock()
            spans["commit"] = clock() - t
        return out, spans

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
