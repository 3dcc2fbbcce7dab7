"""The steps of R agents as pure functions ``(model, state, ...) -> (state, info)``.

Each step is one computation over the batch: one Laplace solve (:func:`oacmab.fusion.
solve_checked`) for the mixands of every belief it updates (under hierarchical sharing a
second one for the shared beliefs), the fusion rule's weight
arithmetic (:meth:`oacmab.fusion.Fusion.combine`) over the beliefs of one size at once, the
reducer's :meth:`~oacmab.reduction.Reducer.reduce_many` for the beliefs above its cap, and the
policy's :meth:`~oacmab.policy.Policy.decide_batch`. Every belief gets the same bits whatever
else shares the batch (the compiled solves handle each problem alone, every reduction over
mixands runs on one belief's row of the per-belief length, the pads of a
:class:`~oacmab.mixture.MixtureBatch` carry weight 0), so R runs in one batch give what they
give one at a time. The steps donate their input state (:class:`~oacmab.batch.AgentState`).

* :func:`decide`: the policy's sites and scores;
* :func:`observe`: the robot's own readings (Bayes' rule, Laplace), then :func:`forget`;
* :func:`fuse`: external reports (positive or negative, each run any number, each with its
  reporter's assumed or learned FP), fused by the fusion rule;
* :func:`forget`, :func:`set_preference`.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._numeric import logsumexp
from .._validate import FloatArray, IntArray
from ..errors import ConvergenceError
from ..fusion import (
    Fusion,
    FusionInfo,
    NaiveFusion,
    ReportBatch,
    report_labels,
    scatter,
    solve_checked,
)
from ..mixture import GaussianMixture, MixtureBatch
from ..policy import report_evidence
from ..update.vbis import vbis_noise
from .state import AgentModel, AgentState, inflated

#: The rule of the robot's own readings: taken at face value.
_READING = NaiveFusion()

#: A report: a label (positive) or the labels a negative report names.
ReportLabel = int | tuple[int, ...]


@dataclass(frozen=True)
class Reports:
    """n reports, in the order they are fused (a run may have any number, or none).

    Attributes
    ----------
    runs, sites : int (n,)
    labels : n labels (positive reports) or tuples of the labels named (negative ones)
    negative : bool (n,)
    reporters : n names of declared reporters, or None (one anonymous source)
    contexts : (n, C) or None
        The context of each report's site at the step it refers to, when contexts change
        (``context_drift``); None: the sites' contexts now.
    """

    runs: IntArray
    sites: IntArray
    labels: Sequence[ReportLabel]
    negative: np.ndarray
    reporters: Sequence[str] | None = None
    contexts: FloatArray | None = None

    def __len__(self) -> int:
        return int(self.runs.shape[0])


@dataclass(frozen=True)
class Infos:
    """What n updates found, as arrays (item i as a :class:`~oacmab.fusion.FusionInfo`:
    ``infos[i]``).

    Attributes
    ----------
    log_evidence : (n,)
    gamma1 : (n,) or None
        PSDA's :math:`\\gamma_1`; None for the rules without association probabilities.
    weight : (n,)
        How much of an observation each report counted as.
    """

    log_evidence: FloatArray
    gamma1: FloatArray | None
    weight: FloatArray

    def __len__(self) -> int:
        return int(self.weight.shape[0])

    def __getitem__(self, i: int) -> FusionInfo:
        gamma1 = None if self.gamma1 is None else float(self.gamma1[i])
        return FusionInfo(float(self.log_evidence[i]), gamma1, float(self.weight[i]))

    def __iter__(self) -> Iterator[FusionInfo]:
        return (self[i] for i in range(len(self)))

    @classmethod
    def ignored(cls, n: int) -> Infos:
        """n reports a rule ignored (log evidence NaN, no gamma, weight 0)."""
        return cls(np.full(n, np.nan), None, np.zeros(n))


def decide(
    model: AgentModel, state: AgentState, rngs: Sequence[np.random.Generator]
) -> tuple[IntArray, FloatArray]:
    """The site each run visits next, (R,), and the policy's scores, (R, K)."""
    return model.policy.decide_batch(rngs, state.view(model.belief.shared))


