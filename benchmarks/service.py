"""Mission service throughput: reports ingested per second and decision latency (p50/p99).

A mission with K = 15 sites, C = 3, F = 12 (every belief at 10 mixands once warmed up: 12
reports per site first) is served by a real uvicorn process (``oacmab serve``) on 127.0.0.1.

- reports/s: ``--clients`` concurrent HTTP clients send ``--reports`` reports in all, each with
  its own Idempotency-Key, each answered only once committed; the wall time from the first
  request to the last answer. Also the server's CPU time per report (utime + stime of the
  server process, from /proc: the part that does not depend on the other processes of the
  machine).
- decision p50/p99: ``--decisions`` decisions one after the other from a robot client, timed
  at the client (HTTP round trip included), with no other load on the mission; and the same
  while the report clients keep sending ("under load").

Every figure is the median over ``--repeat`` repetitions (the same server and mission). SQLite
(WAL, synchronous=FULL) always; PostgreSQL too: a throwaway cluster is created with initdb and
pg_ctl in a temporary directory (:mod:`oacmab.service.pgcluster`: the Debian binaries under
/usr/lib/postgresql/*/bin; fsync on, synchronous_commit on: as durable as SQLite FULL), or
``--pg URL`` names an empty database, or ``--no-pg`` skips it.

``--profile`` also prints where one report's time goes: the server's timing spans
(``OACMAB_SERVICE_SPANS``) for sequential reports (one client) and for the concurrent ones.

``--uvicorn HTTP/LOOP,...``: the uvicorn HTTP parsers and event loops SQLite is measured with
(``oacmab serve --http --loop``), one server each, in this run, their repetitions interleaved
(so that they share the machine's load alike; also with ``--sqlite-normal``); default
``h11/asyncio`` and, when httptools and uvloop are installed, ``httptools/uvloop`` too.
PostgreSQL is measured with the last of them.

In process (no HTTP, the same mission warmed up the same way): the CPU time of the thread of
one report's apply, of the copy of the state a group takes (deepcopy, as before, against
:meth:`MissionState.clone`), and a restart: the first read after a new :class:`Store` opens
the database (from the newest snapshot) against ``oacmab mission replay`` (the whole log).

    python benchmarks/service.py [--clients 16] [--reports 800] [--repeat 3] [--profile]
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import importlib.util
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, cast

import httpx
import numpy as np

import oacmab.service.pgcluster as pgcluster
from oacmab.service.base import Applied
from oacmab.service.engine import MissionState
from oacmab.service.mission import parse_mission
from oacmab.service.replay import replay
from oacmab.service.store import Store

K, C, F = 15, 3, 12


def mission(k: int = K, c: int = C, f: int = F) -> dict[str, object]:
    rng = np.random.default_rng(0)
    return {
        "name": "bench",
        "labels": [f"label{i}" for i in range(f)],
        "seed": 1,
        "x_common": [1.0] + [0.0] * (c - 1),
        "sites": [
            {"name": f"s{i}", "x": rng.integers(0, 2, c).astype(float).tolist()} for i in range(k)
        ],
        "fusion": {"name": "psda", "fp_rate": 0.2},
        "reduction": {"name": "runnalls", "max_components": 10},
    }


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def throwaway_postgres() -> Iterator[str]:
    """A fresh PostgreSQL cluster (durable settings) with an empty database; yields its URL."""
    if pgcluster.find_bindir() is None:
        raise SystemExit(
            "no PostgreSQL (initdb under /usr/lib/postgresql/*/bin or on PATH): "
            "give --pg URL or --no-pg"
        )
    with pgcluster.cluster(durable=True, prefix="oacmab-bench-pg-") as pg:
        yield pgcluster.create_database(pg.url, "bench")


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class Bench:
    """One server on one database, with the clients of every phase."""

    def __init__(self, url: str, spans: Path | None, serve_args: tuple[str, ...] = ()) -> None:
        store = Store(url)
        store.create_mission(parse_mission(mission()))
        self.sci = store.create_token("bench", "scientist", "bench")
        self.robot = store.create_token("bench", "robot", "bench")
        store.close()
        port = free_port()
        env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
        if spans is not None:
            env["OACMAB_SERVICE_SPANS"] = str(spans)
        cmd = [sys.executable, "-m", "oacmab.service", "serve", "--db", url, "--port", str(port)]
        self.proc = subprocess.Popen(
            [*cmd, *serve_args],
            env=env,
            stdout=subprocess.DEVNULL,
        )
        self.root = f"http://127.0.0.1:{port}"
        self.base = f"{self.root}/api/missions/bench"
        self.keys = 0
        for _ in range(1200):
            try:
                httpx.get(f"{self.root}/api/health", timeout=1)
                break
            except httpx.TransportError:
                time.sleep(0.1)
        else:
            raise RuntimeError("the server did not start")

    def close(self) -> None:
        self.proc.terminate()
        self.proc.wait(30)

    def _key(self) -> str:
        self.keys += 1
        return f"k{self.keys}"

    def reports(self, n: int, clients: int, seed: int, stop: threading.Event | None = None) -> int:
        """``n`` reports from ``clients`` concurrent clients (until ``stop`` if given)."""
        keys = [[self._key() for _ in range(n // clients)] for _ in range(clients)]
        sent = [0] * clients

        def send(c: int) -> None:
            r = np.random.default_rng([seed, c])
            with httpx.Client(headers={"Authorization": f"Bearer {self.sci}"}, timeout=120) as h:
                for i, key in enumerate(keys[c]):
                    if stop is not None and stop.is_set():
                        return
                    h.post(
                        f"{self.base}/reports",
                        json={"site": int(r.integers(K)), "label": int(r.integers(F))},
                        headers={"Idempotency-Key": key},
                    ).raise_for_status()
                    sent[c] = i + 1

        threads = [threading.Thread(target=send, args=(c,)) for c in range(clients)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        return sum(sent)

    def warm_up(self) -> None:
        """12 reports per site: every belief at 10 mixands (reduced on every later report)."""
        rng = np.random.default_rng(2)
        with httpx.Client(headers={"Authorization": f"Bearer {self.sci}"}, timeout=120) as h:
            for i in range(K * 12):
                h.post(
                    f"{self.base}/reports",
                    json={"site": i % K, "label": int(rng.integers(F))},
                    headers={"Idempotency-Key": self._key()},
                ).raise_for_status()

    def rate(self, n: int, clients: int, seed: int) -> tuple[float, float]:
        """(reports/s, server CPU ms per report)."""
        cpu0, tic = cpu_seconds(self.proc.pid), time.perf_counter()
        done = self.reports(n, clients, seed)
        wall, cpu = time.perf_counter() - tic, cpu_seconds(self.proc.pid) - cpu0
        return done / wall, cpu / done * 1e3

    def health_cpu(self, n: int) -> float:
        """Server CPU ms per ``GET /api/health`` (one client): the HTTP layer's own cost."""
        with httpx.Client(timeout=60) as h:
            cpu0 = cpu_seconds(self.proc.pid)
            for _ in range(n):
                h.get(f"{self.root}/api/health").raise_for_status()
            return (cpu_seconds(self.proc.pid) - cpu0) / n * 1e3

    def decisions(self, n: int) -> np.ndarray:
        """Client-side latencies (ms) of ``n`` decisions, one after the other."""
        lat = []
        with httpx.Client(headers={"Authorization": f"Bearer {self.robot}"}, timeout=120) as h:
            for _ in range(n):
                t0 = time.perf_counter()
                h.post(
                    f"{self.base}/decisions", headers={"Idempotency-Key": self._key()}
                ).raise_for_status()
                lat.append(time.perf_counter() - t0)
        return np.asarray(lat) * 1e3

    def decisions_under_load(self, n: int, clients: int, seed: int) -> np.ndarray:
        stop = threading.Event()
        load = threading.Thread(target=self.reports, args=(10**6, clients, seed, stop))
        load.start()
        time.sleep(0.5)
        try:
            return self.decisions(n)
        finally:
            stop.set()
            load.join()


