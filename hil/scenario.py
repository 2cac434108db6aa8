"""What a HIL run is asked to do, and what it gave.

:class:`Scenario` -- the controller (a ``gain.json``, or none), the road, speed, body mass, actuator delay
and duration, validated on construction and hashed into the run id; :func:`parse_delay` -- the ``--delay``
strings; :class:`RunResult` -- what :func:`hil.runner.run_scenario` (or the compiled engine,
:func:`hil.fastlock.run_compiled`) produced.

Examples
--------
>>> sc = Scenario(road="random", road_class="b", seed=2, duration=1.0)
>>> sc.name, sc.road_class, sc.controlled
('none-random-B2', 'B', False)
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hil.plant import DelaySchedule
from suspension_core.errors import ConfigError
from vehicle.drive import SpeedProfile

__all__ = ["MAX_DURATION_S", "ROADS", "ROAD_CLASSES", "SPEED_SYNTAX", "UNCONTROLLED", "RunResult", "Scenario",
           "SpeedSpec", "parse_delay", "parse_speed"]

#: the ``controller`` value of a run without firmware (zero force)
UNCONTROLLED = "uncontrolled"
ROADS = ("bump", "random")
ROAD_CLASSES = tuple("ABCDEFGH")
#: longest scenario accepted (s)
MAX_DURATION_S = 3600.0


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
        a ``gain.json`` path, a speed schedule's ``schedule.json`` (:mod:`synthesis.schedule`), or
        ``"uncontrolled"`` (no firmware, zero force).
    road : {"bump", "random"}
        the bump of eq. 63 (front wheel at 1 s) or an ISO 8608 random road (eq. 64).
    road_class : str
        ISO 8608 class A-H (random road only).
    seed : int
        random-road seed (and the ``random`` delay's).
    speed : float, optional
        constant forward speed, m/s (default: the configuration's).  A fixed-gain firmware keeps the preview
        delay it was exported for (nominal speed); a scheduled one follows ``PlantSensors.VehicleSpeed``.
    speed_profile : vehicle.drive.SpeedProfile, optional
        a speed that varies during the run (:func:`parse_speed`; not with ``speed``): the road is then a
        function of position (``vehicle.drive.DrivenRoad``: the rear wheel at ``s(t) - (a + b)``) and
        ``PlantSensors.VehicleSpeed`` follows it.  A constant profile runs exactly as ``speed`` would.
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
    speed_profile: SpeedProfile | None = None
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
        if self.speed_profile is not None:
            if not isinstance(self.speed_profile, SpeedProfile):
                raise ConfigError(f"scenario speed profile = {self.speed_profile!r}: expected a "
                                  "vehicle.drive.SpeedProfile")
            if self.speed is not None:
                raise ConfigError(f"scenario speed = {self.speed!r} and speed profile {self.speed_profile.label!r}: "
                                  "expected one of them")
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
        """The controller's file: a ``gain.json``, or a speed schedule's ``schedule.json`` (:attr:`scheduled`)."""
        return Path(self.controller) if self.controlled else None

    @property
    def scheduled(self) -> bool:
        """Whether the controller is a speed schedule (``schedule.json``, :mod:`synthesis.schedule`): the firmware
        then interpolates its gains at the ``PlantSensors.VehicleSpeed`` of each sample."""
        from synthesis.schedule import is_schedule_file

        return self.gain_path is not None and is_schedule_file(self.gain_path)

    @property
    def controller_label(self) -> str:
        if self.label:
            return self.label
        if not self.controlled:
            return "none"
        parent = Path(self.controller).resolve().parent.name   # build/pang2019_I/gain.json -> I
        return parent.rsplit("_", 1)[-1] if "_" in parent else (parent or "gain")

    @property
    def varying_speed(self) -> bool:
        """Whether the speed changes during the run (a non-constant :attr:`speed_profile`)."""
        return self.speed_profile is not None and not self.speed_profile.is_constant

    @property
    def constant_speed(self) -> float | None:
        """The run's constant speed in m/s where it has one (``speed``, or a constant profile's), None for
        the configuration's or a varying profile."""
        if self.speed_profile is not None and self.speed_profile.is_constant:
            return self.speed_profile.initial_speed
        return self.speed

    @property
    def name(self) -> str:
        """Human part of the run id, e.g. ``I-random-B1``, ``none-bump`` or ``I-random-C2-ramp20-120``."""
        road = "bump" if self.road == "bump" else f"random-{self.road_class}{self.seed}"
        extra = f"-{self.speed_profile.label}" if self.speed_profile is not None else ""
        return f"{self.controller_label}-{road}{extra}"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description (what ``metrics.json`` records and the run id hashes; ``speed_profile``
        only when there is one, so a run without one keeps its id)."""
        d = asdict(self)
        d["controller"] = str(self.controller)
        d["delay"] = asdict(self.delay)
        if self.speed_profile is None:
            d.pop("speed_profile")
        else:
            p = self.speed_profile
            d["speed_profile"] = {"label": p.label, "times_s": list(p.times),
                                  "speeds_kmh": [v * 3.6 for v in p.speeds]}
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


#: the ``--speed`` syntax (:func:`parse_speed`)
SPEED_SYNTAX = ("<m/s> | const:<km/h> | ramp:<from km/h>:<to km/h>:<over s>[:<start s>] | "
                "brake:<from km/h>:<to km/h>:<decel m/s^2>[:<start s>] | pwl:<t s>:<km/h>,<t s>:<km/h>,...")


@dataclass(frozen=True)
class SpeedSpec:
    """What :func:`parse_speed` read: a constant ``speed`` in m/s (a plain number, as before) or a ``profile``."""

    speed: float | None = None
    profile: SpeedProfile | None = None


def parse_speed(spec: str) -> SpeedSpec:
    """The ``--speed`` string: a plain number is a constant speed in **m/s** (as it always was); the named
    forms are in **km/h**, the unit a driver and the CAN signal use.

    ``const:<km/h>``
        constant (a constant profile runs exactly as the plain number ``<km/h>/3.6`` would);
    ``ramp:<from>:<to>:<over s>[:<start s>]``
        ``from`` km/h, from ``start`` (default 0) linearly to ``to`` km/h over ``over`` s, then held;
    ``brake:<from>:<to>:<decel m/s^2>[:<start s>]``
        ``from`` km/h, from ``start`` (default 0) braking at ``decel`` m/s^2 down to ``to`` km/h, then held;
    ``pwl:<t s>:<km/h>,<t s>:<km/h>,...``
        piecewise linear through the points (times increasing), held before the first and after the last.

    Raises
    ------
    ConfigError
        anything else, naming the value and the syntax.

    Examples
    --------
    >>> parse_speed("12.5").speed
    12.5
    >>> p = parse_speed("ramp:20:120:30").profile
    >>> p.label, p.times, round(p.speeds[1] * 3.6, 12)
    ('ramp20-120', (0.0, 30.0), 120.0)
    >>> round(parse_speed("brake:100:30:6:2").profile.times[1], 6)   # 70 km/h off at 6 m/s^2 from t = 2 s
    5.240741
    >>> parse_speed("pwl:0:20,10:60,30:60").profile.label
    'pwl20-60-60'
    """
    text = str(spec).strip()
    low = text.lower()
    bad = ConfigError(f"speed {spec!r}: expected {SPEED_SYNTAX}")

    def nums(parts: list[str]) -> list[float]:
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise bad from None
        if not all(math.isfinite(v) for v in vals):
            raise bad
        return vals

    if ":" not in low:
        try:
            v = float(low)
        except ValueError:
            raise bad from None
        return SpeedSpec(speed=v)
    kind, rest = low.split(":", 1)
    try:
        if kind == "const":
            if not rest or ":" in rest:
                raise bad
            (kmh,) = nums([rest])
            return SpeedSpec(profile=SpeedProfile.constant(kmh))
        if kind in ("ramp", "brake"):
            a = nums(rest.split(":"))
            if len(a) not in (3, 4):
                raise bad
            make = SpeedProfile.ramp if kind == "ramp" else SpeedProfile.brake
            return SpeedSpec(profile=make(a[0], a[1], a[2], *(a[3:] or [0.0])))
        if kind == "pwl":
            pts = []
            for item in rest.split(","):
                pair = nums(item.split(":"))
                if len(pair) != 2:
                    raise bad
                pts.append((pair[0], pair[1]))
            return SpeedSpec(profile=SpeedProfile.piecewise(pts))
    except ConfigError as exc:
        if exc is bad:
            raise
        raise ConfigError(f"speed {spec!r}: {exc}") from None
    raise bad


@dataclass(frozen=True)
class RunResult:
    """What :func:`hil.runner.run_scenario` produced."""

    run_dir: Path
    steps: int
    partial: bool
    metrics: dict[str, Any]
    files: dict[str, Path]
    #: the signals as written to ``signals.csv`` (columns :data:`hil.outputs.SIGNAL_COLUMNS`, and
    #: :data:`hil.outputs.SPEED_COLUMN` where the speed varies), kept so that a caller
    #: need not read the file back
    signals: np.ndarray | None = field(default=None, repr=False, compare=False)

    @property
    def ride(self) -> dict[str, Any] | None:
        return self.metrics.get("ride")
