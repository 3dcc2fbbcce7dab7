"""The estimation errors at t = T (issue 20's check "PSDA's estimates end closer to the truth"):
the measure against independent computations, recording without touching the regrets, the
storage round trip and the report's statement."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.special import softmax

from oacmab.analysis import NOT_DETECTABLE, SUPPORTED
from oacmab.config import config_hash
from oacmab.errors import ResultsError
from oacmab.mixture import GaussianMixture
from oacmab.reproduce.experiments import sweep_config
from oacmab.reproduce.report import STATEMENTS, evaluate
from oacmab.runner import InProcessExecutor, SweepError, run_seed, run_sweep
from oacmab.runner.sweep import repair
from oacmab.sim import simulate
from oacmab.sim.estimates import estimate_errors, estimates_table, predictive_label_probs
from oacmab.storage import ESTIMATES_FILE, RUNS, load_estimates, load_reports, load_results
from sweep_helpers import comparable, config

C, F = 3, 4


def _truth(rng: np.random.Generator, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """K true Theta (K, C, F), binary contexts (K, C) and their label probabilities (K, F)."""
    theta = rng.normal(size=(k, C, F))
    x = rng.integers(0, 2, size=(k, C)).astype(float)
    x[:, 0] = 1.0  # no all-zero context
    return theta, x, softmax(np.einsum("kcf,kc->kf", theta, x), axis=1)


def _monte_carlo_predictive(
    weights: np.ndarray,
    means: np.ndarray,
    covs: np.ndarray,
    x: np.ndarray,
    rng: np.random.Generator,
    n: int,
) -> np.ndarray:
    """E[softmax(Theta^T x)] under a Gaussian mixture over the flat Theta, (F,): numpy only."""
    comp = rng.choice(len(weights), size=n, p=weights)
    out = np.zeros(F)
    for u in range(len(weights)):
        m = int((comp == u).sum())
        theta = rng.multivariate_normal(means[u], covs[u], size=m).reshape(m, C, F)
        out += softmax(np.einsum("ncf,c->nf", theta, x), axis=1).sum(axis=0)
    return out / n


def test_a_point_mass_belief_has_the_closed_form_error() -> None:
    rng = np.random.default_rng(1)
    theta, x, probs = _truth(rng, 3)
    guess = theta + rng.normal(scale=0.7, size=theta.shape)
    beliefs = [GaussianMixture.from_gaussian(g.reshape(-1), 1e-10 * np.eye(C * F)) for g in guess]
    q = softmax(np.einsum("kcf,kc->kf", guess, x), axis=1)
    tv, pref = estimate_errors(beliefs, x, probs, 2)
    assert tv == pytest.approx(float(np.mean(0.5 * np.abs(q - probs).sum(axis=1))), abs=1e-7)
    assert pref == pytest.approx(float(np.mean(np.abs(q[:, 2] - probs[:, 2]))), abs=1e-7)
    exact = [GaussianMixture.from_gaussian(t.reshape(-1), 1e-10 * np.eye(C * F)) for t in theta]
    assert estimate_errors(exact, x, probs, 2) == pytest.approx((0.0, 0.0), abs=1e-7)


@pytest.mark.parametrize("n_mix", [1, 2])
def test_the_predictive_matches_monte_carlo_over_theta_draws(n_mix: int) -> None:
    """A posterior-sized spread (logit sd about 0.6): the Laplace predictive and its TV error
    agree with 200 000 draws of Theta (Monte Carlo sd about 1e-3)."""
    rng = np.random.default_rng(2)
    _, x, probs = _truth(rng, 2)
    d = C * F
    beliefs, mc = [], []
    for k in range(2):
        w = np.full(n_mix, 1.0 / n_mix)
        means = rng.normal(size=(n_mix, d))
        a = rng.normal(size=(n_mix, d, d)) * 0.12
        covs = a @ a.transpose(0, 2, 1) + 0.05 * np.eye(d)
        beliefs.append(GaussianMixture(w, means, covs))
        mc.append(_monte_carlo_predictive(w, means, covs, x[k], rng, 200_000))
    q_mc = np.array(mc)
    q = predictive_label_probs(beliefs, x, F)
    assert q.shape == (2, F) and np.allclose(q.sum(axis=1), 1.0)
    assert np.abs(q - q_mc).max() < 5e-3
    tv, pref = estimate_errors(beliefs, x, probs, 0)
    assert tv == pytest.approx(float(np.mean(0.5 * np.abs(q_mc - probs).sum(axis=1))), abs=5e-3)
    assert pref == pytest.approx(float(np.mean(np.abs(q_mc[:, 0] - probs[:, 0]))), abs=5e-3)


def test_estimates_table_is_that_of_the_final_beliefs() -> None:
    cfg = config()
    plan = cfg.plan(0)
    seed = run_seed(cfg.root_seed, plan.seed_index, 0)
    res = simulate(plan.scenario, plan.channel, plan.agents, cfg.horizon, seed, [cfg.horizon])
    table = estimates_table(res, cfg.horizon)
    assert list(table.agent) == list(cfg.agents)
    rows = zip(table.agent, table.predictive_tv, table.preferred_error, strict=True)
    for agent, tv, pref in rows:
        got = estimate_errors(
            res.beliefs[agent][cfg.horizon],
            res.scenario.contexts,
            res.scenario.label_probs,
            res.scenario.preferred_label,
        )
        assert (tv, pref) == got
        assert 0.0 <= tv <= 1.0 and 0.0 <= pref <= tv + 1e-12  # |a - b| <= TV for one label
    with pytest.raises(ValueError, match="no beliefs of step 3"):
        estimates_table(res, 3)


def test_recording_leaves_the_regrets_bit_for_bit(tmp_path: Path) -> None:
    """The same sweep with and without recording (single runs and batches): identical steps
    and reports; only the recording one holds estimates."""
    run_sweep(config(), tmp_path / "plain", InProcessExecutor())
    run_sweep(config(record_estimates=True), tmp_path / "single", InProcessExecutor())
    run_sweep(config(record_estimates=True), tmp_path / "batch", InProcessExecutor(), batch_size=3)
    plain = comparable(load_results(tmp_path / "plain"))
    for name in ("single", "batch"):
        pd.testing.assert_frame_equal(plain, comparable(load_results(tmp_path / name)))
        pd.testing.assert_frame_equal(
            load_reports(tmp_path / "plain"), load_reports(tmp_path / name)
        )
    pd.testing.assert_frame_equal(
        load_estimates(tmp_path / "single"), load_estimates(tmp_path / "batch")
    )
    assert not list((tmp_path / "plain" / RUNS).glob(f"*/{ESTIMATES_FILE}"))
    with pytest.raises(ResultsError, match="records no estimates"):
        load_estimates(tmp_path / "plain")


def test_estimates_round_trip_through_storage(tmp_path: Path) -> None:
    cfg = config(record_estimates=True)
    out = tmp_path / "out"
    run_sweep(cfg, out, InProcessExecutor())
    est = load_estimates(out)
    assert len(est) == len(cfg.scenarios) * cfg.runs * len(cfg.agents)
    assert set(est.t) == {cfg.horizon}
    plan = cfg.plan(1)
    run = 2
    seed = run_seed(cfg.root_seed, plan.seed_index, run)
    res = simulate(plan.scenario, plan.channel, plan.agents, cfg.horizon, seed, [cfg.horizon])
    direct = estimates_table(res, cfg.horizon)
    stored = est[(est.scenario == "noisy") & (est.run == run)]
    assert list(stored.agent) == list(direct.agent)
    assert np.array_equal(stored.predictive_tv.to_numpy(), direct.predictive_tv.to_numpy())
    assert np.array_equal(stored.preferred_error.to_numpy(), direct.preferred_error.to_numpy())
    record = json.loads((out / RUNS / "s001_r00002" / "integrity.json").read_text())
    assert record["files"][ESTIMATES_FILE]["rows"] == len(cfg.agents)
    # a run written without its estimates is not a run of this config: recomputed on resume
    victim = out / RUNS / "s000_r00001"
    (victim / ESTIMATES_FILE).unlink()
    record = json.loads((victim / "integrity.json").read_text())
    del record["files"][ESTIMATES_FILE]
    (victim / "integrity.json").write_text(json.dumps(record))
    done, moved = repair(out, cfg)
    assert moved == 1 and (0, 1) not in done
    report = run_sweep(cfg, out, InProcessExecutor())
    assert report.completed == 1
    pd.testing.assert_frame_equal(load_estimates(out), est)


def test_recording_is_part_of_the_config_but_not_of_older_hashes(tmp_path: Path) -> None:
    plain = config()
    assert "record_estimates" not in plain.normalised()
    assert config(record_estimates=False).normalised() == plain.normalised()
    assert config_hash(config(record_estimates=True)) != config_hash(plain)
    run_sweep(plain, tmp_path, InProcessExecutor())
    with pytest.raises(SweepError, match="record_estimates"):
        run_sweep(config(record_estimates=True), tmp_path, InProcessExecutor())


def test_varying_fp_records_estimates_and_no_other_sweep_does() -> None:
    assert sweep_config("varying-fp", 2, 10, 0)["record_estimates"] is True
    for name in ("human-benefit", "assumed-fp", "baselines", "asymptotic"):
        assert "record_estimates" not in sweep_config(name, 2, 10, 0)


# ---- the report's statement ---------------------------------------------------------------
STATEMENT = next(s for s in STATEMENTS if s.key == "psda-estimates")
NUMBER = STATEMENTS.index(STATEMENT) + 1


def _synthetic(psda_shift: float, runs: int = 30) -> pd.DataFrame:
    """Estimates rows of the varying-fp study: every agent's errors around 0.2, PSDA's moved
    by ``psda_shift``; at shift 0 PSDA's differences from each other agent are +-0.01 in
    alternate runs (mean exactly 0)."""
    rng = np.random.default_rng(3)
    rows = []
    for fp in (0.2, 0.4, 0.6):
        base = 0.2 + 0.03 * rng.standard_normal(runs)
        for p in ("aif", "ts"):
            for fusion in ("none", "naive", "psda"):
                if fusion == "psda":
                    tv = base + psda_shift
                    tv = tv + (0.01 * (-1.0) ** np.arange(runs) if psda_shift == 0 else 0.0)
                else:
                    tv = base + (0.002 * rng.standard_normal(runs) if psda_shift else 0.0)
                for r in range(runs):
                    rows.append((f"FP{fp:g}", fp, f"{p}/{fusion}", r, 100, tv[r], tv[r] / 3))
    return pd.DataFrame(
        rows,
        columns=["scenario", "fp_rate", "agent", "run", "t", "predictive_tv", "preferred_error"],
    )


def _verdict(lines: list[str]) -> str:
    line = next(ln for ln in lines if ln.startswith("**Verdict: "))
    return line.split("**Verdict: ")[1].split(".**")[0]


def test_clearly_smaller_psda_errors_are_supported() -> None:
    lines = evaluate(STATEMENT, {"varying-fp": {"estimates": _synthetic(-0.05)}}, NUMBER)
    assert _verdict(lines) == SUPPORTED
    table = [ln for ln in lines if ln.startswith("| FP=")]
    assert len(table) == 12 and all(ln.endswith(f"**{SUPPORTED}** |") for ln in table)
    means = [ln for ln in lines if ln.startswith("| FP0.4 | ts/psda | 30 |")]
    assert len(means) == 1 and "[" in means[0]  # a mean with its interval, in points


def test_equal_errors_are_not_detectable_with_their_mde() -> None:
    lines = evaluate(STATEMENT, {"varying-fp": {"estimates": _synthetic(0.0)}}, NUMBER)
    assert _verdict(lines) == NOT_DETECTABLE
    text = "\n".join(lines)
    assert "12 find no detectable difference (at this run count an effect had to be" in text


def test_the_statement_says_what_is_missing() -> None:
    assert "not run" in evaluate(STATEMENT, {}, NUMBER)[0]
    lines = evaluate(STATEMENT, {"varying-fp": {"steps": None}}, NUMBER)
    assert "record_estimates" in "\n".join(lines)
