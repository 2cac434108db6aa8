"""Lockstep hardware-in-the-loop: the plant emulator and the firmware replica, talking only over CAN.

Two nodes, each with its own endpoint of the same bus (:func:`can_bus.factory.open_bus`; by default
a private python-can virtual channel), exchange nothing but frames:

* the **plant node** (:class:`hil.plant.PlantEmulator` and its own :class:`~can_bus.codec.Codec`)
  sends ``PlantSensors`` at every step ``k`` (the DBC quantisation is the codec's), plus
  ``PlantStatus`` every 10 steps; it then *waits* for the ``ActuatorCmd`` of step ``k`` (lockstep),
  checks its E2E protection, decodes it, registers it with ``plant.command(k, u)`` (the plant applies
  it one delay later) and integrates to ``(k + 1) Ts``;
* the **firmware node** (:class:`firmware_model.loop.FirmwareLoop`, its own codec) waits for the
  sensor frame of step ``k``, ticks at virtual time ``k Ts`` and sends what the tick returns
  (``ActuatorCmd``, and ``CtrlStatus`` every 10 ticks).

Time is virtual (``k Ts``), so a run is deterministic: the same :class:`Scenario` gives the same
signals, metrics and CAN frames.  The two nodes are run alternately in one thread (a cooperative
lockstep schedule); neither reads the other's objects.  An *uncontrolled* run has no firmware node
(zero force) and is the reference for comparisons.

With ``faults`` (a :class:`hil.faults.FaultPlan`; lockstep, in-process firmware) the plant node's
transmitted frames pass through a :class:`hil.faults.FaultInjector` (lost, corrupted, repeated,
out-of-range sensor frames; firmware restarts); a step whose sensor frame was lost is still ticked
by the firmware, on what did arrive, and ``metrics.json`` records ``faults_injected``.

Examples
--------
>>> sc = Scenario(controller="uncontrolled", road="bump", duration=0.05)   # doctest: +SKIP
>>> res = run_scenario(sc, runs_dir=tmp)                                      # doctest: +SKIP
>>> res.run_dir.name, res.steps, res.partial                                 # doctest: +SKIP
('none-bump-...', 50, False)
"""

from __future__ import annotations

import collections
import hashlib
import json
import logging
import math
import os
import re
import shutil
import struct
import tempfile
import time
import uuid
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import can
import numpy as np

from can_bus.codec import Codec
from can_bus.e2e import E2EMonitor
from can_bus.factory import open_bus, resolve_spec
from can_bus.frames import CtrlMode, PlantSensors, PlantStatus
from hil.faults import FaultInjector, FaultPlan
from hil.firmware_node import FIRMWARE_IMPLS, LockstepServer, make_firmware, status_dict
from hil.outputs import (
    CAN_LOG_FILE,
    METRICS_FILE,
    SIGNALS_FILE,
    CanLog,
    make_run_dir,
    write_json,
    write_signals_csv,
)
from hil.plant import DelaySchedule, PlantEmulator
from suspension_core.errors import BusTimeoutError, ConfigError
from vehicle.metrics import ConstraintLimits, RideMetrics

__all__ = [
    "FIRMWARE_IMPLS",
    "INT_COLUMNS",
    "FIRMWARE_PLACES",
    "PLANT_IMPLS",
    "MODES",
    "PLANT_STATUS_PERIOD",
    "ROADS",
    "ROAD_CLASSES",
    "SIGNAL_COLUMNS",
    "UNCONTROLLED",
    "RunResult",
    "Scenario",
    "parse_delay",
    "pipeline_depth",
    "build_world",
    "open_run_dir",
    "resolve_bus",
    "write_outputs",
    "ride_metrics",
    "run_scenario",
]

log = logging.getLogger(__name__)

