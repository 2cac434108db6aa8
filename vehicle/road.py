"""Road inputs for the half-car: the paper's bump (eq. 63) and ISO 8608 random roads (eq. 64).

Every profile is a function of time **for the front wheel**, evaluable at arbitrary times (not only
on a sample grid), and gives both the road displacement ``zr(t)`` and the road velocity ``dzr(t)``
(the half-car's disturbance input is the road *velocity*, ``W = [dzrf, dzrr]``).  The rear wheel
rolls over the same road ``d = (a + b)/v`` seconds later; :func:`rear_input` and
:func:`wheel_inputs` evaluate it *exactly* at ``t - d`` (the plant emulator must use this exact
delay, the Pade filter belongs to the controller only).

Profiles
--------
:class:`Bump`
    The cosine bump of the seed's eq. 63, ``zr = (hb/2)(1 - cos(2 pi (t - t0)/T))`` on
    ``t0 <= t <= t0 + T``, defined physically by its height and **length** so that a different
    speed changes its duration ``T = length/v``.  The paper's ``5 pi (t - 1)`` is ``T = 0.4 s``,
    i.e. a bump 0.4 s x 12.5 m/s = **5 m** long at 45 km/h, starting at ``t0 = 1 s``.
:class:`RandomRoad`
    An ISO 8608 random road of class A-H, generated as a *spatial* profile ``z(x)`` and evaluated
    at ``x = v t``, so that the rear wheel sees exactly ``z(v t - (a + b))``.
:class:`vehicle.drive.DrivenRoad` with a :class:`vehicle.drive.SpeedProfile`
    A varying speed: either surface as a function of position, the front wheel at ``s(t) = integral of v``
    and the rear at ``s(t) - (a + b)`` (:func:`rear_profile`), road velocities ``dz/ds v(t)``.  At a
    constant speed the two profiles above are used as they are (the rear: the front ``(a + b)/v`` later).

ISO 8608 model
--------------
The seed's eq. 64 is the time-domain form of the first-order spatial filter

    dz/dx = -2 pi n00 z + 2 pi n0 sqrt(G0) xi(x),          (x = v t gives eq. 64 with f0 = n00 v)

with ``n0 = 0.1 m^-1``, ``G0 = Gd(n0)`` from the ISO 8608 class table (:data:`ISO8608_G0`, the
geometric means of the classes, x4 from one class to the next) and ``xi`` a white noise whose
**one-sided** PSD is 1 (``E[xi(x) xi(x')] = delta(x - x')/2``).  With that convention the one-sided
displacement PSD is ``G0 n0^2/(n^2 + n00^2)``, i.e. ISO 8608's ``Gd(n) = G0 (n/n0)^-2`` (waviness
w = 2) wherever ``n >> n00``; ISO 8608 defines ``Gd`` as a one-sided PSD.  (Reading eq. 64's
``omega`` as white noise of unit *two-sided* intensity instead would double the PSD and make every
RMS sqrt(2) larger; the paper does not say which it used.)

The paper does not give ``f0``.  We use ``f0 = 0.011 v Hz``, i.e. the spatial cut-off
``n00 = 0.011 m^-1`` (:data:`N00_DEFAULT`, wavelength 91 m), the common choice quoted in
seed-decoded.md; it sits at the lower limit ISO 8608:2016 recommends for on-road profiles
(0.01 cycles/m, clause 5 note 2), so the profile follows ``Gd(n)`` over the whole band that matters
to a car, and its displacement variance stays finite: ``sigma^2 = pi n0^2 G0/(2 n00)`` (9.6 mm RMS
for class B).

Discretisation: the filter is an Ornstein-Uhlenbeck process in ``x``; it is sampled *exactly* on a
grid of step ``dx`` (AR(1) recursion with coefficient ``exp(-2 pi n00 dx)`` and the exact one-step
variance), starting from its stationary distribution, and interpolated piecewise linearly.  So
``zr`` is continuous, ``dzr = v dz/dx`` is piecewise constant (right-continuous at the knots), and
:meth:`RandomRoad.breakpoints` lists the knot times for an integrator that wants to step exactly
between them.  The default ``dx = 0.01 m`` puts the grid's Nyquist frequency at 50 m^-1, far above
ISO 8608's 10 m^-1 upper limit for vibration work (and above the tyre's enveloping cut-off).

Examples
--------
>>> import numpy as np
>>> bump = Bump()                                   # the paper's: 0.1 m high, 5 m long, at 12.5 m/s
>>> bump.duration, round(bump.displacement(1.2), 12)
(0.4, 0.1)
>>> road = RandomRoad.generate("B", speed=12.5, duration=5.0, seed=1)
>>> zf, zr, dzf, dzr = wheel_inputs(road, np.array([1.0]), wheelbase=2.8)
>>> bool(zr[0] == road.displacement(1.0 - 2.8 / 12.5))
True
"""