def observe(
    model: AgentModel, state: AgentState, sites: IntArray, labels: IntArray
) -> tuple[AgentState, Infos]:
    """Every run's reading ``labels[r]`` of ``sites[r]`` fused by Bayes' rule (Laplace); the
    tallies count one observation; then :func:`forget`. Info: one per run."""
    runs = np.arange(len(state.n_steps))
    sites = np.asarray(sites, dtype=np.int64)
    labels = np.asarray(labels, dtype=np.int64)
    state, infos = _update(
        model,
        state,
        _READING,
        runs,
        sites,
        list(labels.tolist()),
        np.zeros(runs.shape[0], dtype=bool),
        None,
    )
    state.counts[runs, sites] += 1.0
    state.successes[runs, sites] += (labels == state.preferred_label).astype(np.float64)
    state.label_counts[runs, sites, labels] += 1.0
    state.label_trials[runs, sites] += 1.0
    evidence = np.zeros((runs.shape[0], model.n_labels))
    evidence[runs, labels] = 1.0
    log = state.log.append(runs, sites, state.n_steps + 1, evidence)
    state = state.replace(n_steps=state.n_steps + 1, log=log)
    return forget(model, state), infos


def fuse(model: AgentModel, state: AgentState, reports: Reports) -> tuple[AgentState, Infos]:
    """The reports fused by the model's fusion rule, in order (the reports of one run one
    after another); a declared reporter's report assumes that reporter's FP and updates its
    reliability from :math:`\\gamma_1`. Tallies as :meth:`oacmab.agent.Agent.report` states.
    Info: one per report."""
    n = len(reports)
    seen: dict[int, int] = {}
    rounds: list[list[int]] = []
    for i, r in enumerate(reports.runs.tolist()):  # round j: the j-th report of every run
        j = seen.get(r, 0)
        seen[r] = j + 1
        if j == len(rounds):
            rounds.append([])
        rounds[j].append(i)
    log_evidence, weight, gamma1 = np.empty(n), np.empty(n), np.empty(n)
    has_gamma = False
    for items in rounds:
        idx = np.array(items, dtype=np.int64)
        state, got = _fuse_round(model, state, reports, idx)
        log_evidence[idx], weight[idx] = got.log_evidence, got.weight
        if got.gamma1 is not None:
            gamma1[idx], has_gamma = got.gamma1, True
    return state, Infos(log_evidence, gamma1 if has_gamma else None, weight)


def _fuse_round(
    model: AgentModel, state: AgentState, reports: Reports, items: IntArray
) -> tuple[AgentState, Infos]:
    """Reports ``items`` (of distinct runs) fused together."""
    runs, sites = reports.runs[items], reports.sites[items]
    labels = [reports.labels[i] for i in items]
    negative = np.asarray(reports.negative, dtype=bool)[items]
    names = None if reports.reporters is None else [reports.reporters[i] for i in items]
    fp_rates = None
    if names is not None:
        fp_rates = np.array(
            [state.reporters[r][n].fp_rate_estimate() for r, n in zip(runs, names, strict=True)]
        )
    fusion = model.fusion
    contexts = None if reports.contexts is None else np.asarray(reports.contexts)[items]
    if fusion.fuses:
        state, infos = _update(
            model, state, fusion, runs, sites, labels, negative, fp_rates, contexts
        )
    else:
        infos = Infos.ignored(len(items))
    if names is not None:
        refit: list[tuple[int, str]] = []
        for q, (r, name) in enumerate(zip(runs.tolist(), names, strict=True)):
            rep = state.reporters[r][name].learn(infos[q].gamma1)
            if rep.refits and fusion.fuses and not negative[q]:
                ctx = state.contexts[r, sites[q]] if contexts is None else contexts[q]
                rep = rep.remember(int(sites[q]), int(labels[q]), ctx)
                refit.append((r, name))
            state.reporters[r][name] = rep
        if refit:
            _refit_reporters(model, state, refit)
    weight = infos.weight
    pos = ~negative
    if pos.any():
        r, k, w = runs[pos], sites[pos], weight[pos]
        f = np.array([labels[i] for i in np.flatnonzero(pos)], dtype=np.int64)
        state.counts[r, k] += w
        state.successes[r, k] += w * (f == state.preferred_label[r]).astype(np.float64)
        state.label_counts[r, k, f] += w
        state.label_trials[r, k] += w[:, None]
    for i in np.flatnonzero(negative):  # counts a failure if it names f_p, else only trials
        r, k, w = int(runs[i]), int(sites[i]), float(weight[i])
        named = np.unique(np.asarray(labels[i], dtype=np.int64))
        if state.preferred_label[r] in named:
            state.counts[r, k] += w
        state.label_trials[r, k, named] += w
    evidence = np.stack(
        [
            w * report_evidence(lab, neg, model.n_labels)
            for lab, neg, w in zip(labels, negative.tolist(), weight.tolist(), strict=True)
        ]
    )
    log = state.log.append(runs, sites, state.n_steps[runs], evidence)
    return state.replace(log=log), infos


