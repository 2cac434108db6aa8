"""Helpers of the bad-configuration tests (test_config, test_bad_input): a tiny TOML writer for the
project's configs and a one-place mutation, so that each case differs from a valid file in one place."""

from __future__ import annotations

import copy
import json
import math

__all__ = ["DROP", "toml_value", "dumps", "set_dotted", "mutate"]

#: mutation value: delete the key
DROP = object()


def toml_value(v) -> str:
    """One TOML value: booleans, floats (also nan / +-inf), integers, plain strings, lists, inline tables."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v == math.inf else "-inf" if v == -math.inf else repr(v))
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)          # a TOML basic string for the plain strings used here
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def dumps(data: dict) -> str:
    """TOML for a document of scalars and one level of tables (what the project's configs are)."""
    lines = [f"{k} = {toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for name, table in data.items():
        if isinstance(table, dict):
            lines.append(f"\n[{name}]")
            lines += [f"{k} = {toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def set_dotted(data, dotted: str, value) -> None:
    """Set ``dotted`` (``"key"``, ``"section.key"``, digits index lists) in ``data`` to ``value``, in place
    (:data:`DROP` deletes it)."""
    *head, last = (int(k) if k.isdigit() else k for k in dotted.split("."))
    t = data
    for h in head:
        t = t[h]
    if value is DROP:
        del t[last]
    else:
        t[last] = value


def mutate(data: dict, dotted: str, value) -> dict:
    """A deep copy of ``data`` with ``dotted`` set to ``value`` (or dropped)."""
    out = copy.deepcopy(data)
    set_dotted(out, dotted, value)
    return out
