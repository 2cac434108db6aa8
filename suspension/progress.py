"""The CLI's progress, drawn with rich (:mod:`rich.progress`) on a terminal and as plain lines in a log.

* :class:`StageProgress` -- ``on_progress(i, n, what)`` of a staged library call (the report, the fault
  campaign): the stage, ``i/n``, the time elapsed and an estimate of the time left;
* :class:`StepProgress` -- ``on_step(k, n)`` of a HIL run: a bar over the steps with elapsed and estimate;
* :class:`Ticker` -- a long call that reports no stages (one design): a spinner with the elapsed time;
* :class:`TaskProgress` -- ``on_progress(done, total, what)`` of a batch of tasks on Dask (a sweep, a campaign).

On a terminal the line is live (rich); in a log (stderr not a terminal) a line is printed per stage (per 5 s
for a HIL run, at the end of a :class:`Ticker`), so that CI logs show where a run is.
"""

from __future__ import annotations

import sys
import time
from typing import IO, Any

__all__ = ["StageProgress", "StepProgress", "TaskProgress", "Ticker"]


def _is_tty(stream: IO[str]) -> bool:
    return bool(getattr(stream, "isatty", lambda: False)())


def _rich(stream: IO[str], *, bar: bool, counts: bool) -> Any:
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        SpinnerColumn,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    cols: list[Any] = [SpinnerColumn(), TextColumn("{task.description}")]
    if bar:
        cols += [BarColumn(), MofNCompleteColumn() if counts else TextColumn("{task.percentage:>5.1f} %")]
    cols += [TimeElapsedColumn()]
    if bar:
        cols += [TextColumn("eta"), TimeRemainingColumn()]
    return Progress(*cols, console=Console(file=stream), transient=not counts)


class StageProgress:
    """``on_progress(i, n, what)`` (called before stage ``i`` of ``n``, from 1) as a live line
    ``<prefix>: <what>  ━━━  i-1/n  elapsed  eta`` on a terminal, else one log line per stage.

    Use it as a context manager around the call.  With ``log_stages=False`` a log gets no line per stage, only
    one with the time taken once the call is done (for a command whose error must stay the only line).
    """

    def __init__(self, prefix: str, stream: IO[str] | None = None, *, log_stages: bool = True) -> None:
        self.prefix = prefix
        self.log_stages = log_stages
        self.stream = stream if stream is not None else sys.stderr
        self.tty = _is_tty(self.stream)
        self.t0 = time.perf_counter()
        self._progress: Any = _rich(self.stream, bar=True, counts=True) if self.tty else None
        self._task: Any = None

    def __enter__(self) -> StageProgress:
        self.t0 = time.perf_counter()
        if self._progress is not None:
            self._progress.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._progress is not None:
            if self._task is not None and exc[0] is None:
                self._progress.update(self._task, completed=self._progress.tasks[0].total)
            self._progress.stop()
        elif not self.log_stages and exc[0] is None:
            print(f"{self.prefix}: done in {time.perf_counter() - self.t0:.1f} s", file=self.stream, flush=True)

    def __call__(self, i: int, n: int, what: str) -> None:
        if self._progress is not None:
            if self._task is None:
                self._task = self._progress.add_task(f"{self.prefix}: {what}", total=n)
            self._progress.update(self._task, completed=i - 1, total=n, description=f"{self.prefix}: {what}")
            return
        if not self.log_stages:
            return
        el = time.perf_counter() - self.t0
        eta = f", ~{el / (i - 1) * (n - i + 1):.0f} s left" if i > 1 else ""
        print(f"{self.prefix}: [{i:>2}/{n}] {what} ({el:.0f} s elapsed{eta})", file=self.stream, flush=True)


