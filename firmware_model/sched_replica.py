"""The speed-scheduled controller: its bit-exact Python replica, the compiled C behind the same interface, and
its float law.

=============================================  ==========================================================
C (``suspension_sched.c``)                     here
=============================================  ==========================================================
``suspension_sched_init(&s)``                  :meth:`ScheduledReplica.init`, :meth:`ScheduledCCore.init`
``suspension_sched_step(&s, in, v, f)``        :meth:`ScheduledReplica.step`, :meth:`ScheduledCCore.step`
``suspension_sched_fail_safe(&s, f)``          ``fail_safe()`` of both
``suspension_sched_coefficients(v, g, f)``     :func:`codegen.sched_step.coefficients_at`,
                                               :meth:`ScheduledCCore.coefficients`
=============================================  ==========================================================

The replica's arithmetic is :func:`codegen.sched_step.scheduled_step` (the one Python copy of the scheduled step);
the state and the modes are :class:`firmware_model.replica.ReplicaBase`'s, the same code as the fixed-speed
controller's :class:`~firmware_model.replica.Replica` (the state struct ``{int32 eta[2]; int16 force[2]; uint8 mode}``
has the same layout).
:class:`ScheduledFloatLaw` is the float law of :class:`synthesis.schedule.GainSchedule` (``gain_at``,
``filter_at``) on the physical values of the same raw integers: the ``u_float`` of
:func:`codegen.schedule.scheduled_output_error_bound`.

Examples
--------
``ScheduledReplica(design).step(inputs, speed_raw)`` -> ``(mode, (ForceF, ForceR))``; the tests
(``tests/test_sched_fixedpoint.py``) run it against the host build on 10^5 vectors with speed changes.
"""

from __future__ import annotations

import ctypes
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from can_bus.frames import CtrlMode
from codegen.sched_step import scheduled_step
from codegen.schedule import ScheduledDesign
from codegen.sizing import SENSOR_SIGNALS
from firmware_model.c_core import render_and_build, state_struct
from firmware_model.replica import ReplicaBase, ReplicaState

__all__ = ["ScheduledReplica", "ScheduledCCore", "ScheduledFloatLaw", "SpeedFedCore"]

log = logging.getLogger(__name__)


class ScheduledReplica(ReplicaBase[ScheduledDesign]):
    """The generated scheduled C step (``suspension_sched_*``) in exact Python integers, with its state.

    The state and the modes are :class:`firmware_model.replica.ReplicaBase`'s (the fixed-gain replica's);
    the period is :func:`codegen.sched_step.scheduled_step` at the raw speed ``step(inputs, speed_raw)``
    is given (uint16, 0.01 km/h; required).

    Parameters
    ----------
    design : ScheduledDesign
    rounding : callable, optional
        the rounding rule of the dot products (default the C's); only tests pass another.
    """

    def _law(self, eta: Sequence[int], inputs: Sequence[int],
             speed_raw: int | None) -> tuple[tuple[int, int], Sequence[int]]:
        if speed_raw is None:
            raise ValueError("the scheduled step needs the raw VehicleSpeed: step(inputs, speed_raw)")
        _, force, eta_next = scheduled_step(self.design, eta, inputs, int(speed_raw), self.rounding)
        return force, eta_next


