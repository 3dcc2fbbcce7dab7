r"""Lockstep simulation: the R runs of one scenario advance together, step by step.

:func:`simulate_batch` gives, for every seed, the :class:`~oacmab.sim.SimResult` that
:func:`~oacmab.sim.simulate` gives for it, but each step of an agent is one batched Laplace
solve for the R runs' belief updates and one for their decisions, not R of each:

* the world of each run (sites, outcome uniforms, report noise, downlink steps) is drawn from the
  run's own seed exactly as :func:`~oacmab.sim.simulate` draws it, and every policy draw comes
  from the run's own generator (:func:`~oacmab.sim.agent_seed`), in the same order;
* dynamic scenarios (:mod:`oacmab.sim.dynamics`): each run's timeline (site switches, hazard
  draws, drift, preference schedule) is made by :func:`~oacmab.sim.dynamics.make_timeline`
  from the run's seed as in :func:`~oacmab.sim.simulate`; readings and reports are drawn from
  the sites in force at their step, the preferred label changes in every run at once as
  ``Agent.set_preference`` changes it (the EFE's preference vector, the counts of the new label
  from the label tallies), and regret is taken against the timeline in force;
* forgetting (:class:`~oacmab.agent.Forgetting`) is applied after every reading to all the
  beliefs of all runs in one call of the agent's own
  :meth:`~oacmab.agent.Forgetting.apply_arrays` (what ``Forgetting.apply`` computes per belief);
* single-Gaussian beliefs (no fusion, naive fusion, PSDA assuming FP = 0 or 1: PSDA drops the
  mixands of zero weight) are kept as arrays ``(R, K, d)`` and ``(R, K, d, d)``; mixture beliefs
  (PSDA at 0 < FP < 1, declared reporters, negative reports) as one
  :class:`~oacmab.mixture.GaussianMixture` per (run, site), their mixands stacked into the same
  batched solves, with the weight arithmetic and pruning per (run, site) by the same formulas
  as :mod:`oacmab.fusion`, and Runnalls' reductions of a step's mixtures of one size together
  (the greedy loop elementwise over them);
* the channel's reporters, the agents' declared reporters (one learned reliability per run)
  and negative reports are covered;
* the compiled Newton kernel solves each problem by the same scalar operations whatever else
  shares the batch (:mod:`oacmab.update._kernel`), the logit moments are computed by the same
  compiled function as :func:`~oacmab.update.solve_outcomes`, and every reduction over mixands
  and outcomes runs on arrays of the per-run shape, so the results are bit for bit those of
  per-run simulation (``tests/test_lockstep.py``); only ``decision_seconds`` differs: it is the
  batched decision's wall time divided by R.

Features the lockstep path does not cover fall back to per-run :func:`~oacmab.sim.simulate`
(:func:`lockstep_unsupported` says why): beliefs to record, scenarios given as a
:class:`~oacmab.sim.Scenario` or :class:`~oacmab.sim.dynamics.Timeline` rather than a spec,
components other than the registered ones (policies, fusion rules, forgetting, prior,
preference), and any specification field it does not know set away from its default.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd
from numba import njit
from scipy.special import softmax

from .._numeric import logsumexp
from .._validate import FloatArray, IntArray, check_int
from ..agent import Forgetting, IsotropicPrior, Preference
from ..fusion import PSDA, NaiveFusion, NoFusion, association_probabilities, solve_checked
from ..mixture import GaussianMixture
from ..policy import (
    UCB1,
    ActiveInference,
    DecisionView,
    EpsilonGreedy,
    Oracle,
    RandomPolicy,
    SoftmaxExploration,
    ThompsonSampling,
    argmin_within_tolerance,
)
from ..policy.efe import efe_tail, pad_mixands
from ..reduction import Runnalls, runnalls_reduce_batch
from ..update import logit_moments_into, logit_prior, solve_logits
from .channel import ChannelNoise, downlink_steps
from .dynamics import Timeline, dynamics_rng, is_dynamic, make_timeline
from .scenario import Scenario, sample_scenario
from .simulate import REPORT_COLUMNS, STEP_COLUMNS, SimResult, _child, agent_seed, simulate
from .specs import AgentSpec, ChannelSpec, ScenarioSpec

__all__ = ["lockstep_unsupported", "simulate_batch"]

#: Fields the lockstep path implements; any other field must keep its default value.
_SCENARIO_FIELDS = frozenset(
    {"n_sites", "n_context", "n_labels", "preferred_label", "theta_low", "theta_high",
     "context_prob", "preference_every", "site_switch_every", "site_hazard", "site_drift",
     "preference_schedule", "preference_order", "site_switch_steps"}
)  # fmt: skip
_CHANNEL_FIELDS = frozenset(
    {"enabled", "downlink_interval", "report_delay", "fp_rate", "reports_per_visit", "report_on",
     "reporters", "negative_prob"}
)  # fmt: skip
_AGENT_FIELDS = frozenset(
    {"policy", "fusion", "reducer", "prior", "preference", "assumed_fp_rate", "reporter",
     "forgetting"}
)  # fmt: skip
_POLICIES = (
    ActiveInference,
    ThompsonSampling,
    UCB1,
    EpsilonGreedy,
    SoftmaxExploration,
    RandomPolicy,
    Oracle,
)
_FUSIONS = (NoFusion, NaiveFusion, PSDA)


def _non_default(obj: Any, known: frozenset[str]) -> list[str]:
    """Fields of the dataclass ``obj`` outside ``known`` whose value is not the default."""
    out = []
    for f in dataclasses.fields(obj):
        if f.name in known:
            continue
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            out.append(f.name)
            continue
        if getattr(obj, f.name) != default:
            out.append(f.name)
    return out


def lockstep_unsupported(
    scenario: Any, channel: ChannelSpec, agents: Sequence[AgentSpec], record_beliefs: Any = ()
) -> str | None:
    """Why :func:`simulate_batch` must fall back to per-run simulation, or None."""
    if not isinstance(scenario, ScenarioSpec) or type(scenario) is not ScenarioSpec:
        return "the scenario is not a plain ScenarioSpec"
    bad = _non_default(scenario, _SCENARIO_FIELDS)
    if bad:
        return f"scenario fields {bad}"
    if type(channel) is not ChannelSpec:
        return "the channel is not a plain ChannelSpec"
    bad = _non_default(channel, _CHANNEL_FIELDS)
    if bad:
        return f"channel fields {bad}"
    if tuple(record_beliefs):
        return "beliefs are recorded"
    for spec in agents:
        if type(spec) is not AgentSpec:
            return f"agent {spec!r} is not a plain AgentSpec"
        bad = _non_default(spec, _AGENT_FIELDS)
        if bad:
            return f"agent {spec.name}: fields {bad}"
        if type(spec.forgetting) is not Forgetting:
            return f"agent {spec.name}: forgetting {type(spec.forgetting).__name__}"
        if type(spec.prior) is not IsotropicPrior or type(spec.preference) is not Preference:
            return f"agent {spec.name}: a prior or preference other than the library's"
        if type(spec.policy) not in _POLICIES:
            return f"agent {spec.name}: policy {type(spec.policy).__name__}"
        if type(spec.fusion) not in _FUSIONS:
            return f"agent {spec.name}: fusion {type(spec.fusion).__name__}"
    return None


def simulate_batch(
    scenario: ScenarioSpec,
    channel: ChannelSpec,
    agents: Sequence[AgentSpec],
    horizon: int,
    seeds: Sequence[np.random.SeedSequence],
    record_beliefs: Sequence[int] = (),
) -> list[SimResult]:
    """``[simulate(scenario, channel, agents, horizon, s) for s in seeds]``, in lockstep.

    The runs advance together: at each step one batched computation serves every run's
    decision and one every run's belief update (module docstring). Cases the lockstep path
    does not cover (:func:`lockstep_unsupported`) are simulated run by run.
    """
    seeds = list(seeds)
    for s in seeds:
        if not isinstance(s, np.random.SeedSequence):
            raise TypeError(f"seeds must be numpy.random.SeedSequence, got {type(s).__name__}")
    if lockstep_unsupported(scenario, channel, agents, record_beliefs) is not None or not seeds:
        return [
            simulate(scenario, channel, agents, horizon, s, record_beliefs=record_beliefs)
            for s in seeds
        ]
    names = [a.name for a in agents]
    if len(set(names)) != len(names):
        raise ValueError(f"agents must have distinct names, got {names}")
    horizon = check_int(horizon, "horizon", minimum=1)
    worlds = [_World.draw(scenario, channel, horizon, s) for s in seeds]
    steps: list[list[dict[str, Any]]] = [[] for _ in seeds]
    reports: list[list[dict[str, Any]]] = [[] for _ in seeds]
    for spec in agents:
        frames, columns = _Lockstep(spec, channel, worlds, horizon, seeds).run()
        for r in range(len(seeds)):
            steps[r].append(frames[r])
            reports[r].append(columns[r])
    return [_result(w, s, r) for w, s, r in zip(worlds, steps, reports, strict=True)]


# ------------------------------------------------------------------------------- worlds
@dataclasses.dataclass(frozen=True)
class _World:
    """One run's sites and common random numbers, drawn as :func:`simulate` draws them."""

    sites: Scenario
    timeline: Timeline
    u_outcome: FloatArray
    downlinks: frozenset[int]
    #: (T+1, K, R_v): the label and correctness of the report on (step, site, j), had the
    #: site been visited at that step (what ``make_reports`` draws from the same uniforms)
    report_label: IntArray
    report_correct: np.ndarray
    #: (T+1, K, R_v): the index of the channel reporter of that report (0 without reporters)
    report_who: IntArray
    #: (T+1, K, R_v): whether that report is negative ("the site does not show label")
    report_negative: np.ndarray

    @classmethod
    def draw(
        cls, spec: ScenarioSpec, channel: ChannelSpec, horizon: int, seed: np.random.SeedSequence
    ) -> _World:
        sites = sample_scenario(np.random.default_rng(_child(seed, 0)), spec)
        timeline = (
            make_timeline(spec, sites, horizon, dynamics_rng(seed))
            if is_dynamic(spec)
            else Timeline.constant(sites, horizon)
        )
        u_outcome = np.random.default_rng(_child(seed, 1)).random(horizon + 1)
        noise = ChannelNoise.draw(
            np.random.default_rng(_child(seed, 2)), horizon, sites.n_sites,
            channel.reports_per_visit,
        )  # fmt: skip
        # make_reports' draws for every (step, site, j) at once: draw_label's inverse CDF
        # (the number of cdf entries <= u * cdf[-1], at most F - 1) and the uniform label;
        # a report on step s is drawn from the sites in force at s (simulate's _reports)
        n_labels = sites.n_labels
        if len(timeline.epochs) == 1:
            cdf = np.cumsum(sites.label_probs, axis=1)[None, :, None, :]  # (1, K, 1, F)
        else:
            probs = np.stack([e.label_probs for e in timeline.epochs])  # (E, K, F)
            cdf = np.cumsum(probs, axis=2)[timeline.epoch][:, :, None, :]  # (T+1, K, 1, F)
        true_label = (cdf <= (noise.u_true_label[..., None] * cdf[..., -1:])).sum(axis=-1)
        true_label = np.minimum(true_label, n_labels - 1)
        wrong_label = np.minimum((noise.u_uniform_label * n_labels).astype(np.int64), n_labels - 1)
        if channel.reporters:  # draw_label over the shares, then that reporter's FP
            shares = np.cumsum([r.share for r in channel.reporters])
            who = (shares <= (noise.u_reporter[..., None] * shares[-1])).sum(axis=-1)
            who = np.minimum(who, len(channel.reporters) - 1)
            fp: Any = np.array([r.fp_rate for r in channel.reporters])[who]
        else:
            who, fp = np.zeros(noise.u_wrong.shape, dtype=np.int64), channel.fp_rate
        correct = noise.u_wrong >= fp
        negative = noise.u_negative < channel.negative_prob
        if np.any(negative):  # a correct negative report names a label other than a fresh draw
            other = np.minimum(
                (noise.u_other_label * (n_labels - 1)).astype(np.int64), n_labels - 2
            )
            true_label = np.where(
                negative, np.where(other < true_label, other, other + 1), true_label
            )
        return cls(
            sites,
            timeline,
            u_outcome,
            frozenset(downlink_steps(channel, horizon)),
            np.where(correct, true_label, wrong_label),
            correct,
            who,
            negative,
        )


