r"""Changing goals and switching sites: what is in force at every step of a run.

A :class:`Timeline` says, for every step :math:`t = 1..T`, which preferred label :math:`f_p(t)`
is in force and which sites (one :class:`~oacmab.sim.Scenario` per *epoch*, all with the same
contexts) produce the readings. The paper's study is the constant timeline: one epoch, one
label. :func:`make_timeline` builds it from a :class:`~oacmab.sim.ScenarioSpec`:

- preferences: ``preference_schedule`` = ((step, label), ...): ``label`` is in force from
  ``step`` on (before the first entry, the spec's ``preferred_label``); or
  ``preference_every = N``: the label changes at steps N+1, 2N+1, ... to the next label of
  ``preference_order`` (default f_p, f_p+1, ... mod F), cycling;
- sites: every site's :math:`\Theta_k` is redrawn from the scenario's distribution at the
  steps ``site_switch_steps``, every ``site_switch_every`` steps (at N+1, 2N+1, ...), or at
  each step with probability ``site_hazard``; ``site_drift`` adds a Gaussian random walk
  (sd ``site_drift`` per entry and step). A redraw or a drift changes :math:`\Theta` only; the
  contexts are the sites' and stay.

Regret is measured against what is in force: :math:`\psi_k(t) = p(o = f_p(t) \mid \Theta_k(t);
x_k)` and the regret of step t is :math:`\max_k \psi_k(t) - \psi_{a_t}(t)`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._validate import FloatArray, IntArray
from ..component import ParamError
from .scenario import Scenario
from .specs import ScenarioSpec


def _int(value: Any) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)


def check_dynamics(spec: ScenarioSpec) -> None:
    """Check (and normalise to tuples) the tuple-valued dynamics fields of ``spec``; raise a
    :class:`ParamError` naming the entry (``preference_schedule[1]``)."""
    n_labels = spec.n_labels
    labels = f"a label in 0..{n_labels - 1} (n_labels = {n_labels})"
    sched = spec.preference_schedule
    if not isinstance(sched, list | tuple):
        raise ParamError("preference_schedule", sched, "must be a list of [step, label] pairs")
    pairs: list[tuple[int, int]] = []
    for j, entry in enumerate(sched):
        where = f"preference_schedule[{j}]"
        if not isinstance(entry, list | tuple) or len(entry) != 2:
            raise ParamError(where, entry, "must be a pair [step, label]")
        step, label = entry
        if not _int(step) or step < 1:
            raise ParamError(where, list(entry), "must have a step >= 1 (an integer)")
        if not _int(label) or not 0 <= label < n_labels:
            raise ParamError(where, list(entry), f"must have {labels}")
        if pairs and step <= pairs[-1][0]:
            raise ParamError(
                where, list(entry), f"must have a step after the previous one ({pairs[-1][0]})"
            )
        pairs.append((int(step), int(label)))
    order = spec.preference_order
    if not isinstance(order, list | tuple):
        raise ParamError("preference_order", order, "must be a list of labels")
    for j, label in enumerate(order):
        if not _int(label) or not 0 <= label < n_labels:
            raise ParamError(f"preference_order[{j}]", label, f"must be {labels}")
    if order and spec.preference_every == 0:
        raise ParamError(
            "preference_order", list(order), "needs preference_every > 0 (the switch period)"
        )
    if pairs and spec.preference_every:
        raise ParamError(
            "preference_schedule",
            [list(p) for p in pairs],
            "cannot be combined with preference_every (use one of them)",
        )
    steps = spec.site_switch_steps
    if not isinstance(steps, list | tuple):
        raise ParamError("site_switch_steps", steps, "must be a list of steps")
    for j, step in enumerate(steps):
        if not _int(step) or step < 1:
            raise ParamError(f"site_switch_steps[{j}]", step, "must be a step >= 1 (an integer)")
        if j and step <= steps[j - 1]:
            raise ParamError(
                f"site_switch_steps[{j}]", step, f"must be after the previous one ({steps[j - 1]})"
            )
    object.__setattr__(spec, "preference_schedule", tuple(pairs))
    object.__setattr__(spec, "preference_order", tuple(int(x) for x in order))
    object.__setattr__(spec, "site_switch_steps", tuple(int(x) for x in steps))


def check_horizon(spec: ScenarioSpec, horizon: int) -> None:
    """Every scheduled step of ``spec`` must be in 1..T (``horizon``)."""
    for j, (step, label) in enumerate(spec.preference_schedule):
        if step > horizon:
            raise ParamError(
                f"preference_schedule[{j}]",
                [step, label],
                f"must have a step in 1..T = 1..{horizon} (the horizon)",
            )
    for j, step in enumerate(spec.site_switch_steps):
        if step > horizon:
            raise ParamError(
                f"site_switch_steps[{j}]", step, f"must be a step in 1..T = 1..{horizon}"
            )


def is_dynamic(spec: ScenarioSpec) -> bool:
    """Whether ``spec`` changes the preference or the sites during a run."""
    return bool(
        spec.preference_schedule
        or spec.preference_every
        or spec.site_switch_steps
        or spec.site_switch_every
        or spec.site_hazard > 0
        or spec.site_drift > 0
    )


def preference_steps(spec: ScenarioSpec, horizon: int) -> IntArray:
    """:math:`f_p(t)` for t = 0..T, shape (T+1,) (index 0 repeats step 1's label)."""
    pref = np.full(horizon + 1, spec.preferred_label, dtype=np.int64)
    for step, label in spec.preference_schedule:
        pref[step:] = label
    if spec.preference_every:
        f = spec.n_labels
        order = spec.preference_order or tuple((spec.preferred_label + i) % f for i in range(f))
        t = np.arange(horizon + 1)
        block = np.maximum(t - 1, 0) // spec.preference_every
        pref = np.asarray(order, dtype=np.int64)[block % len(order)]
    pref[0] = pref[min(1, horizon)]
    return pref


def dynamics_rng(seed: np.random.SeedSequence) -> np.random.Generator:
    """The generator of a run's redraws, hazards and drift: a child of the run's ``seed``
    (spawn key 4) used for nothing else, so the static study's streams are untouched."""
    return np.random.default_rng(
        np.random.SeedSequence(seed.entropy, spawn_key=(*seed.spawn_key, 4))
    )


def switch_steps(spec: ScenarioSpec, horizon: int, rng: np.random.Generator) -> list[int]:
    """The steps (2..T) from which newly drawn sites are in force."""
    steps = {s for s in spec.site_switch_steps if 2 <= s <= horizon}
    if spec.site_switch_every:
        steps.update(range(spec.site_switch_every + 1, horizon + 1, spec.site_switch_every))
    if spec.site_hazard > 0:
        hits = rng.random(horizon + 1) < spec.site_hazard
        steps.update(int(t) for t in np.flatnonzero(hits) if t >= 2)
    return sorted(steps)


@dataclass(frozen=True, eq=False)
class Timeline:
    """What is in force at every step of one run.

    epochs : the sites of each epoch (same contexts). epoch : (T+1,) the epoch of step t.
    preferred : (T+1,) :math:`f_p(t)`. Index 0 of both is step 1's value.
    """

    epochs: tuple[Scenario, ...]
    epoch: IntArray
    preferred: IntArray
    _psi: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        epoch = np.asarray(self.epoch, dtype=np.int64)
        pref = np.asarray(self.preferred, dtype=np.int64)
        if epoch.ndim != 1 or pref.shape != epoch.shape or epoch.shape[0] < 2:
            raise ValueError("epoch and preferred must be (T+1,) arrays with T >= 1")
        if epoch.min() < 0 or epoch.max() >= len(self.epochs):
            raise ValueError(f"epoch must index the {len(self.epochs)} epochs")
        n_labels = self.epochs[0].n_labels
        if pref.min() < 0 or pref.max() >= n_labels:
            raise ValueError(f"preferred must hold labels in 0..{n_labels - 1}")
        probs = np.stack([e.label_probs for e in self.epochs])  # (E, K, F)
        psi = probs[epoch, :, pref]  # (T+1, K)
        for name, arr in (("epoch", epoch), ("preferred", pref), ("_psi", psi)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @classmethod
    def constant(cls, sites: Scenario, horizon: int) -> Timeline:
        """The paper's study: the same sites and preferred label at every step."""
        return cls(
            (sites,),
            np.zeros(horizon + 1, dtype=np.int64),
            np.full(horizon + 1, sites.preferred_label, dtype=np.int64),
        )

    @property
    def horizon(self) -> int:
        return int(self.epoch.shape[0] - 1)

    @property
    def sites(self) -> Scenario:
        """The sites of step 1."""
        return self.epochs[int(self.epoch[1])]

    @property
    def is_constant(self) -> bool:
        """One epoch and one preferred label throughout."""
        return len(self.epochs) == 1 and bool(np.all(self.preferred == self.preferred[0]))

    def psi(self) -> FloatArray:
        r""":math:`\psi_k(t)` for t = 0..T, shape (T+1, K)."""
        return self._psi

    def label_probs(self, t: int) -> FloatArray:
        """The true label distribution of every site at step t, shape (K, F)."""
        return self.epochs[int(self.epoch[t])].label_probs

    def changes(self) -> list[int]:
        """Steps 2..T at which the preference or the sites change."""
        e, p = self.epoch, self.preferred
        return [t for t in range(2, self.horizon + 1) if e[t] != e[t - 1] or p[t] != p[t - 1]]


def make_timeline(
    spec: ScenarioSpec, sites: Scenario, horizon: int, rng: np.random.Generator
) -> Timeline:
    """The timeline of ``spec`` starting from ``sites`` (drawn for step 1); ``rng`` draws the
    redraws, hazards and drift only (so the static study's random streams are untouched)."""
    check_horizon(spec, horizon)
    pref = preference_steps(spec, horizon)
    switches = switch_steps(spec, horizon, rng)
    k, c, f = sites.theta.shape
    epochs = [sites]
    epoch = np.zeros(horizon + 1, dtype=np.int64)
    theta = np.asarray(sites.theta)
    for t in range(2, horizon + 1):
        changed = False
        if t in switches:
            theta = rng.uniform(spec.theta_low, spec.theta_high, size=(k, c, f))
            changed = True
        if spec.site_drift > 0:
            theta = theta + spec.site_drift * rng.standard_normal((k, c, f))
            changed = True
        if changed:
            epochs.append(Scenario(theta, sites.x_common, sites.x_site, sites.preferred_label))
        epoch[t] = len(epochs) - 1
    return Timeline(tuple(epochs), epoch, pref)


__all__ = [
    "Timeline",
    "check_dynamics",
    "check_horizon",
    "dynamics_rng",
    "is_dynamic",
    "make_timeline",
    "preference_steps",
    "switch_steps",
]
