"""Bit-exact Python replica of the generated C controller step (``suspension_ctrl.c``).

The replica mirrors, call for call, the four functions of the generated C:

=====================================  ===============================================
C (``suspension_ctrl.c``)              replica
=====================================  ===============================================
``suspension_ctrl_init(&s)``           :meth:`Replica.init`
``suspension_ctrl_step(&s, in, f)``    :meth:`Replica.step`
``suspension_ctrl_fail_safe(&s, f)``   :meth:`Replica.fail_safe`
``suspension_ctrl_round_shift(a, s)``  :func:`codegen.fixedpoint.round_shift` (reused)
=====================================  ===============================================

and its state struct ``{int32 eta[N_ETA]; int16 force[2]; uint8 mode}`` is readable at any time
(:attr:`Replica.eta`, :attr:`Replica.force`, :attr:`Replica.mode`, or a frozen snapshot
:attr:`Replica.state`).

Arithmetic: :func:`codegen.fxstep.reference_step`, the one Python copy of the C step (the same
integers as the C; see :mod:`codegen.fixedpoint` for the formats and the overflow proofs, which make
Python's unbounded integers and C's ``int64_t`` agree); this module adds the state and the modes
(:class:`ReplicaBase`, which the speed-scheduled replica shares):

* ``u_r = clamp(round_shift(sum_j K_rj in_j + sum_l K_r(8+l) eta_l, K_SHIFT_r), -UMAX_RAW, UMAX_RAW)``
* then ``eta_i' = round_shift(sum_l AD_il eta_l + BD_i in[ROAD_VEL_F], ETA_SHIFT_i)`` from the *old* eta
* mode: INIT after :meth:`~Replica.init`; any :meth:`~Replica.step` outside FAIL_SAFE makes it
  ACTIVE; :meth:`~Replica.fail_safe` enters FAIL_SAFE, where every step or fail-safe call moves each
  force towards 0 by ``RAMP_RAW`` (:func:`codegen.fxstep.ramp_to_zero`), ignores the inputs and
  freezes eta; only :meth:`~Replica.init` leaves FAIL_SAFE.

The coefficients are those of the :class:`~codegen.fixedpoint.FixedPointDesign` (the same integers the
C header is rendered from), and the scalar hot path uses no numpy.  :class:`BatchReplica` runs many
independent controllers at once with :class:`codegen.fxstep.BatchStep` (numpy ``int64``): the
accumulator bound of every row (``sum_j |C_j| 2^31 + 2^(s-1) <= 2^63 - 1``) makes every partial sum
exact in ``int64`` as well, so the batch is bit-exact with the scalar replica.

Examples
--------
>>> import numpy as np
>>> from codegen.fixedpoint import design_fixed_point
>>> d = design_fixed_point(np.full((2, 8), 1000.0), ["x"] * 8, Ts=1e-3, preview_delay=0.224,
...                        umax=1500.0, preview=False)
>>> r = Replica(d)
>>> r.step([1_000_000, 0, 0, 0, 0, 0, 0, 0, 0])     # 1 mm of front deflection x 1000 N/m = 1 N
(<CtrlMode.ACTIVE: 1>, (10, 10))
>>> r.fail_safe(), r.state
((<CtrlMode.FAIL_SAFE: 2>, (0, 0)), ReplicaState(eta=(), force=(0, 0), mode=<CtrlMode.FAIL_SAFE: 2>))
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar

import numpy as np

from can_bus.frames import CtrlMode
from codegen.fixedpoint import INT32_MAX, INT32_MIN, FixedPointDesign, RoundingRule, round_shift
from codegen.fxstep import BatchStep, ramp_to_zero, ramp_to_zero_array, reference_step

__all__ = ["ReplicaState", "ReplicaBase", "Replica", "BatchReplica", "floor_shift", "truncate_shift"]

log = logging.getLogger(__name__)

_INT16_MIN, _INT16_MAX = -(1 << 15), (1 << 15) - 1


class _ControllerDesign(Protocol):
    """What :class:`ReplicaBase` reads of a design (FixedPointDesign, ScheduledDesign)."""

    @property
    def n_eta(self) -> int: ...

    @property
    def ramp_raw(self) -> int: ...


_D = TypeVar("_D", bound=_ControllerDesign)


def floor_shift(acc: int, s: int) -> int:
    """``floor(acc * 2^-s)``: NOT the C's rule; for demonstrating that the agreement tests catch it."""
    return acc >> s


def truncate_shift(acc: int, s: int) -> int:
    """``acc * 2^-s`` truncated towards zero: NOT the C's rule (tests only)."""
    return acc >> s if acc >= 0 else -((-acc) >> s)


