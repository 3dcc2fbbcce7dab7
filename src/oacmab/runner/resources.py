"""A sweep's peak memory, estimated before it starts, and the limit it must stay under.

The estimate is simple and on the high side; it counts, per worker process, the interpreter
with its imports and working memory, every agent's K beliefs at twice its reducer's
``max_components`` mixands (PSDA doubles a belief before it is reduced; one mixand where the
agent's beliefs stay single Gaussians, as :meth:`oacmab.sim.AgentSpec.keeps_one_gaussian`
says) of two d x d matrices each (d = C F: the covariance and its factor), and
the per-run tables (horizon x agents steps rows, as many reports rows at most) in their pandas
and Arrow copies; in the main process the tables of the runs in
flight (2 per worker slot). It does not grow with ``runs``: tasks are generated lazily. With
batches of B runs simulated in lockstep (``oacmab.runner.batch``) a worker holds the beliefs and
tables of its B runs at once, and a finished batch reaches the main process as B runs' tables:
both terms are multiplied by B.

Measured (one run of 'aif/psda' and 'ts/psda', K = 5, F = 4, T = 40, in-process; peak RSS
against the estimate): C = 3: 301 MiB vs 321 MiB; C = 60: 309 MiB vs 498 MiB; C = 200: 396 MiB
vs 2.2 GiB (short runs fill few mixands; long ones approach the bound). One worker's
batch of 100 asymptotic runs (T = 1000, one mixand per site): 351 to 378 MiB against 551 MiB;
of 50 human-benefit runs (K = 5, F = 4, 10 agents, FP = 0): 270 MiB against 384 MiB.
"""

from __future__ import annotations

import os
import re
from typing import TYPE_CHECKING, Any

from ..errors import UserError

if TYPE_CHECKING:  # pragma: no cover - typing only
    from oacmab.sim import ScenarioPlan

#: Resident size of one Python process with numpy, scipy, numba (compiled kernels), pandas and
#: pyarrow imported, plus its working memory: 248 MiB after the imports and 301 MiB at the end
#: of one small run, measured on Linux; rounded up.
PROCESS_BYTES = 320 * 2**20
#: Bytes per row of a results table (about 17 columns, strings included), counted 3 times
#: (the simulator's frame, the Arrow table, Parquet encoding buffers).
ROW_BYTES = 3 * 200
#: Covariance-sized arrays per mixand: the covariance and its factor (the Laplace solver works
#: in the F-dimensional logit space, so its workspace is small).
MATRICES_PER_MIXAND = 2
#: Arrays of n x F draws a VB-IS logit problem of n draws per stage holds at once: its noise
#: (3), the VB stage's and the IS stage's working arrays (the IS stage works on 2n draws);
#: the peak of tracemalloc over one update (noise included) is 16.4 to 17.7 of them (8
#: problems, F = 3, 4, 6, n = 2048), rounded up.
VBIS_ARRAYS_PER_PROBLEM = 20
#: The most a mission of the mission service may hold in beliefs (:func:`belief_bytes` of its
#: sites, labels, context size and reducer), so that one mission file cannot exhaust the memory
#: of the server that serves it beside the others.
MISSION_MEMORY_MAX = 256 * 2**20
#: The default limit: this fraction of the machine's physical memory.
DEFAULT_MEMORY_FRACTION = 0.5


class MemoryLimitError(UserError):
    """A sweep whose estimated peak memory is above the limit; one line."""


def belief_bytes(n_sites: int, n_context: int, n_labels: int, max_components: int | None) -> int:
    """Bytes of the K = ``n_sites`` beliefs of one agent: at most twice ``max_components``
    mixands each (PSDA doubles a belief before it is reduced; None: one mixand, beliefs that
    stay single Gaussians) of :data:`MATRICES_PER_MIXAND` d x d matrices (d = C F) and a few
    d-vectors."""
    d = n_context * n_labels
    mixands = 1 if max_components is None else 2 * max_components
    return n_sites * mixands * (MATRICES_PER_MIXAND * d * d + 4 * d) * 8


def vbis_bytes(n_labels: int, max_components: int | None, n_samples: int | None) -> int:
    """Peak working bytes of one VB-IS belief update (0 under Laplace: ``n_samples`` None): up
    to ``max_components`` mixands (None: one) times F - 1 logit problems each (a negative
    report naming one label: a problem per label it does not name), each holding
    :data:`VBIS_ARRAYS_PER_PROBLEM` arrays of ``n_samples`` x F float64 at once. A shared
    belief (``belief.sharing``) changes neither this nor :func:`belief_bytes`: the batch core
    keeps the one mixture in every site's slot."""
    if n_samples is None:
        return 0
    problems = (1 if max_components is None else max_components) * max(n_labels - 1, 1)
    return problems * VBIS_ARRAYS_PER_PROBLEM * n_samples * n_labels * 8


