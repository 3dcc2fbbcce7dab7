"""Reporters: given and learned FP rates, the agent's bookkeeping, save/load, the channel.

Measured (numpy model of the same rule, 200 seeds x 3 true FPs, site label probabilities
softmax([3, 0, 0, 0]), Beta(1, 1) prior, 2000 reports): the learned FP's error after 2000
reports has mean +0.041 / +0.010 / -0.028 and s.d. 0.021 / 0.030 / 0.028 for true FP 0.1 /
0.4 / 0.8, largest |error| 0.117. The Beta posterior's own s.d. at that point is 0.007 /
0.011 / 0.009: with uncertain association the expected-count Beta is over-confident (by 3-4x
here) and its mean converges slowly (the missing-information fraction is 0.6-0.8, above 1/2,
so the 1/n-gain update converges slower than 1/sqrt(n)). With the association known
(gamma1 in {0, 1}) the rule is the exact Beta posterior and its s.d. bounds the error.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from oacmab import PSDA, Agent, GaussianMixture
from oacmab.component import ParamError
from oacmab.fusion import REPORTERS, GivenFP, LearnedFP
from oacmab.reduction import Runnalls
from oacmab.sim import AgentSpec, ChannelSpec, ScenarioSpec, simulate

_Z = np.array([3.0, 0.0, 0.0, 0.0])  # C = 1, F = 4: theta are the logits
_P = np.exp(_Z) / np.exp(_Z).sum()


def _report_stream(rng: np.random.Generator, fp: float, n: int) -> list[int]:
    labels = []
    for _ in range(n):
        correct = rng.random() >= fp
        labels.append(int(rng.choice(4, p=_P)) if correct else int(rng.integers(4)))
    return labels


@pytest.mark.parametrize("true_fp", [0.1, 0.4, 0.8])
def test_learned_fp_converges_toward_the_true_fp(true_fp: float) -> None:
    """A site the agent knows (prior N(z, 1e-6 I)); 2000 reports of one reporter. The error
    bound 0.15 is 1.3x the largest error measured over 600 seeded cases (module docstring);
    the learned FPs move from the prior's 0.5 toward the truth."""
    rng = np.random.default_rng(int(true_fp * 10))
    prior = GaussianMixture.from_gaussian(_Z, 1e-6 * np.eye(4))
    agent = Agent(
        np.ones((1, 1)),
        4,
        0,
        fusion=PSDA(),
        reducer=Runnalls(max_components=1),
        prior=prior,
        reporters={"ana": LearnedFP()},
    )
    errors = []
    for i, label in enumerate(_report_stream(rng, true_fp, 2000), start=1):
        agent.report(0, label, reporter="ana")
        if i in (200, 2000):
            errors.append(agent.reporter_fp_rates()["ana"] - true_fp)
    learned = agent.reporters["ana"]
    assert isinstance(learned, LearnedFP)
    assert learned.a + learned.b == pytest.approx(2.0 + 2000, rel=1e-12)
    assert abs(errors[-1]) < 0.15
    assert abs(errors[-1]) < abs(0.5 - true_fp) or abs(0.5 - true_fp) < 0.15


@pytest.mark.parametrize("true_fp", [0.1, 0.4, 0.8])
def test_with_known_association_the_rule_is_the_beta_posterior(true_fp: float) -> None:
    """gamma1 in {0, 1} (zeta observed): a, b are the Beta posterior's counts and the error
    after 2000 reports is within 5 posterior s.d. (holds for any seed but with prob. 6e-7)."""
    rng = np.random.default_rng(7)
    wrong = rng.random(2000) < true_fp
    rep = LearnedFP(a=1.0, b=1.0)
    for w in wrong:
        rep = rep.learn(0.0 if w else 1.0)
    assert (rep.a, rep.b) == (1.0 + np.sum(~wrong), 1.0 + np.sum(wrong))
    assert abs(rep.fp_rate_estimate() - true_fp) < 5 * rep.fp_rate_sd() + 1e-3


def test_quantile_and_mean_estimates() -> None:
    from scipy import stats

    rep = LearnedFP(a=30.0, b=10.0, quantile=0.9)
    assert rep.fp_rate_estimate() == pytest.approx(stats.beta(10.0, 30.0).ppf(0.9), rel=1e-12)
    assert LearnedFP(a=30.0, b=10.0).fp_rate_estimate() == pytest.approx(0.25)
    assert LearnedFP(a=30.0, b=10.0).fp_rate_sd() == pytest.approx(stats.beta(10, 30).std())
    assert rep.learn(None) is rep
    assert GivenFP(0.3).learn(0.9) == GivenFP(0.3)