from __future__ import annotations

import logging
import math
import numbers
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from suspension_core.errors import ConfigError

__all__ = [
    "N0",
    "N00_DEFAULT",
    "ISO8608_G0",
    "ISO8608_CLASSES",
    "PAPER_SPEED",
    "RoadProfile",
    "Bump",
    "RandomRoad",
    "WheelInputs",
    "check_positive",
    "iso8608_g0",
    "iso8608_psd",
    "preview_delay",
    "rear_input",
    "rear_profile",
    "wheel_inputs",
]

log = logging.getLogger(__name__)

#: ISO 8608 reference spatial frequency n0, in cycles/m.
N0: float = 0.1

#: Default lower cut-off spatial frequency n00 = f0/v, in cycles/m (f0 = 0.011 v Hz).
N00_DEFAULT: float = 0.011

#: The paper's forward speed, 45 km/h, in m/s.
PAPER_SPEED: float = 12.5

#: ISO 8608 road classes: Gd(n0) at n0 = 0.1 m^-1, geometric mean of each class, in m^3
#: (A 16e-6 ... H 262144e-6; the class bounds are these values /2 and x2).
ISO8608_G0: dict[str, float] = {
    "A": 16e-6,
    "B": 64e-6,
    "C": 256e-6,
    "D": 1024e-6,
    "E": 4096e-6,
    "F": 16384e-6,
    "G": 65536e-6,
    "H": 262144e-6,
}

#: The accepted class letters, in order.
ISO8608_CLASSES: tuple[str, ...] = tuple(ISO8608_G0)


def iso8608_g0(road_class: str) -> float:
    """Gd(n0) in m^3 of an ISO 8608 class letter (the class's geometric mean).

    Parameters
    ----------
    road_class : str
        One of ``"A"`` ... ``"H"`` (case-insensitive).

    Raises
    ------
    ConfigError
        for any other value, naming it and the accepted letters.

    Examples
    --------
    >>> iso8608_g0("B")
    6.4e-05
    """
    key = road_class.strip().upper() if isinstance(road_class, str) else road_class
    if key not in ISO8608_G0:
        raise ConfigError(
            f"ISO 8608 road class {road_class!r} is not one of {', '.join(ISO8608_CLASSES)}")
    return ISO8608_G0[key]


def iso8608_psd(n: ArrayLike, g0: float, *, n0: float = N0, waviness: float = 2.0) -> NDArray[np.float64]:
    """ISO 8608 fitted displacement PSD ``Gd(n) = G0 (n/n0)^-w`` (one-sided, m^3), ``n`` in cycles/m.

    Examples
    --------
    >>> float(iso8608_psd(0.2, 64e-6))
    1.6e-05
    """
    return g0 * (np.asarray(n, dtype=float) / n0) ** (-waviness)


def preview_delay(wheelbase: float, speed: float) -> float:
    """The wheelbase preview time ``d = (a + b)/v`` in s.

    Examples
    --------
    >>> round(preview_delay(2.8, 12.5), 3)
    0.224
    """
    check_positive("wheelbase", wheelbase, "m")
    check_positive("speed", speed, "m/s")
    return wheelbase / speed


@runtime_checkable
class RoadProfile(Protocol):
    """A road input for the front wheel as a function of time (the protocol both profiles satisfy)."""

    @property
    def speed(self) -> float:
        """Forward speed in m/s."""
        ...

    def displacement(self, t: ArrayLike) -> NDArray[np.float64] | float:
        """Road height zr(t) under the front wheel, m."""
        ...

    def velocity(self, t: ArrayLike) -> NDArray[np.float64] | float:
        """Road vertical velocity dzr/dt under the front wheel, m/s."""
        ...

    def breakpoints(self, t0: float, t1: float) -> NDArray[np.float64]:
        """Times in [t0, t1] where the velocity is not smooth (for an exact integrator)."""
        ...