@dataclass(frozen=True)
class ReplicaState:
    """Snapshot of ``suspension_ctrl_state_t``.

    Attributes
    ----------
    eta : tuple of int
        preview filter state (int32 each; empty without preview).
    force : tuple of int
        last command ``(ForceF, ForceR)`` raw (int16, 0.1 N).
    mode : CtrlMode
    """

    eta: tuple[int, ...]
    force: tuple[int, int]
    mode: CtrlMode


class ReplicaBase(Generic[_D]):
    """The state and the modes of a generated C controller in exact Python integers: what the fixed-gain
    (:class:`Replica`) and the speed-scheduled (:class:`firmware_model.sched_replica.ScheduledReplica`)
    controllers share, around the one step interface ``step(inputs, speed_raw=None)``.

    The state struct ``{int32 eta[n_eta]; int16 force[2]; uint8 mode}`` is the same for both; INIT after
    :meth:`init`, ACTIVE after any :meth:`step` outside FAIL_SAFE, and in FAIL_SAFE (entered by
    :meth:`fail_safe`, left only by :meth:`init`) every step or fail-safe call ramps each force towards 0 by
    ``design.ramp_raw`` and freezes eta.  A subclass gives the arithmetic of one ACTIVE period,
    :meth:`_law`.

    Parameters
    ----------
    design : FixedPointDesign or ScheduledDesign
        the design the C was rendered from (its ``n_eta`` and ``ramp_raw``).
    rounding : callable, optional
        the rounding rule of every row (default: the C's, :func:`codegen.fixedpoint.round_shift`).
        Anything else makes the replica disagree with the C; only tests pass another one.
    """

    def __init__(self, design: _D, rounding: RoundingRule = round_shift) -> None:
        self.design = design
        self.rounding = rounding
        self.n_eta = design.n_eta
        self._ramp = int(design.ramp_raw)
        self.init()

    # -- state ---------------------------------------------------------------------------------
    @property
    def eta(self) -> tuple[int, ...]:
        """``state.eta`` (int32 each)."""
        return tuple(self._eta)

    @property
    def force(self) -> tuple[int, int]:
        """``state.force``: the last command, raw."""
        return self._force

    @property
    def mode(self) -> CtrlMode:
        """``state.mode``."""
        return CtrlMode(self._mode)

    @property
    def state(self) -> ReplicaState:
        """A frozen snapshot of the whole state."""
        return ReplicaState(tuple(self._eta), self._force, CtrlMode(self._mode))

    def load_state(self, state: ReplicaState) -> None:
        """Overwrite the state (as a test harness may write the C struct).

        Raises
        ------
        ValueError
            a field does not fit its C type or has the wrong length.
        """
        if len(state.eta) != self.n_eta or not all(INT32_MIN <= int(v) <= INT32_MAX for v in state.eta):
            raise ValueError(f"eta = {state.eta!r}: expected {self.n_eta} int32 values")
        if len(state.force) != 2 or not all(_INT16_MIN <= int(v) <= _INT16_MAX for v in state.force):
            raise ValueError(f"force = {state.force!r}: expected 2 int16 values")
        self._eta: Sequence[int] = [int(v) for v in state.eta]
        self._force = (int(state.force[0]), int(state.force[1]))
        self._mode = int(CtrlMode(state.mode))

    # -- the C functions -----------------------------------------------------------------------
    def init(self) -> None:
        """``*_init``: eta = 0, force = 0, mode INIT."""
        self._eta = [0] * self.n_eta
        self._force = (0, 0)
        self._mode = 0

    def fail_safe(self) -> tuple[CtrlMode, tuple[int, int]]:
        """``*_fail_safe``: enter FAIL_SAFE and ramp each force one step towards 0.

        Returns
        -------
        (mode, force)
        """
        self._mode = 2
        f0, f1 = self._force
        self._force = (ramp_to_zero(f0, self._ramp), ramp_to_zero(f1, self._ramp))
        return CtrlMode.FAIL_SAFE, self._force

    def step(self, inputs: Sequence[int], speed_raw: int | None = None) -> tuple[CtrlMode, tuple[int, int]]:
        """``*_step``: one control period (:meth:`_law` on the state; in FAIL_SAFE the ramp instead).

        Parameters
        ----------
        inputs : sequence of int
            the nine raw int32 ``PlantSensors`` integers (``SUSPENSION_CTRL_IN_*`` order).  Values are
            used as Python ints; the caller guarantees the int32 range, as the C's types do.
        speed_raw : int, optional
            the raw ``VehicleSpeed`` (uint16, 0.01 km/h) of the same frame: the scheduled controller's
            operating point; the fixed-gain controller's law does not depend on it.

        Returns
        -------
        (mode, force)
            the mode after the step and ``(ForceF, ForceR)`` raw.

        Raises
        ------
        ValueError
            ``inputs`` not of length nine, or a speed the controller needs missing or outside uint16
            (the state is left as it was).
        """
        if self._mode == 2:
            return self.fail_safe()
        self._force, self._eta = self._law(self._eta, inputs, speed_raw)
        self._mode = 1
        return CtrlMode.ACTIVE, self._force

    def _law(self, eta: Sequence[int], inputs: Sequence[int],
             speed_raw: int | None) -> tuple[tuple[int, int], Sequence[int]]:
        """One ACTIVE period: ``(force, eta')`` from the old ``eta`` (the subclass's arithmetic)."""
        raise NotImplementedError


