"""The plant emulator: the true half-car, the time-varying actuator delay and the force saturation.

The emulator is a discrete-event simulation that is exact for its inputs:

* **Force.** The command computed from the sample taken at ``t_j`` is applied from its *arrival*
  ``a_j`` on, where ``a_j - tau(a_j) = t_j`` (so the force at time t is ``u(t - tau(t))``, the
  command signal being held between samples), saturated at +-umax.  Commands arriving out of order
  (possible only for a delay that jumps, e.g. ``random``) follow the newest-wins rule of an actuator
  that keeps the most recent setpoint: a command older than the one applied is dropped.
* **Road.** The front wheel sees ``dzrf(t)`` from the road profile; the rear wheel sees exactly the
  same road ``d = (a + b)/v`` later (no Pade filter here: the filter lives in the controller only).
  At a varying speed (a ``vehicle.drive.DrivenRoad``) each wheel has its own road: the front at ``s(t)``,
  the rear at ``s(t) - (a + b)``, with its own breakpoints and smooth windows.
* **Integration.** Between events (sample instants, force arrivals, the road's breakpoints under
  either wheel) the force is constant and the road velocity is affine in time; the half-car is
  integrated in closed form in its modal coordinates (``e^{lambda h}`` and the first-order-hold
  integrals), so a piecewise-constant road velocity (the ISO 8608 profiles) is integrated exactly and a
  smooth one (the bump) to third order in the sub-step, which is capped at ``max_substep``.

  With ``E(s) = e^{lambda (t1 - s)}`` (one value per mode) the step from ``t0`` to ``t1`` is::

      z(t1) = E(t0) z(t0) + sum_i [(E(t_i) - E(t_{i+1})) b_i / lambda + E(t_{i+1}) phi2(h_i) r_i]

  over the intervals ``[t_i, t_{i+1}]`` of length ``h_i`` between the events, ``b_i`` the modal
  input at the start of the interval and ``r_i`` its change over it (zero where the road velocity is
  constant).  The first sum is taken by parts::

      z(t1) = E(t0) (z(t0) + b(t0+) / lambda) + (sum_s E(s) [b(s+) - b(s-)] - b(t1-)) / lambda + ...

  so a step costs one ``e^{lambda (t1 - s)}`` per event ``s`` at which an input jumps, and
  ``E(t0)`` is the same for every step.  The eigenvalues of the real matrix A come in
  complex-conjugate pairs (and real ones): one mode of each pair is integrated, in Python complex
  arithmetic, and ``x = Re(sum_m w_m V_m z_m)`` with ``w_m = 2`` for a pair.
"""

from __future__ import annotations

import cmath
import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hil.road_inputs import bump_constants, random_road_constants, vehicle_speed_kmh, vehicle_speed_steps
from suspension_core.errors import ConfigError
from suspension_core.params import VehicleParams
from vehicle.halfcar import half_car