class StepProgress:
    """``on_step(k, n)`` of a HIL run: a live bar over the steps with elapsed time and estimate on a terminal
    (shown once the run has taken ``after_s`` of wall time), a line every 5 s in a log; :meth:`close` ends it."""

    def __init__(self, stream: IO[str] | None = None, after_s: float = 2.0, label: str = "hil") -> None:
        self.stream = stream if stream is not None else sys.stderr  # resolved now, not at import
        self.after = after_s
        self.label = label
        self.t0: float | None = None   # set at the first step (setup, e.g. a node process starting, excluded)
        self.next = 0.0
        self.tty = _is_tty(self.stream)
        self._progress: Any = None
        self._task: Any = None

    def __call__(self, k: int, n: int) -> None:
        if k & 63:
            return
        now = time.perf_counter()
        if self.t0 is None:
            self.t0, self.next = now, now + self.after
            return
        if now < self.next:
            return
        if self.tty:
            if self._progress is None:
                self._progress = _rich(self.stream, bar=True, counts=False)
                self._progress.start()
                self._task = self._progress.add_task(f"{self.label}: steps", total=n)
            self._progress.update(self._task, completed=k + 1)
            self.next = now + 0.2
            return
        self.next = now + 5.0
        frac = (k + 1) / n
        eta = (now - self.t0) * (1 - frac) / frac
        print(f"{self.label}: step {k + 1}/{n} ({100 * frac:.1f} %), {now - self.t0:.0f} s elapsed, ~{eta:.0f} s left",
              file=self.stream, flush=True)

    def close(self) -> None:
        if self._progress is not None:
            self._progress.stop()
            self._progress = None


class Ticker:
    """Context manager for a long call without stages: a live spinner ``<label>  0:00:12`` on a terminal;
    in a log, one line with the time it took once it is done (nothing when it fails: its error is the line)."""

    def __init__(self, label: str, stream: IO[str] | None = None) -> None:
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.tty = _is_tty(self.stream)
        self._progress: Any = None
        self._t0 = 0.0

    def __enter__(self) -> Ticker:
        self._t0 = time.perf_counter()
        if self.tty:
            self._progress = _rich(self.stream, bar=False, counts=False)
            self._progress.start()
            self._progress.add_task(self.label, total=None)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._progress is not None:
            self._progress.stop()
        elif exc[0] is None:
            print(f"{self.label}: done in {time.perf_counter() - self._t0:.1f} s", file=self.stream, flush=True)


class TaskProgress:
    """``on_progress(done, total, what)`` of a batch of tasks (a sweep, a campaign): a live bar ``<prefix>  ━━━
    done/total  elapsed  eta`` on a terminal; in a log, a line every ``every_s`` seconds and at the end.

    Use it as a context manager around the call.
    """

    def __init__(self, prefix: str, stream: IO[str] | None = None, every_s: float = 5.0) -> None:
        self.prefix = prefix
        self.stream = stream if stream is not None else sys.stderr
        self.tty = _is_tty(self.stream)
        self.every = every_s
        self.t0 = time.perf_counter()
        self.next = self.t0
        self.last: tuple[int, int] = (0, 0)
        self._progress: Any = _rich(self.stream, bar=True, counts=True) if self.tty else None
        self._task: Any = None

    def __enter__(self) -> TaskProgress:
        self.t0 = self.next = time.perf_counter()
        if self._progress is not None:
            self._progress.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._progress is not None:
            self._progress.stop()
        elif exc[0] is None and self.last[1]:
            self._line(*self.last, "done")

    def _line(self, done: int, total: int, what: str) -> None:
        el = time.perf_counter() - self.t0
        print(f"{self.prefix}: {done}/{total} tasks ({el:.0f} s elapsed) {what}", file=self.stream, flush=True)

    def __call__(self, done: int, total: int, what: str) -> None:
        self.last = (done, total)
        if self._progress is not None:
            if self._task is None:
                self._task = self._progress.add_task(self.prefix, total=total)
            self._progress.update(self._task, completed=done, total=total, description=f"{self.prefix}: {what}")
            return
        now = time.perf_counter()
        if now >= self.next and done < total:
            self.next = now + self.every
            self._line(done, total, what)