@dataclass(frozen=True)
class WheelInputs:
    """Road displacement and velocity under both wheels at the same times (arrays of one shape)."""

    zrf: NDArray[np.float64]
    zrr: NDArray[np.float64]
    dzrf: NDArray[np.float64]
    dzrr: NDArray[np.float64]

    def __iter__(self):
        return iter((self.zrf, self.zrr, self.dzrf, self.dzrr))

    @property
    def W(self) -> NDArray[np.float64]:
        """The half-car's disturbance input ``[dzrf, dzrr]`` stacked on the last axis."""
        return np.stack([self.dzrf, self.dzrr], axis=-1)


def rear_input(profile: RoadProfile, t: ArrayLike,
               delay: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Road displacement and velocity under the rear wheel: the front input evaluated at ``t - delay``.

    Parameters
    ----------
    profile : RoadProfile
    t : array_like
        times, s.
    delay : float
        the preview delay ``d = (a + b)/v`` in s (see :func:`preview_delay`).

    Examples
    --------
    >>> z, dz = rear_input(Bump(), [1.424], 0.224)
    >>> round(float(z[0]), 12)
    0.1
    """
    if not math.isfinite(delay) or delay < 0:
        raise ConfigError(f"preview delay {delay!r} s must be finite and >= 0")
    tr = np.asarray(t, dtype=float) - delay
    return (np.asarray(profile.displacement(tr), dtype=float),
            np.asarray(profile.velocity(tr), dtype=float))


def wheel_inputs(profile: RoadProfile, t: ArrayLike, wheelbase: float) -> WheelInputs:
    """Front and rear road inputs at times ``t``; the rear is the front delayed by exactly ``wheelbase/v``.

    Examples
    --------
    >>> w = wheel_inputs(Bump(), [1.2, 1.424], wheelbase=2.8)
    >>> [round(float(v), 6) for v in w.zrf], [round(float(v), 6) for v in w.zrr]
    ([0.1, 0.0], [0.0, 0.1])
    """
    tt = np.asarray(t, dtype=float)
    rear = rear_profile(profile, wheelbase)
    if rear is not None:   # a varying speed: the rear wheel at s(t) - wheelbase
        zr = np.asarray(rear.displacement(tt), dtype=float)
        dzr = np.asarray(rear.velocity(tt), dtype=float)
    else:
        d = preview_delay(wheelbase, profile.speed)
        zr, dzr = rear_input(profile, tt, d)
    return WheelInputs(np.asarray(profile.displacement(tt), dtype=float), zr,
                       np.asarray(profile.velocity(tt), dtype=float), dzr)


# --------------------------------------------------------------------------------------------
# The bump (eq. 63)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Bump:
    """A one-period cosine bump: ``zr = (h/2)(1 - cos(2 pi (t - t0)/T))`` for ``t0 <= t <= t0 + T``.

    Defined by its physical ``length``; the duration is ``T = length/speed``.  The defaults are the
    paper's eq. 63: ``hb = 0.1 m``, ``T = 0.4 s`` at 12.5 m/s, i.e. a 5 m long bump, entered by the
    front wheel at ``t0 = 1 s``.

    Parameters
    ----------
    height : float
        bump height hb, m.
    length : float
        bump length along the road, m.
    start_time : float
        time at which the front wheel reaches the bump, s.
    speed : float
        forward speed, m/s.

    Examples
    --------
    >>> b = Bump()
    >>> round(b.velocity_l2_norm, 5)            # ||dzrf||_2 in m/s*sqrt(s)
    0.35124
    >>> Bump(speed=25.0).duration               # same 5 m bump, twice the speed: half the time
    0.2
    >>> Bump.from_duration(duration=0.4).length
    5.0
    """

    height: float = 0.1
    length: float = 5.0
    start_time: float = 1.0
    speed: float = PAPER_SPEED

    def __post_init__(self) -> None:
        check_positive("bump height", self.height, "m")
        check_positive("bump length", self.length, "m")
        check_positive("speed", self.speed, "m/s")
        if not math.isfinite(self.start_time):
            raise ConfigError(f"bump start_time {self.start_time!r} s must be finite")

    @classmethod
    def from_duration(cls, height: float = 0.1, start_time: float = 1.0, duration: float = 0.4,
                      speed: float = PAPER_SPEED) -> Bump:
        """The bump that lasts ``duration`` s at ``speed`` (the paper's form, eq. 63)."""
        check_positive("bump duration", duration, "s")
        return cls(height=height, length=duration * speed, start_time=start_time, speed=speed)

    @property
    def duration(self) -> float:
        """Time the wheel spends on the bump, ``length/speed`` in s."""
        return self.length / self.speed

    @property
    def end_time(self) -> float:
        """``start_time + duration`` in s."""
        return self.start_time + self.duration

    @property
    def velocity_l2_norm(self) -> float:
        """Analytic ``||dzr||_2 = sqrt(hb^2 pi^2/(2 T))`` in m/s*sqrt(s) (0.35124 for the paper's bump)."""
        return math.sqrt(self.height**2 * math.pi**2 / (2.0 * self.duration))

    def _phase(self, t: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.bool_], bool]:
        tt = np.asarray(t, dtype=float)
        on = (tt >= self.start_time) & (tt <= self.end_time)
        return 2.0 * math.pi * (tt - self.start_time) / self.duration, on, tt.ndim == 0

    def displacement(self, t: ArrayLike) -> NDArray[np.float64] | float:
        """Road height under the front wheel, m (a float for a scalar ``t``)."""
        ph, on, scalar = self._phase(t)
        z = np.where(on, 0.5 * self.height * (1.0 - np.cos(ph)), 0.0)
        return float(z) if scalar else z

    def velocity(self, t: ArrayLike) -> NDArray[np.float64] | float:
        """Road vertical velocity under the front wheel, m/s: ``(h pi/T) sin(2 pi (t - t0)/T)`` on it."""
        ph, on, scalar = self._phase(t)
        v = np.where(on, 0.5 * self.height * (2.0 * math.pi / self.duration) * np.sin(ph), 0.0)
        return float(v) if scalar else v

    def breakpoints(self, t0: float, t1: float) -> NDArray[np.float64]:
        """The bump's start and end times that fall in ``[t0, t1]`` (the acceleration jumps there)."""
        b = np.array([self.start_time, self.end_time])
        return b[(b >= t0) & (b <= t1)]


# --------------------------------------------------------------------------------------------
# ISO 8608 random road (eq. 64), spatial formulation
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class RandomRoad:
    """An ISO 8608 random road profile ``z(x)`` on a uniform grid, seen by the front wheel at ``x = v t``.

    Build it with :meth:`generate`.  The profile is piecewise linear between the grid knots
    ``x[k] = x_start + k dx``; the front wheel is at ``x = 0`` at ``t = 0``, so the grid starts at a
    negative ``x_start`` to give the rear wheel a road too.

    Attributes
    ----------
    road_class : str
        ISO 8608 class letter.
    g0 : float
        Gd(n0) in m^3.
    speed : float
        forward speed v, m/s.
    n00 : float
        lower cut-off spatial frequency, cycles/m (``f0 = n00 v`` Hz).
    dx : float
        grid step, m.
    x_start : float
        position of the first knot, m.
    z : ndarray
        heights at the knots, m (read-only).
    seed : int or None
        the seed it was generated from, if an integer was given.

    Examples
    --------
    >>> r = RandomRoad.generate("C", speed=20.0, duration=2.0, seed=7)
    >>> round(r.f0, 12)                         # Hz, = 0.011 * 20
    0.22
    >>> np.array_equal(r.z, RandomRoad.generate("C", speed=20.0, duration=2.0, seed=7).z)
    True
    """

    road_class: str
    g0: float
    speed: float
    n00: float
    dx: float
    x_start: float
    z: NDArray[np.float64] = field(repr=False)
    seed: int | None = None
    _slope: NDArray[np.float64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        z = np.array(self.z, dtype=float)
        if z.ndim != 1 or z.size < 2:
            raise ConfigError(f"a road profile needs at least 2 knots, got shape {z.shape}")
        z.setflags(write=False)
        slope = np.diff(z) / self.dx
        slope.setflags(write=False)
        object.__setattr__(self, "z", z)
        object.__setattr__(self, "_slope", slope)

    @property
    def interval_slopes(self) -> NDArray[np.float64]:
        """The profile's slope on each grid interval, ``diff(z) / dx`` (read-only; what :meth:`velocity`
        multiplies by the speed)."""
        return self._slope

    @classmethod
    def generate(cls, road_class: str = "B", *, speed: float = PAPER_SPEED, duration: float = 20.0,
                 seed: int | np.random.Generator | None = 0, dx: float = 0.01,
                 n00: float = N00_DEFAULT, history: float = 10.0, stationary: bool = True) -> RandomRoad:
        """Generate a class ``road_class`` road long enough for ``duration`` s at ``speed``.

        Parameters
        ----------
        road_class : str
            ISO 8608 class, ``"A"`` ... ``"H"``; ``"B"`` (the paper's) by default.
        speed : float
            forward speed, m/s (``f0 = n00 speed`` Hz).
        duration : float
            the front wheel's time on the road, s: the grid covers ``0 <= x <= speed*duration``.
        seed : int, numpy.random.Generator or None
            an integer seeds ``numpy.random.default_rng``; the same seed gives the same road.
        dx : float
            grid step, m.
        n00 : float
            lower cut-off spatial frequency, cycles/m.
        history : float
            road behind the front wheel's start, m (must be >= the wheelbase, so the rear wheel is on
            the road from ``t = 0``).
        stationary : bool
            start from the stationary distribution (default) rather than from ``z = 0``.

        Raises
        ------
        ConfigError
            for an unknown class or a non-positive speed, duration, step or cut-off.
        """
        g0 = iso8608_g0(road_class)
        check_positive("speed", speed, "m/s")
        check_positive("duration", duration, "s")
        check_positive("road grid step dx", dx, "m")
        check_positive("cut-off spatial frequency n00", n00, "cycles/m")
        if not math.isfinite(history) or history < 0:
            raise ConfigError(f"road history {history!r} m must be finite and >= 0")
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        n_back = int(math.ceil(history / dx - 1e-9))
        n_ahead = int(math.ceil(speed * duration / dx - 1e-9))
        n = n_back + n_ahead + 1
        z = cls._ou_samples(n, dx, g0, n00, rng, stationary)
        return cls(road_class=road_class.strip().upper(), g0=g0, speed=float(speed), n00=float(n00),
                   dx=float(dx), x_start=-n_back * dx, z=z,
                   seed=seed if isinstance(seed, int) else None)

    @staticmethod
    def _ou_samples(n: int, dx: float, g0: float, n00: float, rng: np.random.Generator,
                    stationary: bool) -> NDArray[np.float64]:
        """Exact samples of dz/dx = -alpha z + beta xi (one-sided unit PSD xi) on a grid of step dx."""
        alpha = 2.0 * math.pi * n00
        var = math.pi * N0**2 * g0 / (2.0 * n00)          # stationary variance, beta^2 (1/2)/(2 alpha)
        phi = math.exp(-alpha * dx)
        step_sd = math.sqrt(var * -math.expm1(-2.0 * alpha * dx))
        e = rng.standard_normal(n)
        e[0] *= math.sqrt(var) if stationary else 0.0
        e[1:] *= step_sd
        # z[k] = phi z[k-1] + e[k], as a linear filter (exact, vectorised)
        from scipy.signal import lfilter

        return lfilter([1.0], [1.0, -phi], e)

    # ---- derived -------------------------------------------------------------------------

    @property
    def f0(self) -> float:
        """Temporal cut-off ``f0 = n00 v`` in Hz (the seed's eq. 64)."""
        return self.n00 * self.speed

    @property
    def x(self) -> NDArray[np.float64]:
        """Knot positions, m."""
        return np.asarray(self.x_start + self.dx * np.arange(self.z.size), dtype=np.float64)

    @property
    def x_end(self) -> float:
        """Position of the last knot, m."""
        return self.x_start + self.dx * (self.z.size - 1)

    @property
    def t_range(self) -> tuple[float, float]:
        """Front-wheel times the profile covers, s."""
        return self.x_start / self.speed, self.x_end / self.speed

    @property
    def stationary_rms(self) -> float:
        """Theoretical RMS height of the filtered-white-noise model, ``sqrt(pi n0^2 G0/(2 n00))`` m."""
        return math.sqrt(math.pi * N0**2 * self.g0 / (2.0 * self.n00))

    def psd(self, n: ArrayLike) -> NDArray[np.float64]:
        """The model's one-sided displacement PSD ``G0 n0^2/(n^2 + n00^2)`` in m^3 (``n`` in cycles/m)."""
        nn = np.asarray(n, dtype=float)
        return self.g0 * N0**2 / (nn**2 + self.n00**2)

    # ---- evaluation ----------------------------------------------------------------------

    def _index(self, x: NDArray[np.float64]) -> NDArray[np.intp]:
        lo, hi = self.x_start, self.x_end
        tol = 1e-9 * max(1.0, abs(lo), abs(hi))
        if x.size and (np.min(x) < lo - tol or np.max(x) > hi + tol):
            raise ConfigError(
                f"road position {float(np.min(x)):.6g}..{float(np.max(x)):.6g} m is outside the generated "
                f"profile {lo:.6g}..{hi:.6g} m (front-wheel time {lo / self.speed:.6g}.."
                f"{hi / self.speed:.6g} s): generate a longer road")
        # a position within 1e-7 grid steps below a knot counts as that knot (right-continuous
        # velocity at the knots despite rounding in x = v t)
        k = np.floor((x - self.x_start) / self.dx + 1e-7).astype(np.intp)
        return np.clip(k, 0, self.z.size - 2)

    def height(self, x: ArrayLike) -> NDArray[np.float64] | float:
        """Profile height z(x) at road positions ``x`` (m), piecewise linear between the knots."""
        xx = np.asarray(x, dtype=float)
        k = self._index(np.atleast_1d(xx))
        xr = np.atleast_1d(xx)
        z = self.z[k] + self._slope[k] * (xr - (self.x_start + k * self.dx))
        return float(z[0]) if xx.ndim == 0 else z.reshape(xx.shape)

    def slope(self, x: ArrayLike) -> NDArray[np.float64] | float:
        """Profile slope dz/dx at ``x`` (piecewise constant, right-continuous at the knots)."""
        xx = np.asarray(x, dtype=float)
        s = self._slope[self._index(np.atleast_1d(xx))]
        return float(s[0]) if xx.ndim == 0 else s.reshape(xx.shape)

    def displacement(self, t: ArrayLike) -> NDArray[np.float64] | float:
        """Road height under the front wheel at times ``t``: ``z(v t)``, m."""
        return self.height(np.asarray(t, dtype=float) * self.speed)

    def velocity(self, t: ArrayLike) -> NDArray[np.float64] | float:
        """Road vertical velocity under the front wheel: ``v dz/dx(v t)``, m/s (piecewise constant)."""
        tt = np.asarray(t, dtype=float)
        s = self.slope(tt * self.speed)
        return self.speed * s if tt.ndim == 0 else self.speed * np.asarray(s)

    def breakpoints(self, t0: float, t1: float) -> NDArray[np.float64]:
        """Front-wheel times of the knots in ``[t0, t1]`` (where the velocity jumps); rear: add ``d``."""
        k0 = max(0, int(math.floor((t0 * self.speed - self.x_start) / self.dx)))
        k1 = min(self.z.size - 1, int(math.ceil((t1 * self.speed - self.x_start) / self.dx)))
        tk = (self.x_start + self.dx * np.arange(k0, k1 + 1)) / self.speed
        return np.asarray(tk[(tk >= t0) & (tk <= t1)], dtype=np.float64)


def check_positive(name: str, value: float, unit: str) -> None:
    """Refuse ``value`` unless it is a finite real number > 0 (one-line :class:`ConfigError` naming ``name``)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value) \
            or value <= 0:
        raise ConfigError(f"{name} {value!r} {unit} must be a finite number > 0")


def rear_profile(profile: RoadProfile, wheelbase: float) -> RoadProfile | None:
    """The rear wheel's own road profile where the rear is not a constant delay of the front (a
    :class:`vehicle.drive.DrivenRoad`: ``profile.behind(wheelbase)``); None for a constant-speed profile, whose rear
    input is the front's ``wheelbase/v`` later (:func:`rear_input`)."""
    behind = getattr(profile, "behind", None)      # a road by position (vehicle.drive.DrivenRoad)
    return behind(wheelbase) if callable(behind) else None
