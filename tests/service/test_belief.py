"""The mission file's ``[belief]`` section (what the beliefs are over, their update, VB-IS's
draws) and the EM reporter: validated by the sweep config's own models, stored unless at its
defaults, used by the engine, snapshots, replay, the API and the ROS node's embedded agent,
and bit for bit what the simulator computes with the same settings."""

from __future__ import annotations

import io
import json
import re
import tomllib
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy.special import softmax

from oacmab.batch import BeliefModel
from oacmab.component import params_of
from oacmab.config.schema import BeliefSection
from oacmab.errors import ConfigError
from oacmab.fusion import EMFP, PSDA, REPORTERS
from oacmab.policy import ActiveInference
from oacmab.ros.backends import Embedded
from oacmab.runner.resources import belief_bytes, vbis_bytes
from oacmab.service.app import create_app
from oacmab.service.base import WriteRequest
from oacmab.service.engine import MissionState, spec_digest
from oacmab.service.mission import MissionSpec, parse_mission
from oacmab.service.simulate import SimulatedWorld, child_seed, drive_lander
from oacmab.service.store import Store
from oacmab.sim.scenario import Scenario
from oacmab.sim.simulate import simulate
from oacmab.sim.specs import AgentSpec, ChannelSpec, ReporterSpec

from .conftest import EXAMPLE, cli, make_mission
from .test_group_commit import decision_fn, h, report_fn
from .test_snapshots import (
    _rewrite,
    _shift_a_mean,
    fingerprint,
    full_replay,
    observation_fn,
    restart,
)

SEED = 5  # the mission seed and the simulator's: the VB-IS draws of the same run
#: Belief settings beside today's defaults; the scientist is the token user "scientist-1".
SETTINGS: dict[str, dict[str, Any]] = {
    "shared": {"belief": {"sharing": "shared"}},
    "vbis-em": {
        "belief": {"update": "vbis", "vbis_samples": 8},
        "reporters": {"scientist-1": {"name": "em"}},
    },
    "shared-vbis-em": {
        "belief": {"sharing": "shared", "update": "vbis", "vbis_samples": 8},
        "reporters": {"scientist-1": {"name": "em"}},
    },
    "hierarchical-vbis-em": {
        "belief": {
            "sharing": "hierarchical",
            "theta_spread": 0.25,
            "update": "vbis",
            "vbis_samples": 8,
        },
        "reporters": {"scientist-1": {"name": "em"}},
    },
}


def example(**edit: Any) -> dict[str, Any]:
    return {**tomllib.loads(EXAMPLE.read_text()), "seed": SEED, **edit}


def toml(data: dict[str, Any]) -> str:
    """``data`` (a mission table) as TOML: keys, then ``[[sites]]``, then the tables (their
    sub-tables inline)."""

    def value(v: Any) -> str:
        if isinstance(v, dict):
            return "{ " + ", ".join(f'"{k}" = {value(x)}' for k, x in v.items()) + " }"
        return json.dumps(v)  # strings, numbers, booleans and lists read the same in TOML

    lines = [
        f'"{k}" = {value(v)}' for k, v in data.items() if k != "sites" and not isinstance(v, dict)
    ]
    for site in data["sites"]:
        lines += ["[[sites]]", *(f'"{k}" = {value(v)}' for k, v in site.items())]
    for k, v in data.items():
        if isinstance(v, dict):
            lines += [f'["{k}"]', *(f'"{a}" = {value(b)}' for a, b in v.items())]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- the file


def test_the_belief_section_is_the_config_schemas() -> None:
    """``[belief]`` is derived from BeliefModel's declarations as the sweep config's
    ``belief.update``, ``belief.sharing``, ``belief.vbis_samples`` are: the same fields,
    types, defaults and choices (a value BeliefModel gains reaches both)."""
    names = [f.name for f, _, _ in params_of(BeliefModel)]
    spec = MissionSpec.model_fields["belief"].annotation
    assert spec is not None and sorted(spec.model_fields) == sorted(names)
    for name in names:
        mine, theirs = spec.model_fields[name], BeliefSection.model_fields[name]
        assert (mine.annotation, mine.default, mine.metadata) == (
            theirs.annotation,
            theirs.default,
            theirs.metadata,
        )


