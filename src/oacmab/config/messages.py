"""One-line config error messages: field, value and what is allowed."""

from __future__ import annotations

import difflib
import json
import typing
from typing import Annotated, Any

from pydantic import BaseModel, ValidationError
from pydantic.fields import FieldInfo

from ..component import range_rule

#: Keys of the flat layout of format 1 and where they went (named in the error message).
MOVED = {
    "policy.epsilon": "policy.egreedy.epsilon",
    "policy.ucb_c": "policy.ucb.c",
    "policy.softmax_temperature": "policy.softmax.temperature",
    "policy.aif_selection": "policy.aif.selection",
    "policy.aif_gamma": "policy.aif.gamma",
    "policy.efe_renormalize": "policy.aif.renormalize",
    "belief.reduction": "belief.reducer",
    "belief.max_components": "reducer.<name>.max_components",
}


class FieldError(ValueError):
    """A cross-field check failed: ``field`` (dotted, relative to the model) has a bad ``value``.

    Raised inside model validators; :func:`format_validation_error` recovers the field from it, so
    the one-line message names the field rather than the whole table.
    """

    def __init__(self, field: str, value: Any, allowed: str, shown: str | None = None) -> None:
        self.field = field
        self.value = value
        self.allowed = allowed
        self.shown = _show(value) if shown is None else shown
        super().__init__(f"{field} = {self.shown}: {allowed}")


# ---- error messages --------------------------------------------------------------------------


def _show(value: Any) -> str:
    """A value as it would be written in TOML, cut to 60 characters."""
    if isinstance(value, dict):
        text = "{" + ", ".join(f"{k} = {_show(v)}" for k, v in value.items()) + "}"
    else:
        try:
            text = json.dumps(value)
        except (TypeError, ValueError):
            text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _loc_str(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + part
    return out


def _model_at(root: type[BaseModel], loc: tuple[int | str, ...]) -> type[BaseModel] | None:
    """The pydantic model class holding the field at ``loc`` (for 'unknown field' hints)."""
    model: Any = root
    for part in loc[:-1]:
        if isinstance(part, int):
            continue
        field = model.model_fields.get(part)
        if field is None:
            return None
        model = _inner_model(field.annotation)
        if model is None:
            return None
    return model if isinstance(model, type) and issubclass(model, BaseModel) else None


def _inner_model(annotation: Any) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in typing.get_args(annotation):
        found = _inner_model(arg)
        if found is not None:
            return found
    return None


_MESSAGES: dict[str, str] = {
    "int_type": "must be an integer",
    "int_parsing": "must be an integer",
    "int_from_float": "must be an integer",
    "float_type": "must be a number",
    "float_parsing": "must be a number",
    "finite_number": "must be a finite number",
    "bool_type": "must be true or false",
    "bool_parsing": "must be true or false",
    "string_type": "must be a string",
    "list_type": "must be an array",
    "model_type": "must be a table",
    "model_attributes_type": "must be a table",
    "dict_type": "must be a table",
}


def _describe(root: type[BaseModel], err: Any) -> str:
    """``field = value: what is allowed`` for one pydantic error dict."""
    kind = err["type"]
    loc = tuple(err["loc"])
    ctx = err.get("ctx") or {}
    if kind == "value_error" and isinstance(ctx.get("error"), FieldError):
        fe = ctx["error"]
        base = _loc_str(loc)
        sep = "" if not base or fe.field.startswith("[") else "."
        return f"{base}{sep}{fe.field} = {fe.shown}: {fe.allowed}"
    field = _loc_str(loc) or "(top level)"
    if kind == "missing":
        model = _model_at(root, loc)
        desc = model.model_fields[str(loc[-1])].description if model is not None else None
        return f"{field}: required field missing" + (f" ({desc.rstrip('.')})" if desc else "")
    shown = f"{field} = {_show(err.get('input'))}"
    if kind == "extra_forbidden":
        moved = MOVED.get(_loc_str(loc))
        if moved is not None:
            return f"{shown}: this key moved to {moved} (config sections are per component)"
        model = _model_at(root, loc)
        if model is None:
            return f"{shown}: unknown field"
        known = list(model.model_fields)
        hint = difflib.get_close_matches(str(loc[-1]), known, n=1)
        where = _loc_str(loc[:-1]) or "the top level"
        return (
            f"{shown}: unknown field"
            + (f" (did you mean {hint[0]}?)" if hint else "")
            + f"; allowed in {where}: "
            + ", ".join(known)
        )
    if kind in _BOUNDS:
        model = _model_at(root, loc)
        field_info = model.model_fields.get(str(loc[-1])) if model is not None else None
        rule = _range_text(field_info) if field_info is not None else None
        if rule is None:
            rule = f"{_BOUNDS[kind]} {_show(next(iter(ctx.values())))}"
        return f"{shown}: must be {rule}"
    if kind == "literal_error":
        return f"{shown}: must be {ctx.get('expected')}"
    if kind == "too_short":
        return f"{shown}: must have at least {ctx.get('min_length')} item(s)"
    if kind == "string_too_short":
        return f"{shown}: must not be empty"
    if kind in _MESSAGES:
        return f"{shown}: {_MESSAGES[kind]}"
    msg = str(err.get("msg", kind))
    return f"{shown}: {msg[:1].lower()}{msg[1:]}"


def _range_text(field_info: Any) -> str | None:
    """``"in [0, 1]"``, ``"> 0"``...: the numeric constraints of a field, or None."""
    found: dict[str, Any] = {}

    def collect(items: Any) -> None:
        for item in items:
            if isinstance(item, FieldInfo):
                collect(item.metadata)
            for attr in ("ge", "gt", "le", "lt"):
                if getattr(item, attr, None) is not None:
                    found[attr] = getattr(item, attr)

    collect(field_info.metadata)
    stack = [field_info.annotation]
    while stack:
        annotation = stack.pop()
        if typing.get_origin(annotation) is Annotated:
            collect(typing.get_args(annotation)[1:])
        stack.extend(typing.get_args(annotation))
    return range_rule(found.get("ge"), found.get("gt"), found.get("le"), found.get("lt"))


_BOUNDS = {
    "greater_than_equal": ">=",
    "greater_than": ">",
    "less_than_equal": "<=",
    "less_than": "<",
}


def format_validation_error(
    exc: ValidationError, root: type[BaseModel], source: str | None = None
) -> str:
    """One line for the first error of ``exc``: field, value and what is allowed."""
    errors = exc.errors()
    where = f" (in {source})" if source else ""
    more = f" [and {len(errors) - 1} more error(s)]" if len(errors) > 1 else ""
    return f"config error: {_describe(root, errors[0])}{where}{more}"
