r"""Scenarios where the model matters (issue 21): ``oacmab reproduce structure``.

The paper's scenario gives every site its own :math:`\Theta_k` and fixed contexts, so the
contextual model never generalises and reporter errors that are uniform over the labels keep
every site's ranking. Each *family* here changes one of those things, and its runs answer
whether the contextual model (a belief that uses the contexts, and one shared belief where the
sites share :math:`\Theta`) and PSDA then win, by how much, and where they do not:

========================  ====================================================================
family                    what changes (C = 3, F = 4, T = 100, reports at FP 0.3 unless said)
========================  ====================================================================
``shared``                one :math:`\Theta` for all K = 20 sites
``hierarchical``          :math:`\Theta_k = \Theta_0 + 0.25\,E_k` (K = 20); also the
                          hierarchical belief (``sharing = "hierarchical"``, spread 0.25)
``drift``                 independent sites (K = 10), x_c redrawn per element w.p. 0.2 a step
``K100``, ``K1000``       one shared :math:`\Theta`, K = 100 and 1,000 sites: more sites than
                          steps (K1000: mixtures capped at 3 mixands)
``confusion``             K = 5; one reporter, FP 0.4, whose wrong reports swap labels 0<->1,
                          2<->3 (a permutation: the preferred label's reports go to label 1)
``favourite``             K = 5; one reporter, FP 0.4, whose wrong reports all say label 0
                          (the preferred one)
``vbis``                  K = 5; Laplace against VB-IS (``belief.update``) updates
``reliability``           K = 5; three reporters of FP 0.1, 0.4, 0.8: the expected-count rule
                          (``learned``) against EM (``em``), and each reporter's true FP
========================  ====================================================================

A family is run as one sweep per *variant* (the agents' belief settings: ``per-site`` beliefs
with Laplace, the paper's; ``shared``; ``vbis``; the reporter models), all in one seed group,
so run r of every variant faces the same sites, outcomes and reports (common random numbers)
and comparisons are paired by run. An agent of variant v is named ``<policy>[v]/<fusion>``
(``aif[shared]/psda``); the per-site agents keep their plain names.

Every family runs every agent of the baselines issue (:data:`POLICIES`): the belief
policies in every variant, the
others (which read only the report-weighted counts) beside them, so that each family's row of
the guide names the best of all. Its
summary is its rows of ``guide.md`` (:data:`GUIDE_FAMILIES`): the
best agent of each family against the paper's (:func:`paper_agents`).

Every claim says "a's final regret is below b's", tested by a paired t test and a Wilcoxon
signed-rank test, two-sided, with Holm's correction within each claim group of a family; its
verdict (:func:`verdict`, from :meth:`oacmab.analysis.Comparison.verdict`) is *supported*
(significant in the claimed direction), *contradicted* (significant against it) or *not
detectable* (with the minimum detectable effect at the run count, :attr:`Comparison.mde`).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import pandas as pd

from ..analysis import (
    NOT_DETECTABLE,
    Comparison,
    final_regret,
    holm_family,
    paired_comparison,
    paired_runs,
)
from ..analysis.inference import POWER
from .decision import VERDICTS, Data, Row, decision_table
from .decision import Family as GuideFamily
from .experiments import SweepRunner
from .markdown import mean_ci, p_value

NAME = "structure"

#: The policies that decide from the beliefs, so that a shared or VB-IS belief changes them.
BELIEF_POLICIES = ("aif", "ts")
#: The count-based policies (they read only the report-weighted counts and ignore the
#: contexts).
COUNT_POLICIES = ("ucb", "egreedy", "softmax", "dts", "bucb", "klucb")
#: The baselines issue's other agents: information-directed sampling on the per-site Laplace
#: beliefs and MABWiser's LinUCB (an external library's learner over the sites' contexts).
#: The costliest at K = 1,000 (measured there on one core: IDS about 0.2 s a decision, its
#: pairs of sites growing as K^2; MABWiser about 0.5 s, a refit of 1,000 ridge regressions).
OTHER_POLICIES = ("ids", "mabwiser")
#: Every agent's policy, declared once (add further policies here and every family runs them).
POLICIES = BELIEF_POLICIES + COUNT_POLICIES + OTHER_POLICIES
#: The paper's agents (per-site beliefs, Laplace updates, PSDA), whose verdicts against each
#: family's best agent guide.md and structure.md report (:func:`paper_agents`).
PAPER_AGENTS = ("aif/psda", "ts/psda")

_SITES = {"n_context": 3, "n_labels": 4}
_FP = 0.3
#: The reporters of the reliability family: (name, true FP), equal shares.
RELIABILITY_REPORTERS = (("ana", 0.1), ("ben", 0.4), ("cleo", 0.8))
#: The confusion family's matrix: a wrong report swaps labels 0 <-> 1 and 2 <-> 3.
SWAP_CONFUSION = [
    [0.0, 1.0, 0.0, 0.0],
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
    [0.0, 0.0, 1.0, 0.0],
]


@dataclass(frozen=True)
class Variant:
    """One sweep of a family: its config overrides (``belief``, ``reducer``) and agents."""

    name: str
    agents: tuple[str, ...]
    belief: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Family:
    """A scenario family: its sites and channel, its variants and its claims.

    ``claims``: (group, a, b) triples, "a's final regret is below b's" (agent names as loaded,
    with the variant tag); Holm's correction runs within each group.
    """

    name: str
    description: str
    scenario: dict[str, Any]
    channel: dict[str, Any]
    variants: tuple[Variant, ...]
    claims: tuple[tuple[str, str, str], ...]
    reducer: dict[str, Any] = field(default_factory=dict)


def tagged(agent: str, variant: str) -> str:
    """``aif/psda`` of variant ``shared`` -> ``aif[shared]/psda``; per-site names unchanged."""
    if variant == "per-site":
        return agent
    policy, _, fusion = agent.partition("/")
    return f"{policy}[{variant}]/{fusion}"


def _agents(policies: tuple[str, ...], fusions: tuple[str, ...]) -> tuple[str, ...]:
    return tuple(f"{p}/{f}" for p in policies for f in fusions)


def _model_claims(fusion: str) -> tuple[tuple[str, str, str], ...]:
    """A shared belief beats per-site beliefs, the count-based policies, IDS and MABWiser."""
    out = [
        ("shared belief vs per-site", f"{p}[shared]/{fusion}", f"{p}/{fusion}")
        for p in BELIEF_POLICIES
    ]
    out += [
        ("shared belief vs count-based", f"{p}[shared]/{fusion}", f"{c}/{fusion}")
        for p in BELIEF_POLICIES
        for c in COUNT_POLICIES
    ]
    out += [
        ("shared belief vs IDS and MABWiser", f"{p}[shared]/{fusion}", f"{c}/{fusion}")
        for p in BELIEF_POLICIES
        for c in OTHER_POLICIES
    ]
    return tuple(out)


def _psda_claims() -> tuple[tuple[str, str, str], ...]:
    return tuple(
        ("PSDA vs naive and none", f"{p}/psda", f"{p}/{other}")
        for p in BELIEF_POLICIES
        for other in ("naive", "none")
    )


def _shared_family(name: str, description: str, scenario: dict[str, Any]) -> Family:
    return Family(
        name,
        description,
        {**_SITES, **scenario},
        {"fp_rate": _FP},
        (
            Variant(
                "per-site",
                _agents(BELIEF_POLICIES, ("psda", "none"))
                + _agents(COUNT_POLICIES + OTHER_POLICIES, ("psda",)),
            ),
            Variant("shared", _agents(BELIEF_POLICIES, ("psda",)), {"sharing": "shared"}),
        ),
        _model_claims("psda")
        + tuple(("PSDA vs none", f"{p}/psda", f"{p}/none") for p in BELIEF_POLICIES),
    )


def _hierarchical_family() -> Family:
    """The shared family's sweeps and claims on sites Theta_k = Theta_0 + 0.25 E_k, and the
    hierarchical belief that assumes that spread against the shared and per-site beliefs."""
    fam = _shared_family(
        "hierarchical",
        "Theta_k = Theta_0 + 0.25 E_k, K = 20",
        {"n_sites": 20, "theta_sharing": "hierarchical", "theta_spread": 0.25},
    )
    belief = {"sharing": "hierarchical", "theta_spread": 0.25}
    variant = Variant("hierarchical", _agents(BELIEF_POLICIES, ("psda",)), belief)
    claims = tuple(
        (f"hierarchical belief vs {other}", f"{p}[hierarchical]/psda", tagged(f"{p}/psda", other))
        for other in ("shared", "per-site")
        for p in BELIEF_POLICIES
    )
    return replace(fam, variants=(*fam.variants, variant), claims=fam.claims + claims)


def _reporter_family(name: str, description: str, reporter: dict[str, Any]) -> Family:
    return Family(
        name,
        description,
        {**_SITES, "n_sites": 5},
        {"reporters": [{"name": "r", "fp_rate": 0.4, **reporter}]},
        # PSDA assumes the reporter's true FP, and uniform errors (it is not told the structure)
        (
            Variant(
                "per-site",
                _agents(BELIEF_POLICIES, ("psda", "naive", "none"))
                + _agents(COUNT_POLICIES + OTHER_POLICIES, ("psda", "naive")),
                {"reporter_model": "true"},
            ),
        ),
        _psda_claims()
        + tuple(
            ("PSDA vs naive, other policies", f"{c}/psda", f"{c}/naive")
            for c in COUNT_POLICIES + OTHER_POLICIES
        ),
    )


FAMILIES: tuple[Family, ...] = (
    _shared_family(
        "shared", "one Theta for all K = 20 sites", {"n_sites": 20, "theta_sharing": "shared"}
    ),
    _hierarchical_family(),
    Family(
        "drift",
        "independent sites (K = 10), each element of x_c redrawn with probability 0.2 a step",
        {**_SITES, "n_sites": 10, "context_drift": 0.2},
        {"fp_rate": _FP},
        (Variant("per-site", _agents(POLICIES, ("psda",))),),
        tuple(
            ("contextual vs count-based", f"{p}/psda", f"{c}/psda")
            for p in BELIEF_POLICIES
            for c in COUNT_POLICIES
        )
        + tuple(
            ("contextual vs IDS and MABWiser", f"{p}/psda", f"{c}/psda")
            for p in BELIEF_POLICIES
            for c in OTHER_POLICIES
        ),
    ),
    _shared_family(
        "K100",
        "one shared Theta, K = 100 sites (T = 100)",
        {"n_sites": 100, "theta_sharing": "shared"},
    ),
    Family(
        "K1000",
        "one shared Theta, K = 1,000 sites (T = 100), mixtures capped at 3 mixands",
        {**_SITES, "n_sites": 1000, "theta_sharing": "shared"},
        {"fp_rate": _FP},
        (
            Variant(
                "per-site",
                _agents(POLICIES, ("psda",)),
            ),
            Variant("shared", _agents(BELIEF_POLICIES, ("psda",)), {"sharing": "shared"}),
        ),
        _model_claims("psda"),
        reducer={"runnalls": {"max_components": 3}},
    ),
    _reporter_family(
        "confusion",
        "K = 5; one reporter at FP 0.4 whose wrong reports swap labels 0<->1 and 2<->3",
        {"confusion": SWAP_CONFUSION},
    ),
    _reporter_family(
        "favourite",
        "K = 5; one reporter at FP 0.4 whose wrong reports all name label 0 (the preferred)",
        {"favourite": 0},
    ),
    Family(
        "vbis",
        "K = 5, reports at FP 0.3: Laplace against VB-IS updates (64 draws per stage)",
        {**_SITES, "n_sites": 5},
        {"fp_rate": _FP},
        (
            Variant("per-site", _agents(POLICIES, ("psda",))),
            Variant(
                "vbis", _agents(BELIEF_POLICIES, ("psda",)), {"update": "vbis", "vbis_samples": 64}
            ),
        ),
        tuple(("VB-IS vs Laplace", f"{p}[vbis]/psda", f"{p}/psda") for p in BELIEF_POLICIES),
    ),
    Family(
        "reliability",
        "K = 5; reporters of FP 0.1, 0.4, 0.8: expected-count rule against EM",
        {**_SITES, "n_sites": 5},
        {"reporters": [{"name": n, "fp_rate": fp} for n, fp in RELIABILITY_REPORTERS]},
        tuple(
            Variant(model, _agents(POLICIES, ("psda",)), {"reporter_model": model})
            for model in ("learned", "em", "true")
        ),
        tuple(
            ("EM vs expected-count rule", f"{p}[em]/psda", f"{p}[learned]/psda")
            for p in BELIEF_POLICIES
        ),
    ),
)
FAMILY_NAMES = tuple(f.name for f in FAMILIES)


def family(name: str) -> Family:
    return next(f for f in FAMILIES if f.name == name)


def paper_agents(fam: Family) -> tuple[str, ...]:
    """The paper's agents in ``fam``: :data:`PAPER_AGENTS`, in the reliability family those
    told each reporter's true FP (``[true]``: the paper's PSDA knows the FP)."""
    variant = "true" if fam.name == "reliability" else "per-site"
    return tuple(tagged(a, variant) for a in PAPER_AGENTS)


def _guide_rows(fam: Family) -> Callable[[Data], list[Row]]:
    """The row of structure family ``fam``: every agent of every variant (run r of each faces
    the same world), the paper's agents (:func:`paper_agents`)."""

    def rows(data: Data) -> list[Row]:
        finals = data[NAME]["finals"]
        if finals.empty:
            return []
        sel = finals[finals.family == fam.name]
        if sel.empty:
            return []
        label = f"K = {fam.scenario['n_sites']:,}"
        return [Row(label, sel[["agent", "run", "regret"]], paper_agents(fam))]

    return rows


