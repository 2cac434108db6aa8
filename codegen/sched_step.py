"""The speed-scheduled controller's integer step, in exact Python integers: the segment and Q16 weight of a raw
speed (:func:`schedule_weight`), the interpolated coefficients (:func:`coefficients_at`), one step
(:func:`scheduled_step`, the one copy the replica and the proofs run), its numpy batch form
(:class:`BatchScheduledStep`, bit-identical to it) and the worst-case filter run (:func:`eta_bound_check`).

The rule and its proofs are in :mod:`codegen.schedule` (which also holds :class:`~codegen.schedule.ScheduledDesign`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from operator import mul
from typing import Any

import numpy as np

from codegen.fixedpoint import INT32_MAX, RoundingRule, round_shift
from codegen.schedule import RECIP_SHIFT, W_BITS, W_ONE, ScheduledDesign

__all__ = ["schedule_weight", "coefficients_at", "scheduled_step", "BatchScheduledStep", "eta_bound_check"]


def schedule_weight(design: ScheduledDesign, speed_raw: int) -> tuple[int, int]:
    """``(segment, W)`` of raw speed ``speed_raw``: the rule of the module docstring (the C's
    ``suspension_sched_weight``), ``W`` in ``[0, 2^16]``.

    Examples
    --------
    The 20/45/90 km/h grid of the tests: below, between and above the grid.

    >>> class G: speed_raw = (2000, 4500, 9000); recip = (round(2**32 / 2500), round(2**32 / 4500))
    >>> [schedule_weight(G, v) for v in (0, 2000, 3250, 4500, 9000, 65535)]
    [(0, 0), (0, 0), (0, 32768), (1, 0), (1, 65536), (1, 65536)]
    """
    g = design.speed_raw
    n = len(g)
    if speed_raw <= g[0]:
        return 0, 0
    if speed_raw >= g[n - 1]:
        return n - 2, W_ONE
    i = 0
    while speed_raw >= g[i + 1]:
        i += 1
    w = ((speed_raw - g[i]) * design.recip[i]) >> RECIP_SHIFT
    return i, (w if w < W_ONE else W_ONE)


def _interp(c0: int, c1: int, w: int) -> int:
    return c0 + round_shift((c1 - c0) * w, W_BITS) if w else c0


def coefficients_at(design: ScheduledDesign, speed_raw: int
                    ) -> tuple[tuple[tuple[int, ...], ...], tuple[tuple[int, ...], ...]]:
    """The integer gain rows (2 x 10) and filter rows (2 x 3) at raw speed ``speed_raw`` (the C's
    ``suspension_sched_coefficients``)."""
    i, w = schedule_weight(design, speed_raw)
    g0, g1 = design.gain_coeffs[i], design.gain_coeffs[i + 1]
    f0, f1 = design.filter_coeffs[i], design.filter_coeffs[i + 1]
    gain = tuple(tuple(_interp(a, b, w) for a, b in zip(r0, r1)) for r0, r1 in zip(g0, g1))
    filt = tuple(tuple(_interp(a, b, w) for a, b in zip(r0, r1)) for r0, r1 in zip(f0, f1))
    return gain, filt


def scheduled_step(design: ScheduledDesign, eta: Sequence[int], inputs: Sequence[int], speed_raw: int,
                   rounding: RoundingRule = round_shift
                   ) -> tuple[tuple[int, int], tuple[int, int], tuple[int, ...]]:
    """One ACTIVE step in exact Python integers, as the generated C ``suspension_sched_step`` computes it.

    Parameters
    ----------
    eta : sequence of 2 int
        ``eta[k]``.
    inputs : sequence of 9 int
        the raw int32 sensor values (``input_signals`` order).
    speed_raw : int
        the raw VehicleSpeed (uint16).
    rounding : callable, optional
        the rounding rule of the dot products (default the C's); the interpolation always uses the C's.

    Returns
    -------
    (u_unsat, u_sat, eta_next)
        as :func:`codegen.fxstep.reference_step` (``eta_next`` clamped to ``+-eta_bound``).

    Raises
    ------
    ValueError
        inputs or eta of the wrong length, a speed outside uint16.
    """
    if len(inputs) != design.n_in or len(eta) != design.n_eta:
        raise ValueError(f"expected {design.n_in} inputs and {design.n_eta} filter states")
    if not 0 <= speed_raw <= design.speed_raw_max:
        raise ValueError(f"speed_raw = {speed_raw!r}: expected 0 .. {design.speed_raw_max}")
    (g0, g1), frows = coefficients_at(design, speed_raw)
    xe = (*inputs[:8], *eta)
    s0, s1 = design.gain_shift
    u0 = rounding(sum(map(mul, g0, xe)), s0)
    u1 = rounding(sum(map(mul, g1, xe)), s1)
    er = (*eta, inputs[design.road_index])
    nxt = []
    for r, s, b in zip(frows, design.filter_shift, design.eta_bound):
        e = rounding(sum(map(mul, r, er)), s)
        nxt.append(-b if e < -b else (b if e > b else e))
    umax = design.umax_raw
    return (u0, u1), (-umax if u0 < -umax else (umax if u0 > umax else u0),
                      -umax if u1 < -umax else (umax if u1 > umax else u1)), tuple(nxt)


def _round_shift_array(acc: np.ndarray, s: Any) -> np.ndarray:
    s = np.asarray(s, dtype=np.int64)
    half = np.left_shift(np.int64(1), s - 1)
    mag = (np.abs(acc) + half) >> s
    return np.where(acc < 0, -mag, mag)


class BatchScheduledStep:
    """:func:`scheduled_step` vectorised over ``n`` independent runs (numpy int64, bit-exact with it: every
    product and partial sum is bounded as in the C).

    Examples
    --------
    >>> import doctest  # the tests check it against scheduled_step on 10^5 vectors
    """

    def __init__(self, design: ScheduledDesign) -> None:
        self.design = design
        self._grid = np.asarray(design.speed_raw, dtype=np.int64)
        self._recip = np.asarray(design.recip, dtype=np.int64)
        self._g = np.asarray(design.gain_coeffs, dtype=np.int64)       # (p, 2, 10)
        self._f = np.asarray(design.filter_coeffs, dtype=np.int64)     # (p, 2, 3)
        self._gs = np.asarray(design.gain_shift, dtype=np.int64)
        self._fs = np.asarray(design.filter_shift, dtype=np.int64)
        self._eb = np.asarray(design.eta_bound, dtype=np.int64)

    def weights(self, speed_raw: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(segment, W)`` of each raw speed (:func:`schedule_weight`)."""
        v = np.asarray(speed_raw, dtype=np.int64)
        g = self._grid
        seg = np.clip(np.searchsorted(g, v, side="right") - 1, 0, len(g) - 2)
        w = np.minimum(((v - g[seg]) * self._recip[seg]) >> RECIP_SHIFT, W_ONE)
        w = np.where(v <= g[0], 0, np.where(v >= g[-1], W_ONE, w))
        seg = np.where(v >= g[-1], len(g) - 2, seg)
        return seg, w

    def coefficients(self, speed_raw: Any) -> tuple[np.ndarray, np.ndarray]:
        """The gain (n, 2, 10) and filter (n, 2, 3) coefficients of each raw speed."""
        seg, w = self.weights(speed_raw)
        out = []
        for tab in (self._g, self._f):
            c0, c1 = tab[seg], tab[seg + 1]
            out.append(c0 + _round_shift_array((c1 - c0) * w[:, None, None], W_BITS))
        return out[0], out[1]

    def __call__(self, eta: np.ndarray, inputs: Any, speed_raw: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One ACTIVE step of every run: ``eta`` (n, 2), ``inputs`` (n, 9), ``speed_raw`` (n,) ->
        ``(u_unsat, u_sat, eta_next)`` as :func:`scheduled_step`, one row per run."""
        x = np.asarray(inputs).astype(np.int64, copy=False)
        eta = np.asarray(eta, dtype=np.int64)
        g, f = self.coefficients(speed_raw)
        xe = np.concatenate([x[:, :8], eta], axis=1)
        u = _round_shift_array(np.einsum("nrj,nj->nr", g, xe), self._gs)
        er = np.concatenate([eta, x[:, 8:9]], axis=1)
        e = np.clip(_round_shift_array(np.einsum("nrj,nj->nr", f, er), self._fs), -self._eb, self._eb)
        umax = self.design.umax_raw
        return u, np.clip(u, -umax, umax), e


# ---- the design --------------------------------------------------------------------------------------


def eta_bound_check(design: ScheduledDesign, speed_raw: int, steps: int | None = None) -> tuple[int, ...]:
    """The largest ``|eta_i|`` the integer filter reaches at the constant raw speed ``speed_raw`` under the
    worst-case sign sequence ``RoadVelF = +-2^31`` for each component (the sign of the impulse response,
    reversed), run by :func:`scheduled_step` itself -- to set beside :attr:`ScheduledDesign.eta_bound`."""
    _, frows = coefficients_at(design, speed_raw)
    n = design.n_eta
    Aq = np.array([[frows[i][j] / 2.0 ** design.filter_shift[i] for j in range(n)] for i in range(n)])
    Bq = np.array([frows[i][n] / 2.0 ** design.filter_shift[i] for i in range(n)])
    if steps is None:
        rho = float(np.max(np.abs(np.linalg.eigvals(Aq))))
        steps = int(min(200_000, max(100, math.ceil(40.0 / max(1e-12, -math.log(rho))))))
    h = np.zeros((steps, n))
    P = Bq.copy()
    for k in range(steps):
        h[k] = P
        P = Aq @ P
    reached = []
    for i in range(n):
        eta: tuple[int, ...] = (0,) * n
        peak = 0
        for m in range(steps):
            r = INT32_MAX if h[steps - 1 - m, i] >= 0 else -INT32_MAX - 1
            _, _, eta = scheduled_step(design, eta, [0] * 8 + [r], speed_raw)
            peak = max(peak, abs(eta[i]))
        reached.append(peak)
    return tuple(reached)