def _frame(
    parts: list[dict[str, Any]], names: list[str], strings: tuple[str, ...] = ()
) -> pd.DataFrame:
    """One table from the agents' column dicts (in agent order), built once; the columns in
    ``strings`` get pandas' string dtype even when empty (``astype("str")`` in simulate)."""
    data: dict[str, Any] = {c: np.concatenate([p[c] for p in parts]) for c in names}
    for c in strings:
        data[c] = pd.array(data[c], dtype="str")
    return pd.DataFrame(data, columns=names)


def _result(world: _World, steps: list[dict[str, Any]], reports: list[dict[str, Any]]) -> SimResult:
    # the dtypes of simulate's tables: int64, bool, float64 columns as built; the string
    # columns become pandas' string dtype as there (the equality tests compare the dtypes)
    sites = world.sites
    return SimResult(
        steps=_frame(steps, STEP_COLUMNS),
        reports=_frame(reports, REPORT_COLUMNS, strings=("reporter",)),
        psi=sites.psi,
        scenario=sites,
        beliefs={},
        timeline=world.timeline,
    )


# ----------------------------------------------------------------------------- kernels
#: ``laplace_batch`` with the fusion rules' checks (domain, convergence), one context per row.
_checked_batch = solve_checked


@njit(cache=True, error_model="numpy")
def _moments_rows(
    means: FloatArray, covs: FloatArray, xs: FloatArray, m0: FloatArray, s0: FloatArray
) -> np.ndarray:  # pragma: no cover - compiled
    """Logit prior of every mixand row ``p`` (means (P, d), covs (P, d, d)) under its own
    context ``xs[p]``, written to m0 (P, F) and s0 (P, F, F); returns degenerate (P,).

    Row by row the compiled moments that :func:`~oacmab.update.solve_outcomes` uses
    (:func:`~oacmab.update.logit_moments_into`), so the logit priors are bit for bit the
    per-run ones (the equality tests of ``tests/test_lockstep.py`` hold it to that)."""
    n_rows = means.shape[0]
    degenerate = np.empty(n_rows, dtype=np.bool_)
    for row in range(n_rows):
        degenerate[row] = logit_moments_into(
            means[row : row + 1], covs[row : row + 1], xs[row], m0, s0, row
        )
    return degenerate