def summarise_spans(path: Path, label: str) -> None:
    """Where the time of one report goes, from the server's spans (medians, ms)."""
    batches: list[dict[str, Any]] = []
    requests: list[dict[str, Any]] = []
    for line in path.read_text().splitlines():
        rec = json.loads(line)
        (batches if rec["kind"] == "batch" else requests).append(rec)
    reqs = [r for r in requests if r["path"] == "reports"]
    if not batches or not reqs:
        return
    n = np.array([float(b["n"]) for b in batches])

    def per_report(key: str) -> float:  # a group's cost shared by its requests
        return float(np.median([b.get(key, 0.0) / b["n"] for b in batches]) * 1e3)

    apply = np.concatenate([b.get("apply", []) for b in batches]) * 1e3
    reduce = np.concatenate([b.get("reduce", []) for b in batches]) * 1e3
    print(f"\n{label}: {len(reqs)} reports in {len(batches)} groups, mean group {n.mean():.2f}")
    print("| span | median ms per report |")
    print("| --- | --- |")
    med = lambda key: float(np.median([r[key] for r in reqs]) * 1e3)  # noqa: E731
    rows = [
        (
            "handler, from its start to the response (HTTP parse by uvicorn not included)",
            med("handler"),
        ),
        ("  parse body, auth (sha256 + cached lookup), validate", med("parse_auth_validate")),
        ("  wait: queued + group transaction (shared), until committed", med("wait")),
        (
            "group: lock the mission row (BEGIN IMMEDIATE / FOR UPDATE) + load it",
            per_report("lock"),
        ),
        ("group: Idempotency-Key lookup (one query per group)", per_report("idempotency")),
        ("group: bring the cached state to the log (catch-up check)", per_report("catch_up")),
        ("group: copy of the state (isolation of a failing request)", per_report("backup")),
        ("apply one report (PSDA update + reduction)", float(np.median(apply))),
        ("  of which the reduction 20 -> 10 mixands", float(np.median(reduce))),
        ("group: insert events + keys, update counters", per_report("insert")),
        ("group: commit (fsync)", per_report("commit")),
    ]
    for name, v in rows:
        print(f"| {name} | {v:.2f} |")


