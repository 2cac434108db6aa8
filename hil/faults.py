"""Fault injection in the lockstep HIL: a seeded, validated plan and the injector the plant node applies.

A :class:`FaultPlan` says *what* goes wrong and *when*; a :class:`FaultInjector` (one per run) applies
it, step by step, to the frames the **plant node sends** (the firmware only ever sees frames):

========== ====================== =========================================================================
kind       spec                   effect on the frames of step ``k``
========== ====================== =========================================================================
loss       ``loss:<p>``           the PlantSensors frame is dropped with probability ``p``
burst      ``burst:<t>:<d>``      every frame of the plant (sensors and status) in ``[t, t + d)`` is lost
silence    ``silence:<t>:<d>``    the sensor frames in ``[t, t + d)`` are not sent (PlantStatus still is)
crc        ``crc:<p>``            one bit of one data byte is flipped with probability ``p``: the CRC fails
repeat     ``repeat:<p>``         the previous sensor frame is sent again instead (repeated counter)
oor        ``oor:<t>:<d>``        in ``[t, t + d)`` SuspDeflF is replaced by 2 m (out of the plausibility
                                  envelope, inside the DBC range), counter kept and CRC recomputed
restart    ``restart:<t>``        the firmware is reset (power-on ``reset()``) before its tick at ``t``
cmdloss    ``cmdloss:<p>``        the firmware's ActuatorCmd is lost with probability ``p`` (the actuator
                                  keeps its last setpoint; its E2E monitor sees the counter jump)
babble     ``babble:<t>:<d>[:<l>]`` in ``[t, t + d)`` a babbling node floods the bus with frames of identifier
                                  :data:`BABBLE_ID` (the highest priority) taking the share ``l`` of the bus
                                  time (default 1: a saturated bus).  The frames are really sent (both
                                  nodes receive them as foreign frames); the step's own frames get the
                                  remaining ``(1 - l) Ts`` of bus time, in the order they are queued and
                                  arbitrated (PlantSensors, PlantStatus, then ActuatorCmd, CtrlStatus),
                                  each worst-case frame time from :func:`can_bus.busload.frame_time_s`;
                                  a frame that does not fit is lost (starved)
seed       ``seed:<n>``           the random generator's seed (default: the scenario's)
========== ====================== =========================================================================

At most one frame fault hits a step's sensor frame; the windows (burst, silence, oor) take precedence
over the random kinds, drawn in the order loss, crc, repeat from one :class:`numpy.random.Generator`
(three draws per step whatever happens, so adding one kind does not move another's faults).  A lost
sensor frame does not stall the lockstep: the runner ticks the firmware without it.  The command
path (``cmdloss``) has its own generator (seeded from ``(seed, 1)``, one draw per step), and a babble
window starves the command path as well as the sensor path.

A delay beyond the design's tau range (15 ms, 30 ms) is not a frame fault: it is the scenario's
delay (``suspension hil --delay constant:15``), and the fault campaign (:mod:`studies.campaign`) runs it.

Examples
--------
>>> p = parse_faults("loss:0.01,burst:2.0:0.03,crc:0.001,restart:4.0", seed=3)
>>> p.loss, p.bursts, p.restarts, p.seed
(0.01, ((2.0, 0.03),), (4.0,), 3)
>>> p.spec()
'loss:0.01,crc:0.001,burst:2:0.03,restart:4,seed:3'
>>> parse_faults("loss:1.5")
Traceback (most recent call last):
    ...
suspension_core.errors.ConfigError: fault loss = 1.5: expected a probability in [0, 1]
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from can_bus.e2e import read_counter
from suspension_core.errors import ConfigError

__all__ = [
    "BABBLE_ID",
    "CAUSES",
    "FATE_CRC",
    "FATE_MISSING",
    "FATE_OK",
    "FATE_OUT_OF_RANGE",
    "FATE_REPEATED",
    "FAULT_KINDS",
    "OOR_RAW",
    "OOR_SIGNAL",
    "FateTable",
    "FaultInjector",
    "FaultPlan",
    "expected_e2e",
    "pack_fates",
    "parse_faults",
    "precompute_fates",
    "unpack_fates",
]

log = logging.getLogger(__name__)

#: the kinds counted in ``metrics.json`` ``faults_injected.counts``
FAULT_KINDS = ("lost", "burst_lost", "silenced", "crc_corrupted", "repeated", "out_of_range", "restarts",
               "status_lost", "cmd_lost", "babble_steps", "babble_frames", "starved_sensors", "starved_status",
               "starved_cmd", "starved_ctrl_status")
#: what became of a step's sensor frame or command (:attr:`FaultInjector.sensor_fate`, ``cmd_fate``)
FATE_OK, FATE_MISSING, FATE_CRC, FATE_REPEATED, FATE_OUT_OF_RANGE = range(5)
#: identifier of the babbling node's frames: 0x001 wins arbitration against every frame of the DBC
BABBLE_ID = 0x001
#: payload of a babbling frame (8 bytes, sent as a CAN FD frame with bit-rate switch on an FD bus)
BABBLE_LENGTH = 8
#: the sensor signal an ``oor`` window overwrites, and its raw value (2.0 m at 1 nm: 4x the 0.5 m envelope)
OOR_SIGNAL = "SuspDeflF"
OOR_RAW = 2_000_000_000
#: longest window / latest time accepted (s)
_MAX_T = 3600.0


def _prob(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not 0.0 <= v <= 1.0:
        raise ConfigError(f"fault {name} = {v!r}: expected a probability in [0, 1]")
    return float(v)


def _time(name: str, v: Any, positive: bool = False) -> float:
    ok = not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v) and \
        (0.0 < v if positive else 0.0 <= v) and v <= _MAX_T
    if not ok:
        lim = f"in (0, {_MAX_T:g}]" if positive else f"in [0, {_MAX_T:g}]"
        raise ConfigError(f"fault {name} = {v!r}: expected a finite time {lim} s")
    return float(v)


def _windows(name: str, ws: Any) -> tuple[tuple[float, float], ...]:
    try:
        items = tuple(ws)
    except TypeError:
        raise ConfigError(f"fault {name} windows = {ws!r}: expected a sequence of (start s, duration s)") from None
    out = []
    for w in items:
        if not isinstance(w, Sequence) or isinstance(w, str) or len(w) != 2:
            raise ConfigError(f"fault {name} window = {w!r}: expected (start s, duration s)")
        out.append((_time(f"{name} start", w[0]), _time(f"{name} duration", w[1], positive=True)))
    return tuple(sorted(out))


@dataclass(frozen=True)
class FaultPlan:
    """What to inject into a HIL run (see the module docstring for each kind).

    Parameters
    ----------
    seed : int
        seed of the random kinds (loss, crc, repeat); the same plan and seed give the same faults.
    loss, crc, repeat : float
        per-sensor-frame probabilities in [0, 1].
    bursts, silences, out_of_range : tuple of (start s, duration s)
        windows.
    restarts : tuple of float
        firmware restart times, s.
    cmd_loss : float
        per-ActuatorCmd loss probability.
    babble : tuple of (start s, duration s, load)
        babbling-node windows and the share of bus time they take, in (0, 1].
    """

    seed: int = 0
    loss: float = 0.0
    crc: float = 0.0
    repeat: float = 0.0
    bursts: tuple[tuple[float, float], ...] = ()
    silences: tuple[tuple[float, float], ...] = ()
    out_of_range: tuple[tuple[float, float], ...] = ()
    restarts: tuple[float, ...] = field(default=())
    cmd_loss: float = 0.0
    babble: tuple[tuple[float, float, float], ...] = ()

    def __post_init__(self) -> None:
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ConfigError(f"fault seed = {self.seed!r}: expected an integer >= 0")
        object.__setattr__(self, "seed", int(self.seed))
        for name in ("loss", "crc", "repeat"):
            object.__setattr__(self, name, _prob(name, getattr(self, name)))
        object.__setattr__(self, "cmd_loss", _prob("cmdloss", self.cmd_loss))
        object.__setattr__(self, "babble", _babble_windows(self.babble))
        if self.loss + self.crc + self.repeat > 1.0 + 1e-12:
            raise ConfigError(f"fault loss + crc + repeat = {self.loss + self.crc + self.repeat:g}: expected <= 1")
        object.__setattr__(self, "bursts", _windows("burst", self.bursts))
        object.__setattr__(self, "silences", _windows("silence", self.silences))
        object.__setattr__(self, "out_of_range", _windows("oor", self.out_of_range))
        try:
            rs = tuple(self.restarts)
        except TypeError:
            raise ConfigError(f"fault restarts = {self.restarts!r}: expected a sequence of times (s)") from None
        object.__setattr__(self, "restarts", tuple(sorted(_time("restart", r) for r in rs)))

    @property
    def empty(self) -> bool:
        """True when the plan injects nothing."""
        return not (self.loss or self.crc or self.repeat or self.bursts or self.silences or self.out_of_range
                    or self.restarts or self.cmd_loss or self.babble)

    def spec(self) -> str:
        """The plan as a :func:`parse_faults` string (canonical order)."""
        parts = [f"{k}:{getattr(self, k):g}" for k in ("loss", "crc", "repeat") if getattr(self, k)]
        for key, ws in (("burst", self.bursts), ("silence", self.silences), ("oor", self.out_of_range)):
            parts += [f"{key}:{a:g}:{d:g}" for a, d in ws]
        parts += [f"restart:{r:g}" for r in self.restarts]
        if self.cmd_loss:
            parts.append(f"cmdloss:{self.cmd_loss:g}")
        parts += [f"babble:{a:g}:{d:g}:{ld:g}" for a, d, ld in self.babble]
        parts.append(f"seed:{self.seed}")
        return ",".join(parts)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description."""
        return {"spec": self.spec(), "seed": self.seed, "loss": self.loss, "crc": self.crc, "repeat": self.repeat,
                "bursts": [list(w) for w in self.bursts], "silences": [list(w) for w in self.silences],
                "out_of_range": [list(w) for w in self.out_of_range], "restarts": list(self.restarts),
                "cmd_loss": self.cmd_loss, "babble": [list(w) for w in self.babble]}


