"""The stated numerical domain of the Laplace kernel, enforced (docs/math.md 'The numerical
domain'): accurate at its edge against the theta-space reference, refused beyond it, and an agent
inside it never ends up unable to decide."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from oacmab import PSDA, Agent, GaussianMixture, Runnalls, laplace_update
from oacmab.config import ConfigError, parse_config
from oacmab.errors import ConvergenceError
from oacmab.policy import ActiveInference, ThompsonSampling
from oacmab.reference import laplace_theta
from oacmab.update.domain import LOGIT_VARIANCE_MAX, check_domain, logit_variance_bound
from sweep_helpers import tiny_config, to_toml


@pytest.mark.parametrize("seed", range(6))
def test_at_the_edge_of_the_domain_the_kernel_agrees_with_the_theta_space_reference(
    seed: int,
) -> None:
    """s |x|^2 = LOGIT_VARIANCE_MAX (to rounding): the log evidence and the posterior mean agree
    with an independent trust-region Newton in theta space (measured: ~1e-8 and ~1e-12)."""
    rng = np.random.default_rng(seed)
    n_ctx, n_labels = 3, 4
    scale = 10.0 ** rng.uniform(-1, 1)
    direction = rng.uniform(0.1, 1.0, n_ctx)
    x = direction / np.linalg.norm(direction) * np.sqrt(LOGIT_VARIANCE_MAX * (1 - 1e-12) / scale)
    mean = np.full(n_ctx * n_labels, rng.uniform(-1, 1))
    cov = scale * np.eye(n_ctx * n_labels)
    check_domain(cov, x)  # exactly at the edge: accepted
    assert logit_variance_bound(cov, x) == pytest.approx(LOGIT_VARIANCE_MAX)
    label = int(rng.integers(n_labels))
    result = laplace_update(mean, cov, x, label)
    ref_mean, _, ref_log_c = laplace_theta(mean, cov, x, label)
    assert abs(float(result.log_evidence) - ref_log_c) < 1e-6
    assert np.max(np.abs(result.mean - ref_mean)) / np.sqrt(scale) < 1e-6


def test_an_agent_beyond_the_domain_is_refused_naming_the_prior() -> None:
    prior = GaussianMixture.from_gaussian(np.zeros(12), 1e6 * np.eye(12))
    with pytest.raises(ValueError, match=r"prior and contexts .* numerical domain"):
        Agent(np.full((2, 3), 1000.0), 4, 0, prior=prior)
    Agent(np.full((2, 3), 1.0), 4, 0, prior=prior)  # the same prior with small contexts: inside


def test_a_config_beyond_the_domain_is_refused_naming_the_field(tmp_path: Path) -> None:
    data = tiny_config()
    data["belief"] = {"prior_cov_scale": 1e12}
    with pytest.raises(ConfigError, match=r"belief\.prior_cov_scale = .*numerical domain"):
        parse_config(data)
    path = tmp_path / "big.toml"
    path.write_text(to_toml(data))
    result = subprocess.run(
        [sys.executable, "-m", "oacmab", "run", str(path), "--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "belief.prior_cov_scale" in result.stderr
    assert not (tmp_path / "out").exists()


def test_an_update_that_would_leave_a_broken_belief_is_refused_and_the_belief_kept(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import dataclasses

    from oacmab.fusion import NaiveFusion

    agent = Agent(np.ones((2, 2)), 3, 0, ThompsonSampling())
    before = [(b.weights.copy(), b.means.copy(), b.covs.copy()) for b in agent.beliefs]
    counts = agent.counts.copy()
    combine = NaiveFusion.combine

    def broken(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        fused = combine(self, *args, **kwargs)  # what a broken update would return
        return dataclasses.replace(fused, covs=-fused.covs)

    monkeypatch.setattr(NaiveFusion, "combine", broken)
    with pytest.raises(ConvergenceError, match=r"site 0 .*positive definite"):
        agent.observe(0, 1)
    monkeypatch.undo()
    for (w, m, c), b in zip(before, agent.beliefs, strict=True):
        np.testing.assert_array_equal(b.weights, w)
        np.testing.assert_array_equal(b.means, m)
        np.testing.assert_array_equal(b.covs, c)
    np.testing.assert_array_equal(agent.counts, counts)
    agent.select(np.random.default_rng(0))


def test_ten_thousand_random_agent_steps_inside_the_domain_never_break_select() -> None:
    """Random contexts up to 1e3 times the paper's (s |x|^2 up to ~1e5), random readings and
    PSDA reports with random labels (FP 0.3, so mixtures grow and are reduced), decisions by
    AIF and TS: every step leaves beliefs that are finite and SPD, and select() works."""
    rng = np.random.default_rng(2026)
    n_sites, n_ctx, n_labels = 4, 2, 3
    steps = 0
    for policy in (ActiveInference(), ThompsonSampling()):
        for _ in range(10):
            contexts = rng.uniform(0.0, 1.0, (n_sites, n_ctx)) * 10.0 ** rng.uniform(0, 2)
            agent = Agent(contexts, n_labels, 0, policy, PSDA(0.3), Runnalls(6))
            for _ in range(500):
                site = agent.select(rng)
                agent.observe(site, int(rng.integers(n_labels)))
                agent.report(int(rng.integers(n_sites)), int(rng.integers(n_labels)))
                steps += 1
            for belief in agent.beliefs:
                assert np.all(np.isfinite(belief.means)) and np.all(np.isfinite(belief.weights))
                np.linalg.cholesky(belief.covs)
    assert steps == 10_000


def test_a_non_converged_solve_is_an_error_and_the_belief_is_kept(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The fusion rules never return an evidence from a solve the kernel reports as not
    converged: the solve is replaced here by one whose first mixand hit the iteration cap."""
    import dataclasses

    from oacmab.fusion import _common
    from oacmab.update import LaplaceStatus

    real = _common.laplace_batch

    def capped(*args: object, **kwargs: object) -> object:
        res = real(*args, **kwargs)
        status = np.array(res.status, copy=True)
        status[0] = LaplaceStatus.MAX_ITER
        return dataclasses.replace(res, status=status)

    agent = Agent(np.ones((2, 2)), 3, 0, ThompsonSampling(), PSDA(0.2))
    agent.observe(0, 1)
    before, counts = agent.beliefs, agent.counts.copy()
    monkeypatch.setattr(_common, "laplace_batch", capped)
    with pytest.raises(ConvergenceError, match=r"MAX_ITER.*belief is unchanged"):
        agent.report(0, 2)
    with pytest.raises(ConvergenceError):
        agent.observe(1, 0)
    assert agent.beliefs is before and np.array_equal(agent.counts, counts)


def test_the_fusion_functions_refuse_a_belief_beyond_the_domain() -> None:
    from oacmab import naive_update, psda_update

    wide = GaussianMixture.from_gaussian(np.zeros(6), 1e7 * np.eye(6))
    x = np.array([10.0, 10.0])  # lambda_max |x|^2 = 2e9
    for update in (lambda: naive_update(wide, x, 0), lambda: psda_update(wide, x, 0, 0.2)):
        with pytest.raises(ValueError, match="numerical domain"):
            update()
    naive_update(wide, x / 100.0, 0)  # the same belief with a smaller context: inside
