"""The two nodes of a HIL run, each with its own codec and its own endpoint of the bus; they exchange nothing
but frames.

* :class:`PlantNode`, the plant's side (:class:`hil.plant.PlantEmulator` or its compiled twin), sends
  ``PlantSensors`` at every step ``k`` (the DBC quantisation is the codec's), plus ``PlantStatus`` every
  :data:`PLANT_STATUS_PERIOD` steps, through the fault injector when there is one
  (:class:`hil.injector.FaultInjector`); it checks the E2E protection of every ``ActuatorCmd``, decodes
  it and registers it with the plant (``plant.command(k, u)``: applied one delay later);
* :class:`FirmwareNode`, the ECU's side in this process: the firmware loop
  (:class:`firmware_model.loop.FirmwareLoop` or the C loop) served as
  :class:`hil.firmware_node.LockstepServer` serves it in its own process, plus what fault injection
  needs (a tick without the sensor frame, a restart).

:mod:`hil.drive` schedules them; neither reads the other's objects.
"""

from __future__ import annotations

import collections
import logging
import math
from collections.abc import Callable
from typing import Any

import can

from can_bus.codec import Codec
from can_bus.e2e import E2EMonitor
from can_bus.frames import CtrlMode, PlantSensors, PlantStatus
from hil.firmware_node import LockstepServer, status_dict
from hil.injector import FaultInjector
from hil.outputs import CanLog
from hil.plant import PlantEmulator
from suspension_core.errors import BusTimeoutError

__all__ = ["LOCKSTEP_TIMEOUT_S", "PLANT_STATUS_PERIOD", "FirmwareNode", "PlantNode"]

log = logging.getLogger(__name__)

#: PlantStatus is sent every this many steps
PLANT_STATUS_PERIOD = 10
#: how long a node waits for the other's frame of the same step (wall clock) before giving up
LOCKSTEP_TIMEOUT_S = 2.0