_PROB_KINDS = ("loss", "crc", "repeat")
_WINDOW_KINDS = {"burst": "bursts", "silence": "silences", "oor": "out_of_range"}
_EXPECTED = ("loss:<p>, crc:<p>, repeat:<p>, burst:<t s>:<d s>, silence:<t s>:<d s>, oor:<t s>:<d s>, "
             "restart:<t s>, cmdloss:<p>, babble:<t s>:<d s>[:<load>], seed:<n>")


def parse_faults(spec: str, seed: int = 0) -> FaultPlan:
    """``loss:0.01,burst:2.0:0.03,crc:0.001,silence:5.0:0.02,oor:3.0:0.005,restart:4.0`` -> :class:`FaultPlan`.

    Items are comma-separated; windows and restarts may repeat; ``seed:<n>`` overrides ``seed``.

    Raises
    ------
    ConfigError
        one line naming the offending item and what was expected.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise ConfigError(f"faults {spec!r}: expected comma-separated items ({_EXPECTED})")
    kw: dict[str, Any] = {"seed": seed, "bursts": [], "silences": [], "out_of_range": [], "restarts": [],
                          "babble": []}
    seen: set[str] = set()
    for item in spec.split(","):
        item = item.strip().lower()
        if not item:
            continue
        kind, *args = item.split(":")
        try:
            if kind == "seed" and len(args) == 1:
                vals = [int(args[0])]
            else:
                vals = [float(a) for a in args]
        except ValueError:
            raise ConfigError(f"fault item {item!r}: the values must be numbers") from None
        if kind in _PROB_KINDS or kind == "seed":
            if len(vals) != 1:
                raise ConfigError(f"fault item {item!r}: expected {kind}:<{'n' if kind == 'seed' else 'p'}>")
            if kind in seen:
                raise ConfigError(f"fault item {item!r}: {kind} given twice")
            seen.add(kind)
            kw[kind] = vals[0]
        elif kind in _WINDOW_KINDS:
            if len(vals) != 2:
                raise ConfigError(f"fault item {item!r}: expected {kind}:<start s>:<duration s>")
            kw[_WINDOW_KINDS[kind]].append((vals[0], vals[1]))
        elif kind == "cmdloss":
            if len(vals) != 1:
                raise ConfigError(f"fault item {item!r}: expected cmdloss:<p>")
            if kind in seen:
                raise ConfigError(f"fault item {item!r}: {kind} given twice")
            seen.add(kind)
            kw["cmd_loss"] = vals[0]
        elif kind == "babble":
            if len(vals) not in (2, 3):
                raise ConfigError(f"fault item {item!r}: expected babble:<start s>:<duration s>[:<load in (0, 1]>]")
            kw["babble"].append((vals[0], vals[1], vals[2] if len(vals) == 3 else 1.0))
        elif kind == "restart":
            if len(vals) != 1:
                raise ConfigError(f"fault item {item!r}: expected restart:<t s>")
            kw["restarts"].append(vals[0])
        else:
            raise ConfigError(f"fault kind {kind!r} in {item!r}: expected one of {_EXPECTED}")
    plan = FaultPlan(**kw)
    if plan.empty:
        raise ConfigError(f"faults {spec!r}: injects nothing (expected {_EXPECTED})")
    return plan


def _babble_windows(ws: Any) -> tuple[tuple[float, float, float], ...]:
    try:
        items = tuple(ws)
    except TypeError:
        raise ConfigError(f"fault babble windows = {ws!r}: expected a sequence of (start s, duration s, load)") \
            from None
    out = []
    for w in items:
        if not isinstance(w, Sequence) or isinstance(w, str) or len(w) != 3:
            raise ConfigError(f"fault babble window = {w!r}: expected (start s, duration s, load)")
        load = w[2]
        if isinstance(load, bool) or not isinstance(load, (int, float)) or not (math.isfinite(load) and 0 < load <= 1):
            raise ConfigError(f"fault babble load = {load!r}: expected a share of the bus time in (0, 1]")
        out.append((_time("babble start", w[0]), _time("babble duration", w[1], positive=True), float(load)))
    return tuple(sorted(out))


def _window_steps(name: str, ws: tuple[tuple[float, float], ...], Ts: float, n: int) -> list[tuple[int, int]]:
    out = []
    for a, d in ws:
        k0, m = round(a / Ts), round(d / Ts)
        if m < 1:
            raise ConfigError(f"fault {name} window ({a:g} s, {d:g} s): expected a duration >= Ts = {Ts:g} s")
        if k0 >= n:
            raise ConfigError(f"fault {name} window ({a:g} s, {d:g} s): starts after the run's {n * Ts:g} s")
        out.append((k0, min(n, k0 + m)))
    return out


def _in(k: int, ws: list[tuple[int, int]]) -> bool:
    return any(a <= k < b for a, b in ws)


class FaultInjector:
    """Applies a :class:`FaultPlan` to the plant node's transmitted frames, step by step.

    Parameters
    ----------
    plan : FaultPlan
    codec : Codec
        the **plant's** codec (its PlantSensors sender re-protects out-of-range frames).
    Ts : float
        step, s.
    n : int
        steps of the run (windows and restarts beyond it are refused).

    Attributes
    ----------
    counts : dict
        injected faults per kind (:data:`FAULT_KINDS`).
    loss_runs, longest_loss_run : int
        runs of consecutive steps without a sensor frame (any cause), and the longest.
    """

    def __init__(self, plan: FaultPlan, codec: Any, Ts: float, n: int, can_config: Any = None) -> None:
        self.plan, self.codec, self.Ts, self.n = plan, codec, float(Ts), int(n)
        db = codec.db
        self.id_sensors = db.get_message_by_name("PlantSensors").frame_id
        self.id_cmd = db.get_message_by_name("ActuatorCmd").frame_id
        steps = _window_steps("babble", tuple((t, d) for t, d, _ in plan.babble), Ts, n)
        self._babble = [(a, b, w[2]) for (a, b), w in zip(steps, plan.babble)]   # (first step, end, bus share)
        self._frame_time = self._frame_timer(db, can_config)
        self._cmd_rng = np.random.default_rng([plan.seed, 1])
        #: bus time left for the firmware's frames of the current step (None: no babble this step)
        self._budget: float | None = None
        #: the babbling node's frames of the current step (the runner sends them before the plant's)
        self.babble_out: list[can.Message] = []
        #: False when the ActuatorCmd of the last filtered step did not reach the bus
        self.cmd_sent = True
        #: per step, what became of the sensor frame / the ActuatorCmd (``FATE_*``; allocated once)
        self.sensor_fate = bytearray(self.n)
        self.cmd_fate = bytearray(self.n)
        self._bursts = _window_steps("burst", plan.bursts, Ts, n)
        self._silences = _window_steps("silence", plan.silences, Ts, n)
        self._oor = _window_steps("oor", plan.out_of_range, Ts, n)
        self._restarts = set()
        for r in plan.restarts:
            k = round(r / Ts)
            if k >= n:
                raise ConfigError(f"fault restart at {r:g} s: after the run's {n * Ts:g} s")
            self._restarts.add(k)
        self._rng = np.random.default_rng(plan.seed)
        self._prev: can.Message | None = None
        self._run = 0
        self.counts = dict.fromkeys(FAULT_KINDS, 0)
        self.loss_runs = 0
        self.longest_loss_run = 0
        self.restart_status: list[dict[str, Any]] = []

    def restart_at(self, k: int) -> bool:
        """True when the firmware is to be restarted before its tick of step ``k`` (counted)."""
        if k in self._restarts:
            self.counts["restarts"] += 1
            self._prev = None      # a repeat after a restart would be the new monitor's first frame
            return True
        return False

    @property
    def restart_steps(self) -> tuple[int, ...]:
        """The steps before whose tick the firmware is restarted."""
        return tuple(sorted(self._restarts))

    def apply(self, k: int, msgs: list[can.Message]) -> tuple[list[can.Message], bool]:
        """The frames of step ``k`` as they reach the bus, and whether the sensor frame is among them.

        ``msgs`` is what the plant encoded (PlantStatus first on its steps, PlantSensors last).
        """
        r_loss, r_crc, r_rep = self._rng.random(3)
        p = self.plan
        self._budget = None
        self.babble_out = []
        load = next((ld for a, b, ld in self._babble if a <= k < b), None)
        if load is not None:
            msgs = self._babble_step(k, msgs, load)
            if not msgs or msgs[-1].arbitration_id != self.id_sensors:
                return self._sent(k, msgs, False, FATE_MISSING)
        if _in(k, self._bursts):
            self.counts["burst_lost"] += 1
            self.counts["status_lost"] += sum(m.arbitration_id != self.id_sensors for m in msgs)
            return self._sent(k, [], False, FATE_MISSING)
        *others, sensor = msgs
        if _in(k, self._silences):
            self.counts["silenced"] += 1
            return self._sent(k, others, False, FATE_MISSING)
        if _in(k, self._oor):
            self.counts["out_of_range"] += 1
            return self._sent(k, others + [self._out_of_range(sensor)], True, FATE_OUT_OF_RANGE)
        if r_loss < p.loss:
            self.counts["lost"] += 1
            return self._sent(k, others, False, FATE_MISSING)
        if r_crc < p.crc:
            self.counts["crc_corrupted"] += 1
            return self._sent(k, others + [self._corrupt(sensor)], True, FATE_CRC)
        if r_rep < p.repeat and self._prev is not None:
            self.counts["repeated"] += 1
            return self._sent(k, others + [self._copy(self._prev, bytes(self._prev.data), sensor.timestamp)], True,
                              FATE_REPEATED)
        return self._sent(k, msgs, True, FATE_OK)

    def filter_commands(self, k: int, out: list[can.Message]) -> list[can.Message]:
        """The firmware's frames of step ``k`` (``ActuatorCmd`` first) that reach the bus.

        Called once per step by the firmware node (one ``cmdloss`` draw per step whatever happens);
        sets :attr:`cmd_sent`.
        """
        r = self._cmd_rng.random()
        kept = []
        for m in out:
            is_cmd = m.arbitration_id == self.id_cmd
            if is_cmd and r < self.plan.cmd_loss:
                self.counts["cmd_lost"] += 1
                continue
            if self._budget is not None:
                need = self._frame_time(m)
                if need > self._budget:
                    self.counts["starved_cmd" if is_cmd else "starved_ctrl_status"] += 1
                    continue
                self._budget -= need
            kept.append(m)
        self.cmd_sent = any(m.arbitration_id == self.id_cmd for m in kept)
        if 0 <= k < self.n:
            self.cmd_fate[k] = FATE_OK if self.cmd_sent else FATE_MISSING
        return kept

    def _babble_step(self, k: int, msgs: list[can.Message], load: float) -> list[can.Message]:
        """A babble step: make the babbling frames, and keep the plant's frames that fit the bus time left
        (sensor frame first: lower identifier)."""
        t = msgs[-1].timestamp
        tb = self._frame_time(can.Message(arbitration_id=BABBLE_ID, is_extended_id=False, data=bytes(BABBLE_LENGTH),
                                          is_fd=self._fd, bitrate_switch=self._fd))
        nb = max(1, math.ceil(load * self.Ts / tb - 1e-9))
        self.babble_out = [can.Message(timestamp=t, arbitration_id=BABBLE_ID, is_extended_id=False,
                                       data=bytes([0xBA, k & 0xFF, i & 0xFF]) + bytes(BABBLE_LENGTH - 3),
                                       is_fd=self._fd, bitrate_switch=self._fd) for i in range(nb)]
        self.counts["babble_steps"] += 1
        self.counts["babble_frames"] += nb
        budget = (1.0 - load) * self.Ts
        kept_sensor = kept_status = None
        *others, sensor = msgs
        for m in [sensor, *others]:
            need = self._frame_time(m)
            if need <= budget:
                budget -= need
                if m is sensor:
                    kept_sensor = m
                else:
                    kept_status = m
            else:
                self.counts["starved_sensors" if m is sensor else "starved_status"] += 1
        self._budget = budget
        return [m for m in (kept_status, kept_sensor) if m is not None]

    def _frame_timer(self, db: Any, can_config: Any) -> Any:
        from can_bus.busload import frame_time_s

        fd = bool(getattr(can_config, "fd", True))
        br = float(getattr(can_config, "bitrate_bps", 500_000))
        dbr = float(getattr(can_config, "data_bitrate_bps", 2_000_000))
        self._fd = fd
        cache: dict[int, float] = {}

        def frame_time(m: can.Message) -> float:
            n = len(m.data)
            if n not in cache:
                cache[n] = frame_time_s(n, fd=fd, bitrate_bps=br, data_bitrate_bps=dbr)
            return cache[n]
        return frame_time

    def _sent(self, k: int, out: list[can.Message], sensor_sent: bool, fate: int) -> tuple[list[can.Message], bool]:
        if 0 <= k < self.n:
            self.sensor_fate[k] = fate
        if sensor_sent:
            if fate != FATE_CRC:       # a repeat copies the last frame that passes E2E
                self._prev = out[-1]
            self._run = 0
        else:
            if self._run == 0:
                self.loss_runs += 1
            self._run += 1
            self.longest_loss_run = max(self.longest_loss_run, self._run)
        return out, sensor_sent

    @staticmethod
    def _copy(msg: can.Message, data: bytes, timestamp: float) -> can.Message:
        return can.Message(timestamp=timestamp, arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                           is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch, dlc=len(data), data=data)

    def _corrupt(self, msg: can.Message) -> can.Message:
        data = bytearray(msg.data)
        i = 2 + int(self._rng.integers(len(data) - 2))     # a data byte (not the CRC, not the counter byte)
        data[i] ^= 1 << int(self._rng.integers(8))          # one bit: CRC-8 detects every single-bit error
        return self._copy(msg, bytes(data), msg.timestamp)

    def _out_of_range(self, msg: can.Message) -> can.Message:
        raw = self.codec.decode_raw(msg).as_dict()
        counter = read_counter(bytes(msg.data))
        raw.pop("Crc"), raw.pop("Counter")
        raw[OOR_SIGNAL] = OOR_RAW
        out = self.codec.encode_raw("PlantSensors", raw, counter=counter)   # same counter, valid CRC
        out.timestamp = msg.timestamp
        return out

    def summary(self) -> dict[str, Any]:
        """What ``metrics.json`` records under ``faults_injected``."""
        c = self.counts
        return {"plan": self.plan.to_dict(), "counts": dict(c),
                "sensor_frames_missing": c["lost"] + c["burst_lost"] + c["silenced"] + c["starved_sensors"],
                "commands_missing": c["cmd_lost"] + c["starved_cmd"],
                "loss_runs": self.loss_runs, "longest_loss_run": self.longest_loss_run,
                "firmware_before_restart": list(self.restart_status),
                "sensor_fates": pack_fates(self.sensor_fate), "cmd_fates": pack_fates(self.cmd_fate)}


def pack_fates(fates: bytes | bytearray) -> list[list[int]]:
    """Run-length form of the non-OK fates: ``[[start step, length, fate], ...]`` (JSON-ready, compact)."""
    out: list[list[int]] = []
    k, n = 0, len(fates)
    while k < n:
        f = fates[k]
        j = k + 1
        while j < n and fates[j] == f:
            j += 1
        if f != FATE_OK:
            out.append([k, j - k, f])
        k = j
    return out


def unpack_fates(runs: Sequence[Sequence[int]], n: int) -> bytes:
    """Inverse of :func:`pack_fates` for a run of ``n`` steps."""
    b = bytearray(n)
    for k, m, f in runs:
        b[k:k + m] = bytes([f]) * m
    return bytes(b[:n])


def expected_e2e(fates: bytes | bytearray, restarts: Sequence[int] = (), *, steps: int | None = None,
                 timeout_ticks: int = 3, max_delta_counter: int = 3, modulo: int = 16,
                 fresh_out: bytearray | None = None, oor_out: bytearray | None = None,
                 bad_out: bytearray | None = None) -> list[dict[str, int]]:
    """What a receiver's E2E profile-2 monitor and sensor timeout must count, from the injected fates.

    An oracle independent of the firmware: it works on what was injected (one ``FATE_*`` per step;
    the frame of step ``k`` carries the alive counter ``k mod 16``), not on the bytes.  One dict per
    segment between firmware restarts (a restart resets the receiver's counters), with the keys of
    :class:`firmware_model.loop.LoopStatus` it predicts: ``crc_errors``, ``repeated_counters``,
    ``counter_jumps``, ``lost_frames``, ``wrong_sequence``, ``out_of_range``, ``timeouts``.

    Parameters
    ----------
    fates : bytes
        per step, :data:`FATE_OK`, :data:`FATE_MISSING`, :data:`FATE_CRC`, :data:`FATE_REPEATED`
        (a copy of the last valid frame) or :data:`FATE_OUT_OF_RANGE` (valid E2E, implausible data).
    restarts : sequence of int
        steps before which the receiver was reset.
    steps : int, optional
        only the first ``steps`` (an interrupted run).
    fresh_out, oor_out, bad_out : bytearray, optional
        filled per step with 1 where a good sample arrives / an out-of-range frame is accepted by E2E /
        a frame is refused by E2E (CRC, repeated counter, wrong sequence).
    """
    n = len(fates) if steps is None else min(len(fates), steps)
    cuts = sorted({r for r in restarts if 0 < r < n}) + [n]
    out = []
    start = 0
    for end in cuts:
        c = {"crc_errors": 0, "repeated_counters": 0, "counter_jumps": 0, "lost_frames": 0, "wrong_sequence": 0,
                 "out_of_range": 0, "timeouts": 0}
        last = None
        seen_good = in_timeout = False
        missing = 0
        for k in range(start, end):
            f = fates[k]
            fresh = False
            if f == FATE_CRC:
                c["crc_errors"] += 1
                if bad_out is not None:
                    bad_out[k] = 1
            elif f == FATE_REPEATED and last is not None:
                c["repeated_counters"] += 1
                if bad_out is not None:
                    bad_out[k] = 1
            elif f in (FATE_OK, FATE_OUT_OF_RANGE, FATE_REPEATED):
                counter = k % modulo
                delta = None if last is None else (counter - last) % modulo
                if delta == 0:
                    c["repeated_counters"] += 1
                    if bad_out is not None:
                        bad_out[k] = 1
                else:
                    if delta is not None and delta > 1:
                        c["counter_jumps"] += 1
                        c["lost_frames"] += delta - 1
                    last = counter
                    if delta is not None and delta > max_delta_counter:
                        c["wrong_sequence"] += 1
                        if bad_out is not None:
                            bad_out[k] = 1
                    elif f == FATE_OUT_OF_RANGE:
                        c["out_of_range"] += 1
                        if oor_out is not None:
                            oor_out[k] = 1
                    else:
                        fresh = True
                        if fresh_out is not None:
                            fresh_out[k] = 1
            if fresh:
                seen_good, in_timeout, missing = True, False, 0
            else:
                missing += 1
                if seen_good and missing >= timeout_ticks and not in_timeout:
                    in_timeout = True
                    c["timeouts"] += 1
        out.append(c)
        start = end
    return out


@dataclass(frozen=True)
class FateTable:
    """Every fault decision of a :class:`FaultPlan` over a run, precomputed (:func:`precompute_fates`).

    What :class:`FaultInjector` decides step by step, for all ``n`` steps at once (the decisions
    depend only on the plan, its random generators, the windows and the frame lengths, never on
    frame contents).  The command side is left to the engine that runs the firmware: which frames a
    tick sends is the firmware's business, so only the per-step ``cmdloss`` draw and the bus time a
    babble step leaves are given here, and the engine applies :meth:`FaultInjector.filter_commands`'
    rule with them.

    Attributes
    ----------
    n : int
    sensor_fate : numpy.ndarray of uint8
        per step, ``FATE_*`` of the PlantSensors frame (equal to :attr:`FaultInjector.sensor_fate`).
    crc_byte, crc_mask : numpy.ndarray of uint8
        on ``FATE_CRC`` steps, the data byte flipped and the bit mask (0 elsewhere).
    status_sent : numpy.ndarray of bool
        on PlantStatus steps (``k % status_period == 0``), whether that frame reaches the bus.
    babble_frames : numpy.ndarray of uint16
        frames the babbling node sends at each step (0 outside babble windows).
    cmd_budget : numpy.ndarray of float64
        bus time left for the firmware's frames on babble steps, s (NaN elsewhere).
    cmd_lost : numpy.ndarray of bool
        the step's ``cmdloss`` draw hit (the ActuatorCmd is dropped).
    restart : numpy.ndarray of bool
        the firmware is reset before its tick of this step.
    cause : numpy.ndarray of uint8
        per step, which kind hit the sensor frame (:data:`CAUSES` index; 0 none).
    status_lost, starved_status : numpy.ndarray of bool
        the step's PlantStatus was lost in a burst / starved by a babble.
    counts : dict
        the sensor-side counts of :data:`FAULT_KINDS` (``cmd_lost``, ``starved_cmd`` and
        ``starved_ctrl_status`` are 0 here: the engine counts them).
    loss_runs, longest_loss_run : int
        as :class:`FaultInjector`'s.
    """

    n: int
    sensor_fate: np.ndarray
    crc_byte: np.ndarray
    crc_mask: np.ndarray
    status_sent: np.ndarray
    babble_frames: np.ndarray
    cmd_budget: np.ndarray
    cmd_lost: np.ndarray
    restart: np.ndarray
    cause: np.ndarray
    status_lost: np.ndarray
    starved_status: np.ndarray
    counts: dict[str, int]
    loss_runs: int
    longest_loss_run: int

    def counts_upto(self, steps: int) -> tuple[dict[str, int], int, int]:
        """The sensor-side counts, loss runs and longest loss run of the first ``steps`` steps (what an
        injector stopped after ``steps`` steps holds)."""
        steps = max(0, min(int(steps), self.n))
        if steps == self.n:
            return dict(self.counts), self.loss_runs, self.longest_loss_run
        counts = dict.fromkeys(FAULT_KINDS, 0)
        cause = np.bincount(self.cause[:steps], minlength=len(CAUSES))
        for i, kind in enumerate(CAUSES):
            if kind:
                counts[kind] = int(cause[i])
        nb = self.babble_frames[:steps]
        counts["babble_steps"] = int(np.count_nonzero(nb))
        counts["babble_frames"] = int(nb.sum(dtype=np.int64))
        counts["status_lost"] = int(self.status_lost[:steps].sum())
        counts["starved_status"] = int(self.starved_status[:steps].sum())
        counts["restarts"] = int(self.restart[:steps].sum())
        runs, longest = _loss_runs(self.sensor_fate[:steps] == FATE_MISSING)
        return counts, runs, longest

    @property
    def restart_steps(self) -> tuple[int, ...]:
        """The steps before whose tick the firmware is reset."""
        return tuple(np.flatnonzero(self.restart).tolist())


#: :attr:`FateTable.cause` codes: the :data:`FAULT_KINDS` count each sensor-frame fault goes to
CAUSES = ("", "lost", "burst_lost", "silenced", "starved_sensors", "crc_corrupted", "repeated", "out_of_range")


def _loss_runs(missing: np.ndarray) -> tuple[int, int]:
    edges = np.diff(np.concatenate([[0], missing.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return int(starts.size), int((ends - starts).max()) if starts.size else 0


def _mask(windows: list[tuple[int, int]], n: int) -> np.ndarray:
    m = np.zeros(n, dtype=bool)
    for a, b in windows:
        m[a:b] = True
    return m


def precompute_fates(plan: FaultPlan, Ts: float, n: int, can_config: Any = None, *, sensor_length: int = 48,
                     status_length: int = 8, status_period: int = 10, chunk: int = 2048) -> FateTable:
    """The decisions :class:`FaultInjector` takes over a run of ``n`` steps, computed with numpy.

    The same random streams as the injector (``default_rng(plan.seed)``: ``random(3)`` per step, and
    for a corrupted frame ``integers(sensor_length - 2)`` then ``integers(8)``; ``default_rng([seed, 1])``:
    ``random()`` per step), drawn in blocks of ``chunk`` steps and re-drawn up to each corrupted
    frame, so the streams stay aligned; the same windows, validation errors, babble budget arithmetic
    and repeat rule (a repeat needs a frame sent since the last restart, else the frame goes out OK).

    Parameters
    ----------
    plan : FaultPlan
    Ts : float
        step, s.
    n : int
        steps of the run.
    can_config : CanConfig, optional
        bus timing of the babble budget (as :class:`FaultInjector`'s).
    sensor_length, status_length : int
        PlantSensors / PlantStatus payload bytes (the DBC's).
    status_period : int
        PlantStatus is sent on the steps ``k % status_period == 0``.

    Raises
    ------
    ConfigError
        a window or restart that does not fit the run (the injector's messages).
    """
    from can_bus.busload import frame_time_s

    Ts, n = float(Ts), int(n)
    babble_steps = _window_steps("babble", tuple((t, d) for t, d, _ in plan.babble), Ts, n)
    bursts = _mask(_window_steps("burst", plan.bursts, Ts, n), n)
    silences = _mask(_window_steps("silence", plan.silences, Ts, n), n)
    oor = _mask(_window_steps("oor", plan.out_of_range, Ts, n), n)
    restart = np.zeros(n, dtype=bool)
    for r in plan.restarts:
        k = round(r / Ts)
        if k >= n:
            raise ConfigError(f"fault restart at {r:g} s: after the run's {n * Ts:g} s")
        restart[k] = True
    fd = bool(getattr(can_config, "fd", True))
    br = float(getattr(can_config, "bitrate_bps", 500_000))
    dbr = float(getattr(can_config, "data_bitrate_bps", 2_000_000))

    def ft(length: int) -> float:
        return frame_time_s(length, fd=fd, bitrate_bps=br, data_bitrate_bps=dbr)

    counts = dict.fromkeys(FAULT_KINDS, 0)
    has_status = (np.arange(n) % status_period) == 0
    status_sent = has_status.copy()
    babble_frames = np.zeros(n, dtype=np.uint16)
    cmd_budget = np.full(n, np.nan)
    starved = np.zeros(n, dtype=bool)            # the sensor frame did not fit a babble step
    starved_status = np.zeros(n, dtype=bool)
    t_sensor, t_status, tb = ft(sensor_length), ft(status_length), ft(BABBLE_LENGTH)
    for (a, b), w in zip(babble_steps, plan.babble):   # FaultInjector.apply / _babble_step, step by step
        load = w[2]
        for k in range(a, b):
            if babble_frames[k] or not math.isnan(cmd_budget[k]):
                continue                 # overlapping windows: the first (sorted) one applies
            nb = max(1, math.ceil(load * Ts / tb - 1e-9))
            babble_frames[k] = nb
            counts["babble_steps"] += 1
            counts["babble_frames"] += nb
            budget = (1.0 - load) * Ts
            frames = [("sensor", t_sensor)] + ([("status", t_status)] if has_status[k] else [])
            for what, need in frames:
                if need <= budget:
                    budget -= need
                elif what == "sensor":
                    counts["starved_sensors"] += 1
                    starved[k] = True
                else:
                    counts["starved_status"] += 1
                    starved_status[k] = True
                    status_sent[k] = False
            cmd_budget[k] = budget
    # the windows, in the injector's order of precedence
    in_burst = bursts & ~starved
    counts["burst_lost"] = int(in_burst.sum())
    counts["status_lost"] = int((in_burst & status_sent).sum())
    status_sent &= ~in_burst
    in_silence = silences & ~starved & ~bursts
    counts["silenced"] = int(in_silence.sum())
    in_oor = oor & ~starved & ~bursts & ~silences
    counts["out_of_range"] = int(in_oor.sum())
    free = ~(starved | bursts | silences | oor)        # the random kinds decide these steps
    fate = np.zeros(n, dtype=np.uint8)
    fate[starved | in_burst | in_silence] = FATE_MISSING
    fate[in_oor] = FATE_OUT_OF_RANGE
    crc_byte = np.zeros(n, dtype=np.uint8)
    crc_mask = np.zeros(n, dtype=np.uint8)
    r_all = np.empty((n, 3))
    rng = np.random.default_rng(plan.seed)
    k = 0
    while k < n:
        m = min(chunk, n - k)
        state = rng.bit_generator.state
        r = rng.random(3 * m).reshape(m, 3)
        hit = free[k:k + m] & ~(r[:, 0] < plan.loss) & (r[:, 1] < plan.crc)
        first = np.flatnonzero(hit)
        if first.size == 0:
            r_all[k:k + m] = r
            k += m
            continue
        j = int(first[0])
        rng.bit_generator.state = state                 # the same draws up to the corrupted frame
        r_all[k:k + j + 1] = rng.random(3 * (j + 1)).reshape(j + 1, 3)
        crc_byte[k + j] = 2 + int(rng.integers(sensor_length - 2))
        crc_mask[k + j] = 1 << int(rng.integers(8))
        k += j + 1
    lost = free & (r_all[:, 0] < plan.loss)
    crc = free & ~lost & (r_all[:, 1] < plan.crc)
    rep = free & ~lost & ~crc & (r_all[:, 2] < plan.repeat)
    fate[lost] = FATE_MISSING
    fate[crc] = FATE_CRC
    counts["lost"] = int(lost.sum())
    counts["crc_corrupted"] = int(crc.sum())
    # a repeat needs a previous frame: one sent (not corrupted) since the last restart (which clears
    # it after its own step); a repeat candidate is sent either way, so it counts as such a frame
    sent_clean = (fate != FATE_MISSING) & (fate != FATE_CRC)
    idx = np.arange(n)
    last_sent = np.maximum.accumulate(np.where(sent_clean, idx, -1))
    before = np.concatenate([[-1], last_sent[:-1]])[:n]          # last clean frame before step k
    rsteps = np.flatnonzero(restart)
    last_restart = np.full(n, -1, dtype=np.int64)                 # the last restart r < k
    if rsteps.size:
        pos = np.searchsorted(rsteps, idx, side="left")
        last_restart = np.where(pos > 0, rsteps[np.maximum(pos - 1, 0)], -1)
    have_prev = (before >= 0) & (before > last_restart)
    repeated = rep & have_prev
    fate[repeated] = FATE_REPEATED
    counts["repeated"] = int(repeated.sum())
    counts["restarts"] = int(rsteps.size)
    cause = np.zeros(n, dtype=np.uint8)
    for i, mask in enumerate((lost, in_burst, in_silence, starved, crc, repeated, in_oor), start=1):
        cause[mask] = i
    runs, longest = _loss_runs(fate == FATE_MISSING)
    cmd_lost = np.random.default_rng([plan.seed, 1]).random(n) < plan.cmd_loss
    return FateTable(n=n, sensor_fate=fate, crc_byte=crc_byte, crc_mask=crc_mask, status_sent=status_sent,
                     babble_frames=babble_frames, cmd_budget=cmd_budget, cmd_lost=cmd_lost, restart=restart,
                     cause=cause, status_lost=in_burst & has_status & ~starved_status,
                     starved_status=starved_status, counts=counts, loss_runs=runs, longest_loss_run=longest)