def run_bytes(plan: ScenarioPlan, horizon: int) -> tuple[int, int]:
    """(worker bytes, table bytes) of one run of scenario ``plan``."""
    scenario = plan.scenario
    beliefs = 0
    for agent in plan.agents:
        one = agent.keeps_one_gaussian(plan.channel)
        m = None if one else agent.reducer.max_components
        beliefs += belief_bytes(scenario.n_sites, scenario.n_context, scenario.n_labels, m)
        if agent.belief.update == "vbis":
            beliefs += vbis_bytes(scenario.n_labels, m, agent.belief.vbis_samples)
    rows = 2 * horizon * len(plan.agents)  # steps plus at most as many reports
    tables = rows * ROW_BYTES
    return beliefs + tables, tables


def estimate_peak_memory(config: Any, workers: int, batch: int = 1) -> int:
    """Estimated peak resident bytes of a sweep of ``config`` on ``workers`` processes, each
    task a batch of up to ``batch`` runs of one scenario."""
    runs = max(1, min(int(batch), int(config.runs)))
    worst_worker = 0
    worst_tables = 0
    for s in range(len(config.scenarios)):
        worker, tables = run_bytes(config.plan(s), int(config.horizon))
        worst_worker = max(worst_worker, runs * worker)
        worst_tables = max(worst_tables, runs * tables)
    in_flight = 2 * workers
    main = PROCESS_BYTES + in_flight * worst_tables
    if workers <= 1:  # in-process: one process does both
        return main + worst_worker
    return main + workers * (PROCESS_BYTES + worst_worker)


def physical_memory() -> int | None:
    """Total physical memory in bytes (``os.sysconf``), or None where unknown."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, ValueError, OSError):  # pragma: no cover - not POSIX
        return None


def default_memory_limit() -> int | None:
    """:data:`DEFAULT_MEMORY_FRACTION` of the physical memory (None where unknown)."""
    total = physical_memory()
    return None if total is None else int(total * DEFAULT_MEMORY_FRACTION)


_UNITS = {"": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}


def parse_memory(text: str) -> int | None:
    """``'8G'``, ``'500M'``, ``'123456'`` (bytes), ``'40%'`` (of physical memory) or
    ``'none'`` (no limit) -> bytes or None."""
    raw = text.strip().upper()
    if raw == "NONE":
        return None
    match = re.fullmatch(r"(\d+(?:\.\d+)?)\s*(%|[KMGT]?)I?B?", raw)
    if match is None:
        raise ValueError(
            f"--max-memory {text!r}: must be bytes with an optional unit (e.g. 8G, 500M), "
            "a percentage of the machine's memory (e.g. 40%), or 'none'"
        )
    number, unit = float(match[1]), match[2]
    if unit == "%":
        total = physical_memory()
        if total is None:  # pragma: no cover - not POSIX
            raise ValueError("--max-memory as a percentage needs os.sysconf (POSIX)")
        return int(total * number / 100)
    return int(number * _UNITS[unit])


def format_bytes(n: float) -> str:
    """``1.5 GiB`` and the like."""
    for unit in ("B", "KiB", "MiB", "GiB"):
        if abs(n) < 1024:
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"


def check_memory(config: Any, workers: int, limit: int | None, batch: int = 1) -> int:
    """Raise :class:`MemoryLimitError` if the estimate is above ``limit``; return it."""
    estimate = estimate_peak_memory(config, workers, batch)
    if limit is not None and estimate > limit:
        smaller = "smaller batches (--batch-size), " if batch > 1 else ""
        raise MemoryLimitError(
            f"this sweep needs an estimated {format_bytes(estimate)} of memory on {workers} "
            f"worker(s), above the limit of {format_bytes(limit)}; use fewer workers (--workers), "
            f"{smaller}a smaller n_context / n_labels / max_components, or raise --max-memory"
        )
    return estimate


__all__ = [
    "DEFAULT_MEMORY_FRACTION",
    "MISSION_MEMORY_MAX",
    "MemoryLimitError",
    "belief_bytes",
    "check_memory",
    "default_memory_limit",
    "estimate_peak_memory",
    "format_bytes",
    "parse_memory",
    "physical_memory",
]
