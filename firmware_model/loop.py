"""The ECU's firmware loop around the controller step: CAN in, E2E and plausibility, modes, CAN out.

One :meth:`FirmwareLoop.tick` is one control period ``Ts``.  It can be driven in-process, tick by tick
(``tick(now, frames) -> [can.Message]``, for a lockstep HIL or a fault campaign), or over any
python-can bus in real time with :meth:`FirmwareLoop.run` (python-can's in-process virtual bus by
default).  The controller core is the bit-exact :class:`~firmware_model.replica.Replica` by default;
any object with the same interface (e.g. :class:`~firmware_model.c_core.CCore`, the compiled C
through ctypes) can be plugged in, so the C and the replica can be run under the same frame sequence.

Each tick
---------
1. **Receive.**  Every ``PlantSensors`` frame received since the last tick is E2E-checked by one
   :class:`~can_bus.e2e.E2EMonitor` (CRC-8H2F, alive counter, via :meth:`can_bus.codec.Codec.decode`
   with the tick time as reception time) and decoded to raw integers through the DBC.  Frames with
   other identifiers are ignored (counted in :attr:`LoopStatus.foreign_frames`).  A frame is **bad**
   when E2E refuses it (wrong CRC or length, repeated counter, counter step > ``max_delta_counter``) or
   it cannot be decoded (error/remote frame with the sensor identifier).  An E2E-valid frame is
   **out of range** when a raw value lies outside its DBC signal range or outside the plausibility
   envelope :data:`PLAUSIBLE_RAW` (``PLAUSIBILITY_MARGIN`` x :data:`codegen.sizing.ENVELOPE`); its data
   is never used.  Of the remaining (good) frames the latest is the sample of this tick.
2. **Faults** (checked in this order, each one enters FAIL_SAFE from INIT or ACTIVE):

   * *sensor timeout*: no good frame for :data:`SENSOR_TIMEOUT_TICKS` consecutive ticks (3 Ts) after
     the first good frame since the last init; one timeout episode is counted per silence;
   * *E2E errors*: more than :data:`E2E_MAX_BAD_FRAMES` bad frames within the last
     :data:`E2E_WINDOW_TICKS` ticks (this one included);
   * *out of range*: any out-of-range frame in this tick (:data:`OUT_OF_RANGE_TRIP` = 1).

3. **Mode and step.**

   * INIT: with a sample, ``step()`` (the core becomes ACTIVE); without one, nothing runs and the
     command is the state's force (0 N after init), mode INIT.  No timeout before the first sample.
   * ACTIVE: ``step()`` on the sample; a tick without one (before the timeout) steps on the last
     good sample again (sample hold), so that the preview filter stays aligned with time.
   * FAIL_SAFE: ``fail_safe()`` every tick: the forces ramp to 0 N by ``RAMP_RAW`` per tick (150 LSB
     = 15 N per ms, 0.1 s from umax) and eta is frozen.  **Recovery**: after
     :data:`RECOVERY_GOOD_FRAMES` consecutive ticks each with a good sample and no bad or
     out-of-range frame, and once the ramp has reached 0 N on both forces, the loop calls ``init()``
     (eta = 0, force = 0: the preview filter restarts from rest) and steps on that tick's sample:
     ACTIVE again, and the E2E window is cleared.  The generated C has no other way out of FAIL_SAFE
     (only ``suspension_ctrl_init`` leaves it), so the C firmware loop does exactly the same: it calls
     ``suspension_ctrl_init`` and then ``suspension_ctrl_step``.

4. **Send** ``ActuatorCmd`` every tick (mode, ForceF, ForceR; counter and CRC filled by
   :meth:`~can_bus.codec.Codec.encode_raw`), and ``CtrlStatus`` every :data:`STATUS_PERIOD_TICKS`
   ticks (on ticks 10, 20, ...) with the mode and the fault counters, each saturating at 65535:
   ``CrcErrors`` (E2E CRC/length errors + undecodable frames), ``CounterJumps`` and
   ``RepeatedCounters`` (the E2E monitor's), ``Timeouts`` (episodes, as defined above) and
   ``OutOfRange`` (frames).

The thresholds are the constants below (defined in :mod:`codegen.loop_rules`, which the generated C
loop ``suspension_fw.c`` is rendered from, and re-exported here) and can be changed together through
:class:`LoopRules`.
Everything is deterministic: the tick outcome depends only on the frames and the tick count (the
``now`` argument only timestamps the monitor and the outgoing frames).

Examples
--------
>>> import numpy as np
>>> from can_bus.codec import Codec
>>> from can_bus.frames import PlantSensors
>>> from codegen.fixedpoint import design_fixed_point
>>> d = design_fixed_point(np.full((2, 8), 1000.0), ["x"] * 8, Ts=1e-3, preview_delay=0.224,
...                        umax=1500.0, preview=False)
>>> fw, plant = FirmwareLoop(d), Codec()
>>> out = fw.tick(0.0, [plant.encode(PlantSensors.from_states([1e-3] + [0.0] * 7, 0.0, 0))])
>>> [m.arbitration_id for m in out], fw.mode.name, fw.codec.decode(out[0]).value.uf
([256], 'ACTIVE', 1.0)
>>> for k in range(1, 4):                                        # sensors silent for 3 ticks
...     out = fw.tick(k * 1e-3, [])
>>> fw.mode.name, fw.status.timeouts
('FAIL_SAFE', 1)
"""

