"""Where runs execute: in this process, in local worker processes, or on a Dask cluster.

An executor is a context manager with one method, ``imap_unordered(fn, items)``, yielding
``(item, fn(item))`` as results finish (in any order) and keeping only a bounded number of
items in flight, so a killed sweep loses at most those. ``fn`` and the items must pickle
(top-level functions and frozen dataclasses). A failing item raises :class:`TaskError`.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from itertools import islice
from types import TracebackType
from typing import Any, Protocol, TypeVar

from ..errors import UserError

T = TypeVar("T")
R = TypeVar("R")

#: Thread pools of the numerical libraries, pinned to one thread in worker processes: every
#: worker runs single-threaded code on small matrices, so more threads only oversubscribe cores.
THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


class ExecutorError(UserError):
    """An executor cannot start (e.g. no Dask scheduler at the address); one line."""


class TaskError(Exception):
    """The task ``item`` raised ``error`` (its traceback: ``error.__traceback__``)."""

    def __init__(self, item: Any, error: BaseException) -> None:
        super().__init__(f"{type(error).__name__}: {error}")
        self.item = item
        self.error = error


class Executor(Protocol):
    """What the sweep needs from an executor."""

    name: str

    def __enter__(self) -> Executor: ...

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...

    def imap_unordered(self, fn: Callable[[T], R], items: Iterable[T]) -> Iterator[tuple[T, R]]:
        """``(item, fn(item))`` as each finishes."""
        ...


def default_workers() -> int:
    """The number of cores this process may use (affinity-aware ``os.cpu_count()``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


class InProcessExecutor:
    """Runs every item in this process, one after the other (``--workers 1``)."""

    name = "in-process"

    def __enter__(self) -> InProcessExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def imap_unordered(self, fn: Callable[[T], R], items: Iterable[T]) -> Iterator[tuple[T, R]]:
        for item in items:
            try:
                result = fn(item)
            except Exception as exc:
                raise TaskError(item, exc) from exc
            yield item, result


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """Ignore SIGINT for the duration (main thread only; elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _watch_parent(parent_pid: int, interval: float) -> None:
    while True:
        time.sleep(interval)
        if os.getppid() != parent_pid:
            os._exit(1)


def _init_worker(parent_pid: int) -> None:
    """Worker start-up: leave Ctrl-C to the parent, exit when the parent dies (even SIGKILL)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    watcher = threading.Thread(target=_watch_parent, args=(parent_pid, 0.5), daemon=True)
    watcher.start()
    import oacmab.sim  # noqa: F401  - pay the import (and compile-cache load) once per worker


class LocalExecutor:
    """``workers`` local processes (``concurrent.futures.ProcessPoolExecutor``, 'spawn').

    Workers ignore SIGINT and exit on their own when the parent process dies, so a killed sweep
    leaves no orphans behind. Library thread pools are pinned to one thread per worker unless
    the environment already sets them.
    """

    name = "local"

    def __init__(self, workers: int, start_method: str = "spawn") -> None:
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = workers
        self.start_method = start_method
        self._pool: cf.ProcessPoolExecutor | None = None
        self._before: set[multiprocessing.process.BaseProcess] = set()
        self._saved_env: dict[str, str | None] = {}

    def __enter__(self) -> LocalExecutor:
        for var in THREAD_ENV:
            self._saved_env[var] = os.environ.get(var)
            os.environ.setdefault(var, "1")
        self._pool = cf.ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=multiprocessing.get_context(self.start_method),
            initializer=_init_worker,
            initargs=(os.getpid(),),
        )
        # Start every worker now, with SIGINT ignored: a child inherits that disposition from
        # its first instruction, so a Ctrl-C while it is still importing cannot hit it (the
        # initializer keeps it ignored). Each submit spawns one process while none is idle.
        # The worker processes are the children that appear from now on (public API:
        # multiprocessing.active_children), stopped at once on an interrupt.
        self._before = set(multiprocessing.active_children())
        with _sigint_ignored():
            for _ in range(self.workers):
                self._pool.submit(os.getpid)
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        pool, self._pool = self._pool, None
        if pool is not None:
            if exc_type is None:
                pool.shutdown(wait=True)
            else:
                # Interrupted or failed: stop at once. Cancel what has not started, terminate
                # the workers and reap them; the second shutdown then joins the pool's manager
                # thread, which winds down once it sees its workers gone (else its teardown
                # races the interpreter's exit hook).
                workers = [p for p in multiprocessing.active_children() if p not in self._before]
                pool.shutdown(wait=False, cancel_futures=True)
                for proc in workers:
                    proc.terminate()
                for proc in workers:
                    proc.join(timeout=5)
                pool.shutdown(wait=True)
        self._before = set()
        for var, value in self._saved_env.items():
            if value is None:
                os.environ.pop(var, None)
            else:
                os.environ[var] = value
        self._saved_env = {}

    def imap_unordered(self, fn: Callable[[T], R], items: Iterable[T]) -> Iterator[tuple[T, R]]:
        if self._pool is None:
            raise RuntimeError("LocalExecutor must be used as a context manager")
        pool = self._pool
        yield from _bounded(lambda item: pool.submit(fn, item), items, 2 * self.workers)


