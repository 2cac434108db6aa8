"""Reading the TOML specifications of sweeps and campaigns: the file, its configurations, the axes' values.

Shared by :mod:`studies.sweep` and :mod:`studies.campaign_dask`: a specification is a file
(:func:`load_spec`) of two tables, its own (``[sweep]``, ``[campaign]``) and ``[axes]``, built strictly with
:func:`suspension_core.schema.build` (:func:`spec_tables`: unknown and missing keys, types, bounds, one line
naming the key and the value); the axes are then checked value by value here (``axes.speeds_kmh[2] = -5.0:
expected ...``) and their product against :data:`MAX_TASKS` (:func:`check_task_count`).  A
configuration is named as a packaged one (``"pang2019.toml"``, :func:`suspension_core.config.packaged_configs`)
or as a path, relative to the specification's folder.  The example specifications ship in ``studies/specs/``
(:func:`example_specs`).

Examples
--------
>>> sorted(example_specs())
['campaign.toml', 'sweep.toml']
>>> cfg, label = load_variant("pang2019.toml", Path("."))
>>> cfg.name, label
('pang2019', 'pang2019.toml')
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import asdict, field, make_dataclass
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar

from suspension_core.config import PackagedConfig, ProjectConfig, load_config, packaged_configs, parse_config
from suspension_core.errors import ConfigError
from suspension_core.schema import build

__all__ = ["MAX_TASKS", "check_distinct", "check_numbers", "check_task_count", "example_spec", "example_specs",
           "load_spec", "load_variant", "read_spec", "revalidate", "spec_tables"]

#: the most tasks one specification may expand to
MAX_TASKS = 200_000

_Spec = TypeVar("_Spec")
_Own = TypeVar("_Own")
_Axes = TypeVar("_Axes")


def example_specs() -> tuple[str, ...]:
    """File names of the example specifications shipped in ``studies/specs/`` (package data)."""
    folder = resources.files("studies").joinpath("specs")
    return tuple(sorted(e.name for e in folder.iterdir() if e.name.endswith(".toml"))) if folder.is_dir() else ()


def example_spec(name: str) -> Path:
    """The path of a shipped example specification (``"sweep.toml"``, ``"campaign.toml"``)."""
    res = resources.files("studies").joinpath("specs", name)
    if name not in example_specs() or not isinstance(res, os.PathLike):
        raise ConfigError(f"example spec {name!r}: expected one of {', '.join(example_specs())}")
    return Path(os.fspath(res))


def read_spec(path: str | Path) -> dict[str, Any]:
    """The TOML document at ``path``.

    Raises
    ------
    ConfigError
        unreadable, or not TOML (one line naming the file).
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ConfigError(f"spec {str(p)!r}: cannot read ({exc.strerror or exc})") from None
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except ValueError as exc:
        raise ConfigError(f"spec {str(p)!r}: not valid TOML ({' '.join(str(exc).split())})") from None


def load_spec(path: str | Path, parse: Callable[[dict[str, Any], Path], _Spec]) -> _Spec:
    """``parse(document, folder)`` of the TOML file at ``path`` (:func:`read_spec`): the paths the document
    names are relative to the file's folder.

    Raises
    ------
    ConfigError
        as :func:`read_spec`, or as ``parse`` refuses the document.
    """
    p = Path(path)
    return parse(read_spec(p), p.parent)


def spec_tables(data: dict[str, Any], own: str, own_table: type[_Own],
                axes_table: type[_Axes]) -> tuple[_Own, _Axes]:
    """The document's tables ``[<own>]`` and ``[axes]``, each a dataclass of :func:`suspension_core.schema.field`
    built by :func:`suspension_core.schema.build`; a table left out is its defaults.

    Raises
    ------
    ConfigError
        a key neither table has (``axis = {...}: unknown key (expected one of axes, <own>)``), or a value its
        field refuses (``<own>.key = value: expected ...``).
    """
    doc = make_dataclass("SpecFile", [(own, own_table, field(default=own_table())),
                                      ("axes", axes_table, field(default=axes_table()))], frozen=True)
    f: Any = build(doc, data, "")
    return getattr(f, own), f.axes