#: the ``controller`` value of a run without firmware (zero force)
UNCONTROLLED = "uncontrolled"
ROADS = ("bump", "random")
ROAD_CLASSES = tuple("ABCDEFGH")
#: PlantStatus is sent every this many steps
PLANT_STATUS_PERIOD = 10
#: how long a node waits for the other's frame of the same step (wall clock) before giving up
LOCKSTEP_TIMEOUT_S = 2.0
#: driving modes of :func:`run_scenario`
MODES = ("lockstep", "realtime")
#: where the firmware node may run
FIRMWARE_PLACES = ("inprocess", "process")
#: the plant emulators: Python (:class:`hil.plant.PlantEmulator`) or compiled (:class:`hil.cplant.CPlantEmulator`)
PLANT_IMPLS = ("python", "c")
#: real time: the plant stops collecting commands this long before the next sample, to integrate
RT_GUARD_S = 2.5e-4
#: real time: the wait for the next sample instant busy-polls its last this many seconds
RT_SPIN_S = 3e-4
#: longest scenario accepted (s)
MAX_DURATION_S = 3600.0

#: ``signals.csv`` columns (``mode``: -1 no controller, else the ActuatorCmd mode 0 INIT, 1 ACTIVE, 2 FAIL_SAFE)
SIGNAL_COLUMNS = (
    "t", "zsf_zuf", "zsr_zur", "dzsf", "dzsr", "zuf_zrf", "zur_zrr", "dzuf", "dzur",
    "road_vel_f", "road_vel_r", "u_cmd_f", "u_cmd_r", "u_applied_f", "u_applied_r", "tau",
    "d2zc", "d2phi", "defl_f", "defl_r", "tyre_defl_f", "tyre_defl_r", "tyre_load_f", "tyre_load_r",
    "sat_f", "sat_r", "mode",
)
#: the integer columns of signals.csv
INT_COLUMNS = ("sat_f", "sat_r", "mode")


def _finite_positive(name: str, v: Any, unit: str, hi: float = math.inf) -> None:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not 0 < v <= hi:
        lim = f"in (0, {hi:g}]" if math.isfinite(hi) else "> 0"
        raise ConfigError(f"scenario {name} = {v!r}: expected a finite number {lim} {unit}".rstrip())


@dataclass(frozen=True)
class Scenario:
    """One HIL run.

    Parameters
    ----------
    controller : str or path
        a ``gain.json`` path, or ``"uncontrolled"`` (no firmware, zero force).
    road : {"bump", "random"}
        the bump of eq. 63 (front wheel at 1 s) or an ISO 8608 random road (eq. 64).
    road_class : str
        ISO 8608 class A-H (random road only).
    seed : int
        random-road seed (and the ``random`` delay's).
    speed : float, optional
        forward speed, m/s (default: the configuration's).  The firmware keeps the preview delay it
        was exported for (nominal speed).
    mass : float, optional
        actual body mass, kg (default: the nominal one).
    delay : DelaySchedule
        actuator delay (default: 7.5 + 2.5 sin(t/25) ms).
    duration : float
        simulated time, s.
    label : str, optional
        controller label used in the run id (default: from the gain's folder, e.g. ``I``).
    """

    controller: str | os.PathLike = UNCONTROLLED
    road: str = "bump"
    road_class: str = "B"
    seed: int = 1
    speed: float | None = None
    mass: float | None = None
    delay: DelaySchedule = field(default_factory=DelaySchedule)
    duration: float = 20.0
    label: str | None = None

    def __post_init__(self) -> None:
        c = self.controller
        if not isinstance(c, (str, os.PathLike)) or (isinstance(c, str) and not c.strip()):
            raise ConfigError(f"scenario controller = {c!r}: expected a gain.json path or {UNCONTROLLED!r}")
        if self.road not in ROADS:
            raise ConfigError(f"scenario road = {self.road!r}: expected one of {', '.join(ROADS)}")
        if not isinstance(self.road_class, str) or self.road_class.upper() not in ROAD_CLASSES:
            raise ConfigError(f"scenario road class = {self.road_class!r}: expected one of A-H")
        object.__setattr__(self, "road_class", self.road_class.upper())
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"scenario seed = {self.seed!r}: expected an integer >= 0")
        if self.speed is not None:
            _finite_positive("speed", self.speed, "m/s", 100.0)
        if self.mass is not None:
            _finite_positive("mass", self.mass, "kg", 1e5)
        _finite_positive("duration", self.duration, "s", MAX_DURATION_S)
        if not isinstance(self.delay, DelaySchedule):
            raise ConfigError(f"scenario delay = {self.delay!r}: expected a DelaySchedule")

    @property
    def controlled(self) -> bool:
        """False for the uncontrolled reference run."""
        return not (isinstance(self.controller, str) and self.controller == UNCONTROLLED)

    @property
    def gain_path(self) -> Path | None:
        return Path(self.controller) if self.controlled else None

    @property
    def controller_label(self) -> str:
        if self.label:
            return self.label
        if not self.controlled:
            return "none"
        parent = Path(self.controller).resolve().parent.name   # build/pang2019_I/gain.json -> I
        return parent.rsplit("_", 1)[-1] if "_" in parent else (parent or "gain")

    @property
    def name(self) -> str:
        """Human part of the run id, e.g. ``I-random-B1`` or ``none-bump``."""
        road = "bump" if self.road == "bump" else f"random-{self.road_class}{self.seed}"
        return f"{self.controller_label}-{road}"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description (what ``metrics.json`` records and the run id hashes)."""
        d = asdict(self)
        d["controller"] = str(self.controller)
        d["delay"] = asdict(self.delay)
        return d

    def digest(self) -> str:
        """Short hash of the scenario and of the gain file's content."""
        h = hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode())
        if self.controlled:
            try:
                h.update(Path(self.controller).read_bytes())
            except OSError:
                pass
        return h.hexdigest()[:8]


