"""The mission file: its component sections checked against the components' own parameter
declarations, and its agent the one the components it names make."""

from __future__ import annotations

import json
import re
import tomllib
from typing import Any

import numpy as np
import pytest

from oacmab.agent import Agent, IsotropicPrior, Preference
from oacmab.component import params_of
from oacmab.errors import ConfigError
from oacmab.fusion import PSDA, GivenFP, LearnedFP
from oacmab.policy import POLICIES, UCB1
from oacmab.reduction import REDUCERS, Salmond
from oacmab.service.engine import MissionState
from oacmab.service.mission import MissionSpec, parse_mission

from .conftest import EXAMPLE


def _example(**edit: Any) -> dict[str, Any]:
    return {**tomllib.loads(EXAMPLE.read_text()), **edit}


def _fails(data: dict[str, Any], message: str) -> None:
    with pytest.raises(ConfigError, match="^" + re.escape(message)):
        parse_mission(data)


def test_the_mission_agent_is_the_agent_of_its_components() -> None:
    """Every setting of the file reaches the agent: after the same readings, reports and
    decisions it equals, bit for bit, an Agent constructed directly from the components the
    file names."""
    data = _example(
        policy={"name": "ucb", "params": {"c": 1.5}},
        fusion={"name": "psda", "fp_rate": 0.3},
        reduction={"name": "salmond", "max_components": 4},
        prior={"mean": 0.2, "cov_scale": 2.0},
        preference_epsilon=0.02,
        reporters={
            "ana": {"name": "learned", "params": {"a": 2.0}},
            "bob": {"name": "given", "params": {"fp_rate": 0.1}},
        },
    )
    state = MissionState.initial(parse_mission(data))
    contexts = np.asarray(data["x_common"]) + np.asarray([s["x"] for s in data["sites"]])
    direct = Agent(
        contexts,
        4,
        0,  # "salts"
        policy=UCB1(c=1.5),
        fusion=PSDA(fp_rate=0.3),
        reducer=Salmond(max_components=4),
        prior=IsotropicPrior(mean=0.2, cov_scale=2.0),
        preference=Preference(epsilon=0.02),
        reporters={"ana": LearnedFP(a=2.0), "bob": GivenFP(fp_rate=0.1)},
    )
    agent = state.agent
    assert (agent.policy, agent.fusion, agent.reducer) == (
        direct.policy,
        direct.fusion,
        direct.reducer,
    )
    assert agent.reporters == direct.reporters
    rng = np.random.default_rng(4)
    for step in range(1, 10):
        _, site, _, _ = state.decide()
        assert site == direct.decide(np.random.default_rng([data["seed"], step])).site
        label, reported = int(rng.integers(4)), int(rng.integers(4))
        state.observe(site, label)
        direct.observe(site, label)
        user, where = ("ana", "bob")[step % 2], int(rng.integers(5)) if step % 3 else site
        state.report(where, reported, False, user)
        direct.report(where, reported, reporter=user)
    for mine, theirs in zip(agent.beliefs, direct.beliefs, strict=True):
        for part in ("weights", "means", "covs"):
            assert np.array_equal(getattr(mine, part), getattr(theirs, part))
    assert agent.reporters == direct.reporters and agent.reporters["ana"] != LearnedFP(a=2.0)


@pytest.mark.parametrize("name", [n for n in POLICIES.names() if n != "oracle"])
def test_policy_params_are_the_policy_parameters(name: str) -> None:
    """``[policy.params]`` takes exactly the parameters the policy declares."""
    cls = POLICIES.get(name)
    params = {f.name: f.default for f, _, _ in params_of(cls)}
    spec = parse_mission(_example(policy={"name": name, "params": params}))
    assert spec.agent_spec().policy == cls(**params)
    _fails(
        _example(policy={"name": name, "params": {"colour": 1}}),
        "mission: policy.params: colour = 1: unknown field",
    )


@pytest.mark.parametrize("name", REDUCERS.names())
def test_reduction_takes_the_reducer_parameters(name: str) -> None:
    """``[reduction]`` holds the reducer's own parameters beside its name, stored with their
    defaults (as the database has always stored them)."""
    cls = REDUCERS.get(name)
    spec = parse_mission(_example(reduction={"name": name}))
    assert spec.agent_spec().reducer == cls()
    stored = json.loads(spec.to_json())["reduction"]
    assert stored == {"name": name, **cls().params()}
    assert MissionSpec.from_json(spec.to_json()) == spec
    _fails(_example(reduction={"name": name, "colour": 0}), "mission: reduction.colour: ")
    _fails(
        _example(reduction={"name": name, "max_components": 0}),
        "mission: reduction.max_components: ",
    )


def test_fusion_and_reporter_sections() -> None:
    """``fusion.fp_rate`` is the FP the agent assumes, for every rule; a rule takes no other
    parameter it does not declare; a reporter's model and parameters are the registered
    reporter's, and a given reporter needs its FP (a mission has no true FP)."""
    for name in ("none", "naive", "psda"):
        spec = parse_mission(_example(fusion={"name": name, "fp_rate": 0.25}))
        assert spec.agent_spec().assumed_fp_rate == 0.25
        _fails(_example(fusion={"name": name, "x": 1}), "mission: fusion.x: ")
    assert parse_mission(_example()).make_agent().fusion == PSDA(fp_rate=0.2)
    _fails(
        _example(reporters={"ana": {"name": "given"}}),
        "mission: reporters.ana.params: fp_rate = unset: a given reporter needs its FP",
    )
    _fails(
        _example(reporters={"ana": {"name": "learned", "params": {"a": -1.0}}}),
        "mission: reporters.ana.params: a = -1.0: must be > 0",
    )
    _fails(_example(reporters={"ana": {"name": "oracle"}}), "mission: reporters.ana.name: ")
    _fails(_example(reporters={"": {"name": "learned"}}), "mission: reporters: ")
