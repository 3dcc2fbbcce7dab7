"""The ``mission`` and ``serve`` subcommands; :func:`register` adds them to a CLI.

Each subcommand sets ``handler`` (``args -> exit status``); user mistakes raise
:class:`~oacmab.errors.UserError`, which the CLI prints as ``oacmab: error: ...`` (exit 2).

The database URL comes from ``--db URL``, ``--db-file PATH`` (its first line) or
``$OACMAB_DB``, so that a password need not be on the command line (where ``ps`` shows it);
wherever a URL is shown, its password is masked (:func:`~.db.display_url`).
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..errors import UserError

__all__ = ["register"]

#: The environment variable holding the database URL when neither --db nor --db-file is given.
DB_ENV = "OACMAB_DB"
_DB_HELP = (
    "database URL: sqlite:///FILE or postgresql+psycopg://USER:PASSWORD@HOST/DB (shown with "
    f"its password masked; to keep a password out of `ps`, use --db-file or ${DB_ENV})"
)


def _add_db(p: argparse.ArgumentParser) -> None:
    """The database options of a command: --db, --db-file (one of them, or $OACMAB_DB) and
    --key-dir."""
    group = p.add_mutually_exclusive_group()
    group.add_argument("--db", metavar="URL", help=_DB_HELP)
    group.add_argument(
        "--db-file",
        metavar="PATH",
        help=f"a file whose first line is the database URL (instead of --db or ${DB_ENV})",
    )
    p.add_argument(
        "--key-dir",
        metavar="DIR",
        help="the directory of the missions' log keys (default: FILE.keys beside a SQLite "
        "database FILE, else $OACMAB_KEY_DIR, else ~/.local/share/oacmab/keys)",
    )


def _db_url(args: argparse.Namespace) -> str:
    """The database URL of ``--db``, ``--db-file`` or ``$OACMAB_DB``."""
    if args.db:
        return str(args.db)
    if args.db_file:
        path = Path(args.db_file)
        try:
            lines = path.read_text(encoding="utf-8").splitlines()
        except (OSError, UnicodeDecodeError) as exc:
            reason = exc.strerror if isinstance(exc, OSError) else "not UTF-8 text"
            raise UserError(f"--db-file {path}: cannot read: {reason}") from None
        url = lines[0].strip() if lines else ""
        if not url:
            raise UserError(f"--db-file {path}: empty (its first line must be the URL)")
        return url
    url = os.environ.get(DB_ENV, "").strip()
    if not url:
        raise UserError(f"no database: give --db URL, --db-file PATH or set ${DB_ENV}")
    return url


def _needs_serve(
    handler: Callable[[argparse.Namespace], int],
) -> Callable[[argparse.Namespace], int]:
    """A handler that says in one line what to install when the serve extra is missing."""

    @functools.wraps(handler)
    def run(args: argparse.Namespace) -> int:
        try:
            return handler(args)
        except ModuleNotFoundError as exc:
            if exc.name and exc.name.split(".")[0] in _SERVE_MODULES:
                raise UserError(
                    f"this command needs the serve extra ({exc.name} is missing): "
                    "pip install 'oacmab[serve]'"
                ) from None
            raise

    return run


_SERVE_MODULES = {
    "sqlalchemy",
    "alembic",
    "fastapi",
    "uvicorn",
    "psycopg",
    "httpx",
    "pyarrow",
    "starlette",
    "pydantic",
}


def _store(args: argparse.Namespace, create: bool = False, sqlite_synchronous: str = "full") -> Any:
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import DBAPIError

    from .db import check_url, display_url, schema_revision
    from .store import Store

    url = _db_url(args)
    u = make_url(check_url(url))
    shown = display_url(u)
    if not create and u.get_backend_name() == "sqlite" and not Path(str(u.database)).exists():
        raise UserError(f"--db {shown}: no such file (run `oacmab mission create` first)")

    try:
        store = Store(
            url, create=create, sqlite_synchronous=sqlite_synchronous, key_dir=args.key_dir
        )
        revision = schema_revision(store.engine)
    except DBAPIError as exc:  # the server cannot be reached, refuses the login, ...
        reason = str(exc.orig).strip().splitlines()[0]
        if u.password:
            reason = reason.replace(str(u.password), "***")
        raise UserError(f"cannot open database {shown}: {reason}") from None
    if not create and revision is None:
        raise UserError(f"--db {shown}: no mission database there (run `oacmab mission create`)")
    return store


def _create(args: argparse.Namespace) -> int:
    from .mission import load_mission

    spec = load_mission(args.mission_file)
    store = _store(args, create=True)
    store.create_mission(spec)
    info = store.require_mission(spec.name)
    print(
        f"created mission {spec.name!r}: K = {spec.n_sites} sites, F = {spec.n_labels} "
        f"labels, policy {spec.policy.name}, fusion {spec.fusion.name}, beliefs "
        f"{spec.belief.sharing} by {spec.belief.update}; its log key is "
        f"{store.keys.path(spec.name, info.key_id)} (back it up)"
    )
    return 0


def _token(args: argparse.Namespace) -> int:
    from .tokens import parse_duration

    expires_in = None if args.expires_in is None else parse_duration(args.expires_in)
    store = _store(args)
    token = store.create_token(args.name, args.role, args.user, expires_in)
    until = "" if expires_in is None else f", valid for {args.expires_in}"
    print(
        f"token for {args.user} ({args.role}) on mission {args.name!r}{until}; shown once, "
        "store it now:"
    )
    print(token)
    return 0


def _when(t: float | None) -> str:
    from datetime import UTC, datetime

    return "-" if t is None else datetime.fromtimestamp(t, UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def _tokens(args: argparse.Namespace) -> int:
    store = _store(args)
    rows = store.tokens.list(store.require_stored(args.name).id)
    head = ("id", "role", "user", "created", "last used", "revoked", "expires")
    times = [(t.created, t.last_used, t.revoked, t.expires) for t in rows]
    table = [head] + [
        (str(t.id), t.role, t.user, *(_when(x) for x in ts))
        for t, ts in zip(rows, times, strict=True)
    ]
    widths = [max(len(r[i]) for r in table) for i in range(len(head))]
    for r in table:
        print("  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)).rstrip())
    return 0


def _revoke(args: argparse.Namespace) -> int:
    store = _store(args)
    n = store.tokens.revoke(store.require_stored(args.name).id, args.user, args.token_id)
    which = f"user {args.user!r}" if args.user is not None else f"token {args.token_id}"
    print(f"revoked {n} token(s) of {which} on mission {args.name!r}")
    return 0


def _replay(args: argparse.Namespace) -> int:
    """``mission replay`` and ``mission seal``: the result's line; exit 0 if it is ok."""
    from . import replay

    check = replay.seal if args.mission_command == "seal" else replay.replay
    result = check(_store(args), args.name)
    print(result.message, file=sys.stdout if result.ok else sys.stderr)
    return 0 if result.ok else 1


