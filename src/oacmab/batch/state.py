"""The state of R independent OA-CMAB agents as one value, and what they share.

An :class:`AgentModel` holds what every run of a batch shares (the components: policy, fusion
rule, reducer, prior, preference settings, forgetting); an :class:`AgentState` holds what each
run has learned, every field an array with a leading run axis R (beliefs as one padded
:class:`~oacmab.mixture.MixtureBatch` of shape (R, K)). The steps of :mod:`oacmab.batch.steps`
map ``(model, state, ...)`` to ``(state, info)``; the online :class:`~oacmab.agent.Agent` is
this state at R = 1.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._validate import FloatArray, IntArray
from ..fusion import Fusion, Reporter
from ..mixture import GaussianMixture, MixtureBatch
from ..policy import BatchView, EvidenceLog, Policy
from ..reduction import Reducer
from .forgetting import Forgetting
from .settings import BeliefModel, IsotropicPrior, Preference


@dataclass(frozen=True)
class AgentModel:
    """What the R agents of a batch share.

    Attributes
    ----------
    n_labels : int
        F.
    policy, fusion, reducer
        The components (:mod:`oacmab.policy`, :mod:`oacmab.fusion`, :mod:`oacmab.reduction`);
        ``fusion`` assumes its FP (``AgentSpec.resolved_fusion`` in a simulation).
    prior : IsotropicPrior
        The prior forgetting returns to.
    preference : Preference
        How a preferred label becomes :math:`p_{ev}(o)`.
    forgetting : Forgetting
    belief : BeliefModel
        The update (Laplace or VB-IS) and what a belief is over (each site's Theta_k or one
        shared Theta).
    """

    n_labels: int
    policy: Policy
    fusion: Fusion
    reducer: Reducer
    prior: IsotropicPrior
    preference: Preference
    forgetting: Forgetting
    belief: BeliefModel = dataclasses.field(default_factory=BeliefModel)


@dataclass(frozen=True)
class AgentState:
    """What R agents over K sites have learned, run axis first.

    The steps donate their input: its arrays are updated in place and belong to the result
    (as JAX donates buffers); :meth:`copy` keeps a state that later steps do not touch.

    Attributes
    ----------
    beliefs : MixtureBatch (R, K)
        :math:`q(\\theta_k)` of every run and site.
    contexts : (R, K, C)
    counts, successes : (R, K)
        Observations of each site (own readings and fused reports, with their weights) and
        how many showed the preferred label in force (the columns of the label tallies).
    label_counts, label_trials : (R, K, F)
        Per label: the weight of the observations that showed it, and of those that told
        whether the site shows it.
    preference : (R, F)
        :math:`p_{ev}(o)` of every run.
    preferred_label : int (R,)
    n_steps : int (R,)
        Readings so far.
    reporters : tuple of R dicts
        Each run's declared reporters by name (learned ones change run by run); empty dicts:
        one anonymous source with the fusion rule's FP.
    log : EvidenceLog
        Every observation's label evidence and step (:mod:`oacmab.policy.evidence`), what the
        count-based Bayesian baselines tally (discounted or in a window).
    true_psi : (R, K) or None
        The true :math:`\\psi_k` in force (simulations; the oracle reads it).
    update_rngs : tuple of R generators, or None
        Each run's generator of the VB-IS draws (``belief.update = "vbis"``; None otherwise).
    shared : MixtureBatch (R, 1) or None
        ``belief.sharing = "hierarchical"``: each run's belief over :math:`\\Theta_0`, updated
        by every observation (None otherwise).
    own : bool (R, K) or None
        ``belief.sharing = "hierarchical"``: the sites observed so far, whose ``beliefs`` are
        their own; every other site's is ``shared`` with covariances
        :math:`+ s^2 I` (None otherwise).
    """

    beliefs: MixtureBatch
    contexts: FloatArray
    counts: FloatArray
    successes: FloatArray
    label_counts: FloatArray
    label_trials: FloatArray
    preference: FloatArray
    preferred_label: IntArray
    n_steps: IntArray
    reporters: tuple[dict[str, Reporter], ...]
    log: EvidenceLog
    true_psi: FloatArray | None = None
    update_rngs: tuple[np.random.Generator, ...] | None = None
    shared: MixtureBatch | None = None
    own: np.ndarray | None = None

    @classmethod
    def initial(
        cls,
        model: AgentModel,
        contexts: Any,
        priors: Sequence[Sequence[GaussianMixture]],
        preferred_label: Any,
        reporters: Sequence[dict[str, Reporter]] | None = None,
        true_psi: Any = None,
        update_rngs: Sequence[np.random.Generator] | None = None,
    ) -> AgentState:
        """R agents that have seen nothing: contexts (R, K, C), priors R x K mixtures,
        preferred labels (R,), declared reporters per run (None: none), true psi (R, K), the
        runs' VB-IS generators (needed with ``model.belief.update = "vbis"``).

        ``model.belief.sharing = "hierarchical"``: each run's site priors must be one mixture,
        the prior of :math:`\\Theta_0`; the sites' beliefs start as it with covariances
        :math:`+ s^2 I`."""
        ctx = np.asarray(contexts, dtype=np.float64)
        n_runs, n_sites = ctx.shape[:2]
        preferred = np.asarray(preferred_label, dtype=np.int64).reshape(n_runs)
        shape = (n_runs, n_sites)
        beliefs, shared, own = MixtureBatch.of(priors), None, None
        if model.belief.hierarchical:
            if any(b != row[0] for row in priors for b in row[1:]):
                raise ValueError(
                    "belief sharing 'hierarchical' needs the same prior for every site"
                )
            shared = MixtureBatch.of([[row[0]] for row in priors])
            own = np.zeros(shape, dtype=bool)
            beliefs = inflated(shared, own, np.arange(n_runs), model.belief, beliefs)
        return cls(
            beliefs=beliefs,
            contexts=ctx,
            counts=np.zeros(shape),
            successes=np.zeros(shape),
            label_counts=np.zeros((*shape, model.n_labels)),
            label_trials=np.zeros((*shape, model.n_labels)),
            preference=np.stack(
                [model.preference.vector(model.n_labels, int(f)) for f in preferred]
            ),
            preferred_label=preferred,
            n_steps=np.zeros(n_runs, dtype=np.int64),
            reporters=tuple(dict(r) for r in reporters) if reporters else ({},) * n_runs,
            true_psi=None if true_psi is None else np.asarray(true_psi, dtype=np.float64),
            log=EvidenceLog.empty(n_runs, model.n_labels),
            update_rngs=None if update_rngs is None else tuple(update_rngs),
            shared=shared,
            own=own,
        )

    def priors(self, r: int) -> tuple[GaussianMixture, ...]:
        """Run r's site beliefs as :meth:`initial` takes them: its K site beliefs, or under
        hierarchical sharing its belief over :math:`\\Theta_0` at every site (so that
        ``initial`` rebuilds a state that has seen nothing)."""
        if self.shared is None:
            return self.beliefs.row(r)
        return (self.shared.mixture((r, 0)),) * self.beliefs.shape[1]

    def view(self, shared: bool = False) -> BatchView:
        """What the policy decides from (the tallies as copies); ``shared``: every site's
        belief is the one belief over a shared Theta (``BeliefModel.shared``)."""
        return BatchView(
            beliefs=self.beliefs,
            contexts=self.contexts,
            preference=self.preference,
            preferred_label=self.preferred_label,
            counts=self.counts.copy(),
            successes=self.successes.copy(),
            t=self.n_steps + 1,
            true_psi=self.true_psi,
            log=self.log,
            shared=shared,
        )

    def hierarchy(self) -> tuple[MixtureBatch, np.ndarray]:
        """:attr:`shared` and :attr:`own` (hierarchical sharing); a ``ValueError`` if the
        state was made without them."""
        if self.shared is None or self.own is None:
            raise ValueError(
                "belief sharing 'hierarchical' needs a state made for it (AgentState.initial "
                "with that model): this one has no shared belief"
            )
        return self.shared, self.own

    def replace(self, **changes: Any) -> AgentState:
        """This state with ``changes`` (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)

    def copy(self) -> AgentState:
        """A state sharing no array with this one."""
        return AgentState(
            beliefs=self.beliefs.copy(),
            contexts=self.contexts,
            counts=self.counts.copy(),
            successes=self.successes.copy(),
            label_counts=self.label_counts.copy(),
            label_trials=self.label_trials.copy(),
            preference=self.preference.copy(),
            preferred_label=self.preferred_label.copy(),
            n_steps=self.n_steps.copy(),
            reporters=tuple(dict(r) for r in self.reporters),
            true_psi=None if self.true_psi is None else self.true_psi.copy(),
            log=self.log.copy(),
            update_rngs=None
            if self.update_rngs is None
            else tuple(copy.deepcopy(g) for g in self.update_rngs),
            shared=None if self.shared is None else self.shared.copy(),
            own=None if self.own is None else self.own.copy(),
        )


def inflated(
    shared: MixtureBatch,
    own: np.ndarray,
    runs: IntArray,
    belief: BeliefModel,
    beliefs: MixtureBatch,
) -> MixtureBatch:
    """``beliefs`` (R, K) with the sites of ``runs`` not in ``own`` (R, K) set to their run's
    ``shared`` belief (R, 1) with every mixand's covariance :math:`+ s^2 I`, s =
    ``belief.theta_spread`` (in place; the batch returned, a new one when its mixand axis
    grew)."""
    r_idx, k_idx = np.nonzero(~own[runs])
    if r_idx.size == 0:
        return beliefs
    r_idx = np.asarray(runs)[r_idx]
    extra = belief.inflation(shared.dim)
    n_mix = shared.n_mix[r_idx, 0]
    for m in np.unique(n_mix).tolist():  # one write per mixand count
        sel = n_mix == m
        rr = r_idx[sel]
        beliefs = beliefs.put(
            (rr, k_idx[sel]),
            shared.weights[rr, 0, :m],
            shared.means[rr, 0, :m],
            shared.covs[rr, 0, :m] + extra,
        )
    return beliefs