@pytest.mark.parametrize(
    ("belief", "message"),
    [
        ({"sharing": "joint"}, "belief.sharing: Input should be 'per-site', 'shared'"),
        ({"sharing": "hierarchical"}, "belief: theta_spread = None: must be set (> 0)"),
        ({"update": "exact"}, "belief.update: Input should be 'laplace' or 'vbis'"),
        ({"vbis_samples": 1}, "belief.vbis_samples: Input should be greater than or equal to 2"),
        ({"vbis_samples": 8.0}, "belief.vbis_samples: Input should be a valid integer"),
        ({"colour": 1}, "belief.colour: Extra inputs are not permitted"),
        ("shared", "belief: Input should be a valid dictionary"),
        (
            {"update": "vbis", "vbis_samples": 10**8},
            "belief.vbis_samples = 100000000: one VB-IS update of up to 10 mixands",
        ),
    ],
)
def test_belief_mistakes_name_the_field(belief: Any, message: str, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="^mission: " + re.escape(message)):
        parse_mission(example(belief=belief))
    path = tmp_path / "bad.toml"
    path.write_text(toml(example(belief=belief)))
    run = cli("mission", "create", str(path), "--db", f"sqlite:///{tmp_path / 'm.db'}")
    assert run.returncode == 2 and run.stdout == ""
    assert run.stderr.startswith(f"oacmab: error: {path}: {message}")
    assert len(run.stderr.strip().splitlines()) == 1


def test_a_mission_without_the_section_is_stored_as_before() -> None:
    """No ``[belief]`` (every mission before it) means BeliefModel's defaults and a stored
    JSON without a ``belief`` entry: the same digest, so snapshots stay valid; other
    settings are stored with the defaults filled in, and they reach the agent spec."""
    before = parse_mission(example())
    assert "belief" not in json.loads(before.to_json())
    assert before.agent_spec().belief == BeliefModel()
    defaults = parse_mission(example(belief={"sharing": "per-site", "update": "laplace"}))
    assert spec_digest(defaults) == spec_digest(before)
    assert MissionSpec.from_json(before.to_json()) == before
    for case in SETTINGS.values():
        spec = parse_mission(example(**case))
        assert json.loads(spec.to_json())["belief"] == BeliefModel(**case["belief"]).params()
        assert spec.agent_spec().belief == BeliefModel(**case["belief"])
        assert MissionSpec.from_json(spec.to_json()) == spec


# ---------------------------------------------------------------------- the simulator


def simulated(case: dict[str, Any], horizon: int) -> Any:
    """``simulate()`` of the mission's sites with ``case``'s settings, built directly from
    the components (not from the mission file), and its world."""
    spec = parse_mission(example(**case))
    ss = np.random.SeedSequence(SEED)
    theta = np.random.default_rng(child_seed(ss, 0)).uniform(0, 1, (5, 3, 4))
    sites = Scenario(
        theta,
        np.asarray(spec.x_common),
        np.asarray([s.x for s in spec.sites]),
        spec.preferred_index,
    )
    em = "reporters" in case
    channel = ChannelSpec(
        downlink_interval=3,
        report_delay=1,
        fp_rate=0.2,
        reporters=(ReporterSpec("scientist-1", fp_rate=0.2),) if em else (),
    )
    agent = AgentSpec(
        ActiveInference(),
        PSDA(),
        belief=BeliefModel(**case["belief"]),
        reporter=EMFP() if em else None,
    )
    # the lander's simulated scientist: one anonymous source, the same draws
    world = SimulatedWorld(
        SEED, horizon, ChannelSpec(downlink_interval=3, report_delay=1, fp_rate=0.2)
    )
    return simulate(sites, channel, [agent], horizon, ss), world, spec


