"""The speed-scheduled controller in fixed point: one table of gains and preview filters over the speed grid,
the integer interpolation between its points, and the proofs (overflow, state bound, output error).

The law (float, :class:`synthesis.schedule.GainSchedule`): ``u = sat(K(v) [x; eta])``, ``eta' = Ad(v) eta +
Bd(v) dzrf``, ``K``, ``Ad``, ``Bd`` interpolated linearly in the speed ``v`` between the grid points, held at
the ends (:func:`synthesis.schedule.interpolation_weights`).  The ECU reads ``v`` as the raw ``uint16``
``PlantSensors.VehicleSpeed`` (0.01 km/h per LSB) and runs, every period, in integers only:

1. **Segment and weight.**  The grid is ``SPEED_RAW[0] < ... < SPEED_RAW[n-1]`` (raw units; each grid
   speed must be a whole number of LSBs).  ``v_raw <= SPEED_RAW[0]``: segment 0, ``W = 0``;
   ``v_raw >= SPEED_RAW[n-1]``: segment ``n-2``, ``W = 2^16`` (the ends held); otherwise the segment ``i``
   with ``SPEED_RAW[i] <= v_raw < SPEED_RAW[i+1]`` and ``W = min(2^16, ((v_raw - SPEED_RAW[i]) * RECIP[i])
   >> 16)`` with ``RECIP[i] = round(2^32 / (SPEED_RAW[i+1] - SPEED_RAW[i]))`` (uint32; ``dv < 2^16`` so the
   product is below ``2^48`` in uint64).  ``W / 2^16`` is the weight ``w`` to within
   :attr:`ScheduledDesign.weight_error` (< 2^-15; computed exactly for every ``dv`` of every segment).
2. **Coefficients.**  Every integer coefficient ``c`` of the table (gain and filter rows, the same per-row
   shift at every grid point): ``c(v) = c_i + round_shift((c_{i+1} - c_i) * W, 16)`` in int64 (``|c_{i+1} -
   c_i| <= 2^32``, ``W <= 2^16``: the product is below ``2^48``).  ``round_shift`` of a value between 0 and
   ``c_{i+1} - c_i`` is an integer between them, so ``c(v)`` lies between ``c_i`` and ``c_{i+1}``:
   ``|c(v)| <= max_p |c_p|``.
3. **The step** of :mod:`codegen.fixedpoint` with those coefficients: each force row one exact int64 sum,
   one rounding, the clamp to ``+-umax_raw``; then ``eta[k+1]`` from the old ``eta`` and ``RoadVelF`` --
   clamped to ``+-ETA_BOUND_i`` (a no-op whenever the proof below applies; it makes the narrowing to int32
   total for *any* speed sequence).

One set of formats for the whole table (no re-scaling at run time, no format switch when the speed
changes): the eta formats ``f_i`` are the coarsest the grid points need (then lowered until the proof
passes); each row's shift is the one :func:`codegen.fixedpoint.quantize_row` gives the row of the largest
magnitudes over the grid, so the accumulator bound ``sum_j max_p |C_pj| 2^31 + 2^(s-1) <= 2^63 - 1`` holds
for every interpolated row and any int32 inputs and states.

The integer step itself (segment, weight, coefficients, the step and its batch form) is
:mod:`codegen.sched_step`; this module chooses the formats and proves them.

What is proven (:func:`design_scheduled`, :func:`scheduled_output_error_bound`)
---------------------------------------------------------------------------------
* **No overflow** of any intermediate, for any int32 sensor values, any uint16 speed and any speed sequence:
  the weight product (< 2^48, uint64), the interpolation product (< 2^48, int64), every dot product (the
  accumulator bound above), the rounding offsets, and the narrowing of ``eta`` (clamped) and of the forces
  (saturated).
* **Filter state bound** ``|eta_i| <= ETA_BOUND_i`` *without the clamp acting*, for every constant speed
  (on the grid or between), and more generally for any speed sequence that stays within one proof cell
  (each segment is cut into :attr:`ScheduledDesign.proof_cells` cells of ``W``): on each cell the integer
  filter is ``A_k + dA`` with ``A_k`` the cell's centre and ``|dA| <= D`` entrywise (the cell's half width
  times ``|c_{i+1} - c_i|`` plus the 1/2 LSB of the interpolation rounding), and the small-gain bound
  ``X <= (I - T D)^-1 (T_B R + T (D_B R + 1/2))`` (``T = sum_k |A_k^k|``, ``T_B = sum_k |A_k^k B_k|``, both
  with a rigorous tail bound; ``R = 2^31``) bounds ``sup_k |eta(k)|`` elementwise whenever the spectral
  radius of ``T D`` is below 1.  A common quadratic Lyapunov function for the whole grid (which would cover
  arbitrary speed jumps) does not exist for the usual 20..130 km/h range (the best one found contracts by
  1.003 > 1 per step), hence the clamp.
* **Output error** (:func:`scheduled_output_error_bound`) of the integer force against the float law of
  :class:`~synthesis.schedule.GainSchedule` at the same speed (``v = v_raw * 0.01 km/h``, exact weights,
  exact ZOH filters of the grid points), for the same frozen-speed case, by the same cell argument applied
  to the error system ``e' = A_f e + (A_q - A_f) eta_q + (B_q - B_f) r + rounding``.

Examples
--------
>>> d = 1 << 16
>>> [min(d, (dv * round(2**32 / 2500)) >> 16) for dv in (0, 1250, 2500)]    # a 25 km/h segment
[0, 32768, 65536]
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import numpy as np

from codegen.fixedpoint import (
    COEF_MAX,
    INPUT_ABS_MAX,
    INT32_MAX,
    INT64_MAX,
    MIN_FRAC_BITS,
    FixedPointDesign,
    QRow,
    design_fixed_point,
    l1_impulse,
    quantised_filter,
    quantize_row,
    round_half_away,
)
from suspension_core.errors import FixedPointError

__all__ = ["W_BITS", "W_ONE", "RECIP_SHIFT", "SPEED_SIGNAL", "DEFAULT_CELLS", "ScheduledDesign", "design_scheduled",
           "scheduled_output_error_bound", "point_design"]

log = logging.getLogger(__name__)

#: the interpolation weight is Q16: W in [0, 2^16]
W_BITS = 16
W_ONE = 1 << W_BITS
#: RECIP[i] = round(2^(W_BITS + RECIP_SHIFT) / dV_i); W = (dv * RECIP[i]) >> RECIP_SHIFT
RECIP_SHIFT = 16
#: the DBC signal of the vehicle speed (PlantSensors)
SPEED_SIGNAL = "VehicleSpeed"
#: proof cells per segment (each a 1/256 of the segment's speed span)
DEFAULT_CELLS = 256
_UINT32_MAX = (1 << 32) - 1
_MARGIN = 1.0 + 1e-9


@dataclass(frozen=True)
class ScheduledDesign:
    """Every integer of the scheduled controller's C, with the facts that justify them.

    Attributes
    ----------
    name, controller, spec_hash : str
        provenance (the schedule's).
    Ts, umax, wheelbase_m : float
        s, N, m.
    speeds_kmh : tuple of float
        the grid (km/h); ``speed_raw`` the same in VehicleSpeed LSB (``speed_lsb`` km/h each).
    speed_raw_max : int
        largest raw speed (uint16: 65535).
    recip : tuple of int
        per segment ``round(2^32 / (speed_raw[i+1] - speed_raw[i]))`` (uint32).
    weight_error : tuple of float
        per segment ``max |W / 2^16 - w|`` over every raw speed of the segment (``w`` the exact weight).
    preview_delays : tuple of float
        ``d = L / v`` per grid point (s).
    K : ndarray (n, 2, 10)
        the SI gains of the grid points.
    Ad, Bd : ndarray (n, 2, 2), (n, 2, 1)
        their ZOH preview filters (SI).
    gain_shift, filter_shift : tuple of 2 int
        the common right shift of each force row / filter row.
    gain_coeffs : tuple (n) of tuple (2) of tuple (10) of int
        the int32 gain coefficients per grid point and row (columns: the 8 states, then eta1, eta2).
    filter_coeffs : tuple (n) of tuple (2) of tuple (3) of int
        the int32 filter coefficients per grid point and row (``Ad`` row in eta LSB, then ``Bd``).
    gain_ideal, filter_ideal : ndarray (n, 2, 10), (n, 2, 3)
        the real coefficients (output LSB per input LSB) the integers approximate.
    gain_acc_bound, filter_acc_bound : tuple of 2 int
        ``sum_j max_p |C_pj| 2^31 + 2^(s-1)`` per row: at most ``2^63 - 1``.
    eta_frac_bits : tuple of 2 int
        eta_i LSB = RoadVelF LSB x ``2^-f_i``.
    eta_bound : tuple of 2 int
        the proven bound on ``|eta_i|`` (module docstring) and the clamp of the C.
    proof_cells : int
        cells per segment of the state-bound proof; ``proof_gain`` the largest spectral radius of ``T D`` met.
    force_lsb, umax_raw, ramp_raw, force_raw_min, force_raw_max
        as :class:`~codegen.fixedpoint.FixedPointDesign`.
    """

    name: str
    controller: str
    spec_hash: str
    Ts: float
    umax: float
    wheelbase_m: float
    speeds_kmh: tuple[float, ...]
    speed_raw: tuple[int, ...]
    speed_lsb: float
    speed_raw_max: int
    recip: tuple[int, ...]
    weight_error: tuple[float, ...]
    preview_delays: tuple[float, ...]
    K: np.ndarray
    Ad: np.ndarray
    Bd: np.ndarray
    input_signals: tuple[str, ...]
    input_lsb: tuple[float, ...]
    input_units: tuple[str, ...]
    state_names: tuple[str, ...]
    gain_shift: tuple[int, ...]
    gain_coeffs: tuple[tuple[tuple[int, ...], ...], ...]
    gain_ideal: np.ndarray
    gain_acc_bound: tuple[int, ...]
    filter_shift: tuple[int, ...]
    filter_coeffs: tuple[tuple[tuple[int, ...], ...], ...]
    filter_ideal: np.ndarray
    filter_acc_bound: tuple[int, ...]
    eta_frac_bits: tuple[int, ...]
    eta_units: tuple[str, ...]
    eta_bound: tuple[int, ...]
    proof_cells: int
    proof_gain: float
    force_signals: tuple[str, ...]
    force_lsb: float
    force_raw_min: int
    force_raw_max: int
    umax_raw: int
    ramp_raw: int
    #: the grid points' gain names (provenance)
    gain_names: tuple[str, ...] = field(default=())

    @property
    def n_points(self) -> int:
        return len(self.speed_raw)

    @property
    def n_eta(self) -> int:
        return len(self.eta_frac_bits)

    @property
    def n_in(self) -> int:
        return len(self.input_signals)

    @property
    def road_index(self) -> int:
        return self.n_in - 1

    @property
    def eta_lsb(self) -> tuple[float, ...]:
        """SI value of one LSB of each eta_i."""
        return tuple(self.input_lsb[-1] * 2.0**-f for f in self.eta_frac_bits)

    def speed_raw_of(self, v_kmh: float) -> int:
        """The raw VehicleSpeed of ``v_kmh`` (rounded, clamped to the uint16 range)."""
        return int(min(self.speed_raw_max, max(0, round(v_kmh / self.speed_lsb))))


# ---- the integer rule ------------------------------------------------------------------------------------

def _speed_signal(db: Any) -> tuple[float, int]:
    try:
        sig = db.get_message_by_name("PlantSensors").get_signal_by_name(SPEED_SIGNAL)
    except KeyError:
        raise FixedPointError(f"PlantSensors.{SPEED_SIGNAL}: not in the DBC (the scheduled controller reads the "
                              "vehicle speed from it)") from None
    if sig.is_signed or sig.length != 16 or sig.offset != 0 or not sig.scale > 0:
        raise FixedPointError(f"PlantSensors.{SPEED_SIGNAL}: expected an unsigned 16-bit signal with offset 0 "
                              f"(got {sig.length} bits, signed={sig.is_signed}, offset {sig.offset})")
    return float(sig.scale), (1 << 16) - 1


def _weight_errors(grid: Sequence[int], recip: Sequence[int]) -> tuple[float, ...]:
    out = []
    for i in range(len(grid) - 1):
        dV = grid[i + 1] - grid[i]
        dv = np.arange(dV + 1, dtype=np.int64)
        w = np.minimum((dv * recip[i]) >> RECIP_SHIFT, W_ONE)
        num = np.abs(w * dV - dv * W_ONE)               # |W/2^16 - dv/dV| * 2^16 dV, exact
        out.append(float(num.max()) / (W_ONE * dV) * _MARGIN)
    return tuple(out)


def _quantize_table(name: str, names: Sequence[str], ideal: np.ndarray) -> tuple[int, tuple[tuple[int, ...], ...], int]:
    """One row over the grid: the common shift (from the row of the largest magnitudes), the integers per point,
    the accumulator bound."""
    env = np.abs(ideal).max(axis=0)
    row = quantize_row(name, names, [float(v) for v in env], [INPUT_ABS_MAX] * len(names), min_shift=MIN_FRAC_BITS)
    s = row.shift
    coeffs = tuple(tuple(round_half_away(Fraction(float(v)) * (1 << s)) for v in p) for p in ideal)
    mx = [max(abs(c[j]) for c in coeffs) for j in range(len(names))]
    acc = sum(m * INPUT_ABS_MAX for m in mx) + (1 << (s - 1))
    if max(mx) > COEF_MAX or acc > INT64_MAX:  # pragma: no cover - round_half_away is monotone in |v|
        raise FixedPointError(f"{name}: the table does not fit the envelope's format")
    return s, coeffs, acc


def _l1_cells(A: np.ndarray, B: np.ndarray, max_steps: int = 2_000_000) -> tuple[np.ndarray, np.ndarray]:
    """``T = sum_k |A^k|`` and ``T_B = sum_k |A^k B|`` for a stack of 2x2 systems (upper bounds).

    After ``M`` steps with ``Q = |A^M|`` of row sums < 1e-6: ``|A^(mM + i)| <= Q^m |A^i|`` entrywise, so the whole
    sums are at most ``(I - Q)^-1`` times the partial ones; a relative 1e-9 covers float64 round-off.
    """
    n, m = A.shape[0], A.shape[1]
    P = np.broadcast_to(np.eye(m), A.shape).copy()
    T = np.zeros_like(A)
    TB = np.zeros(B.shape)
    eye = np.eye(m)
    for k in range(max_steps):
        T += np.abs(P)
        TB += np.abs(P @ B)
        P = P @ A
        if k % 64 == 63:
            Q = np.abs(P)
            if float(Q.sum(axis=2).max()) < 1e-6:
                inv = np.linalg.inv(eye - Q)
                if (inv < 0).any():  # pragma: no cover - Q small and nonnegative
                    raise FixedPointError("l1 bound: (I - |A^M|)^-1 not nonnegative")
                return (inv @ T) * _MARGIN, (inv @ TB) * _MARGIN
    raise FixedPointError(f"preview filter: l1 bound of {n} cells did not converge in {max_steps} steps")


@dataclass(frozen=True)
class _Cells:
    """The proof cells: per cell the centre filter (real, eta LSB units), its l1 sums and deviations."""

    seg: np.ndarray         # (c,) segment of each cell
    T: np.ndarray           # (c, 2, 2)
    TB: np.ndarray          # (c, 2, 1)
    DA: np.ndarray          # (c, 2, 2) entrywise bound on |A_q(W) - A_centre| within the cell
    DB: np.ndarray          # (c, 2, 1)


def _cells(filter_coeffs: np.ndarray, shifts: Sequence[int], cells: int) -> _Cells:
    C = np.asarray(filter_coeffs, dtype=float)                          # (p, 2, 3)
    scale = np.array([2.0 ** -s for s in shifts])[None, :, None]
    p = C.shape[0]
    k = (np.arange(cells) + 0.5) / cells                               # centres (fraction of W_ONE)
    seg = np.repeat(np.arange(p - 1), cells)
    wk = np.tile(k, p - 1)[:, None, None]
    d = C[seg + 1] - C[seg]
    centre = (C[seg] + d * wk) * scale
    dev = (np.abs(d) * (0.5 / cells) + 0.5) * scale                    # half width x |dC| + interpolation rounding
    T, TB = _l1_cells(centre[:, :, :2], centre[:, :, 2:3])
    return _Cells(seg, T, TB, dev[:, :, :2] * _MARGIN, dev[:, :, 2:3] * _MARGIN)


def _small_gain(T: np.ndarray, D: np.ndarray) -> tuple[np.ndarray, float]:
    """``(I - T D)^-1`` per cell and the largest spectral radius of ``T D`` (refused at >= 1)."""
    G = T @ D
    rho = float(np.abs(np.linalg.eigvals(G)).max())
    if not rho < 1.0:
        raise FixedPointError(f"state bound: small-gain factor {rho:.3g} >= 1 on a proof cell")
    inv = np.linalg.inv(np.eye(G.shape[1]) - G)
    return inv, rho


def _eta_cell_bound(cl: _Cells, R: float) -> tuple[np.ndarray, float]:
    inv, rho = _small_gain(cl.T, cl.DA)
    rhs = cl.TB[:, :, 0] * R + np.einsum("cij,cj->ci", cl.T, cl.DB[:, :, 0] * R + 0.5)
    X = np.einsum("cij,cj->ci", inv, rhs) * _MARGIN
    return X, rho


def _filter_rows(Ad: np.ndarray, Bd: np.ndarray, f: Sequence[int]) -> np.ndarray:
    """Real filter coefficients (eta LSB per eta / RoadVelF LSB), (p, 2, 3)."""
    p, n = Ad.shape[0], Ad.shape[1]
    out = np.zeros((p, n, n + 1))
    for i in range(n):
        for j in range(n):
            out[:, i, j] = Ad[:, i, j] * 2.0 ** (f[i] - f[j])
        out[:, i, n] = Bd[:, i, 0] * 2.0 ** f[i]
    return out


def design_scheduled(schedule: Any, *, Ts: float, umax: float, db: Any = None,
                     cells: int = DEFAULT_CELLS) -> ScheduledDesign:
    """Choose the table's formats, quantise it and prove it (module docstring).

    Parameters
    ----------
    schedule : synthesis.schedule.GainSchedule
        the certified gains on the speed grid (preview controllers, K of shape (2, 10)).
    Ts, umax : float
        sample period (s) and force limit (N).
    db : cantools Database, optional
        default the packaged DBC (must have ``PlantSensors.VehicleSpeed``).
    cells : int
        proof cells per segment (doubled, up to 16x, when the small-gain factor of a cell reaches 1).

    Raises
    ------
    GainOverflowError
        a grid point's gain does not fit (as :func:`codegen.fixedpoint.design_fixed_point`).
    FixedPointError
        a grid speed that is not a whole number of VehicleSpeed LSBs, a grid beyond the signal's range, a
        missing speed signal, no eta format passing the state-bound proof.
    """
    from can_bus.layout import load_database

    db = db if db is not None else load_database()
    lsb_v, raw_max = _speed_signal(db)
    pts = schedule.points
    fixed: list[FixedPointDesign] = []
    for p in pts:
        try:
            fixed.append(design_fixed_point(p.gain.K, p.gain.state_names, Ts=Ts, preview_delay=p.preview_delay_s,
                                            umax=umax, preview=True, db=db, gain_name=p.gain.name,
                                            controller=p.gain.controller, spec_hash=p.gain.spec_hash))
        except FixedPointError as exc:
            raise type(exc)(f"grid point {p.speed_kmh:g} km/h ({p.gain_file}): {exc}") from None
    d0 = fixed[0]
    grid = []
    for p in pts:
        raw = round(p.speed_kmh / lsb_v)
        if abs(raw * lsb_v - p.speed_kmh) > 1e-9 * max(1.0, p.speed_kmh) or not 0 < raw <= raw_max:
            raise FixedPointError(f"grid speed {p.speed_kmh!r} km/h: expected a whole number of VehicleSpeed LSBs "
                                  f"({lsb_v:g} km/h) in 0 .. {raw_max * lsb_v:g} km/h")
        grid.append(int(raw))
    if any(b - a < 2 for a, b in zip(grid, grid[1:])):
        raise FixedPointError(f"speed grid {[p.speed_kmh for p in pts]}: expected points at least "
                              f"{2 * lsb_v:g} km/h apart")
    recip = [round_half_away(Fraction(1 << (W_BITS + RECIP_SHIFT), b - a)) for a, b in zip(grid, grid[1:])]
    if max(recip) > _UINT32_MAX:  # pragma: no cover - spacing >= 2 LSB
        raise FixedPointError("speed grid: a reciprocal does not fit uint32")
    Ad = np.stack([d.Ad for d in fixed])
    Bd = np.stack([d.Bd for d in fixed])
    K = np.stack([np.asarray(p.gain.K, float) for p in pts])
    n_eta = 2
    f = [min(d.eta_frac_bits[i] for d in fixed) for i in range(n_eta)]
    names = [f"eta{j + 1}" for j in range(n_eta)] + [d0.input_signals[-1]]
    for _attempt in range(64):
        ideal_f = _filter_rows(Ad, Bd, f)
        fq = [_quantize_table(f"eta{i + 1}", names, ideal_f[:, i, :]) for i in range(n_eta)]
        fcoef = np.array([[fq[i][1][p] for i in range(n_eta)] for p in range(len(pts))], dtype=np.int64)
        ncell = cells
        while True:
            try:
                X, rho = _eta_cell_bound(_cells(fcoef, [q[0] for q in fq], ncell), float(INPUT_ABS_MAX))
                break
            except FixedPointError:
                if ncell >= 16 * cells:
                    raise
                ncell *= 2
        bound = [math.ceil(float(X[:, i].max())) for i in range(n_eta)]
        over = [i for i in range(n_eta) if bound[i] > INT32_MAX]
        if not over:
            break
        for i in over:
            f[i] -= 1
    else:  # pragma: no cover
        raise FixedPointError("preview filter table: no eta format keeps the state bound inside int32")
    eta_lsb = [d0.input_lsb[-1] * 2.0**-fi for fi in f]
    col_lsb = list(d0.input_lsb[:8]) + eta_lsb
    col_names = list(d0.input_signals[:8]) + [f"eta{i + 1}" for i in range(n_eta)]
    ideal_g = K * np.asarray(col_lsb)[None, None, :] / d0.force_lsb
    gq = [_quantize_table(fn, col_names, ideal_g[:, r, :]) for r, fn in enumerate(("ForceF", "ForceR"))]
    design = ScheduledDesign(
        name=schedule.name, controller=schedule.controller, spec_hash=schedule.spec_hash, Ts=float(Ts),
        umax=float(umax), wheelbase_m=float(schedule.wheelbase_m), speeds_kmh=tuple(float(p.speed_kmh) for p in pts),
        speed_raw=tuple(grid), speed_lsb=lsb_v, speed_raw_max=raw_max, recip=tuple(recip),
        weight_error=_weight_errors(grid, recip), preview_delays=tuple(float(p.preview_delay_s) for p in pts),
        K=K, Ad=Ad, Bd=Bd, input_signals=d0.input_signals, input_lsb=d0.input_lsb, input_units=d0.input_units,
        state_names=tuple(pts[0].gain.state_names), gain_shift=(gq[0][0], gq[1][0]),
        gain_coeffs=tuple(tuple(gq[r][1][p] for r in range(2)) for p in range(len(pts))), gain_ideal=ideal_g,
        gain_acc_bound=(gq[0][2], gq[1][2]), filter_shift=tuple(q[0] for q in fq),
        filter_coeffs=tuple(tuple(fq[i][1][p] for i in range(n_eta)) for p in range(len(pts))),
        filter_ideal=ideal_f, filter_acc_bound=tuple(q[2] for q in fq), eta_frac_bits=tuple(f),
        eta_units=("m/s", "m/s^2"), eta_bound=tuple(bound), proof_cells=ncell, proof_gain=rho,
        force_signals=d0.force_signals, force_lsb=d0.force_lsb, force_raw_min=d0.force_raw_min,
        force_raw_max=d0.force_raw_max, umax_raw=d0.umax_raw, ramp_raw=d0.ramp_raw,
        gain_names=tuple(p.gain.name for p in pts))
    log.debug("scheduled fixed point %s: %d points, gain shifts %s, eta formats %s, eta bounds %s (%d cells, "
              "small gain <= %.3g)", design.name, len(pts), design.gain_shift, f, bound, ncell, rho)
    return design


def _qerr(coeffs: Any, ideal: np.ndarray, shifts: Sequence[int]) -> np.ndarray:
    C = np.asarray(coeffs, dtype=object)
    out = np.zeros(ideal.shape)
    for idx in np.ndindex(*ideal.shape):
        s = shifts[idx[1]]
        out[idx] = float(abs(Fraction(int(C[idx]), 1 << s) - Fraction(float(ideal[idx]))))
    return out


def scheduled_output_error_bound(design: ScheduledDesign, x_abs_max: Sequence[float] | None = None,
                                 road_abs_max: float | None = None) -> np.ndarray:
    """Bound on ``|u_fixed - u_float|`` per force (N) at any constant speed (module docstring).

    ``u_float`` is the law of :class:`synthesis.schedule.GainSchedule` in float64 (``gain_at(v)``,
    ``filter_at(v, Ts)`` with ``v = v_raw x 0.01 km/h``, run on the physical values of the same raw sensor
    integers, saturated at ``+-umax``); ``u_fixed`` the integer step's force.  Per force row and proof cell::

        |du| / force_lsb <= 1/2 + sum_j e_j X_j + sum_l (e_l E_l + |c_l| X_e,l) + saturation-limit rounding

    with ``e`` the coefficient error (endpoint quantisation, the 1/2 LSB of the interpolation rounding and
    ``|c_{i+1} - c_i| x weight_error``), ``E`` the bound on ``|eta_q|`` and ``X_e`` the small-gain bound of the
    filter error ``e' = A_f e + (A_q - A_f) eta_q + (B_q - B_f) r + rounding``.  The maximum over the cells.

    Parameters
    ----------
    x_abs_max : sequence of 8 float, optional
        bound on each state (SI; default the int32 range).
    road_abs_max : float, optional
        bound on ``|dzrf|`` (m/s; default the int32 range).

    Returns
    -------
    ndarray (2,)
        N, for ForceF and ForceR.
    """
    d = design
    X = np.array([float(INPUT_ABS_MAX)] * 8 if x_abs_max is None else [
        min(float(INPUT_ABS_MAX), math.ceil(abs(v) / d.input_lsb[j])) for j, v in enumerate(x_abs_max)])
    R = float(INPUT_ABS_MAX) if road_abs_max is None else min(float(INPUT_ABS_MAX),
                                                               math.ceil(abs(road_abs_max) / d.input_lsb[-1]))
    cl = _cells(np.asarray(d.filter_coeffs, dtype=np.int64), d.filter_shift, d.proof_cells)
    seg = cl.seg
    dw = np.asarray(d.weight_error)[seg]                                               # (c,)
    # filter coefficient error |A_q(W) - A_f(w)| (eta LSB units) per cell
    qf = _qerr(d.filter_coeffs, d.filter_ideal, d.filter_shift)                        # (p, 2, 3)
    fs = np.array([2.0 ** -s for s in d.filter_shift])[None, :, None]
    ef = (np.maximum(qf[seg], qf[seg + 1]) + 0.5 * fs
          + np.abs(d.filter_ideal[seg + 1] - d.filter_ideal[seg]) * dw[:, None, None]) * _MARGIN
    E, _ = _eta_cell_bound(cl, R)
    E = np.minimum(E, np.asarray(d.eta_bound, float)[None, :])
    inv, _ = _small_gain(cl.T, cl.DA + ef[:, :, :2])
    rhs = np.einsum("cij,cjk->cik", ef[:, :, :2], E[:, :, None])[:, :, 0] + ef[:, :, 2] * R + 0.5
    Xe = np.einsum("cij,cj->ci", inv, np.einsum("cij,cj->ci", cl.T, rhs)) * _MARGIN
    qg = _qerr(d.gain_coeffs, d.gain_ideal, d.gain_shift)                              # (p, 2, 10)
    gs = np.array([2.0 ** -s for s in d.gain_shift])[None, :, None]
    eg = (np.maximum(qg[seg], qg[seg + 1]) + 0.5 * gs
          + np.abs(d.gain_ideal[seg + 1] - d.gain_ideal[seg]) * dw[:, None, None]) * _MARGIN   # (c, 2, 10)
    cabs = np.maximum(np.abs(d.gain_ideal[seg]), np.abs(d.gain_ideal[seg + 1]))          # (c, 2, 10)
    sat = (d.umax - d.umax_raw * d.force_lsb) / d.force_lsb
    b = (0.5 + sat + np.einsum("crj,j->cr", eg[:, :, :8], X) + np.einsum("crl,cl->cr", eg[:, :, 8:], E)
         + np.einsum("crl,cl->cr", cabs[:, :, 8:], Xe))
    return b.max(axis=0) * d.force_lsb * _MARGIN


def point_design(design: ScheduledDesign, i: int) -> FixedPointDesign:
    """Grid point ``i`` of the table as a fixed-speed :class:`~codegen.fixedpoint.FixedPointDesign` (the table's
    integers and shifts; its ``eta_bound`` the table's): at that speed the scheduled step computes what
    :func:`codegen.fxstep.reference_step` computes on it (up to the scheduled step's eta clamp, which the
    proven bound keeps inactive)."""
    d = design
    n = d.n_eta
    col_names = list(d.input_signals[:8]) + [f"eta{j + 1}" for j in range(n)]
    gain_rows = tuple(QRow(fn, tuple(col_names), tuple(d.gain_coeffs[i][r]), d.gain_shift[r],
                           tuple(float(v) for v in d.gain_ideal[i, r]), (INPUT_ABS_MAX,) * len(col_names),
                           d.gain_acc_bound[r]) for r, fn in enumerate(d.force_signals))
    fnames = tuple([f"eta{j + 1}" for j in range(n)] + [d.input_signals[-1]])
    filter_rows = tuple(QRow(f"eta{r + 1}", fnames, tuple(d.filter_coeffs[i][r]), d.filter_shift[r],
                             tuple(float(v) for v in d.filter_ideal[i, r]), (INPUT_ABS_MAX,) * (n + 1),
                             d.filter_acc_bound[r]) for r in range(n))
    Aq, Bq = quantised_filter(filter_rows)
    l1_in = l1_impulse(Aq, Bq)[:, 0]
    l1_noise = l1_impulse(Aq, np.eye(n)).sum(axis=1)
    return FixedPointDesign(
        gain_name=d.gain_names[i] if d.gain_names else f"{d.name}@{d.speeds_kmh[i]:g}", controller=d.controller,
        spec_hash=d.spec_hash, preview=True, Ts=d.Ts, preview_delay=d.preview_delays[i], umax=d.umax,
        K=np.asarray(d.K[i]).copy(), input_signals=d.input_signals, input_lsb=d.input_lsb, input_units=d.input_units,
        state_names=d.state_names, gain_rows=gain_rows, eta_frac_bits=d.eta_frac_bits, eta_units=d.eta_units,
        filter_rows=filter_rows, eta_l1_input=tuple(float(v) for v in l1_in),
        eta_l1_noise=tuple(float(v) for v in l1_noise), eta_bound=d.eta_bound, Ad=np.asarray(d.Ad[i]).copy(),
        Bd=np.asarray(d.Bd[i]).copy(), force_signals=d.force_signals, force_lsb=d.force_lsb,
        force_raw_min=d.force_raw_min, force_raw_max=d.force_raw_max, umax_raw=d.umax_raw, ramp_raw=d.ramp_raw)