class ScheduledCCore:
    """``suspension_sched_*`` of a compiled shared library, with :class:`ScheduledReplica`'s interface.

    Parameters
    ----------
    library : path or ctypes.CDLL
        the host library of this design's generated C (:func:`firmware_model.c_core.render_and_build`).
    design : ScheduledDesign
    """

    def __init__(self, library: str | Path | ctypes.CDLL, design: ScheduledDesign) -> None:
        self.design = design
        self.lib = lib = library if isinstance(library, ctypes.CDLL) else ctypes.CDLL(str(library))
        self.n_eta = design.n_eta
        self.State = state_struct(self.n_eta)
        p_state = ctypes.POINTER(self.State)
        i32p, i16p = ctypes.POINTER(ctypes.c_int32), ctypes.POINTER(ctypes.c_int16)
        lib.suspension_sched_init.restype = None
        lib.suspension_sched_init.argtypes = [p_state]
        lib.suspension_sched_step.restype = ctypes.c_uint8
        lib.suspension_sched_step.argtypes = [p_state, i32p, ctypes.c_uint16, i16p]
        lib.suspension_sched_fail_safe.restype = ctypes.c_uint8
        lib.suspension_sched_fail_safe.argtypes = [p_state, i16p]
        lib.suspension_sched_coefficients.restype = None
        lib.suspension_sched_coefficients.argtypes = [ctypes.c_uint16, i32p, i32p]
        self.struct = self.State()
        self._ref = ctypes.byref(self.struct)
        self._in = (ctypes.c_int32 * design.n_in)()
        self._out = (ctypes.c_int16 * 2)()
        self._g = (ctypes.c_int32 * (2 * (8 + self.n_eta)))()
        self._f = (ctypes.c_int32 * (self.n_eta * (self.n_eta + 1)))()
        self.init()

    @classmethod
    def build(cls, design: ScheduledDesign, out_dir: str | Path) -> ScheduledCCore:
        """Render, compile and load the scheduled C of ``design``."""
        return cls(render_and_build(design, out_dir), design)

    @property
    def state(self) -> ReplicaState:
        return ReplicaState(tuple(self.struct.eta), (int(self.struct.force[0]), int(self.struct.force[1])),
                            CtrlMode(self.struct.mode))

    def load_state(self, state: ReplicaState) -> None:
        """Write the C struct."""
        self.struct.eta[:] = [int(v) for v in state.eta]
        self.struct.force[:] = [int(v) for v in state.force]
        self.struct.mode = int(state.mode)

    def init(self) -> None:
        self.lib.suspension_sched_init(self._ref)

    def step(self, inputs: Sequence[int], speed_raw: int) -> tuple[CtrlMode, tuple[int, int]]:
        """``suspension_sched_step``; returns ``(mode, (ForceF, ForceR))``."""
        self._in[:] = inputs   # type: ignore[call-overload]  # ctypes takes any sequence
        mode = self.lib.suspension_sched_step(self._ref, self._in, int(speed_raw), self._out)
        return CtrlMode(mode), (self._out[0], self._out[1])

    def fail_safe(self) -> tuple[CtrlMode, tuple[int, int]]:
        mode = self.lib.suspension_sched_fail_safe(self._ref, self._out)
        return CtrlMode(mode), (self._out[0], self._out[1])

    def coefficients(self, speed_raw: int) -> tuple[tuple[tuple[int, ...], ...], tuple[tuple[int, ...], ...]]:
        """``suspension_sched_coefficients``: the interpolated gain rows (2 x 10) and filter rows (2 x 3)."""
        self.lib.suspension_sched_coefficients(int(speed_raw), self._g, self._f)
        k, n = 8 + self.n_eta, self.n_eta + 1
        g, f = list(self._g), list(self._f)
        return (tuple(tuple(g[r * k:(r + 1) * k]) for r in range(2)),
                tuple(tuple(f[r * n:(r + 1) * n]) for r in range(self.n_eta)))