from __future__ import annotations

import collections
import logging
import operator
import time
import types
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import can

from can_bus.codec import Codec
from can_bus.e2e import E2EMonitor, E2EStatus
from can_bus.frames import CtrlMode
from codegen.fixedpoint import FixedPointDesign
from codegen.loop_rules import (
    COUNTER_SATURATION,
    E2E_MAX_BAD_FRAMES,
    E2E_WINDOW_TICKS,
    MAX_DELTA_COUNTER,
    OUT_OF_RANGE_TRIP,
    PLAUSIBILITY_MARGIN,
    PLAUSIBLE_RAW,
    RECOVERY_GOOD_FRAMES,
    SENSOR_TIMEOUT_TICKS,
    STATUS_PERIOD_TICKS,
    LoopRules,
    sensor_raw_limits,
)
from codegen.schedule import ScheduledDesign
from codegen.sizing import SENSOR_SIGNALS
from firmware_model.replica import Replica, ReplicaState
from suspension_core.errors import BusError, SignalRangeError

__all__ = [
    "SENSOR_TIMEOUT_TICKS", "E2E_WINDOW_TICKS", "E2E_MAX_BAD_FRAMES", "OUT_OF_RANGE_TRIP",
    "RECOVERY_GOOD_FRAMES", "STATUS_PERIOD_TICKS", "PLAUSIBILITY_MARGIN", "MAX_DELTA_COUNTER",
    "COUNTER_SATURATION", "PLAUSIBLE_RAW", "FaultReason", "LoopRules", "LoopStatus", "TickReport",
    "ControllerCore", "FirmwareLoop", "sensor_raw_limits",
]

log = logging.getLogger(__name__)

_ACTIVE, _FAIL_SAFE = CtrlMode.ACTIVE, CtrlMode.FAIL_SAFE   # (an enum's class attribute costs a look-up)


class FaultReason:
    """Why the loop entered FAIL_SAFE (string constants, also found in :attr:`TickReport.fault`)."""

    TIMEOUT = "sensor_timeout"
    E2E = "e2e_errors"
    OUT_OF_RANGE = "out_of_range"


