"""The HTTP API and the web page (FastAPI). The contract is public: docs/reference/http.md.

Errors are JSON ``{"detail": "...", "field": "..."}`` (``field`` names the offending body
field, header or parameter when there is one). Nothing is stored for a request that fails.
Bodies, query parameters, failed authentications, security headers and the answers to
unexpected errors are guarded by :mod:`.guard`.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import math
import threading
import time
from datetime import UTC, datetime
from importlib.resources import files
from typing import Any

from fastapi import FastAPI, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, StrictBool, StrictInt, ValidationError

from .base import (
    Applied,
    Conflict,
    EventRecord,
    MissionInfo,
    MissionRefused,
    MissionStorage,
    Principal,
    Write,
    WriteRequest,
)
from .engine import MissionState, belief_summary, supports_negative
from .explain import MissionTrace, explain_state
from .guard import MAX_BODY, ApiError, AuthBudget, Guard, bounded_int, client_address, read_json
from .tracing import SPANS

__all__ = ["MAX_BODY", "create_app"]

_READ = ("robot", "scientist", "viewer")
#: The largest event number (``events.seq`` is a 32-bit integer).
MAX_SEQ = 2**31 - 1


class ObservationIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    site: StrictInt
    label: StrictInt


class ReportIn(ObservationIn):
    negative: StrictBool = False


def _iso(t: float) -> str:
    return datetime.fromtimestamp(t, UTC).isoformat(timespec="milliseconds")


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _event_json(ev: EventRecord) -> dict[str, Any]:
    out: dict[str, Any] = {
        "event_id": ev.seq,
        "kind": ev.kind,
        "site": ev.site,
        "label": ev.label,
        "user": ev.user,
        "time": _iso(ev.time),
    }
    if ev.kind == "report":
        out["gamma1"] = ev.gamma1
        out["negative"] = ev.negative
    if ev.kind == "decision":
        out["step"] = ev.step
        out["scores"] = json.loads(ev.scores) if ev.scores else None
    return out


async def _body_of(request: Request, model: type[BaseModel]) -> tuple[Any, str]:
    """The request body validated by ``model`` and the SHA-256 of its canonical JSON."""
    data = await read_json(request)
    if not isinstance(data, dict):
        raise ApiError(422, "body must be a JSON object", "body")
    try:
        obj = model.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(x) for x in err["loc"]) or "body"
        raise ApiError(422, f"{loc}: {err['msg']}", loc) from None
    canon = json.dumps(obj.model_dump(), sort_keys=True)
    return obj, hashlib.sha256(canon.encode()).hexdigest()


def _key_of(request: Request) -> str | None:
    key = request.headers.get("idempotency-key")
    if key is not None and not 1 <= len(key) <= 200:
        raise ApiError(422, "Idempotency-Key must have 1 to 200 characters", "Idempotency-Key")
    return key


def _check_site_label(info: MissionInfo, site: int, label: int) -> None:
    k, f = info.spec.n_sites, info.spec.n_labels
    if not 0 <= site < k:
        raise ApiError(422, f"site must be in 0..{k - 1}, got {site}", "site")
    if not 0 <= label < f:
        raise ApiError(422, f"label must be in 0..{f - 1}, got {label}", "label")


def _decision(state: MissionState) -> Applied:
    """The write of a decision."""
    step, site, scores, digest = state.decide()
    vals = [_num(x) for x in scores]
    return Applied(
        "decision",
        site,
        None,
        {"step": step, "site": site, "scores": vals},
        digest,
        step=step,
        scores=json.dumps(vals),
    )


def _observation(obs: ObservationIn) -> Write:
    """The write of the robot's reading ``obs``."""

    def apply(state: MissionState) -> Applied:
        digest = state.observe(obs.site, obs.label)
        return Applied("observation", obs.site, obs.label, {}, digest)

    return apply


