"""``schedule.json``: a speed-scheduled controller as data -- one certified gain per grid speed, and the rule the
ECU interpolates them by.

The wheelbase preview delay is ``d = L / v`` (``L = a + b``), so the preview filter and the gain change with the
forward speed.  A :class:`GainSchedule` holds, for a strictly increasing grid of speeds, one ``gain.json``
(:class:`synthesis.artifact.GainArtifact`, designed and certified at that speed) each; the file refers to them by
path relative to itself and records their checksums, so an edited or replaced gain is refused.

**The interpolation rule** (one rule, used by the float check here, by the fixed-point table of the generated C
and by the firmware replica):

* the gain ``K(v)`` and the ZOH-sampled preview filter ``(Ad(v), Bd(v))`` are interpolated *linearly in the
  speed* between the two grid points around ``v``, each entry on its own;
* below the first grid speed and above the last the end point's values are held (the schedule covers its
  ``speed_range_kmh``; the ECU keeps the nearest certified controller outside it).

:func:`interpolation_weights` is that rule; :meth:`GainSchedule.gain_at` and :meth:`GainSchedule.filter_at` apply
it in float.

Examples
--------
>>> interpolation_weights((20.0, 40.0, 80.0), 30.0)
(0, 0.5)
>>> interpolation_weights((20.0, 40.0, 80.0), 10.0), interpolation_weights((20.0, 40.0, 80.0), 95.0)
((0, 0.0), (1, 1.0))
"""

from __future__ import annotations

import bisect
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from suspension_core.errors import ArtifactError
from suspension_core.paths import write_text_atomic
from synthesis.artifact import GainArtifact, canonical_checksum, read_gain

__all__ = ["FORMAT", "SchedulePoint", "GainSchedule", "interpolation_weights", "write_schedule", "read_schedule",
           "is_schedule_file"]

FORMAT = "suspension-schedule/1"
_REGEN = "regenerate it with `suspension synth --speeds ...`"


def interpolation_weights(speeds_kmh: Sequence[float], v_kmh: float) -> tuple[int, float]:
    """``(i, w)``: the value at ``v_kmh`` is ``(1 - w) * value[i] + w * value[i + 1]``.

    ``speeds_kmh`` is the strictly increasing grid (at least two points); ``w`` is in ``[0, 1]``: held at the
    ends (``(0, 0.0)`` below the first speed, ``(n - 2, 1.0)`` above the last).
    """
    s = [float(x) for x in speeds_kmh]
    if len(s) < 2:
        raise ValueError(f"a schedule of {len(s)} speed(s): expected at least 2")
    v = float(v_kmh)
    if not math.isfinite(v):
        raise ValueError(f"speed = {v_kmh!r}: expected a finite number")
    if v <= s[0]:
        return 0, 0.0
    if v >= s[-1]:
        return len(s) - 2, 1.0
    i = bisect.bisect_right(s, v) - 1
    return i, (v - s[i]) / (s[i + 1] - s[i])


@dataclass(frozen=True)
class SchedulePoint:
    """One grid speed of a schedule and the gain certified there."""

    speed_kmh: float
    #: wheelbase preview delay d = L / v at this speed (s)
    preview_delay_s: float
    #: the gain designed and certified at this speed (K of shape (2, 10): preview controller)
    gain: GainArtifact
    #: where it is stored, relative to the schedule file
    gain_file: str


