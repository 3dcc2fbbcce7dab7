"""Components that own their parameters, and the registries that name them.

A component (a policy, a fusion rule, a reducer, a scenario or channel spec) is a small frozen
dataclass. Each parameter is declared once, with :func:`param`: its default, its constraint and
its one-line doc. The constraint is checked when the value is built
(:meth:`Component.__post_init__`), and every other view of the parameter (the config schema of
``oacmab run``, ``oacmab run --help``, the docs' config reference, the saved-agent format) is
derived from the same declaration, so nothing is declared twice.

A :class:`Registry` maps a component's short name (``"aif"``, ``"psda"``, ``"runnalls"``) to its
class; the name is declared once, by the decorator that registers the class.

Example
-------
>>> @dataclass(frozen=True)
... class Greedy(Component):
...     epsilon: float = param(0.25, "probability of a random site", ge=0.0, le=1.0)
>>> Greedy(epsilon=2.0)
Traceback (most recent call last):
...
oacmab.component.ParamError: epsilon = 2.0: must be in [0, 1]
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, ClassVar, Generic, Self, TypeVar

import numpy as np

__all__ = ["Component", "Param", "ParamError", "Registry", "param", "params_of", "range_rule"]

_C = TypeVar("_C", bound=type)


class ParamError(ValueError):
    """A parameter value outside its declared constraint.

    ``field`` is the parameter's name, ``value`` the value given and ``allowed`` what is
    allowed; ``str(error)`` reads ``"<field> = <value>: must be <allowed>"``.
    """

    def __init__(self, field: str, value: Any, allowed: str) -> None:
        self.field = field
        self.value = value
        self.allowed = allowed
        super().__init__(f"{field} = {value!r}: {allowed}")


@dataclass(frozen=True)
class Param:
    """The declaration of one parameter: its doc and its constraint.

    ``ge``/``gt``/``le``/``lt`` bound a number; ``choices`` lists the allowed values of a
    string; ``optional`` allows ``None`` (``unset``); ``finite`` requires a finite number.
    """

    doc: str
    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    choices: tuple[Any, ...] | None = None
    optional: bool = False

    def rule(self) -> str | None:
        """``"in [0, 1]"``, ``"> 0"``, ``"one of 'argmin', 'sample'"``, or None."""
        if self.choices is not None:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        return range_rule(self.ge, self.gt, self.le, self.lt)


def range_rule(
    ge: float | None, gt: float | None, le: float | None, lt: float | None
) -> str | None:
    """``"in [0, 1]"``, ``"> 0"``, ``"<= 5"`` for the given bounds, or None without any (the
    one formatter of bounds, used by the components and the config's error messages)."""
    low = ("[", ge) if ge is not None else ("(", gt) if gt is not None else None
    high = ("]", le) if le is not None else (")", lt) if lt is not None else None
    if low and high:
        return f"in {low[0]}{low[1]:g}, {high[1]:g}{high[0]}"
    if low:
        return f"{'>=' if low[0] == '[' else '>'} {low[1]:g}"
    if high:
        return f"{'<=' if high[0] == ']' else '<'} {high[1]:g}"
    return None


def param(
    default: Any = dataclasses.MISSING,
    doc: str = "",
    *,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    choices: tuple[Any, ...] | None = None,
    optional: bool = False,
) -> Any:
    """A dataclass field carrying its :class:`Param` declaration (use as the field default)."""
    meta = {"param": Param(doc, ge, gt, le, lt, choices, optional)}
    return dataclasses.field(default=default, metadata=meta)


def _kind(annotation: Any) -> type | None:
    """The scalar type (int, float, bool, str) of a parameter annotation, or None."""
    if isinstance(annotation, str):
        annotation = {"int": int, "float": float, "bool": bool, "str": str}.get(
            annotation.replace(" | None", "").strip()
        )
    if annotation in (int, float, bool, str):
        return typing.cast(type, annotation)
    for arg in typing.get_args(annotation):
        kind = _kind(arg)
        if kind is not None:
            return kind
    return None


def params_of(cls: type) -> Iterator[tuple[dataclasses.Field[Any], Param, type | None]]:
    """``(field, declaration, scalar type)`` of every declared parameter of a component class."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        decl = f.metadata.get("param")
        if decl is not None:
            yield f, decl, _kind(hints.get(f.name))


def _check(name: str, value: Any, decl: Param, kind: type | None) -> Any:
    """Validate (and normalise int -> float) one parameter value; raise ParamError."""
    if value is None:
        if decl.optional:
            return None
        raise ParamError(name, value, "must be set")
    if kind is bool:
        if not isinstance(value, bool | np.bool_):
            raise ParamError(name, value, "must be true or false")
        value = bool(value)
    elif kind is int:
        if isinstance(value, bool) or not isinstance(value, int | np.integer):
            raise ParamError(name, value, "must be an integer")
        value = int(value)
    elif kind is float:
        if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
            raise ParamError(name, value, "must be a number")
        value = float(value)
        if not math.isfinite(value):
            raise ParamError(name, value, "must be a finite number")
    elif kind is str and not isinstance(value, str):
        raise ParamError(name, value, "must be a string")
    rule = decl.rule()
    if decl.choices is not None:
        if value not in decl.choices:
            raise ParamError(name, value, f"must be {rule}")
    elif kind in (int, float):
        bad = (
            (decl.ge is not None and value < decl.ge)
            or (decl.gt is not None and value <= decl.gt)
            or (decl.le is not None and value > decl.le)
            or (decl.lt is not None and value >= decl.lt)
        )
        if bad:
            raise ParamError(name, value, f"must be {rule}")
    return value


class Component:
    """Base of the frozen-dataclass components: validates the declared parameters.

    Subclasses are ``@dataclass(frozen=True)`` with fields declared by :func:`param`. After
    construction every declared parameter has been checked against its declaration (raising
    :class:`ParamError`, a ``ValueError``, naming it) and numbers normalised (an ``int`` given
    for a ``float`` parameter becomes a ``float``). A subclass with cross-parameter rules
    overrides :meth:`validate` (called after the per-parameter checks).

    ``name`` is the short name the component is registered under (a class attribute).
    """

    name: ClassVar[str] = ""

    def __post_init__(self) -> None:
        for f, decl, kind in params_of(type(self)):
            value = _check(f.name, getattr(self, f.name), decl, kind)
            object.__setattr__(self, f.name, value)
        self.validate()

    def validate(self) -> None:
        """Cross-parameter checks of a subclass (raise :class:`ParamError`)."""

    def params(self) -> dict[str, Any]:
        """The declared parameters and their values (plain JSON-able data)."""
        return {f.name: getattr(self, f.name) for f, _, _ in params_of(type(self))}

    def to_dict(self) -> dict[str, Any]:
        """``{"name": short name, "params": {...}}``: how saved agents store a component (a
        component with state that is not a parameter adds it, :meth:`restored` reads it)."""
        return {"name": self.name, "params": self.params()}

    def restored(self, data: dict[str, Any]) -> Self:
        """This component with the state :meth:`to_dict` stored beside its parameters in
        ``data`` (none here); a ``ValueError`` when that state is malformed."""
        return self


class Registry(Generic[_C]):
    """Component classes of one role, by short name, in registration order.

    >>> POLICIES = Registry("policy")
    >>> @POLICIES.register("ucb")
    ... class UCB1(Component): ...
    """

    def __init__(self, role: str) -> None:
        self.role = role
        self._classes: dict[str, Any] = {}

    def register(self, name: str) -> Callable[[_C], _C]:
        """Class decorator: register ``cls`` under ``name`` and set ``cls.name``."""

        def add(cls: _C) -> _C:
            if name in self._classes:
                raise ValueError(f"{self.role} {name!r} is registered twice")
            cls.name = name  # type: ignore[attr-defined]
            self._classes[name] = cls
            return cls

        return add

    def names(self) -> tuple[str, ...]:
        """The registered short names, in registration order."""
        return tuple(self._classes)

    def __contains__(self, name: object) -> bool:
        return name in self._classes

    def __iter__(self) -> Iterator[str]:
        return iter(self._classes)

    def items(self) -> Iterator[tuple[str, Any]]:
        return iter(self._classes.items())

    def get(self, name: str) -> Any:
        """The class registered as ``name``; a ``ValueError`` listing the names otherwise."""
        try:
            return self._classes[name]
        except KeyError:
            raise ValueError(
                f"unknown {self.role} {name!r}; known: {', '.join(self._classes)}"
            ) from None

    def create(self, name: str, **params: Any) -> Any:
        """An instance of the class registered as ``name`` with ``params``."""
        cls = self.get(name)
        declared = {f.name for f, _, _ in params_of(cls)}
        unknown = sorted(set(params) - declared)
        if unknown:
            raise ParamError(
                unknown[0],
                params[unknown[0]],
                f"is not a parameter of {self.role} {name!r} "
                f"(its parameters: {', '.join(sorted(declared)) or 'none'})",
            )
        return cls(**params)

    def from_dict(self, data: Any) -> Any:
        """The component stored by :meth:`Component.to_dict`."""
        if not isinstance(data, dict) or not isinstance(data.get("name"), str):
            raise ValueError(f"a {self.role} must be stored as {{'name': ..., 'params': {{...}}}}")
        params = data.get("params", {})
        if not isinstance(params, dict):
            raise ValueError(f"{self.role} params must be a table, got {params!r}")
        return self.create(data["name"], **params).restored(data)
