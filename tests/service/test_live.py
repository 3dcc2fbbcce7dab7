"""A real uvicorn server: load, SIGKILL during load, the simulated mission over HTTP, and
uvicorn's HTTP parsers and event loops (h11/asyncio always; httptools/uvloop when installed)."""

from __future__ import annotations

import importlib.util
import json
import threading
import time
import uuid
from pathlib import Path

import httpx
import numpy as np
import pytest

from oacmab.service.simulate import child_seed
from oacmab.sim.scenario import Scenario
from oacmab.sim.simulate import simulate
from oacmab.sim.specs import AgentSpec, ChannelSpec

from .conftest import LiveServer, Mission, cli, make_mission
from .test_belief import SEED, SETTINGS, example, simulated, toml

CLIENTS, PER_CLIENT = 16, 50


def send_reports(
    url: str,
    m: Mission,
    client: int,
    out: dict[str, dict[str, object]],
    deadline: float,
    repeat: bool = True,
) -> None:
    """PER_CLIENT reports, each sent with its key, and sent again (a retransmission); on
    connection errors or 5xx retried with the same key until it succeeds."""
    rng = np.random.default_rng([11, client])
    headers = {"Authorization": f"Bearer {m.tokens['scientist']}"}
    with httpx.Client(base_url=url, headers=headers, timeout=30) as http:
        for i in range(PER_CLIENT):
            key = f"c{client}-r{i}-{uuid.uuid4().hex[:6]}"
            body = {"site": int(rng.integers(5)), "label": int(rng.integers(4))}
            answers = []
            for _ in range(2 if repeat else 1):
                while True:
                    assert time.monotonic() < deadline, "load did not finish in time"
                    try:
                        r = http.post(
                            f"/api/missions/{m.name}/reports",
                            json=body,
                            headers={"Idempotency-Key": key},
                        )
                    except httpx.TransportError:
                        time.sleep(0.05)
                        continue
                    if r.status_code >= 500:
                        time.sleep(0.05)
                        continue
                    assert r.status_code == 201, r.text
                    answers.append(r.json())
                    break
            assert all(a == answers[0] for a in answers)  # the retry got the first answer
            out[key] = {**body, **answers[0]}


def run_load(
    url: str, m: Mission, deadline: float
) -> tuple[dict[str, dict[str, object]], list[threading.Thread]]:
    results: dict[str, dict[str, object]] = {}
    threads = [
        threading.Thread(target=send_reports, args=(url, m, c, results, deadline))
        for c in range(CLIENTS)
    ]
    for t in threads:
        t.start()
    return results, threads


def check_log(server: LiveServer, m: Mission, results: dict[str, dict[str, object]]) -> None:
    headers = {"Authorization": f"Bearer {m.tokens['viewer']}"}
    events = httpx.get(
        f"{server.url}/api/missions/{m.name}/events", headers=headers, timeout=30
    ).json()
    reports = [e for e in events if e["kind"] == "report"]
    assert len(reports) == CLIENTS * PER_CLIENT == len(results)
    by_id = {e["event_id"]: e for e in reports}
    ids = [r["event_id"] for r in results.values()]
    assert len(set(ids)) == len(ids)  # every 2xx answer names its own event...
    for r in results.values():  # ...which holds what was sent, with the answered gamma1
        e = by_id[r["event_id"]]
        assert (e["site"], e["label"], e["gamma1"]) == (r["site"], r["label"], r["gamma1"])
    rep = cli("mission", "replay", m.name, "--db", m.url)
    assert rep.returncode == 0, rep.stderr


def test_load_16_clients_50_reports_each(live: tuple[LiveServer, Mission]) -> None:
    server, m = live
    tic = time.monotonic()
    results, threads = run_load(server.url, m, tic + 180)
    for t in threads:
        t.join()
    assert len(results) == CLIENTS * PER_CLIENT
    check_log(server, m, results)


def test_sigkill_during_load(live: tuple[LiveServer, Mission]) -> None:
    server, m = live
    deadline = time.monotonic() + 200
    results, threads = run_load(server.url, m, deadline)
    headers = {"Authorization": f"Bearer {m.tokens['viewer']}"}
    while True:  # kill once a good part of the load is in
        assert time.monotonic() < deadline, "the load did not start"
        n = httpx.get(f"{server.url}/api/missions/{m.name}", headers=headers, timeout=30)
        if n.json()["n_events"] >= 150:
            break
        time.sleep(0.05)
    server.kill()
    time.sleep(0.5)
    server.start()  # same port: the clients' retries reach the new process
    for t in threads:
        t.join()
    check_log(server, m, results)