def _outcome_terms(
    means: FloatArray, covs: FloatArray, xs: FloatArray, n_mix: IntArray, n_labels: int
) -> tuple[FloatArray, FloatArray]:
    """:func:`~oacmab.update.solve_outcomes` for mixand rows already stacked.

    means (P, d), covs (P, d, d), xs (P, C): the mixands of A arms, arm by arm, ``n_mix`` (A,)
    mixands each. Returns log_c (P, F) and kl (P, F) in one kernel call, with the problem order
    and warm starts of :func:`~oacmab.update.solve_outcomes` (arm, outcome, mixand)."""
    n_prior = means.shape[0]
    m0 = np.empty((n_prior, n_labels))
    s0 = np.empty((n_prior, n_labels, n_labels))
    degenerate = _moments_rows(means, covs, xs, m0, s0)
    if np.all(n_mix == 1):
        prior_index = np.repeat(np.arange(n_prior), n_labels)
        labels = np.tile(np.arange(n_labels), n_prior)
        within = np.zeros(prior_index.shape[0], dtype=np.int64)
    else:
        first = np.repeat(np.cumsum(n_mix) - n_mix, n_mix * n_labels)
        within = np.concatenate([np.tile(np.arange(m), n_labels) for m in n_mix])
        labels = np.concatenate([np.repeat(np.arange(n_labels), m) for m in n_mix])
        prior_index = first + within
    sol = solve_logits(m0, s0, degenerate, prior_index, labels, want_cov=False, warm=within > 0)
    log_c = np.empty((n_prior, n_labels))
    kl = np.empty((n_prior, n_labels))
    log_c[prior_index, labels] = sol.log_evidence
    kl[prior_index, labels] = sol.kl
    return log_c, kl