def measure(
    configs: list[tuple[str, str, tuple[str, ...]]],
    args: argparse.Namespace,
    spans_dir: Path | None,
) -> list[dict[str, object]]:
    """Every figure of each (name, database URL, serve arguments) of ``configs``: one server
    each, all started at once, their repetitions interleaved (repetition r of every server
    before repetition r + 1 of any), so that they share the machine's load alike."""
    benches = []
    try:
        for name, url, serve_args in configs:
            spans = spans_dir / f"{len(list(spans_dir.iterdir()))}.jsonl" if spans_dir else None
            benches.append((name, url, spans, Bench(url, spans, serve_args)))
        for name, _, spans, bench in benches:
            bench.warm_up()
            if spans is not None:
                spans.write_text("")  # drop the warm-up's spans
                t0 = time.perf_counter()
                bench.rate(args.profile_reports, 1, 90)
                rtt = (time.perf_counter() - t0) / args.profile_reports * 1e3
                summarise_spans(spans, f"{name}, one client (client round trip {rtt:.2f} ms)")
        health: dict[str, list[float]] = {name: [] for name, *_ in benches}
        for _ in range(args.repeat):
            for name, _, _, bench in benches:
                health[name].append(bench.health_cpu(500))
        rows: list[dict[str, object]] = []
        for clients in args.clients:
            figures: dict[str, dict[str, list[float]]] = {
                name: {k: [] for k in ("rate", "cpu", "p50", "p99", "l50", "l99")}
                for name, *_ in benches
            }
            for _, _, spans, _ in benches:
                if spans is not None:
                    spans.write_text("")
            for rep in range(args.repeat):
                for name, _, _, bench in benches:
                    f = figures[name]
                    r, cpu = bench.rate(args.reports, clients, 100 + rep)
                    f["rate"].append(r)
                    f["cpu"].append(cpu)
                    lat = bench.decisions(args.decisions)
                    f["p50"].append(float(np.percentile(lat, 50)))
                    f["p99"].append(float(np.percentile(lat, 99)))
                    lat = bench.decisions_under_load(args.decisions, clients, 200 + rep)
                    f["l50"].append(float(np.percentile(lat, 50)))
                    f["l99"].append(float(np.percentile(lat, 99)))
            for name, _, spans, _ in benches:
                if spans is not None:
                    summarise_spans(spans, f"{name}, {clients} clients")
                f = figures[name]
                rows.append(
                    {
                        "backend": name,
                        "clients": clients,
                        "reports_per_s": float(np.median(f["rate"])),
                        "cpu_ms_per_report": float(np.median(f["cpu"])),
                        "decision_p50_ms": float(np.median(f["p50"])),
                        "decision_p99_ms": float(np.median(f["p99"])),
                        "loaded_p50_ms": float(np.median(f["l50"])),
                        "loaded_p99_ms": float(np.median(f["l99"])),
                        "all_rates": [round(x, 1) for x in f["rate"]],
                        "all_p99": [round(x, 1) for x in f["p99"]],
                        "health_cpu_ms": float(np.median(health[name])),
                    }
                )
    finally:
        for *_, bench in benches:
            bench.close()
    for name, url, _, _ in benches:
        restart, replayed = restart_cost(url)
        for row in rows:
            if row["backend"] == name:
                row["replay"], row["restart"] = replayed, restart
    return rows


