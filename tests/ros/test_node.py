"""The ROS 2 node with real rclpy and Fast DDS: the example settings file, bad messages, a
whole mission in embedded mode (with a restart) and in bridged mode (with the service
restarted), each equal to :func:`oacmab.sim.simulate` for the same seed."""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from conftest import (
    EXAMPLE_MISSION,
    EXAMPLE_NODE,
    Lander,
    NodeProcess,
    write_settings,
)

from oacmab.agent import Agent
from oacmab.service.mission import load_mission
from oacmab.service.simulate import ApiClient, SimOutcome, SimulatedWorld, drive_lander
from oacmab.sim.simulate import SimResult, simulate
from oacmab.sim.specs import AgentSpec, ChannelSpec

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the service tests' helpers
from service.conftest import LiveServer, make_mission

SEED, HORIZON = 5, 12
CHANNEL = ChannelSpec(downlink_interval=3, report_delay=1, fp_rate=0.2)


def reference(seed: int = SEED, horizon: int = HORIZON) -> SimResult:
    """The in-process simulator on the example mission's sites with the seed's Theta."""
    spec = load_mission(EXAMPLE_MISSION)
    from oacmab.service.simulate import child_seed
    from oacmab.sim.scenario import Scenario

    ss = np.random.SeedSequence(seed)
    xc = np.array(spec.x_common)
    xs = np.array([s.x for s in spec.sites])
    theta = np.random.default_rng(child_seed(ss, 0)).uniform(0, 1, (len(xs), len(xc), 4))
    sites = Scenario(theta, xc, xs, spec.preferred_index)
    return simulate(sites, CHANNEL, [AgentSpec.parse("aif/psda")], horizon, ss)


