"""A throwaway PostgreSQL cluster: ``initdb`` and ``pg_ctl`` in a temporary directory.

For the service's tests and benchmarks, which run against a real server (no mocks).

Needs, on the machine: PostgreSQL's server binaries ``initdb`` and ``pg_ctl``, found by
:func:`find_bindir`: the newest of Debian's ``/usr/lib/postgresql/*/bin`` (the ``postgresql``
package; they are not on ``PATH`` there), otherwise the directory of an ``initdb`` on ``PATH``;
and psycopg (the ``serve`` extra) for :func:`create_database`. ``initdb`` refuses to run as
root, so as root the temporary directory is given to the ``postgres`` user (which the Debian
package creates) and ``initdb`` and ``pg_ctl`` run as that user through ``runuser``.

Guarantees: the server listens on 127.0.0.1 only, on a free port, with its Unix socket in the
temporary directory, trusting the ``postgres`` user without a password; on leaving
:func:`cluster`, normally or by an exception (also when ``initdb`` or the start fails), the
server is stopped and the directory removed. This module imports only the standard library
(psycopg on the first :func:`create_database`).
"""

from __future__ import annotations

import contextlib
import glob
import os
import re
import shutil
import socket
import subprocess
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

__all__ = ["Cluster", "cluster", "create_database", "find_bindir"]


def find_bindir() -> Path | None:
    """The directory of ``initdb`` and ``pg_ctl``: the newest ``/usr/lib/postgresql/*/bin``
    (Debian), else that of an ``initdb`` on ``PATH``; None when neither exists."""
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
    if found:
        return Path(found[-1]).parent
    initdb = shutil.which("initdb")
    return Path(initdb).parent if initdb else None


@dataclass(frozen=True)
class Cluster:
    """A running throwaway cluster (see :func:`cluster`)."""

    port: int
    directory: Path  #: the temporary directory: ``data``, ``log`` and the Unix socket

    @property
    def url(self) -> str:
        """The server's SQLAlchemy URL without a database: append ``/NAME``."""
        return f"postgresql+psycopg://postgres@127.0.0.1:{self.port}"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _run(cmd: list[str], log: Path) -> None:
    try:
        subprocess.run(cmd, check=True, capture_output=True, text=True)
    except subprocess.CalledProcessError as exc:
        tail = log.read_text(errors="replace")[-2000:] if log.exists() else ""
        raise RuntimeError(
            f"{' '.join(cmd)} exited with {exc.returncode}: {exc.stderr.strip()}"
            + (f"\nserver log:\n{tail}" if tail else "")
        ) from exc


@contextlib.contextmanager
def cluster(
    *,
    durable: bool = True,
    prefix: str = "oacmab-pg-",
    max_connections: int = 100,
    bindir: Path | None = None,
) -> Iterator[Cluster]:
    """A fresh cluster (user ``postgres``, encoding UTF8) on a free loopback port.

    ``durable``: True keeps PostgreSQL's defaults (fsync on, synchronous_commit on) and stops
    the server with ``-m fast`` (a checkpoint); False is for tests: ``initdb --no-sync``,
    ``fsync=off``, and ``-m immediate`` (no checkpoint: the data is thrown away anyway).
    ``prefix``: of the temporary directory's name. ``bindir``: where ``initdb`` and
    ``pg_ctl`` are (default :func:`find_bindir`; a RuntimeError when there are none).
    """
    if max_connections < 1:
        raise ValueError(f"max_connections: at least 1, got {max_connections}")
    if bindir is None:
        bindir = find_bindir()
    if bindir is None:
        raise RuntimeError(
            "PostgreSQL's initdb is neither under /usr/lib/postgresql/*/bin nor on PATH "
            "(Debian: apt-get install postgresql)"
        )
    tmp = Path(tempfile.mkdtemp(prefix=prefix))
    data, log = tmp / "data", tmp / "log"
    run: list[str] = []
    try:
        if os.geteuid() == 0:  # initdb refuses root: the cluster belongs to the postgres user
            shutil.chown(tmp, "postgres", "postgres")
            run = ["runuser", "-u", "postgres", "--"]
        port = _free_port()
        initdb = [str(bindir / "initdb"), "-D", str(data), "-U", "postgres", "-A", "trust"]
        _run([*run, *initdb, *([] if durable else ["--no-sync"]), "-E", "UTF8"], log)
        opts = f"-p {port} -k {tmp} -c listen_addresses=127.0.0.1"
        opts += f" -c max_connections={max_connections}" + ("" if durable else " -c fsync=off")
        pg_ctl = [str(bindir / "pg_ctl"), "-D", str(data), "-l", str(log), "-w"]
        try:
            _run([*run, *pg_ctl, "-o", opts, "start"], log)
            yield Cluster(port, tmp)
        finally:  # also after a failed start: pg_ctl -w may give up on a server still starting
            mode = "fast" if durable else "immediate"
            subprocess.run(
                [*run, str(bindir / "pg_ctl"), "-D", str(data), "-m", mode, "stop"],
                capture_output=True,
            )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


_NAME = re.compile(r"[a-z_][a-z0-9_]{0,62}")


def create_database(server: str, name: str) -> str:
    """Create the empty database ``name`` on ``server`` (a :attr:`Cluster.url`); its URL."""
    if not _NAME.fullmatch(name):
        raise ValueError(
            f"name: lower-case letters, digits and _, the first not a digit; got {name!r}"
        )
    import psycopg

    plain = server.replace("postgresql+psycopg://", "postgresql://", 1)
    with psycopg.connect(f"{plain}/postgres", autocommit=True) as conn:
        conn.execute(f"CREATE DATABASE {name}")
    return f"{server}/{name}"