@pytest.mark.parametrize("name", list(SETTINGS))
def test_the_mission_engine_is_the_simulator(name: str) -> None:
    """The mission's state driven by the simulated lander and scientist (the draws of
    ``simulate()`` for the seed) decides, reads and fuses as ``simulate()`` does with the same
    settings: the same sites, labels, gamma1 and learned FPs, bit for bit."""
    case = SETTINGS[name]
    res, world, spec = simulated(case, 12)
    state = MissionState.initial(spec)
    user = "scientist-1" if spec.reporters else None
    fps: list[float] = []

    def report(t: int, site: int, label: int) -> float | None:
        gamma1, _ = state.report(site, label, False, user)
        if user is not None:
            fps.append(state.agent.reporters[user].fp_rate_estimate())
        return gamma1

    def observe(t: int, site: int, label: int) -> None:
        state.observe(site, label)

    sites = (spec.x_common, [s.x for s in spec.sites], spec.n_labels, spec.preferred_index)
    out = drive_lander(lambda t: state.decide()[1], observe, report, *sites, world)
    assert out.arms == res.steps["arm"].tolist()
    assert out.labels == res.steps["label"].tolist()
    assert out.gamma1 == res.reports["gamma1"].tolist() and len(out.gamma1) > 0
    if user is not None:
        assert fps == res.reports["learned_fp"].tolist()
        learned = state.agent.reporters[user]
        assert isinstance(learned, EMFP) and len(learned.reports) == len(fps)
    if spec.belief.sharing == "shared":  # one belief, in every site's slot
        first = state.agent.beliefs[0]
        assert all(np.array_equal(b.covs, first.covs) for b in state.agent.beliefs)


# ------------------------------------------------------------------ snapshots, replay


def _events(state: MissionState, n: int, rng: np.random.Generator, user: str | None) -> None:
    for i in range(n):
        if i % 3 == 0:
            state.decide()
        elif i % 3 == 1:
            state.observe(int(rng.integers(5)), int(rng.integers(4)))
        else:
            state.report(int(rng.integers(5)), int(rng.integers(4)), False, user)


@pytest.mark.parametrize("name", ["shared-vbis-em", "hierarchical-vbis-em"])
def test_a_snapshot_keeps_the_vbis_generator_and_the_em_reports(name: str) -> None:
    """A snapshot holds VB-IS's generator where it stopped, every report the EM reporter
    remembers and a hierarchical belief's belief over Theta_0: a state loaded from it goes on
    bit for bit as the one it was taken of; a snapshot without the generator is refused."""
    spec = parse_mission(example(**SETTINGS[name]))
    state = MissionState.initial(spec)
    _events(state, 12, np.random.default_rng(1), "scientist-1")
    data, checksum = state.to_snapshot()
    loaded = MissionState.initial(spec)
    loaded.load_snapshot(data, checksum)
    assert loaded.agent.reporters == state.agent.reporters
    assert loaded.agent.hierarchy_entries().keys() == state.agent.hierarchy_entries().keys()
    for key, value in state.agent.hierarchy_entries().items():
        assert np.array_equal(loaded.agent.hierarchy_entries()[key], value)
    for s in (state, loaded):
        _events(s, 12, np.random.default_rng(2), "scientist-1")
    assert fingerprint(loaded) == fingerprint(state)
    # the same snapshot without its generator (checksummed again: not damaged, incomplete)
    from oacmab.agent.agent import agent_checksum

    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        entries = {k: np.array(npz[k]) for k in npz.files if k != "checksum"}
    meta = json.loads(str(entries["meta"]))
    del meta["update_rng"]
    entries["meta"] = np.array(json.dumps(meta, sort_keys=True))
    entries["checksum"] = np.array(agent_checksum(entries))
    buffer = io.BytesIO()
    np.savez(buffer, allow_pickle=False, **entries)
    with pytest.raises(ValueError, match="VB-IS generator"):
        MissionState.initial(spec).load_snapshot(buffer.getvalue(), str(entries["checksum"]))


