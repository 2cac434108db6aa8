"""Markdown primitives of the reports: number cells, changes, yes/no cells and padded tables.

Shared by the comparison with the seed paper (:mod:`studies.report_markdown`) and the one-run report
(:mod:`studies.run_report`), so that both print a number, a change and a table the same way.

Examples
--------
>>> fmt(0.123456), fmt(None), arrow(-12.5), yn(False)
('0.1235', '–', ' (↓12.50 %)', '**NO**')
>>> print(md_table(["a", "b"], [["1", "22"]], right=(1,)))
| a |  b |
|---|---:|
| 1 | 22 |
"""

from __future__ import annotations

import math
from collections.abc import Sequence

__all__ = ["arrow", "fmt", "md_table", "yn"]


def fmt(x: float | None, nd: int = 4) -> str:
    """A number cell: ``x`` with ``nd`` decimals, ``–`` for None or NaN, ``∞`` for an infinity.

    Parameters
    ----------
    x : float or None
        the value.
    nd : int
        decimals.

    Returns
    -------
    str
    """
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    if isinstance(x, float) and math.isinf(x):
        return "∞"
    return f"{x:.{nd}f}"


def arrow(p: float | None) -> str:
    """A relative change in % as `` (↓12.50 %)`` / `` (↑3.00 %)`` (leading space), empty when ``p`` is None."""
    if p is None:
        return ""
    return f" (↓{-p:.2f} %)" if p < 0 else f" (↑{p:.2f} %)"


def yn(b: bool | None) -> str:
    """A check cell: ``yes``, ``**NO**``, or ``–`` when not applicable (None)."""
    return "–" if b is None else ("yes" if b else "**NO**")


def md_table(head: Sequence[str], rows: Sequence[Sequence[str]], right: Sequence[int] = ()) -> str:
    """A padded markdown table (``|`` inside a cell is escaped).

    Parameters
    ----------
    head : sequence of str
        the column titles.
    rows : sequence of sequence of str
        the cells, one sequence per row, as many as ``head``.
    right : sequence of int
        the columns aligned right (the others left).

    Returns
    -------
    str
        the table, without a trailing newline.
    """
    head = [str(h).replace("|", "\\|") for h in head]
    rows = [[str(c).replace("|", "\\|") for c in r] for r in rows]
    cols = len(head)
    widths = [max(len(str(head[k])), *(len(str(r[k])) for r in rows)) if rows else len(head[k])
              for k in range(cols)]
    def line(cells):
        return "| " + " | ".join(str(c).rjust(w) if k in right else str(c).ljust(w)
                                 for k, (c, w) in enumerate(zip(cells, widths))) + " |"
    sep = "|" + "|".join(("-" * (w + 1) + ":") if k in right else ("-" * (w + 2)) for k, w in enumerate(widths)) + "|"
    return "\n".join([line(head), sep] + [line(r) for r in rows])
