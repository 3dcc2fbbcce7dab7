"""Optional timing spans of the server (``OACMAB_SERVICE_SPANS=FILE``), off by default.

With spans on, the server appends one JSON line per request (``"kind": "request"``, from the
app) and per group commit (``"kind": "batch"``, from the store) to FILE, and times the
mission's reducer; ``benchmarks/service.py --profile`` summarises them.
"""

from __future__ import annotations

import json
import os
import threading
import time
from typing import Any

from .engine import MissionState
from .mission import MissionSpec

__all__ = ["SPANS", "Lap", "Spans", "initial_state"]


class Spans:
    """The spans file (None: spans off) and the reducer time of each thread."""

    def __init__(self, path: str | None) -> None:
        self.enabled = bool(path)
        self._fh = open(path, "a", buffering=1, encoding="utf-8") if path else None
        self._lock = threading.Lock()
        self.local = threading.local()

    @classmethod
    def from_env(cls) -> Spans:
        return cls(os.environ.get("OACMAB_SERVICE_SPANS") or None)

    def emit(self, record: dict[str, Any]) -> None:
        if self._fh is not None:
            line = json.dumps(record)
            with self._lock:
                self._fh.write(line + "\n")

    def reduction_time(self) -> float:
        """Seconds spent in the reducer by this thread so far (with spans on)."""
        return float(getattr(self.local, "reduce", 0.0))


SPANS = Spans.from_env()


class Lap:
    """A stopwatch of laps: :meth:`split` gives the seconds since the last lap and starts the
    next; :meth:`record` adds them to ``spans[name]``."""

    def __init__(self, spans: dict[str, Any]) -> None:
        self.spans = spans
        self.t = time.perf_counter()

    def split(self) -> float:
        now = time.perf_counter()
        elapsed, self.t = now - self.t, now
        return elapsed

    def record(self, name: str) -> None:
        self.spans[name] = self.spans.get(name, 0.0) + self.split()


class _TimedReducer:
    """The mission's reducer, timed (installed only with spans on)."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner

    def __getattr__(self, name: str) -> Any:
        if name == "inner":  # not set yet (copy, pickle)
            raise AttributeError(name)
        return getattr(self.inner, name)

    def reduce(self, mixture: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return self.inner.reduce(mixture)
        finally:
            loc = SPANS.local
            loc.reduce = getattr(loc, "reduce", 0.0) + time.perf_counter() - t0


def initial_state(spec: MissionSpec) -> MissionState:
    """The mission's state before its first event, as the server keeps it (its reducer
    timed when spans are on)."""
    state = MissionState.initial(spec)
    if SPANS.enabled:
        state.agent.reducer = _TimedReducer(state.agent.reducer)  # type: ignore[assignment]
    return state