def restart_cost(url: str) -> tuple[tuple[int, int, float, float], tuple[int, float, float]]:
    """What a restart costs: the first read of a new store (from the newest snapshot, then
    the later events: snapshot event, events replayed, wall s, CPU s) against the whole log
    (`oacmab mission replay`, which reads no snapshot: events, wall s, CPU s)."""
    store = Store(url, create=False)
    info = store.require_mission("bench")
    t0, c0 = time.perf_counter(), time.process_time()
    store.read(info, lambda st: st.n_events)
    restart = (time.perf_counter() - t0, time.process_time() - c0)
    snap, replayed = store.rebuilt_from[info.id], store.replayed[info.id]
    t0, c0 = time.perf_counter(), time.process_time()
    result = replay(store, "bench")
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    store.close()
    assert result.ok, result.message
    return (snap, replayed, *restart), (result.n_events, wall, cpu)


def report_fn(site: int, label: int) -> Any:
    def fn(state: MissionState) -> Applied:  # what the app's reports route applies
        gamma1, digest = state.report(site, label, False, "bench")
        return Applied("report", site, label, {"gamma1": gamma1}, digest, gamma1=gamma1)

    return fn


def in_process(tmp: Path, n: int, repeat: int) -> None:
    """CPU (this thread) of one report's apply and of the group's copy of the state."""
    from oacmab.service.engine import warm_up

    warm_up()
    store = Store(f"sqlite:///{tmp / 'inproc.db'}")
    store.create_mission(parse_mission(mission()))
    info = store.require_mission("bench")
    state = store.read(info, lambda st: st.clone())
    rng = np.random.default_rng(2)
    for i in range(K * 12):
        state.report(i % K, int(rng.integers(F)))
    med: dict[str, list[float]] = {"apply": [], "deepcopy": [], "clone": []}
    for _ in range(repeat):
        for name, fn in (
            ("deepcopy", lambda: copy.deepcopy(state)),
            ("clone", state.clone),
            ("apply", lambda: state.report(int(rng.integers(K)), int(rng.integers(F)))),
        ):
            c0 = time.thread_time()
            for _ in range(n):
                fn()
            med[name].append((time.thread_time() - c0) / n * 1e3)
    store.close()
    m = {k: float(np.median(v)) for k, v in med.items()}
    print(
        f"\nin process (CPU of this thread, medians of {repeat} x {n}): one report's apply "
        f"(PSDA + reduction) {m['apply']:.2f} ms; the group's copy of the state: deepcopy "
        f"{m['deepcopy']:.3f} ms, clone {m['clone']:.4f} ms ({m['deepcopy'] / m['clone']:.0f}x)"
    )


