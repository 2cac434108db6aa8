"""What a sweep or a campaign writes: one table (Parquet through pyarrow, and CSV), plots (matplotlib Agg, no
date metadata) and a short Markdown summary.  Every file is written to a temporary name and renamed into place.

Examples
--------
>>> import tempfile
>>> cols = (("case", "str"), ("x", "float"), ("ok", "bool"))
>>> with tempfile.TemporaryDirectory() as d:
...     files = write_table([{"case": "a", "x": 1.5, "ok": True}, {"case": "b", "ok": False}], cols, Path(d), "t")
...     import pyarrow.parquet as pq
...     pq.read_table(files["parquet"]).to_pylist()
[{'case': 'a', 'x': 1.5, 'ok': True}, {'case': 'b', 'x': None, 'ok': False}]
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

__all__ = ["column_stats", "plot_distributions", "plot_failures", "plot_lines", "plot_worst", "write_table",
           "write_text"]

_TYPES = ("str", "int", "float", "bool")


def write_text(path: Path, text: str) -> Path:
    """Atomic text file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _value(v: Any, kind: str) -> Any:
    if v is None:
        return None
    if kind == "float":
        x = float(v)
        return None if math.isnan(x) else x
    if kind == "int":
        return int(v)
    if kind == "bool":
        return bool(v)
    return str(v)


def write_table(rows: Sequence[Mapping[str, Any]], columns: Sequence[tuple[str, str]], out_dir: Path,
                stem: str) -> dict[str, Path]:
    """``<out_dir>/<stem>.parquet`` and ``<stem>.csv``: the rows (missing values null), the columns in order
    with their types (``str``, ``int``, ``float``, ``bool``)."""
    import pyarrow as pa
    import pyarrow.csv as pcsv
    import pyarrow.parquet as pq

    types = {"str": pa.string(), "int": pa.int64(), "float": pa.float64(), "bool": pa.bool_()}
    for name, kind in columns:
        if kind not in _TYPES:
            raise ValueError(f"column {name}: type {kind!r}, expected one of {_TYPES}")
    schema = pa.schema([(n, types[k]) for n, k in columns])
    data = {n: [_value(r.get(n), k) for r in rows] for n, k in columns}
    table = pa.Table.from_pydict(data, schema=schema)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = {"parquet": out_dir / f"{stem}.parquet", "csv": out_dir / f"{stem}.csv"}
    for kind, path in files.items():
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        try:
            if kind == "parquet":
                pq.write_table(table, tmp)
            else:
                pcsv.write_csv(table, tmp)
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
    return files


def _numbers(rows: Iterable[Mapping[str, Any]], key: str) -> list[float]:
    out = []
    for r in rows:
        v = r.get(key)
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
            out.append(float(v))
    return out


def column_stats(rows: Sequence[Mapping[str, Any]], key: str) -> dict[str, float] | None:
    """min / median / 95th percentile / max of a numeric column (None when it has no number).

    Examples
    --------
    >>> column_stats([{"x": 1.0}, {"x": 3.0}, {"x": None}], "x")
    {'n': 2, 'min': 1.0, 'median': 2.0, 'p95': 2.9, 'max': 3.0}
    """
    import numpy as np

    xs = _numbers(rows, key)
    if not xs:
        return None
    a = np.asarray(xs)
    return {"n": len(xs), "min": float(a.min()), "median": float(np.median(a)), "p95": float(np.percentile(a, 95)),
            "max": float(a.max())}