@dataclass(frozen=True)
class GainSchedule:
    """A speed-scheduled controller: certified gains on a speed grid, interpolated linearly in speed."""

    name: str
    controller: str
    method: str
    #: spec hash of the configuration the schedule was made for (its speed_kmh is the nominal one)
    spec_hash: str
    #: L = a + b (m): ``preview_delay_s = wheelbase_m / (speed_kmh / 3.6)`` at every point
    wheelbase_m: float
    #: the speed range requested (km/h); the grid covers it
    speed_range_kmh: tuple[float, float]
    points: tuple[SchedulePoint, ...]
    #: how the grid was chosen and the check of the interpolated controller between the grid points
    #: (fine-grid speeds, worst norms, passed), written by the synthesis
    check: dict = field(default_factory=dict)
    #: DBC record (can_bus.fingerprint.dbc_record) the gains were made for
    dbc: dict = field(default_factory=dict)
    versions: dict = field(default_factory=dict)

    @property
    def speeds_kmh(self) -> tuple[float, ...]:
        """The grid speeds (km/h), strictly increasing."""
        return tuple(p.speed_kmh for p in self.points)

    def gain_at(self, v_kmh: float) -> np.ndarray:
        """``K(v)`` (2 x 10, SI) by :func:`interpolation_weights`."""
        i, w = interpolation_weights(self.speeds_kmh, v_kmh)
        K0, K1 = self.points[i].gain.K, self.points[i + 1].gain.K
        return (1.0 - w) * K0 + w * K1

    def filter_at(self, v_kmh: float, Ts: float) -> tuple[np.ndarray, np.ndarray]:
        """``(Ad(v), Bd(v))``: the grid points' ZOH preview filters at ``Ts`` interpolated by
        :func:`interpolation_weights` (what the ECU runs; not the filter of ``d(v)`` itself)."""
        from synthesis.discretize import preview_filter_zoh

        i, w = interpolation_weights(self.speeds_kmh, v_kmh)
        A0, B0 = preview_filter_zoh(self.points[i].preview_delay_s, Ts)
        A1, B1 = preview_filter_zoh(self.points[i + 1].preview_delay_s, Ts)
        return (1.0 - w) * A0 + w * A1, (1.0 - w) * B0 + w * B1

    def to_json(self) -> dict[str, Any]:
        """The file's fields without ``checksum``."""
        return {
            "format": FORMAT, "name": self.name, "controller": self.controller, "method": self.method,
            "spec_hash": self.spec_hash, "wheelbase_m": self.wheelbase_m,
            "speed_range_kmh": list(self.speed_range_kmh),
            "points": [{"speed_kmh": p.speed_kmh, "preview_delay_s": p.preview_delay_s, "gain_file": p.gain_file,
                        "gain_checksum": p.gain.checksum()} for p in self.points],
            "check": self.check, "dbc": self.dbc, "versions": self.versions,
        }


def _fail(path: Path, msg: str) -> ArtifactError:
    return ArtifactError(f"{path}: {msg}")


def _check_points(points: Sequence[SchedulePoint], wheelbase: float, path: Path) -> None:
    if len(points) < 2:
        raise _fail(path, f"{len(points)} grid point(s): expected at least 2")
    prev = -math.inf
    for p in points:
        if not (math.isfinite(p.speed_kmh) and p.speed_kmh > prev and p.speed_kmh > 0):
            raise _fail(path, f"speed_kmh = {p.speed_kmh!r}: expected finite, > 0 and strictly increasing")
        prev = p.speed_kmh
        d = wheelbase / (p.speed_kmh / 3.6)
        if not math.isclose(p.preview_delay_s, d, rel_tol=1e-9):
            raise _fail(path, f"preview_delay_s = {p.preview_delay_s!r} at {p.speed_kmh:g} km/h: expected "
                              f"wheelbase / speed = {d!r}")
        if not p.gain.preview or p.gain.K.shape != (2, 10):
            raise _fail(path, f"the gain at {p.speed_kmh:g} km/h ({p.gain_file}) is not a preview controller "
                              f"(K of shape {p.gain.K.shape}): expected (2, 10)")


def write_schedule(path: str | Path, sched: GainSchedule) -> Path:
    """Write ``schedule.json`` atomically (the gains must already be written at ``path.parent / gain_file``)."""
    path = Path(path)
    _check_points(sched.points, sched.wheelbase_m, path)
    d = sched.to_json()
    parsed = json.loads(json.dumps(d, allow_nan=False))
    d["checksum"] = canonical_checksum(parsed)
    return write_text_atomic(path, json.dumps(d, indent=2, allow_nan=False) + "\n", prefix=".schedule-")