def test_reports_use_the_reporters_fp() -> None:
    ctx = np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0]])
    agent = Agent(ctx, 4, 0, fusion=PSDA(fp_rate=0.0), reporters={"a": GivenFP(0.7)})
    plain = Agent(ctx, 4, 0, fusion=PSDA(fp_rate=0.7))
    assert agent.report(1, 2, reporter="a") == plain.report(1, 2)
    assert agent.beliefs == plain.beliefs
    assert agent.report(0, 3, reporter="a", negative=True) == plain.report(0, 3, negative=True)
    assert agent.beliefs == plain.beliefs


def test_learned_fp_agent_saves_and_loads_exactly(tmp_path) -> None:
    rng = np.random.default_rng(3)
    ctx = rng.integers(0, 2, size=(3, 2)).astype(float) + np.eye(3, 2)
    agent = Agent(
        ctx,
        3,
        1,
        fusion=PSDA(fp_rate=0.2),
        reporters={"ana": LearnedFP(a=2.0, b=0.5, quantile=0.8), "ben": GivenFP(0.25)},
    )
    for _ in range(15):
        agent.observe(int(rng.integers(3)), int(rng.integers(3)))
        agent.report(
            int(rng.integers(3)),
            int(rng.integers(3)),
            reporter=str(rng.choice(["ana", "ben"])),
            negative=bool(rng.random() < 0.5),
        )
    path = agent.save(tmp_path / "agent.npz")
    loaded = Agent.load(path)
    assert loaded.reporters == agent.reporters
    assert loaded.reporters["ana"].a == agent.reporters["ana"].a  # bit-exact floats
    assert loaded.reporter_fp_rates() == agent.reporter_fp_rates()
    assert loaded.beliefs == agent.beliefs
    # the loaded agent continues exactly as the original
    assert loaded.report(0, 2, reporter="ana") == agent.report(0, 2, reporter="ana")
    assert loaded.reporters == agent.reporters


def test_an_agent_without_reporters_saves_no_reporters(tmp_path) -> None:
    agent = Agent(np.eye(2), 2, 0)
    assert Agent.load(agent.save(tmp_path / "a.npz")).reporters == {}


def test_unknown_reporter_is_named() -> None:
    agent = Agent(np.eye(2), 3, 0, reporters={"ana": LearnedFP(), "ben": GivenFP(0.1)})
    with pytest.raises(ValueError, match="reporter = 'zoe': not a declared reporter; declared: "):
        agent.report(0, 1, reporter="zoe")
    with pytest.raises(ValueError, match="reporter = None: not a declared reporter"):
        agent.report(0, 1)
    anonymous = Agent(np.eye(2), 3, 0)
    with pytest.raises(ValueError, match="reporter = 'ana': this agent declares no reporters"):
        anonymous.report(0, 1, reporter="ana")
    assert agent.reporters["ana"] == LearnedFP()  # nothing learned from the refused reports


@pytest.mark.parametrize(("field", "value"), [("a", 0.0), ("a", -1.0), ("b", 0.0), ("b", -2.0)])
def test_beta_prior_parameters_must_be_positive(field: str, value: float) -> None:
    with pytest.raises(ParamError, match=f"^{field} = {value!r}: must be > 0"):
        LearnedFP(**{field: value})
    with pytest.raises(ParamError, match=f"^{field} = "):
        REPORTERS.from_dict({"name": "learned", "params": {field: value}})


def test_bad_reporter_declarations_are_named() -> None:
    with pytest.raises(ParamError, match=re.escape("quantile = 1.0: must be in")):
        LearnedFP(quantile=1.0)
    with pytest.raises(ValueError, match=re.escape("reporters['x'].fp_rate must be set")):
        Agent(np.eye(2), 2, 0, reporters={"x": GivenFP()})
    with pytest.raises(TypeError, match=re.escape("reporters['x'] must be a Reporter")):
        Agent(np.eye(2), 2, 0, reporters={"x": 0.2})