#: The families as rows of guide.md (one each), whose table is also structure.md's summary.
GUIDE_FAMILIES: list[GuideFamily] = [
    GuideFamily(f.name, NAME, f.description, _guide_rows(f)) for f in FAMILIES
]


def sweep_config(
    fam: Family, variant: Variant, runs: int, horizon: int, root_seed: int
) -> dict[str, Any]:
    """The runner config of one variant of a family; every variant of a family has the
    family's seed group (its index), so run r faces the same world in each."""
    config: dict[str, Any] = {
        "root_seed": root_seed,
        "runs": runs,
        "horizon": horizon,
        "agents": list(variant.agents),
        "channel": fam.channel,
        "scenarios": [{"name": fam.name, **fam.scenario, "seed_group": FAMILIES.index(fam)}],
    }
    if variant.belief:
        config["belief"] = variant.belief
    if fam.reducer:
        config["reducer"] = fam.reducer
    return config


def _sub(fam: Family, variant: Variant) -> str:
    return f"{fam.name}-{variant.name}"


# ---- running ---------------------------------------------------------------------------------


class _Entered:
    """An executor already entered, handed to every sweep of the experiment: each
    ``run_sweep``'s own ``with`` re-enters it as a no-op, so the workers start (and import and
    compile) once for all the sweeps, not once per sweep."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.name = getattr(inner, "name", "")

    def __enter__(self) -> _Entered:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def imap_unordered(self, fn: Callable[[Any], Any], items: Any) -> Any:
        return self.inner.imap_unordered(fn, items)


def run(
    directory: Path, runs: int, horizon: int, root_seed: int, runner: SweepRunner
) -> tuple[int, int]:
    """Run every family and variant into ``directory`` (one resumable sweep each, through
    ``runner``); returns (runs computed, runs kept). ``meta.json`` records the settings and
    each sweep's wall time."""
    meta_path = directory / "meta.json"
    old = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    seconds: dict[str, float] = dict(old.get("seconds", {}))
    computed = kept = 0
    with runner.make_executor() as executor:
        for fam in FAMILIES:
            for variant in fam.variants:
                sub = _sub(fam, variant)
                tic = time.perf_counter()
                report = runner.sweep(
                    sweep_config(fam, variant, runs, horizon, root_seed),
                    directory / sub,
                    f"{NAME}/{sub}",
                    _Entered(executor),
                )
                computed, kept = computed + report.completed, kept + report.skipped
                if report.completed:
                    seconds[sub] = round(time.perf_counter() - tic, 2)
    meta = {
        "experiment": NAME,
        "root_seed": root_seed,
        "runs": runs,
        "horizon": horizon,
        "seconds": seconds,
    }
    directory.mkdir(parents=True, exist_ok=True)
    tmp = directory / "meta.json.tmp"
    tmp.write_text(json.dumps(meta, indent=2))
    tmp.replace(meta_path)
    return computed, kept