class PlantNode:
    """The plant side: its emulator, its codec, its bus endpoint; nothing else."""

    def __init__(self, plant: PlantEmulator, bus: can.BusABC, codec: Codec, canlog: CanLog | None,
                 controlled: bool, injector: FaultInjector | None = None) -> None:
        self.plant, self.bus, self.codec, self.canlog = plant, bus, codec, canlog
        self.injector = injector
        #: the babbling node's bus endpoint (fault injection with babble windows)
        self.babbler: can.BusABC | None = None
        #: False when the fault injector withheld the sensor frame of the last emitted step
        self.sensor_sent = True
        self.controlled = controlled
        db = codec.db
        self.id_cmd = db.get_message_by_name("ActuatorCmd").frame_id
        self.id_status = db.get_message_by_name("CtrlStatus").frame_id
        self.monitor = E2EMonitor(codec.profiles["ActuatorCmd"], timeout_s=math.inf)
        self.bad_cmd = 0
        self.foreign = 0
        self.ctrl_status: dict[str, int] | None = None
        self.last_cmd = (0.0, 0.0)
        self.last_mode = -1 if not controlled else int(CtrlMode.INIT)
        self.last_arrival: float | None = None   # arrival time of the last command registered
        self._deferred: collections.deque[tuple[float, list[can.Message]]] = collections.deque()
        # the codec's lean paths (the same frames, values, counters and errors, without the frame
        # dataclasses), unless the codec overrides encode()/decode() (then those are called)
        cls = type(codec)
        self._lean_encode = cls.encode is Codec.encode and cls.encode_values is Codec.encode_values
        self._lean_decode = (cls.decode is Codec.decode and cls.decode_values is Codec.decode_values
                             and cls.decode_ints is Codec.decode_ints)
        #: the states of the last sample emitted, as a list
        self.last_x: list[float] = []
        #: with ``defer_command``, a valid ActuatorCmd is not registered by :meth:`receive` but left here as
        #: ``(j, u)`` for the driver, who registers it with the step's integration (``plant.command_advance``)
        self.defer_command = False
        self.deferred: tuple[int, tuple[float, float]] | None = None

    def emit(self, k: int, t: float, defer_log: bool = False):
        """Send the frames of step ``k`` stamped ``t``: ``PlantStatus`` (every 10th step) first, then
        ``PlantSensors`` -- the sensor frame is the last of the step, so a node that has it has all.
        With ``defer_log`` the frames are logged by :meth:`log_deferred` (pipelined lockstep: the log
        keeps the order of steps).  With a fault injector, what is sent and logged is what it lets
        through (:attr:`sensor_sent` tells whether the sensor frame is among it)."""
        s = self.plant.sample()
        self.last_x = x = s.x.tolist()   # the states as Python floats, for the sensor frame and the signal row
        msgs = self._frames(k, t, x, s.road_vel_front, s.tau, s.saturated[0], s.saturated[1])
        if self.injector is not None:
            msgs, self.sensor_sent = self.injector.apply(k, msgs)
            if self.babbler is not None:
                self._babble(self.injector.babble_out)
            elif self.injector.babble_out:
                raise RuntimeError("babble frames without a babbling node's bus")
        for m in msgs:
            self.bus.send(m)
        if self.canlog is not None:
            if defer_log:
                self._deferred.append((t, msgs))
            else:
                for m in msgs:
                    self.canlog.write(m, t, tx=True)
        return s

    def emit_row(self, k: int, t: float) -> tuple[list[float], float, float, float, float, bool, bool]:
        """:meth:`emit` without a fault injector and with the log written at once, from the plant's
        ``sample_row()`` (the sample as plain values; see :meth:`hil.plant.PlantEmulator.sample_row`):
        the same frames, sent and logged in the same order; returns the row."""
        row = self.plant.sample_row()
        x, vel, _f0, _f1, tau, sat_f, sat_r = row
        self.last_x = x
        msgs = self._frames(k, t, x, vel, tau, sat_f, sat_r)
        bus = self.bus
        for m in msgs:
            bus.send(m)
        canlog = self.canlog
        if canlog is not None:
            for m in msgs:
                canlog.write(m, t, tx=True)
        return row

    def _frames(self, k: int, t: float, x: list[float], vel: float, tau: float, sat_f: bool,
                sat_r: bool) -> list[can.Message]:
        """The frames of step ``k`` stamped ``t``: ``PlantStatus`` (every 10th step), then ``PlantSensors``."""
        codec = self.codec
        lean = self._lean_encode   # = encode(<frame dataclass>(...)), without the dataclass
        msgs = []
        if k % PLANT_STATUS_PERIOD == 0:
            delay_us = min(65535, round(tau * 1e6))
            if lean:   # PlantStatus's fields: step, delay_us, sat_front, sat_rear
                status = codec.encode_values("PlantStatus", (k, delay_us, sat_f, sat_r))
            else:
                status = codec.encode(PlantStatus(step=k, delay_us=delay_us, sat_front=sat_f, sat_rear=sat_r))
            status.timestamp = t
            msgs.append(status)
        kmh = self.plant.speed_kmh(k * self.plant.Ts)   # the vehicle speed at the sample (VehicleSpeed)
        if lean:
            sensors = codec.encode_values("PlantSensors", PlantSensors.values_from_states(x, vel, k, kmh))
        else:
            sensors = codec.encode(PlantSensors.from_states(x, vel, k, kmh))
        sensors.timestamp = t
        msgs.append(sensors)
        return msgs

    def _babble(self, frames: list[can.Message]) -> None:
        """Send a babbling node's frames (fault injection) from its own bus endpoint; they reach the
        plant, too, which logs them as received and counts them as foreign.  The endpoint's own
        receive queue is emptied every step (it never reads, and would otherwise grow for ever)."""
        b = self.babbler
        assert b is not None   # called only with a babbler
        while b.recv(timeout=0.0) is not None:
            pass
        for m in frames:
            b.send(m)

    def receive_none(self, k: int, t: float) -> tuple[float, float]:
        """Step ``k`` whose ActuatorCmd was lost (fault injection): handle what did arrive (the
        in-process virtual bus delivers at send time); the actuator keeps its last setpoint."""
        bus = self.bus
        while True:
            msg = bus.recv(timeout=0.0)
            if msg is None:
                return self.last_cmd
            self._handle(msg, t)

    def log_deferred(self) -> None:
        """Log the oldest deferred step's transmitted frames."""
        if self.canlog is not None:
            t, msgs = self._deferred.popleft()
            for m in msgs:
                self.canlog.write(m, t, tx=True)

    def receive(self, k: int, t: float) -> tuple[float, float]:
        """Wait for the ActuatorCmd of step ``k``, handling what comes before it (the firmware sends a
        tick's CtrlStatus first), and register it with the plant."""
        bus = self.bus
        id_cmd = self.id_cmd
        while True:
            msg = bus.recv(timeout=LOCKSTEP_TIMEOUT_S)
            if msg is None:
                raise BusTimeoutError(f"step {k}: no ActuatorCmd from the firmware within {LOCKSTEP_TIMEOUT_S} s")
            if msg.arbitration_id == id_cmd:
                return self._command(msg, t)
            self._handle(msg, t)

    def _handle(self, msg: can.Message, t: float, issue: float | None = None) -> tuple[float, float] | None:
        """Process one received frame at virtual time ``t``.  A valid ActuatorCmd is registered with the
        plant as issued at step ``round(t / Ts)`` (lockstep) or at virtual time ``issue`` (real time)."""
        aid = msg.arbitration_id
        if aid not in (self.id_cmd, self.id_status):
            self.foreign += 1
            if self.canlog is not None:
                self.canlog.write(msg, t, tx=False)
            return None
        if aid == self.id_cmd:
            return self._command(msg, t, issue)
        if self.canlog is not None:
            self.canlog.write(msg, t, tx=False)
        codec = self.codec
        if self._lean_decode:   # = decode(msg).raw.as_dict() of a valid frame, without the objects
            res, ints = codec.decode_ints(msg)
            if res.valid and ints is not None:
                self.ctrl_status = dict(zip(codec.signal_names("CtrlStatus"), ints))
            return None
        dec = codec.decode(msg)
        if dec.valid and dec.raw is not None:
            self.ctrl_status = dec.raw.as_dict()
        return None

    def _command(self, msg: can.Message, t: float, issue: float | None = None) -> tuple[float, float]:
        """:meth:`_handle` of an ActuatorCmd: log it, check and decode it, register a valid one with the
        plant; returns the setpoint now acting (the last valid one)."""
        if self.canlog is not None:
            self.canlog.write(msg, t, tx=False)
        if self._lean_decode:
            vals: Any = self.codec.decode_values(msg, self.monitor, now=t)   # ActuatorCmd's fields: uf, ur, mode
        else:
            dec = self.codec.decode(msg, self.monitor, now=t)
            v = dec.value if dec.valid else None
            vals = None if v is None else (v.uf, v.ur, v.mode)
        if vals is None:
            self.bad_cmd += 1   # the actuator keeps its last setpoint
            return self.last_cmd
        uf, ur, mode = vals
        u = (float(uf), float(ur))
        self.last_cmd, self.last_mode = u, int(mode)
        plant = self.plant
        if self.defer_command and issue is None:
            self.deferred = (round(t / plant.Ts), u)
        else:
            self.last_arrival = plant.command(round(t / plant.Ts) if issue is None else issue / plant.Ts, u)
        return u


    def poll(self, until: float, clock: Callable[[], float], start: float, *, until_command: bool = False,
             spin_s: float = 0.0) -> float | None:
        """Real time: handle the frames received until wall time ``until`` (or, with ``until_command``,
        until the first ActuatorCmd); commands are issued at their reception, virtual time
        ``clock() - start``.  The last ``spin_s`` before ``until`` are busy-polled (a blocking wait
        overshoots by ~0.1 ms).  Returns the wall time of the first ActuatorCmd received, or None."""
        first = None
        bus = self.bus
        id_cmd = self.id_cmd
        while True:
            remaining = until - clock()
            if remaining > spin_s:
                msg = bus.recv(timeout=remaining - spin_s)
            elif remaining > 0:
                msg = bus.recv(timeout=0.0)
                if msg is None:
                    continue
            else:
                msg = bus.recv(timeout=0.0)
                if msg is None:
                    return first
            if msg is None:
                continue
            now = clock()
            tv = now - start
            self._handle(msg, tv, issue=tv)
            if first is None and msg.arbitration_id == id_cmd:
                first = now
                if until_command:
                    return first