__all__ = ["DelaySchedule", "PlantSample", "PlantEmulator", "ModalForm"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DelaySchedule:
    """The actuator delay tau(t) (seconds).

    kinds: ``"sine"`` ``mean + amplitude * sin(t / period_s)`` (the paper: 7.5 + 2.5 sin(t/25) ms),
    ``"zero"``, ``"constant"`` (``mean``), ``"random"`` (each command gets a delay drawn uniformly from
    [lo, hi] with ``seed``).  Values beyond the design bounds are allowed on purpose (fault tests).
    """

    kind: str = "sine"
    mean: float = 7.5e-3
    amplitude: float = 2.5e-3
    period_s: float = 25.0
    lo: float = 5e-3
    hi: float = 10e-3
    seed: int = 0

    def __post_init__(self) -> None:
        kinds = ("sine", "zero", "constant", "random")
        if self.kind not in kinds:
            raise ConfigError(f"delay kind {self.kind!r}: expected one of {', '.join(kinds)}")
        for name in ("mean", "lo", "hi"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"delay {name} = {v!r}: expected a finite delay >= 0 s")
        if self.kind == "sine" and self.mean - abs(self.amplitude) < 0:
            raise ConfigError(f"delay mean - |amplitude| = {self.mean - abs(self.amplitude)!r}: expected >= 0 s")
        if self.kind == "random" and self.lo > self.hi:
            raise ConfigError(f"delay lo = {self.lo!r} s: expected <= hi = {self.hi!r} s")

    def tau(self, t: float) -> float:
        """tau at time t (for ``random``: the mid value; per-command draws come from :meth:`arrivals`)."""
        kind = self.kind
        if kind == "sine":
            return self.mean + self.amplitude * math.sin(t / self.period_s)
        if kind == "zero":
            return 0.0
        if kind == "constant":
            return self.mean
        return 0.5 * (self.lo + self.hi)

    def arrival(self, t_issue: float, rng: np.random.Generator | None = None) -> float:
        """Arrival time a of a command issued at ``t_issue``: ``a - tau(a) = t_issue``."""
        if self.kind == "random":
            assert rng is not None
            return t_issue + float(rng.uniform(self.lo, self.hi))
        if self.kind == "sine":   # tau() inlined (the same expression), 5 evaluations
            mean, amp, period, sin = self.mean, self.amplitude, self.period_s, math.sin
            a = t_issue + (mean + amp * sin(t_issue / period))
            for _ in range(4):  # contraction: |d tau/dt| = amplitude/period << 1
                a = t_issue + (mean + amp * sin(a / period))
            return a
        a = t_issue + self.tau(t_issue)
        for _ in range(4):
            a = t_issue + self.tau(a)
        return a


@dataclass(frozen=True)
class PlantSample:
    """What the plant's sensors see at ``t = k Ts`` (physical units, before CAN quantisation)."""

    k: int
    t: float
    x: np.ndarray            # the 8 states (deflections, corner velocities, tyre deflections, wheel velocities)
    road_vel_front: float    # dzrf(t), m/s
    force_applied: np.ndarray  # saturated force acting at t, N
    tau: float               # tau(t), s
    saturated: tuple[bool, bool]

    def __init__(self, k: int, t: float, x: np.ndarray, road_vel_front: float, force_applied: np.ndarray, tau: float,
                 saturated: tuple[bool, bool]) -> None:
        # written out (the generated signature): a frozen dataclass's generated __init__ sets every
        # field through object.__setattr__, 3-4x slower, and one sample is made per step
        d = self.__dict__   # item stores: cheaper still than update() with keywords
        d["k"] = k
        d["t"] = t
        d["x"] = x
        d["road_vel_front"] = road_vel_front
        d["force_applied"] = force_applied
        d["tau"] = tau
        d["saturated"] = saturated


@dataclass(frozen=True)
class ModalForm:
    """:meth:`PlantEmulator.modal_form`: ``x = Re(out @ z)``, ``dz_m = lam_m z_m + bw0_m vf + bw1_m vr + bu0_m uf
    + bu1_m ur`` per mode ``m`` (``inv = 1 / lam``), and the road-smoothing windows."""

    lam: tuple[complex, ...]
    inv: tuple[complex, ...]
    bw0: tuple[complex, ...]
    bw1: tuple[complex, ...]
    bu0: tuple[complex, ...]
    bu1: tuple[complex, ...]
    out: np.ndarray
    z: tuple[complex, ...]
    smooth: tuple


@dataclass
class PlantEmulator:
    """Exact discrete-event half-car with delayed, saturated actuators.

    Parameters
    ----------
    vehicle : VehicleParams
    road : RoadProfile (vehicle.road)
        front-wheel road; the rear wheel gets it ``vehicle.preview_delay`` later.
    delay : DelaySchedule
    Ts : float
        sample period of the sensor frames (s).
    umax : float
        actuator saturation (N).
    ms : float, optional
        the actual body mass (default: nominal), to exercise robustness.
    max_substep : float
        cap on the integration sub-step for smooth road sections (s).
    """

    vehicle: VehicleParams
    road: Any   # a vehicle.road Bump or RandomRoad: velocity(t), breakpoints(t0, t1)
    delay: DelaySchedule
    Ts: float
    umax: float
    ms: float | None = None
    max_substep: float = 2.5e-4
    x0: np.ndarray | None = None
    k: int = field(default=0, init=False)
    x: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not self.Ts > 0:
            raise ConfigError(f"Ts = {self.Ts!r}: expected > 0 s")
        car = half_car(self.vehicle, self.ms)
        self.A, self.B = car.A, np.hstack([car.B1, car.B2])  # input [dzrf, dzrr, uf, ur]
        self.Cacc, self.Dacc = car.Cacc, car.Dacc
        lam, V = np.linalg.eig(self.A)
        if np.linalg.cond(V) > 1e8:
            raise ConfigError("half-car modal matrix is ill-conditioned; the closed-form integrator needs a "
                              "diagonalisable A")
        self._lam, self._V, self._Vi = lam, V, np.linalg.inv(V)
        self._Bt = self._Vi @ self.B
        self.d = self.vehicle.preview_delay
        self.x = np.zeros(8) if self.x0 is None else np.asarray(self.x0, dtype=float).copy()
        self._pending: list[tuple[float, float, tuple[float, float]]] = []  # (arrival, j, u), by (arrival, j)
        self._u: tuple[float, float] | np.ndarray = (0.0, 0.0)  # commanded force acting (before saturation)
        self._u_index: float = -1   # the sample index of the command acting (fractional: issued between samples)
        self._rng = np.random.default_rng(self.delay.seed)
        self._setup_modes()
        self._z = [complex(v) for v in self._Vi[self._modes] @ self.x]
        self._setup_fast_paths()

    # ------------------------------------------------------------------ interface
    @property
    def t(self) -> float:
        return self.k * self.Ts

    def sample(self) -> PlantSample:
        """The sensor sample at the current instant ``k Ts`` (:meth:`sample_row` as a :class:`PlantSample`)."""
        x, vel, f0, f1, tau, sat_f, sat_r = self.sample_row()
        return PlantSample(self.k, self.k * self.Ts, np.array(x), vel, np.array((f0, f1)), tau, (sat_f, sat_r))

    def sample_row(self) -> tuple[list[float], float, float, float, float, bool, bool]:
        """:meth:`sample` as plain Python values, without the arrays and the sample object:
        ``(x as a list, road_vel_front, force_applied[0], force_applied[1], tau, saturated[0], saturated[1])``."""
        t = self.k * self.Ts
        if self._pending and self._pending[0][0] <= t + 1e-12:
            self._apply_arrivals(t)
        umax = self.umax
        u0, u1 = self._u
        f0 = -umax if u0 < -umax else (umax if u0 > umax else float(u0))   # np.clip, per element
        f1 = -umax if u1 < -umax else (umax if u1 > umax else float(u1))
        return (self.x.tolist(), self._vel(t), float(f0), float(f1), self.delay.tau(t), bool(abs(u0) > umax),
                bool(abs(u1) > umax))

    def command(self, j: float, u) -> float:
        """Register the command computed from sample ``j`` (fractional between samples); returns its arrival time."""
        a = self.delay.arrival(j * self.Ts, self._rng)
        if type(u) is tuple and len(u) == 2:
            uu = (float(u[0]), float(u[1]))
        else:
            arr = np.asarray(u, dtype=float)
            if arr.shape != (2,):
                raise ValueError(f"command of shape {arr.shape}: expected 2 forces")
            uu = (float(arr[0]), float(arr[1]))
        pending = self._pending
        late = False
        if pending:
            last = pending[-1]
            late = last[0] > a or (last[0] == a and last[1] > j)   # (arrival, j) order
        pending.append((a, j, uu))
        if late:  # out of order (a jumping delay): the stable sort keeps equal keys in arrival order
            pending.sort(key=lambda e: (e[0], e[1]))
        return a

    def body_accelerations(self, x: np.ndarray, u_applied: np.ndarray) -> np.ndarray:
        """[d2zc, d2phi] of the true plant; ``x`` (8,) or rows of states (n, 8), ``u_applied`` (2,) or (n, 2)."""
        return np.asarray(x) @ self.Cacc.T + np.asarray(u_applied) @ self.Dacc.T

    def speed_kmh(self, t: float) -> float:
        """The vehicle speed at time ``t`` in km/h (what ``PlantSensors.VehicleSpeed`` reports): the road's speed
        profile (a ``vehicle.drive.DrivenRoad``), else the vehicle's constant ``speed_kmh``."""
        if self._rear_road is None:
            return self._speed_const
        return vehicle_speed_kmh(self.vehicle, self.road, t)

    def speed_kmh_steps(self, n: int) -> np.ndarray:
        """:meth:`speed_kmh` at ``k Ts`` for ``k = 0 .. n - 1``."""
        return vehicle_speed_steps(self.vehicle, self.road, self.Ts, n)

    def advance(self) -> None:
        """Integrate exactly from ``k Ts`` to ``(k + 1) Ts`` (see the module docstring for the formula)."""
        Ts = self.Ts
        t0, t1 = self.k * Ts, (self.k + 1) * Ts
        d = self.d
        pending = self._pending
        ev = {t0, t1}
        for a, _, _ in pending:   # sorted by arrival
            if a >= t1:
                break
            if a > t0:
                ev.add(a)
        bps = self._breakpoints
        for b in bps(t0, t1):
            ev.add(t0 if b < t0 else (t1 if b > t1 else b))      # min(max(b, t0), t1)
        if self._rear_vel is None:
            for b in bps(t0 - d, t1 - d):
                b += d
                ev.add(t0 if b < t0 else (t1 if b > t1 else b))
        else:   # a varying speed: the rear wheel's own road (vehicle.drive.DrivenRoad)
            for b in self._rear_breakpoints(t0, t1):
                ev.add(t0 if b < t0 else (t1 if b > t1 else b))
        edges = sorted(ev)
        # sub-steps only where the road velocity is smooth but not constant (a declared property of
        # the profile; elsewhere it is constant between the events)
        foh: list[bool] | None = None
        if self._smooth:
            edges, foh = self._substeps(edges)
            if not any(foh):
                foh = None
        E0 = self._e_step(t1 - t0)
        F: list[complex] | None = None      # first-order-hold terms of the smooth intervals
        if foh is None:
            J, f0, r0, f, r, g0, bu = self._jumps_constant_road(edges, t1)
        else:
            J, F, f0, r0, f, r, g0, bu = self._jumps_intervals(edges, foh, t1)
        bw0, bw1 = self._mbw0, self._mbw1
        # z(t1) = E(t0) (z(t0) + b(t0+) / lambda) + (J - b(t1-)) / lambda   [E(t1) = 1]
        if J is None:
            z = [e * (zz + (c0 * f0 + c1 * r0 + u0) * il) - (c0 * f + c1 * r + u1) * il
                 for e, zz, c0, c1, u0, u1, il in zip(E0, self._z, bw0, bw1, g0, bu, self._minv)]
        else:
            z = [e * (zz + (c0 * f0 + c1 * r0 + u0) * il) + (j - (c0 * f + c1 * r + u1)) * il
                 for e, zz, c0, c1, u0, u1, j, il in zip(E0, self._z, bw0, bw1, g0, bu, J, self._minv)]
        if F is not None:
            z = [zz + ff for zz, ff in zip(z, F)]
        self._z = z
        self.k += 1
        self.x = (self._out @ np.array(z)).real
        t = self.k * Ts
        if pending and pending[0][0] <= t + 1e-12:
            self._apply_arrivals(t)

    def _jumps_intervals(self, edges: list[float], foh: list[bool], t1: float) -> tuple:
        """Walk the intervals between ``edges``: the force, the road values at each interval's start
        (``min(1e-9, h/4)`` after it) and the first-order-hold terms of the smooth ones.

        Returns ``(J, F, f0, r0, f1, r1, g0, g1)``: the sum of ``E(s)`` times the jump of the modal
        input at each event ``s``, the FOH terms (or None), the road velocities (front, rear) at
        ``t0+`` and on the last interval, and the modal force at ``t0+`` and ``t1-``.
        """
        pending = self._pending
        lam, bw0, bw1 = self._mlam, self._mbw0, self._mbw1
        exp = cmath.exp
        vel = self._vel
        d = self.d
        rv = self._rear_vel
        J: list[complex] | None = None      # sum over the events s of E(s) x (jump of the modal input at s)
        F: list[complex] | None = None      # first-order-hold terms of the smooth intervals
        f0 = r0 = f = r = 0.0
        g0 = bu = self._bu
        for i in range(len(edges) - 1):
            ta, tb = edges[i], edges[i + 1]
            if pending and pending[0][0] <= ta + 1e-12:
                self._apply_arrivals(ta)
            du = None
            if self._u is not self._bu_of:
                old = bu
                bu = self._modal_force()
                du = [bn - bo for bn, bo in zip(bu, old)]
            h = tb - ta
            eps = 0.25 * h
            if eps > 1e-9:   # min(1e-9, h / 4)
                eps = 1e-9
            if not foh[i]:
                t = ta + eps
                fa, ra = vel(t), (vel(t - d) if rv is None else rv(t))
            else:
                if rv is None:
                    fa, ra, fb, rb = vel(ta + eps), vel(ta + eps - d), vel(tb - eps), vel(tb - eps - d)
                else:
                    fa, ra, fb, rb = vel(ta + eps), rv(ta + eps), vel(tb - eps), rv(tb - eps)
                if h > 2 * eps:
                    den = max(h - 2 * eps, 1e-30)
                    sf, sr = (fb - fa) / den, (rb - ra) / den
                else:
                    sf = sr = 0.0
                fa, ra, fb, rb = fa - sf * eps, ra - sr * eps, fb + sf * eps, rb + sr * eps
                if fb != fa or rb != ra:
                    F = self._foh(F, t1 - tb, h, fb - fa, rb - ra)
            if i == 0:
                f0, r0, g0 = fa, ra, bu
            else:
                df, dr = fa - f, ra - r
                if du is not None:
                    s = t1 - ta
                    if J is None:
                        J = [exp(lv * s) * (c0 * df + c1 * dr + g) for lv, c0, c1, g in zip(lam, bw0, bw1, du)]
                    else:
                        J = [j + exp(lv * s) * (c0 * df + c1 * dr + g)
                             for j, lv, c0, c1, g in zip(J, lam, bw0, bw1, du)]
                elif df or dr:
                    s = t1 - ta
                    if J is None:
                        J = [exp(lv * s) * (c0 * df + c1 * dr) for lv, c0, c1 in zip(lam, bw0, bw1)]
                    else:
                        J = [j + exp(lv * s) * (c0 * df + c1 * dr) for j, lv, c0, c1 in zip(J, lam, bw0, bw1)]
            f, r = fa, ra
        return J, F, f0, r0, f, r, g0, bu

    def _jumps_constant_road(self, edges: list[float], t1: float) -> tuple:
        """:meth:`_jumps_intervals` for a step without smooth road sections (no FOH terms): the same
        values, fewer operations."""
        pending = self._pending
        lam, bw0, bw1 = self._mlam, self._mbw0, self._mbw1
        exp = cmath.exp
        vel = self._vel
        d = self.d
        rv = self._rear_vel
        ta = edges[0]
        # an ISO 8608 road well inside its grid: vel() inlined (its formula, without the range check
        # and the index clamp, which cannot trigger there)
        grid = self._grid
        if grid is not None and grid[4] <= ta - d and t1 <= grid[5]:
            v, x0, dx, vk = grid[:4]
            floor = math.floor
        else:
            grid = None
        if pending and pending[0][0] <= ta + 1e-12:
            self._apply_arrivals(ta)
        g0 = bu = self._bu if self._u is self._bu_of else self._modal_force()
        eps = 0.25 * (edges[1] - ta)
        t = ta + (1e-9 if eps > 1e-9 else eps)
        f0 = f = vel(t)
        r0 = r = vel(t - d) if rv is None else rv(t)
        J: list[complex] | None = None
        for i in range(1, len(edges) - 1):
            ta = edges[i]
            du = None
            if pending and pending[0][0] <= ta + 1e-12:
                self._apply_arrivals(ta)
                if self._u is not self._bu_of:
                    old = bu
                    bu = self._modal_force()
                    du = [bn - bo for bn, bo in zip(bu, old)]
            eps = 0.25 * (edges[i + 1] - ta)
            t = ta + (1e-9 if eps > 1e-9 else eps)
            if grid is None:
                fa, ra = vel(t), (vel(t - d) if rv is None else rv(t))
            else:
                fa = vk[floor((t * v - x0) / dx + 1e-7)]
                ra = vk[floor(((t - d) * v - x0) / dx + 1e-7)]
            if du is not None:
                df, dr, s = fa - f, ra - r, t1 - ta
                if J is None:
                    J = [exp(lv * s) * (c0 * df + c1 * dr + g) for lv, c0, c1, g in zip(lam, bw0, bw1, du)]
                else:
                    J = [j + exp(lv * s) * (c0 * df + c1 * dr + g) for j, lv, c0, c1, g in zip(J, lam, bw0, bw1, du)]
            elif fa != f or ra != r:
                df, dr, s = fa - f, ra - r, t1 - ta
                if J is None:
                    J = [exp(lv * s) * (c0 * df + c1 * dr) for lv, c0, c1 in zip(lam, bw0, bw1)]
                else:
                    J = [j + exp(lv * s) * (c0 * df + c1 * dr) for j, lv, c0, c1 in zip(J, lam, bw0, bw1)]
            f, r = fa, ra
        return J, f0, r0, f, r, g0, bu

    def _e_step(self, h: float) -> list[complex]:
        """``e^{lambda h}`` per mode, cached for the (few) step lengths ``(k+1) Ts - k Ts`` seen."""
        e = self._eT.get(h)
        if e is None:
            if len(self._eT) > 64:
                self._eT.clear()
            e = self._eT[h] = [cmath.exp(lv * h) for lv in self._mlam]
        return e

    # ------------------------------------------------------------------ integrator internals
    def _setup_modes(self) -> None:
        """One mode of each complex-conjugate pair (weight 2) and every real mode (weight 1).

        Falls back to every mode with weight 1 (``x = Re(V z)``) if the eigen-decomposition does not
        come in exact conjugate pairs.
        """
        lam, V, Bt = self._lam, self._V, self._Bt
        n = lam.size
        modes: list[int] = []
        weights: list[float] = []
        taken: set[int] = set()
        for i in range(n):
            if i in taken:
                continue
            taken.add(i)
            if lam[i].imag == 0.0:
                modes.append(i)
                weights.append(1.0)
                continue
            partner = next((j for j in range(n) if j not in taken and lam[j] == np.conj(lam[i])
                            and np.array_equal(V[:, j], np.conj(V[:, i]))), None)
            if partner is None:
                modes, weights = list(range(n)), [1.0] * n
                break
            taken.add(partner)
            modes.append(i)
            weights.append(2.0)
        self._modes = np.array(modes, dtype=int)
        self._mlam = [complex(lam[i]) for i in modes]
        self._minv = [1.0 / lv for lv in self._mlam]
        self._mbw0 = [complex(Bt[i, 0]) for i in modes]
        self._mbw1 = [complex(Bt[i, 1]) for i in modes]
        self._mbu0 = [complex(Bt[i, 2]) for i in modes]
        self._mbu1 = [complex(Bt[i, 3]) for i in modes]
        #: x = Re(sum_m w_m V_m z_m) = Re(_out @ z)
        self._out = np.ascontiguousarray(V[:, modes] * np.asarray(weights))
        self._eT: dict[float, list[complex]] = {}   # e^{lambda h} for the step lengths seen
        self._bu_of: object = None
        self._bu = [0j] * len(modes)

    def modal_form(self) -> ModalForm:
        """The plant's exact integrator in modal form (what the compiled plant core, :mod:`hil.cplant`, is
        handed): eigenvalues, their inverses, the modal road and force inputs, the output map, the modal
        state now and the smoothing windows."""
        return ModalForm(lam=tuple(self._mlam), inv=tuple(self._minv), bw0=tuple(self._mbw0), bw1=tuple(self._mbw1),
                         bu0=tuple(self._mbu0), bu1=tuple(self._mbu1), out=self._out, z=tuple(self._z),
                         smooth=tuple(self._smooth))

    # ------------------------------------------------------------------ inspection (tests)
    def modal_state(self) -> tuple[np.ndarray, tuple[float, float], float]:
        """The integrator's state now, as :meth:`hil.cplant.CPlantEmulator.modal_state` gives the compiled one's.

        Returns
        -------
        z : ndarray of complex
            the modal coordinates (one per integrated mode, :meth:`modal_form`'s order).
        u : tuple of float
            the commanded force acting (before saturation), N.
        u_index : float
            the issue index of that command (-1 before the first arrival).
        """
        u0, u1 = self._u
        return np.array(self._z, dtype=complex), (float(u0), float(u1)), float(self._u_index)

    def pending(self) -> list[tuple[float, float, tuple[float, float]]]:
        """The commands registered and not yet arrived, ``(arrival, j, (u0, u1))`` by (arrival, j), the stable
        order in which they will be applied (as :meth:`hil.cplant.CPlantEmulator.pending`).

        Returns
        -------
        list of tuple
            arrival time (s), issue index (as a float) and the two commanded forces (N) of each command.
        """
        return [(a, float(j), (float(u[0]), float(u[1]))) for a, j, u in self._pending]

    def _modal_force(self) -> list[complex]:
        """Modal input of the saturated force now acting (cached until the command changes)."""
        umax = self.umax
        u0, u1 = self._u
        u0 = -umax if u0 < -umax else (umax if u0 > umax else float(u0))
        u1 = -umax if u1 < -umax else (umax if u1 > umax else float(u1))
        self._bu = [a * u0 + b * u1 for a, b in zip(self._mbu0, self._mbu1)]
        self._bu_of = self._u
        return self._bu

    def _foh(self, F: list[complex] | None, s: float, h: float, dvf: float, dvr: float) -> list[complex]:
        """Add ``E(t_{i+1}) phi2(h) r`` of one interval whose road velocity ramps by ``(dvf, dvr)``."""
        out = []
        for m, (lv, c0, c1) in enumerate(zip(self._mlam, self._mbw0, self._mbw1)):
            lh = lv * h
            if abs(lh) < 1e-4:
                phi2 = h * (0.5 + lh / 6 + lh**2 / 24)
            else:
                phi2 = (cmath.exp(lh) - 1 - lh) / (lv**2 * h)
            term = cmath.exp(lv * s) * phi2 * (c0 * dvf + c1 * dvr)
            out.append(term if F is None else F[m] + term)
        return out

    def _substeps(self, ev: list[float]) -> tuple[list[float], list[bool]]:
        """Split the intervals that overlap a smooth window into ``max_substep`` sub-steps."""
        smooth = self._smooth
        edges = [ev[0]]
        foh: list[bool] = []
        for ta, tb in zip(ev[:-1], ev[1:]):
            if tb - ta <= 0:
                continue
            if any(ta < hi and tb > lo for lo, hi in smooth):
                n = max(1, int(math.ceil((tb - ta) / self.max_substep - 1e-9)))
                if n == 1:
                    edges.append(tb)
                else:
                    edges.extend(np.linspace(ta, tb, n + 1)[1:].tolist())
                foh.extend([True] * n)
            else:
                edges.append(tb)
                foh.append(False)
        return edges, foh

    def _setup_fast_paths(self) -> None:
        """Scalar road evaluation and breakpoints without numpy overhead (same formulas as vehicle.road)."""
        road = self.road
        #: a varying speed (DrivenRoad): the rear wheel's own road velocity and breakpoints, else None (the rear
        from vehicle.drive import DrivenRoad
        from vehicle.road import Bump, RandomRoad

        #: a varying speed (DrivenRoad): the rear wheel's own road velocity and breakpoints, else None (the rear
        #: is the front ``d`` later)
        self._rear_vel: Any = None
        self._rear_breakpoints: Any = None
        self._rear_road: Any = None
        if type(road) is DrivenRoad:
            self._rear_road = rear = road.behind(self.vehicle.wheelbase)
            self._rear_vel, self._rear_breakpoints = rear.velocity1, rear.breakpoint_list
        self._speed_const = float(self.vehicle.speed_kmh)
        self._smooth = self._smooth_windows()
        self._grid: tuple | None = None

        if type(road) is DrivenRoad:
            vel, bps = road.velocity1, road.breakpoint_list
        elif type(road) is RandomRoad:
            v, x0, dx, vk_arr, lo, hi, tol = random_road_constants(road)
            vk = vk_arr.tolist()
            kmax = len(vk) - 1
            nz = road.z.size
            floor = math.floor
            # the knot times, as breakpoints() computes them (strictly increasing)
            knots = [(x0 + dx * kk) / v for kk in range(nz)]
            from bisect import bisect_left, bisect_right

            def vel(t: float) -> float:
                x = t * v
                if x < lo - tol or x > hi + tol:
                    return float(road.velocity(t))  # raises the road's own ConfigError
                k = floor((x - x0) / dx + 1e-7)
                return vk[0 if k < 0 else (kmax if k > kmax else k)]

            def bps(t0: float, t1: float) -> list[float]:
                return knots[bisect_left(knots, t0):bisect_right(knots, t1)]

            # times within which vel() neither raises nor clamps its index (margins >> rounding)
            self._grid = (v, x0, dx, vk, (lo + 1e-6) / v, (hi - 0.5 * dx) / v - 1e-6)
        elif type(road) is Bump:
            ts, te, amp, T = bump_constants(road)
            twopi = 2.0 * math.pi
            sin = math.sin

            def vel(t: float) -> float:
                return amp * sin(twopi * (t - ts) / T) if ts <= t <= te else 0.0

            def bps(t0: float, t1: float) -> list[float]:
                return [b for b in (ts, te) if t0 <= b <= t1]
        else:
            def vel(t: float) -> float:
                return float(road.velocity(t))

            def bps(t0: float, t1: float) -> list[float]:
                return [float(b) for b in np.asarray(road.breakpoints(t0, t1), dtype=float)]
        self._vel, self._breakpoints = vel, bps

    def _smooth_windows(self) -> list[tuple[float, float]]:
        """Time windows (front and rear wheel) in which the road velocity varies smoothly."""
        if self._rear_road is not None:   # a varying speed: each wheel's own windows
            return list(self.road.smooth_windows()) + list(self._rear_road.smooth_windows())
        w = getattr(self.road, "smooth_windows", None)
        if callable(w):
            base = list(w())
        elif hasattr(self.road, "start_time") and hasattr(self.road, "end_time"):  # the bump
            base = [(self.road.start_time, self.road.end_time)]
        elif getattr(self.road, "breakpoints", None) is not None and hasattr(self.road, "slope"):
            base = []  # piecewise-linear profile: velocity constant between knots
        else:
            base = [(-math.inf, math.inf)]
        return base + [(lo + self.d, hi + self.d) for lo, hi in base]

    # ------------------------------------------------------------------ internals
    def _apply_arrivals(self, t: float) -> None:
        eps = 1e-12
        while self._pending and self._pending[0][0] <= t + eps:
            _, j, u = self._pending.pop(0)
            if j > self._u_index:  # newest wins
                self._u, self._u_index = u, j