@dataclass(frozen=True)
class LoopStatus:
    """Counters of the loop since construction (or :meth:`FirmwareLoop.reset`).

    ``crc_errors``, ``counter_jumps``, ``repeated_counters``, ``timeouts``, ``out_of_range`` are the
    (unsaturated) values behind the ``CtrlStatus`` signals.
    """

    ticks: int
    mode: CtrlMode
    crc_errors: int
    counter_jumps: int
    repeated_counters: int
    wrong_sequence: int
    lost_frames: int
    timeouts: int
    out_of_range: int
    bad_frames: int
    foreign_frames: int
    fail_safe_entries: int
    recoveries: int
    good_run: int
    last_fault: str | None


@dataclass(frozen=True)
class TickReport:
    """What one tick did.

    Attributes
    ----------
    tick : int
        tick index (0 for the first).
    now : float
    mode : CtrlMode
        mode after the tick (as sent in ActuatorCmd).
    force : tuple of int
        command sent, raw.
    sample : tuple of int or None
        the nine raw inputs used by ``step()`` (the held sample on a hold tick), None if none ran.
    fresh : bool
        a good frame arrived in this tick.
    bad, out_of_range : int
        bad / out-of-range frames received in this tick.
    fault : str or None
        the :class:`FaultReason` that entered FAIL_SAFE in this tick.
    recovered : bool
        the loop left FAIL_SAFE in this tick (init + step).
    status_sent : bool
    """

    tick: int
    now: float
    mode: CtrlMode
    force: tuple[int, int]
    sample: tuple[int, ...] | None
    fresh: bool
    bad: int
    out_of_range: int
    fault: str | None
    recovered: bool
    status_sent: bool

    def __init__(self, tick: int, now: float, mode: CtrlMode, force: tuple[int, int], sample: tuple[int, ...] | None,
                 fresh: bool, bad: int, out_of_range: int, fault: str | None, recovered: bool,
                 status_sent: bool) -> None:
        # written out (the generated signature): a frozen dataclass's generated __init__ sets every
        # field through object.__setattr__, 3-4x slower, and every tick makes one report
        self.__dict__.update(tick=tick, now=now, mode=mode, force=force, sample=sample, fresh=fresh, bad=bad,
                             out_of_range=out_of_range, fault=fault, recovered=recovered, status_sent=status_sent)


class ControllerCore(Protocol):
    """What the loop needs from the controller (the generated C's API): :class:`Replica`, ``CCore``."""

    def init(self) -> None: ...

    def step(self, inputs: Sequence[int]) -> tuple[CtrlMode, tuple[int, int]]: ...

    def fail_safe(self) -> tuple[CtrlMode, tuple[int, int]]: ...

    @property
    def state(self) -> ReplicaState: ...