def _present(directory: Path) -> list[tuple[Family, Variant]]:
    return [
        (fam, v)
        for fam in FAMILIES
        for v in fam.variants
        if (directory / _sub(fam, v) / "manifest.json").exists()
    ]


def load(directory: Path) -> dict[str, Any]:
    """meta, and the final regrets (one row per family, agent, run) and the reliability
    family's last learned FP per (agent, run, reporter) of every stored sweep."""
    from ..storage import load_reports, load_results

    meta = json.loads((directory / "meta.json").read_text())
    finals, fps = [], []
    for fam, v in _present(directory):
        d = directory / _sub(fam, v)
        steps = load_results(d, columns=["scenario", "agent", "run", "t", "regret"])
        fin = final_regret(steps)
        fin["agent"] = [tagged(a, v.name) for a in fin.agent]
        finals.append(fin.assign(family=fam.name, variant=v.name))
        if fam.name == "reliability" and v.name != "true":
            rep = load_reports(d)
            last = (
                rep.sort_values(["run", "agent", "step_arrive"])
                .groupby(["agent", "run", "reporter"])
                .tail(1)
            )
            fps.append(
                last[["agent", "run", "reporter", "learned_fp"]].assign(
                    agent=[tagged(a, v.name) for a in last.agent], variant=v.name
                )
            )
    return {
        "meta": meta,
        "finals": pd.concat(finals, ignore_index=True) if finals else pd.DataFrame(),
        "learned_fp": pd.concat(fps, ignore_index=True) if fps else pd.DataFrame(),
    }