def assert_equal_to_simulate(out: SimOutcome, res: SimResult | None = None) -> None:
    """``out`` equals ``res``, by default :func:`reference`'s."""
    res = reference() if res is None else res
    assert out.arms == res.steps["arm"].tolist()
    assert out.labels == res.steps["label"].tolist()
    np.testing.assert_allclose(out.regret, res.steps["regret"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(
        np.asarray(out.gamma1, dtype=float), res.reports["gamma1"], rtol=0, atol=1e-12
    )
    assert len(out.gamma1) > 0


def example_drive(decide, observe, report) -> SimOutcome:  # type: ignore[no-untyped-def]
    spec = load_mission(EXAMPLE_MISSION)
    return drive_lander(
        decide,
        observe,
        report,
        spec.x_common,
        [s.x for s in spec.sites],
        spec.n_labels,
        spec.preferred_index,
        SimulatedWorld(SEED, HORIZON, CHANNEL),
    )


# --------------------------------------------------------------------------- the example
def test_example_starts_answers_and_drops_bad_messages(
    domain: int, lander: Lander, tmp_path: Path
) -> None:
    """``oacmab ros-node examples/ros_node.toml`` as is: it offers next_site and answers;
    bad readings and reports (topics and services) are logged and dropped, the node alive."""
    oacmab = str(Path(sys.executable).with_name("oacmab"))
    node = NodeProcess(
        EXAMPLE_NODE, domain, tmp_path / "node.log", tmp_path, command=(oacmab, "ros-node")
    )
    node.start()
    try:
        lander.wait_for("next_site", node)
        d = lander.call("next_site")
        assert d.success and 0 <= d.site < 5 and len(d.scores) == 5, d
        assert d.step == 1 and d.site_name == load_mission(EXAMPLE_MISSION).sites[d.site].name
        lander.until(lambda: len(lander.decisions) == 1 and len(lander.beliefs) >= 1)
        assert lander.decisions[0].site == d.site and list(lander.decisions[0].scores) == list(
            d.scores
        )
        first = lander.beliefs[-1]
        assert first.n_readings == 0 and len(first.psi_mean) == 5 and first.interval == 0.9
        bounds = zip(first.psi_low, first.psi_mean, first.psi_high, strict=True)
        assert all(lo <= m <= hi for lo, m, hi in bounds)
        state = tmp_path / "europa-demo.beliefs.npz"  # relative to the working directory
        saved = state.read_bytes()

        # the settings are read-only ROS parameters
        from rcl_interfaces.srv import DescribeParameters, GetParameters

        get = lander.node.create_client(GetParameters, "/oacmab/get_parameters")
        desc = lander.node.create_client(DescribeParameters, "/oacmab/describe_parameters")
        for c in (get, desc):
            assert c.wait_for_service(timeout_sec=30)
        f = get.call_async(GetParameters.Request(names=["mode", "beliefs_topic", "retries"]))
        lander.executor.spin_until_future_complete(f, timeout_sec=30)
        values = f.result().values
        assert [values[0].string_value, values[1].string_value, values[2].integer_value] == [
            "embedded",
            "beliefs",
            600,
        ]
        f = desc.call_async(DescribeParameters.Request(names=["mode"]))
        lander.executor.spin_until_future_complete(f, timeout_sec=30)
        assert f.result().descriptors[0].read_only

        # bad messages: dropped, logged, answered with the reason
        for site, label in ((5, 0), (-1, 0), (0, 4), (0, -3)):
            lander.readings.publish(lander.Reading(site=site, label=label))
        lander.reports.publish(lander.Report(site=0, label=0, reporter="nobody"))
        lander.reports.publish(lander.Report(site=9, label=0, reporter=""))
        r = lander.call("observe", site=5, label=0)
        assert not r.accepted and "site must be in 0..4, got 5" in r.message
        r = lander.call("report", site=0, label=4, reporter="")
        assert not r.accepted and "label must be in 0..3, got 4" in r.message
        r = lander.call("report", site=0, label=1, reporter="nobody")
        assert not r.accepted and "declares no reporters" in r.message
        lander.until(lambda: node.text().count("dropped") >= 9)
        assert node.alive() and state.read_bytes() == saved  # nothing applied, nothing saved

        # a good reading on the topic is applied and saved; the beliefs follow
        lander.readings.publish(lander.Reading(site=1, label=0))
        lander.until(lambda: lander.beliefs[-1].n_readings == 1)
        expected = load_mission(EXAMPLE_MISSION).make_agent()
        expected.observe(1, 0)
        restored = Agent.load(state)
        for got, want in zip(restored.beliefs, expected.beliefs, strict=True):
            np.testing.assert_array_equal(got.means, want.means)
            np.testing.assert_array_equal(got.covs, want.covs)
        assert lander.call("next_site").step == 2
    finally:
        code = node.stop(signal.SIGINT)
    assert code == 0, node.text()
    assert "Traceback" not in node.text()


# --------------------------------------------------------------------------- embedded
@pytest.mark.parametrize("belief", [None, "shared-vbis-em"])
def test_embedded_mission_equals_simulate_across_a_restart(
    domain: int, lander: Lander, tmp_path: Path, belief: str | None
) -> None:
    """A test lander drives a whole mission through the node's services (decisions,
    readings, reports); the node is killed mid-mission and restarted from its saved beliefs;
    the sites, labels, regret and gamma1 equal simulate()'s for the same seed: for the example
    mission, and for one with a shared belief updated by VB-IS and an EM reporter (its
    generator and reports saved with the beliefs)."""
    from service.test_belief import SETTINGS, example, simulated, toml

    state = tmp_path / "beliefs.npz"
    mission, reporter = EXAMPLE_MISSION, ""
    if belief is not None:
        mission, reporter = tmp_path / "mission.toml", "scientist-1"
        mission.write_text(toml(example(**SETTINGS[belief])))
    config = write_settings(
        tmp_path / "node.toml",
        mode="embedded",
        mission_file=str(mission),
        state_file=str(state),
    )
    node = NodeProcess(config, domain, tmp_path / "node.log", tmp_path)
    node.start()
    restart_at = HORIZON // 2 + 1
    seen: dict[str, bytes] = {}

    def decide(t: int) -> int:
        if t == restart_at:  # SIGKILL: no goodbye, only what was saved
            seen["before"] = state.read_bytes()
            node.stop(signal.SIGKILL)
            node.start()
        lander.wait_for("next_site", node)
        d = lander.call_again("next_site", node)  # repeatable: the same step, the same site
        assert d.success, d.message
        assert d.step == t  # the step is the readings so far + 1, restored too
        return int(d.site)

    def observe(t: int, site: int, label: int) -> None:
        r = lander.call("observe", site=site, label=label)
        assert r.accepted and r.n_readings == t, r.message

    def report(t: int, site: int, label: int) -> float | None:
        r = lander.call("report", site=site, label=label, reporter=reporter)
        assert r.accepted, r.message
        return None if np.isnan(r.gamma1) else float(r.gamma1)

    try:
        lander.wait_for("next_site", node)
        out = example_drive(decide, observe, report)
    finally:
        assert node.stop(signal.SIGINT) == 0, node.text()
    assert_equal_to_simulate(
        out, None if belief is None else simulated(SETTINGS[belief], HORIZON)[0]
    )
    assert "restored from" in node.text()
    # the restarted node started from exactly the saved beliefs
    assert Agent.load(tmp_path / "beliefs.npz").n_steps == HORIZON
    assert len(seen["before"]) > 0
    # every decision was published, the restarted node's too
    lander.until(lambda: len({m.step for m in lander.decisions}) >= HORIZON)
    assert {m.step: m.site for m in lander.decisions} == dict(enumerate(out.arms, 1))


# --------------------------------------------------------------------------- bridged
def test_bridged_mission_equals_simulate_across_a_service_restart(
    domain: int, lander: Lander, tmp_path: Path
) -> None:
    """The node bridged to a real `oacmab serve` (SQLite) with a robot token from a file; the
    scientists report over HTTP (as the web page does). The service is killed mid-mission
    and restarted on the same port while the node retries: the event log has every decision,
    reading and report exactly once, and the mission equals simulate()'s."""
    mission = make_mission(f"sqlite:///{tmp_path / 'mission.db'}")
    server = LiveServer(mission.url, tmp_path / "server.log")
    server.start()
    token = tmp_path / "robot.token"
    token.write_text(mission.tokens["robot"] + "\n", encoding="utf-8")
    config = write_settings(
        tmp_path / "node.toml",
        mode="bridged",
        service_url=server.url,
        mission_name=mission.name,
        token_file=str(token),
        poll_period=0.5,
    )
    node = NodeProcess(config, domain, tmp_path / "node.log", tmp_path)
    node.start()
    scientist = ApiClient(server.url, mission.tokens["scientist"])
    restart_at = HORIZON // 2 + 1
    restarter: list[threading.Thread] = []
    base = f"/api/missions/{mission.name}"
    n_reports = itertools.count()

    def decide(t: int) -> int:
        if t == restart_at:  # the service dies; it comes back while the node retries
            server.kill()

            def back() -> None:
                time.sleep(2.0)
                server.start()

            restarter.append(threading.Thread(target=back))
            restarter[0].start()
        d = lander.call("next_site", timeout=400)
        assert d.success, d.message
        return int(d.site)

    def observe(t: int, site: int, label: int) -> None:
        r = lander.call("observe", site=site, label=label)
        assert r.accepted and r.n_readings == t, r.message

    def report(t: int, site: int, label: int) -> float | None:
        key = f"scientist-report-{next(n_reports)}"
        r = scientist.request("POST", f"{base}/reports", {"site": site, "label": label}, key=key)
        return r["gamma1"]  # type: ignore[no-any-return]

    try:
        lander.wait_for("next_site", node)
        out = example_drive(decide, observe, report)
        for th in restarter:
            th.join()
        # the scientists' reports reach the beliefs topic too (the node polls the service)
        viewer = {"Authorization": f"Bearer {mission.tokens['viewer']}"}
        sites = httpx.get(f"{server.url}{base}/sites", headers=viewer, timeout=30).json()
        lander.until(
            lambda: (
                bool(lander.beliefs)
                and list(lander.beliefs[-1].psi_mean) == [s["psi_mean"] for s in sites]
            )
        )
        events = httpx.get(f"{server.url}{base}/events", headers=viewer, timeout=30).json()
    finally:
        scientist.close()
        code = node.stop(signal.SIGINT)
        server.stop()
    assert code == 0, node.text()
    assert_equal_to_simulate(out)
    kinds = [e["kind"] for e in events]
    assert kinds.count("decision") == HORIZON  # nothing lost, nothing twice
    assert kinds.count("observation") == HORIZON
    assert kinds.count("report") == len(out.gamma1)
    assert [e["site"] for e in events if e["kind"] == "observation"] == out.arms
    assert mission.tokens["robot"] not in node.text()  # the token is never logged
    done = subprocess.run(
        [sys.executable, "-m", "oacmab", "mission", "replay", mission.name, "--db", mission.url],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('mode = "orbit"\n', "mode = 'orbit': must be one of embedded, bridged"),
        ("colour = 3\n", "colour: unknown setting"),
        ("[bridge]\nretries = 0\n", "bridge.retries = 0: must be an integer >= 1"),
        ('mode = "bridged"\n', "bridged mode needs service_url"),
        ('mode = "embedded"\n', "embedded mode needs mission_file"),
        ("mode = \n", "not valid TOML"),
    ],
)
def test_bad_settings_one_line(domain: int, tmp_path: Path, text: str, message: str) -> None:
    """A bad settings file: exit status 2, one line naming the setting, no traceback."""
    config = tmp_path / "node.toml"
    config.write_text(text, encoding="utf-8")
    done = subprocess.run(
        [sys.executable, "-m", "oacmab.ros", str(config)],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "ROS_DOMAIN_ID": str(domain)},
        cwd=tmp_path,
    )
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("oacmab: error: ") and message in lines[0], (
        done.stderr
    )