def _export(args: argparse.Namespace) -> int:
    if args.format == "mcap":
        from .mcap_log import export_mcap as export_events
    else:
        from .replay import export_events

    path = export_events(_store(args), args.name, Path(args.out), force=args.force)
    print(f"wrote {path}")
    return 0


def _token_arg(value: str | None, env: str, what: str) -> str:
    token = value or os.environ.get(env)
    if not token:
        raise UserError(f"a {what} token is needed: --{what}-token or ${env}")
    return token


def _simulate(args: argparse.Namespace) -> int:
    import httpx

    from ..sim.specs import ChannelSpec
    from .simulate import ApiClient, SimulatedWorld, run_simulation

    try:
        channel = ChannelSpec(
            enabled=args.reports_per_visit > 0,
            downlink_interval=args.downlink_interval,
            report_delay=args.report_delay,
            fp_rate=args.fp_rate,
            reports_per_visit=max(args.reports_per_visit, 1),
        )
    except ValueError as exc:
        raise UserError(str(exc)) from None
    if args.horizon < 1:
        raise UserError(f"--horizon must be >= 1, got {args.horizon}")
    robot = ApiClient(args.url, _token_arg(args.robot_token, "OACMAB_ROBOT_TOKEN", "robot"))
    sci = ApiClient(
        args.url, _token_arg(args.scientist_token, "OACMAB_SCIENTIST_TOKEN", "scientist")
    )
    try:
        world = SimulatedWorld(args.seed, args.horizon, channel, args.theta_low, args.theta_high)
        out = run_simulation(robot, sci, args.mission, world)
    except httpx.TransportError as exc:
        raise UserError(f"cannot reach {args.url}: {exc}") from None
    finally:
        robot.close()
        sci.close()
    summary = {
        "arms": out.arms,
        "labels": out.labels,
        "regret": out.regret,
        "psi": out.psi,
        "gamma1": out.gamma1,
    }
    if args.out:
        from ..atomic import atomic_write

        atomic_write(args.out, json.dumps(summary))
    print(f"{args.horizon} steps, {len(out.gamma1)} reports, final regret {out.regret[-1]:.4f}")
    return 0