def final_regrets(directory: Path) -> pd.DataFrame:
    """Rows of ``final_regrets.parquet`` for this experiment (agents with their variant tag)."""
    from .finals import sweep_final_regrets

    frames = []
    for fam, v in _present(directory):
        fin = sweep_final_regrets(directory / _sub(fam, v), NAME)
        frames.append(fin.assign(agent=[tagged(a, v.name) for a in fin.agent]))
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


# ---- analysis --------------------------------------------------------------------------------


def verdict(claimed: Comparison) -> str:
    """The one place a claim's verdict is worded: :meth:`Comparison.verdict` (Holm-adjusted),
    with the minimum detectable effect where it is *not detectable*."""
    v = claimed.verdict()
    return f"{v} (MDE {claimed.mde:.2f})" if v == NOT_DETECTABLE else v


def claim_tests(finals: pd.DataFrame, fam: Family) -> list[tuple[str, Comparison]]:
    """(group, comparison) of every claim of ``fam`` whose agents are stored, Holm-adjusted
    within each group."""
    rows = finals[finals.family == fam.name]
    agents = set(rows.agent)
    out: list[tuple[str, Comparison]] = []
    for group in dict.fromkeys(g for g, _, _ in fam.claims):
        pairs = [(a, b) for g, a, b in fam.claims if g == group and a in agents and b in agents]
        if not pairs:
            continue
        claimed = []
        for a, b in pairs:
            xa, xb = paired_runs(rows, a, b, value="regret")
            claimed.append(paired_comparison(xa, xb, "less", label=f"{a} < {b}", names=(a, b)))
        out += [(group, c) for c in holm_family(claimed)]
    return out


