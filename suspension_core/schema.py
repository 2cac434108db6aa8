"""Strict loading of TOML tables into typed, frozen dataclasses.

Each dataclass field may carry metadata: ``unit`` (shown in errors), ``gt``/``ge``/``lt``/``le``
(numeric bounds) and ``choices``.  :func:`build` refuses unknown keys, missing keys, wrong types and
out-of-range values with a :class:`~suspension_core.errors.ConfigError` whose message names the key (as a
dotted path) and the offending value.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import TYPE_CHECKING, Any, TypeVar

from suspension_core.errors import ConfigError

__all__ = ["build", "field", "check"]

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

T = TypeVar("T", bound="DataclassInstance")


def field(*, unit: str = "", gt: float | None = None, ge: float | None = None,
          lt: float | None = None, le: float | None = None, choices: tuple | None = None,
          default: Any = dataclasses.MISSING, doc: str = "") -> Any:
    """A dataclass field with validation metadata (see module docstring)."""
    meta = {"unit": unit, "gt": gt, "ge": ge, "lt": lt, "le": le, "choices": choices, "doc": doc}
    if default is dataclasses.MISSING:
        return dataclasses.field(metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _type_ok(value: Any, tp: Any) -> bool:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return any(_type_ok(value, a) for a in typing.get_args(tp))
    if tp is type(None):
        return value is None
    if tp is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if typing.get_origin(tp) is typing.Literal:
        return value in typing.get_args(tp)
    if origin is tuple:
        args = typing.get_args(tp)
        return isinstance(value, (list, tuple)) and all(_type_ok(v, args[0]) for v in value)
    if isinstance(tp, type):
        return isinstance(value, tp)
    return True


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(tp))
    if typing.get_origin(tp) is typing.Literal:
        return " or ".join(repr(a) for a in typing.get_args(tp))
    if tp is type(None):
        return "none"
    if origin is tuple:
        return f"a list of {_type_name(typing.get_args(tp)[0])}"
    names = {float: "a number", int: "an integer", str: "a string", bool: "true or false"}
    return names.get(tp, getattr(tp, "__name__", str(tp)))


def check(ok: bool, key: str, value: Any, expected: str) -> None:
    """Raise :class:`ConfigError` ``"<key> = <value>: expected <expected>"`` unless ``ok``."""
    if not ok:
        raise ConfigError(f"{key} = {value!r}: expected {expected}")


def build(cls: type[T], table: Any, path: str) -> T:
    """Build dataclass ``cls`` from the TOML table ``table`` found at dotted ``path``.

    Nested dataclass fields are built recursively from sub-tables.
    """
    if not isinstance(table, dict):
        raise ConfigError(f"{path} = {table!r}: expected a table")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        name = unknown[0] if unknown[0].isprintable() else repr(unknown[0])  # one line, even for "a\nb"
        key = f"{path}.{name}" if path else name
        raise ConfigError(f"{key} = {table[unknown[0]]!r}: unknown key (expected one of {', '.join(sorted(fields))})")
    kwargs = {}
    for name, f in fields.items():
        key = f"{path}.{name}" if path else name
        tp = hints[name]
        if name not in table:
            if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING:
                continue
            raise ConfigError(f"{key}: missing key ({_type_name(tp)} expected)")
        value = table[name]
        if isinstance(tp, type) and dataclasses.is_dataclass(tp):
            kwargs[name] = build(tp, value, key)
            continue
        unit = f.metadata.get("unit", "")
        if not _type_ok(value, tp):
            raise ConfigError(f"{key} = {value!r}: expected {_type_name(tp)}{' in ' + unit if unit else ''}")
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{key} = {value!r}: expected a finite number")
        if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 2**1024 - 2**970:
            raise ConfigError(f"{key} = {value!r}: expected a finite number")  # float(value) would overflow
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            m = f.metadata
            u = f" {unit}" if unit else ""
            if m.get("gt") is not None and not value > m["gt"]:
                raise ConfigError(f"{key} = {value!r}: expected > {m['gt']}{u}")
            if m.get("ge") is not None and not value >= m["ge"]:
                raise ConfigError(f"{key} = {value!r}: expected >= {m['ge']}{u}")
            if m.get("lt") is not None and not value < m["lt"]:
                raise ConfigError(f"{key} = {value!r}: expected < {m['lt']}{u}")
            if m.get("le") is not None and not value <= m["le"]:
                raise ConfigError(f"{key} = {value!r}: expected <= {m['le']}{u}")
            if tp is float or float in typing.get_args(tp):
                value = float(value)
        if f.metadata.get("choices") and value not in f.metadata["choices"]:
            raise ConfigError(f"{key} = {value!r}: expected one of {', '.join(map(repr, f.metadata['choices']))}")
        if isinstance(value, list):
            value = tuple(value)
        kwargs[name] = value
    return cls(**kwargs)
