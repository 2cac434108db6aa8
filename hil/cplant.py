"""The plant emulator's compiled core: :class:`CPlantEmulator`, a drop-in for :class:`hil.plant.PlantEmulator`.

The integrator of :class:`~hil.plant.PlantEmulator` (modal coordinates, events at the sample
instants, the force arrivals and the road breakpoints under both wheels, newest-wins commands,
saturation at +-umax) runs in ``hil/csrc/plant_core.c``, operation for operation the Python one: the
modal data (eigenvalues, output matrix with the conjugate-pair weights, modal inputs), the road's
constants and the smooth windows all come from a :class:`~hil.plant.PlantEmulator` built with the
same arguments, so both start from the same numbers, and the modal state agrees to the last bit
where the C library's ``exp``/``sin``/``cos`` are Python's.  What stays in Python: the delay schedule
(:meth:`DelaySchedule.arrival <hil.plant.DelaySchedule.arrival>` with the emulator's seeded
generator, :meth:`~hil.plant.DelaySchedule.tau`) and the :class:`~hil.plant.PlantSample` objects.

Roads: ``vehicle.road.RandomRoad`` (ISO 8608, piecewise-constant velocity on its knot grid),
``vehicle.road.Bump`` (a smooth window, integrated in ``max_substep`` first-order-hold sub-steps) and
``vehicle.drive.DrivenRoad`` over either (a varying speed: each wheel's road at its own position, the
breakpoints of both wheels precomputed here with the road's own formulas, at most 64 smooth windows);
any other profile is refused with a :class:`~suspension_core.errors.ConfigError` (use the Python
emulator).  A road velocity requested outside a random road's profile raises the road's own
:class:`~suspension_core.errors.ConfigError`, as the Python emulator does.  At most
:data:`QUEUE_CAPACITY` commands may be pending (a delay of up to ~60 sample periods).

The shared library is compiled on first use with ``gcc`` (:data:`CFLAGS`) into a per-user cache,
``$SUSPENSION_CACHE`` or ``$XDG_CACHE_HOME/suspension`` or ``~/.cache/suspension``, under a name
keyed by the SHA-256 of the source and the flags, written under a temporary name and renamed
(parallel processes do not race).  No gcc: a one-line :class:`~suspension_core.errors.ToolchainError`.

Examples
--------
>>> from suspension_core.config import load_config
>>> from hil.plant import DelaySchedule, PlantEmulator
>>> from vehicle.road import Bump
>>> v = load_config().vehicle
>>> c, p = (cls(v, Bump(speed=v.speed), DelaySchedule(), 1e-3, 1500.0) for cls in (CPlantEmulator, PlantEmulator))
>>> for k in range(1200):
...     _ = c.sample(), p.sample()
...     _ = c.command(k, (400.0, -300.0)), p.command(k, (400.0, -300.0))
...     _ = c.advance(), p.advance()
>>> bool(abs(c.x - p.x).max() <= 1e-12 * abs(p.x).max())
True
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import subprocess
import tempfile
import threading
import weakref
from pathlib import Path
from typing import Any

import numpy as np

from hil.plant import DelaySchedule, PlantEmulator, PlantSample
from hil.road_inputs import bump_constants, random_road_constants, vehicle_speed_kmh, vehicle_speed_steps
from suspension_core.errors import ConfigError, SuspensionError, ToolchainError
from suspension_core.params import VehicleParams

__all__ = ["CFLAGS", "QUEUE_CAPACITY", "SOURCE", "CPlantEmulator", "build_library", "cache_dir"]

log = logging.getLogger(__name__)

#: the C source of the core
SOURCE: Path = Path(__file__).resolve().parent / "csrc" / "plant_core.c"
#: gcc flags of the shared library (part of its cache key); ``-lm`` is added at link
CFLAGS: tuple[str, ...] = ("-O2", "-shared", "-fPIC", "-std=c99", "-Wall", "-Wextra", "-Werror")
#: pending commands the core holds (PC_QCAP)
QUEUE_CAPACITY: int = 64

_ROAD_GRID, _ROAD_BUMP, _ROAD_DRIVEN = 0, 1, 2
#: smooth windows the core holds (PC_MAXW)
_MAXW = 64
_ERR_ROAD, _ERR_QUEUE, _ERR_NOMEM = -1, -2, -3
_NX = 8
_IO = 16                 # io buffer: x[0:8], vel, f0, f1
_lock = threading.Lock()
_libs: dict[Path, ctypes.CDLL] = {}


def cache_dir() -> Path:
    """The per-user build cache (:func:`codegen.cache.cache_root`): ``$SUSPENSION_CACHE``, else
    ``$XDG_CACHE_HOME/suspension``, else ``~/.cache/suspension``."""
    from codegen.cache import cache_root

    return cache_root()


def build_library(source: str | None = None, directory: str | os.PathLike[str] | None = None) -> Path:
    """Compile the core (once per source and flags) and return the shared library's path.

    Parameters
    ----------
    source : str, optional
        C source text (default: :data:`SOURCE`'s; tests pass a broken one).
    directory : path-like, optional
        the cache directory (default :func:`cache_dir`).

    Returns
    -------
    Path
        ``<directory>/plant_core-<sha256[:16]>.so``, the key hashing the source and :data:`CFLAGS`.

    Raises
    ------
    ToolchainError
        gcc is not on PATH, or it refused the source (its first error line).
    """
    from codegen.build import host_cflags, host_compiler
    from codegen.cache import compiler_version

    text = SOURCE.read_text(encoding="utf-8") if source is None else source
    cc = host_compiler()
    flags = (*CFLAGS, *host_cflags())
    key = hashlib.sha256("\0".join([text, *flags, *cc, compiler_version(cc)]).encode("utf-8")).hexdigest()[:16]
    out_dir = Path(directory) if directory is not None else cache_dir()
    target = out_dir / f"plant_core-{key}.so"
    if target.is_file():
        return target
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ToolchainError(f"cannot create the build cache {out_dir}: {exc.strerror}") from None
    with tempfile.TemporaryDirectory(dir=out_dir, prefix=".plant_core-") as tmp:
        src = Path(tmp) / "plant_core.c"
        src.write_text(text, encoding="utf-8")
        obj = Path(tmp) / target.name
        proc = subprocess.run([*cc, *flags, str(src), "-o", str(obj), "-lm"], cwd=tmp, stdin=subprocess.DEVNULL,
                              capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            lines = [ln for ln in (proc.stderr or proc.stdout).splitlines() if ln.strip()]
            first = next((ln for ln in lines if "error" in ln), lines[0] if lines else f"exit status {proc.returncode}")
            raise ToolchainError(f"{Path(cc[0]).name} failed on plant_core.c: {first.strip()}")
        os.replace(obj, target)   # atomic: a parallel build of the same key writes the same bytes
    log.debug("built %s", target)
    return target


def _load() -> ctypes.CDLL:
    """The core's library with its argument and result types set (built on first use)."""
    path = build_library()
    with _lock:
        lib = _libs.get(path)
        if lib is not None:
            return lib
        lib = ctypes.CDLL(str(path))
        vp, d, i = ctypes.c_void_p, ctypes.c_double, ctypes.c_int
        lib.plant_core_new.restype = vp
        lib.plant_core_new.argtypes = [i, vp, vp, vp, vp, i, vp, i, vp, ctypes.c_long, vp, vp]
        lib.plant_core_free.restype = None
        lib.plant_core_free.argtypes = [vp]
        for name in ("plant_core_sample", "plant_core_advance"):
            getattr(lib, name).restype = i
            getattr(lib, name).argtypes = [vp]
        for name in ("plant_core_command", "plant_core_command_advance"):
            getattr(lib, name).restype = i
            getattr(lib, name).argtypes = [vp, d, d, d, d]
        lib.plant_core_get_k.restype = ctypes.c_longlong
        lib.plant_core_get_k.argtypes = [vp]
        lib.plant_core_set_k.restype = None
        lib.plant_core_set_k.argtypes = [vp, ctypes.c_longlong]
        lib.plant_core_error_time.restype = d
        lib.plant_core_error_time.argtypes = [vp]
        lib.plant_core_queue_capacity.restype = i
        lib.plant_core_queue_capacity.argtypes = []
        lib.plant_core_state.restype = i
        lib.plant_core_state.argtypes = [vp, vp, vp]
        lib.plant_core_pending.restype = i
        lib.plant_core_pending.argtypes = [vp, vp, i]
        if lib.plant_core_queue_capacity() != QUEUE_CAPACITY:   # pragma: no cover - source and module disagree
            raise ToolchainError(f"{path}: queue capacity {lib.plant_core_queue_capacity()}, expected {QUEUE_CAPACITY}")
        _libs[path] = lib
        return lib


class CPlantEmulator:
    """:class:`~hil.plant.PlantEmulator` with its integrator compiled (``hil/csrc/plant_core.c``).

    Same parameters, same results (to floating-point rounding), same interface as used by the runner
    and the offline simulation: :meth:`sample`, :meth:`command`, :meth:`advance`,
    :meth:`body_accelerations`, and ``x``, ``k``, ``t``, ``Ts``, ``d``, ``delay``, ``umax``,
    ``vehicle``, ``road``.

    Parameters
    ----------
    vehicle : VehicleParams
    road : vehicle.road.RandomRoad or vehicle.road.Bump
        front-wheel road; the rear wheel gets it ``vehicle.preview_delay`` later.
    delay : DelaySchedule
    Ts : float
        sample period of the sensor frames (s).
    umax : float
        actuator saturation (N).
    ms : float, optional
        the actual body mass (default: nominal).
    max_substep : float
        cap on the integration sub-step for smooth road sections (s).
    x0 : array_like, optional
        initial state (default zero).

    Raises
    ------
    ConfigError
        a road of another type (named), or what :class:`~hil.plant.PlantEmulator` refuses.
    ToolchainError
        the core could not be compiled (no gcc).
    """

    def __init__(self, vehicle: VehicleParams, road: Any, delay: DelaySchedule, Ts: float, umax: float,
                 ms: float | None = None, max_substep: float = 2.5e-4, x0: np.ndarray | None = None) -> None:
        from vehicle.drive import DrivenRoad
        from vehicle.road import Bump, RandomRoad

        if type(road) is DrivenRoad and not isinstance(road.surface, (RandomRoad, Bump)):   # pragma: no cover
            raise ConfigError(f"CPlantEmulator: a driven road over {type(road.surface).__qualname__} is not supported")
        if type(road) not in (RandomRoad, Bump, DrivenRoad):
            raise ConfigError(f"CPlantEmulator: road of type {type(road).__module__}.{type(road).__qualname__} is "
                              "not supported (vehicle.road.RandomRoad or vehicle.road.Bump only): use "
                              "hil.plant.PlantEmulator")
        ref = PlantEmulator(vehicle, road, delay, Ts, umax, ms=ms, max_substep=max_substep, x0=x0)
        if ref.x.shape != (_NX,):   # pragma: no cover - the half-car has 8 states
            raise ConfigError(f"CPlantEmulator: {ref.x.size} states, expected {_NX}")
        self.vehicle, self.road, self.delay = vehicle, road, delay
        self.Ts, self.umax, self.ms, self.max_substep = ref.Ts, umax, ms, max_substep
        self.x0 = ref.x0
        self.d = ref.d
        self.A, self.B, self.Cacc, self.Dacc = ref.A, ref.B, ref.Cacc, ref.Dacc
        self._rng = np.random.default_rng(delay.seed)
        self._lib = lib = _load()

        mf = ref.modal_form()
        nm = len(mf.lam)
        modal = np.array([mf.lam, mf.inv, mf.bw0, mf.bw1, mf.bu0, mf.bu1], dtype=complex)
        out = np.ascontiguousarray(mf.out, dtype=complex)
        z0 = np.array(mf.z, dtype=complex)
        scal = np.array([ref.Ts, float(umax), ref.d, float(max_substep)])
        win = np.array(mf.smooth, dtype=float).reshape(-1)
        if len(mf.smooth) > _MAXW:
            raise ConfigError(f"CPlantEmulator: {len(mf.smooth)} smooth road windows (a speed profile of "
                              f"{len(mf.smooth) // 2} changing segments), the compiled plant holds {_MAXW}: use "
                              "hil.plant.PlantEmulator")
        if type(road) is DrivenRoad:
            kind, par, vk = _ROAD_DRIVEN, *_driven_data(road, vehicle.wheelbase)
        elif type(road) is RandomRoad:
            v, xs, dx, vk, lo, hi, tol = random_road_constants(road)
            kind, par, vk = _ROAD_GRID, np.array([v, xs, dx, lo - tol, hi + tol, road.z.size]), \
                np.ascontiguousarray(vk, dtype=float)
        else:
            kind, par, vk = _ROAD_BUMP, np.array(bump_constants(road), dtype=float), np.zeros(1)
        self._io = io = (ctypes.c_double * _IO)()
        view = np.frombuffer(memoryview(io), dtype=float)
        self._xv = view[:_NX]
        h = lib.plant_core_new(nm, modal.ctypes.data, out.ctypes.data, z0.ctypes.data, scal.ctypes.data,
                               len(mf.smooth), win.ctypes.data if win.size else None, kind, par.ctypes.data,
                               vk.size, vk.ctypes.data, ctypes.addressof(io))
        if not h:
            raise ConfigError("CPlantEmulator: the C core refused its set-up (modes, smooth windows or road)")
        self._h = ctypes.c_void_p(h)
        self._finalizer = weakref.finalize(self, lib.plant_core_free, h)
        self._nm = nm
        self._k = 0
        self._sample_fn = lib.plant_core_sample
        self._command_fn = lib.plant_core_command
        self._advance_fn = lib.plant_core_advance
        self._command_advance_fn = lib.plant_core_command_advance

    # ------------------------------------------------------------------ interface
    @property
    def k(self) -> int:
        """The sample index: the emulator is at ``t = k Ts``."""
        return self._k

    @k.setter
    def k(self, value: int) -> None:
        self._lib.plant_core_set_k(self._h, int(value))
        self._k = int(value)

    @property
    def t(self) -> float:
        return self._k * self.Ts

    @property
    def x(self) -> np.ndarray:
        """The 8 states at ``k Ts`` (a copy)."""
        return self._xv.copy()

    def sample(self) -> PlantSample:
        """The sensor sample at the current instant ``k Ts`` (:meth:`sample_row` as a :class:`PlantSample`)."""
        x, vel, f0, f1, tau, sat_f, sat_r = self.sample_row()
        return PlantSample(self._k, self._k * self.Ts, np.array(x), vel, np.array((f0, f1)), tau, (sat_f, sat_r))

    def sample_row(self) -> tuple[list[float], float, float, float, float, bool, bool]:
        """:meth:`sample` as plain Python values, without the arrays and the sample object:
        ``(x as a list, road_vel_front, force_applied[0], force_applied[1], tau, saturated[0], saturated[1])``."""
        rc = self._sample_fn(self._h)
        if rc < 0:
            self._raise(rc)
        io = self._io
        return (io[0:_NX], io[_NX], io[_NX + 1], io[_NX + 2], self.delay.tau(self._k * self.Ts), bool(rc & 1),
                bool(rc & 2))

    def command(self, j: int, u) -> float:
        """Register the command computed from sample ``j``; returns its arrival time."""
        a = self.delay.arrival(j * self.Ts, self._rng)
        if type(u) is tuple and len(u) == 2:
            rc = self._command_fn(self._h, a, float(j), float(u[0]), float(u[1]))
        else:
            rc = self._command_fn(self._h, a, float(j), *self._forces(u))
        if rc < 0:
            self._raise(rc)
        return a

    def advance(self) -> None:
        """Integrate exactly from ``k Ts`` to ``(k + 1) Ts``."""
        rc = self._advance_fn(self._h)
        if rc < 0:
            self._raise(rc)
        self._k += 1

    def command_advance(self, j: int, u) -> float:
        """:meth:`command` then :meth:`advance` in one call into the core; returns the arrival time."""
        a = self.delay.arrival(j * self.Ts, self._rng)
        if type(u) is tuple and len(u) == 2:
            rc = self._command_advance_fn(self._h, a, float(j), float(u[0]), float(u[1]))
        else:
            rc = self._command_advance_fn(self._h, a, float(j), *self._forces(u))
        if rc < 0:
            self._raise(rc)
        self._k += 1
        return a

    def body_accelerations(self, x: np.ndarray, u_applied: np.ndarray) -> np.ndarray:
        """[d2zc, d2phi] of the true plant; ``x`` (8,) or rows of states (n, 8), ``u_applied`` (2,) or (n, 2)."""
        return np.asarray(x) @ self.Cacc.T + np.asarray(u_applied) @ self.Dacc.T

    def speed_kmh(self, t: float) -> float:
        """The vehicle speed at ``t``, km/h (constant: the compiled plant runs constant-speed roads only), as
        :meth:`hil.plant.PlantEmulator.speed_kmh`."""
        return vehicle_speed_kmh(self.vehicle, self.road, t)

    def speed_kmh_steps(self, n: int) -> np.ndarray:
        """:meth:`speed_kmh` at ``k Ts`` for ``k = 0 .. n - 1``."""
        return vehicle_speed_steps(self.vehicle, self.road, self.Ts, n)

    # ------------------------------------------------------------------ inspection (tests)
    def modal_state(self) -> tuple[np.ndarray, tuple[float, float], float]:
        """``(z, u, u_index)``: the modal coordinates, the commanded force acting (before saturation)
        and the index of its sample."""
        z = np.zeros(self._nm, dtype=complex)
        u = np.zeros(3)
        self._lib.plant_core_state(self._h, z.ctypes.data, u.ctypes.data)
        return z, (float(u[0]), float(u[1])), float(u[2])

    def pending(self) -> list[tuple[float, float, tuple[float, float]]]:
        """The pending commands ``(arrival, j, (u0, u1))``, by (arrival, j)."""
        buf = np.zeros((QUEUE_CAPACITY, 4))
        n = self._lib.plant_core_pending(self._h, buf.ctypes.data, QUEUE_CAPACITY)
        return [(float(a), float(j), (float(u0), float(u1))) for a, j, u0, u1 in buf[:n]]

    # ------------------------------------------------------------------ internals
    @staticmethod
    def _forces(u) -> tuple[float, float]:
        if type(u) is tuple and len(u) == 2:
            return float(u[0]), float(u[1])
        arr = np.asarray(u, dtype=float)
        if arr.shape != (2,):
            raise ValueError(f"command of shape {arr.shape}: expected 2 forces")
        return float(arr[0]), float(arr[1])

    # ------------------------------------------------------------------ for a driver in C (hil.fastlock)
    @property
    def core(self) -> tuple[ctypes.CDLL, int, int]:
        """``(library, handle, address of the I/O block)`` of the C core, for a driver that steps the core
        itself through the library's functions (:mod:`hil.fastlock`); it tells the wrapper afterwards with
        :meth:`driven` and turns a core error code into this class's exception with :meth:`raise_for`."""
        return self._lib, int(self._h.value or 0), ctypes.addressof(self._io)

    def driven(self, steps: int) -> None:
        """A driver advanced the core to step ``steps``: bring the wrapper's step counter along."""
        self._k = int(steps)

    def raise_for(self, rc: int) -> None:
        """Raise the exception of a (negative) core return code, as :meth:`advance` would."""
        self._raise(rc)

    def _raise(self, rc: int) -> None:
        if rc == _ERR_ROAD:
            t = float(self._lib.plant_core_error_time(self._h))
            self.road.velocity(t)   # raises the road's own ConfigError
            raise ConfigError(f"road velocity at t = {t!r} s is outside the generated profile")
        if rc == _ERR_QUEUE:
            raise ConfigError(f"CPlantEmulator: more than {QUEUE_CAPACITY} commands pending (a delay of more than "
                              f"~{QUEUE_CAPACITY} sample periods): use hil.plant.PlantEmulator")
        if rc == _ERR_NOMEM:
            raise MemoryError("CPlantEmulator: the C core could not grow its event buffers")
        raise SuspensionError(f"CPlantEmulator: C core error {rc}")   # pragma: no cover


def _driven_data(road: Any, wheelbase: float) -> tuple[np.ndarray, np.ndarray]:
    """``(road_par, data)`` of a ``vehicle.drive.DrivenRoad`` for the core (``plant_core.c`` ``driven_setup``): the
    speed profile's knots, speeds, accelerations and knot positions, the surface (grid slopes and range, or the
    bump), the rear wheel's offset, and every breakpoint of both wheels -- the numbers the Python emulator
    evaluates the same formulas with (``DrivenRoad.velocity1`` / ``breakpoint_list``)."""
    from vehicle.road import RandomRoad

    prof = road.profile
    rear = road.behind(wheelbase)
    bf, br = road.all_breakpoints(), rear.all_breakpoints()
    n = len(prof.times)
    acc = [*prof.accelerations, 0.0]
    surf = road.surface
    if isinstance(surf, RandomRoad):
        lo, hi = surf.x_start, surf.x_end
        tol = 1e-9 * max(1.0, abs(lo), abs(hi))    # DrivenRoad's range check, as RandomRoad's
        slopes = surf.interval_slopes.tolist()
        par = [1.0, rear.offset, n, len(slopes), len(bf), len(br), surf.x_start, surf.dx, lo - tol, hi + tol,
               0.0, 0.0, 0.0, 0.0]
    else:   # the bump, placed where the front wheel is at its start time
        x0 = float(prof.position(surf.start_time))
        slopes = []
        par = [0.0, rear.offset, n, 0, len(bf), len(br), 0.0, 1.0, 0.0, 0.0, x0, x0 + surf.length, surf.height,
               surf.length]
    data = np.array([*prof.times, *prof.speeds, *acc, *prof.positions, *slopes, *bf, *br], dtype=float)
    return np.array(par, dtype=float), np.ascontiguousarray(data)