def _regret_table(rows: pd.DataFrame) -> list[str]:
    lines = ["| agent | final regret, mean [95% CI] | n |", "| --- | ---: | ---: |"]
    order = rows.groupby("agent").regret.mean().sort_values().index
    for agent in order:
        x = rows[rows.agent == agent].regret.to_numpy()
        lines.append(f"| {agent} | {mean_ci(x)} | {x.size} |")
    return lines


def _claim_table(tests: list[tuple[str, Comparison]]) -> list[str]:
    lines = [
        "| claim (a < b) | group | mean a - b [95% CI] | p (t, Holm) | p (Wilcoxon, Holm) "
        "| verdict |",
        "| --- | --- | ---: | ---: | ---: | --- |",
    ]
    for group, c in tests:
        lines.append(
            f"| {c.a} < {c.b} | {group} | {c.diff_mean:.2f} [{c.ci_low:.2f}, {c.ci_high:.2f}] | "
            f"{p_value(c.p_t_holm, floor=True)} | {p_value(c.p_rank_holm, floor=True)} | "
            f"{verdict(c)} |"
        )
    return lines


def _reliability_section(data: dict[str, Any]) -> list[str]:
    fps = data["learned_fp"]
    if fps.empty:
        return []
    truth = dict(RELIABILITY_REPORTERS)
    lines = [
        "",
        "Each reporter's FP estimate after its last report of a run (mean [95% CI] over runs), "
        "and the EM rule's absolute error against the expected-count rule's (paired by run, "
        "Holm within the three reporters of each policy):",
        "",
        "| policy | reporter | true FP | expected-count rule | EM | EM's error < the rule's |",
        "| --- | --- | ---: | ---: | ---: | --- |",
    ]
    for p in BELIEF_POLICIES:
        tests = []
        cells = []
        for name, fp in RELIABILITY_REPORTERS:
            sel = fps[fps.reporter == name]
            old = sel[sel.agent == f"{p}[learned]/psda"].set_index("run").learned_fp
            new = sel[sel.agent == f"{p}[em]/psda"].set_index("run").learned_fp
            common = old.index.intersection(new.index)
            if common.empty:
                continue
            err_new = (new[common] - truth[name]).abs().to_numpy()
            err_old = (old[common] - truth[name]).abs().to_numpy()
            tests.append(paired_comparison(err_new, err_old, "less", names=("em", "learned")))
            cells.append(
                (name, fp, mean_ci(old[common].to_numpy()), mean_ci(new[common].to_numpy()))
            )
        if not tests:
            continue
        for (name, fp, old_s, new_s), c in zip(cells, holm_family(tests), strict=True):
            lines.append(
                f"| {p} | {name} | {fp:g} | {old_s} | {new_s} | {verdict(c)} "
                f"(mean {c.diff_mean:+.3f}) |"
            )
    return lines