def _report(rep: ReportIn, user: str) -> Write:
    """The write of scientist ``user``'s report ``rep``."""

    def apply(state: MissionState) -> Applied:
        gamma1, digest = state.report(rep.site, rep.label, rep.negative, user)
        return Applied(
            "report",
            rep.site,
            rep.label,
            {"gamma1": gamma1},
            digest,
            gamma1=gamma1,
            negative=rep.negative,
        )

    return apply


def _site_view(state: MissionState) -> tuple[Any, ...]:
    """What ``GET .../sites`` needs of the state (copies: read under the lock)."""
    a = state.agent
    return (
        a.beliefs,
        a.contexts,
        a.preferred_label,
        state.n_events,
        state.visits.copy(),
        state.reports.copy(),
        state.scores.copy(),
        state.last_site,
    )


class _Service:
    """What the routes share: the storage, authentication and the psi summaries cached per
    mission (the same state version gives the same numbers)."""

    def __init__(self, store: MissionStorage, budget: AuthBudget) -> None:
        self.store, self.budget = store, budget
        self.psi_cache: dict[int, tuple[int, tuple[Any, Any, Any, Any]]] = {}
        self.traces: dict[int, MissionTrace] = {}
        self.explain_cache: dict[int, dict[str, Any]] = {}
        self._traces_guard = threading.Lock()

    def authenticate(self, request: Request) -> Principal:
        """The token's holder (401 without a valid token; 429 once the client's address has
        spent its budget of failed authentications)."""
        address = client_address(request)
        self.budget.check(address)
        auth = request.headers.get("authorization", "")
        scheme, _, token = auth.partition(" ")
        if scheme.lower() != "bearer" or not token.strip():
            raise ApiError(401, "missing bearer token", "Authorization")
        p = self.store.authenticate(token.strip())
        if p is None:
            self.budget.failed(address)
            raise ApiError(401, "invalid token", "Authorization")
        return p

    def principal(
        self, request: Request, name: str, roles: tuple[str, ...]
    ) -> tuple[MissionInfo, Principal]:
        """The mission ``name`` and the token's holder, who must have one of ``roles``. A
        mission the token is not for gets the answer of a missing one (404: a token does not
        tell which other missions exist); 403 only for the token's mission and another role."""
        p = self.authenticate(request)
        info = self.store.mission(name) if name == p.mission else None
        if info is None or p.mission_id != info.id:
            raise ApiError(404, f"no mission {name[:200]!r}", "name")
        if p.role not in roles:
            raise ApiError(403, f"role {p.role!r} may not do this", "Authorization")
        return info, p

    async def write(
        self,
        request: Request,
        info: MissionInfo,
        p: Principal,
        key: str | None,
        h: str,
        fn: Write,
        status: int,
    ) -> JSONResponse:
        """Queue the write for the mission's writer (group commit, :mod:`.writer`) and answer
        once its group is committed; the event loop is free meanwhile. The Idempotency-Key
        ``key`` is the token user's on this route."""
        t_submit = time.perf_counter()
        route = request.url.path.rsplit("/", 1)[-1]
        try:
            code, body = await asyncio.wrap_future(
                self.store.submit(info, WriteRequest(p, key, h, fn, status, route))
            )
        except Conflict:
            raise ApiError(
                409, "Idempotency-Key already used with another request", "Idempotency-Key"
            ) from None
        response = JSONResponse(body, status_code=code)
        if SPANS.enabled:
            t0 = request.state.t0
            SPANS.emit(
                {
                    "kind": "request",
                    "path": request.url.path.rsplit("/", 1)[-1],
                    "parse_auth_validate": t_submit - t0,
                    "wait": time.perf_counter() - t_submit,
                    "handler": time.perf_counter() - t0,
                }
            )
        return response

    async def mission(self, info: MissionInfo) -> dict[str, Any]:
        """``GET /api/missions/{name}``: the mission file's public part and its counters."""
        n_events, n_decisions, _chain = await run_in_threadpool(self.store.counters, info)
        spec = info.spec
        reporters: dict[str, float] = {}
        if spec.reporters:  # the FP that PSDA assumes for each reporter's next report
            reporters = await run_in_threadpool(
                self.store.read, info, lambda st: dict(st.agent.reporter_fp_rates())
            )
        return {
            "name": spec.name,
            "labels": spec.labels,
            "sites": [s.name for s in spec.sites],
            "step": n_decisions,
            "n_events": n_events,
            "preferred_label": spec.preferred_index,
            "x_common": spec.x_common,
            "x_site": [s.x for s in spec.sites],
            "policy": spec.policy.name,
            "fusion": spec.fusion.name,
            "fp_rate": spec.fusion.fp_rate,
            "belief": spec.belief.model_dump(mode="json"),
            "reporters": reporters,
            "simulated_users": spec.simulated_users,
        }

    async def sites(self, info: MissionInfo) -> list[dict[str, Any]]:
        """``GET /api/missions/{name}/sites``: every site's tallies, score and psi summary."""
        view = await run_in_threadpool(self.store.read, info, _site_view)
        return await self.site_rows(info, view)

    async def summary(self, info: MissionInfo, view: tuple[Any, ...]) -> tuple[Any, ...]:
        """psi (mean, low, high) and the predicted label distributions of the state of
        ``view`` (:func:`belief_summary`), cached per mission and state version."""
        beliefs, ctx, fp, version = view[:4]
        cached = self.psi_cache.get(info.id)
        if cached is None or cached[0] != version:  # the same state gives the same numbers
            summary = await run_in_threadpool(
                belief_summary, beliefs, ctx, fp, info.spec.seed, version
            )
            cached = self.psi_cache[info.id] = (version, summary)
        return cached[1]

    async def site_rows(self, info: MissionInfo, view: tuple[Any, ...]) -> list[dict[str, Any]]:
        """The rows of ``GET .../sites`` for the state of ``view`` (:func:`_site_view`)."""
        _, _, _, _, visits, reps, scores, last = view
        mean, low, high, _ = await self.summary(info, view)
        return [
            {
                "site": k,
                "name": s.name,
                "visits": int(visits[k]),
                "reports": int(reps[k]),
                "psi_mean": float(mean[k]),
                "psi_low": float(low[k]),
                "psi_high": float(high[k]),
                "score": _num(float(scores[k])),
                "chosen": last == k,
            }
            for k, s in enumerate(info.spec.sites)
        ]