def test_config_errors_name_the_field() -> None:
    from oacmab.config.schema import parse_config
    from oacmab.errors import ConfigError

    base = {
        "root_seed": 1,
        "runs": 1,
        "horizon": 5,
        "agents": ["aif/psda"],
        "scenarios": [{"n_sites": 2, "n_context": 1, "n_labels": 2}],
    }
    with pytest.raises(ConfigError, match=re.escape("belief.learned_b = 0.0: must be > 0")):
        parse_config({**base, "belief": {"learned_b": 0.0}})
    with pytest.raises(ConfigError, match=re.escape("channel.reporters[0].fp_rate")):
        parse_config({**base, "channel": {"reporters": [{"name": "a", "fp_rate": 1.5}]}})
    with pytest.raises(ConfigError, match=re.escape("channel.reporters[1].name")):
        parse_config({**base, "channel": {"reporters": [{"name": "a"}, {"name": "a"}]}})
    cfg = parse_config(
        {
            **base,
            "channel": {"reporters": [{"name": "a", "fp_rate": 0.2, "share": 2.0}]},
            "belief": {"reporter_model": "learned", "learned_a": 3.0},
            "scenarios": [{"n_sites": 2, "n_context": 1, "n_labels": 2, "negative_prob": 0.5}],
        }
    )
    plan = cfg.plan(0)
    assert plan.channel.negative_prob == 0.5
    assert plan.channel.reporters[0].share == 2.0
    assert plan.agents[0].reporter == LearnedFP(a=3.0)


# ---- the simulated channel ---------------------------------------------------------------------

_SCENARIO = ScenarioSpec(n_sites=3, n_context=2, n_labels=4)


def test_default_channel_and_agents_give_the_anonymous_positive_reports() -> None:
    """No reporters, no negative reports: every report is the paper's (reporter '', not
    negative, learned_fp NaN) and an agent spec with a reporter model behaves as without."""
    seed = np.random.SeedSequence(5)
    channel = ChannelSpec(fp_rate=0.3)
    a = simulate(_SCENARIO, channel, [AgentSpec.parse("aif/psda")], 24, seed)
    b = simulate(_SCENARIO, channel, [AgentSpec.parse("aif/psda", reporter=LearnedFP())], 24, seed)
    assert len(a.reports) > 0
    assert (a.reports["reporter"] == "").all() and not a.reports["negative"].any()
    assert a.reports["learned_fp"].isna().all()
    assert a.steps.drop(columns="decision_seconds").equals(b.steps.drop(columns="decision_seconds"))
    assert a.reports.equals(b.reports)


def test_channel_reporters_and_negative_reports() -> None:
    reporters = ({"name": "ana", "fp_rate": 0.0, "share": 3.0}, {"name": "bo", "fp_rate": 1.0})
    channel = ChannelSpec(reporters=reporters, negative_prob=0.5, report_on="all")
    spec = AgentSpec.parse("aif/psda", reporter=LearnedFP())
    res = simulate(_SCENARIO, channel, [spec], 60, np.random.SeedSequence(9))
    rep = res.reports
    assert set(rep["reporter"]) == {"ana", "bo"}
    share = float((rep["reporter"] == "ana").mean())
    n = len(rep)
    assert abs(share - 0.75) < 5 * np.sqrt(0.75 * 0.25 / n)
    assert rep.loc[rep["reporter"] == "ana", "correct"].all()  # FP 0
    assert not rep.loc[rep["reporter"] == "bo", "correct"].any()  # FP 1
    assert abs(float(rep["negative"].mean()) - 0.5) < 5 * np.sqrt(0.25 / n)
    # learned_fp is that reporter's current estimate, moving from the prior's 0.5
    last = rep.groupby("reporter")["learned_fp"].last()
    assert last["ana"] < 0.5 < last["bo"]
    # the oracle model declares each reporter's true FP
    oracle = AgentSpec.parse("aif/psda", reporter=GivenFP())
    res = simulate(_SCENARIO, channel, [oracle], 12, np.random.SeedSequence(9))
    assert dict(res.reports.groupby("reporter")["learned_fp"].first()) == {"ana": 0.0, "bo": 1.0}


def test_a_correct_negative_report_never_names_the_label_drawn() -> None:
    """Correct negative reports name a label other than the site's fresh draw: with a site
    that (almost) always shows one label, they (almost) never name it."""
    from oacmab.sim import ChannelNoise, make_reports

    rng = np.random.default_rng(0)
    channel = ChannelSpec(negative_prob=1.0, report_on="all", downlink_interval=1)

    class _Sites:  # what make_reports reads of a Scenario; label 1 has probability ~1
        n_sites, n_labels = 1, 3
        label_probs = np.array([[1e-12, 1.0 - 2e-12, 1e-12]])

    noise = ChannelNoise.draw(rng, 400, 1, 1)
    out = [r for t in range(1, 401) for r in make_reports(channel, _Sites(), noise, {}, t)]
    assert all(r.negative and r.correct for r in out)
    assert all(r.label != 1 for r in out)
    counts = np.bincount([r.label for r in out], minlength=3)
    assert abs(counts[0] / 400 - 0.5) < 5 * np.sqrt(0.25 / 400)