def _serve(args: argparse.Namespace) -> int:
    import uvicorn

    from .app import create_app

    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)  # one request's linear algebra on one core; requests run in parallel
    except ImportError:  # pragma: no cover
        pass
    from .db import display_url
    from .engine import warm_up

    http, loop = _http_loop(args.http, args.loop)
    store = _store(args, create=True, sqlite_synchronous=args.sqlite_synchronous)
    warm_up()
    shown = display_url(store.url)
    for why in store.refused().values():  # answered 503 with the same reason
        print(f"oacmab: warning: not served: {why}", file=sys.stderr, flush=True)
    print(f"serving {shown} on http://{args.host}:{args.port}/ ({http}, {loop})", flush=True)
    uvicorn.run(
        create_app(store),
        host=args.host,
        port=args.port,
        log_level=args.log_level,
        http=http,
        loop=loop,
    )
    return 0


#: ``oacmab serve --http`` and ``--loop``: the choices and the fast one of each, an optional
#: package (``auto``: the fast one when it is installed, else the pure-Python default).
HTTP_CHOICES = ("auto", "h11", "httptools")
LOOP_CHOICES = ("auto", "asyncio", "uvloop")


def _installed(module: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(module) is not None


def _http_loop(http: str, loop: str) -> tuple[str, str]:
    """The HTTP parser and event loop uvicorn is to use; an explicit choice of one that is
    not installed is a :class:`UserError` naming the option."""
    for option, value, fast, choices in (
        ("--http", http, "httptools", HTTP_CHOICES),
        ("--loop", loop, "uvloop", LOOP_CHOICES),
    ):
        if value not in choices:
            raise UserError(f"{option} must be one of {', '.join(choices)}, got {value!r}")
        if value == fast and not _installed(fast):
            raise UserError(
                f"{option} {fast}: the {fast} package is not installed (pip install {fast})"
            )
    if http == "auto":
        http = "httptools" if _installed("httptools") else "h11"
    if loop == "auto":
        loop = "uvloop" if _installed("uvloop") else "asyncio"
    return http, loop


def register(sub: Any) -> None:
    """Add ``mission`` (create, token, tokens, revoke, replay, seal, export, simulate) and
    ``serve`` to ``sub``."""
    _register_mission(sub)
    _register_serve(sub)


def _named(
    msub: Any, command: str, summary: str, handler: Callable[[argparse.Namespace], int]
) -> Any:
    """The parser of ``mission COMMAND NAME`` (``summary``: its help) with the database
    options."""
    p = msub.add_parser(command, help=summary)
    p.add_argument("name", metavar="NAME", help="the mission's name (its mission file's name)")
    _add_db(p)
    p.set_defaults(handler=_needs_serve(handler))
    return p


def _register_mission(sub: Any) -> None:
    mission = sub.add_parser("mission", help="create and operate a mission (service database)")
    msub = mission.add_subparsers(dest="mission_command", required=True, metavar="COMMAND")

    p = msub.add_parser("create", help="create a mission from a TOML mission file")
    p.add_argument(
        "mission_file", metavar="MISSION.toml", help="the mission file (examples/mission.toml)"
    )
    _add_db(p)
    p.set_defaults(handler=_needs_serve(_create))

    p = _named(msub, "token", "print a new access token (once, as the last line)", _token)
    p.add_argument(
        "--role",
        required=True,
        choices=["robot", "scientist", "viewer"],
        help="robot: decisions and readings; scientist: reports; viewer: reads only",
    )
    p.add_argument("--user", required=True, help="who the token is for (shown in the log)")
    p.add_argument(
        "--expires-in",
        metavar="DURATION",
        help="the token stops working after this long: a whole number and s, m, h, d or w "
        "(e.g. 12h, 30d); default: until revoked",
    )
    _named(
        msub, "tokens", "list a mission's tokens (id, role, user, times; never the secret)", _tokens
    )
    p = _named(
        msub, "revoke", "revoke tokens (within 2 s on every server sharing the database)", _revoke
    )
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--user", help="revoke every token of this user on the mission")
    which.add_argument(
        "--token-id", type=int, metavar="ID", help="revoke this token (its id in `tokens`)"
    )
    _named(
        msub,
        "replay",
        "check the log's MACs and recompute the beliefs; exit 0 if all match",
        _replay,
    )
    _named(
        msub, "seal", "key the log of a mission created before keyed logs, once it replays", _replay
    )
    p = _named(
        msub,
        "export",
        "write the events as Parquet (DIR/events.parquet) or MCAP (DIR/events.mcap)",
        _export,
    )
    p.add_argument("--out", required=True, metavar="DIR", help="the directory to write into")
    p.add_argument(
        "--format",
        choices=["parquet", "mcap"],
        default="parquet",
        help="parquet (default): one table; mcap: one channel per event kind, JSON messages "
        "(Foxglove opens it)",
    )
    p.add_argument(
        "--force", action="store_true", help="replace the file DIR/events.* if it exists"
    )

    p = msub.add_parser("simulate", help="a simulated lander and scientists over HTTP")
    p.add_argument("--url", required=True, help="the server, e.g. http://127.0.0.1:8000")
    p.add_argument("--mission", required=True, metavar="NAME", help="the mission to fly")
    p.add_argument("--robot-token", help="default: $OACMAB_ROBOT_TOKEN")
    p.add_argument("--scientist-token", help="default: $OACMAB_SCIENTIST_TOKEN")
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="the simulated world's seed (its Theta, readings, reports)",
    )
    p.add_argument("--horizon", type=int, default=30, help="T, the number of steps")
    p.add_argument("--fp-rate", type=float, default=0.2, help="true FP of the reports")
    p.add_argument("--downlink-interval", type=int, default=4, help="Delta")
    p.add_argument("--report-delay", type=int, default=2, help="delta")
    p.add_argument("--reports-per-visit", type=int, default=1, help="0: no reports")
    p.add_argument(
        "--theta-low", type=float, default=0.0, help="the hidden Theta ~ U(low, high), low"
    )
    p.add_argument("--theta-high", type=float, default=1.0, help="and high")
    p.add_argument("--out", help="write the run (arms, labels, regret, psi) as JSON")
    p.set_defaults(handler=_needs_serve(_simulate))


def _register_serve(sub: Any) -> None:
    p = sub.add_parser("serve", help="serve the missions of a database (API and web page)")
    _add_db(p)
    p.add_argument("--host", default="127.0.0.1", help="default 127.0.0.1 (this machine only)")
    p.add_argument("--port", type=int, default=8000, help="default 8000")
    p.add_argument(
        "--sqlite-synchronous",
        default="full",
        choices=["full", "normal"],
        help="SQLite only: full (default) makes every answered write durable against a power "
        "loss; normal (WAL) only against a crash of the server process, saving an fsync per "
        "commit",
    )
    p.add_argument(
        "--http",
        default="auto",
        choices=HTTP_CHOICES,
        help="the HTTP parser: auto (default: httptools when installed, else h11), h11, httptools",
    )
    p.add_argument(
        "--loop",
        default="auto",
        choices=LOOP_CHOICES,
        help="the event loop: auto (default: uvloop when installed, else asyncio), asyncio, uvloop",
    )
    p.add_argument(
        "--log-level",
        default="warning",
        choices=["critical", "error", "warning", "info", "debug"],
        help="the server's log level (default warning)",
    )
    p.set_defaults(handler=_needs_serve(_serve))
