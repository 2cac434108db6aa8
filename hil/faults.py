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
seed       ``seed:<n>``           the random generator's seed (default: the scenario's)
========== ====================== =========================================================================

At most one frame fault hits a step's sensor frame; the windows (burst, silence, oor) take precedence
over the random kinds, drawn in the order loss, crc, repeat from one :class:`numpy.random.Generator`
(three draws per step whatever happens, so adding one kind does not move another's faults).  A lost
sensor frame does not stall the lockstep: the runner ticks the firmware without it.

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
suspension.errors.ConfigError: fault loss = 1.5: expected a probability in [0, 1]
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
from suspension.errors import ConfigError

__all__ = ["FAULT_KINDS", "OOR_RAW", "OOR_SIGNAL", "FaultInjector", "FaultPlan", "parse_faults"]

log = logging.getLogger(__name__)

#: the kinds counted in ``metrics.json`` ``faults_injected.counts``
FAULT_KINDS = ("lost", "burst_lost", "silenced", "crc_corrupted", "repeated", "out_of_range", "restarts",
               "status_lost")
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
    """

    seed: int = 0
    loss: float = 0.0
    crc: float = 0.0
    repeat: float = 0.0
    bursts: tuple[tuple[float, float], ...] = ()
    silences: tuple[tuple[float, float], ...] = ()
    out_of_range: tuple[tuple[float, float], ...] = ()
    restarts: tuple[float, ...] = field(default=())

    def __post_init__(self) -> None:
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ConfigError(f"fault seed = {self.seed!r}: expected an integer >= 0")
        object.__setattr__(self, "seed", int(self.seed))
        for name in ("loss", "crc", "repeat"):
            object.__setattr__(self, name, _prob(name, getattr(self, name)))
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
                    or self.restarts)

    def spec(self) -> str:
        """The plan as a :func:`parse_faults` string (canonical order)."""
        parts = [f"{k}:{getattr(self, k):g}" for k in ("loss", "crc", "repeat") if getattr(self, k)]
        for key, ws in (("burst", self.bursts), ("silence", self.silences), ("oor", self.out_of_range)):
            parts += [f"{key}:{a:g}:{d:g}" for a, d in ws]
        parts += [f"restart:{r:g}" for r in self.restarts]
        parts.append(f"seed:{self.seed}")
        return ",".join(parts)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description."""
        return {"spec": self.spec(), "seed": self.seed, "loss": self.loss, "crc": self.crc, "repeat": self.repeat,
                "bursts": [list(w) for w in self.bursts], "silences": [list(w) for w in self.silences],
                "out_of_range": [list(w) for w in self.out_of_range], "restarts": list(self.restarts)}


_PROB_KINDS = ("loss", "crc", "repeat")
_WINDOW_KINDS = {"burst": "bursts", "silence": "silences", "oor": "out_of_range"}
_EXPECTED = ("loss:<p>, crc:<p>, repeat:<p>, burst:<t s>:<d s>, silence:<t s>:<d s>, oor:<t s>:<d s>, "
             "restart:<t s>, seed:<n>")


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
    kw: dict[str, Any] = {"seed": seed, "bursts": [], "silences": [], "out_of_range": [], "restarts": []}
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

    def __init__(self, plan: FaultPlan, codec: Any, Ts: float, n: int) -> None:
        self.plan, self.codec, self.Ts, self.n = plan, codec, float(Ts), int(n)
        self.id_sensors = codec.db.get_message_by_name("PlantSensors").frame_id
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
            return True
        return False

    def apply(self, k: int, msgs: list[can.Message]) -> tuple[list[can.Message], bool]:
        """The frames of step ``k`` as they reach the bus, and whether the sensor frame is among them.

        ``msgs`` is what the plant encoded (PlantStatus first on its steps, PlantSensors last).
        """
        r_loss, r_crc, r_rep = self._rng.random(3)
        p = self.plan
        if _in(k, self._bursts):
            self.counts["burst_lost"] += 1
            self.counts["status_lost"] += sum(m.arbitration_id != self.id_sensors for m in msgs)
            return self._sent([], False)
        *others, sensor = msgs
        if _in(k, self._silences):
            self.counts["silenced"] += 1
            return self._sent(others, False)
        if _in(k, self._oor):
            self.counts["out_of_range"] += 1
            return self._sent(others + [self._out_of_range(sensor)], True)
        if r_loss < p.loss:
            self.counts["lost"] += 1
            return self._sent(others, False)
        if r_crc < p.crc:
            self.counts["crc_corrupted"] += 1
            return self._sent(others + [self._corrupt(sensor)], True)
        if r_rep < p.repeat and self._prev is not None:
            self.counts["repeated"] += 1
            return self._sent(others + [self._copy(self._prev, bytes(self._prev.data), sensor.timestamp)], True)
        return self._sent(msgs, True)

    def _sent(self, out: list[can.Message], sensor_sent: bool) -> tuple[list[can.Message], bool]:
        if sensor_sent:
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
                "sensor_frames_missing": c["lost"] + c["burst_lost"] + c["silenced"],
                "loss_runs": self.loss_runs, "longest_loss_run": self.longest_loss_run,
                "firmware_before_restart": list(self.restart_status)}