def _field(d: dict, key: str, path: Path, kind: type | tuple[type, ...]) -> Any:
    if key not in d:
        raise _fail(path, f"missing key {key!r} (not a {FORMAT} file?); {_REGEN}")
    v = d[key]
    if not isinstance(v, kind) or isinstance(v, bool) and kind is not bool:
        raise _fail(path, f"{key} = {v!r}: expected {getattr(kind, '__name__', kind)}")
    return v


def read_schedule(path: str | Path) -> GainSchedule:
    """Read ``schedule.json`` and every gain it names; any corruption gives a one-line :class:`ArtifactError`.

    Refused: unreadable or invalid JSON, another ``format``, a wrong ``checksum`` (edited), missing keys, a gain
    file whose checksum is not the recorded one (replaced or edited), speeds not strictly increasing, a preview
    delay that is not ``wheelbase / speed``, a gain that is not a (2, 10) preview controller.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise _fail(path, f"cannot read the schedule ({exc.__class__.__name__}: {exc}); {_REGEN}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise _fail(path, f"format = {got!r}: expected {FORMAT!r}; {_REGEN}")
    stored = doc.pop("checksum", None)
    if stored != canonical_checksum(doc):
        raise _fail(path, f"checksum mismatch (the file was edited or corrupted); {_REGEN}")
    known = {"format", "name", "controller", "method", "spec_hash", "wheelbase_m", "speed_range_kmh", "points",
             "check", "dbc", "versions"}
    extra = sorted(set(doc) - known)
    if extra:
        raise _fail(path, f"unknown key(s) {', '.join(extra)}; {_REGEN}")
    wheelbase = float(_field(doc, "wheelbase_m", path, (int, float)))
    rng = _field(doc, "speed_range_kmh", path, list)
    if len(rng) != 2 or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in rng) \
            or not 0 < rng[0] < rng[1]:
        raise _fail(path, f"speed_range_kmh = {rng!r}: expected [low, high] with 0 < low < high")
    points = []
    for i, p in enumerate(_field(doc, "points", path, list)):
        if not isinstance(p, dict):
            raise _fail(path, f"points[{i}] = {p!r}: expected an object")
        gfile = _field(p, "gain_file", path, str)
        gpath = path.parent / gfile
        art = read_gain(gpath)
        if art.checksum() != _field(p, "gain_checksum", path, str):
            raise _fail(path, f"{gfile}: its checksum is not the one the schedule recorded (the gain was replaced "
                              f"or edited); {_REGEN}")
        points.append(SchedulePoint(float(_field(p, "speed_kmh", path, (int, float))),
                                    float(_field(p, "preview_delay_s", path, (int, float))), art, gfile))
    _check_points(points, wheelbase, path)
    sched = GainSchedule(
        name=_field(doc, "name", path, str), controller=_field(doc, "controller", path, str),
        method=_field(doc, "method", path, str), spec_hash=_field(doc, "spec_hash", path, str),
        wheelbase_m=wheelbase, speed_range_kmh=(float(rng[0]), float(rng[1])), points=tuple(points),
        check=_field(doc, "check", path, dict), dbc=_field(doc, "dbc", path, dict),
        versions=_field(doc, "versions", path, dict))
    lo, hi = sched.speed_range_kmh
    if sched.speeds_kmh[0] > lo or sched.speeds_kmh[-1] < hi:
        raise _fail(path, f"grid {sched.speeds_kmh[0]:g}..{sched.speeds_kmh[-1]:g} km/h does not cover "
                          f"speed_range_kmh {lo:g}..{hi:g}; {_REGEN}")
    return sched


def is_schedule_file(path: str | Path) -> bool:
    """Whether ``path`` is a file whose JSON ``format`` is :data:`FORMAT` (a schedule, not a ``gain.json``); an
    unreadable or non-JSON file is not (its reader then says why)."""
    try:
        with open(path, encoding="utf-8") as f:
            doc = json.load(f)
    except (OSError, UnicodeDecodeError, ValueError):
        return False
    return isinstance(doc, dict) and doc.get("format") == FORMAT
