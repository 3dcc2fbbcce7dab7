"""The HTTP API and the web page (FastAPI). The contract is public; see the README.

Errors are JSON ``{"detail": "...", "field": "..."}`` (``field`` names the offending body
field, header or parameter when there is one). Nothing is stored for a request that fails.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import math
import time
from datetime import UTC, datetime
from importlib.resources import files
from typing import Any

from fastapi import FastAPI, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, StrictBool, StrictInt, ValidationError

from .base import Applied, Conflict, EventRecord, MissionInfo, MissionStorage, Principal
from .engine import MissionState, psi_summary, supports_negative
from .tracing import SPANS

__all__ = ["MAX_BODY", "create_app"]

#: Largest accepted request body, bytes (413 beyond).
MAX_BODY = 16 * 1024
_READ = ("robot", "scientist", "viewer")


class ApiError(Exception):
    def __init__(self, status: int, detail: str, field: str | None = None) -> None:
        super().__init__(detail)
        self.status, self.detail, self.field = status, detail, field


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


def create_app(store: MissionStorage) -> FastAPI:
    """The app serving ``store`` (API under ``/api``, the page at ``/``)."""
    app = FastAPI(
        title="oacmab mission service", docs_url="/api/docs", openapi_url="/api/openapi.json"
    )
    app.state.store = store
    static = files("oacmab.service") / "static"
    app.mount("/static", StaticFiles(directory=str(static)), name="static")
    page = (files("oacmab.service") / "templates" / "index.html").read_text(encoding="utf-8")
    psi_cache: dict[int, tuple[int, tuple[Any, Any, Any]]] = {}

    @app.exception_handler(ApiError)
    async def _api_error(_req: Request, exc: ApiError) -> JSONResponse:
        body: dict[str, Any] = {"detail": exc.detail}
        if exc.field is not None:
            body["field"] = exc.field
        headers = {"WWW-Authenticate": "Bearer"} if exc.status == 401 else None
        return JSONResponse(body, status_code=exc.status, headers=headers)

    def principal(
        request: Request, name: str, roles: tuple[str, ...]
    ) -> tuple[MissionInfo, Principal]:
        auth = request.headers.get("authorization", "")
        scheme, _, token = auth.partition(" ")
        if scheme.lower() != "bearer" or not token.strip():
            raise ApiError(401, "missing bearer token", "Authorization")
        p = store.authenticate(token.strip())
        if p is None:
            raise ApiError(401, "invalid token", "Authorization")
        info = store.mission(name)
        if info is None:
            raise ApiError(404, f"no mission {name!r}", "name")
        if p.mission_id != info.id:
            raise ApiError(403, f"this token is not for mission {name!r}", "Authorization")
        if p.role not in roles:
            raise ApiError(403, f"role {p.role!r} may not do this", "Authorization")
        return info, p

    async def body_of(request: Request, model: type[BaseModel]) -> tuple[Any, str]:
        length = request.headers.get("content-length")
        if length is not None and length.isdigit() and int(length) > MAX_BODY:
            raise ApiError(413, f"request body larger than {MAX_BODY} bytes", "body")
        raw = await request.body()
        if len(raw) > MAX_BODY:
            raise ApiError(413, f"request body larger than {MAX_BODY} bytes", "body")
        try:
            data = json.loads(raw)
        except (ValueError, UnicodeDecodeError):
            raise ApiError(422, "body must be a JSON object", "body") from None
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

    def key_of(request: Request) -> str | None:
        key = request.headers.get("idempotency-key")
        if key is not None and not 1 <= len(key) <= 200:
            raise ApiError(422, "Idempotency-Key must have 1 to 200 characters", "Idempotency-Key")
        return key

    def check_site_label(info: MissionInfo, site: int, label: int) -> None:
        k, f = info.spec.n_sites, info.spec.n_labels
        if not 0 <= site < k:
            raise ApiError(422, f"site must be in 0..{k - 1}, got {site}", "site")
        if not 0 <= label < f:
            raise ApiError(422, f"label must be in 0..{f - 1}, got {label}", "label")

    async def write(
        request: Request,
        info: MissionInfo,
        p: Principal,
        key: str | None,
        h: str,
        fn: Any,
        status: int,
    ) -> JSONResponse:
        """Queue the write for the mission's writer (group commit, :mod:`.writer`) and answer
        once its group is committed; the event loop is free meanwhile."""
        t_submit = time.perf_counter()
        try:
            code, body = await asyncio.wrap_future(store.submit(info, p, key, h, fn, status))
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

    # ------------------------------------------------------------------------ routes
    @app.get("/api/health")
    async def health() -> dict[str, str]:
        return {"status": "ok"}

    @app.get("/api/whoami")
    async def whoami(request: Request) -> dict[str, str]:
        auth = request.headers.get("authorization", "")
        scheme, _, token = auth.partition(" ")
        p = store.authenticate(token.strip()) if scheme.lower() == "bearer" else None
        if p is None:
            raise ApiError(401, "missing or invalid bearer token", "Authorization")
        return {"mission": p.mission, "role": p.role, "user": p.user}

    @app.get("/api/missions/{name}")
    async def mission(name: str, request: Request) -> dict[str, Any]:
        info, _ = principal(request, name, _READ)
        n_events, n_decisions, _chain = await run_in_threadpool(store.counters, info)
        spec = info.spec
        reporters: dict[str, float] = {}
        if spec.reporters:  # the FP that PSDA assumes for each reporter's next report
            reporters = await run_in_threadpool(
                store.read, info, lambda st: dict(st.agent.reporter_fp_rates())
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
            "reporters": reporters,
        }

    @app.post("/api/missions/{name}/decisions", status_code=200)
    async def decisions(name: str, request: Request) -> JSONResponse:
        request.state.t0 = time.perf_counter()
        info, p = principal(request, name, ("robot",))
        key = key_of(request)
        raw = await request.body()
        if len(raw) > MAX_BODY:
            raise ApiError(413, f"request body larger than {MAX_BODY} bytes", "body")
        if raw.strip() not in (b"", b"{}"):
            raise ApiError(422, "a decision takes no body (or {})", "body")

        def fn(state: MissionState) -> Applied:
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

        return await write(request, info, p, key, hashlib.sha256(b"decision").hexdigest(), fn, 200)

    @app.post("/api/missions/{name}/observations", status_code=201)
    async def observations(name: str, request: Request) -> JSONResponse:
        request.state.t0 = time.perf_counter()
        info, p = principal(request, name, ("robot",))
        key = key_of(request)
        obs, h = await body_of(request, ObservationIn)
        check_site_label(info, obs.site, obs.label)

        def fn(state: MissionState) -> Applied:
            digest = state.observe(obs.site, obs.label)
            return Applied("observation", obs.site, obs.label, {}, digest)

        return await write(request, info, p, key, h, fn, 201)

    @app.post("/api/missions/{name}/reports", status_code=201)
    async def reports(name: str, request: Request) -> JSONResponse:
        request.state.t0 = time.perf_counter()
        info, p = principal(request, name, ("scientist",))
        key = key_of(request)
        rep, h = await body_of(request, ReportIn)
        check_site_label(info, rep.site, rep.label)
        if rep.negative and not supports_negative():
            raise ApiError(
                422,
                "negative reports are not supported yet: the library cannot fuse them "
                "(send negative: false)",
                "negative",
            )

        def fn(state: MissionState) -> Applied:
            gamma1, digest = state.report(rep.site, rep.label, rep.negative, p.user)
            return Applied(
                "report",
                rep.site,
                rep.label,
                {"gamma1": gamma1},
                digest,
                gamma1=gamma1,
                negative=rep.negative,
            )

        return await write(request, info, p, key, h, fn, 201)

    @app.get("/api/missions/{name}/sites")
    async def sites(name: str, request: Request) -> list[dict[str, Any]]:
        info, _ = principal(request, name, _READ)

        def snap(state: MissionState) -> Any:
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

        beliefs, ctx, fp, version, visits, reps, scores, last = await run_in_threadpool(
            store.read, info, snap
        )
        cached = psi_cache.get(info.id)
        if cached is None or cached[0] != version:  # the same state gives the same numbers
            summary = await run_in_threadpool(
                psi_summary, beliefs, ctx, fp, info.spec.seed, version
            )
            cached = psi_cache[info.id] = (version, summary)
        mean, low, high = cached[1]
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

    @app.get("/api/missions/{name}/events")
    async def events(name: str, request: Request, after: str = "0") -> list[dict[str, Any]]:
        info, _ = principal(request, name, _READ)
        if not after.isdigit():
            raise ApiError(422, "after must be a non-negative integer", "after")
        rows = await run_in_threadpool(store.events, info, int(after))
        return [_event_json(ev) for ev in rows]

    @app.get("/", response_class=HTMLResponse)
    async def index() -> Response:
        return HTMLResponse(page)

    return app
