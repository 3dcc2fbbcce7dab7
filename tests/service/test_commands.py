"""The mission commands (create, token, replay, export) and the mission file's validation."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from fastapi.testclient import TestClient

from oacmab.errors import ConfigError, UserError
from oacmab.service.app import create_app
from oacmab.service.db import head_revision, schema_revision
from oacmab.service.mission import parse_mission
from oacmab.service.models import Base
from oacmab.service.store import Store
from oacmab.service.tokens import hash_token

from .conftest import EXAMPLE, Mission, cli


def test_create_token_replay_export(db_url: str, tmp_path: Path) -> None:
    made = cli("mission", "create", str(EXAMPLE), "--db", db_url)
    assert made.returncode == 0, made.stderr
    again = cli("mission", "create", str(EXAMPLE), "--db", db_url)
    assert again.returncode == 2 and again.stderr.startswith("oacmab: error: ")
    assert "already exists" in again.stderr
    tok = cli(
        "mission", "token", "europa-demo", "--role", "scientist", "--user", "ana", "--db", db_url
    )
    assert tok.returncode == 0, tok.stderr
    token = tok.stdout.strip().splitlines()[-1]  # printed once, as the last line
    store = Store(db_url)
    assert schema_revision(store.engine) == head_revision()
    p = store.authenticate(token)
    assert p is not None and (p.role, p.user) == ("scientist", "ana")
    with store.engine.connect() as conn:  # only the hash is stored
        stored = [r[0] for r in conn.exec_driver_sql("SELECT token_hash FROM tokens")]
    assert stored == [hash_token(token)] and token not in stored
    with TestClient(create_app(store)) as c:
        for i in range(3):
            r = c.post(
                "/api/missions/europa-demo/reports",
                json={"site": i, "label": 1},
                headers={"Authorization": f"Bearer {token}", "Idempotency-Key": str(i)},
            )
            assert r.status_code == 201
    rep = cli("mission", "replay", "europa-demo", "--db", db_url)
    assert rep.returncode == 0 and "3 events" in rep.stdout
    out = cli("mission", "export", "europa-demo", "--db", db_url, "--out", str(tmp_path / "x"))
    assert out.returncode == 0, out.stderr
    table = pq.read_table(tmp_path / "x" / "events.parquet").to_pandas()
    assert table["event_id"].tolist() == [1, 2, 3]
    assert table["user"].tolist() == ["ana"] * 3 and table["gamma1"].between(0, 1).all()
    # tampering with the log is caught by replay
    with store.engine.begin() as conn:
        conn.exec_driver_sql("UPDATE events SET label = 2 WHERE seq = 2")
    bad = cli("mission", "replay", "europa-demo", "--db", db_url)
    assert bad.returncode == 1 and "event 2" in bad.stderr
    store.close()


def test_command_mistakes_exit_2(tmp_path: Path) -> None:
    db = f"sqlite:///{tmp_path / 'm.db'}"
    cases = [
        ["mission", "replay", "x", "--db", db],  # no such file
        ["mission", "create", str(tmp_path / "none.toml"), "--db", db],
        ["mission", "create", str(EXAMPLE), "--db", "mysql://x/y"],
        ["mission", "create", str(EXAMPLE), "--db", "nonsense"],
    ]
    for args in cases:
        r = cli(*args)
        assert r.returncode == 2, (args, r.stderr)
        assert r.stderr.startswith("oacmab: error: ") and len(r.stderr.strip().splitlines()) == 1
    assert cli("mission", "create", str(EXAMPLE), "--db", db).returncode == 0
    r = cli("mission", "token", "nope", "--role", "robot", "--user", "x", "--db", db)
    assert r.returncode == 2 and "no mission 'nope'" in r.stderr


def _example() -> dict[str, object]:
    return tomllib.loads(EXAMPLE.read_text())


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        ({"name": "bad name!"}, "name"),
        ({"labels": ["a"]}, "labels"),
        ({"labels": ["a", "a", "b", "c"]}, "labels"),
        ({"preferred_label": "gold"}, "preferred_label"),
        ({"preferred_label": 9}, "preferred_label"),
        ({"x_common": [1.0, 0.0]}, "sites[0].x"),
        ({"prior": {"mean": 0.5, "cov_scale": -1}}, "prior.cov_scale"),
        ({"fusion": {"name": "psda", "fp_rate": 1.5}}, "fusion.fp_rate"),
        ({"policy": {"name": "magic"}}, "policy.name"),
        ({"policy": {"name": "ucb", "params": {"c": -1.0}}}, "policy.params"),
        ({"colour": "red"}, "colour"),
        ({"reduction": {"name": "runnalls", "max_components": 0}}, "reduction.max_components"),
    ],
)
def test_mission_file_errors_name_the_field(edit: dict[str, object], field: str) -> None:
    data = {**_example(), **edit}
    with pytest.raises(ConfigError, match="mission: " + re.escape(field) + ": "):
        parse_mission(data)


def test_example_mission() -> None:
    spec = parse_mission(_example())
    assert (spec.name, spec.n_sites, spec.n_context, spec.n_labels) == ("europa-demo", 5, 3, 4)


def test_migrations_match_the_models(mission: Mission) -> None:
    store = Store(mission.url)
    with store.engine.connect() as conn:
        diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
    assert diff == []
    store.close()


def test_serve_http_and_loop_choices(monkeypatch: pytest.MonkeyPatch) -> None:
    """``oacmab serve --http/--loop``: auto takes the fast one when installed, else the
    pure-Python one; an explicit fast one that is not installed names the option."""
    from oacmab.service import commands

    monkeypatch.setattr(commands, "_installed", lambda module: False)
    assert commands._http_loop("auto", "auto") == ("h11", "asyncio")
    with pytest.raises(UserError, match="--http httptools: the httptools package"):
        commands._http_loop("httptools", "auto")
    with pytest.raises(UserError, match="--loop uvloop: the uvloop package"):
        commands._http_loop("h11", "uvloop")
    with pytest.raises(UserError, match="--http must be one of auto, h11, httptools"):
        commands._http_loop("fast", "auto")
    monkeypatch.setattr(commands, "_installed", lambda module: True)
    assert commands._http_loop("auto", "auto") == ("httptools", "uvloop")
    assert commands._http_loop("h11", "asyncio") == ("h11", "asyncio")