def _cost_section(meta: dict[str, Any]) -> list[str]:
    seconds = meta.get("seconds", {})
    lines = [
        "",
        "Wall time of each sweep (the call that computed it). A sweep's time covers all its "
        "agents: the vbis family's per-site sweep runs every policy, its vbis sweep AIF and TS "
        "only, so the two are not a cost ratio of VB-IS to Laplace (that is measured per update "
        "in docs/explanation/structure.md).",
        "",
        "| sweep | seconds |",
        "| --- | ---: |",
    ]
    lines += [f"| {k} | {v:.1f} |" for k, v in seconds.items()]
    return lines


def write(out: Path, data: dict[str, Any]) -> Path:
    """Write ``out/structure.md`` from :func:`load`'s data."""
    meta, finals = data["meta"], data["finals"]
    summary, n_summary = decision_table(GUIDE_FAMILIES, {NAME: data})
    lines = [
        "# Scenarios where the model matters (issue 21)",
        "",
        f"Generated by `oacmab reproduce structure` from the runs stored under `{NAME}/` "
        f"({meta['runs']} runs per family, T = {meta['horizon']}, root seed {meta['root_seed']}). "
        "Final regret is the cumulative pseudo-regret at T. Every claim says agent a's final "
        "regret is below agent b's; it is tested one-sided, paired over the same runs (common "
        "random numbers: every variant of a family faces the same sites, outcomes and reports), "
        "by a t test and a Wilcoxon signed-rank test, Holm-corrected within its group. Verdicts: "
        "*supported* (both Holm-adjusted p < 0.05 in the claimed direction), *contradicted* "
        "(both < 0.05 in the other), *not detectable* (neither; MDE = the mean difference a "
        f"two-sided paired t test at 0.05 would detect with power {POWER:g} at this run count "
        "and the observed spread of the differences). Agents: `<policy>[variant]/<fusion>`; "
        "plain names are per-site beliefs with Laplace updates (the paper's).",
        "",
        "## Summary: which method to fly",
        "",
        "These are the structure study's rows of guide.md (the same code, "
        "`oacmab.reproduce.decision.decision_table`), with Holm's correction over the "
        f"{n_summary} comparisons of this table. {VERDICTS}",
        "",
        *summary,
    ]
    wins: list[str] = []
    losses: list[str] = []
    unknown: list[str] = []
    for fam in FAMILIES:
        for _, c in claim_tests(finals, fam):
            v = c.verdict()
            item = (
                f"{fam.name}: {c.a} < {c.b} ({c.diff_mean:+.2f} [{c.ci_low:.2f}, {c.ci_high:.2f}])"
            )
            (wins if v == "supported" else losses if v == "contradicted" else unknown).append(item)
    lines += ["", "## Where the model and PSDA win, and where they do not", ""]
    lines += [f"**Supported** ({len(wins)}):", "", *[f"- {w}" for w in wins], ""]
    lines += [f"**Contradicted** ({len(losses)}):", "", *[f"- {w}" for w in losses], ""]
    lines += [f"**Not detectable** ({len(unknown)}):", "", *[f"- {w}" for w in unknown], ""]
    for fam in FAMILIES:
        rows_f = finals[finals.family == fam.name]
        if rows_f.empty:
            continue
        lines += ["", f"## {fam.name}: {fam.description}", "", *_regret_table(rows_f), ""]
        tests = claim_tests(finals, fam)
        if tests:
            lines += _claim_table(tests)
        if fam.name == "reliability":
            lines += _reliability_section(data)
    lines += _cost_section(meta)
    path = out / "structure.md"
    path.write_text("\n".join(lines) + "\n")
    return path


__all__ = [
    "BELIEF_POLICIES",
    "COUNT_POLICIES",
    "FAMILIES",
    "FAMILY_NAMES",
    "GUIDE_FAMILIES",
    "NAME",
    "POLICIES",
    "Family",
    "Variant",
    "claim_tests",
    "final_regrets",
    "load",
    "paper_agents",
    "run",
    "sweep_config",
    "tagged",
    "verdict",
    "write",
]