def parse_delay(spec: str, seed: int = 0) -> DelaySchedule:
    """``sine`` | ``zero`` | ``constant:<ms>`` | ``random[:<lo ms>:<hi ms>]`` -> :class:`DelaySchedule`.

    Examples
    --------
    >>> parse_delay("constant:7.5").mean
    0.0075
    >>> parse_delay("random:5:10", seed=3).hi
    0.01
    """
    parts = str(spec).strip().lower().split(":")
    kind, args = parts[0], parts[1:]
    try:
        vals = [float(a) * 1e-3 for a in args]
    except ValueError:
        raise ConfigError(f"delay {spec!r}: values must be numbers of milliseconds") from None
    if kind in ("sine", "zero") and not vals:
        return DelaySchedule(kind=kind)
    if kind == "constant" and len(vals) == 1:
        return DelaySchedule(kind="constant", mean=vals[0])
    if kind == "random" and len(vals) in (0, 2):
        return DelaySchedule(kind="random", seed=seed, **({"lo": vals[0], "hi": vals[1]} if vals else {}))
    raise ConfigError(f"delay {spec!r}: expected sine, zero, constant:<ms> or random[:<lo ms>:<hi ms>]")


@dataclass(frozen=True)
class RunResult:
    """What :func:`run_scenario` produced."""

    run_dir: Path
    steps: int
    partial: bool
    metrics: dict[str, Any]
    files: dict[str, Path]
    #: the signals as written to ``signals.csv`` (columns :data:`SIGNAL_COLUMNS`), kept so that a caller
    #: need not read the file back
    signals: np.ndarray | None = field(default=None, repr=False, compare=False)

    @property
    def ride(self) -> dict[str, Any] | None:
        return self.metrics.get("ride")


# ---------------------------------------------------------------------------------------------- nodes
class _PlantNode:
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
        if lean:
            sensors = codec.encode_values("PlantSensors", PlantSensors.values_from_states(x, vel, k))
        else:
            sensors = codec.encode(PlantSensors.from_states(x, vel, k))
        sensors.timestamp = t
        msgs.append(sensors)
        return msgs

    def _babble(self, frames: list[can.Message]) -> None:
        """Send a babbling node's frames (fault injection) from its own bus endpoint; they reach the
        plant, too, which logs them as received and counts them as foreign.  The endpoint's own
        receive queue is emptied every step (it never reads, and would otherwise grow for ever)."""
        b = self.babbler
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
            vals = self.codec.decode_values(msg, self.monitor, now=t)   # ActuatorCmd's fields: uf, ur, mode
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


class _FirmwareNode(LockstepServer):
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