def create_app(store: MissionStorage, *, auth_budget: AuthBudget | None = None) -> FastAPI:
    """The app serving ``store`` (API under ``/api``, the page at ``/``; the OpenAPI schema
    at ``/api/openapi.json``, no interactive docs page: it would load third-party scripts).
    ``auth_budget``: the failed authentications allowed per client address (default
    :class:`~.guard.AuthBudget`: 20 a minute)."""
    app = FastAPI(
        title="oacmab mission service",
        docs_url=None,
        redoc_url=None,
        openapi_url="/api/openapi.json",
    )
    app.state.store = store
    app.add_middleware(Guard)
    static = files("oacmab.service") / "static"
    app.mount("/static", StaticFiles(directory=str(static)), name="static")

    @app.exception_handler(ApiError)
    async def _api_error(_req: Request, exc: ApiError) -> JSONResponse:
        return exc.response()

    @app.exception_handler(MissionRefused)
    async def _refused(_req: Request, exc: MissionRefused) -> JSONResponse:
        return JSONResponse({"detail": str(exc), "field": "name"}, status_code=503)

    service = _Service(store, AuthBudget() if auth_budget is None else auth_budget)
    _read_routes(app, service)
    _write_routes(app, service)
    _explain_routes(app, service)
    return app


def _read_routes(app: FastAPI, service: _Service) -> None:
    """The page, the health check and the GET routes of the API."""
    page = (files("oacmab.service") / "templates" / "index.html").read_text(encoding="utf-8")
    store = service.store

    @app.get("/api/health")
    async def health() -> dict[str, str]:
        return {"status": "ok"}

    @app.get("/api/whoami")
    async def whoami(request: Request) -> dict[str, str]:
        p = service.authenticate(request)
        return {"mission": p.mission, "role": p.role, "user": p.user}

    @app.get("/api/missions/{name}")
    async def mission(name: str, request: Request) -> dict[str, Any]:
        info, _ = service.principal(request, name, _READ)
        return await service.mission(info)

    @app.get("/api/missions/{name}/sites")
    async def sites(name: str, request: Request) -> list[dict[str, Any]]:
        info, _ = service.principal(request, name, _READ)
        return await service.sites(info)

    @app.get("/api/missions/{name}/events")
    async def events(name: str, request: Request, after: str = "0") -> list[dict[str, Any]]:
        info, _ = service.principal(request, name, _READ)
        rows = await run_in_threadpool(store.events, info, bounded_int(after, "after", MAX_SEQ))
        return [_event_json(ev) for ev in rows]

    @app.get("/", response_class=HTMLResponse)
    async def index() -> Response:
        return HTMLResponse(page)


