"""The loops that drive the two nodes of a HIL run (:mod:`hil.nodes`) step by step, and what they record.

* :func:`lockstep`: virtual time ``k Ts``; emit sample ``k``, let the firmware answer (in this process,
  cooperatively, or in its own process, pipelined by :func:`pipeline_depth`), integrate.  Deterministic:
  the same scenario gives the same rows and the same frames.
* :func:`realtime`: the wall clock; sample every ``Ts``, collect what arrives during the period (the
  in-process firmware in a thread), integrate.  Cycle jitter, deadline misses and command latency go to
  :class:`RunState`.

Each step's row goes to :class:`Rows`, which :func:`hil.outputs.write_outputs` turns into ``signals.csv``.
"""

from __future__ import annotations

import collections
import math
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hil.nodes import FirmwareNode, PlantNode
from hil.plant import DelaySchedule, PlantEmulator

__all__ = ["RT_GUARD_S", "RT_SPIN_S", "Rows", "RunState", "lockstep", "pipeline_depth", "realtime"]

#: real time: the plant stops collecting commands this long before the next sample, to integrate
RT_GUARD_S = 2.5e-4
#: real time: the wait for the next sample instant busy-polls its last this many seconds
RT_SPIN_S = 3e-4


@dataclass
class RunState:
    """What the driving loops accumulate besides the signal rows."""

    interrupted: bool = False
    t_plant: float = 0.0
    t_fw: float = 0.0
    jitter: list[float] = field(default_factory=list)      # real time: cycle start - schedule (s)
    latency: list[float] = field(default_factory=list)     # real time: sensor frame sent -> command received (s)
    misses: int = 0       # real time: no ActuatorCmd within the period of its sample
    overruns: int = 0     # real time: the cycle's work ended after the next sample instant

    def realtime_stats(self, Ts: float) -> dict[str, Any]:
        """The real-time figures of ``metrics.json`` ``timing`` (empty for a lockstep run)."""
        if not self.jitter:
            return {}
        j = np.asarray(self.jitter) * 1e6
        out: dict[str, Any] = {
            "cycle_jitter_us": {"p50": float(np.percentile(j, 50)), "p99": float(np.percentile(j, 99)),
                                "max": float(j.max()), "mean": float(j.mean())},
            "deadline_misses": self.misses, "overruns": self.overruns, "period_us": Ts * 1e6}
        if self.latency:
            lat = np.asarray(self.latency) * 1e6
            out["command_latency_us"] = {"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)),
                                         "max": float(lat.max())}
        return out


class Rows:
    """The signal rows of a run, in a buffer allocated (and touched) once at the start, so that a long
    run's memory does not grow as it goes: what grows after the start is a leak (the soak checks it)."""

    #: t, the 8 states, front road velocity, commanded and applied forces, tau, saturation flags, mode
    COLUMNS = 1 + 8 + 1 + 2 + 2 + 1 + 2 + 1

    def __init__(self, n: int) -> None:
        self.buf = np.full((max(0, n), self.COLUMNS), np.nan)
        self.n = 0
        self._cap = max(0, n)
        # a row is written straight into the buffer's bytes: the same float64 values as ``buf[i] = row``
        self._view = self.buf.reshape(-1).view(np.uint8)
        self._pack_into = struct.Struct(f"={self.COLUMNS}d").pack_into
        self._row_bytes = 8 * self.COLUMNS

    def append(self, row: tuple) -> None:
        """Add one step's row (:attr:`COLUMNS` values)."""
        n = self.n
        if n >= self._cap:
            raise IndexError(f"row {n} of a buffer of {self._cap} rows")
        self._pack_into(self._view, n * self._row_bytes, *row)   # type: ignore[arg-type]  # an ndarray is a buffer (numpy's 3.11 stubs lack __buffer__)
        self.n = n + 1

    def __len__(self) -> int:
        return self.n

    def __bool__(self) -> bool:
        return self.n > 0

    def array(self) -> np.ndarray:
        """The rows recorded so far (a view of the buffer)."""
        return self.buf[:self.n]


def _record(rows: Rows, t: float, s: Any, u: tuple[float, float], mode: int) -> None:
    fa = s.force_applied
    rows.append((t, *s.x.tolist(), s.road_vel_front, u[0], u[1], float(fa[0]), float(fa[1]), s.tau,
                 int(s.saturated[0]), int(s.saturated[1]), mode))