# ---------------------------------------------------------------------------------------------- runner
def resolve_bus(bus: str | None) -> tuple[str, dict[str, Any]]:
    """Resolve the user's bus choice: ``virtual`` -> a private virtual channel (timestamps preserved);
    a bare SocketCAN interface name such as ``vcan0`` -> ``socketcan:vcan0``."""
    if bus is None or bus == "virtual":
        return f"virtual:hil-{uuid.uuid4().hex[:12]}", {"preserve_timestamps": True}
    if isinstance(bus, str) and re.fullmatch(r"v?can\d{1,3}", bus.strip()):
        bus = f"socketcan:{bus.strip()}"
    spec = resolve_spec(bus)
    if spec.interface == "virtual":
        return f"virtual:{spec.channel}", {"preserve_timestamps": True}
    return bus, {}


def open_run_dir(scenario: Scenario, runs_dir: str | Path, name: str | None,
                 faults: FaultPlan | None = None) -> tuple[Path, dict[str, Path]]:
    """Make the run's folder and name its files: ``(run_dir, {"signals", "can_log", "metrics"})``.

    The default id is ``<scenario name>-<scenario digest>`` (with faults ``<scenario name>-faults-<hash of
    the scenario and the plan>``), suffixed if taken; a ``name`` given is refused if taken.
    """
    default_name = f"{scenario.name}-{scenario.digest()}"
    if faults is not None:
        fh = hashlib.sha256(f"{scenario.digest()}|{faults.spec()}".encode()).hexdigest()[:8]
        default_name = f"{scenario.name}-faults-{fh}"
    run_dir = make_run_dir(runs_dir, name or default_name, user_given=name is not None)
    return run_dir, {"signals": run_dir / SIGNALS_FILE, "can_log": run_dir / CAN_LOG_FILE,
                     "metrics": run_dir / METRICS_FILE}


def build_world(scenario: Scenario, cfg: Any) -> tuple[Any, Any, Any, ConstraintLimits]:
    """What a run of ``scenario`` under configuration ``cfg`` is made of: ``(vehicle, road, design, limits)``
    -- the vehicle at the scenario's speed, its road, the firmware's fixed-point design as exported (None
    uncontrolled) and the constraint limits at the scenario's mass."""
    from vehicle.road import Bump, RandomRoad

    vehicle = cfg.vehicle
    if scenario.speed is not None:
        vehicle = replace(vehicle, speed_kmh=scenario.speed * 3.6)
    v = vehicle.speed
    if scenario.road == "bump":
        road = Bump(speed=v)
    else:
        road = RandomRoad.generate(scenario.road_class, speed=v, duration=scenario.duration + 1.0, seed=scenario.seed)
    design = None
    if scenario.controlled:
        from codegen.fixedpoint import design_from_artifact
        from synthesis.artifact import read_gain

        art = read_gain(scenario.gain_path)
        # the firmware as exported: preview delay of the configuration's (nominal) speed
        design = design_from_artifact(art, cfg.controller.Ts, cfg.vehicle.preview_delay, cfg.design.umax)
    limits = ConstraintLimits.from_params(vehicle, scenario.mass, zmax=cfg.design.zmax, umax=cfg.design.umax)
    return vehicle, road, design, limits


