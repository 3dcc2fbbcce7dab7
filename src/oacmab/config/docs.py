"""The config's documentation, generated from the schema: the docs' config reference and --help."""

from __future__ import annotations

import textwrap
import types
import typing
from collections.abc import Iterator
from typing import Annotated, Any, Literal

from pydantic import BaseModel

from .messages import _inner_model, _show
from .schema import ExperimentConfig


def _type_name(annotation: Any) -> str:
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is Annotated:
        return _type_name(args[0])
    if origin is Literal:
        return "|".join(f"'{a}'" for a in args)
    if origin in (types.UnionType, typing.Union):
        inner = [a for a in args if a is not type(None)]
        return " or ".join(_type_name(a) for a in inner)
    if origin is list:
        return f"array of {_type_name(args[0])}"
    if isinstance(annotation, type):
        if issubclass(annotation, BaseModel):
            return "table"
        return {"int": "integer", "float": "number", "bool": "boolean", "str": "string"}.get(
            annotation.__name__, annotation.__name__
        )
    return str(annotation)


def iter_fields() -> Iterator[tuple[str, str, str, str]]:
    """``(key, type, default, description)`` of every config field, sections in file order.

    Keys are written as in the TOML file: ``horizon``, ``channel.fp_rate``,
    ``policy.ucb.c``, ``scenarios[].n_sites``. Sub-tables themselves are skipped (their
    fields are listed).
    """
    yield from _walk(ExperimentConfig, "")


def _walk(model: type[BaseModel], prefix: str) -> Iterator[tuple[str, str, str, str]]:
    for name, field in model.model_fields.items():
        key = f"{prefix}{name}"
        inner = _inner_model(field.annotation)
        if inner is not None:
            sep = "[]." if typing.get_origin(field.annotation) is list else "."
            yield from _walk(inner, key + sep)
            continue
        if field.is_required():
            default = "required"
        else:
            default = "unset" if field.default is None else _show(field.default)
        yield key, _type_name(field.annotation), default, field.description or ""


def fields_markdown() -> str:
    """The config field table of the documentation (markdown)."""
    lines = ["| field | type | default | meaning |", "| --- | --- | --- | --- |"]
    for key, kind, default, desc in iter_fields():
        kind_md = kind.replace("|", " \\| ")
        lines.append(f"| `{key}` | {kind_md} | {default} | {desc} |")
    return "\n".join(lines) + "\n"


def fields_help() -> str:
    """Plain-text description of every config field, for ``oacmab run --help``."""
    out = ["config file fields (TOML; [[scenarios]] is an array of tables):"]
    current = None
    for key, kind, default, desc in iter_fields():
        section, _, short = key.rpartition(".")
        if section != current:
            current = section
            if not section:
                out.append("  top level")
            elif section == "scenarios[]":
                out.append("  [[scenarios]] (one table per scenario)")
            else:
                out.append(f"  [{section}]")
        out.append(f"    {short} ({kind}; {default})")
        out += textwrap.wrap(desc, width=88, initial_indent=" " * 8, subsequent_indent=" " * 8)
    return "\n".join(out)
