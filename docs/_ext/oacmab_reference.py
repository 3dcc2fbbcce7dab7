"""Generate the reference pages' tables from the code when the docs are built.

Three generated Markdown files are written to ``docs/reference/_generated/`` before Sphinx
reads the sources, and the reference pages include them:

- ``cli.md``: every ``oacmab`` subcommand, walked from the argparse parser
  (:func:`oacmab.cli.build_parser`): usage, description, arguments;
- ``config.md``: every config field, from the components and the pydantic schema
  (:func:`oacmab.config.fields_markdown`);
- ``http.md``: every route of the mission service, from the OpenAPI schema of the FastAPI app
  (:func:`oacmab.service.app.create_app`), and the request bodies from their models.

Nothing is copied by hand, so a page cannot drift from the code. The functions returning the
Markdown are importable without Sphinx (``tests/test_docs_reference.py`` uses them).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path
from typing import Any

GENERATED = Path(__file__).resolve().parents[1] / "reference" / "_generated"


def _cell(text: object) -> str:
    """One Markdown table cell: no newlines, ``|`` escaped."""
    return " ".join(str(text).split()).replace("|", "\\|")


def _code(text: object) -> str:
    """Inline code that survives backticks in ``text``."""
    value = str(text)
    return f"`` {value} ``" if "`" in value else f"`{value}`"


# ---------------------------------------------------------------------------- command line


def _subcommands(parser: argparse.ArgumentParser) -> list[tuple[str, str, argparse.ArgumentParser]]:
    """``(name, one-line help, parser)`` of the direct subcommands of ``parser``."""
    out = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help or "" for a in action._choices_actions}
            for name, sub in action.choices.items():
                out.append((name, helps.get(name, ""), sub))
    return out


def _argument_rows(parser: argparse.ArgumentParser) -> list[str]:
    rows = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction | argparse._HelpAction):
            continue
        if action.option_strings:
            metavar = action.metavar or (action.dest.upper() if action.nargs != 0 else None)
            if action.choices is not None and action.metavar is None:
                metavar = "{" + ",".join(map(str, action.choices)) + "}"
            names = ", ".join(
                f"{o} {metavar}" if metavar and action.nargs != 0 else o
                for o in action.option_strings
            )
        else:
            names = str(action.metavar or action.dest)
        if action.required or not action.option_strings:
            default = "required"
        elif action.nargs == 0 or action.default in (None, argparse.SUPPRESS):
            default = ""
        else:
            default = _code(action.default)
        help_text = (action.help or "").replace("%%", "%")
        if action.choices is not None and action.option_strings:
            help_text = (
                (help_text + "; " if help_text else "")
                + "one of "
                + ", ".join(_code(c) for c in action.choices)
            )
        rows.append(f"| {_code(names)} | {default} | {_cell(help_text)} |")
    return rows


def _command_section(path: str, summary: str, parser: argparse.ArgumentParser, level: int) -> str:
    parts = [f"{'#' * level} `{path}`", ""]
    if summary:
        parts += [summary[0].upper() + summary[1:] + ".", ""]
    usage = parser.format_usage().removeprefix("usage: ").strip()
    parts += ["```text", usage, "```", ""]
    raw = parser.formatter_class is argparse.RawDescriptionHelpFormatter
    if parser.description and parser.description != summary:
        text = parser.description
        parts += (["```text", text.rstrip(), "```"] if raw and "\n\n" in text else [text]) + [""]
    rows = _argument_rows(parser)
    if rows:
        parts += ["| argument | default | meaning |", "| --- | --- | --- |", *rows, ""]
    if parser.epilog:
        parts += ["`--help` ends with:", "", "```text", parser.epilog.rstrip(), "```", ""]
    for name, help_text, sub in _subcommands(parser):
        parts.append(_command_section(f"{path} {name}", help_text, sub, min(level + 1, 4)))
    return "\n".join(parts)


def cli_markdown() -> str:
    """Every ``oacmab`` command: usage, description and arguments (Markdown).

    argparse wraps usage lines to the terminal's width; the page is wrapped at 100 columns,
    whatever terminal builds it.
    """
    columns = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "100"
    try:
        return _cli_markdown()
    finally:
        if columns is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = columns


def _cli_markdown() -> str:
    from oacmab.cli import build_parser

    parser = build_parser()
    parts = [
        "```text",
        parser.format_usage().removeprefix("usage: ").strip(),
        "```",
        "",
        parser.description or "",
        "",
    ]
    parts += ["| argument | default | meaning |", "| --- | --- | --- |"]
    parts += [*_argument_rows(parser), ""]
    for name, help_text, sub in _subcommands(parser):
        parts.append(_command_section(f"oacmab {name}", help_text, sub, 2))
    return "\n".join(parts)


# ---------------------------------------------------------------------------- config


def config_markdown() -> str:
    """The table of every config field (Markdown), generated by :mod:`oacmab.config.docs`."""
    from oacmab.config import fields_markdown

    return fields_markdown()


# ---------------------------------------------------------------------------- HTTP API


def _schema_type(schema: dict[str, Any]) -> str:
    if "$ref" in schema:
        return _code(schema["$ref"].rsplit("/", 1)[-1])
    if "anyOf" in schema:
        return " or ".join(_schema_type(s) for s in schema["anyOf"])
    kind = schema.get("type")
    if kind == "array":
        return f"array of {_schema_type(schema.get('items', {}))}"
    if kind == "object":
        props = schema.get("properties")
        if props:
            return "{" + ", ".join(f"{k}: {_schema_type(v)}" for k, v in props.items()) + "}"
        extra = schema.get("additionalProperties")
        if isinstance(extra, dict) and extra:
            return f"object of {_schema_type(extra)}"
        return "object"
    if kind is None:
        return "JSON (see below)" if not schema else json.dumps(schema)
    return str(kind)


def _model_rows(schema: dict[str, Any]) -> list[str]:
    required = set(schema.get("required", ()))
    rows = []
    for key, prop in schema.get("properties", {}).items():
        default = "required" if key in required else _code(json.dumps(prop.get("default")))
        rows.append(f"| {_code(key)} | {_cell(_schema_type(prop))} | {default} |")
    return rows


def _bodies() -> dict[str, Any]:
    """The request body models of the routes that parse their body themselves (their
    OpenAPI entry has no ``requestBody``): observations and reports."""
    from oacmab.service.app import ObservationIn, ReportIn

    return {
        "/api/missions/{name}/observations": ObservationIn,
        "/api/missions/{name}/reports": ReportIn,
    }


def openapi_schema() -> dict[str, Any]:
    """The OpenAPI schema of the mission service's app, served from an empty database."""
    from oacmab.service.app import create_app
    from oacmab.service.store import Store

    with tempfile.TemporaryDirectory() as tmp:
        store = Store(f"sqlite:///{Path(tmp) / 'schema.db'}")
        try:
            return create_app(store).openapi()
        finally:
            store.close()