def _bounded(
    submit: Callable[[T], cf.Future[R]], items: Iterable[T], limit: int
) -> Iterator[tuple[T, R]]:
    """Keep at most ``limit`` futures in flight; refill before yielding each result."""
    source = iter(items)
    pending: dict[cf.Future[R], T] = {}
    try:
        for item in islice(source, limit):
            pending[submit(item)] = item
        while pending:
            done, _ = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
            for future in done:
                item = pending.pop(future)
                try:
                    result = future.result()
                except Exception as exc:
                    raise TaskError(item, exc) from exc
                for nxt in islice(source, 1):
                    pending[submit(nxt)] = nxt
                yield item, result
    finally:
        for future in pending:
            future.cancel()


class DaskExecutor:
    """A Dask distributed cluster: ``scheduler`` address, or a new ``LocalCluster``.

    Without an address it starts ``LocalCluster(n_workers=workers, threads_per_worker=1,
    processes=True)`` and closes it afterwards. With one, the cluster's workers must be able to
    import ``oacmab`` (install the same version there).
    """

    name = "dask"

    def __init__(self, scheduler: str | None = None, workers: int | None = None) -> None:
        self.scheduler = scheduler
        self.workers = workers or default_workers()
        self._client: Any = None
        self._cluster: Any = None

    def __enter__(self) -> DaskExecutor:
        try:
            from distributed import Client, LocalCluster
        except ImportError:  # pragma: no cover - dask is a dependency
            raise ExecutorError(
                "the dask executor needs dask.distributed: pip install 'dask[distributed]'"
            ) from None
        import logging

        if self.scheduler is None:
            self._cluster = LocalCluster(
                n_workers=self.workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                silence_logs=logging.ERROR,
            )
            self._client = Client(self._cluster)
        else:
            try:
                self._client = Client(self.scheduler, timeout=10)
            except (OSError, TimeoutError, ValueError) as exc:
                raise ExecutorError(
                    f"cannot connect to the Dask scheduler at {self.scheduler!r}: {exc}"
                ) from None
        return self

    def __exit__(self, *exc: object) -> None:
        client, self._client = self._client, None
        cluster, self._cluster = self._cluster, None
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()

    def _slots(self) -> int:
        try:
            return max(1, sum(self._client.nthreads().values()))
        except Exception:  # pragma: no cover - scheduler hiccup
            return self.workers

    def imap_unordered(self, fn: Callable[[T], R], items: Iterable[T]) -> Iterator[tuple[T, R]]:
        if self._client is None:
            raise RuntimeError("DaskExecutor must be used as a context manager")
        from distributed import as_completed

        client = self._client
        source = iter(items)
        pending: dict[Any, T] = {}
        completed = as_completed()

        def submit(item: T) -> None:
            future = client.submit(fn, item, pure=False)
            pending[future] = item
            completed.add(future)

        try:
            for item in islice(source, 2 * self._slots()):
                submit(item)
            for future in completed:
                item = pending.pop(future)
                try:
                    result = future.result()
                except Exception as exc:
                    raise TaskError(item, exc) from exc
                future.release()
                for nxt in islice(source, 1):
                    submit(nxt)
                yield item, result
        finally:
            for future in pending:
                future.cancel()


def make_executor(kind: str, workers: int | None = None, scheduler: str | None = None) -> Executor:
    """``'local'`` (in-process when ``workers == 1``) or ``'dask'``."""
    if kind == "local":
        if scheduler is not None:
            raise ExecutorError("--scheduler needs --executor dask")
        n = workers or default_workers()
        return InProcessExecutor() if n == 1 else LocalExecutor(n)
    if kind == "dask":
        return DaskExecutor(scheduler, workers)
    raise ExecutorError(f"executor = {kind!r}: must be 'local' or 'dask'")
