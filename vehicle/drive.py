"""Driving at a varying speed: a piecewise-linear speed profile with its exact position integral
(:class:`SpeedProfile`), and a road as a function of position driven with it (:class:`DrivenRoad`: the front
wheel at ``s(t)``, a wheel behind it at ``s(t) - offset``, road velocities ``dz/ds v(t)``).

The surfaces (:class:`vehicle.road.RandomRoad`, :class:`vehicle.road.Bump`) and the constant-speed inputs are
:mod:`vehicle.road`; :func:`vehicle.road.rear_profile` gives a driven road's rear wheel.
"""

from __future__ import annotations

import bisect
import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from suspension_core.errors import ConfigError
from vehicle.road import PAPER_SPEED, Bump, RandomRoad, check_positive

__all__ = ["MIN_PROFILE_SPEED", "SpeedProfile", "DrivenRoad"]

# --------------------------------------------------------------------------------------------
# Varying speed: a speed profile, and a road as a function of position driven with it
# --------------------------------------------------------------------------------------------

#: slowest speed a profile may reach, m/s (1 km/h): the car must keep rolling (``t(s)`` is defined)
MIN_PROFILE_SPEED: float = 1.0 / 3.6


@dataclass(frozen=True)
class SpeedProfile:
    """A piecewise-linear forward speed ``v(t)``, and its exact position integral ``s(t)``.

    The speed is linear between the knots ``(times[i], speeds[i])`` and constant before the first
    and after the last; the front wheel is at ``s(0) = 0``.  Between two knots ``s`` is the exact
    quadratic ``s_i + v_i (t - t_i) + a_i (t - t_i)^2 / 2``, and :meth:`time_at` inverts it in closed
    form, so every road position maps to one time (the speed stays >= :data:`MIN_PROFILE_SPEED`).

    Parameters
    ----------
    times : tuple of float
        knot times, s, strictly increasing, the first >= 0.
    speeds : tuple of float
        the speed at each knot, m/s, each in ``[MIN_PROFILE_SPEED, 100]``.
    label : str
        short name for run ids (e.g. ``"ramp20-120"``); default from the knots.

    Examples
    --------
    >>> p = SpeedProfile.ramp(20.0, 120.0, 30.0)          # km/h, over 30 s
    >>> round(p.speed(15.0) * 3.6, 9), round(float(p.position(30.0)), 9)   # mean speed 70 km/h for 30 s
    (70.0, 583.333333333)
    >>> round(float(p.time_at(p.position(12.3))), 12)
    12.3
    >>> SpeedProfile.constant(45.0).is_constant
    True
    """

    times: tuple[float, ...]
    speeds: tuple[float, ...]
    label: str = ""
    _acc: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _pos: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        t = tuple(float(v) for v in self.times)
        v = tuple(float(x) for x in self.speeds)
        if not t or len(t) != len(v):
            raise ConfigError(f"speed profile: {len(t)} knot times and {len(v)} speeds, expected the same number >= 1")
        for x in t:
            if not math.isfinite(x) or x < 0:
                raise ConfigError(f"speed profile knot time {x!r} s: expected a finite time >= 0")
        for a, b in zip(t[:-1], t[1:]):
            if not b > a:
                raise ConfigError(f"speed profile knot time {b!r} s: expected > the previous one, {a!r} s")
        for x in v:
            if not (math.isfinite(x) and MIN_PROFILE_SPEED <= x <= 100.0):
                raise ConfigError(f"speed profile speed {x * 3.6:g} km/h: expected a finite speed in "
                                  f"[{MIN_PROFILE_SPEED * 3.6:g}, 360] km/h")
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "speeds", v)
        if not self.label:
            object.__setattr__(self, "label", "v" + "-".join(f"{x * 3.6:g}" for x in v))
        acc = [(v[i + 1] - v[i]) / (t[i + 1] - t[i]) for i in range(len(t) - 1)]
        pos = [v[0] * t[0]]
        for i in range(len(t) - 1):
            pos.append(pos[-1] + 0.5 * (v[i] + v[i + 1]) * (t[i + 1] - t[i]))
        object.__setattr__(self, "_acc", tuple(acc))
        object.__setattr__(self, "_pos", tuple(pos))

    # ---- constructors (speeds in km/h, as a driver states them) ------------------------------------
    @classmethod
    def constant(cls, kmh: float) -> SpeedProfile:
        """``kmh`` km/h all the time."""
        return cls((0.0,), (_kmh(kmh),), label=f"{kmh:g}kmh")

    @classmethod
    def ramp(cls, from_kmh: float, to_kmh: float, duration: float, start: float = 0.0) -> SpeedProfile:
        """``from_kmh`` until ``start`` s, then linearly to ``to_kmh`` over ``duration`` s, then held."""
        check_positive("speed ramp duration", duration, "s")
        return cls((float(start), float(start) + float(duration)), (_kmh(from_kmh), _kmh(to_kmh)),
                   label=f"ramp{from_kmh:g}-{to_kmh:g}")

    @classmethod
    def brake(cls, from_kmh: float, to_kmh: float, decel: float, start: float = 0.0) -> SpeedProfile:
        """``from_kmh`` until ``start`` s, then braking at a constant ``decel`` m/s^2 down to ``to_kmh``, held."""
        check_positive("braking deceleration", decel, "m/s^2")
        v0, v1 = _kmh(from_kmh), _kmh(to_kmh)
        if not v1 < v0:
            raise ConfigError(f"braking run {from_kmh:g} -> {to_kmh:g} km/h: expected the final speed below the first")
        return cls((float(start), float(start) + (v0 - v1) / float(decel)), (v0, v1),
                   label=f"brake{from_kmh:g}-{to_kmh:g}")

    @classmethod
    def piecewise(cls, points: Sequence[tuple[float, float]]) -> SpeedProfile:
        """Linear between the ``(t s, km/h)`` points, held before the first and after the last."""
        pts = list(points)
        return cls(tuple(p[0] for p in pts), tuple(_kmh(p[1]) for p in pts),
                   label="pwl" + "-".join(f"{p[1]:g}" for p in pts))

    # ---- evaluation --------------------------------------------------------------------------------
    @property
    def is_constant(self) -> bool:
        """Whether the speed never changes."""
        return all(v == self.speeds[0] for v in self.speeds)

    @property
    def initial_speed(self) -> float:
        """``v(0)``, m/s."""
        return self.speeds[0]

    @property
    def accelerations(self) -> tuple[float, ...]:
        """The acceleration on each segment between two knots, m/s^2 (one fewer than the knots)."""
        return self._acc

    @property
    def positions(self) -> tuple[float, ...]:
        """``s`` at each knot, m (what :meth:`position` adds the segment's quadratic to)."""
        return self._pos

    def _segment(self, t: float) -> int:
        """Index of the knot at or before ``t`` (-1 before the first)."""
        return bisect.bisect_right(self.times, t) - 1

    def speed(self, t: ArrayLike) -> NDArray[np.float64] | float:
        """``v(t)``, m/s (a float for a scalar ``t``)."""
        tt = np.asarray(t, dtype=float)
        if tt.ndim == 0:
            return self._speed1(float(tt))
        return np.array([self._speed1(float(x)) for x in tt.reshape(-1)]).reshape(tt.shape)

    def _speed1(self, t: float) -> float:
        i = self._segment(t)
        if i < 0:
            return self.speeds[0]
        if i >= len(self.times) - 1:
            return self.speeds[-1]
        return self.speeds[i] + self._acc[i] * (t - self.times[i])

    def position(self, t: ArrayLike) -> NDArray[np.float64] | float:
        """``s(t) = integral_0^t v``, m, exact (piecewise quadratic); ``v(0) t`` for ``t < 0``."""
        tt = np.asarray(t, dtype=float)
        if tt.ndim == 0:
            return self._position1(float(tt))
        return np.array([self._position1(float(x)) for x in tt.reshape(-1)]).reshape(tt.shape)

    def _position1(self, t: float) -> float:
        times, v, pos = self.times, self.speeds, self._pos
        if t < times[0]:
            return v[0] * t
        i = self._segment(t)
        dt = t - times[i]
        if i >= len(times) - 1:
            return pos[i] + v[i] * dt
        return pos[i] + v[i] * dt + 0.5 * self._acc[i] * dt * dt

    def time_at(self, s: ArrayLike) -> NDArray[np.float64] | float:
        """The time at which the front wheel is at position ``s`` (m): the inverse of :meth:`position`."""
        ss = np.asarray(s, dtype=float)
        if ss.ndim == 0:
            return self._time1(float(ss))
        return np.array([self._time1(float(x)) for x in ss.reshape(-1)]).reshape(ss.shape)

    def _time1(self, s: float) -> float:
        times, v, pos = self.times, self.speeds, self._pos
        if s < pos[0]:
            return s / v[0]
        i = bisect.bisect_right(pos, s) - 1
        ds = s - pos[i]
        if i >= len(times) - 1:
            return times[i] + ds / v[i]
        a = self._acc[i]
        # 0.5 a dt^2 + v dt - ds = 0, the root >= 0 in its cancellation-free form
        return times[i] + 2.0 * ds / (v[i] + math.sqrt(max(v[i] * v[i] + 2.0 * a * ds, 0.0)))

    def knots_between(self, t0: float, t1: float) -> list[float]:
        """The knot times in ``[t0, t1]`` (where the acceleration jumps)."""
        return [t for t in self.times if t0 <= t <= t1]

    def accelerating_windows(self) -> list[tuple[float, float]]:
        """The time intervals in which the speed changes."""
        return [(a, b) for a, b, va, vb in zip(self.times[:-1], self.times[1:], self.speeds[:-1], self.speeds[1:])
                if va != vb]


