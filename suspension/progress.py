"""The CLI's progress channels: an elapsed-time ticker for long library calls (:class:`Ticker`) and the
step progress line of a HIL run (:class:`StepProgress`)."""

from __future__ import annotations

import sys
import threading
import time

__all__ = ["Ticker", "StepProgress"]


class Ticker:
    """Context manager printing ``<label>: 12 s`` on stderr every ``every`` seconds (1 s on a terminal, 5 s in a log).

    On a terminal the line is rewritten in place; in a log a new line is printed.
    """

    def __init__(self, label: str, every: float | None = None, stream=None):
        self.label = label
        self.stream = stream or sys.stderr
        self._stop = threading.Event()
        self._t0 = 0.0
        self._thread: threading.Thread | None = None
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.every = every if every is not None else (1.0 if self._tty else 5.0)

    def _run(self) -> None:
        while not self._stop.wait(self.every):
            el = time.perf_counter() - self._t0
            end = "\r" if self._tty else "\n"
            print(f"{self.label}: {el:.0f} s elapsed", end=end, file=self.stream, flush=True)

    def __enter__(self) -> Ticker:
        self._t0 = time.perf_counter()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread:
            self._thread.join()
        if self._tty:
            print(" " * 60, end="\r", file=self.stream, flush=True)


class StepProgress:
    """``on_step(k, n)`` of a HIL run: one stderr line with a bar, the percentage and the estimated time left,
    rewritten at most every 0.5 s on a terminal (a new line every 5 s in a log), for runs longer than
    ``after_s`` of wall time."""

    def __init__(self, stream=None, after_s: float = 2.0) -> None:
        self.stream = stream if stream is not None else sys.stderr  # resolved now, not at import
        self.after = after_s
        self.t0: float | None = None   # set at the first step (setup, e.g. a node process starting, excluded)
        self.next = 0.0
        self.shown = False
        self.tty = bool(getattr(stream, "isatty", lambda: False)())

    def __call__(self, k: int, n: int) -> None:
        if k & 63:
            return
        now = time.perf_counter()
        if self.t0 is None:
            self.t0, self.next = now, now + self.after
            return
        if now < self.next:
            return
        self.next = now + (0.5 if self.tty else 5.0)
        frac = (k + 1) / n
        eta = (now - self.t0) * (1 - frac) / frac
        bar = "#" * int(30 * frac)
        print(f"hil: [{bar:<30}] {100 * frac:5.1f} %  eta {eta:4.0f} s", end="\r" if self.tty else "\n",
              file=self.stream, flush=True)
        self.shown = True

    def close(self) -> None:
        if self.shown and self.tty:
            print(" " * 70, end="\r", file=self.stream, flush=True)