def _write_routes(app: FastAPI, service: _Service) -> None:
    """The POST routes of the API: decisions, observations, reports."""

    @app.post("/api/missions/{name}/decisions", status_code=200)
    async def decisions(name: str, request: Request) -> JSONResponse:
        request.state.t0 = time.perf_counter()
        info, p = service.principal(request, name, ("robot",))
        key = _key_of(request)
        if await read_json(request, empty=True) not in (None, {}):
            raise ApiError(422, "a decision takes no body (or {})", "body")
        h = hashlib.sha256(b"decision").hexdigest()
        return await service.write(request, info, p, key, h, _decision, 200)

    async def posted(
        request: Request, name: str, role: str, model: type[ObservationIn]
    ) -> tuple[MissionInfo, Principal, str | None, Any, str]:
        """The mission, the sender (of ``role``), the Idempotency-Key, the body (a site and
        a label, checked against the mission) and the body's hash of a reading or report."""
        request.state.t0 = time.perf_counter()
        info, p = service.principal(request, name, (role,))
        key = _key_of(request)
        obj, h = await _body_of(request, model)
        _check_site_label(info, obj.site, obj.label)
        return info, p, key, obj, h

    @app.post("/api/missions/{name}/observations", status_code=201)
    async def observations(name: str, request: Request) -> JSONResponse:
        info, p, key, obs, h = await posted(request, name, "robot", ObservationIn)
        return await service.write(request, info, p, key, h, _observation(obs), 201)

    @app.post("/api/missions/{name}/reports", status_code=201)
    async def reports(name: str, request: Request) -> JSONResponse:
        info, p, key, rep, h = await posted(request, name, "scientist", ReportIn)
        if rep.negative and not supports_negative():
            raise ApiError(
                422,
                "negative reports are not supported yet: the library cannot fuse them "
                "(send negative: false)",
                "negative",
            )
        return await service.write(request, info, p, key, h, _report(rep, p.user), 201)


# --- the page's explanations: the policy's terms, psi over time, the report log (begin)
def _trace(service: _Service, info: MissionInfo, upto: int) -> MissionTrace:
    """The mission's :class:`MissionTrace`, advanced to event ``upto`` (or further)."""
    with service._traces_guard:
        trace = service.traces.setdefault(info.id, MissionTrace.start(info.spec))
    with trace.lock:
        if trace.n_events < upto:
            trace.advance(service.store.events(info, trace.n_events, upto - trace.n_events))
    return trace


