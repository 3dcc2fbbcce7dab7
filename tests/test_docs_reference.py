"""The generated reference pages (docs/_ext/oacmab_reference.py) cover the code they are
generated from: every command and option of the parser, every config field, every route of
the OpenAPI schema; and the reference pages include what is generated."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

from docs_helpers import page, reference_extension


def _walk(parser: argparse.ArgumentParser, path: str) -> list[tuple[str, argparse.ArgumentParser]]:
    out = [(path, parser)]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out += _walk(sub, f"{path} {name}")
    return out


@pytest.mark.parametrize(
    ("where", "generated"),
    [
        ("reference/cli.md", "cli.md"),
        ("reference/config.md", "config.md"),
        ("reference/http.md", "http.md"),
    ],
)
def test_the_reference_pages_include_the_generated_tables(where: str, generated: str) -> None:
    assert f"```{{include}} _generated/{generated}\n```" in page(where)


def test_the_cli_reference_has_every_command_and_option() -> None:
    from oacmab.cli import build_parser

    text = reference_extension().cli_markdown()
    commands = _walk(build_parser(), "oacmab")
    assert len(commands) >= 12  # run, summary, verify, reproduce, plot, mission (5), serve
    for path, parser in commands[1:]:
        assert f"`{path}`" in text, path
        heading = text.index(f"`{path}`")
        for action in parser._actions:
            for option in action.option_strings:
                if option not in ("-h", "--help"):
                    assert option in text[heading:], (path, option)


def test_the_config_reference_has_every_field() -> None:
    from oacmab.config import iter_fields

    text = reference_extension().config_markdown()
    rows = [line for line in text.splitlines() if line.startswith("| `")]
    keys = [re.match(r"\| `([^`]+)`", row)[1] for row in rows]  # type: ignore[index]
    assert keys == [key for key, _, _, _ in iter_fields()]
    assert "`channel.fp_rate`" in text and "`scenarios[].n_sites`" in text


def test_the_http_reference_has_every_route_and_the_roles_table_matches_the_schema() -> None:
    ext = reference_extension()
    schema = ext.openapi_schema()
    routes = {f"{m.upper()} {p}" for p, ops in schema["paths"].items() for m in ops}
    assert len(routes) >= 9
    text = ext.http_markdown()
    assert {m[1] for m in re.finditer(r"^### `([A-Z]+ [^`]+)`$", text, flags=re.M)} == routes
    # the hand-written table of roles (the schema does not say who may call a route)
    table = re.findall(r"^\| `([A-Z]+ /[^`]*)` \|", page("reference/http.md"), flags=re.M)
    assert set(table) == routes and len(table) == len(routes)
    # the bodies the write routes validate
    assert "| `negative` | boolean | `false` |" in text


def test_the_build_step_writes_the_three_pages(tmp_path: Path) -> None:
    ext = reference_extension()
    written = ext.write_generated(tmp_path)
    assert sorted(p.name for p in written) == ["cli.md", "config.md", "http.md"]
    assert all(p.read_text(encoding="utf-8").strip() for p in written)