def http_markdown() -> str:
    """Every route of the mission service's OpenAPI schema (Markdown)."""
    schema = openapi_schema()
    bodies = _bodies()
    parts = [
        f"Generated from the OpenAPI {schema['openapi']} schema of "
        f"*{schema['info']['title']}* {schema['info']['version']} (the server also serves it, "
        "at `/api/openapi.json`).",
        "",
    ]
    for path, operations in schema["paths"].items():
        for method, op in operations.items():
            parts += [f"### `{method.upper()} {path}`", ""]
            if op.get("description"):
                parts += [op["description"], ""]
            params = op.get("parameters", [])
            if params:
                parts += ["| parameter | in | type | required |", "| --- | --- | --- | --- |"]
                for p in params:
                    kind = _schema_type(p.get("schema", {}))
                    need = "yes" if p.get("required") else "no"
                    parts.append(f"| {_code(p['name'])} | {p['in']} | {kind} | {need} |")
                parts.append("")
            body = op.get("requestBody")
            model = bodies.get(path) if method == "post" else None
            if body is not None:
                content = body.get("content", {}).get("application/json", {})
                parts += [f"Body: {_schema_type(content.get('schema', {}))}", ""]
            elif model is not None:
                parts += [
                    f"Body (JSON object, `{model.__name__}`; unknown fields are refused):",
                    "",
                    "| field | type | default |",
                    "| --- | --- | --- |",
                    *_model_rows(model.model_json_schema()),
                    "",
                ]
            responses = op.get("responses", {})
            parts += ["| status | answer |", "| --- | --- |"]
            for status, answer in responses.items():
                content = answer.get("content", {})
                media = next(iter(content), None)
                shape = _schema_type(content[media].get("schema", {})) if media else ""
                text = answer.get("description", "")
                if media and media != "application/json":
                    text += f" ({media})"
                if shape and shape != "JSON (see below)":
                    text += f": {shape}"
                parts.append(f"| {status} | {_cell(text)} |")
            parts.append("")
    return "\n".join(parts)


# ---------------------------------------------------------------------------- Sphinx


PAGES = {"cli.md": cli_markdown, "config.md": config_markdown, "http.md": http_markdown}


def write_generated(directory: Path = GENERATED) -> list[Path]:
    """Write every generated page under ``directory``; return their paths."""
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for name, make in PAGES.items():
        path = directory / name
        text = make()
        if not path.exists() or path.read_text(encoding="utf-8") != text:
            path.write_text(text, encoding="utf-8")
        written.append(path)
    return written


def _on_builder_inited(app: Any) -> None:
    write_generated()


def setup(app: Any) -> dict[str, Any]:
    app.connect("builder-inited", _on_builder_inited)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
