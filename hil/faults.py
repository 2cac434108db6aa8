"""Fault injection in the lockstep HIL: the seeded, validated plan, its parser and its vocabulary.

A :class:`FaultPlan` says *what* goes wrong and *when*; a :class:`hil.injector.FaultInjector` (one per run)
applies it, step by step, to the frames the **plant node sends** (the firmware only ever sees frames), and
records what became of each frame (:mod:`hil.fates`, which also takes the same decisions for a whole run
at once):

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

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from suspension_core.errors import ConfigError

__all__ = [
    "BABBLE_ID",
    "BABBLE_LENGTH",
    "FAULT_KINDS",
    "OOR_RAW",
    "OOR_SIGNAL",
    "FaultPlan",
    "parse_faults",
    "window_steps",
]

#: the kinds counted in ``metrics.json`` ``faults_injected.counts``
FAULT_KINDS = ("lost", "burst_lost", "silenced", "crc_corrupted", "repeated", "out_of_range", "restarts",
               "status_lost", "cmd_lost", "babble_steps", "babble_frames", "starved_sensors", "starved_status",
               "starved_cmd", "starved_ctrl_status")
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
                vals: list[float] = [int(args[0])]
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


def window_steps(name: str, ws: tuple[tuple[float, float], ...], Ts: float, n: int) -> list[tuple[int, int]]:
    """A plan's windows as steps of a run: ``[(first step, end step), ...]`` (end excluded, clipped to ``n``).

    Parameters
    ----------
    name : str
        the fault kind, for the error message (``burst``, ``silence``, ``oor``, ``babble``).
    ws : tuple of (start s, duration s)
        the windows, as :class:`FaultPlan` holds them.
    Ts : float
        step, s.
    n : int
        steps of the run.

    Raises
    ------
    ConfigError
        a window shorter than one step, or one that starts after the run.
    """
    out = []
    for a, d in ws:
        k0, m = round(a / Ts), round(d / Ts)
        if m < 1:
            raise ConfigError(f"fault {name} window ({a:g} s, {d:g} s): expected a duration >= Ts = {Ts:g} s")
        if k0 >= n:
            raise ConfigError(f"fault {name} window ({a:g} s, {d:g} s): starts after the run's {n * Ts:g} s")
        out.append((k0, min(n, k0 + m)))
    return out