class SpeedFedCore:
    """A scheduled core (:class:`ScheduledReplica` or :class:`ScheduledCCore`) behind the fixed-speed core's
    interface (:class:`firmware_model.loop.ControllerCore`: ``init``, ``step(inputs)``, ``fail_safe``,
    ``state``).

    It declares :attr:`input_signals`, the nine controller inputs and then ``VehicleSpeed``, so that
    :class:`firmware_model.loop.FirmwareLoop` hands it the raw speed of the same PlantSensors frame as the tenth
    input; a caller with the nine inputs only sets :attr:`speed_raw` before the step instead.

    Parameters
    ----------
    core : ScheduledReplica or ScheduledCCore
    speed_raw : int
        the initial raw speed (0.01 km/h).
    """

    #: the PlantSensors signals :meth:`step` takes, in order
    input_signals = SENSOR_SIGNALS + ("VehicleSpeed",)

    def __init__(self, core: ScheduledReplica | ScheduledCCore, speed_raw: int = 0) -> None:
        self.core = core
        self.speed_raw = int(speed_raw)

    def init(self) -> None:
        self.core.init()

    def step(self, inputs: Sequence[int]) -> tuple[CtrlMode, tuple[int, int]]:
        """``core.step(inputs[:9], speed)``: ``speed`` is ``inputs[9]`` when given (and kept as
        :attr:`speed_raw`), else :attr:`speed_raw`."""
        if len(inputs) > len(SENSOR_SIGNALS):
            self.speed_raw = int(inputs[len(SENSOR_SIGNALS)])
            inputs = inputs[:len(SENSOR_SIGNALS)]
        return self.core.step(inputs, self.speed_raw)

    def fail_safe(self) -> tuple[CtrlMode, tuple[int, int]]:
        return self.core.fail_safe()

    @property
    def state(self) -> ReplicaState:
        return self.core.state


class ScheduledFloatLaw:
    """The float64 law of a :class:`synthesis.schedule.GainSchedule` -- ``u = sat(K(v) [x; eta])``,
    ``eta' = Ad(v) eta + Bd(v) dzrf`` with ``GainSchedule.gain_at`` / ``filter_at`` -- run on the physical
    values of raw sensor integers (the ``u_float`` of :func:`codegen.schedule.scheduled_output_error_bound`).

    Parameters
    ----------
    schedule : GainSchedule
    design : ScheduledDesign
        for the LSBs, ``Ts``, ``umax`` and the speed LSB.
    """

    def __init__(self, schedule: Any, design: ScheduledDesign) -> None:
        self.schedule = schedule
        self.design = design
        self._lsb = np.asarray(design.input_lsb, float)
        self._memo: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._grid: list[tuple[np.ndarray, np.ndarray]] = []
        self.eta = np.zeros(design.n_eta)

    def init(self) -> None:
        self.eta = np.zeros(self.design.n_eta)

    def law_at(self, speed_raw: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(K(v), Ad(v), Bd(v))`` at ``v = speed_raw x speed_lsb`` km/h: ``GainSchedule.gain_at(v)`` and
        ``GainSchedule.filter_at(v, Ts)`` (the latter's grid-point ZOH filters computed once, then the same
        :func:`synthesis.schedule.interpolation_weights`), memoised per raw speed."""
        from synthesis.schedule import interpolation_weights

        hit = self._memo.get(int(speed_raw))
        if hit is None:
            if not self._grid:
                self._grid = [self.schedule.filter_at(v, self.design.Ts) for v in self.schedule.speeds_kmh]
            v = int(speed_raw) * self.design.speed_lsb
            i, w = interpolation_weights(self.schedule.speeds_kmh, v)
            (A0, B0), (A1, B1) = self._grid[i], self._grid[i + 1]
            hit = (self.schedule.gain_at(v), (1.0 - w) * A0 + w * A1, (1.0 - w) * B0 + w * B1)
            if len(self._memo) > 65536:
                self._memo.clear()
            self._memo[int(speed_raw)] = hit
        return hit

    def step_raw(self, inputs: Sequence[int], speed_raw: int) -> np.ndarray:
        """One period from the raw sensor integers: the forces (N), then the filter advances."""
        x = np.asarray(inputs, float) * self._lsb
        K, A, B = self.law_at(speed_raw)
        u = np.clip(K @ np.concatenate([x[:8], self.eta]), -self.design.umax, self.design.umax)
        self.eta = A @ self.eta + B[:, 0] * x[8]
        return u