def run_scenario(scenario: Scenario, *, config: Any = None, bus: str | None = "virtual",
                 runs_dir: str | Path = "runs", name: str | None = None,
                 on_step: Callable[[int, int], None] | None = None, codec_factory: Callable[[], Codec] = Codec,
                 mode: str = "lockstep", firmware: str | None = None, faults: FaultPlan | None = None,
                 firmware_impl: str = "replica", plant_impl: str = "python") -> RunResult:
    """Run ``scenario`` and write ``runs/<id>/``.

    Parameters
    ----------
    scenario : Scenario
    config : ProjectConfig, optional
        default :func:`suspension_core.config.load_config` (the embedded default).
    bus : str, optional
        ``"virtual"`` (a private in-process channel, default), ``virtual:<name>``,
        ``socketcan:<ifname>``, or None/``"auto"`` (see :func:`can_bus.factory.open_bus`).
    runs_dir : path
        parent of the run folder.
    name : str, optional
        run id (refused if taken); default ``<scenario.name>-<hash>`` (suffixed if taken).
    on_step : callable, optional
        ``on_step(k, n)`` after every step (progress; raising KeyboardInterrupt stops the run).
    codec_factory : callable
        makes each node's codec (default :class:`can_bus.codec.Codec`).
    mode : {"lockstep", "realtime"}
        lockstep: virtual time, deterministic, as fast as the nodes go (the plant waits for the
        actuator frame of step ``k``); realtime: the plant samples on the wall clock every Ts and
        applies whatever arrived (commands are issued at their reception time, so the loop's own
        latency adds to tau); cycle jitter, deadline misses and command latency are recorded.
    firmware : {"inprocess", "process"}, optional
        where the firmware node runs: in this process (the virtual bus: cooperatively in lockstep,
        in a thread in real time) or as a separate process (``python -m hil.firmware_node``; needs
        SocketCAN).  Default: ``process`` on SocketCAN, ``inprocess`` on the virtual bus.
    faults : FaultPlan, optional
        faults injected into the frames the plant sends, and firmware restarts
        (:mod:`hil.faults`); lockstep with an in-process firmware only.  ``metrics.json`` records
        them under ``faults_injected``.
    firmware_impl : {"replica", "c"}
        the firmware the node runs: the Python replica (:class:`firmware_model.loop.FirmwareLoop`,
        default) or the generated C loop (``suspension_fw.c`` rendered from the gain and compiled for
        this host, called through ctypes: :class:`firmware_model.c_loop.CFirmwareLoop`).  Both take
        and send the same frames; ``metrics.json`` records which ran (``timing.firmware_impl``).
    plant_impl : {"python", "c"}
        the plant emulator: :class:`hil.plant.PlantEmulator` (default) or its compiled twin
        :class:`hil.cplant.CPlantEmulator` (the same integrator in C, states equal to ~1e-16 relative;
        random and bump roads), recorded as ``timing.plant_impl``.

    Returns
    -------
    RunResult
        ``partial`` is True when the run was interrupted (Ctrl-C): what was logged is kept.

    Raises
    ------
    ConfigError, ArtifactError, BusError
    """
    if config is None:
        from suspension_core.config import load_config

        config = load_config()
    if mode not in MODES:
        raise ConfigError(f"HIL mode {mode!r}: expected one of {', '.join(MODES)}")
    if scenario.controlled and not scenario.gain_path.is_file():
        raise ConfigError(f"gain file {str(scenario.gain_path)!r} not found")
    spec, bus_kw = resolve_bus(bus)
    virtual = spec.startswith("virtual:")
    if firmware is None:
        firmware = "inprocess" if virtual else "process"
    if firmware not in FIRMWARE_PLACES:
        raise ConfigError(f"firmware placement {firmware!r}: expected one of {', '.join(FIRMWARE_PLACES)}")
    if firmware_impl not in FIRMWARE_IMPLS:
        raise ConfigError(f"firmware implementation {firmware_impl!r}: expected one of {', '.join(FIRMWARE_IMPLS)}")
    if plant_impl not in PLANT_IMPLS:
        raise ConfigError(f"plant implementation {plant_impl!r}: expected one of {', '.join(PLANT_IMPLS)}")
    if firmware == "process" and virtual:
        raise ConfigError(f"firmware = 'process' over {bus or 'virtual'!r}: the virtual bus is in-process; "
                          "separate processes need SocketCAN (--bus socketcan:vcan0)")
    if faults is not None:
        if not isinstance(faults, FaultPlan):
            raise ConfigError(f"faults = {faults!r}: expected a FaultPlan (hil.faults.parse_faults)")
        if not scenario.controlled:
            raise ConfigError("faults with controller 'uncontrolled': fault injection needs a firmware node")
        if mode != "lockstep" or firmware != "inprocess":
            raise ConfigError(f"faults with mode {mode!r} and firmware {firmware!r}: fault injection is "
                              "available in lockstep with an in-process firmware only (the virtual bus)")
    Ts = float(config.controller.Ts)
    n = round(scenario.duration / Ts)
    injector = None
    if faults is not None:
        injector = FaultInjector(faults, codec_factory(), Ts, n, config.can)   # validates the plan against the run
    vehicle, road, design, limits = build_world(scenario, config)
    if plant_impl == "c":
        from hil.cplant import CPlantEmulator

        plant = CPlantEmulator(vehicle, road, scenario.delay, Ts, float(config.design.umax), ms=scenario.mass)
    else:
        plant = PlantEmulator(vehicle, road, scenario.delay, Ts, float(config.design.umax), ms=scenario.mass)
    run_dir, files = open_run_dir(scenario, runs_dir, name, faults)
    rows = _Rows(n)
    state = _RunState()
    fw_status: dict[str, Any] | None = None
    fw = None
    try:
        pcodec = injector.codec if injector is not None else codec_factory()
        if scenario.controlled and firmware == "inprocess":
            # set-up, as the plant's above, before the timed run: the C firmware is rendered and loaded from
            # the build cache (tens of ms), the replica built
            fw = make_firmware(design, firmware_impl, codec=codec_factory())
    except Exception:
        shutil.rmtree(run_dir, ignore_errors=True)   # leave no empty run folder behind
        raise
    wall0 = time.perf_counter()

    try:
        with CanLog(files["can_log"]) as canlog, open_bus(spec, **bus_kw) as bus_p, \
                tempfile.TemporaryDirectory(prefix="hil-node-") as node_dir:
            pnode = _PlantNode(plant, bus_p, pcodec, canlog, scenario.controlled, injector)
            proc = fw_bus = None
            try:
                if fw is not None:
                    fw_bus = open_bus(spec, **bus_kw)
                elif scenario.controlled:
                    from hil.firmware_node import FirmwareProcess

                    proc = FirmwareProcess(scenario.gain_path, spec, mode, n, Ts, config.vehicle.preview_delay,
                                           float(config.design.umax), node_dir, lockstep_timeout_s=LOCKSTEP_TIMEOUT_S,
                                           impl=firmware_impl)
                    proc.start()
                try:
                    if mode == "lockstep":
                        fnode = _FirmwareNode(fw, fw_bus, fw.codec) if fw is not None else None
                        if injector is not None and fnode is not None:
                            fnode.tx_filter = injector.filter_commands
                            if faults.babble:
                                pnode.babbler = open_bus(spec, **bus_kw)
                        _lockstep(pnode, fnode, plant, n, Ts, rows, on_step, state, external=proc is not None)
                    else:
                        _realtime(pnode, plant, n, Ts, rows, on_step, state, fw, fw_bus)
                except KeyboardInterrupt:
                    state.interrupted = True
                    log.warning("interrupted at step %d of %d: keeping the partial run", len(rows), n)
                if fw is not None:
                    fw_status = status_dict(fw)
                elif proc is not None:
                    out = proc.stop() if state.interrupted else proc.finish()
                    fw_status = out["status"] if out else None
                    proc = None
            finally:
                if proc is not None:
                    proc.kill()
                if fw_bus is not None:
                    fw_bus.shutdown()
                if pnode.babbler is not None:
                    pnode.babbler.shutdown()
    except Exception:
        if not rows:   # failed while setting up: leave no empty run folder behind
            shutil.rmtree(run_dir, ignore_errors=True)
        raise
    wall = time.perf_counter() - wall0
    timing = dict(mode=mode, firmware=(firmware if scenario.controlled else None),
                  firmware_impl=(firmware_impl if scenario.controlled else None), plant_impl=plant_impl,
                  wall_time_s=wall,
                  plant_node_s=state.t_plant, firmware_node_s=state.t_fw, **state.realtime_stats(Ts))
    steps = len(rows)
    write_csv = None
    if plant_impl == "c":   # compiled code was chosen: its CSV writer too (the same bytes)
        from hil.engine import write_signals_csv_c

        def write_csv(path, d):
            write_signals_csv_c(path, d, SIGNAL_COLUMNS, INT_COLUMNS)
    metrics, data = _finish(scenario, rows, plant, road, limits, files, steps, n, state.interrupted, fw_status, pnode,
                            canlog, timing, spec, Ts, injector, write_csv)
    return RunResult(run_dir=run_dir, steps=steps, partial=state.interrupted, metrics=metrics, files=files,
                     signals=data)