def _trace_json(trace: MissionTrace, info: MissionInfo, upto: int) -> dict[str, Any]:
    """psi over time (the decisions up to event ``upto``) and the reporters' FP."""
    with trace.lock:
        points = [
            p for p, seq in zip(trace.points, trace.decision_seqs, strict=True) if seq <= upto
        ]
        rows = [r for r in trace.reports if r.event_id <= upto]
        last = max([seq for seq in trace.decision_seqs if seq <= upto], default=0)
    spec = info.spec
    fps: dict[str, dict[str, Any]] = {}
    for user, section in spec.reporters.items():
        fps[user] = {"user": user, "model": section.name, "fp": None, "reports": 0}
    for r in rows:
        model = spec.reporters[r.user].name if r.user in spec.reporters else "assumed"
        entry = fps.setdefault(r.user, {"user": r.user, "model": model, "fp": None, "reports": 0})
        entry["fp"], entry["reports"] = r.fp_after, entry["reports"] + 1
    for entry in fps.values():
        entry["simulated"] = entry["user"] in spec.simulated_users
    return {
        "last_decision": last,
        "history": {
            "steps": [p[0] for p in points],
            "psi_mean": [[float(v) for v in p[1]] for p in points],
            "psi_low": [[float(v) for v in p[2]] for p in points],
            "psi_high": [[float(v) for v in p[3]] for p in points],
        },
        "reporters": list(fps.values()),
    }


def _explain_routes(app: FastAPI, service: _Service) -> None:
    """``GET .../explain`` (why each site: the policy's terms now, predicted labels, psi
    over time, the reporters' FP) and ``GET .../reports`` (the report log, by pages)."""
    store = service.store

    @app.get("/api/missions/{name}/explain")
    async def explain(name: str, request: Request) -> dict[str, Any]:
        info, _ = service.principal(request, name, _READ)
        cached = service.explain_cache.get(info.id)

        def look(st: MissionState) -> tuple[dict[str, Any], tuple[Any, ...]]:
            fresh = cached is not None and cached["n_events"] == st.n_events
            terms = cached if cached is not None and fresh else explain_state(st)
            return terms, _site_view(st)

        now, view = await run_in_threadpool(store.read, info, look)
        service.explain_cache[info.id] = now  # the same state version gives the same terms
        rows = await service.site_rows(info, view)
        predicted = (await service.summary(info, view))[3]
        version = now["n_events"]
        trace = await run_in_threadpool(_trace, service, info, version)
        traced = _trace_json(trace, info, version)
        for k, row in enumerate(rows):
            row["predicted"] = [float(p) for p in predicted[k]]
            for term in ("risk", "ambiguity", "efe"):
                row[term] = None if now[term] is None else now[term][k]
        spec = info.spec
        return {
            "n_events": version,
            "policy": spec.policy.name,
            "labels": spec.labels,
            "preferred_label": spec.preferred_index,
            "preference": now["preference"],
            "terms_of_event": version,
            "score_stale": traced["last_decision"] < version,
            **traced,
            "sites": rows,
        }

    @app.get("/api/missions/{name}/reports")
    async def report_log(
        name: str, request: Request, page: str = "1", per_page: str = "10"
    ) -> dict[str, Any]:
        info, _ = service.principal(request, name, _READ)
        number, size = (
            bounded_int(page, "page", 10**9, lo=1),
            bounded_int(per_page, "per_page", 100, lo=1),
        )
        n_events, _, _ = await run_in_threadpool(store.counters, info)
        trace = await run_in_threadpool(_trace, service, info, n_events)
        with trace.lock:
            rows = [r for r in trace.reports if r.event_id <= n_events][::-1]  # newest first
        pages = max(1, -(-len(rows) // size))
        number = min(number, pages)
        simulated = set(info.spec.simulated_users)
        return {
            "total": len(rows),
            "page": number,
            "per_page": size,
            "pages": pages,
            "reports": [
                {
                    "event_id": r.event_id,
                    "time": _iso(r.time),
                    "user": r.user,
                    "simulated": r.user in simulated,
                    "site": r.site,
                    "label": r.label,
                    "negative": r.negative,
                    "gamma1": r.gamma1,
                    "fp_assumed": r.fp_assumed,
                    "fp_after": r.fp_after,
                }
                for r in rows[(number - 1) * size : number * size]
            ],
        }


# --- the page's explanations (end)