def check_task_count(n: int, what: str, hint: str = "") -> None:
    """A specification expands to ``n`` ``what`` (``"designs"``, ``"runs"``): at most :data:`MAX_TASKS`.

    Raises
    ------
    ConfigError
        ``axes: <n> <what>: expected at most <MAX_TASKS>`` and the ``hint`` (`` (split the campaign)``).
    """
    if n > MAX_TASKS:
        raise ConfigError(f"axes: {n} {what}: expected at most {MAX_TASKS}{hint}")


def load_variant(ref: str, base: Path, key: str = "config") -> tuple[ProjectConfig, str]:
    """Load configuration ``ref``: a packaged one by its file name, else a path relative to ``base``.

    The configuration gets the checks every command makes (:func:`codegen.fixedpoint.check_force_limit`,
    :func:`can_bus.busload.check_bus_load`).  Returns ``(config, label)``, the label being ``ref`` as given.

    Raises
    ------
    ConfigError
        ``key = ref`` is neither a packaged configuration nor a readable file, or the file is refused.
    """
    from can_bus.busload import check_bus_load
    from codegen.fixedpoint import check_force_limit

    if not isinstance(ref, str) or not ref.strip():
        raise ConfigError(f"{key} = {ref!r}: expected a packaged configuration ({', '.join(packaged_configs())}) "
                          "or a path to a configuration TOML")
    path = Path(ref) if Path(ref).is_absolute() else base / ref
    source: Path | PackagedConfig
    if path.is_file():
        source = path
    elif ref in packaged_configs():
        source = PackagedConfig(ref)
    else:
        raise ConfigError(f"{key} = {ref!r}: not a packaged configuration ({', '.join(packaged_configs())}) nor a "
                          f"file (looked for {str(path)!r})")
    cfg = load_config(source)
    check_force_limit(cfg.design.umax)
    check_bus_load(cfg.can)
    return cfg, ref


def revalidate(cfg: ProjectConfig, what: str) -> ProjectConfig:
    """``cfg`` (a :func:`dataclasses.replace` of a loaded one) through the configuration's own checks again
    (:func:`suspension_core.config.parse_config`: bounds and cross-checks such as ``tau_min <= tau_max`` and
    ``ms_min <= ms <= ms_max``); ``what`` prefixes the message."""
    try:
        return parse_config(asdict(cfg), what)
    except ConfigError as exc:
        raise ConfigError(f"{what}: {exc}") from None


def check_numbers(key: str, values: Sequence[Any], lo: float, hi: float, unit: str, *, lo_open: bool = True,
                  size: int | None = None) -> tuple[Any, ...]:
    """Each value of axis ``key`` a finite number in ``(lo, hi]`` (``[lo, hi]`` with ``lo_open=False``), or,
    with ``size``, a list of ``size`` such numbers; returned as floats (tuples)."""
    out: list[Any] = []
    for i, v in enumerate(values):
        k = f"{key}[{i}]"
        items = v if size is not None else [v]
        if size is not None and (not isinstance(v, (list, tuple)) or len(v) != size):
            raise ConfigError(f"{k} = {v!r}: expected a list of {size} numbers ({unit})")
        for x in items:
            ok = isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and \
                (lo < x if lo_open else lo <= x) and x <= hi
            if not ok:
                rng = f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"
                raise ConfigError(f"{k} = {v!r}: expected {'numbers' if size else 'a number'} in {rng} {unit}".rstrip())
        out.append(tuple(float(x) for x in items) if size is not None else float(items[0]))
    return tuple(out)


def check_distinct(key: str, values: Sequence[Any], *, empty_ok: bool = False) -> None:
    """Axis ``key`` holds each value once (and at least one, unless ``empty_ok``)."""
    if not values and not empty_ok:
        raise ConfigError(f"{key} = []: expected at least one value")
    seen = set()
    for i, v in enumerate(values):
        h = repr(v)
        if h in seen:
            raise ConfigError(f"{key}[{i}] = {v!r}: listed twice")
        seen.add(h)