def _save(fig: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp.png")
    try:
        fig.savefig(tmp, dpi=110, metadata={"Software": None})
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _figure(n: int) -> tuple[Any, list[Any]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = 2 if n == 4 else min(3, max(1, n))
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
    flat = [ax for line in axes for ax in line]
    for ax in flat[n:]:
        ax.set_visible(False)
    return fig, flat[:n]


def _finish(fig: Any, path: Path, title: str, *, keep: bool = True) -> Path | None:
    """Title and lay out ``fig``, save it to ``path`` (unless not ``keep``: None) and close it."""
    import matplotlib.pyplot as plt

    fig.suptitle(title)
    fig.tight_layout()
    try:
        return _save(fig, path) if keep else None
    finally:
        plt.close(fig)


def _with_values(rows: Sequence[Mapping[str, Any]], metrics: Sequence[tuple[str, str]]) -> list[tuple[str, str]]:
    """The ``(key, label)`` of ``metrics`` whose column has a number."""
    return [(k, lab) for k, lab in metrics if _numbers(rows, k)]


def _ratio_line(ax: Any, key: str) -> None:
    """A dashed line at 1 on a ratio's axis (``ratio_*``, ``*_ratio``)."""
    if key.startswith("ratio_") or key.endswith("_ratio"):
        ax.axvline(1.0, color="k", lw=0.8, ls="--")


def plot_distributions(rows: Sequence[Mapping[str, Any]], metrics: Sequence[tuple[str, str]], path: Path,
                       title: str) -> Path | None:
    """Histograms of the numeric columns ``metrics`` (``(key, axis label)``) that have values; None if none has."""
    have = _with_values(rows, metrics)
    if not have:
        return None
    fig, axes = _figure(len(have))
    for ax, (k, lab) in zip(axes, have):
        xs = _numbers(rows, k)
        ax.hist(xs, bins=min(40, max(5, int(math.sqrt(len(xs))) + 1)), color="tab:blue", alpha=0.8)
        ax.set_xlabel(lab)
        ax.set_ylabel("runs")
        _ratio_line(ax, k)
    return _finish(fig, path, title)


def plot_worst(rows: Sequence[Mapping[str, Any]], metrics: Sequence[tuple[str, str]], path: Path, title: str,
               n: int = 12) -> Path | None:
    """For each metric, the ``n`` cases with the largest value (horizontal bars labelled by ``case``)."""
    have = _with_values(rows, metrics)
    if not have:
        return None
    fig, axes = _figure(len(have))
    fig.set_size_inches(6.5 * min(3, len(have)), 0.32 * n + 1.6)
    for ax, (k, lab) in zip(axes, have):
        ranked = sorted((r for r in rows if _numbers([r], k)), key=lambda r: -float(r[k]))[:n]
        names = [str(r.get("case", "?")) for r in ranked][::-1]
        vals = [float(r[k]) for r in ranked][::-1]
        ax.barh(range(len(vals)), vals, color=["tab:red" if not r.get("ok", True) else "tab:orange"
                                                  for r in ranked][::-1])
        ax.set_yticks(range(len(vals)), names, fontsize=7)
        ax.set_xlabel(lab)
        _ratio_line(ax, k)
    return _finish(fig, path, title)


def plot_failures(counts: Mapping[str, int], path: Path, title: str) -> Path | None:
    """A bar per reason (a failed check, an error kind) with its count; None when nothing failed."""
    if not counts:
        return None
    fig, (ax,) = _figure(1)
    fig.set_size_inches(6.5, 0.4 * len(counts) + 1.6)
    names = sorted(counts, key=lambda k: (-counts[k], k))
    ax.barh(range(len(names)), [counts[k] for k in names[::-1]], color="tab:red")
    ax.set_yticks(range(len(names)), names[::-1], fontsize=8)
    ax.set_xlabel("cases")
    return _finish(fig, path, title)


def plot_lines(series: Mapping[str, Sequence[Mapping[str, Any]]], panels: Sequence[tuple[str, str]],
               path: Path, title: str, xlabel: str) -> Path | None:
    """One panel per ``(metric key, label)``: a line per series name; ``series[name]`` are rows with ``x``."""
    if not series:
        return None
    fig, axes = _figure(len(panels))
    any_point = False
    for ax, (k, lab) in zip(axes, panels):
        for name, pts in sorted(series.items()):
            xy = sorted((float(p["x"]), float(p[k])) for p in pts if _numbers([p], k))
            if xy:
                any_point = True
                ax.plot([x for x, _ in xy], [y for _, y in xy], "o-", ms=3, label=name)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(lab)
    if any_point:
        axes[0].legend(fontsize=7)
    return _finish(fig, path, title, keep=any_point)