def lockstep(pnode: PlantNode, fnode: FirmwareNode | None, plant: PlantEmulator, n: int, Ts: float,
             rows: Rows, on_step: Callable[[int, int], None] | None, state: RunState,
             external: bool) -> None:
    """Virtual time: emit sample k, let the firmware answer (here or in its process), integrate.

    Parameters
    ----------
    pnode : PlantNode
        the plant's node (with its fault injector, if any).
    fnode : FirmwareNode or None
        the in-process firmware node; None for an uncontrolled run or a firmware in its own process.
    plant : PlantEmulator or CPlantEmulator
        the plant ``pnode`` drives.
    n : int
        steps to run.
    Ts : float
        step, s.
    rows : Rows
        where each step's row goes.
    on_step : callable or None
        ``on_step(k, n)`` after every step.
    state : RunState
        the node times are added to it.
    external : bool
        the firmware runs in its own process: the plant runs ahead by :func:`pipeline_depth`.
    """
    if external:
        _lockstep_pipelined(pnode, plant, n, Ts, rows, on_step)
        return
    pc = time.perf_counter
    controlled = fnode is not None
    injector = pnode.injector
    if fnode is not None and injector is None:
        _lockstep_plain(pnode, fnode, plant, n, Ts, rows, on_step, state)
        return
    for k in range(n):
        t = k * Ts
        a = pc()
        s = pnode.emit(k, t)
        b = pc()
        if fnode is not None:
            if injector is not None and injector.restart_at(k):
                injector.restart_status.append(fnode.restart())
            if pnode.sensor_sent:
                fnode.step(k, t)
            else:
                fnode.step_without_sensors(k, t)
        c = pc()
        if not controlled:
            u = (0.0, 0.0)
        elif injector is not None and not injector.cmd_sent:
            u = pnode.receive_none(k, t)
        else:
            u = pnode.receive(k, t)
        plant.advance()
        d = pc()
        state.t_plant += (b - a) + (d - c)
        state.t_fw += c - b
        _record(rows, t, s, u, pnode.last_mode)
        if on_step is not None:
            on_step(k, n)


def _lockstep_plain(pnode: PlantNode, fnode: FirmwareNode, plant: PlantEmulator, n: int, Ts: float,
                    rows: Rows, on_step: Callable[[int, int], None] | None, state: RunState) -> None:
    """:func:`lockstep` of a controlled run without fault injection: the same calls in the same order,
    with the methods looked up once."""
    pc = time.perf_counter
    step, receive, advance, append = fnode.step, pnode.receive, plant.advance, rows.append
    if hasattr(plant, "sample_row"):   # the sample as plain values (no arrays, no sample object)
        emit = pnode.emit_row
    else:
        def emit(k: int, t: float) -> tuple:
            s = pnode.emit(k, t)
            fa = s.force_applied
            return pnode.last_x, s.road_vel_front, float(fa[0]), float(fa[1]), s.tau, s.saturated[0], s.saturated[1]
    # a plant that registers a command and integrates in one call (the compiled one) gets the step's command so
    command_advance = getattr(plant, "command_advance", None)
    pnode.defer_command = command_advance is not None
    t_plant = t_fw = 0.0
    try:
        for k in range(n):
            t = k * Ts
            a = pc()
            x, vel, f0, f1, tau, sat_f, sat_r = emit(k, t)
            b = pc()
            step(k, t)
            c = pc()
            u = receive(k, t)
            cmd = pnode.deferred
            if cmd is None:
                advance()
            else:   # = plant.command(j, u); plant.advance()
                pnode.deferred = None
                assert command_advance is not None   # defer_command
                pnode.last_arrival = command_advance(*cmd)
            d = pc()
            t_plant += (b - a) + (d - c)
            t_fw += c - b
            append((t, *x, vel, u[0], u[1], f0, f1, tau, int(sat_f), int(sat_r), pnode.last_mode))   # _record
            if on_step is not None:
                on_step(k, n)
    finally:   # also when interrupted: the partial run keeps its timing
        pnode.defer_command = False
        state.t_plant += t_plant
        state.t_fw += t_fw


def pipeline_depth(delay: DelaySchedule, Ts: float) -> int:
    """How many steps the plant may run ahead of the firmware without changing anything.

    A command computed from sample ``j`` acts from ``a_j >= j Ts + tau_lo`` on (``tau_lo`` the
    schedule's smallest delay).  Integrating ``[k Ts, (k + 1) Ts]`` and taking sample ``k + 1`` need
    the commands with ``a_j <= (k + 1) Ts``, i.e. ``j <= k + 1 - tau_lo / Ts``; the plant may run
    ``depth = -floor(1 - tau_lo / Ts)`` steps ahead (0: plain lockstep; 4 for tau >= 5 ms at 1 ms).

    Examples
    --------
    >>> pipeline_depth(DelaySchedule(), 1e-3), pipeline_depth(DelaySchedule(kind="zero"), 1e-3)
    (4, 0)
    """
    lo = {"zero": 0.0, "constant": delay.mean, "sine": delay.mean - abs(delay.amplitude),
          "random": delay.lo}[delay.kind]
    return max(0, -math.floor(1.0 - lo / Ts + 1e-9))