@dataclass
class _RunState:
    """What the driving loops accumulate besides the signal rows."""

    interrupted: bool = False
    t_plant: float = 0.0
    t_fw: float = 0.0
    jitter: list[float] = field(default_factory=list)      # real time: cycle start - schedule (s)
    latency: list[float] = field(default_factory=list)     # real time: sensor frame sent -> command received (s)
    misses: int = 0       # real time: no ActuatorCmd within the period of its sample
    overruns: int = 0     # real time: the cycle's work ended after the next sample instant

    def realtime_stats(self, Ts: float) -> dict[str, Any]:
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


class _Rows:
    """The signal rows of a run, in a buffer allocated (and touched) once at the start, so that a long
    run's memory does not grow as it goes: what grows after the start is a leak (the soak checks it)."""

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
        n = self.n
        if n >= self._cap:
            raise IndexError(f"row {n} of a buffer of {self._cap} rows")
        self._pack_into(self._view, n * self._row_bytes, *row)
        self.n = n + 1

    def __len__(self) -> int:
        return self.n

    def __bool__(self) -> bool:
        return self.n > 0

    def array(self) -> np.ndarray:
        return self.buf[:self.n]


def _record(rows: _Rows, t: float, s: Any, u: tuple[float, float], mode: int) -> None:
    fa = s.force_applied
    rows.append((t, *s.x.tolist(), s.road_vel_front, u[0], u[1], float(fa[0]), float(fa[1]), s.tau,
                 int(s.saturated[0]), int(s.saturated[1]), mode))


