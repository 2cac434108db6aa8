"""Fixed-point formats of the ECU controller, their overflow proofs, and the reference integer arithmetic.

The ECU runs, every sample period ``Ts`` (mode ACTIVE)::

    u[k]     = sat(K_x x[k] + K_eta eta[k])          (2 forces, ForceF / ForceR raw units)
    eta[k+1] = Ad eta[k] + Bd dzrf[k]                (preview filter, ZOH-exact; Controllers I and III)

entirely in integers.  This module chooses the formats from the DBC's signal scaling and from the gain,
proves that nothing can overflow, and holds the integer step that the generated C (:mod:`codegen.render`)
implements: :func:`codegen.fxstep.reference_step` (one step, exact Python integers, the only scalar copy: the firmware
replica :class:`firmware_model.replica.Replica` calls it) and :class:`BatchStep` (the same step vectorised
over runs in numpy ``int64``, bit-exact with it), with the fail-safe ramp :func:`ramp_to_zero` /
:func:`ramp_to_zero_array`.

Formats (all exact; "LSB" is one unit of a raw integer)
--------------------------------------------------------
* **Inputs** are the raw ``int32`` sensor integers exactly as they come in ``PlantSensors``
  (``SuspDeflF`` ... ``WheelVelR`` in model state order, then ``RoadVelF``): 1 nm for deflections,
  10 nm/s for velocities.  Every bound below holds for *any* ``int32`` input (``|in| <= 2^31``), not
  only for in-range ones, so a corrupt value can never overflow the arithmetic.
* **Preview filter state** ``eta_i`` is an ``int32`` whose LSB is ``lsb(RoadVelF) * 2^-f_i`` in the
  SI unit of ``eta_i`` (m/s for ``eta1``, m/s^2 for ``eta2``); ``f_i`` (may be negative) is the largest
  integer for which the proven worst-case magnitude :attr:`FixedPointDesign.eta_bound` fits ``int32``.
* **Dot-product rows.**  Each output (force ``u_r``, next filter state ``eta_i``) is one
  :class:`QRow`: ``int32`` coefficients ``C_j`` sharing one right shift ``s`` (a per-row shift), so
  the coefficient is worth ``C_j * 2^-s`` output LSB per input LSB (format ``Q(31-s).s``).  The row is
  evaluated as ``acc = sum_j (int64) C_j * (int64) in_j`` (exact in ``int64``) and then
  ``y = round_shift(acc, s)``.  ``s`` is the largest shift (at most 62) for which every ``|C_j| <=
  2^31 - 1`` and the accumulator proof ``sum_j |C_j| * 2^31 + 2^(s-1) <= 2^63 - 1`` holds, so neither
  the products, the partial sums, nor the rounding offset can overflow for any ``int32`` inputs.
  Per-row rather than per-element shifts: the sum of the exact products is formed once and rounded
  once (one rounding error of at most 1/2 LSB per row, no alignment shifts), and with ``s`` of
  ~31-38 bits the coefficient quantisation is 10^-9 .. 10^-12 of the coefficient, far below the final
  rounding; per-element shifts would add an alignment rounding per term and buy nothing measurable.
* **Rounding rule (the only one, used identically in C and Python): round half away from zero**::

      round_shift(a, s) = (a + 2^(s-1)) >> s         if a >= 0
                        = -((-a + 2^(s-1)) >> s)     if a < 0          (1 <= s <= 62)

  Only non-negative values are ever shifted, so C99 defines the result (``>>`` of a negative signed
  value is implementation-defined before C23) and Python's ``>>`` (floor) gives the same integer.
  The accumulator proof includes the ``2^(s-1)`` offset, and ``-a`` cannot overflow because
  ``|a| <= 2^63 - 1 - 2^(s-1)``.  The same rule quantises the coefficients themselves
  (``C_j = round_half_away(c_j * 2^s)``, exact rational arithmetic).
* **Saturation**: the rounded force (still ``int64``) is clamped to ``[-umax_raw, +umax_raw]`` with
  ``umax_raw = floor(umax / 0.1 N)`` = 15000 for 1500 N, which lies inside the ``int16`` range of
  ``ForceF``/``ForceR``; only then is it narrowed to ``int16``.
* **Fail-safe**: each step moves each force towards 0 by ``ramp_raw`` LSB (clamped at 0); the ramp
  takes a force from ``umax`` to 0 in :data:`FAIL_SAFE_RAMP_TIME_S`.

Order within one ACTIVE step: the forces from ``x[k]`` and ``eta[k]``, then ``eta[k+1]`` from
``eta[k]`` and ``RoadVelF[k]`` (``eta[0] = 0``).  The filter has no feedthrough, so ``u[k]`` does not
depend on ``RoadVelF[k]``.

Examples
--------
>>> round_shift(5, 1), round_shift(-5, 1), round_shift(4, 1), round_shift(-7, 2)
(3, -3, 2, -2)
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from fractions import Fraction
from operator import mul
from typing import Any

import numpy as np

from suspension_core.errors import FixedPointError, GainOverflowError

__all__ = [
    "INT32_MAX", "INT32_MIN", "INT64_MAX", "COEF_MAX", "MIN_FRAC_BITS", "MAX_SHIFT", "INPUT_ABS_MAX",
    "FAIL_SAFE_RAMP_TIME_S", "round_shift", "round_half_away", "qformat_name", "QRow", "quantize_row",
    "l1_impulse", "FixedPointDesign", "design_fixed_point", "design_from_artifact", "RoundingRule",
    "quantised_filter", "output_error_bound", "check_force_limit",
]

log = logging.getLogger(__name__)

INT32_MAX = (1 << 31) - 1
INT32_MIN = -(1 << 31)
INT64_MAX = (1 << 63) - 1
#: largest coefficient magnitude (symmetric, so -2^31 never appears as a literal)
COEF_MAX = INT32_MAX
#: magnitude bound of every int32 operand (inputs and filter states): |v| <= 2^31
INPUT_ABS_MAX = 1 << 31
#: a gain row needing a shift below this (coarser than Q15.16) is refused
MIN_FRAC_BITS = 16
#: largest shift used (2^(s-1) must leave room in int64)
MAX_SHIFT = 62
#: fail-safe: a force at umax ramps to 0 N in this time (rate umax / 0.1 s = 15 kN/s for 1500 N)
FAIL_SAFE_RAMP_TIME_S = 0.1


def round_half_away(v: Fraction | int) -> int:
    """Round an exact rational to the nearest integer, ties away from zero."""
    v = Fraction(v)
    mag = math.floor(abs(v) + Fraction(1, 2))
    return mag if v >= 0 else -mag


def round_shift(acc: int, s: int) -> int:
    """``acc * 2^-s`` rounded half away from zero: the project's single rounding rule (see module doc).

    Mirrors the generated C ``suspension_ctrl_round_shift`` bit for bit.
    """
    half = 1 << (s - 1)
    if acc >= 0:
        return (acc + half) >> s
    return -((-acc + half) >> s)


#: a rounding rule ``(acc, shift) -> int``; the C's is :func:`round_shift` (tests pass others to show that
#: the agreement checks catch them)
RoundingRule = Callable[[int, int], int]


def qformat_name(shift: int) -> str:
    """``Qm.n`` name of an int32 with ``shift`` fractional bits (``m`` may be negative)."""
    return f"Q{31 - shift}.{shift}"


@dataclass(frozen=True)
class QRow:
    """One integer dot product ``y = round_shift(sum_j C_j in_j, shift)``.

    Attributes
    ----------
    name : str
        what the row computes (``"ForceF"``, ``"eta1"``...).
    inputs : tuple of str
        names of the operands, in order.
    coeffs : tuple of int
        the int32 coefficients ``C_j``.
    shift : int
        common right shift ``s`` (format ``Q(31-s).s``).
    ideal : tuple of float
        the real coefficient ``c_j`` (output LSB per input LSB) each ``C_j`` approximates.
    input_abs_max : tuple of int
        bound on ``|in_j|`` used by the proof.
    acc_bound : int
        ``sum_j |C_j| input_abs_max_j + 2^(s-1)``: the largest magnitude the int64 accumulator (with
        the rounding offset) can reach; at most ``2^63 - 1`` by construction.
    """

    name: str
    inputs: tuple[str, ...]
    coeffs: tuple[int, ...]
    shift: int
    ideal: tuple[float, ...]
    input_abs_max: tuple[int, ...]
    acc_bound: int

    @property
    def qformat(self) -> str:
        return qformat_name(self.shift)

    @property
    def values(self) -> tuple[float, ...]:
        """What the integers stand for: ``C_j * 2^-s`` (output LSB per input LSB)."""
        return tuple(c / 2.0**self.shift for c in self.coeffs)

    @property
    def quantisation_error(self) -> tuple[float, ...]:
        """``|C_j 2^-s - c_j|`` per coefficient (output LSB per input LSB), exact then rounded up."""
        return tuple(float(abs(Fraction(c, 1 << self.shift) - Fraction(r))) for c, r in zip(self.coeffs, self.ideal))

    def evaluate(self, values: Sequence[int], rounding: RoundingRule = round_shift) -> int:
        """The row in exact integers: ``rounding(sum_j C_j values_j, shift)`` (the C's int64 accumulation
        cannot overflow: see :attr:`acc_bound`).

        Parameters
        ----------
        values : sequence of int
            one Python int per coefficient (the length is not checked here: :func:`codegen.fxstep.reference_step`
            checks it once per step).
        rounding : callable, optional
            the rounding rule (default the C's, :func:`round_shift`).
        """
        return rounding(sum(map(mul, self.coeffs, values)), self.shift)


def _acc_bound(coeffs: Sequence[int], input_abs_max: Sequence[int], s: int) -> int:
    return sum(abs(c) * m for c, m in zip(coeffs, input_abs_max)) + (1 << (s - 1))


def quantize_row(name: str, inputs: Sequence[str], ideal: Sequence[float], input_abs_max: Sequence[int],
                 min_shift: int = 1, labels: Sequence[str] | None = None) -> QRow:
    """Quantise one row: the largest shift ``s <= MAX_SHIFT`` with every ``|C_j| <= 2^31 - 1`` and the
    accumulator bound ``<= 2^63 - 1``.

    Parameters
    ----------
    ideal : sequence of float
        real coefficients, output LSB per input LSB.
    min_shift : int
        refuse (``GainOverflowError``) a row that needs a shift below this.
    labels : sequence of str, optional
        how to name each coefficient in an error (default ``name[j]``).

    Raises
    ------
    GainOverflowError
        naming the element and the limit of the coarsest admissible format.
    """
    c = [Fraction(float(v)) for v in ideal]
    if not all(math.isfinite(float(v)) for v in ideal):
        raise GainOverflowError(f"{name}: non-finite coefficient")
    for s in range(MAX_SHIFT, min_shift - 1, -1):
        C = [round_half_away(v * (1 << s)) for v in c]
        if max((abs(x) for x in C), default=0) > COEF_MAX:
            continue
        bound = _acc_bound(C, input_abs_max, s)
        if bound <= INT64_MAX:
            return QRow(name, tuple(inputs), tuple(C), s, tuple(float(v) for v in ideal),
                        tuple(int(m) for m in input_abs_max), bound)
    labels = list(labels) if labels is not None else [f"{name}[{j}]" for j in range(len(c))]
    j = int(np.argmax([abs(float(v)) for v in c]))
    lim = COEF_MAX / 2.0**min_shift
    if abs(float(c[j])) * 2.0**min_shift > COEF_MAX:
        raise GainOverflowError(f"{labels[j]} does not fit {qformat_name(min_shift)} "
                                f"(max {math.floor(lim * 100) / 100:.2f})")
    raise GainOverflowError(f"{name}: sum of |coefficients| x 2^31 overflows the int64 accumulator even at "
                            f"{qformat_name(min_shift)} (limit sum |c| < {2.0**32 / 2.0**min_shift:.6g} LSB per LSB)")


def l1_impulse(A: np.ndarray, B: np.ndarray, C: np.ndarray | None = None, rtol: float = 1e-13,
               max_steps: int = 1_000_000) -> np.ndarray:
    """Upper bound on the l1 norm of the impulse response of ``x[k+1] = A x[k] + B w[k]``, ``y = C x``.

    Returns the elementwise ``sum_{k>=0} |C A^k B|`` (shape ``p x m``): the partial sum is computed
    exactly in float64 for as many steps as needed, and the tail is bounded rigorously: with ``M`` the
    first step where ``q = ||A^M||_inf < 1/2`` and ``S_M = sum_{i<M} ||A^i||_inf``, every tail from
    step ``N`` is at most ``||C||_inf ||A^N||_inf S_M / (1 - q) max|B|``.  The partial sum stops once
    this tail is below ``rtol`` times the smallest positive partial sum; a relative margin of 1e-9
    covers float64 round-off.

    Raises
    ------
    FixedPointError
        ``A`` is not Schur stable (the sum diverges) or does not converge within ``max_steps``.

    Notes
    -----
    The result is memoised on the exact bytes of ``A``, ``B``, ``C`` and the settings (the same
    design's filter is bounded once per process, not once per HIL run; a copy is returned).
    """
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    C = np.eye(A.shape[0]) if C is None else np.asarray(C, float)
    key = (A.shape, A.tobytes(), B.shape, B.tobytes(), C.shape, C.tobytes(), float(rtol), int(max_steps))
    hit = _L1_MEMO.get(key)
    if hit is None:
        hit = _l1_impulse(A, B, C, rtol, max_steps)
        if len(_L1_MEMO) >= 64:
            _L1_MEMO.clear()
        _L1_MEMO[key] = hit
    return hit.copy()


#: l1_impulse's memo: exact inputs -> result
_L1_MEMO: dict[tuple, np.ndarray] = {}


def _l1_impulse(A: np.ndarray, B: np.ndarray, C: np.ndarray, rtol: float, max_steps: int) -> np.ndarray:
    rho = float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 0.0
    if not rho < 1.0:
        raise FixedPointError(f"filter spectral radius {rho:.9f} >= 1: the l1 norm is unbounded")
    P = np.eye(A.shape[0])
    total = np.zeros((C.shape[0], B.shape[1]))
    s_m = 0.0
    q = None
    cn, bmax = float(np.abs(C).sum(axis=1).max()), float(np.abs(B).max())
    for _ in range(max_steps):
        total += np.abs(C @ P @ B)
        pn = float(np.abs(P).sum(axis=1).max())
        if q is None:
            s_m += pn
        P = A @ P
        if q is None:
            pn_next = float(np.abs(P).sum(axis=1).max())
            if pn_next < 0.5:
                q = pn_next
        if q is not None:
            tail = cn * float(np.abs(P).sum(axis=1).max()) * s_m / (1.0 - q) * bmax
            pos = total[total > 0]
            ref = float(pos.min()) if pos.size else 1.0
            if tail <= rtol * ref or tail == 0.0:
                return (total + tail) * (1.0 + 1e-9)
    raise FixedPointError(f"l1 norm of the filter impulse response did not converge in {max_steps} steps")


@dataclass(frozen=True)
class FixedPointDesign:
    """Every integer the generated C uses, with the facts that justify it.

    Attributes
    ----------
    gain_name, controller, spec_hash : str
        provenance (from ``gain.json``).
    preview : bool
        whether the preview filter runs (Controllers I, III); ``n_eta`` is 2 or 0.
    Ts, preview_delay, umax : float
        s, s, N.
    K : ndarray (2, 8 + n_eta)
        the SI gain.
    input_signals, input_lsb, input_units : tuple
        the nine raw inputs (DBC names of ``PlantSensors`` in model order, then ``RoadVelF``), their
        LSB in SI units and unit names.
    state_names : tuple of str
        the gain's column names.
    gain_rows : tuple of QRow
        ``ForceF`` and ``ForceR``: inputs ``x (8 raw)`` then ``eta (n_eta)``; output in force LSB.
    eta_frac_bits : tuple of int
        ``f_i``: eta_i's LSB is ``input_lsb[RoadVelF] * 2^-f_i`` (SI unit of eta_i).
    eta_units : tuple of str
    filter_rows : tuple of QRow
        next ``eta_i``: inputs ``eta (n_eta)`` then ``RoadVelF``; output in eta_i LSB.
    eta_l1_input : tuple of float
        ``sum_k |(Aq^k Bq)_i|``: l1 norm from RoadVelF (LSB) to eta_i (LSB) of the *quantised* filter.
    eta_l1_noise : tuple of float
        ``sum_k sum_j |(Aq^k)_ij|``: gain from the per-step rounding errors (<= 1/2 LSB each).
    eta_bound : tuple of int
        ``ceil(2^31 eta_l1_input_i + eta_l1_noise_i / 2)``: proven bound on ``|eta_i|`` for every
        int32 input sequence; at most ``2^31 - 1``.
    Ad, Bd : ndarray
        the ZOH filter in SI (``eta[k+1] = Ad eta[k] + Bd dzrf[k]``).
    force_signals : tuple of str
    force_lsb : float
        N per force LSB.
    force_raw_min, force_raw_max : int
        raw range of the force signals (int16).
    umax_raw : int
        saturation limit, force LSB.
    ramp_raw : int
        fail-safe ramp, force LSB per step.
    """

    gain_name: str
    controller: str
    spec_hash: str
    preview: bool
    Ts: float
    preview_delay: float
    umax: float
    K: np.ndarray
    input_signals: tuple[str, ...]
    input_lsb: tuple[float, ...]
    input_units: tuple[str, ...]
    state_names: tuple[str, ...]
    gain_rows: tuple[QRow, ...]
    eta_frac_bits: tuple[int, ...]
    eta_units: tuple[str, ...]
    filter_rows: tuple[QRow, ...]
    eta_l1_input: tuple[float, ...]
    eta_l1_noise: tuple[float, ...]
    eta_bound: tuple[int, ...]
    Ad: np.ndarray
    Bd: np.ndarray
    force_signals: tuple[str, ...]
    force_lsb: float
    force_raw_min: int
    force_raw_max: int
    umax_raw: int
    ramp_raw: int

    @property
    def n_eta(self) -> int:
        return len(self.eta_frac_bits)

    @property
    def n_in(self) -> int:
        return len(self.input_signals)

    @property
    def eta_lsb(self) -> tuple[float, ...]:
        """SI value of one LSB of each eta_i."""
        return tuple(self.input_lsb[-1] * 2.0**-f for f in self.eta_frac_bits)

    @property
    def road_index(self) -> int:
        return self.n_in - 1


def check_force_limit(umax: float, db: Any = None) -> None:
    """Refuse a force limit ``umax`` (N) above the largest force the DBC's ``ActuatorCmd.ForceF`` can carry.

    The export refuses such a design anyway (:func:`design_fixed_point`, in force LSB); the CLI runs this on
    every configuration it loads (``suspension/loading.py``) so that the mistake is named before any work.

    Raises
    ------
    ConfigError
        ``design.umax = <value>: expected <= <max> N, ...``.
    """
    from can_bus.layout import load_database, signal_limits
    from suspension_core.schema import check

    force = (db or load_database()).get_message_by_name("ActuatorCmd").get_signal_by_name("ForceF")
    fmax = signal_limits(force)[1]
    check(umax <= fmax, "design.umax", umax,
          f"<= {fmax:g} N, the largest force the DBC's ActuatorCmd.ForceF can carry")

def _db_signals(db: Any) -> tuple[tuple[str, ...], tuple[float, ...], tuple[str, ...], tuple[int, float]]:
    from codegen.sizing import SENSOR_SIGNALS

    sensors = db.get_message_by_name("PlantSensors")
    lsb, units = [], []
    for n in SENSOR_SIGNALS:
        sig = sensors.get_signal_by_name(n)
        if not (sig.is_signed and sig.length == 32 and sig.offset == 0):
            raise FixedPointError(f"PlantSensors.{n}: expected a signed 32-bit signal with offset 0 "
                                  f"(got {sig.length} bits, signed={sig.is_signed}, offset {sig.offset})")
        lsb.append(float(sig.scale))
        units.append(sig.unit or "")
    act = db.get_message_by_name("ActuatorCmd")
    f = act.get_signal_by_name("ForceF")
    r = act.get_signal_by_name("ForceR")
    if (f.length, f.scale, f.is_signed, f.offset) != (r.length, r.scale, r.is_signed, r.offset) or not f.is_signed \
            or f.offset != 0:
        raise FixedPointError("ActuatorCmd.ForceF/ForceR: expected the same signed format with offset 0")
    return tuple(SENSOR_SIGNALS), tuple(lsb), tuple(units), (f.length, float(f.scale))


def _filter_rows(Ad: np.ndarray, Bd: np.ndarray, f: Sequence[int], road: str) -> tuple[QRow, ...]:
    n = Ad.shape[0]
    rows = []
    for i in range(n):
        ideal = [float(Ad[i, j]) * 2.0 ** (f[i] - f[j]) for j in range(n)] + [float(Bd[i, 0]) * 2.0 ** f[i]]
        names = [f"eta{j + 1}" for j in range(n)] + [road]
        rows.append(quantize_row(f"eta{i + 1}", names, ideal, [INPUT_ABS_MAX] * (n + 1), min_shift=MIN_FRAC_BITS))
    return tuple(rows)


def quantised_filter(rows: Sequence[QRow]) -> tuple[np.ndarray, np.ndarray]:
    """``(Aq, Bq)``: the preview filter the integer rows compute, ``eta[k+1] = Aq eta[k] + Bq r[k]`` in their LSBs."""
    n = len(rows)
    Aq = np.array([[r.coeffs[j] / 2.0**r.shift for j in range(n)] for r in rows])
    Bq = np.array([[r.coeffs[n] / 2.0**r.shift] for r in rows])
    return Aq, Bq


def _eta_bounds(rows: Sequence[QRow]) -> tuple[np.ndarray, np.ndarray, list[int]]:
    Aq, Bq = quantised_filter(rows)
    l1_in = l1_impulse(Aq, Bq)[:, 0]
    l1_noise = l1_impulse(Aq, np.eye(len(rows))).sum(axis=1)
    bound = [math.ceil(INPUT_ABS_MAX * a + 0.5 * b) for a, b in zip(l1_in, l1_noise)]
    return l1_in, l1_noise, bound


def _choose_eta_formats(Ad: np.ndarray, Bd: np.ndarray, road: str) -> tuple[tuple[int, ...], tuple[QRow, ...],
                                                                           np.ndarray, np.ndarray, list[int]]:
    n = Ad.shape[0]
    # first guess from the exact filter: 2^31 * l1_i * 2^f_i <= 2^31 - 1  ->  f_i = floor(-log2 l1_i) - 1
    l1 = l1_impulse(Ad, Bd)[:, 0]
    f = [int(math.floor(-math.log2(v))) if v > 0 else 0 for v in l1]
    for _ in range(64):
        rows = _filter_rows(Ad, Bd, f, road)
        l1_in, l1_noise, bound = _eta_bounds(rows)
        over = [i for i in range(n) if bound[i] > INT32_MAX]
        if not over:
            return tuple(f), rows, l1_in, l1_noise, bound
        for i in over:
            f[i] -= 1
    raise FixedPointError("preview filter: no eta format keeps the state bound inside int32")  # pragma: no cover


def design_fixed_point(K: np.ndarray, state_names: Sequence[str], *, Ts: float, preview_delay: float, umax: float,
                       preview: bool, db: Any = None, gain_name: str = "gain", controller: str = "?",
                       spec_hash: str = "", check_resolution: bool = True) -> FixedPointDesign:
    """Choose every fixed-point format for gain ``K`` and prove the arithmetic overflow-free.

    Parameters
    ----------
    K : ndarray (2, 8) or (2, 10)
        SI gain, ``u = K xg``; columns in ``state_names`` order (the 8 DBC states, then eta1, eta2).
    Ts, preview_delay, umax : float
        sample period (s), wheelbase preview time d (s), actuator force limit (N).
    preview : bool
        whether ``K`` has the two preview-filter columns.
    db : cantools Database, optional
        default: the packaged DBC.
    check_resolution : bool
        also refuse a gain that breaks the sensors' resolution rule: one LSB of any sensor signal may move a
        force by at most ``codegen.sizing.RESOLUTION_FRACTION`` of the force LSB
        (:func:`codegen.sizing.lsb_force_sensitivity`).

    Raises
    ------
    GainOverflowError
        a coefficient does not fit (names the element and the limit), or the gain breaks the sensors'
        resolution rule (names the signal, its gain and the limit).
    FixedPointError
        the DBC formats or the force limit cannot be represented.
    """
    from can_bus.layout import load_database
    from codegen.sizing import lsb_force_sensitivity
    from synthesis.discretize import preview_filter_zoh
    from vehicle.halfcar import pade_filter

    db = db if db is not None else load_database()
    signals, lsb, units, (force_bits, force_lsb) = _db_signals(db)
    K = np.asarray(K, dtype=float)
    n_eta = 2 if preview else 0
    if K.shape != (2, 8 + n_eta) or len(state_names) != 8 + n_eta:
        raise FixedPointError(f"gain of shape {K.shape} with {len(state_names)} state names: expected (2, {8 + n_eta})")
    if not np.all(np.isfinite(K)):
        raise GainOverflowError("K has non-finite entries")
    state_units = list(units[:8]) + (["m/s", "m/s^2"] if preview else [])

    if preview:
        Ad, Bd = preview_filter_zoh(preview_delay, Ts)
        eta_f, frows, l1_in, l1_noise, bound = _choose_eta_formats(Ad, Bd, signals[-1])
    else:
        Ad, Bd = np.zeros((0, 0)), np.zeros((0, 1))
        eta_f, frows, l1_in, l1_noise, bound = (), (), np.zeros(0), np.zeros(0), []
    eta_lsb = [lsb[-1] * 2.0**-f for f in eta_f]
    col_lsb = list(lsb[:8]) + eta_lsb
    col_names = list(signals[:8]) + [f"eta{i + 1}" for i in range(n_eta)]

    rows = []
    for r, fname in enumerate(("ForceF", "ForceR")):
        ideal = [float(K[r, j]) * col_lsb[j] / force_lsb for j in range(K.shape[1])]
        labels = [f"K[{r},{j}] = {K[r, j]:.6g} {state_units[j] and 'N/' + state_units[j]} "
                  f"({ideal[j]:.6g} {fname} LSB per {col_names[j]} LSB)" for j in range(K.shape[1])]
        rows.append(quantize_row(fname, col_names, ideal, [INPUT_ABS_MAX] * K.shape[1],
                                 min_shift=MIN_FRAC_BITS, labels=labels))

    if check_resolution:
        road_gain = None
        if preview:   # the road velocity reaches the force through the filter's steady-state gain
            Ae, Be, _, _ = pade_filter(preview_delay)
            road_gain = (K[:, 8:] @ (-np.linalg.solve(Ae, Be))).reshape(-1)
        failure = lsb_force_sensitivity(K[:, :8], road_gain=road_gain, db=db).failure()
        if failure is not None:
            raise GainOverflowError(failure)

    raw_max = (1 << (force_bits - 1)) - 1
    raw_min = -(1 << (force_bits - 1))
    umax_raw = int(math.floor(umax / force_lsb + 1e-9))
    if not 0 < umax_raw <= min(raw_max, -raw_min):
        raise FixedPointError(f"umax = {umax:g} N is {umax_raw} force LSB: outside the ForceF raw range "
                              f"[{raw_min}, {raw_max}]")
    ramp_raw = max(1, math.ceil(umax_raw * Ts / FAIL_SAFE_RAMP_TIME_S - 1e-9))
    design = FixedPointDesign(
        gain_name=gain_name, controller=controller, spec_hash=spec_hash, preview=preview, Ts=float(Ts),
        preview_delay=float(preview_delay), umax=float(umax), K=K.copy(), input_signals=signals,
        input_lsb=lsb, input_units=units, state_names=tuple(state_names), gain_rows=tuple(rows),
        eta_frac_bits=tuple(eta_f), eta_units=("m/s", "m/s^2") if preview else (), filter_rows=tuple(frows),
        eta_l1_input=tuple(float(v) for v in l1_in), eta_l1_noise=tuple(float(v) for v in l1_noise),
        eta_bound=tuple(bound), Ad=np.asarray(Ad), Bd=np.asarray(Bd), force_signals=("ForceF", "ForceR"),
        force_lsb=force_lsb, force_raw_min=raw_min, force_raw_max=raw_max, umax_raw=umax_raw, ramp_raw=ramp_raw)
    log.debug("fixed point for %s: gain rows %s, eta formats %s, eta bounds %s", gain_name,
              [r.qformat for r in rows], eta_f, bound)
    return design


def design_from_artifact(art: Any, Ts: float, preview_delay: float, umax: float, db: Any = None) -> FixedPointDesign:
    """:func:`design_fixed_point` for a :class:`synthesis.artifact.GainArtifact`."""
    return design_fixed_point(art.K, art.state_names, Ts=Ts, preview_delay=preview_delay, umax=umax,
                              preview=bool(art.preview), db=db, gain_name=art.name, controller=art.controller,
                              spec_hash=art.spec_hash)


def output_error_bound(design: FixedPointDesign, x_abs_max: Sequence[float] | None = None,
                       road_abs_max: float | None = None) -> np.ndarray:
    """Bound on ``|u_fixed - u_float|`` per force (N), derived from the formats.

    ``u_float`` is the same law in float64 without quantisation (``K xg`` with the exact ZOH filter
    ``Ad, Bd`` run on the physical values of the same raw sensor integers, saturated at ``+-umax``);
    ``u_fixed`` is the integer step's force times the force LSB.  Saturation is 1-Lipschitz, so the
    bound holds after it.  Per force row ``r`` (LSB = the unit of each raw integer)::

        |du_r| / force_lsb <= 1/2                                    final rounding
                            + sum_j |C_rj 2^-s - c_rj| X_j            gain quantisation on x (X in LSB)
                            + sum_l |C_rl 2^-s - c_rl| E_l            gain quantisation on eta (E_l = eta bound)
                            + sum_l |c_rl| (R l1(h_q - h)_l + l1_noise_l / 2)
                                                                      filter error (quantised filter
                                                                      and its rounding vs the exact one)
                            + (umax - umax_raw force_lsb) / force_lsb saturation limit rounding

    Parameters
    ----------
    x_abs_max : sequence of 8 floats, optional
        bound on each state's magnitude in SI units (default: the int32 range, 2^31 LSB).
    road_abs_max : float, optional
        bound on ``|dzrf|`` in m/s over the run (default: the int32 range).

    Returns
    -------
    ndarray (2,)
        the bound in N for ForceF and ForceR.
    """
    X = [float(INPUT_ABS_MAX)] * 8 if x_abs_max is None else [
        min(float(INPUT_ABS_MAX), math.ceil(abs(v) / design.input_lsb[j])) for j, v in enumerate(x_abs_max)]
    R = float(INPUT_ABS_MAX) if road_abs_max is None else min(float(INPUT_ABS_MAX),
                                                               math.ceil(abs(road_abs_max) / design.input_lsb[-1]))
    n = design.n_eta
    if n:
        Aq, Bq = quantised_filter(design.filter_rows)
        f = design.eta_frac_bits
        As = np.array([[design.Ad[i, j] * 2.0 ** (f[i] - f[j]) for j in range(n)] for i in range(n)])
        Bs = np.array([[design.Bd[i, 0] * 2.0 ** f[i]] for i in range(n)])
        Abig = np.block([[Aq, np.zeros((n, n))], [np.zeros((n, n)), As]])
        Bbig = np.vstack([Bq, Bs])
        Cbig = np.hstack([np.eye(n), -np.eye(n)])
        l1_diff = l1_impulse(Abig, Bbig, Cbig)[:, 0]
        E = np.minimum(np.asarray(design.eta_bound, float),
                       R * np.asarray(design.eta_l1_input) + 0.5 * np.asarray(design.eta_l1_noise))
        d_eta = R * l1_diff + 0.5 * np.asarray(design.eta_l1_noise)
    sat = (design.umax - design.umax_raw * design.force_lsb) / design.force_lsb
    out = []
    for row in design.gain_rows:
        q = row.quantisation_error
        b = 0.5 + sum(q[j] * X[j] for j in range(8)) + sat
        if n:
            b += sum(q[8 + k] * E[k] + abs(row.ideal[8 + k]) * d_eta[k] for k in range(n))
        out.append(b * design.force_lsb * (1.0 + 1e-9))
    return np.asarray(out)