def _lockstep_pipelined(pnode: PlantNode, plant: PlantEmulator, n: int, Ts: float, rows: Rows,
                        on_step: Callable[[int, int], None] | None) -> None:
    """Lockstep with the firmware in another process, pipelined by the known least delay.

    The plant sends the sensor frame of step ``k`` and integrates ``[k Ts, (k + 1) Ts]`` as soon as
    it holds every command that can act in it (:func:`pipeline_depth`): the commands of the last
    ``depth`` steps are still in flight, so the two processes do not wait for each other at every
    step (on a real kernel they run on two cores; inside user-mode Linux, where a process switch is
    what a step costs, they switch ``depth`` times less often).  Every command is still registered as
    issued at its own step, checked to act no earlier than now, and the signals and the CAN log are
    written in step order: the results are identical to the unpipelined run (a test compares them).
    """
    depth = pipeline_depth(plant.delay, Ts)
    pending: collections.deque[tuple[float, Any]] = collections.deque()
    j = 0

    def take() -> None:
        nonlocal j
        tj, sj = pending.popleft()
        pnode.log_deferred()
        pnode.last_arrival = None
        u = pnode.receive(j, tj)
        a = pnode.last_arrival
        if depth and a is not None and a <= plant.t + 1e-12:   # the depth rule guarantees this never happens
            raise RuntimeError(f"step {j}: its command acts at {a:.6f} s, before the pipelined plant's time "
                               f"{plant.t:.6f} s (depth {depth})")
        _record(rows, tj, sj, u, pnode.last_mode)
        if on_step is not None:
            on_step(j, n)
        j += 1

    for k in range(n):
        t = k * Ts
        pending.append((t, pnode.emit(k, t, defer_log=True)))
        while j <= k - depth:
            take()
        plant.advance()
    while pending:
        take()


def realtime(pnode: PlantNode, plant: PlantEmulator, n: int, Ts: float, rows: Rows,
             on_step: Callable[[int, int], None] | None, state: RunState, fw: Any, fw_bus: Any) -> None:
    """Wall clock: sample every Ts, collect what arrives during the period, integrate, repeat.

    Parameters
    ----------
    pnode, plant, n, Ts, rows, on_step
        as :func:`lockstep`'s.
    state : RunState
        gets the cycle jitter, the command latency, the deadline misses and the overruns.
    fw : firmware loop or None
        the in-process firmware, served in a thread (:func:`hil.firmware_node.serve_realtime`) on
        ``fw_bus``; None when there is none or it runs in its own process.
    fw_bus : can.BusABC or None
        the firmware's bus endpoint.
    """
    import sys
    import threading

    from hil.firmware_node import serve_realtime

    clock = time.perf_counter
    stop = threading.Event()
    errors: list[BaseException] = []
    thread = None
    if fw is not None:
        def _serve() -> None:
            try:
                serve_realtime(fw, fw_bus, steps=n, idle_s=max(1.0, 50 * Ts), should_stop=stop.is_set)
            except BaseException as exc:   # reported in the plant's thread
                errors.append(exc)

        thread = threading.Thread(target=_serve, name="hil-firmware", daemon=True)
    switch = sys.getswitchinterval()
    sys.setswitchinterval(1e-4)   # the two nodes share the GIL: hand over within 0.1 ms, not 5 ms
    try:
        if thread is not None:
            thread.start()
        start = clock() + 0.05
        controlled = pnode.controlled
        for k in range(n):
            target = start + k * Ts
            pnode.poll(target, clock, start, spin_s=RT_SPIN_S)
            now = clock()
            state.jitter.append(now - target)
            t = k * Ts
            s = pnode.emit(k, now - start)
            sent = clock()
            got = pnode.poll(target + Ts - RT_GUARD_S, clock, start, until_command=True) if controlled else None
            if controlled:
                if got is None:
                    state.misses += 1
                else:
                    state.latency.append(got - sent)
            plant.advance()
            if clock() > target + Ts:
                state.overruns += 1
            _record(rows, t, s, pnode.last_cmd if controlled else (0.0, 0.0), pnode.last_mode)
            if errors:
                raise errors[0]
            if on_step is not None:
                on_step(k, n)
    finally:
        stop.set()
        if thread is not None:
            thread.join(timeout=5.0)
        sys.setswitchinterval(switch)
    if errors:
        raise errors[0]