def _refit_reporters(model: AgentModel, state: AgentState, which: list[tuple[int, str]]) -> None:
    """Refit the reporters ``which`` ((run, name) pairs; :class:`~oacmab.fusion.EMFP`) in
    place: the predictive :math:`\\log\\Lambda` of every distinct remembered (site, label,
    context) under the current belief of its site (the Laplace evidences of all their mixands,
    one solve), then EM over the reports, each distinct one counted as often as it came."""
    beliefs = state.beliefs
    runs, keys, counts, owner = [], [], [], []
    for j, (r, name) in enumerate(which):
        seen: dict[tuple[int, int, tuple[float, ...]], int] = {}
        for entry in state.reporters[r][name].reports:  # type: ignore[attr-defined]
            seen[entry] = seen.get(entry, 0) + 1
        for entry, count in seen.items():
            runs.append(r)
            keys.append(entry)
            counts.append(count)
            owner.append(j)
    at = (np.array(runs, dtype=np.int64), np.array([k[0] for k in keys], dtype=np.int64))
    m = int(beliefs.n_mix[at].max())
    n, d = len(runs), beliefs.dim
    res = solve_checked(
        beliefs.means[(*at, slice(None, m))].reshape(n * m, d),
        beliefs.covs[(*at, slice(None, m))].reshape(n * m, d, d),
        np.repeat(np.array([k[2] for k in keys], dtype=np.float64), m, axis=0),
        np.repeat(np.array([k[1] for k in keys], dtype=np.int64), m),
        model.n_labels,
    )
    with np.errstate(divide="ignore"):
        log_w = np.log(beliefs.weights[(*at, slice(None, m))])
    log_lambda = logsumexp(log_w + res.log_evidence.reshape(n, m), axis=1)
    own, weight = np.array(owner), np.array(counts, dtype=np.float64)
    for j, (r, name) in enumerate(which):
        rep = state.reporters[r][name]
        mine = own == j
        state.reporters[r][name] = rep.refit(  # type: ignore[attr-defined]
            log_lambda[mine], model.n_labels, weight[mine]
        )