class FirmwareLoop:
    """The ECU loop: receive, check, control, send; one :meth:`tick` per period.

    Parameters
    ----------
    design : FixedPointDesign or ScheduledDesign
        the controller's fixed-point design (gives ``Ts``).
    core : ControllerCore, optional
        the step implementation (default: a new :class:`Replica` of ``design``; a speed schedule's needs its
        core, :class:`firmware_model.sched_replica.SpeedFedCore`).  A core with ``input_signals`` gets those
        PlantSensors signals (the nine controller inputs first, e.g. then ``VehicleSpeed``).
    codec : Codec, optional
        the controller node's codec (owns the E2E senders of ActuatorCmd and CtrlStatus).
    rules : LoopRules, optional
    """

    def __init__(self, design: FixedPointDesign | ScheduledDesign, core: ControllerCore | None = None,
                 codec: Codec | None = None, rules: LoopRules | None = None) -> None:
        self.design = design
        self.Ts = float(design.Ts)
        if core is None and isinstance(design, ScheduledDesign):
            raise ValueError("a ScheduledDesign needs its core: pass core=SpeedFedCore(ScheduledReplica(design))")
        self.core: ControllerCore = core if core is not None else Replica(design)   # type: ignore[arg-type]
        self.codec = codec if codec is not None else Codec()
        self.rules = rules if rules is not None else LoopRules()
        db = self.codec.db
        self._sensors_id = db.get_message_by_name("PlantSensors").frame_id
        names = self.codec.signal_names("PlantSensors")
        #: the PlantSensors signals the core steps on, in its order: the nine controller inputs
        #: (SENSOR_SIGNALS), then whatever else a core declares as ``input_signals`` (a speed-scheduled core:
        #: VehicleSpeed)
        self.input_signals: tuple[str, ...] = tuple(getattr(self.core, "input_signals", SENSOR_SIGNALS))
        if self.input_signals[:len(SENSOR_SIGNALS)] != SENSOR_SIGNALS:
            raise ValueError(f"core input signals {self.input_signals}: expected {SENSOR_SIGNALS} first")
        #: the core's inputs out of Codec.decode_ints' integers
        self._pick_sensors = operator.itemgetter(*(names.index(n) for n in self.input_signals))
        #: a codec whose decode() is overridden (e.g. fault injection) is called through decode()
        self._decode_ints = type(self.codec).decode is Codec.decode
        # beyond the controller inputs: the DBC's range
        limits = sensor_raw_limits(self.codec, self.rules.plausibility_margin,
                                   extra=self.input_signals[len(SENSOR_SIGNALS):])
        self._lo = tuple(limits[n][0] for n in self.input_signals)
        self._hi = tuple(limits[n][1] for n in self.input_signals)
        self.raw_limits: Mapping[str, tuple[int, int]] = types.MappingProxyType(limits)
        self.monitor = E2EMonitor(self.codec.profiles["PlantSensors"],
                                  timeout_s=(self.rules.timeout_ticks - 0.5) * self.Ts,
                                  max_delta_counter=self.rules.max_delta_counter)
        self.last_report: TickReport | None = None
        self.reset()

    # -- state ---------------------------------------------------------------------------------
    def reset(self) -> None:
        """Power-on: ``init()`` the core, clear the monitor, the window and every counter."""
        self.core.init()
        self.monitor.reset()
        self._tick = 0
        self._window: collections.deque[int] = collections.deque(maxlen=self.rules.e2e_window_ticks)
        self._window_sum = 0
        self._seen_good = False
        self._missing = 0
        self._in_timeout = False
        self._last_sample: tuple[int, ...] | None = None
        self._good_run = 0
        self._n = dict(timeouts=0, out_of_range=0, malformed=0, bad=0, foreign=0, wrong_sequence=0,
                       fail_safe=0, recoveries=0)
        self._last_fault: str | None = None

    @property
    def mode(self) -> CtrlMode:
        """The core's mode."""
        return self._core_mode()

    def _core_mode(self) -> CtrlMode:
        core = self.core
        # Replica.mode is state.mode without building the state snapshot
        return core.mode if type(core) is Replica else core.state.mode

    @property
    def ticks(self) -> int:
        """Ticks run so far."""
        return self._tick

    @property
    def status(self) -> LoopStatus:
        """A snapshot of the counters."""
        c = self.monitor.counters
        n = self._n
        return LoopStatus(ticks=self._tick, mode=self.mode, crc_errors=c.crc_errors + n["malformed"],
                          counter_jumps=c.counter_jumps, repeated_counters=c.repeated_counters,
                          wrong_sequence=n["wrong_sequence"], lost_frames=c.lost_frames, timeouts=n["timeouts"],
                          out_of_range=n["out_of_range"], bad_frames=n["bad"], foreign_frames=n["foreign"],
                          fail_safe_entries=n["fail_safe"], recoveries=n["recoveries"], good_run=self._good_run,
                          last_fault=self._last_fault)

    # -- one period ----------------------------------------------------------------------------
    def _receive(self, now: float, frames: Iterable[can.Message]) -> tuple[tuple[int, ...] | None, int, int]:
        sample = None
        bad = oor = 0
        lo, hi = self._lo, self._hi
        codec, monitor, sensors_id, fast = self.codec, self.monitor, self._sensors_id, self._decode_ints
        for msg in frames:
            if msg.arbitration_id != sensors_id:
                self._n["foreign"] += 1
                continue
            if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
                self._n["malformed"] += 1
                bad += 1
                continue
            try:
                if fast:
                    e2e, ints = codec.decode_ints(msg, monitor, now=now)
                else:
                    dec = codec.decode(msg, monitor, now=now)
                    e2e, raw = dec.e2e, dec.raw
            except (BusError, SignalRangeError) as exc:  # pragma: no cover - filtered above / full-range signals
                log.debug("PlantSensors undecodable: %s", exc)
                self._n["malformed"] += 1
                bad += 1
                continue
            if not e2e.valid or (ints is None if fast else raw is None):
                if e2e.status is E2EStatus.WRONG_SEQUENCE:
                    self._n["wrong_sequence"] += 1
                bad += 1
                continue
            if fast:
                assert ints is not None   # checked above
                values = self._pick_sensors(ints)
            else:
                assert raw is not None   # checked above
                values = tuple(raw[n] for n in self.input_signals)
            # lo <= v <= hi for each
            if not (all(map(operator.le, lo, values)) and all(map(operator.le, values, hi))):
                log.debug("PlantSensors out of range: %s", values)
                oor += 1
                continue
            sample = values
        return sample, bad, oor

    def tick(self, now: float, frames: Iterable[can.Message] = ()) -> list[can.Message]:
        """Run one control period.

        Parameters
        ----------
        now : float
            time of this tick (s); used as the reception time of ``frames`` and as the timestamp of
            the frames sent.
        frames : iterable of can.Message
            everything received since the previous tick, in arrival order (any identifiers).

        Returns
        -------
        list of can.Message
            ``ActuatorCmd``, followed on every ``status_period_ticks``-th tick by ``CtrlStatus``.
        """
        rules = self.rules
        sample, bad, oor = self._receive(now, frames)
        if bad:
            self._n["bad"] += bad
        if oor:
            self._n["out_of_range"] += oor
        if len(self._window) == self._window.maxlen:
            self._window_sum -= self._window[0]
        self._window.append(bad)
        self._window_sum += bad
        fresh = sample is not None
        if fresh:
            self._missing = 0
            self._in_timeout = False
            self._seen_good = True
            self._last_sample = sample
        else:
            self._missing += 1
        timeout = self._seen_good and self._missing >= rules.timeout_ticks
        if timeout and not self._in_timeout:
            self._in_timeout = True
            self._n["timeouts"] += 1
        fault = None
        if timeout:
            fault = FaultReason.TIMEOUT
        elif self._window_sum > rules.e2e_max_bad_frames:
            fault = FaultReason.E2E
        elif oor >= rules.out_of_range_trip:
            fault = FaultReason.OUT_OF_RANGE

        mode = self._core_mode()
        used = None
        recovered = False
        entered = None
        if mode == _FAIL_SAFE:
            self._good_run = self._good_run + 1 if (fresh and bad == 0 and oor == 0 and fault is None) else 0
            if self._good_run >= rules.recovery_good_frames and self.core.state.force == (0, 0):
                self.core.init()
                self._window.clear()
                self._window_sum = 0
                assert sample is not None   # fresh
                mode, force = self.core.step(sample)
                used, recovered = sample, True
                self._good_run = 0
                self._n["recoveries"] += 1
                log.debug("tick %d: recovered from FAIL_SAFE (init + step)", self._tick)
            else:
                mode, force = self.core.fail_safe()
        elif fault is not None:
            mode, force = self.core.fail_safe()
            entered = fault
            self._good_run = 0
            self._n["fail_safe"] += 1
            self._last_fault = fault
            log.debug("tick %d: FAIL_SAFE (%s)", self._tick, fault)
        elif fresh:
            assert sample is not None
            mode, force = self.core.step(sample)
            used = sample
        elif mode == _ACTIVE and self._last_sample is not None:
            mode, force = self.core.step(self._last_sample)
            used = self._last_sample
        else:
            st = self.core.state
            mode, force = st.mode, st.force

        out = [self.codec.encode_raw("ActuatorCmd", {"Mode": int(mode), "ForceF": int(force[0]),
                                                     "ForceR": int(force[1])})]
        status_sent = (self._tick + 1) % rules.status_period_ticks == 0
        if status_sent:
            out.append(self.codec.encode_raw("CtrlStatus", self._status_raw(mode)))
        for m in out:
            m.timestamp = now
        self.last_report = TickReport(self._tick, now, mode if type(mode) is CtrlMode else CtrlMode(mode),
                                      (int(force[0]), int(force[1])), used, fresh, bad, oor, entered, recovered,
                                      status_sent)
        self._tick += 1
        return out

    def _status_raw(self, mode: int) -> dict[str, int]:
        # the LoopStatus fields behind the signals, without building the snapshots
        c = self.monitor.counters
        n = self._n
        sat = COUNTER_SATURATION
        return {"Mode": int(mode), "CrcErrors": min(sat, c.crc_errors + n["malformed"]),
                "CounterJumps": min(sat, c.counter_jumps), "RepeatedCounters": min(sat, c.repeated_counters),
                "Timeouts": min(sat, n["timeouts"]), "OutOfRange": min(sat, n["out_of_range"])}

    # -- over a bus ----------------------------------------------------------------------------
    def run(self, bus: can.BusABC | str | None = None, *, ticks: int | None = None, duration_s: float | None = None,
            clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep,
            should_stop: Callable[[], bool] | None = None) -> LoopStatus:
        """Run the loop in real time on a python-can bus: every ``Ts``, drain the receive queue, tick, send.

        Parameters
        ----------
        bus : can.BusABC, str or None
            an open bus (left open), or a :func:`can_bus.factory.open_bus` specification opened and
            shut down here (default ``"virtual:suspension"``).
        ticks, duration_s : optional
            stop after this many ticks / seconds (at least one of them, or ``should_stop``).
        clock, sleep : callables
            time source and sleep (injectable for tests).
        should_stop : callable, optional
            polled every tick; True stops the loop.

        Returns
        -------
        LoopStatus
            the counters at the end.

        Raises
        ------
        ValueError
            no stop condition was given.
        """
        if ticks is None and duration_s is None and should_stop is None:
            raise ValueError("run(): give ticks, duration_s or should_stop")
        if bus is None or isinstance(bus, str):
            from can_bus.factory import DEFAULT_VIRTUAL_CHANNEL, open_bus

            with open_bus(bus or f"virtual:{DEFAULT_VIRTUAL_CHANNEL}") as owned:
                return self._run(owned, ticks, duration_s, clock, sleep, should_stop)
        return self._run(bus, ticks, duration_s, clock, sleep, should_stop)

    def _run(self, bus: can.BusABC, ticks: int | None, duration_s: float | None, clock: Callable[[], float],
             sleep: Callable[[float], None], should_stop: Callable[[], bool] | None) -> LoopStatus:
        t0 = clock()
        deadline = t0
        n = 0
        while True:
            if ticks is not None and n >= ticks:
                break
            if duration_s is not None and deadline - t0 >= duration_s:
                break
            if should_stop is not None and should_stop():
                break
            frames = []
            while True:
                msg = bus.recv(timeout=0.0)
                if msg is None:
                    break
                frames.append(msg)
            for m in self.tick(clock(), frames):
                try:
                    bus.send(m)
                except can.CanError as exc:
                    log.warning("send of 0x%X failed: %s", m.arbitration_id, exc)
            n += 1
            deadline += self.Ts
            delay = deadline - clock()
            if delay > 0:
                sleep(delay)
            elif delay < -10 * self.Ts:
                log.debug("loop overrun by %.3f ms: resynchronising", -delay * 1e3)
                deadline = clock()
        return self.status
