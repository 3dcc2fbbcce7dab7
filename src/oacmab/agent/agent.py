"""An online OA-CMAB agent: beliefs per site, a policy, a fusion rule and a reducer.

The agent is the one mutable object of the library, a thin shell for a mission loop::

    agent = Agent(contexts, n_labels=4, preferred_label=0, policy=ActiveInference(),
                  fusion=PSDA(fp_rate=0.2), reducer=Runnalls(max_components=10))
    decision = agent.decide(rng)        # the site to visit, and the policy's scores
    agent.observe(decision.site, label) # the robot's own reading (Bayes' rule, Laplace)
    info = agent.report(site, label)    # a scientist's report, fused by the fusion rule
    agent.save("beliefs.npz"); agent = Agent.load("beliefs.npz")

Every belief update is done by the pure functions of the core, which return new immutable
mixtures; the agent only swaps its references.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Generic, TypeVar

import numpy as np

from .._validate import as_float_array, check_int, check_labels
from ..atomic import atomic_write
from ..batch import (
    AgentModel,
    AgentState,
    BeliefModel,
    Forgetting,
    IsotropicPrior,
    Preference,
    steps,
)
from ..fusion import (
    FUSIONS,
    PSDA,
    REPORTERS,
    Fusion,
    FusionInfo,
    GivenFP,
    Reporter,
    check_negative_labels,
)
from ..mixture import GaussianMixture, MixtureBatch
from ..policy import (
    POLICIES,
    ActiveInference,
    Decision,
    DecisionView,
    EvidenceLog,
    Oracle,
    Policy,
)
from ..reduction import REDUCERS, Reducer, Runnalls
from ..update.domain import check_domain

#: The current agent file format; files of format 1 load too.
FORMAT = "oacmab-agent/2"
_FORMAT_1 = "oacmab-agent/1"
#: The entries of a saved agent (and a mission snapshot) that hold its evidence log.
LOG_ENTRIES = ("log_steps", "log_sites", "log_evidence")


T = TypeVar("T")


class _ModelField(Generic[T]):
    """An attribute of the agent that is a field of its :class:`~oacmab.batch.AgentModel`
    (setting it replaces the model)."""

    def __init__(self, field: str) -> None:
        self.field = field

    def __get__(self, agent: Agent, owner: type) -> T:
        value: T = getattr(agent.model, self.field)
        return value

    def __set__(self, agent: Agent, value: T) -> None:
        changes: dict[str, Any] = {self.field: value}
        agent.model = dataclasses.replace(agent.model, **changes)


class Agent:
    """An OA-CMAB agent over K sites with contexts ``(K, C)`` and F labels.

    Parameters
    ----------
    contexts : array (K, C)
        :math:`x = x_c + x_k` for every site.
    n_labels : int
        F, the number of labels (science categories).
    preferred_label : int
        :math:`f_p` in ``0..F-1``: the label that yields a reward.
    policy : Policy, default ActiveInference()
        Option-selection rule (:mod:`oacmab.policy`).
    fusion : Fusion, default PSDA(fp_rate=0.0)
        How external reports are fused (:mod:`oacmab.fusion`: ``NoFusion``, ``NaiveFusion``,
        ``PSDA(fp_rate)`` with the assumed :math:`FP = p(\\zeta = 0)`).
    reducer : Reducer, default Runnalls(max_components=10)
        Mixture reduction applied when a belief exceeds ``reducer.max_components`` mixands.
    prior : IsotropicPrior, GaussianMixture, sequence of K GaussianMixture, or None
        Prior belief of every site (one for all, or one each); default
        ``IsotropicPrior()``, :math:`\\mathcal{N}(0.5\\,\\mathbf{1}, 5I)`.
    preference : Preference, default Preference()
        :math:`p_{ev}(o)` (``epsilon`` = 0.01 on every :math:`o \\ne f_p`).
    true_psi : array (K,) or None
        The true :math:`\\psi_k` (simulations only; required by the oracle policy).
    reporters : mapping of str to Reporter, or None
        The declared reporters by name (:mod:`oacmab.fusion.reporters`: ``GivenFP(fp_rate)``
        or ``LearnedFP(a, b, quantile)``); every report then names its reporter and PSDA
        assumes that reporter's FP. None: one anonymous source with the fusion rule's FP.
    forgetting : Forgetting, default Forgetting() (none)
        Exponential forgetting of every site's belief toward the prior after each step
        (:mod:`oacmab.batch.forgetting`; for sites that may change). With an explicit mixture
        prior it forgets toward ``IsotropicPrior()``.
    belief : BeliefModel, default BeliefModel() (Laplace, a belief per site)
        The update (``"laplace"`` or ``"vbis"``) and what a belief is over (``"per-site"``,
        one ``"shared"`` Theta for every site, or ``"hierarchical"``: a shared belief over
        Theta_0 beside each site's own; both need the same prior for every site, which under
        ``"hierarchical"`` is Theta_0's, and :attr:`beliefs` are then the sites' beliefs the
        policy decides from: their own once observed, else the shared one inflated).
    update_rng : numpy.random.Generator or None
        The generator of the VB-IS draws (required with ``belief.update = "vbis"``).

    Notes
    -----
    The preferred label may change during a mission (:meth:`set_preference`). The agent keeps
    per site and label the weight of what it has seen (own readings and fused reports with
    their weights): ``label_counts[k, f]``, observations showing f, and ``label_trials[k, f]``,
    observations telling whether the site shows f; ``counts`` and ``successes`` are the
    columns of the preferred label in force.
    """

    def __init__(
        self,
        contexts: Any,
        n_labels: int,
        preferred_label: int,
        policy: Policy | None = None,
        fusion: Fusion | None = None,
        reducer: Reducer | None = None,
        prior: IsotropicPrior | GaussianMixture | Sequence[GaussianMixture] | None = None,
        preference: Preference | None = None,
        true_psi: Any = None,
        reporters: Mapping[str, Reporter] | None = None,
        forgetting: Forgetting | None = None,
        belief: BeliefModel | None = None,
        update_rng: np.random.Generator | None = None,
    ) -> None:
        ctx = as_float_array(contexts, "contexts", ndim=2)
        n_sites, n_ctx = ctx.shape
        if n_sites < 1 or n_ctx < 1:
            raise ValueError(f"contexts must have shape (K, C) with K, C >= 1, got {ctx.shape}")
        n_labels = check_int(n_labels, "n_labels", minimum=2)
        label = int(check_labels(preferred_label, n_labels, "preferred_label"))
        settings = _component(preference, Preference(), Preference, "preference", None)
        settings.vector(n_labels, label)  # a ValueError if epsilon >= 1/F
        #: What this agent's steps run with (:class:`~oacmab.batch.AgentModel`).
        self.model = AgentModel(
            n_labels=n_labels,
            policy=_component(policy, ActiveInference(), Policy, "policy", POLICIES),
            fusion=_component(fusion, PSDA(), Fusion, "fusion", FUSIONS),
            reducer=_component(reducer, Runnalls(), Reducer, "reducer", REDUCERS),
            prior=prior if isinstance(prior, IsotropicPrior) else IsotropicPrior(),
            preference=settings,
            forgetting=_component(forgetting, Forgetting(), Forgetting, "forgetting", None),
            belief=_component(belief, BeliefModel(), BeliefModel, "belief", None),
        )
        dim = n_ctx * n_labels
        beliefs = _check_prior(prior, n_sites, dim)
        if self.model.belief.shared and any(b != beliefs[0] for b in beliefs[1:]):
            raise ValueError("belief sharing 'shared' needs the same prior for every site")
        if self.model.belief.update == "vbis" and not isinstance(update_rng, np.random.Generator):
            raise ValueError("belief update 'vbis' needs update_rng, a numpy.random.Generator")
        distinct = {id(b): b for b in beliefs}.values()  # one prior is often shared by all
        check_domain(np.concatenate([b.covs for b in distinct]), ctx, "prior")
        psi = None if true_psi is None else as_float_array(true_psi, "true_psi", 1)
        if psi is not None and psi.shape != (n_sites,):
            raise ValueError(f"true_psi must have shape (K,) = ({n_sites},), got {psi.shape}")
        if isinstance(self.model.policy, Oracle) and psi is None:
            raise ValueError("the oracle policy needs true_psi (simulations only)")
        #: The one-run :class:`~oacmab.batch.AgentState` the steps advance.
        self.state = AgentState.initial(
            self.model,
            ctx[None],
            [beliefs],
            [label],
            [_check_reporters(reporters)],
            None if psi is None else psi[None],
            None if update_rng is None else [update_rng],
        )
        # the priors are the sites' beliefs, but under hierarchical sharing Theta_0's prior
        self._beliefs: tuple[GaussianMixture, ...] | None = (
            None if self.model.belief.hierarchical else beliefs
        )

    # ------------------------------------------------------------------------ the state
    def __copy__(self) -> Agent:
        """An independent copy: the state's arrays are copied (the steps update them in
        place); the components and the handed-out beliefs (immutable) are shared."""
        new = object.__new__(Agent)
        new.model, new.state, new._beliefs = self.model, self.state.copy(), self._beliefs
        return new

    @property
    def update_rng(self) -> np.random.Generator | None:
        """The generator of the VB-IS draws (None unless given)."""
        rngs = self.state.update_rngs
        return None if rngs is None else rngs[0]

    def _set_state(self, state: AgentState, beliefs_changed: bool = True) -> None:
        self.state = state
        if beliefs_changed:
            self._beliefs = None

    @property
    def n_sites(self) -> int:
        return int(self.state.counts.shape[1])

    @property
    def n_labels(self) -> int:
        return self.model.n_labels

    @property
    def contexts(self) -> np.ndarray:
        """(K, C), read-only."""
        ctx: np.ndarray = self.state.contexts[0]
        ctx.setflags(write=False)
        return ctx

    @property
    def beliefs(self) -> tuple[GaussianMixture, ...]:
        """The K site beliefs (new immutable mixtures after every update)."""
        if self._beliefs is None:
            self._beliefs = self.state.beliefs.row(0)
        return self._beliefs

    @beliefs.setter
    def beliefs(self, value: Sequence[GaussianMixture]) -> None:
        mixtures = list(value)
        if len(mixtures) != self.n_sites:
            raise ValueError(f"beliefs must be K = {self.n_sites} mixtures")
        batch = MixtureBatch.of([mixtures])
        self._set_state(self.state.replace(beliefs=batch))
        self._beliefs = tuple(mixtures)

    def _tally(name: str, doc: str) -> Any:  # type: ignore[misc]  # a property factory
        def get(self: Agent) -> np.ndarray:
            return np.asarray(getattr(self.state, name)[0])

        def put(self: Agent, value: Any) -> None:
            arr = np.array(value, dtype=np.float64)[None]
            self._set_state(self.state.replace(**{name: arr}), beliefs_changed=False)

        return property(get, put, doc=doc)

    counts = _tally("counts", "(K,) observations of each site (readings and fused reports).")
    successes = _tally("successes", "(K,) how many of those showed the preferred label.")
    label_counts = _tally("label_counts", "(K, F) weight of the observations showing f.")
    label_trials = _tally("label_trials", "(K, F) weight of those telling whether f shows.")
    preference = _tally("preference", "(F,) p_ev(o) in force.")
    del _tally

    @property
    def evidence_log(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every observation so far as (steps (H,), sites (H,), label evidence (H, F)), in
        arrival order (:mod:`oacmab.policy.evidence`)."""
        log = self.state.log.run(0)
        return log.steps[0], log.sites[0], log.evidence[0]

    @evidence_log.setter
    def evidence_log(self, value: tuple[Any, Any, Any]) -> None:
        steps_, sites, evidence = (np.asarray(v) for v in value)
        n = steps_.shape[0] if steps_.ndim == 1 else -1
        if (
            n < 0
            or sites.shape != (n,)
            or evidence.shape != (n, self.n_labels)
            or np.any(sites < 0)
            or np.any(sites >= self.n_sites)
            or np.any(steps_ < 0)
            or np.any(evidence < 0)
        ):
            raise ValueError(
                "the evidence log must be steps (H,) >= 0, sites (H,) in 0..K-1 and "
                f"evidence (H, F = {self.n_labels}) >= 0"
            )
        log = EvidenceLog(
            np.asarray(steps_, dtype=np.int64)[None],
            np.asarray(sites, dtype=np.int64)[None],
            np.asarray(evidence, dtype=np.float64)[None],
            np.array([n], dtype=np.int64),
        )
        self._set_state(self.state.replace(log=log), beliefs_changed=False)

    @property
    def n_steps(self) -> int:
        """Readings so far."""
        return int(self.state.n_steps[0])

    @n_steps.setter
    def n_steps(self, value: int) -> None:
        self._set_state(
            self.state.replace(n_steps=np.array([value], dtype=np.int64)), beliefs_changed=False
        )

    @property
    def preferred_label(self) -> int:
        return int(self.state.preferred_label[0])

    @property
    def reporters(self) -> dict[str, Reporter]:
        """The declared reporters by name, each with its current reliability (empty: one
        anonymous source). Learned reporters are replaced by their updated values."""
        return self.state.reporters[0]

    @reporters.setter
    def reporters(self, value: Mapping[str, Reporter]) -> None:
        self.state = self.state.replace(reporters=(_check_reporters(value),))

    @property
    def true_psi(self) -> np.ndarray | None:
        """(K,) the true psi (simulations only), or None."""
        return None if self.state.true_psi is None else self.state.true_psi[0]

    @true_psi.setter
    def true_psi(self, value: Any) -> None:
        psi = None if value is None else np.asarray(value, dtype=np.float64)[None]
        self.state = self.state.replace(true_psi=psi)

    policy: _ModelField[Policy] = _ModelField("policy")
    fusion: _ModelField[Fusion] = _ModelField("fusion")
    reducer: _ModelField[Reducer] = _ModelField("reducer")
    forgetting: _ModelField[Forgetting] = _ModelField("forgetting")
    preference_settings: _ModelField[Preference] = _ModelField("preference")
    prior_settings: _ModelField[IsotropicPrior] = _ModelField("prior")

    # ----------------------------------------------------------------------------- loop
    def view(self) -> DecisionView:
        """The read-only view a policy decides from (run 0 of the state's view; ``shared``
        set under ``belief.sharing = "shared"``, as :meth:`decide` sees it)."""
        return self.state.view(self.model.belief.shared).run(0)

    def decide(self, rng: np.random.Generator) -> Decision:
        """The site to visit next and the policy's scores of every site (why it was chosen)."""
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        sites, scores = steps.decide(self.model, self.state, [rng])
        return self.model.policy._decision(int(sites[0]), scores[0])

    def select(self, rng: np.random.Generator) -> int:
        """The site to visit next, in ``0..K-1`` (``decide(rng).site``)."""
        return self.decide(rng).site

    def _site_label(self, site: Any, label: Any) -> tuple[int, int]:
        k = check_int(site, "site", minimum=0)
        if k >= self.n_sites:
            raise ValueError(f"site must be in 0..{self.n_sites - 1}, got {k}")
        return k, int(check_labels(label, self.n_labels))

    def observe(self, site: int, label: int) -> FusionInfo:
        """Fuse the robot's own reading ``label`` of ``site`` by Bayes' rule (Laplace); then
        forget (:attr:`forgetting`). A belief that is not finite or not SPD is refused
        (``ConvergenceError``), the agent unchanged."""
        k, f = self._site_label(site, label)
        state, infos = steps.observe(
            self.model, self.state, np.array([k]), np.array([f], dtype=np.int64)
        )
        self._set_state(state)
        return infos[0]

    def report(
        self, site: int, label: Any, reporter: str | None = None, negative: bool = False
    ) -> FusionInfo:
        """Fuse an external report that ``site`` showed ``label`` with the fusion rule.

        ``negative=True``: the report says the site does *not* show ``label`` (one label, or a
        sequence of labels it shows none of; :mod:`oacmab.fusion.negative`). ``reporter``: who
        sent it, one of the declared :attr:`reporters` (required when reporters are declared,
        not allowed otherwise); PSDA then assumes that reporter's FP and a learned reporter's
        reliability is updated from :math:`\\gamma_1`.

        Returns the rule's :class:`~oacmab.fusion.FusionInfo` (``gamma1``, the probability
        that the report is correct, under PSDA). A positive report counts ``info.weight`` of
        an observation for the count-based policies (1 naive, :math:`\\gamma_1` PSDA, 0 none);
        a negative report counts ``info.weight`` of a failure if it names the preferred label
        and nothing otherwise (it does not say which other label the site shows).
        """
        name = self._reporter(reporter)
        said: int | tuple[int, ...]
        if negative:
            k, _ = self._site_label(site, 0)
            said = check_negative_labels(label, self.n_labels)
        else:
            k, said = self._site_label(site, label)
        reports = steps.Reports(
            runs=np.zeros(1, dtype=np.int64),
            sites=np.array([k], dtype=np.int64),
            labels=[said],
            negative=np.array([bool(negative)]),
            reporters=None if name is None else [name],
        )
        state, infos = steps.fuse(self.model, self.state, reports)
        self._set_state(state, beliefs_changed=self.fusion.fuses)
        return infos[0]

    def set_preference(self, preference: Any) -> None:
        """Change what the scientists want: a label :math:`f_p` (the preference vector becomes
        ``preference_settings.vector(F, f_p)``) or a whole :math:`p_{ev}(o)` (F positive
        numbers summing to 1 with one largest entry, which becomes :math:`f_p`).

        Beliefs about :math:`\\Theta` are unchanged; ``counts`` and ``successes`` become the
        label counts of the new :math:`f_p` (``label_trials``, ``label_counts``).
        """
        arr = np.asarray(preference)
        value: Any
        if arr.ndim == 0:
            value = int(check_labels(preference, self.n_labels, "preference"))
        else:
            value = _preference_vector(arr, self.n_labels)
        state = steps.set_preference(self.model, self.state, np.zeros(1, dtype=np.int64), [value])
        self._set_state(state, beliefs_changed=False)

    def _reporter(self, reporter: str | None) -> str | None:
        """The checked name of a report's reporter (None: the anonymous source)."""
        if not self.reporters:
            if reporter is not None:
                raise ValueError(
                    f"reporter = {reporter!r}: this agent declares no reporters (pass "
                    "reporters={name: GivenFP(...) or LearnedFP(...)} to Agent)"
                )
            return None
        if not isinstance(reporter, str) or reporter not in self.reporters:
            raise ValueError(
                f"reporter = {reporter!r}: not a declared reporter; declared: "
                + ", ".join(repr(n) for n in self.reporters)
            )
        return reporter

    def reporter_fp_rates(self) -> dict[str, float]:
        """The FP rate PSDA assumes for each declared reporter's next report."""
        return {name: r.fp_rate_estimate() for name, r in self.reporters.items()}

    # ------------------------------------------------------------------------ save/load
    def _belief_meta(self) -> dict[str, Any]:
        """The belief settings and the VB-IS generator's state, unless the defaults (files of
        default agents are as before)."""
        out: dict[str, Any] = {}
        if self.model.belief != BeliefModel():
            out["belief"] = self.model.belief.params()
        if self.update_rng is not None:
            out["update_rng"] = self.update_rng.bit_generator.state
        return out

    def _meta(self) -> dict[str, Any]:
        for role, value, registry in (
            ("policy", self.policy, POLICIES),
            ("fusion", self.fusion, FUSIONS),
            ("reducer", self.reducer, REDUCERS),
        ):
            if registry.get(value.name) is not type(value):
                raise TypeError(f"only registered {role} components can be saved, got {value!r}")
        return {
            "format": FORMAT,
            "n_labels": self.n_labels,
            "preferred_label": self.preferred_label,
            "policy": self.policy.to_dict(),
            "fusion": self.fusion.to_dict(),
            "reducer": self.reducer.to_dict(),
            "preference": self.preference_settings.params(),
            "preference_vector": [float(p) for p in self.preference],
            "forgetting": self.forgetting.params(),
            **self._belief_meta(),
            "prior": self.prior_settings.params(),
            "n_steps": self.n_steps,
            **(
                {"reporters": {n: r.to_dict() for n, r in self.reporters.items()}}
                if self.reporters
                else {}
            ),
        }

    def hierarchy_entries(self) -> dict[str, np.ndarray]:
        """What a file or snapshot keeps beside the site beliefs under hierarchical sharing:
        the belief over Theta_0 (``shared_weights`` (M,), ``shared_means`` (M, d),
        ``shared_covs`` (M, d, d)) and the sites' own flags (``own`` (K,), int8); empty
        otherwise (read back by :func:`read_hierarchy`)."""
        if not self.model.belief.hierarchical:
            return {}
        shared, own = self.state.hierarchy()
        b = shared.mixture((0, 0))
        return {
            "shared_weights": b.weights,
            "shared_means": b.means,
            "shared_covs": b.covs,
            "own": own[0].astype(np.int8),
        }

    def set_hierarchy(self, shared: GaussianMixture, own: np.ndarray) -> None:
        """Put the belief over Theta_0 and the sites' own flags (K,) of
        :func:`read_hierarchy` in place (hierarchical sharing), the site beliefs unchanged."""
        self.state.hierarchy()  # a ValueError unless the state has them
        self._set_state(
            self.state.replace(shared=MixtureBatch.of([[shared]]), own=own[None]),
            beliefs_changed=False,
        )

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Save beliefs, counts and components to ``path`` (``.npz``), atomically and durably
        (the file is fsynced before it replaces the old one, then its directory is)."""
        arrays: dict[str, np.ndarray] = {
            "meta": np.array(json.dumps(self._meta())),
            "contexts": np.asarray(self.contexts),
            "counts": self.counts,
            "successes": self.successes,
            "label_counts": self.label_counts,
            "label_trials": self.label_trials,
            **dict(zip(LOG_ENTRIES, self.evidence_log, strict=True)),
        }
        if self.true_psi is not None:
            arrays["true_psi"] = self.true_psi
        for k, b in enumerate(self.beliefs):
            arrays[f"weights_{k}"] = np.asarray(b.weights)
            arrays[f"means_{k}"] = np.asarray(b.means)
            arrays[f"covs_{k}"] = np.asarray(b.covs)
        arrays.update(self.hierarchy_entries())
        arrays["checksum"] = np.array(agent_checksum(arrays))
        buffer = io.BytesIO()
        np.savez(buffer, allow_pickle=False, **arrays)
        return atomic_write(path, buffer.getvalue())

    @classmethod
    def load(
        cls,
        path: str | os.PathLike[str],
        *,
        n_sites: int | None = None,
        n_context: int | None = None,
        n_labels: int | None = None,
    ) -> Agent:
        """Load an agent saved by :meth:`save`; its beliefs are bit-for-bit the saved ones.

        Everything in the file is validated by the same constructors as new values (weights,
        SPD covariances, components and their parameters, counts). ``n_sites``, ``n_context``
        and ``n_labels``, when given, must match the file. Any problem raises one
        ``ValueError("<path>: not a valid oacmab agent file: <why>")``; files of the older
        format ``oacmab-agent/1`` load too.
        """
        try:
            agent = _load(Path(path))
            expected = {"n_sites": n_sites, "n_context": n_context, "n_labels": n_labels}
            actual = {
                "n_sites": agent.n_sites,
                "n_context": agent.contexts.shape[1],
                "n_labels": agent.n_labels,
            }
            for key, want in expected.items():
                if want is not None and actual[key] != want:
                    raise ValueError(f"it has {key} = {actual[key]}, expected {want}")
        except Exception as exc:  # every failure of a bad file becomes one ValueError
            if isinstance(exc, OSError) and not isinstance(exc, EOFError):
                raise
            raise ValueError(f"{path}: not a valid oacmab agent file: {_why(exc)}") from exc
        return agent


def agent_checksum(entries: dict[str, np.ndarray]) -> str:
    """SHA-256 (hex) of an agent file's entries but ``checksum``: names, dtypes, shapes, bytes."""
    digest = hashlib.sha256()
    for key in sorted(k for k in entries if k != "checksum"):
        arr = np.ascontiguousarray(entries[key])
        digest.update(f"{key}|{arr.dtype.str}|{arr.shape}|".encode())
        digest.update(arr.tobytes())
    return digest.hexdigest()