class FirmwareNode(LockstepServer):
    """The ECU side in this process: the firmware loop and its own bus endpoint; nothing else
    (the same :class:`hil.firmware_node.LockstepServer` the separate node process runs)."""

    def __init__(self, fw: Any, bus: can.BusABC, codec: Codec) -> None:
        super().__init__(fw, bus, LOCKSTEP_TIMEOUT_S)

    def step_without_sensors(self, k: int, t: float) -> None:
        """Serve step ``k`` whose sensor frame was lost (fault injection): tick on whatever did arrive
        (the in-process virtual bus delivers at send time, so nothing is still on its way) and send,
        as :meth:`step` does, so that the plant gets the ActuatorCmd of step ``k`` (no deadlock)."""
        bus = self.bus
        frames: list[can.Message] = []
        while True:
            msg = bus.recv(timeout=0.0)
            if msg is None:
                break
            frames.append(msg)
        out = self.fw.tick(t, frames)
        if self.tx_filter is not None:
            out = self.tx_filter(k, out)
        for m in reversed(out):
            bus.send(m)

    def restart(self) -> dict[str, Any]:
        """Power-on reset of the firmware (fault injection); returns its counters just before."""
        before = status_dict(self.fw)
        self.fw.reset()
        log.debug("firmware restarted after %d ticks", before["ticks"])
        return before
