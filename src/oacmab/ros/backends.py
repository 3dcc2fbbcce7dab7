"""What the node does with a request, in its two modes (no rclpy here).

- :class:`Embedded`: the mission's :class:`~oacmab.agent.Agent`, built by
  :meth:`MissionSpec.make_agent <oacmab.service.mission.MissionSpec.make_agent>`, in the
  node; after every change of the beliefs it is saved atomically (:meth:`Agent.save
  <oacmab.agent.Agent.save>`) and a restarted node loads it back. The decision of step t
  (t = readings so far + 1) draws from ``default_rng([mission seed, t])``, as the mission
  service does, so asking again before the next reading (after a restart, say) gives the
  same site.
- :class:`Bridged`: an ``oacmab serve`` mission over HTTP with a robot token (the service's
  routes, :mod:`oacmab.service.app`); every request carries an Idempotency-Key and is retried
  on connection errors and 5xx answers under the same key, so a service restart loses
  nothing and counts nothing twice. The scientists report through the service (its web page).

A request the mission cannot take (a site out of range, an unknown label or reporter) raises
:class:`BadRequest` naming what is wrong; the node logs it and drops the message.
"""

from __future__ import annotations

import math
import uuid
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..agent import Agent
from ..errors import ConfigError, UserError
from ..service.engine import belief_summary, decide, decision_rng, warm_up
from ..service.mission import MissionSpec
from ..service.simulate import ApiClient

__all__ = ["Backend", "BadRequest", "Beliefs", "Bridged", "Decided", "Embedded"]

#: The probability of the credible interval of psi that the beliefs carry.
INTERVAL = 0.9


class BadRequest(ValueError):
    """A reading, report or request the mission cannot take (the message says why)."""


@dataclass(frozen=True)
class Decided:
    """A decision: step (1-based), site, and the policy's scores, shape (K,)."""

    step: int
    site: int
    scores: np.ndarray


@dataclass(frozen=True)
class Beliefs:
    """psi per site: mean, low and high of its :data:`INTERVAL` credible interval, each (K,);
    ``n_readings``: the lander's readings so far."""

    n_readings: int
    mean: np.ndarray
    low: np.ndarray
    high: np.ndarray


class Backend(ABC):
    """The mission as the node sees it: names, and the four requests."""

    sites: list[str]
    labels: list[str]
    preferred_label: int
    policy: str
    reporters: list[str]
    takes_reports: bool

    def check(self, site: Any, label: Any) -> tuple[int, int]:
        """``(site, label)`` as ints, or :class:`BadRequest` saying which is out of range."""
        k, f = len(self.sites), len(self.labels)
        if not isinstance(site, int) or not 0 <= site < k:
            raise BadRequest(f"site must be in 0..{k - 1}, got {site!r}")
        if not isinstance(label, int) or not 0 <= label < f:
            raise BadRequest(f"label must be in 0..{f - 1}, got {label!r}")
        return site, label

    @abstractmethod
    def decide(self) -> Decided:
        """The next decision."""

    @abstractmethod
    def observe(self, site: int, label: int) -> int:
        """Apply the lander's reading; the number of readings so far."""

    @abstractmethod
    def report(self, site: int, label: int, reporter: str) -> float | None:
        """Fuse a scientist's report; its gamma1 (PSDA) or None."""

    @abstractmethod
    def beliefs(self) -> Beliefs:
        """psi per site now."""

    def changed(self) -> bool:
        """Whether the beliefs changed since the last :meth:`beliefs` by something the node
        did not do itself (scientists' reports at the service)."""
        return False

    @abstractmethod
    def close(self) -> None:
        """Release what the backend holds."""


