"""Fixtures of the service tests: a throwaway PostgreSQL server, databases, a live server.

PostgreSQL: the Debian package's binaries (``/usr/lib/postgresql/*/bin``); ``initdb`` refuses
to run as root, so as root the cluster is created and run by the ``postgres`` user in a
directory it owns. Where PostgreSQL is missing the PostgreSQL cases are skipped, except in CI
(``CI=true`` or ``OACMAB_SERVICE_REQUIRED=1``), where that is a failure.
"""

from __future__ import annotations

import contextlib
import glob
import io
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest

from oacmab.service.__main__ import main
from oacmab.service.mission import load_mission
from oacmab.service.store import Store

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "mission.toml"


def required() -> bool:
    """In CI (``CI=true``, or ``.ci/run``'s ``OACMAB_SERVICE_REQUIRED=1``) nothing is skipped."""
    return os.environ.get("CI") == "true" or os.environ.get("OACMAB_SERVICE_REQUIRED") == "1"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _pg_bin() -> Path | None:
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
    if found:
        return Path(found[-1]).parent
    initdb = shutil.which("initdb")
    return Path(initdb).parent if initdb else None


@pytest.fixture(scope="session")
def pg_server() -> Iterator[str]:
    """A fresh PostgreSQL cluster on a free port; yields its admin URL prefix."""
    bindir = _pg_bin()
    if bindir is None:
        if required():
            pytest.fail("PostgreSQL is not installed (CI must install the postgresql package)")
        pytest.skip("PostgreSQL is not installed")
    root = os.geteuid() == 0
    tmp = Path(tempfile.mkdtemp(prefix="oacmab-pg-"))
    data = tmp / "data"
    run: list[str] = []
    if root:
        shutil.chown(tmp, "postgres", "postgres")
        run = ["runuser", "-u", "postgres", "--"]
    port = free_port()
    subprocess.run(
        [
            *run,
            str(bindir / "initdb"),
            "-D",
            str(data),
            "-U",
            "postgres",
            "-A",
            "trust",
            "--no-sync",
            "-E",
            "UTF8",
        ],
        check=True,
        capture_output=True,
    )
    subprocess.run(
        [
            *run,
            str(bindir / "pg_ctl"),
            "-D",
            str(data),
            "-l",
            str(tmp / "log"),
            "-w",
            "-o",
            f"-p {port} -k {tmp} -c listen_addresses=127.0.0.1 -c fsync=off -c max_connections=100",
            "start",
        ],
        check=True,
        capture_output=True,
    )
    try:
        yield f"postgresql+psycopg://postgres@127.0.0.1:{port}"
    finally:
        subprocess.run(
            [*run, str(bindir / "pg_ctl"), "-D", str(data), "-m", "immediate", "stop"],
            capture_output=True,
        )
        shutil.rmtree(tmp, ignore_errors=True)


def new_pg_database(server: str) -> str:
    import psycopg

    name = "t_" + uuid.uuid4().hex[:10]
    plain = server.replace("postgresql+psycopg://", "postgresql://")
    with psycopg.connect(plain + "/postgres", autocommit=True) as conn:
        conn.execute(f"CREATE DATABASE {name}")
    return f"{server}/{name}"


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """An empty database of each kind."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'mission.db'}"
    return new_pg_database(request.getfixturevalue("pg_server"))


@dataclass
class Mission:
    url: str
    name: str
    tokens: dict[str, str]  # role -> token


def make_mission(url: str, path: Path = EXAMPLE) -> Mission:
    store = Store(url)
    spec = load_mission(path)
    store.create_mission(spec)
    tokens = {
        role: store.create_token(spec.name, role, f"{role}-1")
        for role in ("robot", "scientist", "viewer")
    }
    store.close()
    return Mission(url, spec.name, tokens)


@pytest.fixture
def mission(db_url: str) -> Mission:
    return make_mission(db_url)


class LiveServer:
    """``python -m oacmab.service serve`` as a child process on a free loopback port."""

    def __init__(self, db: str, log: Path, args: tuple[str, ...] = ()) -> None:
        self.db, self.log, self.args = db, log, args
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
        with open(self.log, "ab") as fh:
            self.proc = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "oacmab.service",
                    "serve",
                    "--db",
                    self.db,
                    "--port",
                    str(self.port),
                    *self.args,
                ],
                stdout=fh,
                stderr=subprocess.STDOUT,
                env=env,
            )
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited: {self.log.read_text()}")
            try:
                if httpx.get(self.url + "/api/health", timeout=1).status_code == 200:
                    return
            except httpx.TransportError:
                time.sleep(0.1)
        raise RuntimeError("server did not start")

    def kill(self) -> None:
        assert self.proc is not None
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)


@pytest.fixture
def live(mission: Mission, tmp_path: Path) -> Iterator[tuple[LiveServer, Mission]]:
    server = LiveServer(mission.url, tmp_path / "server.log")
    server.start()
    try:
        yield server, mission
    finally:
        server.stop()


@dataclass
class Result:
    returncode: int
    stdout: str
    stderr: str


def cli(*args: str) -> Result:
    """``oacmab ARGS`` in this process (the parser of :func:`oacmab.service.commands.register`)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(list(args))
    return Result(code, out.getvalue(), err.getvalue())
