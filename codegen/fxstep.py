"""The controller step in exact integers, as the generated C computes it: the one Python copy.

:func:`reference_step` is one ACTIVE step of the fixed-point law of a
:class:`~codegen.fixedpoint.FixedPointDesign` (each force row one exact sum, one rounding shift, then the
saturation; then the next preview-filter state), written to mirror ``suspension_ctrl.c``;
:class:`BatchStep` is the same arithmetic in numpy int64, vectorised over many independent steps (tested
bit-identical to it); :func:`saturate`, :func:`ramp_to_zero` and their array forms are the C's clamps and
fail-safe ramp.  The firmware replica (:mod:`firmware_model.replica`), the qemu models
(:mod:`firmware_model.vectors`) and the overflow proof of the preview filter (:func:`filter_bound_check`)
all run these; the C stays independent of them (it is what they check).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from operator import mul
from typing import Any

import numpy as np

from codegen.fixedpoint import INT32_MAX, INT32_MIN, FixedPointDesign, RoundingRule, quantised_filter, round_shift

__all__ = ["saturate", "ramp_to_zero", "reference_step", "round_shift_array", "ramp_to_zero_array", "BatchStep",
           "filter_bound_check"]

log = logging.getLogger(__name__)


def saturate(v: int, limit: int) -> int:
    """Clamp to ``[-limit, limit]``."""
    return -limit if v < -limit else (limit if v > limit else v)


def ramp_to_zero(u: int, step: int) -> int:
    """One fail-safe step: move ``u`` towards 0 by ``step``, stopping at 0."""
    if u > step:
        return u - step
    if u < -step:
        return u + step
    return 0


def reference_step(design: FixedPointDesign, eta: Sequence[int], inputs: Sequence[int],
                   rounding: RoundingRule = round_shift
                   ) -> tuple[tuple[int, int], tuple[int, int], tuple[int, ...]]:
    """One ACTIVE step in exact Python integers, exactly as the generated C ``suspension_ctrl_step`` computes it.

    The one scalar copy of the step: the firmware replica (:meth:`firmware_model.replica.Replica.step`, the
    HIL's hot path), :func:`filter_bound_check` and the qemu model call it; :class:`BatchStep` is the same
    step vectorised over runs.  As in the C: each force row is one exact sum over ``[x; eta]``, one
    rounding and the clamp to ``+-umax_raw``; then ``eta[k+1]`` from the *old* ``eta`` and ``RoadVelF``.

    Parameters
    ----------
    eta : sequence of int
        filter state ``eta[k]`` (empty without preview).
    inputs : sequence of int
        the nine raw int32 sensor values (:attr:`FixedPointDesign.input_signals` order), as Python ints
        (a numpy caller passes ``.tolist()``).
    rounding : callable, optional
        the rounding rule of every row (default the C's, :func:`round_shift`); only tests pass another.

    Returns
    -------
    (u_unsat, u_sat, eta_next)
        the rounded forces before and after saturation (force LSB), and ``eta[k+1]``.

    Raises
    ------
    ValueError
        ``inputs`` or ``eta`` of the wrong length.
    """
    if len(inputs) != design.n_in or len(eta) != design.n_eta:
        raise ValueError(f"expected {design.n_in} inputs and {design.n_eta} filter states")
    # each row is QRow.evaluate written out (the HIL's hot path: a method call per row would cost ~10 %)
    xe = (*inputs[:8], *eta)
    g0, g1 = design.gain_rows
    u0 = rounding(sum(map(mul, g0.coeffs, xe)), g0.shift)
    u1 = rounding(sum(map(mul, g1.coeffs, xe)), g1.shift)
    er = (*eta, inputs[design.road_index])
    eta_next = tuple([rounding(sum(map(mul, r.coeffs, er)), r.shift) for r in design.filter_rows])
    umax = design.umax_raw
    s0 = -umax if u0 < -umax else (umax if u0 > umax else u0)      # saturate(), written out likewise
    s1 = -umax if u1 < -umax else (umax if u1 > umax else u1)
    return (u0, u1), (s0, s1), eta_next


def round_shift_array(acc: np.ndarray, s: np.ndarray | int) -> np.ndarray:
    """:func:`round_shift` elementwise on ``int64`` arrays (round half away from zero).

    Only magnitudes are shifted, as in the C; ``|acc| <= 2^63 - 1 - 2^(s-1)`` (the rows' accumulator
    bound) keeps ``|acc| + 2^(s-1)`` inside ``int64``.
    """
    s = np.asarray(s, dtype=np.int64)
    half = np.left_shift(np.int64(1), s - 1)
    mag = (np.abs(acc) + half) >> s
    return np.where(acc < 0, -mag, mag)


def ramp_to_zero_array(u: np.ndarray, step: int) -> np.ndarray:
    """:func:`ramp_to_zero` elementwise on integer arrays."""
    return np.where(u > step, u - step, np.where(u < -step, u + step, 0))


class BatchStep:
    """:func:`reference_step` vectorised over ``n`` independent runs, in numpy ``int64``.

    Bit-exact with :func:`reference_step` (and the C): every product ``C_j in_j`` fits in 62 bits and
    every partial sum is bounded by the row's accumulator bound ``<= 2^63 - 1`` (valid for any int32
    inputs and filter states), so ``int64`` never wraps.  Used by
    :class:`firmware_model.replica.BatchReplica` (which adds the modes) and by the qemu harness's
    sensitivity search (which steps copies with one coefficient changed).

    Parameters
    ----------
    gain_coeffs : array_like of int, shape (2, 8 + n_eta)
        the coefficients of the two force rows (:attr:`FixedPointDesign.gain_rows`), the C's ``k_gain``.
    gain_shift : sequence of 2 int
        their shifts.
    filter_coeffs : array_like of int, shape (n_eta, n_eta + 1)
        the coefficients of the filter rows (:attr:`FixedPointDesign.filter_rows`: ``Ad`` row, then ``Bd``).
    filter_shift : sequence of n_eta int
        their shifts.
    umax_raw : int
        the saturation limit (force LSB).
    road_index : int
        the column of ``RoadVelF`` in the inputs (default 8, the last of the nine).

    Examples
    --------
    >>> from codegen.fixedpoint import design_fixed_point
    >>> d = design_fixed_point(np.full((2, 8), 1000.0), ["x"] * 8, Ts=1e-3, preview_delay=0.224,
    ...                        umax=1500.0, preview=False)
    >>> _, u, _ = BatchStep.from_design(d)(np.zeros((2, 0), np.int64), [[1_000_000] + [0] * 8, [0] * 9])
    >>> u.tolist() == [list(reference_step(d, [], [1_000_000] + [0] * 8)[1]), [0, 0]]
    True
    """

    def __init__(self, gain_coeffs: Any, gain_shift: Sequence[int], filter_coeffs: Any, filter_shift: Sequence[int],
                 umax_raw: int, road_index: int = 8) -> None:
        g = np.asarray(gain_coeffs, dtype=np.int64)
        self.n_eta = ne = g.shape[1] - 8
        f = np.asarray(filter_coeffs, dtype=np.int64).reshape(ne, ne + 1)
        self._kx = g[:, :8].T.copy()                                # (8, 2)
        self._ke = g[:, 8:].T.copy()                                # (ne, 2)
        self._ks = np.asarray(gain_shift, dtype=np.int64)
        self._ad = f[:, :ne].T.copy()                               # (ne, ne)
        self._bd = f[:, ne].copy()                                  # (ne,)
        self._es = np.asarray(filter_shift, dtype=np.int64)
        self.umax_raw = int(umax_raw)
        self.road_index = int(road_index)

    @classmethod
    def from_design(cls, design: FixedPointDesign) -> BatchStep:
        """The step of ``design`` (its rows' coefficients and shifts, as the C header holds them)."""
        ne = design.n_eta
        return cls([row.coeffs for row in design.gain_rows], [row.shift for row in design.gain_rows],
                   np.array([row.coeffs for row in design.filter_rows], dtype=np.int64).reshape(ne, ne + 1),
                   [row.shift for row in design.filter_rows], design.umax_raw, design.road_index)

    def __call__(self, eta: np.ndarray, inputs: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One ACTIVE step of every run.

        Parameters
        ----------
        eta : ndarray (n, n_eta) int64
            the filter states ``eta[k]``.
        inputs : array_like (n, 9)
            the raw int32 sensor integers of each run.

        Returns
        -------
        (u_unsat, u_sat, eta_next) : ndarrays (n, 2), (n, 2), (n, n_eta) int64
            as :func:`reference_step`, one row per run.
        """
        x = np.asarray(inputs).astype(np.int64, copy=False)
        acc = x[:, :8] @ self._kx
        if self.n_eta:
            acc += eta @ self._ke
            r = self.road_index
            eta_next = round_shift_array(eta @ self._ad + x[:, r:r + 1] * self._bd, self._es)
        else:
            eta_next = np.zeros((x.shape[0], 0), dtype=np.int64)
        u = round_shift_array(acc, self._ks)
        return u, np.clip(u, -self.umax_raw, self.umax_raw), eta_next


def filter_bound_check(design: FixedPointDesign, steps: int | None = None) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Drive the integer filter with the worst-case sign sequence for each eta_i and return the
    magnitudes reached next to :attr:`FixedPointDesign.eta_bound`.

    For component ``i`` and horizon ``N`` the input ``r[m] = +-2^31`` (``2^31 - 1`` or ``-2^31``) with the
    sign of ``h_i[N-1-m]`` (``h`` the quantised filter's impulse response) maximises ``|eta_i[N]|``; the
    filter is run by :func:`reference_step` itself (the states at 0), so the bound is checked on the step
    that the C and the replica compute.

    Returns
    -------
    (reached, bound)
    """
    if not design.preview:
        return (), ()
    Aq, Bq = quantised_filter(design.filter_rows)
    if steps is None:
        rho = float(np.max(np.abs(np.linalg.eigvals(Aq))))
        steps = int(min(200_000, max(100, math.ceil(40.0 / max(1e-12, -math.log(rho))))))
    h = np.zeros((steps, design.n_eta))
    P = Bq[:, 0].copy()
    for k in range(steps):
        h[k] = P
        P = Aq @ P
    reached = []
    for i in range(design.n_eta):
        eta: tuple[int, ...] = (0,) * design.n_eta
        peak = 0
        for m in range(steps):
            r = INT32_MAX if h[steps - 1 - m, i] >= 0 else INT32_MIN
            _, _, eta = reference_step(design, eta, [0] * 8 + [r])   # the states at 0: the filter alone
            peak = max(peak, abs(eta[i]))
        reached.append(peak)
    return tuple(reached), design.eta_bound