def _kmh(kmh: float) -> float:
    if isinstance(kmh, bool) or not isinstance(kmh, numbers.Real) or not math.isfinite(kmh):
        raise ConfigError(f"speed {kmh!r} km/h: expected a finite number")
    return float(kmh) / 3.6


@dataclass(frozen=True, eq=False)
class DrivenRoad:
    """A road as a function of position driven with a :class:`SpeedProfile`: the time profile one wheel sees.

    The front wheel is at ``s(t)``; a wheel ``behind`` metres behind it (the rear: the wheelbase
    ``a + b``) is at ``s(t) - behind``, so it sees the front's road at the earlier time when the front
    was where it is now.  Heights are the surface's at that position, road velocities
    ``dz/dt = dz/ds (s(t) - behind) v(t)``.

    Surfaces: an ISO 8608 :class:`RandomRoad` (its spatial profile ``z(x)``, the same knots whatever
    the speed) or a :class:`Bump` (placed where the front wheel is at the bump's ``start_time``, its
    physical ``length`` kept).  Over a random road the velocity is piecewise *linear* in time while the
    speed changes (the surface slope is constant between knots, the speed linear), constant while it
    does not; :meth:`breakpoints` lists the knot crossings and the profile's knots and
    :meth:`smooth_windows` where it ramps, for the plant's exact integrator.

    Examples
    --------
    >>> prof = SpeedProfile.ramp(20.0, 120.0, 10.0)
    >>> front = DrivenRoad(RandomRoad.generate("B", speed=12.5, duration=30.0, seed=1), prof)
    >>> rear = front.behind(2.8)
    >>> t = 4.0
    >>> tf = float(prof.time_at(prof.position(t) - 2.8))      # when the front was where the rear is now
    >>> bool(abs(rear.displacement(t) - front.displacement(tf)) < 1e-12)
    True
    """

    surface: Any
    profile: SpeedProfile
    offset: float = 0.0
    _kind: str = field(init=False, repr=False)
    _grid: tuple = field(init=False, repr=False)
    _bump: tuple = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.profile, SpeedProfile):
            raise ConfigError(f"driven road profile {self.profile!r}: expected a SpeedProfile")
        if not math.isfinite(self.offset) or self.offset < 0:
            raise ConfigError(f"driven road wheel offset {self.offset!r} m: expected a finite distance >= 0")
        surf = self.surface
        if isinstance(surf, RandomRoad):
            vk = surf.interval_slopes.tolist()
            object.__setattr__(self, "_kind", "grid")
            object.__setattr__(self, "_grid", (surf.x_start, surf.dx, vk, surf.x_start, surf.x_end))
            object.__setattr__(self, "_bump", ())
        elif isinstance(surf, Bump):
            x0 = float(self.profile.position(surf.start_time))
            object.__setattr__(self, "_kind", "bump")
            object.__setattr__(self, "_bump", (x0, x0 + surf.length, surf.height, surf.length))
            object.__setattr__(self, "_grid", ())
        else:
            raise ConfigError(f"driven road surface of type {type(surf).__qualname__}: expected a RandomRoad or a Bump")

    @property
    def speed(self) -> float:
        """The initial speed ``v(0)``, m/s (the profile's; the :class:`RoadProfile` attribute)."""
        return self.profile.initial_speed

    def behind(self, distance: float) -> DrivenRoad:
        """The road of a wheel ``distance`` m behind this one (the rear wheel: the wheelbase)."""
        check_positive("wheel distance", distance, "m")
        return DrivenRoad(self.surface, self.profile, self.offset + float(distance))

    def position(self, t: ArrayLike) -> NDArray[np.float64] | float:
        """This wheel's road position ``s(t) - offset``, m."""
        return np.asarray(self.profile.position(t), dtype=float) - self.offset if np.ndim(t) else \
            float(self.profile.position(t)) - self.offset

    # ---- surface at a position (scalar) ------------------------------------------------------------
    def _height_slope(self, x: float) -> tuple[float, float]:
        if self._kind == "grid":
            return float(self.surface.height(x)), float(self.surface.slope(x))
        x0, x1, h, ln = self._bump
        if x0 <= x <= x1:
            ph = 2.0 * math.pi * (x - x0) / ln
            return 0.5 * h * (1.0 - math.cos(ph)), 0.5 * h * (2.0 * math.pi / ln) * math.sin(ph)
        return 0.0, 0.0

    def _slope_fast(self, x: float) -> float:
        if self._kind == "grid":
            xs, dx, vk, lo, hi = self._grid
            tol = 1e-9 * max(1.0, abs(lo), abs(hi))
            if x < lo - tol or x > hi + tol:
                return float(self.surface.slope(x))   # raises the road's own ConfigError
            # the knot interval, with a tolerance far below what a wheel moves in the plant's 1 ns offsets
            k = math.floor((x - xs) / dx + 1e-9)
            return vk[0 if k < 0 else (len(vk) - 1 if k >= len(vk) else k)]
        return self._height_slope(x)[1]

    # ---- the RoadProfile interface -----------------------------------------------------------------
    def displacement(self, t: ArrayLike) -> NDArray[np.float64] | float:
        """Road height under this wheel at times ``t``, m."""
        tt = np.asarray(t, dtype=float)
        prof = self.profile
        vals = [self._height_slope(prof._position1(float(x)) - self.offset)[0] for x in tt.reshape(-1)]
        return vals[0] if tt.ndim == 0 else np.array(vals).reshape(tt.shape)

    def velocity(self, t: ArrayLike) -> NDArray[np.float64] | float:
        """Road vertical velocity under this wheel, ``dz/ds (s(t) - offset) v(t)``, m/s."""
        tt = np.asarray(t, dtype=float)
        if tt.ndim == 0:
            return self.velocity1(float(tt))
        return np.array([self.velocity1(float(x)) for x in tt.reshape(-1)]).reshape(tt.shape)

    def velocity1(self, t: float) -> float:
        """:meth:`velocity` at one time (a float; the plant's hot path)."""
        prof = self.profile
        return self._slope_fast(prof._position1(t) - self.offset) * prof._speed1(t)

    def breakpoints(self, t0: float, t1: float) -> NDArray[np.float64]:
        """Times in ``[t0, t1]`` where this wheel's road velocity has a kink or a jump: the surface's knots
        (crossed at ``t(x + offset)``) and the speed profile's knots."""
        return np.array(self.breakpoint_list(t0, t1), dtype=np.float64)

    def breakpoint_list(self, t0: float, t1: float) -> list[float]:
        """:meth:`breakpoints` as a sorted list of floats."""
        prof = self.profile
        x0, x1 = prof._position1(t0) - self.offset, prof._position1(t1) - self.offset
        out = prof.knots_between(t0, t1)
        if self._kind == "grid":
            xs, dx, _vk, lo, hi = self._grid
            k0 = max(0, int(math.floor((x0 - xs) / dx)))
            k1 = min(self.surface.z.size - 1, int(math.ceil((x1 - xs) / dx)))
            for k in range(k0, k1 + 1):
                t = prof._time1(xs + dx * k + self.offset)
                if t0 <= t <= t1:
                    out.append(t)
        else:
            for xb in self._bump[:2]:
                t = prof._time1(xb + self.offset)
                if t0 <= t <= t1:
                    out.append(t)
        return sorted(out)

    def all_breakpoints(self) -> list[float]:
        """Every breakpoint of this wheel over the whole surface, sorted and without repeats: what
        :meth:`breakpoint_list` gives for any ``[t0, t1]`` are the ones in that interval (the profile's knots
        included, for a precomputed table such as the compiled plant's)."""
        prof = self.profile
        if self._kind == "grid":
            lo, hi = self._grid[3] + self.offset, self._grid[4] + self.offset
        else:
            lo, hi = self._bump[0] + self.offset, self._bump[1] + self.offset
        return sorted(set(self.breakpoint_list(prof._time1(lo), prof._time1(hi))) | set(prof.times))

    def smooth_windows(self) -> list[tuple[float, float]]:
        """Time windows in which this wheel's road velocity varies smoothly (the plant integrates them in
        first-order-hold sub-steps): over a random road while the speed changes, over the bump while on it."""
        prof = self.profile
        if self._kind == "grid":
            return prof.accelerating_windows()
        xa, xb = self._bump[:2]
        return [(prof._time1(xa + self.offset), prof._time1(xb + self.offset))]

    @classmethod
    def for_run(cls, kind: str, profile: SpeedProfile, duration: float, *, road_class: str = "B", seed: int = 0,
                reference_speed: float = PAPER_SPEED, history: float = 10.0) -> DrivenRoad:
        """The front wheel's road of a run: ``kind`` ``"bump"`` (the paper's, reached at 1 s) or ``"random"``
        (ISO 8608 ``road_class``, ``seed``: the same spatial profile as the constant-speed road of that seed,
        long enough for ``duration`` s of the profile and 1 s more)."""
        if kind == "bump":
            return cls(Bump(speed=profile.initial_speed), profile)
        length = float(profile.position(duration + 1.0))
        road = RandomRoad.generate(road_class, speed=reference_speed, duration=length / reference_speed,
                                   seed=seed, history=history)
        return cls(road, profile)