def _update(
    model: AgentModel,
    state: AgentState,
    rule: Fusion,
    runs: IntArray,
    sites: IntArray,
    labels: Sequence[ReportLabel] | IntArray,
    negative: np.ndarray,
    fp_rates: FloatArray | None,
    contexts: FloatArray | None = None,
) -> tuple[AgentState, Infos]:
    """The beliefs ``(runs[i], sites[i])`` (distinct) after report i by ``rule`` (under
    ``contexts[i]`` (n, C) if given, else the site's context now), :func:`_updated`; under
    ``sharing = "shared"`` that belief in every site's slot of its run. Under ``sharing =
    "hierarchical"`` the runs' shared beliefs get the same update (each fused by the rule
    against itself), the sites become their own, and the runs' sites not yet observed are set
    to the new shared belief inflated (:func:`~oacmab.batch.state.inflated`; a site's belief
    before its first update is that inflated one). Info: the site beliefs'. Nothing is written
    unless every update passes."""
    ctx = state.contexts[runs, sites] if contexts is None else contexts
    args = (rule, runs, labels, negative, fp_rates, ctx)
    site_update, infos = _updated(model, state, state.beliefs, sites, *args)
    if model.belief.hierarchical:
        shared, own = state.hierarchy()
        shared_update, _ = _updated(model, state, shared, sites, *args, shared=True)
        beliefs = _write(state.beliefs, runs, sites, site_update)
        shared = _write(shared, runs, np.zeros_like(sites), shared_update)
        own[runs, sites] = True
        beliefs = inflated(shared, own, runs, model.belief, beliefs)
        return state.replace(beliefs=beliefs, shared=shared), infos
    beliefs = _write(state.beliefs, runs, sites, site_update)
    if model.belief.shared:  # the one belief over the shared Theta, in every site's slot
        beliefs.weights[runs] = beliefs.weights[runs, sites][:, None]
        beliefs.means[runs] = beliefs.means[runs, sites][:, None]
        beliefs.covs[runs] = beliefs.covs[runs, sites][:, None]
        beliefs.n_mix[runs] = beliefs.n_mix[runs, sites][:, None]
    return state.replace(beliefs=beliefs), infos


#: A checked update not yet written: groups of beliefs of one size (indices into the update's
#: items, weights, means, covs) and single mixtures (index, mixture).
_Pending = tuple[
    list[tuple[list[int], FloatArray, FloatArray, FloatArray]], list[tuple[int, GaussianMixture]]
]


