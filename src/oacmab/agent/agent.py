"""An online OA-CMAB agent: beliefs per site, a policy, and a fusion rule for external reports.

The agent is the one mutable object of the library, a thin shell for a mission loop::

    agent = Agent(contexts, n_labels=4, preferred_label=0, policy=ActiveInference(),
                  fusion="psda", fp_rate=0.2)
    site = agent.select(rng)        # pick a site
    agent.observe(site, label)      # the robot's own reading (Bayes' rule, Laplace)
    agent.report(site, label)       # a scientist's report (fused as configured)
    agent.save("beliefs.npz"); agent = Agent.load("beliefs.npz")

Every belief update is done by the pure functions of the core, which return new immutable
mixtures; the agent only swaps its references.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal, get_args

import numpy as np

from .._validate import as_float_array, check_int, check_labels, check_probability
from ..fusion import naive_update, psda_update
from ..mixture import GaussianMixture
from ..policy import (
    UCB1,
    ActiveInference,
    DecisionView,
    EpsilonGreedy,
    Oracle,
    Policy,
    RandomPolicy,
    SoftmaxExploration,
    ThompsonSampling,
    preference_vector,
)
from ..reduction import runnalls_reduce, salmond_reduce

Fusion = Literal["none", "naive", "psda"]
Reduction = Literal["runnalls", "salmond"]
FUSIONS: tuple[str, ...] = get_args(Fusion)
REDUCTIONS: tuple[str, ...] = get_args(Reduction)

#: Policy classes by their short name (the ``<policy>`` of an agent name ``<policy>/<fusion>``).
POLICIES: dict[str, type] = {
    "aif": ActiveInference,
    "ts": ThompsonSampling,
    "ucb": UCB1,
    "egreedy": EpsilonGreedy,
    "softmax": SoftmaxExploration,
    "random": RandomPolicy,
    "oracle": Oracle,
}

_FORMAT = "oacmab-agent/1"


def default_prior(dim: int, mean: float = 0.5, cov_scale: float = 5.0) -> GaussianMixture:
    r"""The default prior :math:`\mathcal{N}(0.5\,\mathbf{1}, 5 I)` of every site
    (docs/math.md, 'Where the paper is silent')."""
    if not np.isfinite(mean):
        raise ValueError(f"prior_mean must be a finite number, got {mean!r}")
    if not np.isfinite(cov_scale) or cov_scale <= 0:
        raise ValueError(f"prior_cov_scale must be a positive number, got {cov_scale!r}")
    return GaussianMixture._trusted(
        np.ones(1), np.full((1, dim), float(mean)), float(cov_scale) * np.eye(dim)[None]
    )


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
    policy : Policy
        Option-selection rule (e.g. :class:`~oacmab.policy.ActiveInference`).
    fusion : {"none", "naive", "psda"}
        How external reports are fused: ignored, taken at face value, or by PSDA.
    fp_rate : float
        The assumed :math:`FP = p(\\zeta = 0)` used by PSDA.
    prior : GaussianMixture, sequence of K GaussianMixture, or None
        Prior belief of every site (one for all, or one each); default
        :math:`\\mathcal{N}(0.5\\,\\mathbf{1}, 5I)`.
    reduction : {"runnalls", "salmond"}
        Mixture reduction applied when a belief exceeds ``max_components`` mixands.
    max_components : int
        The reduction threshold (the paper: 10).
    preference_epsilon : float
        :math:`p_{ev}(o)` for :math:`o \\ne f_p` (the paper: 0.01).
    true_psi : array (K,) or None
        The true :math:`\\psi_k` (simulations only; required by the oracle policy).
    """

    def __init__(
        self,
        contexts: Any,
        n_labels: int,
        preferred_label: int,
        policy: Policy,
        fusion: Fusion = "psda",
        fp_rate: float = 0.0,
        prior: GaussianMixture | Sequence[GaussianMixture] | None = None,
        reduction: Reduction = "runnalls",
        max_components: int = 10,
        preference_epsilon: float = 0.01,
        true_psi: Any = None,
    ) -> None:
        ctx = as_float_array(contexts, "contexts", ndim=2)
        n_sites, n_ctx = ctx.shape
        if n_sites < 1 or n_ctx < 1:
            raise ValueError(f"contexts must have shape (K, C) with K, C >= 1, got {ctx.shape}")
        self.n_labels = check_int(n_labels, "n_labels", minimum=2)
        self.preferred_label = int(check_labels(preferred_label, self.n_labels, "preferred_label"))
        if not isinstance(policy, Policy):
            raise TypeError(f"policy must be a Policy (with .select), got {type(policy).__name__}")
        if fusion not in FUSIONS:
            raise ValueError(f"fusion must be one of {', '.join(FUSIONS)}; got {fusion!r}")
        if reduction not in REDUCTIONS:
            raise ValueError(f"reduction must be one of {', '.join(REDUCTIONS)}; got {reduction!r}")
        self.contexts = ctx
        self.contexts.setflags(write=False)
        self.policy = policy
        self.fusion: Fusion = fusion
        self.fp_rate = check_probability(fp_rate, "fp_rate")
        self.reduction: Reduction = reduction
        self.max_components = check_int(max_components, "max_components", minimum=1)
        self.preference_epsilon = float(preference_epsilon)
        self.preference = preference_vector(
            self.n_labels, self.preferred_label, self.preference_epsilon
        )
        dim = n_ctx * self.n_labels
        self.beliefs: tuple[GaussianMixture, ...] = self._check_prior(prior, n_sites, dim)
        self.counts = np.zeros(n_sites)
        self.successes = np.zeros(n_sites)
        self.n_steps = 0
        self.true_psi = None if true_psi is None else as_float_array(true_psi, "true_psi", 1)
        if isinstance(policy, Oracle) and self.true_psi is None:
            raise ValueError("the oracle policy needs true_psi (simulations only)")

    @staticmethod
    def _check_prior(prior: Any, n_sites: int, dim: int) -> tuple[GaussianMixture, ...]:
        if prior is None:
            return (default_prior(dim),) * n_sites
        priors = [prior] * n_sites if isinstance(prior, GaussianMixture) else list(prior)
        if len(priors) != n_sites:
            raise ValueError(f"prior must be one GaussianMixture or K = {n_sites} of them")
        for k, p in enumerate(priors):
            if not isinstance(p, GaussianMixture):
                raise TypeError(f"prior[{k}] must be a GaussianMixture, got {type(p).__name__}")
            if p.dim != dim:
                raise ValueError(f"prior[{k}] must have dimension C*F = {dim}, got {p.dim}")
        return tuple(priors)

    # ----------------------------------------------------------------------------- loop
    @property
    def n_sites(self) -> int:
        return len(self.beliefs)

    def view(self) -> DecisionView:
        """The read-only view a policy decides from."""
        return DecisionView(
            beliefs=self.beliefs,
            contexts=self.contexts,
            preference=self.preference,
            preferred_label=self.preferred_label,
            counts=self.counts.copy(),
            successes=self.successes.copy(),
            t=self.n_steps + 1,
            true_psi=self.true_psi,
        )

    def select(self, rng: np.random.Generator) -> int:
        """The site to visit next, in ``0..K-1``."""
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        return int(self.policy.select(rng, self.view()))

    def _site_label(self, site: Any, label: Any) -> tuple[int, int]:
        k = check_int(site, "site", minimum=0)
        if k >= self.n_sites:
            raise ValueError(f"site must be in 0..{self.n_sites - 1}, got {k}")
        return k, int(check_labels(label, self.n_labels))

    def _replace(self, k: int, belief: GaussianMixture) -> None:
        if belief.n_components > self.max_components:
            reduce = runnalls_reduce if self.reduction == "runnalls" else salmond_reduce
            belief = reduce(belief, self.max_components)
        beliefs = list(self.beliefs)
        beliefs[k] = belief
        self.beliefs = tuple(beliefs)

    def observe(self, site: int, label: int) -> None:
        """Fuse the robot's own reading ``label`` of ``site`` by Bayes' rule (Laplace)."""
        k, f = self._site_label(site, label)
        self._replace(k, naive_update(self.beliefs[k], self.contexts[k], f))
        self.counts[k] += 1.0
        self.successes[k] += float(f == self.preferred_label)
        self.n_steps += 1

    def report(self, site: int, label: int) -> float | None:
        """Fuse an external report that ``site`` showed ``label``, as configured.

        Returns :math:`\\gamma_1` (the probability that the report is correct) under PSDA,
        None otherwise. A PSDA report counts :math:`\\gamma_1` of an observation for the
        count-based policies; a naive one counts one; with fusion "none" it is ignored.
        """
        k, f = self._site_label(site, label)
        if self.fusion == "none":
            return None
        if self.fusion == "naive":
            self._replace(k, naive_update(self.beliefs[k], self.contexts[k], f))
            weight, gamma1 = 1.0, None
        else:
            belief, gamma = psda_update(self.beliefs[k], self.contexts[k], f, self.fp_rate)
            self._replace(k, belief)
            weight = gamma1 = float(gamma[1])
        self.counts[k] += weight
        self.successes[k] += weight * float(f == self.preferred_label)
        return gamma1

    # ------------------------------------------------------------------------ save/load
    def _meta(self) -> dict[str, Any]:
        policy = self.policy
        name = getattr(policy, "name", type(policy).__name__)
        if POLICIES.get(name) is not type(policy):
            raise TypeError(f"only the built-in policies can be saved, got {type(policy)!r}")
        params = {k: v for k, v in dataclasses.asdict(policy).items() if k != "name"}  # type: ignore[call-overload]
        return {
            "format": _FORMAT,
            "n_labels": self.n_labels,
            "preferred_label": self.preferred_label,
            "policy": name,
            "policy_params": params,
            "fusion": self.fusion,
            "fp_rate": self.fp_rate,
            "reduction": self.reduction,
            "max_components": self.max_components,
            "preference_epsilon": self.preference_epsilon,
            "n_steps": self.n_steps,
        }

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Save beliefs, counts and configuration to ``path`` (``.npz``), atomically."""
        path = Path(path)
        arrays: dict[str, np.ndarray] = {
            "meta": np.array(json.dumps(self._meta())),
            "contexts": np.asarray(self.contexts),
            "counts": self.counts,
            "successes": self.successes,
        }
        if self.true_psi is not None:
            arrays["true_psi"] = self.true_psi
        for k, b in enumerate(self.beliefs):
            arrays[f"weights_{k}"] = np.asarray(b.weights)
            arrays[f"means_{k}"] = np.asarray(b.means)
            arrays[f"covs_{k}"] = np.asarray(b.covs)
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as fh:
            np.savez(fh, allow_pickle=False, **arrays)
        os.replace(tmp, path)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Agent:
        """Load an agent saved by :meth:`save`; its beliefs are bit-for-bit the saved ones."""
        with np.load(Path(path), allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            if meta.get("format") != _FORMAT:
                raise ValueError(f"{path} is not an oacmab agent file (format {_FORMAT})")
            contexts = data["contexts"]
            beliefs = [
                GaussianMixture._trusted(
                    np.array(data[f"weights_{k}"]),
                    np.array(data[f"means_{k}"]),
                    np.array(data[f"covs_{k}"]),
                )
                for k in range(contexts.shape[0])
            ]
            true_psi = np.array(data["true_psi"]) if "true_psi" in data else None
            counts, successes = np.array(data["counts"]), np.array(data["successes"])
        policy = POLICIES[meta["policy"]](**meta["policy_params"])
        agent = cls(
            contexts,
            meta["n_labels"],
            meta["preferred_label"],
            policy,
            fusion=meta["fusion"],
            fp_rate=meta["fp_rate"],
            prior=beliefs,
            reduction=meta["reduction"],
            max_components=meta["max_components"],
            preference_epsilon=meta["preference_epsilon"],
            true_psi=true_psi,
        )
        agent.counts, agent.successes = counts, successes
        agent.n_steps = int(meta["n_steps"])
        return agent