def test_the_tutorials_lander_loop_runs(domain: int, tmp_path: Path) -> None:
    """examples/ros_lander.py (the tutorial's loop) beside the example node, as written."""
    node = NodeProcess(EXAMPLE_NODE, domain, tmp_path / "node.log", tmp_path)
    node.start()
    try:
        done = subprocess.run(
            [sys.executable, str(EXAMPLE_NODE.with_name("ros_lander.py")), "--steps", "3"],
            capture_output=True,
            text=True,
            timeout=600,
            env={**os.environ, "ROS_DOMAIN_ID": str(domain)},
            cwd=tmp_path,
        )
    finally:
        assert node.stop(signal.SIGINT) == 0, node.text()
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert [line.split(":")[0] for line in lines[:3]] == ["step 1", "step 2", "step 3"]
    assert "3 readings" in lines[2] and len(lines) == 3 + 5
    assert Agent.load(tmp_path / "europa-demo.beliefs.npz").n_steps == 3


def test_the_reference_lists_every_parameter_and_the_example_sets_them() -> None:
    """docs/reference/ros-node.md has a row for every setting, with its table and default;
    examples/ros_node.toml is valid and names the example mission."""
    from oacmab.ros.settings import PARAMETERS, load_settings

    text = (EXAMPLE_NODE.parents[1] / "docs" / "reference" / "ros-node.md").read_text()
    table = text.split("## Settings and parameters")[1].split("##")[0]
    rows = {
        cells[1].strip("`"): cells
        for cells in ([c.strip() for c in line.split("|")] for line in table.splitlines())
        if len(cells) > 4 and cells[1].startswith("`")
    }
    assert set(rows) == {p.name for p in PARAMETERS}
    for p in PARAMETERS:
        assert rows[p.name][2] == (f"`{p.table}`" if p.table else ""), p.name
        if p.default != "":
            assert rows[p.name][3] == f"`{p.default}`", p.name
    settings = load_settings(EXAMPLE_NODE)
    assert settings["mode"] == "embedded"
    assert Path(settings["mission_file"]) == EXAMPLE_MISSION
    assert {p.name for p in PARAMETERS} == set(settings)
