"""Mission service throughput: reports ingested per second and decision latency (p50/p99).

A mission with K = 15 sites, C = 3, F = 12 (every belief at 10 mixands once warmed up) is served
by a real uvicorn process on 127.0.0.1; reports come from 4 concurrent clients, each request
with an Idempotency-Key; decisions are timed one at a time from the client (HTTP round trip
included). SQLite always; PostgreSQL when ``--pg URL`` is given (an empty database).

    python benchmarks/service.py [--pg postgresql+psycopg://USER@HOST:PORT/DB] [--reports 400]
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np

from oacmab.service.mission import parse_mission
from oacmab.service.store import Store


def mission(k: int = 15, c: int = 3, f: int = 12) -> dict[str, object]:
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


def run(url: str, n_reports: int, n_decisions: int, clients: int = 4) -> dict[str, float]:
    store = Store(url)
    spec = parse_mission(mission())
    store.create_mission(spec)
    sci = store.create_token("bench", "scientist", "bench")
    robot = store.create_token("bench", "robot", "bench")
    store.close()
    port = free_port()
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "oacmab.service", "serve", "--db", url, "--port", str(port)],
        env=env,
        stdout=subprocess.DEVNULL,
    )
    base = f"http://127.0.0.1:{port}/api/missions/bench"
    try:
        for _ in range(600):
            try:
                httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=1)
                break
            except httpx.TransportError:
                time.sleep(0.1)
        rng = np.random.default_rng(2)
        # warm up: 12 reports per site so that every belief holds 10 mixands
        with httpx.Client(headers={"Authorization": f"Bearer {sci}"}, timeout=60) as h:
            for i in range(15 * 12):
                h.post(
                    f"{base}/reports",
                    json={"site": i % 15, "label": int(rng.integers(12))},
                    headers={"Idempotency-Key": f"w{i}"},
                ).raise_for_status()

        def send(c: int) -> None:
            r = np.random.default_rng([3, c])
            with httpx.Client(headers={"Authorization": f"Bearer {sci}"}, timeout=60) as h:
                for i in range(n_reports // clients):
                    h.post(
                        f"{base}/reports",
                        json={"site": int(r.integers(15)), "label": int(r.integers(12))},
                        headers={"Idempotency-Key": f"c{c}-{i}"},
                    ).raise_for_status()

        tic = time.perf_counter()
        threads = [threading.Thread(target=send, args=(c,)) for c in range(clients)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        rate = (n_reports // clients * clients) / (time.perf_counter() - tic)
        lat = []
        with httpx.Client(headers={"Authorization": f"Bearer {robot}"}, timeout=60) as h:
            for i in range(n_decisions):
                t0 = time.perf_counter()
                h.post(f"{base}/decisions", headers={"Idempotency-Key": f"d{i}"}).raise_for_status()
                lat.append(time.perf_counter() - t0)
        p50, p99 = np.percentile(np.asarray(lat) * 1e3, [50, 99])
        return {"reports_per_s": rate, "decision_p50_ms": float(p50), "decision_p99_ms": float(p99)}
    finally:
        proc.terminate()
        proc.wait(10)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pg", help="an empty PostgreSQL database URL")
    ap.add_argument("--reports", type=int, default=400)
    ap.add_argument("--decisions", type=int, default=200)
    args = ap.parse_args()
    targets = []
    with tempfile.TemporaryDirectory() as tmp:
        targets.append(("SQLite", f"sqlite:///{Path(tmp) / 'bench.db'}"))
        if args.pg:
            targets.append(("PostgreSQL", args.pg))
        print("| database | reports/s | decision p50 (ms) | decision p99 (ms) |")
        print("| --- | --- | --- | --- |")
        for name, url in targets:
            r = run(url, args.reports, args.decisions)
            print(
                f"| {name} | {r['reports_per_s']:.0f} | {r['decision_p50_ms']:.1f} | "
                f"{r['decision_p99_ms']:.1f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