def _lockstep(pnode: _PlantNode, fnode: _FirmwareNode | None, plant: PlantEmulator, n: int, Ts: float,
              rows: _Rows, on_step: Callable[[int, int], None] | None, state: _RunState,
              external: bool) -> None:
    """Virtual time: emit sample k, let the firmware answer (here or in its process), integrate."""
    if external:
        _lockstep_pipelined(pnode, plant, n, Ts, rows, on_step)
        return
    pc = time.perf_counter
    controlled = fnode is not None
    injector = pnode.injector
    if controlled and injector is None:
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


def _lockstep_plain(pnode: _PlantNode, fnode: _FirmwareNode, plant: PlantEmulator, n: int, Ts: float,
                    rows: _Rows, on_step: Callable[[int, int], None] | None, state: _RunState) -> None:
    """:func:`_lockstep` of a controlled run without fault injection: the same calls in the same order,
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


def _lockstep_pipelined(pnode: _PlantNode, plant: PlantEmulator, n: int, Ts: float, rows: _Rows,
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


def _realtime(pnode: _PlantNode, plant: PlantEmulator, n: int, Ts: float, rows: _Rows,
              on_step: Callable[[int, int], None] | None, state: _RunState, fw: Any, fw_bus: Any) -> None:
    """Wall clock: sample every Ts, collect what arrives during the period, integrate, repeat."""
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


def ride_metrics(t: np.ndarray, X: np.ndarray, u_applied: np.ndarray, acc: np.ndarray,
                 limits: ConstraintLimits) -> dict[str, Any]:
    """:class:`~vehicle.metrics.RideMetrics` of sampled signals, as a dict (what ``metrics.json`` holds)."""
    return RideMetrics.from_signals(t, {"d2zc": acc[:, 0], "d2phi": acc[:, 1], "deflection": X[:, 0:2],
                                        "tyre_deflection": X[:, 4:6], "force": u_applied}, limits).to_dict()


def _finish(scenario, rows, plant, road, limits, files, steps, n, interrupted, fw_status, pnode, canlog, timing, spec,
            Ts, injector=None, write_csv=None) -> tuple[dict[str, Any], np.ndarray]:
    e2e: dict[str, Any] = {"plant": {"actuator_bad_frames": pnode.bad_cmd, "foreign_frames": pnode.foreign,
                                     **{f"actuator_{k}": v for k, v in asdict(pnode.monitor.counters).items()}}}
    if fw_status is not None:
        e2e["firmware"] = fw_status
    if scenario.controlled:
        e2e["ctrl_status_frame"] = pnode.ctrl_status
    return write_outputs(scenario, rows.array(), plant, road, limits, files, n, interrupted, e2e, canlog.frames, timing,
                         spec, Ts, injector.summary() if injector is not None else None, write_csv)


def write_outputs(scenario: Scenario, rows: np.ndarray, plant: Any, road: Any, limits: ConstraintLimits,
                  files: dict[str, Path], n: int, interrupted: bool, e2e: dict[str, Any], can_frames: int,
                  timing: dict[str, Any], spec: str, Ts: float, faults_summary: dict[str, Any] | None = None,
                  write_csv: Callable[[Path, np.ndarray], None] | None = None) -> tuple[dict[str, Any], np.ndarray]:
    """``signals.csv`` and ``metrics.json`` of a finished (or interrupted) run; returns the metrics and the
    signal array as written (:data:`SIGNAL_COLUMNS`).

    Parameters
    ----------
    rows : ndarray
        the recorded rows (one per step: t, the 8 states, front road velocity, commanded and applied
        forces, tau, saturation flags, mode).
    plant : PlantEmulator or CPlantEmulator
        for the wheelbase delay and the body accelerations.
    e2e : dict
        the run's E2E counters (``metrics.json`` -> ``e2e``).
    timing : dict
        ``wall_time_s``, ``plant_node_s``, ``firmware_node_s`` and what else the driver recorded; the
        per-step figures are added.
    faults_summary : dict, optional
        ``metrics.json`` -> ``faults_injected``.
    write_csv : callable, optional
        ``write_csv(path, data)``, byte for byte :func:`hil.outputs.write_signals_csv` (default: that);
        the compiled engine passes its C formatter.
    """
    arr = rows
    steps = len(arr)
    t = arr[:, 0]
    X = arr[:, 1:9]
    road_f = arr[:, 9]
    road_r = np.asarray(road.velocity(t - plant.d), dtype=float).reshape(-1) if steps else np.zeros(0)
    ucmd, uapp, tau = arr[:, 10:12], arr[:, 12:14], arr[:, 14]
    sat, mode = arr[:, 15:17], arr[:, 17]
    acc = plant.body_accelerations(X, uapp)
    defl, tyre = X[:, 0:2], X[:, 4:6]
    kt = np.asarray(limits.kt)
    load = np.asarray(limits.static_tyre_loads) - kt * tyre
    data = np.column_stack([t, X, road_f, road_r, ucmd, uapp, tau, acc, defl, tyre, load, sat, mode]) if steps \
        else np.zeros((0, len(SIGNAL_COLUMNS)))
    if write_csv is None:
        write_signals_csv(files["signals"], SIGNAL_COLUMNS, data, INT_COLUMNS)
    else:
        write_csv(files["signals"], data)
    ride = ride_metrics(t, X, uapp, acc, limits) if steps >= 2 else None
    wall = timing["wall_time_s"]
    sim = steps * Ts
    timing.update(steps=steps, simulated_s=sim, steps_per_s=steps / wall if wall > 0 else None,
                  real_time_factor=sim / wall if wall > 0 else None,
                  us_per_step=1e6 * wall / steps if steps else None,
                  # plant node: emulator + its encodes/decodes + bus + CAN log; firmware node: tick + its bus I/O
                  plant_node_us_per_step=1e6 * timing["plant_node_s"] / steps if steps else None,
                  firmware_node_us_per_step=1e6 * timing["firmware_node_s"] / steps if steps else None)
    metrics = {"format": "suspension-hil-metrics/1", "run_id": files["metrics"].parent.name,
               "partial": interrupted, "steps": steps, "steps_planned": n, "bus": spec.split(":")[0],
               "scenario": scenario.to_dict(), "ride": ride, "e2e": e2e, "can_frames": can_frames,
               "timing": timing}
    if faults_summary is not None:
        metrics["faults_injected"] = faults_summary
    write_json(files["metrics"], metrics)
    return metrics, data