def test_em_reporter_is_stored_with_its_reports() -> None:
    """The EM reporter's remembered reports are state, not parameters: stored beside them by
    ``to_dict`` and read back by ``from_dict`` (JSON and back, exactly)."""
    rep = EMFP(a=2.0).remember(1, 2, np.array([1.0, 0.1, 1 / 3])).remember(0, 0, np.zeros(3))
    back = REPORTERS.from_dict(json.loads(json.dumps(rep.to_dict())))
    assert back == rep and back.reports == rep.reports
    assert REPORTERS.from_dict({"name": "em", "params": {}}) == EMFP()  # stored before
    with pytest.raises(ValueError, match="reports must be"):
        REPORTERS.from_dict({"name": "em", "params": {}, "reports": [[0, "x", []]]})


@pytest.mark.parametrize("name", ["shared", "vbis-em", "hierarchical-vbis-em"])
def test_a_restart_from_a_snapshot_is_the_full_replay(
    db_url: str, tmp_path: Path, name: str
) -> None:
    """Through the store on SQLite and PostgreSQL: a restart from the newest snapshot gives
    the state a full replay of the log gives, bit for bit, and ``mission replay`` passes."""
    path = tmp_path / "m.toml"
    path.write_text(toml(example(**SETTINGS[name])))
    m = make_mission(db_url, path)
    s = Store(db_url, snapshot_every=10)
    info = s.require_mission(m.name)
    sci, robot = (s.authenticate(m.tokens[r]) for r in ("scientist", "robot"))
    assert sci is not None and robot is not None
    rng = np.random.default_rng(3)
    user = "scientist-1" if info.spec.reporters else ""
    for i in range(25):
        site, label = int(rng.integers(5)), int(rng.integers(4))
        fn = (decision_fn, observation_fn(site, label), report_fn(site, label, user))[i % 3]
        s.write(info, WriteRequest((robot, robot, sci)[i % 3], f"k{i}", h(i), fn, 201))
    s.close()
    s, info, state = restart(db_url, m.name)
    assert s.rebuilt_from[info.id] == 20
    assert fingerprint(state) == fingerprint(full_replay(s, info))
    s.close()
    assert cli("mission", "replay", m.name, "--db", db_url).returncode == 0
    # a forged snapshot (its checksum right) with site 2's belief moved is not used, though
    # the last event before it (20, a reading) was at site 4
    _rewrite(db_url, 20, _shift_a_mean)
    s, info, state = restart(db_url, m.name)
    assert s.rebuilt_from[info.id] == 10
    assert fingerprint(state) == fingerprint(full_replay(s, info))
    s.close()


# ------------------------------------------------------------------------- the API


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_a_shared_belief_predicts_every_site_from_the_one_belief(
    db_url: str, tmp_path: Path
) -> None:
    """With a shared belief the API's predicted label distribution of every site, visited or
    not, is :math:`E[softmax(\\Theta^T x_k)]` under the one belief (an independent Monte Carlo
    of 400,000 draws in logit space), the summary names the settings, and a reading of one
    site moves the prediction of a site never visited."""
    path = tmp_path / "m.toml"
    path.write_text(toml(example(belief={"sharing": "shared"}, fusion={"name": "none"})))
    m = make_mission(db_url, path)
    base = f"/api/missions/{m.name}"
    robot, viewer = ({"Authorization": f"Bearer {m.tokens[r]}"} for r in ("robot", "viewer"))
    store = Store(m.url)
    with TestClient(create_app(store)) as c:
        info = c.get(base, headers=viewer).json()
        assert info["belief"] == BeliefModel(sharing="shared").params()
        prior = c.get(f"{base}/explain", headers=viewer).json()["sites"]
        for t in range(4):  # readings of site 0 only
            key = {"Idempotency-Key": f"o{t}"}
            body = {"site": 0, "label": t % 2}
            assert c.post(f"{base}/observations", json=body, headers=robot | key).status_code == 201
        ex = c.get(f"{base}/explain", headers=viewer).json()
        assert c.get("/", headers=viewer).status_code == 200
    state = full_replay(store, store.require_mission(m.name))
    store.close()
    belief = state.agent.beliefs[0]
    assert belief.n_components == 1  # readings keep one Gaussian
    rng = np.random.default_rng(9)
    n, f = 400_000, 4
    for k, row in enumerate(ex["sites"]):
        x = np.asarray(state.agent.contexts[k])
        lift = np.kron(x[:, None], np.eye(f))  # theta (C F,) -> logits x^T Theta (F,)
        mean = lift.T @ belief.means[0]
        cov = lift.T @ belief.covs[0] @ lift
        z = rng.multivariate_normal(mean, cov, size=n)
        p = softmax(z, axis=1)
        err = 5 * p.std(axis=0) / np.sqrt(2000)  # the service's 2000 draws, 5 sigma
        np.testing.assert_array_less(np.abs(np.array(row["predicted"]) - p.mean(axis=0)), err)
        assert row["visits"] == (4 if k == 0 else 0)
    unvisited = [k for k in range(5) if k]
    assert all(ex["sites"][k]["predicted"] != prior[k]["predicted"] for k in unvisited)
    assert ex["sites"][1]["efe"] is not None