def _efe_tail(
    log_w: FloatArray, log_c: FloatArray, kl: FloatArray, preference: FloatArray, renorm: bool
) -> FloatArray:
    """The arithmetic of :func:`~oacmab.policy.efe.efe_terms_laplace` after its solves (the
    same compiled ``efe_tail`` of :mod:`oacmab.policy.efe`): log_w (A, M), log_c and kl
    (A, M, F), padded mixands with log weight -inf. EFE (A,)."""
    risk, ambiguity, _ = efe_tail(log_w, log_c, kl, np.log(preference), bool(renorm))
    return np.asarray(risk + ambiguity)


# ---------------------------------------------------------------------------- lockstep
class _Lockstep:
    """One agent spec over R runs: beliefs, tallies and generators, advanced together."""

    def __init__(
        self,
        spec: AgentSpec,
        channel: ChannelSpec,
        worlds: list[_World],
        horizon: int,
        seeds: list[np.random.SeedSequence],
    ) -> None:
        self.spec, self.channel, self.worlds, self.horizon = spec, channel, worlds, horizon
        self.n_runs = n_runs = len(worlds)
        first = worlds[0].sites
        self.n_sites, self.n_labels = first.n_sites, first.n_labels
        self.agent0 = agent0 = spec.make_agent(
            first.contexts, first.n_labels, first.preferred_label, channel.fp_rate, first.psi,
            reporters=channel.reporters,
        )  # fmt: skip
        #: the channel's reporter names; the agents' declared reporters per run (learned ones
        #: change run by run), empty for an anonymous source
        self.names = [r.name for r in channel.reporters] or [""]
        self.declared = bool(agent0.reporters)
        self.reporters = [dict(agent0.reporters) for _ in range(len(worlds))]
        self.policy, self.fusion, self.reducer = agent0.policy, agent0.fusion, agent0.reducer
        self.preference = agent0.preference
        self.preferred = agent0.preferred_label
        self.forgetting, self.prior = agent0.forgetting, agent0.prior_settings
        self.contexts = np.stack([np.asarray(w.sites.contexts, dtype=np.float64) for w in worlds])
        # what is in force at every step (oacmab.sim.dynamics): the label distributions of
        # every run's epochs stacked, probs[at[r, t]] those of run r at step t; psi (R, T+1, K)
        # and the preferred label (T+1,), the same in every run (a function of the spec)
        epochs = [np.stack([e.label_probs for e in w.timeline.epochs]) for w in worlds]
        first_epoch = np.cumsum([0] + [e.shape[0] for e in epochs[:-1]])
        self.probs = np.concatenate(epochs)  # (sum of the runs' epoch counts, K, F)
        self.at = first_epoch[:, None] + np.stack([w.timeline.epoch for w in worlds])
        self.psi = np.stack([w.timeline.psi() for w in worlds])
        self.preferred_at = worlds[0].timeline.preferred
        for w in worlds:
            if not np.array_equal(w.timeline.preferred, self.preferred_at):
                raise ValueError("the runs of a batch must share their preference schedule")
        self.rngs = [np.random.default_rng(agent_seed(s, spec.name)) for s in seeds]
        shape = (n_runs, self.n_sites)
        self.counts, self.successes = np.zeros(shape), np.zeros(shape)
        self.label_counts = np.zeros((*shape, self.n_labels))
        self.label_trials = np.zeros((*shape, self.n_labels))
        self.fuses = not isinstance(self.fusion, NoFusion)
        fp = self.fusion.fp_rate if isinstance(self.fusion, PSDA) else 0.0
        prior = agent0.beliefs[0]
        #: single-Gaussian beliefs throughout: arrays; else one mixture per (run, site)
        self.gaussian = (
            prior.n_components == 1
            and channel.negative_prob == 0
            and (not isinstance(self.fusion, PSDA) or (fp in (0.0, 1.0) and not self.declared))
        )
        if self.gaussian:
            self.mu = np.broadcast_to(prior.means[0], (*shape, prior.dim)).copy()
            self.sig = np.broadcast_to(prior.covs[0], (*shape, prior.dim, prior.dim)).copy()
        else:
            self.mix = [list(agent0.beliefs) for _ in range(n_runs)]
        self.runs = np.arange(n_runs)

    # --------------------------------------------------------------------- decisions
    def _view(self, r: int, t: int) -> DecisionView:
        beliefs = tuple(self.mix[r]) if not self.gaussian else (None,) * self.n_sites
        return DecisionView(
            beliefs=beliefs,  # type: ignore[arg-type]  # count-based policies read only K
            contexts=self.contexts[r],
            preference=self.preference,
            preferred_label=self.preferred,
            counts=self.counts[r].copy(),
            successes=self.successes[r].copy(),
            t=t,
            true_psi=self.psi[r, t],
        )

    def _stacked(self) -> tuple[FloatArray, FloatArray, FloatArray, IntArray, FloatArray]:
        """Every (run, site) belief's mixands stacked: rows means (P, d), covs, contexts
        (P, C) and weights (P,); n_mix (R*K,) mixands per (run, site)."""
        beliefs = [b for run in self.mix for b in run]
        n_mix = np.array([b.n_components for b in beliefs], dtype=np.int64)
        means = np.concatenate([b.means for b in beliefs])
        covs = np.concatenate([b.covs for b in beliefs])
        weights = np.concatenate([b.weights for b in beliefs])
        xs = np.repeat(self.contexts.reshape(-1, self.contexts.shape[-1]), n_mix, axis=0)
        return means, covs, xs, n_mix, weights

    def _efe(self) -> FloatArray:
        """EFE of every (run, site), (R, K), from one kernel call."""
        policy = self.policy
        assert isinstance(policy, ActiveInference)
        n_runs, n_sites, n_labels = self.n_runs, self.n_sites, self.n_labels
        if self.gaussian:
            log_c, kl = _outcome_terms(
                self.mu.reshape(n_runs * n_sites, -1),
                self.sig.reshape(n_runs * n_sites, *self.sig.shape[-2:]),
                self.contexts.reshape(n_runs * n_sites, -1),
                np.ones(n_runs * n_sites, dtype=np.int64),
                n_labels,
            )
            log_w = np.zeros((n_runs * n_sites, 1))
            efe = _efe_tail(
                log_w, log_c[:, None, :], kl[:, None, :], self.preference, policy.renormalize
            )
            return efe.reshape(n_runs, n_sites)
        means, covs, xs, n_mix, weights = self._stacked()
        log_c, kl = _outcome_terms(means, covs, xs, n_mix, n_labels)
        with np.errstate(divide="ignore"):
            log_w = np.log(weights)
        # every (run, site) padded to the largest mixand count of all: efe_tail skips padded
        # mixands, so each site's EFE is bit for bit that of its run's own padding
        lw, lc, kk = pad_mixands(log_w, log_c, kl, n_mix)
        efe = _efe_tail(lw, lc, kk, self.preference, policy.renormalize)
        return efe.reshape(n_runs, n_sites)

    def _ts_psi(self) -> FloatArray:
        """Thompson sampling's draws of psi (R, K), as ``ThompsonSampling.sample_psi``."""
        n_runs, n_sites, n_labels = self.n_runs, self.n_sites, self.n_labels
        u = np.stack([rng.random(n_sites) for rng in self.rngs])
        eps = np.stack([rng.standard_normal((n_sites, n_labels)) for rng in self.rngs])
        del u  # with one mixand per site the mixand drawn is always 0 (cdf = [1])
        prior = logit_prior(
            self.mu.reshape(n_runs * n_sites, -1),
            self.sig.reshape(n_runs * n_sites, *self.sig.shape[-2:]),
            self.contexts.reshape(n_runs * n_sites, -1),
            n_labels,
        )
        s0 = np.where(prior.degenerate[:, None, None], np.eye(n_labels), prior.s0)
        chol = np.linalg.cholesky(s0)
        eps = eps.reshape(n_runs * n_sites, n_labels)
        z = prior.m0 + np.where(prior.degenerate[:, None], 0.0, np.einsum("kij,kj->ki", chol, eps))
        z = z - z.max(axis=1, keepdims=True)
        p = np.exp(z)
        psi = np.asarray(p[:, self.preferred] / p.sum(axis=1))
        return psi.reshape(n_runs, n_sites)

    def _argmax_random_tie(self, values: FloatArray) -> IntArray:
        """``argmax_random_tie(rng_r, values[r])`` for every run r."""
        best = np.argmax(values, axis=1)
        ties = np.flatnonzero((values == values.max(axis=1, keepdims=True)).sum(axis=1) > 1)
        for r in ties:
            cand = np.flatnonzero(values[r] == values[r].max())
            best[r] = int(self.rngs[r].choice(cand))
        return best

    def decide(self, t: int) -> IntArray:
        policy = self.policy
        if isinstance(policy, ActiveInference):
            efe = self._efe()
            if policy.selection == "argmin":
                return np.asarray(argmin_within_tolerance(efe))
            k = self.n_sites
            return np.array(
                [
                    int(rng.choice(k, p=softmax(-policy.gamma * efe[r])))
                    for r, rng in enumerate(self.rngs)
                ],
                dtype=np.int64,
            )
        if isinstance(policy, ThompsonSampling) and self.gaussian:
            return self._argmax_random_tie(self._ts_psi())
        return np.array(
            [policy.decide(rng, self._view(r, t)).site for r, rng in enumerate(self.rngs)],
            dtype=np.int64,
        )

    # ------------------------------------------------------------------------ updates
    def _gauss_update(self, runs: IntArray, sites: IntArray, labels: IntArray) -> None:
        """Laplace update of the single-Gaussian beliefs (runs[i], sites[i]) by labels[i]."""
        res = _checked_batch(
            self.mu[runs, sites], self.sig[runs, sites], self.contexts[runs, sites],
            labels, self.n_labels,
        )  # fmt: skip
        self.mu[runs, sites] = res.mean
        self.sig[runs, sites] = res.cov

    def _mix_solve(
        self,
        runs: IntArray,
        sites: IntArray,
        labels: IntArray,
        negative: np.ndarray | None = None,
    ) -> list[tuple[GaussianMixture, FloatArray, FloatArray, FloatArray]]:
        """Per item: the belief and its mixands' Laplace posteriors (means, covs, log C): by
        the label, or for a negative report by every other label (mixand-major, as
        ``oacmab.fusion.negative`` scatters them)."""
        mixes = [self.mix[r][k] for r, k in zip(runs, sites, strict=True)]
        n_labels = self.n_labels
        if negative is None:
            negative = np.zeros(len(mixes), dtype=bool)
        means, covs, rows_labels, n_rows = [], [], [], []
        for mix, label, neg in zip(mixes, labels, negative, strict=True):
            if neg:
                others = np.array([g for g in range(n_labels) if g != label], dtype=np.int64)
                means.append(np.repeat(np.asarray(mix.means), others.shape[0], axis=0))
                covs.append(np.repeat(np.asarray(mix.covs), others.shape[0], axis=0))
                rows_labels.append(np.tile(others, mix.n_components))
            else:
                means.append(mix.means)
                covs.append(mix.covs)
                rows_labels.append(np.full(mix.n_components, label, dtype=np.int64))
            n_rows.append(rows_labels[-1].shape[0])
        n_mix = np.array(n_rows, dtype=np.int64)
        res = _checked_batch(
            np.concatenate(means),
            np.concatenate(covs),
            np.repeat(self.contexts[runs, sites], n_mix, axis=0),
            np.concatenate(rows_labels),
            n_labels,
        )
        out = []
        start = 0
        for m, n in zip(mixes, n_mix, strict=True):
            sl = slice(start, start + n)
            out.append((m, res.mean[sl], res.cov[sl], res.log_evidence[sl]))
            start += n
        return out

    def _reduce(self, posts: list[GaussianMixture]) -> list[GaussianMixture]:
        """``reducer.reduce`` of every mixture; Runnalls' reductions of mixtures of one size
        are done together (:func:`oacmab.reduction.runnalls_reduce_batch`, one compiled call),
        the others one by one."""
        reducer = self.reducer
        out = list(posts)
        if type(reducer) is not Runnalls:
            return [reducer.reduce(p) for p in posts]
        limit = reducer.max_components
        sizes: dict[int, list[int]] = {}
        for i, post in enumerate(posts):
            pruned = post.prune()  # as greedy_reduce does before it reduces
            if post.n_components > limit and pruned.n_components > limit:
                sizes.setdefault(pruned.n_components, []).append(i)
                out[i] = pruned
            elif post.n_components > limit:
                out[i] = pruned
        for idx in sizes.values():
            reduced = runnalls_reduce_batch([out[i] for i in idx], limit)
            for i, mix in zip(idx, reduced, strict=True):
                out[i] = mix
        return out

    def observe(self, sites: IntArray, labels: IntArray) -> None:
        runs = self.runs
        if self.gaussian:
            self._gauss_update(runs, sites, labels)
        else:
            for r, k, (mix, means, covs, log_c) in zip(
                runs, sites, self._mix_solve(runs, sites, labels), strict=True
            ):
                with np.errstate(divide="ignore"):
                    log_w = np.log(mix.weights) + log_c
                log_lambda = float(logsumexp(log_w))
                weights = np.exp(log_w - log_lambda)
                post = GaussianMixture.unchecked(weights, means, covs).prune()
                self.mix[r][k] = self.reducer.reduce(post)
        self.counts[runs, sites] += 1.0
        self.successes[runs, sites] += (labels == self.preferred).astype(np.float64)
        self.label_counts[runs, sites, labels] += 1.0
        self.label_trials[runs, sites] += 1.0
        if self.forgetting.active:
            self.forget()

    def forget(self) -> None:
        """``Agent.observe``'s forgetting of every belief of every run, by the agent's own
        :meth:`~oacmab.agent.Forgetting.apply_arrays` on all the mixands at once."""
        forgetting, prior = self.forgetting, self.prior
        if self.gaussian:
            self.mu, self.sig = forgetting.apply_arrays(self.mu, self.sig, prior)
            return
        flat = [b for run in self.mix for b in run]
        means, covs = forgetting.apply_arrays(
            np.concatenate([b.means for b in flat]), np.concatenate([b.covs for b in flat]), prior
        )
        start = 0
        for r in range(self.n_runs):
            for k in range(self.n_sites):
                b = flat[r * self.n_sites + k]
                sl = slice(start, start + b.n_components)
                self.mix[r][k] = GaussianMixture.unchecked(b.weights, means[sl], covs[sl])
                start = sl.stop

    def set_preference(self, label: int) -> None:
        """``Agent.set_preference(label)`` in every run: the preference vector of ``label``
        (the agent's ``preference_settings.vector``) and the counts of the new label from the
        label tallies."""
        self.preferred = label
        self.preference = self.agent0.preference_settings.vector(self.n_labels, label)
        self.counts = self.label_trials[:, :, label].copy()
        self.successes = self.label_counts[:, :, label].copy()

    def fuse(
        self,
        runs: IntArray,
        sites: IntArray,
        labels: IntArray,
        who: IntArray,
        negative: np.ndarray,
    ) -> tuple[FloatArray, FloatArray]:
        """Fuse one report (site, label) of reporter ``who`` in each of ``runs`` (distinct), as
        ``Agent.report`` does run by run; returns gamma1 (NaN unless the rule is PSDA) and the
        FP the agent assumes for that reporter afterwards (NaN without declared reporters)."""
        fusion = self.fusion
        n = runs.shape[0]
        fp = fusion.fp_rate if isinstance(fusion, PSDA) else 0.0
        fps = np.full(n, fp)
        if self.declared:  # each report with its reporter's current FP (Agent._fusion_for)
            fps = np.array(
                [
                    self.reporters[r][self.names[w]].fp_rate_estimate()
                    for r, w in zip(runs, who, strict=True)
                ]
            )
        if self.gaussian:
            if isinstance(fusion, NaiveFusion) or fp == 0.0:
                self._gauss_update(runs, sites, labels)
                gamma1 = np.full(n, np.nan if isinstance(fusion, NaiveFusion) else 1.0)
            else:  # PSDA assuming FP = 1: gamma1 = 0, the belief is the prior
                gamma1 = np.zeros(n)
            weight = np.ones(n) if isinstance(fusion, NaiveFusion) else gamma1
        else:
            gamma1 = np.empty(n)
            posts: list[GaussianMixture] = []
            solved = self._mix_solve(runs, sites, labels, negative)
            for i, (mix, means, covs, log_c) in enumerate(solved):
                if negative[i]:
                    post, g1 = _negative_combine(
                        mix, means, covs, log_c, fps[i] if isinstance(fusion, PSDA) else None,
                        self.n_labels,
                    )  # fmt: skip
                elif isinstance(fusion, PSDA):
                    post, g1 = _psda_combine(mix, means, covs, log_c, fps[i], self.n_labels)
                else:
                    with np.errstate(divide="ignore"):
                        log_w = np.log(mix.weights) + log_c
                    log_lambda = float(logsumexp(log_w))
                    post = GaussianMixture.unchecked(
                        np.exp(log_w - log_lambda), means, covs
                    ).prune()
                    g1 = np.nan
                posts.append(post)
                gamma1[i] = g1
            for r, k, post in zip(runs, sites, self._reduce(posts), strict=True):
                self.mix[r][k] = post
            weight = np.ones(n) if isinstance(fusion, NaiveFusion) else gamma1
        # Agent.report's tallies; a negative report counts as a failure if it names f_p and
        # as a trial of the label it names only (adding 0.0 elsewhere changes no bit)
        preferred = (labels == self.preferred).astype(np.float64)
        pos = np.where(negative, 0.0, weight)
        self.counts[runs, sites] += np.where(negative, weight * preferred, weight)
        self.successes[runs, sites] += pos * preferred
        self.label_counts[runs, sites, labels] += pos
        self.label_trials[runs, sites] += pos[:, None]
        self.label_trials[runs, sites, labels] += np.where(negative, weight, 0.0)
        learned = np.full(n, np.nan)
        if self.declared:
            for i, (r, w) in enumerate(zip(runs, who, strict=True)):
                name = self.names[w]
                info = float(gamma1[i]) if isinstance(fusion, PSDA) else None
                self.reporters[r][name] = self.reporters[r][name].learn(info)
                learned[i] = self.reporters[r][name].fp_rate_estimate()
        return gamma1, learned

    # ---------------------------------------------------------------------------- run
    def run(self) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
        """All steps; per run the steps table and the report columns of this agent."""
        horizon, n_runs = self.horizon, self.n_runs
        channel, name = self.channel, self.spec.name
        arms = np.empty((n_runs, horizon), dtype=np.int64)
        labels = np.empty((n_runs, horizon), dtype=np.int64)
        seconds = np.empty(horizon)
        u_outcome = np.stack([w.u_outcome for w in self.worlds])  # (R, T+1)
        downlinks = self.worlds[0].downlinks
        runs = self.runs
        n_each = channel.reports_per_visit
        if self.fuses and downlinks:
            rep_label = np.stack([w.report_label for w in self.worlds])  # (R, T+1, K, R_v)
            rep_correct = np.stack([w.report_correct for w in self.worlds])
            rep_who = np.stack([w.report_who for w in self.worlds])
            rep_neg = np.stack([w.report_negative for w in self.worlds])
        # reports due at a step: (step_ref (n,), sites (R, n), labels (R, n), correct (R, n))
        pending: dict[int, tuple[Any, ...]] = {}
        fused: list[tuple[Any, ...]] = []
        for t in range(1, horizon + 1):
            if self.preferred_at[t] != self.preferred:
                self.set_preference(int(self.preferred_at[t]))
            tic = time.perf_counter()
            sites = self.decide(t)
            seconds[t - 1] = (time.perf_counter() - tic) / n_runs
            # draw_label of every run: inverse CDF of the site's label distribution
            cdf = np.cumsum(self.probs[self.at[:, t], sites], axis=1)
            lab = (cdf <= (u_outcome[:, t] * cdf[:, -1])[:, None]).sum(axis=1)
            lab = np.minimum(lab, self.n_labels - 1)
            self.observe(sites, lab)
            arms[:, t - 1], labels[:, t - 1] = sites, lab
            if not self.fuses:  # reports would be drawn and ignored: nothing to do
                continue
            arrive = t + channel.report_delay
            if t in downlinks and arrive <= horizon:  # make_reports' targets, in its order
                if channel.report_on == "visited":
                    steps = np.arange(t - channel.downlink_interval + 1, t + 1)
                    where = arms[:, steps - 1]
                else:
                    steps = np.full(self.n_sites, t)
                    where = np.broadcast_to(np.arange(self.n_sites), (n_runs, self.n_sites))
                steps = np.repeat(steps, n_each)
                where = np.repeat(where, n_each, axis=1)
                j = np.tile(np.arange(n_each), where.shape[1] // n_each)
                pick = (runs[:, None], steps[None, :], where, j[None, :])
                pending[arrive] = (
                    steps, where, rep_label[pick], rep_correct[pick], rep_who[pick],
                    rep_neg[pick],
                )  # fmt: skip
            due = pending.pop(t, None)
            if due is None:
                continue
            step_ref, where, rep_lab, correct, who, neg = due
            gamma1, learned = np.empty(where.shape), np.empty(where.shape)
            for i in range(where.shape[1]):  # one report of every run at a time, in order
                gamma1[:, i], learned[:, i] = self.fuse(
                    runs, where[:, i], rep_lab[:, i], who[:, i], neg[:, i]
                )
            fused.append((t, step_ref, where, rep_lab, correct, gamma1, who, learned, neg))
        frames, columns = [], []
        t_col = np.arange(1, horizon + 1, dtype=np.int64)
        for r, w in enumerate(self.worlds):
            timeline = w.timeline
            psi_t = timeline.psi()
            frames.append(
                {
                    "agent": np.full(horizon, name, dtype=object),
                    "t": t_col,
                    "arm": arms[r],
                    "label": labels[r],
                    "reward": (labels[r] == timeline.preferred[1:]).astype(np.int64),
                    "regret": np.cumsum(psi_t[1:].max(axis=1) - psi_t[t_col, arms[r]]),
                    "decision_seconds": seconds,
                }
            )
            n = sum(f[1].shape[0] for f in fused)
            columns.append(
                {
                    "agent": np.full(n, name, dtype=object),
                    "site": _cat([f[2][r] for f in fused]),
                    "step_ref": _cat([f[1] for f in fused]),
                    "step_arrive": _cat([np.full(f[1].shape[0], f[0]) for f in fused]),
                    "label": _cat([f[3][r] for f in fused]),
                    "correct": _cat([f[4][r] for f in fused], np.bool_),
                    "gamma1": _cat([f[5][r] for f in fused], np.float64),
                    "reporter": np.array(self.names, dtype=object)[_cat([f[6][r] for f in fused])],
                    "negative": _cat([f[8][r] for f in fused], np.bool_),
                    "learned_fp": _cat([f[7][r] for f in fused], np.float64),
                }
            )
        return frames, columns


def _cat(parts: list[np.ndarray], dtype: Any = np.int64) -> np.ndarray:
    return np.concatenate(parts).astype(dtype) if parts else np.empty(0, dtype=dtype)


def _psda_combine(
    mix: GaussianMixture,
    post_means: FloatArray,
    post_covs: FloatArray,
    log_c: FloatArray,
    fp: float,
    n_labels: int,
) -> tuple[GaussianMixture, float]:
    """PSDA's mixture and gamma1 from the mixands' Laplace posteriors (the formulas of
    :func:`oacmab.fusion.psda_posterior`)."""
    with np.errstate(divide="ignore"):
        log_w = np.log(mix.weights)
    log_wc = log_w + log_c
    log_lambda = float(logsumexp(log_wc))
    gamma = association_probabilities(log_lambda, fp, n_labels)
    w_post = np.exp(log_wc - log_lambda)
    weights = np.concatenate([gamma[0] * mix.weights, gamma[1] * w_post])
    weights = weights / weights.sum()
    means = np.concatenate([mix.means, post_means])
    covs = np.concatenate([mix.covs, post_covs])
    return GaussianMixture.unchecked(weights, means, covs).prune(), float(gamma[1])


def _negative_combine(
    mix: GaussianMixture,
    post_means: FloatArray,
    post_covs: FloatArray,
    log_c: FloatArray,
    fp: float | None,
    n_labels: int,
) -> tuple[GaussianMixture, float]:
    """The posterior of a negative report naming one label, from the scattered solves (every
    mixand by every other label, mixand-major): naive (``fp`` None; gamma1 NaN) or PSDA, by
    the formulas of :mod:`oacmab.fusion.negative` with one named label."""
    n_other = n_labels - 1
    with np.errstate(divide="ignore"):
        log_wc = np.repeat(np.log(mix.weights), n_other) + log_c
    log_lambda = float(logsumexp(log_wc))
    if fp is None:
        weights = np.exp(log_wc - log_lambda)
        return GaussianMixture.unchecked(weights, post_means, post_covs).prune(), float("nan")
    with np.errstate(divide="ignore"):
        log_g = np.array(
            [
                np.log(fp) - math.log(math.comb(n_labels, 1)),
                np.log1p(-fp) + log_lambda - math.log(math.comb(n_labels - 1, 1)),
            ]
        )
    log_evidence = float(logsumexp(log_g))
    gamma = np.exp(log_g - log_evidence)
    w_post = np.exp(log_wc - log_lambda)
    weights = np.concatenate([gamma[0] * mix.weights, gamma[1] * w_post])
    weights = weights / weights.sum()
    means = np.concatenate([mix.means, post_means])
    covs = np.concatenate([mix.covs, post_covs])
    return GaussianMixture.unchecked(weights, means, covs).prune(), float(gamma[1])