def test_mission_simulate_equals_simulate(live: tuple[LiveServer, Mission], tmp_path: Path) -> None:
    server, m = live
    seed, horizon = 5, 12
    out = tmp_path / "run.json"
    run = cli(
        "mission",
        "simulate",
        "--url",
        server.url,
        "--mission",
        m.name,
        f"--robot-token={m.tokens['robot']}",  # a token may begin with "-"
        f"--scientist-token={m.tokens['scientist']}",
        "--seed",
        str(seed),
        "--horizon",
        str(horizon),
        "--fp-rate",
        "0.2",
        "--downlink-interval",
        "3",
        "--report-delay",
        "1",
        "--out",
        str(out),
    )
    assert run.returncode == 0, run.stderr
    served = json.loads(out.read_text())
    # the in-process simulator on the same sites: the mission's contexts, the seed's Theta
    info = httpx.get(
        f"{server.url}/api/missions/{m.name}",
        timeout=30,
        headers={"Authorization": f"Bearer {m.tokens['viewer']}"},
    ).json()
    xc, xs = np.array(info["x_common"]), np.array(info["x_site"])
    ss = np.random.SeedSequence(seed)
    theta = np.random.default_rng(child_seed(ss, 0)).uniform(0, 1, (5, 3, 4))
    sites = Scenario(theta, xc, xs, info["preferred_label"])
    channel = ChannelSpec(downlink_interval=3, report_delay=1, fp_rate=0.2)
    res = simulate(sites, channel, [AgentSpec.parse("aif/psda")], horizon, ss)
    assert served["arms"] == res.steps["arm"].tolist()
    assert served["labels"] == res.steps["label"].tolist()
    np.testing.assert_allclose(served["regret"], res.steps["regret"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(served["gamma1"], res.reports["gamma1"], rtol=0, atol=1e-12)
    assert len(served["gamma1"]) > 0
    assert cli("mission", "replay", m.name, "--db", m.url).returncode == 0


@pytest.mark.parametrize("name", ["shared", "vbis-em", "hierarchical-vbis-em"])
def test_mission_simulate_equals_simulate_with_belief_settings(
    db_url: str, tmp_path: Path, name: str
) -> None:
    """A mission with a shared belief, with VB-IS updates and an EM reporter, or with both
    and a hierarchical belief, flown over HTTP by ``mission simulate``, decides and fuses as
    ``simulate()`` with the same settings does, bit for bit; its log replays."""
    path = tmp_path / "m.toml"
    path.write_text(toml(example(**SETTINGS[name])))
    m = make_mission(db_url, path)
    server = LiveServer(m.url, tmp_path / "server.log")
    server.start()
    out = tmp_path / "run.json"
    try:
        run = cli(
            "mission",
            "simulate",
            *("--url", server.url, "--mission", m.name),
            f"--robot-token={m.tokens['robot']}",  # a token may begin with "-"
            f"--scientist-token={m.tokens['scientist']}",
            *("--seed", str(SEED), "--horizon", "12", "--fp-rate", "0.2"),
            *("--downlink-interval", "3", "--report-delay", "1", "--out", str(out)),
        )
    finally:
        server.stop()
    assert run.returncode == 0, run.stderr
    served = json.loads(out.read_text())
    res, _, _ = simulated(SETTINGS[name], 12)
    assert served["arms"] == res.steps["arm"].tolist()
    assert served["labels"] == res.steps["label"].tolist()
    assert served["gamma1"] == res.reports["gamma1"].tolist() and len(served["gamma1"]) > 0
    np.testing.assert_allclose(served["regret"], res.steps["regret"], rtol=0, atol=1e-12)
    assert cli("mission", "replay", m.name, "--db", m.url).returncode == 0


@pytest.mark.parametrize("bad", [["--horizon", "0"], ["--fp-rate", "2"]])
def test_simulate_bad_arguments(bad: list[str]) -> None:
    run = cli(
        "mission",
        "simulate",
        "--url",
        "http://127.0.0.1:9",
        "--mission",
        "m",
        "--robot-token",
        "x",
        "--scientist-token",
        "y",
        *bad,
    )
    assert run.returncode == 2
    assert run.stderr.startswith("oacmab: error: ")


@pytest.mark.parametrize(
    "http, loop",
    [
        ("h11", "asyncio"),
        pytest.param(
            "httptools",
            "uvloop",
            marks=pytest.mark.skipif(
                not all(importlib.util.find_spec(m) for m in ("httptools", "uvloop")),
                reason="httptools and uvloop are optional (not installed)",
            ),
        ),
    ],
)
def test_http_parsers_and_loops(mission: Mission, tmp_path: Path, http: str, loop: str) -> None:
    """The service works the same with the pure-Python HTTP parser and loop and the fast ones:
    a report, its retry, a conflicting key, an oversized body, a bad token, a read."""
    server = LiveServer(mission.url, tmp_path / "server.log", ("--http", http, "--loop", loop))
    server.start()
    try:
        sci = {"Authorization": f"Bearer {mission.tokens['scientist']}"}
        with httpx.Client(base_url=server.url, timeout=30) as c:
            url = f"/api/missions/{mission.name}/reports"
            key = {"Idempotency-Key": "one"}
            first = c.post(url, json={"site": 1, "label": 2}, headers={**sci, **key})
            again = c.post(url, json={"site": 1, "label": 2}, headers={**sci, **key})
            other = c.post(url, json={"site": 0, "label": 2}, headers={**sci, **key})
            big = c.post(url, content=b"{" + b" " * 20_000 + b"}", headers=sci)
            bad = c.post(url, json={"site": 1, "label": 2}, headers={"Authorization": "Bearer x"})
            viewer = {"Authorization": f"Bearer {mission.tokens['viewer']}"}
            events = c.get(f"/api/missions/{mission.name}/events", headers=viewer)
        assert first.status_code == 201 and again.json() == first.json()
        assert other.status_code == 409 and big.status_code == 413 and bad.status_code == 401
        assert [e["event_id"] for e in events.json()] == [first.json()["event_id"]] == [1]
        assert f"({http}, {loop})" in server.log.read_text()
    finally:
        server.stop()