# ------------------------------------------------------------------------ resources


def test_the_vbis_estimate_bounds_a_vbis_update() -> None:
    """``vbis_bytes`` bounds the memory one VB-IS update of a mission's agent allocates (the
    largest: a negative report naming one label, so a problem for each of the F - 1 others
    and each of max_components mixands),
    measured by tracemalloc, within a factor 3; a shared belief's arrays fit
    ``belief_bytes`` as a per-site one's do (the core keeps it in every site's slot)."""
    n = 4096
    spec = parse_mission(
        example(
            belief={"update": "vbis", "vbis_samples": n},
            reduction={"name": "runnalls", "max_components": 2},
        )
    )
    agent = spec.make_agent()
    agent.report(1, 0)  # PSDA: two mixands
    assert agent.beliefs[1].n_components == 2
    tracemalloc.start()
    agent.report(1, 0, negative=True)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    estimate = vbis_bytes(4, 2, n)
    assert peak <= estimate <= 3 * peak
    assert vbis_bytes(4, 2, None) == 0
    for sharing in ("per-site", "shared"):
        a = parse_mission(example(belief={"sharing": sharing})).make_agent()
        for t in range(12):
            a.observe(t % 5, t % 4)
            a.report((2 * t) % 5, 1)
        b = a.state.beliefs
        held = sum(x.nbytes for x in (b.weights, b.means, b.covs))
        assert held <= belief_bytes(5, 3, 4, 10)


# ----------------------------------------------------------------------- the ROS node


def test_the_embedded_node_restarts_with_its_belief_settings(tmp_path: Path) -> None:
    """The ROS node's embedded agent is the mission file's, belief settings included: a
    restart from its state file goes on bit for bit as an uninterrupted agent (the VB-IS
    generator and the EM reports are saved), and a state file of other belief settings is
    refused."""
    spec = parse_mission(example(**SETTINGS["shared-vbis-em"]))
    path = tmp_path / "beliefs.npz"
    node = Embedded(spec, path)
    plain = spec.make_agent()
    for t in range(6):
        step = node.decide()
        assert step.site == plain.decide(np.random.default_rng([SEED, t + 1])).site
        node.observe(step.site, t % 4)
        plain.observe(step.site, t % 4)
        if t % 2:
            node.report((step.site + 1) % 5, 2, "scientist-1")
            plain.report((step.site + 1) % 5, 2, reporter="scientist-1")
        if t == 2:
            node = Embedded(spec, path)  # a restart
            assert node.restored
    for mine, theirs in zip(node.agent.beliefs, plain.beliefs, strict=True):
        assert np.array_equal(mine.covs, theirs.covs)
    assert node.agent.reporters == plain.reporters
    with pytest.raises(ConfigError, match="other contexts, reporters or belief settings"):
        Embedded(parse_mission(example(reporters=SETTINGS["vbis-em"]["reporters"])), path)