class Embedded(Backend):
    """The agent of mission ``spec`` in the node, saved to and restored from ``state``."""

    takes_reports = True

    def __init__(self, spec: MissionSpec, state: Path) -> None:
        self.spec, self.state = spec, state
        self.sites = [s.name for s in spec.sites]
        self.labels = list(spec.labels)
        self.preferred_label = spec.preferred_index
        self.policy = spec.policy.name
        self.reporters = list(spec.reporters)
        fresh = spec.make_agent()
        if state.exists():
            try:
                agent = Agent.load(
                    state,
                    n_sites=fresh.n_sites,
                    n_context=fresh.contexts.shape[1],
                    n_labels=fresh.n_labels,
                )
            except ValueError as exc:
                raise ConfigError(str(exc)) from None
            if (
                not np.array_equal(agent.contexts, fresh.contexts)
                or set(agent.reporters) != set(fresh.reporters)
                or agent.model.belief != fresh.model.belief
            ):
                raise ConfigError(
                    f"{state}: written for another mission (other contexts, reporters or "
                    "belief settings)"
                )
            self.agent, self.restored = agent, True
        else:
            self.agent, self.restored = fresh, False
            self._save()  # a state file that cannot be written fails now, not mid-mission
        self._version = self.agent.n_steps
        warm_up()  # compile the kernels now, not in the first request

    def _save(self) -> None:
        self.agent.save(self.state)

    def decide(self) -> Decided:
        step = self.agent.n_steps + 1
        site, scores = decide(self.agent, decision_rng(self.spec.seed, step))
        return Decided(step, site, scores)

    def observe(self, site: int, label: int) -> int:
        self.agent.observe(site, label)
        self._changed()
        return self.agent.n_steps

    def report(self, site: int, label: int, reporter: str) -> float | None:
        if self.reporters and reporter not in self.reporters:
            raise BadRequest(
                f"reporter {reporter!r} is not declared; declared: {', '.join(self.reporters)}"
            )
        if not self.reporters and reporter:
            raise BadRequest(f"reporter {reporter!r}: this mission declares no reporters")
        info = self.agent.report(site, label, reporter=reporter or None)
        self._changed()
        return None if info.gamma1 is None else float(info.gamma1)

    def _changed(self) -> None:
        self._version += 1
        self._save()

    def close(self) -> None:
        """Nothing to release: every change is saved already."""

    def beliefs(self) -> Beliefs:
        a = self.agent
        mean, low, high, _ = belief_summary(
            a.beliefs, np.asarray(a.contexts), a.preferred_label, self.spec.seed, self._version
        )
        return Beliefs(a.n_steps, mean, low, high)


def _scores(values: list[Any]) -> np.ndarray:
    return np.array([math.nan if v is None else float(v) for v in values])


class Bridged(Backend):
    """Mission ``mission`` of the service at ``url``, with the robot token ``token``."""

    takes_reports = False

    def __init__(self, url: str, mission: str, token: str, retries: int) -> None:
        self.api = ApiClient(url, token, retries=retries)
        self.base = f"/api/missions/{mission}"
        try:
            info = self.api.request("GET", self.base)
        except UserError as exc:  # 401/403/404: a wrong token or mission name
            self.api.close()
            raise ConfigError(f"bridged mission {mission!r} at {url}: {exc}") from None
        self.sites = list(info["sites"])
        self.labels = list(info["labels"])
        self.preferred_label = int(info["preferred_label"])
        self.policy = str(info["policy"])
        self.reporters = list(info["reporters"])
        self.run = uuid.uuid4().hex[:12]  # the Idempotency-Keys of this node's requests
        self.n_requests = 0
        self.n_events = int(info["n_events"])

    def _key(self, kind: str) -> str:
        self.n_requests += 1
        return f"ros-{self.run}-{kind}{self.n_requests}"

    def decide(self) -> Decided:
        d = self.api.request("POST", f"{self.base}/decisions", key=self._key("d"))
        return Decided(int(d["step"]), int(d["site"]), _scores(d["scores"]))

    def observe(self, site: int, label: int) -> int:
        self.api.request(
            "POST",
            f"{self.base}/observations",
            {"site": site, "label": label},
            key=self._key("o"),
        )
        return self.beliefs().n_readings

    def report(self, site: int, label: int, reporter: str) -> float | None:
        raise BadRequest("bridged mode: the scientists report through the mission service")

    def beliefs(self) -> Beliefs:
        self.n_events = int(self.api.request("GET", self.base)["n_events"])
        rows = self.api.request("GET", f"{self.base}/sites")
        visits = sum(int(r["visits"]) for r in rows)
        return Beliefs(
            visits,
            np.array([r["psi_mean"] for r in rows], dtype=float),
            np.array([r["psi_low"] for r in rows], dtype=float),
            np.array([r["psi_high"] for r in rows], dtype=float),
        )

    def changed(self) -> bool:
        return int(self.api.request("GET", self.base)["n_events"]) != self.n_events

    def close(self) -> None:
        self.api.close()