def uvicorn_choices(text: str | None) -> list[tuple[str, str]]:
    if text is None:
        fast = all(importlib.util.find_spec(m) for m in ("httptools", "uvloop"))
        text = "h11/asyncio" + (",httptools/uvloop" if fast else "")
    out = []
    for item in text.split(","):
        http, _, loop = item.partition("/")
        if http not in ("h11", "httptools", "auto") or loop not in ("asyncio", "uvloop", "auto"):
            raise SystemExit(
                f"--uvicorn: HTTP/LOOP items (h11|httptools / asyncio|uvloop), got {item!r}"
            )
        out.append((http, loop))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pg", help="an empty PostgreSQL database URL (default: a throwaway cluster)")
    ap.add_argument("--no-pg", action="store_true", help="SQLite only")
    ap.add_argument(
        "--sqlite-normal",
        action="store_true",
        help="also SQLite with --sqlite-synchronous normal (not durable against power loss)",
    )
    ap.add_argument("--clients", type=lambda s: [int(x) for x in s.split(",")], default=[4, 16])
    ap.add_argument("--reports", type=int, default=800, help="reports per repetition")
    ap.add_argument("--decisions", type=int, default=200, help="decisions per repetition")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--profile", action="store_true", help="also print the server's spans")
    ap.add_argument("--profile-reports", type=int, default=200)
    ap.add_argument("--json", help="also write the rows as JSON to this file")
    ap.add_argument(
        "--uvicorn",
        help="HTTP/LOOP,...: the uvicorn configurations SQLite is measured with "
        "(default h11/asyncio, and httptools/uvloop when installed)",
    )
    args = ap.parse_args()
    servers = uvicorn_choices(args.uvicorn)
    if min(args.clients) < 1 or args.reports < max(args.clients) or args.repeat < 1:
        ap.error("--clients must be >= 1, --reports >= the clients, --repeat >= 1")
    date = subprocess.run(["date", "-u"], capture_output=True, text=True).stdout.strip()
    load0 = os.getloadavg()
    rows: list[dict[str, object]] = []
    with contextlib.ExitStack() as stack:
        tmp = Path(stack.enter_context(tempfile.TemporaryDirectory()))
        spans_dir = tmp if args.profile else None
        in_process(tmp, 50, 5)
        sqlite: list[tuple[str, str, tuple[str, ...]]] = []
        for i, (http, loop) in enumerate(servers):
            serve: tuple[str, ...] = ("--http", http, "--loop", loop)
            sqlite.append((f"SQLite ({http}, {loop})", f"sqlite:///{tmp / f'bench{i}.db'}", serve))
        http, loop = servers[-1]
        serve = ("--http", http, "--loop", loop)
        if args.sqlite_normal:
            normal = ("--sqlite-synchronous", "normal", *serve)
            url = f"sqlite:///{tmp / 'normal.db'}"
            sqlite.append((f"SQLite, synchronous=NORMAL ({http}, {loop})", url, normal))
        rows += measure(sqlite, args, spans_dir)
        if not args.no_pg:
            pg = args.pg or stack.enter_context(throwaway_postgres())
            rows += measure([(f"PostgreSQL ({http}, {loop})", pg, serve)], args, spans_dir)
    load1 = os.getloadavg()
    print(
        f"\n{date}; load average {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f} at the start, "
        f"{load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f} at the end; {os.cpu_count()} cores; "
        f"K={K}, C={C}, F={F}, 10 mixands per site; medians of {args.repeat} repetitions of "
        f"{args.reports} reports and {args.decisions} decisions\n"
    )
    print(
        "| backend | clients | reports/s | server CPU ms/report | decision p50 (ms) | "
        "decision p99 (ms) | decision p50/p99 under report load (ms) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(
            f"| {r['backend']} | {r['clients']} | {r['reports_per_s']:.0f} | "
            f"{r['cpu_ms_per_report']:.1f} | {r['decision_p50_ms']:.1f} | "
            f"{r['decision_p99_ms']:.1f} | {r['loaded_p50_ms']:.0f} / {r['loaded_p99_ms']:.0f} |"
        )
    print()
    for r in {str(r["backend"]): r for r in rows}.values():
        n, wall, cpu = cast(tuple[int, float, float], r["replay"])
        snap, replayed, rwall, rcpu = cast(tuple[int, int, float, float], r["restart"])
        print(
            f"{r['backend']}: a restart (first read of a new store) loaded the snapshot of "
            f"event {snap} and replayed {replayed} of {n} events in {rwall:.2f} s "
            f"({rcpu:.2f} s CPU); replaying the whole log (`oacmab mission replay`, which "
            f"agrees) took {wall:.1f} s ({cpu:.1f} s CPU); the HTTP layer: "
            f"{r['health_cpu_ms']:.2f} ms server CPU per GET /api/health"
        )
    if args.json:
        Path(args.json).write_text(json.dumps({"date": date, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