def _updated(
    model: AgentModel,
    state: AgentState,
    beliefs: MixtureBatch,
    sites: IntArray,
    rule: Fusion,
    runs: IntArray,
    labels: Sequence[ReportLabel] | IntArray,
    negative: np.ndarray,
    fp_rates: FloatArray | None,
    ctx: FloatArray,
    shared: bool = False,
) -> tuple[_Pending, Infos]:
    """The beliefs ``beliefs[runs[i], sites[i]]`` (distinct; ``shared``: ``beliefs[runs[i],
    0]``, the runs' shared beliefs of hierarchical sharing, by a report of site ``sites[i]``)
    after report i by ``rule`` under context ``ctx[i]`` (n, C): one Laplace (or VB-IS) solve
    for all, the rule's arithmetic per group of beliefs of one mixand count and report kind,
    pruning, reduction, the usability check; returned to be written by :func:`_write`."""
    n_labels = model.n_labels
    slots = np.zeros_like(sites) if shared else sites  # the beliefs' site axis
    n_mix = beliefs.n_mix[runs, slots]
    groups: dict[tuple[int, int | None], list[int]] = {}
    if not negative.any() and np.all(n_mix == n_mix[0]):  # one group (e.g. every reading)
        groups[(int(n_mix[0]), None)] = list(range(len(runs)))
    else:
        named = [
            len((lab,) if isinstance(lab, int) else lab) if neg else None
            for lab, neg in zip(labels, negative.tolist(), strict=True)
        ]
        for i, key in enumerate(zip(n_mix.tolist(), named, strict=True)):
            groups.setdefault(key, []).append(i)
    # the Laplace problems of every group, solved in one call
    parts = []
    for (m, n_named), idx in groups.items():
        at = (runs[idx], slots[idx])
        if n_named is None:  # positive reports: each mixand by its label
            g_labels = np.asarray(labels, dtype=np.int64)[idx][:, None]
        else:
            g_labels = np.stack([report_labels(labels[i], True, n_labels) for i in idx])
        mu, sig = beliefs.means[(*at, slice(None, m))], beliefs.covs[(*at, slice(None, m))]
        rows = scatter(mu, sig, g_labels)
        xs = np.repeat(ctx[idx], m * g_labels.shape[1], axis=0)
        parts.append((idx, m, mu, sig, rows, xs))
    res = solve_checked(
        np.concatenate([p[4][0] for p in parts]),
        np.concatenate([p[4][1] for p in parts]),
        np.concatenate([p[5] for p in parts]),
        np.concatenate([p[4][2] for p in parts]),
        n_labels,
        noise=_vbis_noise(
            model, state, [(runs[p[0]], p[4][2].shape[0] // len(p[0])) for p in parts]
        ),
    )
    n = len(runs)
    log_evidence, weight, gamma1 = np.empty(n), np.empty(n), np.empty(n)
    has_gamma = False
    writes: list[tuple[list[int], FloatArray, FloatArray, FloatArray]] = []
    singles: list[tuple[int, GaussianMixture]] = []
    start = 0
    for (m, n_named), (idx, _, mu, sig, rows, _) in zip(groups, parts, strict=True):
        size = rows[2].shape[0]
        sl = slice(start, start + size)
        start += size
        g, d = len(idx), mu.shape[-1]
        fused = rule.combine(
            ReportBatch(
                weights=beliefs.weights[(runs[idx], slots[idx], slice(None, m))],
                means=mu,
                covs=sig,
                post_means=res.mean[sl].reshape(g, -1, d),
                post_covs=res.cov[sl].reshape(g, -1, d, d),
                log_c=res.log_evidence[sl].reshape(g, -1),
                fp_rates=None if fp_rates is None else fp_rates[idx],
                n_labels=n_labels,
                n_named=n_named,
            )
        )
        log_evidence[idx], weight[idx] = fused.log_evidence, fused.weight
        if fused.gamma is not None:
            gamma1[idx], has_gamma = fused.gamma[:, 1], True
        keep = fused.weights > 0
        cap = model.reducer.max_components
        if np.all(keep == keep[0]) and int(keep[0].sum()) <= max(cap, m):
            # every belief of the group keeps the same mixands and needs no reduction
            col = keep[0]
            writes.append((idx, fused.weights[:, col], fused.means[:, col], fused.covs[:, col]))
            continue
        for q, i in enumerate(idx):
            row = keep[q]
            singles.append(
                (
                    i,
                    GaussianMixture.unchecked(
                        fused.weights[q, row], fused.means[q, row], fused.covs[q, row]
                    ),
                )
            )
    if singles:
        singles = _reduced(model, singles)
    for idx, w, mu, sig in writes:
        _check_usable(w, mu, sig, runs[idx], sites[idx], len(state.n_steps), shared)
    for i, mix in singles:
        _check_usable(
            mix.weights[None],
            mix.means[None],
            mix.covs[None],
            runs[i : i + 1],
            sites[i : i + 1],
            len(state.n_steps),
            shared,
        )
    return (writes, singles), Infos(log_evidence, gamma1 if has_gamma else None, weight)


def _write(
    beliefs: MixtureBatch, runs: IntArray, sites: IntArray, update: _Pending
) -> MixtureBatch:
    """``update`` (of :func:`_updated`) written into ``beliefs`` at ``(runs, sites)``."""
    writes, singles = update
    for idx, w, mu, sig in writes:
        beliefs = beliefs.put((runs[idx], sites[idx]), w, mu, sig)
    if singles:
        which = np.array([i for i, _ in singles], dtype=np.int64)
        beliefs = beliefs.put_mixtures((runs[which], sites[which]), [m for _, m in singles])
    return beliefs


def _vbis_noise(
    model: AgentModel, state: AgentState, parts: list[tuple[IntArray, int]]
) -> FloatArray | None:
    """The standard normals of the VB-IS solves of ``parts`` (per group: the runs of its
    beliefs and the rows of each), each run's from its own generator (None under Laplace)."""
    if model.belief.update != "vbis":
        return None
    if state.update_rngs is None:
        raise ValueError("belief update 'vbis' needs each run's generator (update_rngs)")
    blocks = [
        vbis_noise(state.update_rngs[int(r)], rows, model.belief.vbis_samples, model.n_labels)
        for group_runs, rows in parts
        for r in group_runs.tolist()
    ]
    return np.concatenate(blocks)


def _reduced(
    model: AgentModel, items: list[tuple[int, GaussianMixture]]
) -> list[tuple[int, GaussianMixture]]:
    """The mixtures above the reducer's cap reduced (one ``reduce_many`` call; ``reduce`` for a
    single one); a reducer returns smaller mixtures as they are."""
    reducer = model.reducer
    big = [q for q, (_, mix) in enumerate(items) if mix.n_components > reducer.max_components]
    if not big:
        return items
    mixes = [items[q][1] for q in big]
    reduced = [reducer.reduce(mixes[0])] if len(mixes) == 1 else reducer.reduce_many(mixes)
    out = list(items)
    for q, mix in zip(big, reduced, strict=True):
        out[q] = (items[q][0], mix)
    return out


def _check_usable(
    weights: FloatArray,
    means: FloatArray,
    covs: FloatArray,
    runs: IntArray,
    sites: IntArray,
    n_runs: int,
    shared: bool = False,
) -> None:
    """Refuse beliefs that are not finite or not SPD: weights (g, m), means (g, m, d), covs
    (g, m, d, d) of the beliefs ``(runs[q], sites[q])`` (``shared``: of the shared beliefs by
    those sites' observations); the caller keeps the old ones."""

    def where(q: int) -> str:
        site = f"{'the shared belief by ' if shared else ''}site {int(sites[q])}"
        return site if n_runs == 1 else f"run {int(runs[q])}, {site}"

    finite = np.isfinite(weights).all(axis=1) & np.isfinite(means).all(axis=(1, 2))
    if not finite.all():
        q = int(np.argmin(finite))
        raise ConvergenceError(f"the update of {where(q)} gave a non-finite belief; refused")
    try:
        np.linalg.cholesky(covs)
    except np.linalg.LinAlgError:
        for q in range(covs.shape[0]):
            try:
                np.linalg.cholesky(covs[q])
            except np.linalg.LinAlgError:
                raise ConvergenceError(
                    f"the update of {where(q)} gave a covariance that is not positive "
                    "definite; refused (the belief is kept as it was)"
                ) from None


def forget(model: AgentModel, state: AgentState) -> AgentState:
    """One step of forgetting of every belief of every run toward the prior
    (:meth:`~oacmab.batch.Forgetting.apply_arrays` on all mixands at once; pads included,
    which stay copies of their belief's mixand 0); under hierarchical sharing of the shared
    beliefs too, and the sites not yet observed are then the forgotten shared belief inflated.
    The state itself when the rate is 0."""
    forgetting = model.forgetting
    if not forgetting.active:
        return state
    b = state.beliefs
    means, covs = forgetting.apply_arrays(b.means, b.covs, model.prior)
    beliefs = type(b)(b.weights, means, covs, b.n_mix)
    if not model.belief.hierarchical:
        return state.replace(beliefs=beliefs)
    shared, own = state.hierarchy()
    means, covs = forgetting.apply_arrays(shared.means, shared.covs, model.prior)
    shared = type(shared)(shared.weights, means, covs, shared.n_mix)
    runs = np.arange(len(state.n_steps))
    beliefs = inflated(shared, own, runs, model.belief, beliefs)
    return state.replace(beliefs=beliefs, shared=shared)


def set_preference(
    model: AgentModel, state: AgentState, runs: IntArray, preference: Sequence[Any]
) -> AgentState:
    """Runs ``runs`` (distinct) want something else: ``preference[i]`` a label :math:`f_p`
    (the vector ``model.preference.vector(F, f_p)``) or a whole checked :math:`p_{ev}(o)`
    (F numbers, one largest: that label becomes :math:`f_p`). Beliefs are unchanged; counts
    and successes become the label tallies of the new :math:`f_p`."""
    pref, preferred = state.preference.copy(), state.preferred_label.copy()
    counts, successes = state.counts.copy(), state.successes.copy()
    for r, value in zip(np.asarray(runs).tolist(), preference, strict=True):
        if np.ndim(value) == 0:
            label = int(value)
            vector = model.preference.vector(model.n_labels, label)
        else:
            vector = np.asarray(value, dtype=np.float64)
            label = int(np.argmax(vector))
        pref[r], preferred[r] = vector, label
        counts[r] = state.label_trials[r, :, label]
        successes[r] = state.label_counts[r, :, label]
    return state.replace(
        preference=pref, preferred_label=preferred, counts=counts, successes=successes
    )


__all__ = ["Infos", "Reports", "decide", "forget", "fuse", "observe", "set_preference"]