def _why(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    if isinstance(exc, KeyError):
        text = f"missing entry {exc}"
    return text.splitlines()[0]


def _component(value: Any, default: Any, base: type, role: str, registry: Any) -> Any:
    if value is None:
        return default
    if isinstance(value, base):
        return value
    package = base.__module__.rsplit(".", 1)[0] if registry else base.__module__
    known = (
        " (registered: " + ", ".join(f"{n} = {c.__name__}" for n, c in registry.items()) + ")"
        if registry
        else ""
    )
    raise TypeError(
        f"{role} must be a {base.__name__} component from {package}{known}, got "
        f"{type(value).__name__} {value!r}"
    )


def _check_reporters(reporters: Any) -> dict[str, Reporter]:
    if reporters is None:
        return {}
    if not isinstance(reporters, Mapping):
        raise TypeError(
            f"reporters must be a mapping of name to Reporter, got {type(reporters).__name__}"
        )
    out: dict[str, Reporter] = {}
    for name, value in reporters.items():
        if not isinstance(name, str) or not name:
            raise ValueError(f"reporters: every name must be a non-empty string, got {name!r}")
        if not isinstance(value, Reporter):
            raise TypeError(
                f"reporters[{name!r}] must be a Reporter (GivenFP, LearnedFP), got {value!r}"
            )
        if isinstance(value, GivenFP) and value.fp_rate is None:
            raise ValueError(f"reporters[{name!r}].fp_rate must be set")
        out[name] = value
    return out


def _preference_vector(value: Any, n_labels: int) -> np.ndarray:
    """A user's :math:`p_{ev}(o)`: F positive finite numbers summing to 1, one largest."""
    vec = np.array(value, dtype=np.float64)
    if vec.shape != (n_labels,):
        raise ValueError(f"preference must be a label or F = {n_labels} numbers, got {value!r}")
    if not np.all(np.isfinite(vec)) or np.any(vec <= 0) or abs(vec.sum() - 1.0) > 1e-9:
        raise ValueError(f"preference must be positive numbers summing to 1, got {value!r}")
    if np.count_nonzero(vec == vec.max()) != 1:
        raise ValueError(f"preference must have one largest entry (f_p), got {value!r}")
    vec.setflags(write=False)
    return vec


def _check_prior(prior: Any, n_sites: int, dim: int) -> tuple[GaussianMixture, ...]:
    if prior is None or isinstance(prior, IsotropicPrior):
        return ((prior or IsotropicPrior()).mixture(dim),) * n_sites
    priors = [prior] * n_sites if isinstance(prior, GaussianMixture) else list(prior)
    if len(priors) != n_sites:
        raise ValueError(f"prior must be one GaussianMixture or K = {n_sites} of them")
    for k, p in enumerate(priors):
        if not isinstance(p, GaussianMixture):
            raise TypeError(f"prior[{k}] must be a GaussianMixture, got {type(p).__name__}")
        if p.dim != dim:
            raise ValueError(f"prior[{k}] must have dimension C*F = {dim}, got {p.dim}")
    return tuple(priors)


def _array(data: Any, key: str, ndim: int) -> np.ndarray:
    arr = np.array(data[key])
    if arr.dtype.kind not in "fiu" or arr.ndim != ndim:
        raise ValueError(f"{key} must be a {ndim}-d numeric array, got {arr.dtype} {arr.shape}")
    out = np.asarray(arr, dtype=np.float64)
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{key} holds non-finite values")
    return out


def _components_v1(meta: dict[str, Any]) -> dict[str, Any]:
    """The components of a format-1 file (policy, fusion and reduction by name)."""
    fusion_name = meta["fusion"]
    fusion_params = {"fp_rate": meta["fp_rate"]} if fusion_name == "psda" else {}
    return {
        "policy": POLICIES.create(meta["policy"], **meta["policy_params"]),
        "fusion": FUSIONS.create(fusion_name, **fusion_params),
        "reducer": REDUCERS.create(meta["reduction"], max_components=meta["max_components"]),
        "preference": Preference(meta["preference_epsilon"]),
    }


def read_hierarchy(data: Any, n_sites: int) -> tuple[GaussianMixture, np.ndarray]:
    """The belief over Theta_0 and the sites' own flags (K,) of the entries ``data`` of
    :meth:`Agent.hierarchy_entries` (a file's or a snapshot's), validated; a ``ValueError``
    saying what is wrong otherwise."""
    w = _array(data, "shared_weights", 1)
    m = _array(data, "shared_means", 2)
    c = _array(data, "shared_covs", 3)
    GaussianMixture(w, m, c)  # validates (shapes, weights sum to 1, SPD) ...
    own = _array(data, "own", 1)
    if own.shape != (n_sites,) or not np.isin(own, (0.0, 1.0)).all():
        raise ValueError(f"own must be {n_sites} flags 0 or 1, got {own}")
    return GaussianMixture.unchecked(w, m, c), own.astype(bool)  # ... and keeps the bits


def restore_generator(state: Any) -> np.random.Generator:
    """The generator whose bit generator's state is ``state`` (``bit_generator.state``, as
    saved files and mission snapshots store a VB-IS generator); a ``ValueError`` otherwise."""
    if not isinstance(state, dict) or "bit_generator" not in state:
        raise ValueError("update_rng must be a bit generator's state")
    gen = getattr(np.random, str(state["bit_generator"]), None)
    if not isinstance(gen, type) or not issubclass(gen, np.random.BitGenerator):
        raise ValueError(f"update_rng names no bit generator: {state['bit_generator']!r}")
    bits = gen()
    try:
        bits.state = state
    except (TypeError, ValueError, KeyError) as exc:
        raise ValueError(f"update_rng is not a {state['bit_generator']} state: {exc}") from None
    return np.random.Generator(bits)


def _load(path: Path) -> Agent:
    with np.load(path, allow_pickle=False) as data:
        if "meta" not in data:
            raise ValueError("no 'meta' entry (not written by Agent.save)")
        meta = json.loads(str(data["meta"]))
        if not isinstance(meta, dict):
            raise ValueError("its 'meta' entry is not a JSON object")
        fmt = meta.get("format")
        if fmt == FORMAT:
            entries = {k: np.array(data[k]) for k in data.files}
            if "checksum" not in entries:
                raise ValueError("no checksum entry (every format-2 file has one)")
            if str(entries["checksum"]) != agent_checksum(entries):
                raise ValueError(
                    "checksum mismatch: the file was changed or damaged after it was saved"
                )
            parts = {
                "policy": POLICIES.from_dict(meta["policy"]),
                "fusion": FUSIONS.from_dict(meta["fusion"]),
                "reducer": REDUCERS.from_dict(meta["reducer"]),
                "preference": Preference(**meta["preference"]),
            }
            if "reporters" in meta:  # optional: agents with declared reporters
                reporters = meta["reporters"]
                if not isinstance(reporters, dict):
                    raise ValueError("reporters must be a table of name: reporter")
                parts["reporters"] = {n: REPORTERS.from_dict(r) for n, r in reporters.items()}
            if "forgetting" in meta:  # optional: files written before forgetting existed
                parts["forgetting"] = Forgetting(**meta["forgetting"])
            if "belief" in meta:  # optional: agents with shared beliefs or VB-IS updates
                parts["belief"] = BeliefModel(**meta["belief"])
            if "update_rng" in meta:  # the VB-IS generator, where it stopped
                parts["update_rng"] = restore_generator(meta["update_rng"])
        elif fmt == _FORMAT_1:
            parts = _components_v1(meta)
        else:
            raise ValueError(
                f"format {fmt!r} is not one this version reads ({FORMAT} or {_FORMAT_1})"
            )
        contexts = _array(data, "contexts", 2)
        n_sites = contexts.shape[0]
        beliefs = []
        for k in range(n_sites):
            w = _array(data, f"weights_{k}", 1)
            m = _array(data, f"means_{k}", 2)
            c = _array(data, f"covs_{k}", 3)
            GaussianMixture(w, m, c)  # validates (shapes, weights sum to 1, SPD) ...
            beliefs.append(GaussianMixture.unchecked(w, m, c))  # ... and keeps the exact bits
        shared = None  # hierarchical sharing: the belief over Theta_0 and the own sites
        belief = parts.get("belief")
        if isinstance(belief, BeliefModel) and belief.hierarchical:
            shared = read_hierarchy(data, n_sites)
        true_psi = _array(data, "true_psi", 1) if "true_psi" in data else None
        counts, successes = _array(data, "counts", 1), _array(data, "successes", 1)
        tallies = (
            (_array(data, "label_counts", 2), _array(data, "label_trials", 2))
            if "label_counts" in data
            else None
        )
        # files written before the evidence log have none
        log = (
            (
                np.array(data[LOG_ENTRIES[0]]),
                np.array(data[LOG_ENTRIES[1]]),
                np.array(data[LOG_ENTRIES[2]]),
            )
            if LOG_ENTRIES[0] in data
            else None
        )
    agent = Agent(
        contexts,
        meta["n_labels"],
        meta["preferred_label"],
        prior=beliefs if shared is None else [shared[0]] * n_sites,
        true_psi=true_psi,
        **parts,
    )
    if shared is not None:  # the sites' beliefs as saved (their own, or the inflated shared)
        state = agent.state.replace(beliefs=MixtureBatch.of([beliefs]), own=shared[1][None])
        agent._set_state(state)
    for name, arr in (("counts", counts), ("successes", successes)):
        if arr.shape != (n_sites,) or np.any(arr < 0):
            raise ValueError(f"{name} must be {n_sites} non-negative numbers, got {arr}")
    if np.any(successes > counts + 1e-9):
        raise ValueError("successes exceed counts")
    n_steps = meta.get("n_steps")
    if isinstance(n_steps, bool) or not isinstance(n_steps, int) or n_steps < 0:
        raise ValueError(f"n_steps must be a non-negative integer, got {n_steps!r}")
    agent.counts, agent.successes, agent.n_steps = counts, successes, n_steps
    _load_preference(agent, meta, tallies)
    if log is not None:
        agent.evidence_log = log
    return agent


def _load_preference(
    agent: Agent, meta: dict[str, Any], tallies: tuple[np.ndarray, np.ndarray] | None
) -> None:
    """Restore the preference vector, the prior forgetting returns to and the label tallies.

    Files without label tallies (written before preference changes existed) get
    ``label_trials = counts`` for every label, ``label_counts`` of f_p = successes and the
    other observations spread evenly over the other labels (only used if the preference is
    changed later)."""
    if "prior" in meta:
        agent.prior_settings = IsotropicPrior(**meta["prior"])
    n_sites, n_labels, f_p = agent.n_sites, agent.n_labels, agent.preferred_label
    if tallies is None:
        trials = np.repeat(agent.counts[:, None], n_labels, axis=1)
        seen = np.repeat(((agent.counts - agent.successes) / (n_labels - 1))[:, None], n_labels, 1)
        seen[:, f_p] = agent.successes
    else:
        seen, trials = tallies
        for name, arr in (("label_counts", seen), ("label_trials", trials)):
            if arr.shape != (n_sites, n_labels) or np.any(arr < 0):
                raise ValueError(f"{name} must be (K, F) = {(n_sites, n_labels)} non-negative")
        if np.any(seen > trials + 1e-9):
            raise ValueError("label_counts exceed label_trials")
        if not (
            np.allclose(trials[:, f_p], agent.counts, rtol=1e-12, atol=1e-9)
            and np.allclose(seen[:, f_p], agent.successes, rtol=1e-12, atol=1e-9)
        ):
            raise ValueError("counts and successes are not the label tallies of preferred_label")
    agent.label_counts, agent.label_trials = seen, trials
    if "preference_vector" in meta:
        vector = _preference_vector(meta["preference_vector"], n_labels)
        if int(np.argmax(vector)) != f_p:
            raise ValueError("preference_vector's largest entry is not preferred_label")
        agent.preference = vector


__all__ = ["FORMAT", "Agent"]