class Replica(ReplicaBase[FixedPointDesign]):
    """The generated C step (``suspension_ctrl_*``) in exact Python integers, with its state.

    The state and the modes are :class:`ReplicaBase`'s; the period is
    :func:`codegen.fxstep.reference_step`.  ``step(inputs)``: the fixed-gain law takes no speed (a
    ``speed_raw`` given changes nothing).

    Parameters
    ----------
    design : FixedPointDesign
        the design the C was rendered from.
    rounding : callable, optional
        the rounding rule of every row (default: the C's, :func:`codegen.fixedpoint.round_shift`).
        Anything else makes the replica disagree with the C; only tests pass another one.
    """

    def __init__(self, design: FixedPointDesign, rounding: RoundingRule = round_shift) -> None:
        self.n_in = design.n_in
        if len(design.gain_rows) != 2:
            raise ValueError(f"expected 2 force rows, got {len(design.gain_rows)}")
        super().__init__(design, rounding)

    def _law(self, eta: Sequence[int], inputs: Sequence[int],
             speed_raw: int | None) -> tuple[tuple[int, int], Sequence[int]]:
        _, force, eta_next = reference_step(self.design, eta, inputs, self.rounding)
        return force, eta_next


class BatchReplica:
    """``n`` independent copies of the C controller, stepped together in numpy ``int64``.

    The step is :class:`codegen.fxstep.BatchStep` (bit-exact with
    :func:`codegen.fxstep.reference_step`, hence with :class:`Replica` and the C); this class adds
    the state and the modes (init, fail-safe ramp, ACTIVE) as :class:`Replica` does.

    Parameters
    ----------
    design : FixedPointDesign
    n : int
        number of controllers (scenarios).

    Attributes
    ----------
    eta : ndarray (n, n_eta) int64
    force : ndarray (n, 2) int64
    mode : ndarray (n,) int64
        ``CtrlMode`` values.
    """

    def __init__(self, design: FixedPointDesign, n: int) -> None:
        if n < 1:
            raise ValueError(f"batch size n = {n!r}: expected >= 1")
        self.design = design
        self.n = int(n)
        self.n_eta = design.n_eta
        self._step = BatchStep.from_design(design)
        self._ramp = int(design.ramp_raw)
        self.init()

    def init(self, mask: np.ndarray | None = None) -> None:
        """``suspension_ctrl_init`` on every controller (or those where ``mask`` is true)."""
        if mask is None:
            self.eta = np.zeros((self.n, self.n_eta), dtype=np.int64)
            self.force = np.zeros((self.n, 2), dtype=np.int64)
            self.mode = np.zeros(self.n, dtype=np.int64)
            return
        m = np.asarray(mask, dtype=bool)
        self.eta[m] = 0
        self.force[m] = 0
        self.mode[m] = int(CtrlMode.INIT)

    def fail_safe(self, mask: np.ndarray | None = None) -> np.ndarray:
        """``suspension_ctrl_fail_safe`` on every controller (or those where ``mask`` is true);
        returns the forces of all."""
        m = np.ones(self.n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        self.mode[m] = int(CtrlMode.FAIL_SAFE)
        self.force[m] = ramp_to_zero_array(self.force[m], self._ramp)
        return self.force.copy()

    def step(self, inputs: np.ndarray) -> np.ndarray:
        """``suspension_ctrl_step`` on every controller.

        Parameters
        ----------
        inputs : array_like (n, 9)
            raw int32 sensor integers per controller.

        Returns
        -------
        ndarray (n, 2) int64
            the forces; :attr:`mode` holds the modes after the step.
        """
        x = np.asarray(inputs)
        if x.shape != (self.n, self.design.n_in):
            raise ValueError(f"inputs of shape {x.shape}: expected ({self.n}, {self.design.n_in})")
        fs = self.mode == int(CtrlMode.FAIL_SAFE)
        _, u, eta_next = self._step(self.eta, x)
        if fs.any():
            u[fs] = ramp_to_zero_array(self.force[fs], self._ramp)
            if self.n_eta:
                eta_next[fs] = self.eta[fs]
            self.mode = np.where(fs, int(CtrlMode.FAIL_SAFE), int(CtrlMode.ACTIVE))
        else:
            self.mode = np.full(self.n, int(CtrlMode.ACTIVE), dtype=np.int64)
        self.force = u
        if self.n_eta:
            self.eta = eta_next
        return u.copy()
