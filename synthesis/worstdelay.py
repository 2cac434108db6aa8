"""A lower bound of the time-varying-delay L2 gain: an adversarial delay signal and input, simulated exactly.

The certified ``gamma`` of :mod:`synthesis.channel` is an **upper** bound of the continuous-time L2 gain
``w -> z1`` of the loop ``dxg = Ag xg + Bg1 w + Bg2 K xg(t - tau(t))`` over every ``tau(t)`` in ``[h1, h2]``.
This module computes a **lower** bound of the same quantity, independently of the LMI code, by exhibiting one
admissible delay signal and one input:

* **Exact simulation.**  With the input held over steps of ``dt`` and the command ``u(t) = K xg(t_j)`` taken
  from the sample ``j = k - d_k`` on ``[t_k, t_k + dt)``, the loop *is* the continuous loop with the delay
  ``tau(t) = d_k dt + (t - t_k)`` in ``[d_k dt, (d_k + 1) dt)``, so any ``d_k`` in ``[h1/dt, h2/dt - 1]`` is
  admissible.  The state is propagated exactly (matrix exponential of the zero-order hold) and the output
  energy ``int z1'z1 dt`` over each step is integrated exactly (Van Loan), so the ratio
  ``sqrt(int z1'z1 / int w'w)`` of one run from rest is a lower bound of the L2 gain for that mass (up to
  floating point; no discretisation error).
* **Adversarial search.**  For a fixed delay sequence, power iteration with the exact adjoint gives the worst
  input on the horizon (the operator norm).  For a fixed input, the output energy is a convex quadratic in
  the choice made at each single step (the loop is affine in it), so the choice that its linearisation
  favours is a candidate ascent move; the moves with the largest linearised gain are applied and kept only
  when the energy rises.  The search alternates the two.

Uses: the soundness test of the channel LMI against the strongest admissible delay it can find
(``tests/test_synthesis_bounds.py``) and the frontier's lower side (``benchmarks/bench_ride.py --bounds``,
``synthesis/METHODS.md``): a gain whose lower bound exceeds a target can be certified below it by no method.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from vehicle.halfcar import PreviewModel

__all__ = ["WorstDelayResult", "DelayLoop", "worst_delay_gain"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class WorstDelayResult:
    """Outcome of :func:`worst_delay_gain`.

    ``gain`` is the lower bound (the simulated ratio of the best run); ``constant_gain`` the same horizon's
    best ratio with the delay held at one value (``d`` of the start), for comparison.  ``delays_s`` is the
    delay sequence of the best run (``d_k dt``, the sawtooth within a step omitted) and ``w`` its input
    (unit energy), so that the run can be replayed."""

    gain: float
    constant_gain: float
    dt_s: float
    horizon_s: float
    tau_range_s: tuple[float, float]
    iterations: int
    n_switches: int
    time_s: float
    delays_s: np.ndarray
    w: np.ndarray


class DelayLoop:
    """The sampled-exact loop of one vertex model: ``x+ = Ad x + Bu u_k + Bw w_k``, ``u_k = K x_{k - d_k}``
    (zero before the start), with the output factor ``Z_k = Lx x_k + Lu u_k + Lw w_k`` such that
    ``sum |Z_k|^2 = int z1' z1 dt`` exactly."""

    def __init__(self, model: PreviewModel, K: np.ndarray, dt: float):
        n, m, nw = model.n, model.Bg2.shape[1], model.Bg1.shape[1]
        if nw != 1:
            raise ValueError(f"the preview model has {nw} disturbance inputs: expected 1")
        self.K, self.dt, self.n, self.m = np.asarray(K, float), float(dt), n, m
        s = n + m + 1
        F = np.zeros((s, s))
        F[:n, :n], F[:n, n:n + m], F[:n, n + m:] = model.Ag, model.Bg2, model.Bg1
        Cz = np.hstack([model.C1, model.D1, np.zeros((model.C1.shape[0], 1))])
        VL = np.zeros((2 * s, 2 * s))
        VL[:s, :s], VL[:s, s:], VL[s:, s:] = -F.T, Cz.T @ Cz, F
        E = expm(VL * dt)
        Phi = E[s:, s:]
        Q = Phi.T @ E[:s, s:]                            # Van Loan: int_0^dt e^{F't} Cz'Cz e^{Ft} dt
        Q = 0.5 * (Q + Q.T)
        lam, U = np.linalg.eigh(Q)
        keep = lam > lam.max() * 1e-14
        L = (U[:, keep] * np.sqrt(lam[keep])).T           # L'L = Q (rank-revealing)
        self.Ad, self.Bu, self.Bw = Phi[:n, :n], Phi[:n, n:n + m], Phi[:n, n + m]
        self.Lx, self.Lu, self.Lw = L[:, :n], L[:, n:n + m], L[:, n + m]

    def forward(self, w: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Output factors ``Z`` (N, r) and commands ``V = K x`` (N, m) for the input ``w`` (N,) (held values)
        and the delay sequence ``d`` (N,) in steps."""
        N = len(w)
        Ad, Bu, Bw, Lx, Lu, Lw, K = self.Ad, self.Bu, self.Bw, self.Lx, self.Lu, self.Lw, self.K
        x = np.zeros(self.n)
        V = np.zeros((N, self.m))
        Z = np.zeros((N, Lx.shape[0]))
        zero = np.zeros(self.m)
        for k in range(N):
            V[k] = K @ x
            j = k - d[k]
            u = V[j] if j >= 0 else zero
            Z[k] = Lx @ x + Lu @ u + Lw * w[k]
            x = Ad @ x + Bu @ u + Bw * w[k]
        return Z, V

    def adjoint(self, Zb: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The adjoint of :meth:`forward` (input part) applied to ``Zb``: ``(w_bar (N,), u_bar (N, m))``,
        ``u_bar_k`` the sensitivity of ``<Zb, Z>`` to the command applied at step ``k``."""
        N = len(Zb)
        Ad, Bu, Bw, Lx, Lu, Lw, K = self.Ad, self.Bu, self.Bw, self.Lx, self.Lu, self.Lw, self.K
        acc = np.zeros((N, self.m))
        xb = np.zeros(self.n)
        wb = np.zeros(N)
        ub_all = np.zeros((N, self.m))
        for k in range(N - 1, -1, -1):
            wb[k] = Bw @ xb + Lw @ Zb[k]
            ub = Bu.T @ xb + Lu.T @ Zb[k]
            ub_all[k] = ub
            j = k - d[k]
            if j >= 0:
                acc[j] += ub
            xb = Ad.T @ xb + Lx.T @ Zb[k] + K.T @ acc[k]
        return wb, ub_all

    def energy(self, w: np.ndarray, d: np.ndarray) -> float:
        """``int z1'z1 dt`` of the run."""
        return float(np.sum(self.forward(w, d)[0] ** 2))


def _power(loop: DelayLoop, w: np.ndarray, d: np.ndarray, iters: int) -> np.ndarray:
    for _ in range(iters):
        Z, _ = loop.forward(w, d)
        w, _ = loop.adjoint(Z, d)
        nw = np.linalg.norm(w)
        if nw == 0.0:
            break
        w = w / nw
    return w


def worst_delay_gain(model: PreviewModel, K: np.ndarray, tau_range: tuple[float, float], *, horizon_s: float = 1.5,
                     dt: float = 2.5e-4, iterations: int = 40, power_iters: int = 3, start_power_iters: int = 30,
                     move_fraction: float = 0.3, seed: int = 0) -> WorstDelayResult:
    """A lower bound of the L2 gain ``w -> z1`` of ``u(t) = K xg(t - tau(t))`` over ``tau(t)`` in
    ``tau_range`` (module docstring): the best simulated ratio found by the adversarial search.

    Parameters
    ----------
    model
        one vertex of the design model (:func:`synthesis.polytope.model_at`).
    K
        physical gain (m x n).
    tau_range
        ``(h1, h2)`` in seconds; the delays tried are ``d dt`` with ``d`` in ``[h1/dt, h2/dt - 1]`` (so that
        the sawtooth within a step stays below ``h2``).
    horizon_s, dt
        horizon and step of the runs (the input is held over a step).
    iterations
        outer iterations (input refinement, then one delay move).
    power_iters, start_power_iters
        power iterations per outer iteration and for the constant-delay start.
    move_fraction
        fraction of the steps changed by a move (the most promising ones); a rejected move is retried on
        the top 3 %.
    seed
        of the random start input.

    Returns
    -------
    WorstDelayResult
    """
    h1, h2 = (float(t) for t in tau_range)
    if not 0.0 <= h1 <= h2:
        raise ValueError(f"tau_range = {tau_range!r}: expected 0 <= tau_min <= tau_max")
    d1 = int(math.ceil(h1 / dt - 1e-9))
    d2 = int(math.floor(h2 / dt + 1e-9)) - 1
    if d2 < d1:
        raise ValueError(f"dt = {dt!r} s: too coarse for the delay range {tau_range!r} (needs dt <= tau_max - tau_min "
                         "or a range of at least one step)")
    t0 = time.perf_counter()
    loop = DelayLoop(model, K, dt)
    N = int(round(horizon_s / dt))
    choices = np.arange(d1, d2 + 1)
    rng = np.random.default_rng(seed)
    # start: the better of the two end delays, held
    best_const, d, w = -1.0, None, None
    for dc in (d1, d2):
        dd = np.full(N, dc)
        w0 = rng.standard_normal(N)
        ww = _power(loop, w0 / np.linalg.norm(w0), dd, max(start_power_iters, 1))
        e = loop.energy(ww, dd)
        if e > best_const:
            best_const, d, w = e, dd, ww
    assert d is not None and w is not None   # energies are >= 0 > best_const's start
    best = (best_const, d.copy(), w.copy())
    k = np.arange(N)[:, None]
    jj = k - choices[None, :]
    valid = (jj >= 0)[..., None]
    jj = np.maximum(jj, 0)
    for _ in range(iterations):
        w = _power(loop, w, d, power_iters)
        Z, V = loop.forward(w, d)
        e = float(np.sum(Z ** 2))
        if e > best[0]:
            best = (e, d.copy(), w.copy())
        _, ub = loop.adjoint(Z, d)
        score = np.einsum("kcm,km->kc", np.where(valid, V[jj], 0.0), ub)   # linearised energy / 2 per choice
        cur = score[np.arange(N), d - d1]
        pick = np.argmax(score, axis=1)
        lift = score[np.arange(N), pick] - cur
        for frac in (move_fraction, 0.03):
            mask = lift >= max(float(np.quantile(lift, 1.0 - frac)), 1e-300)
            dn = d.copy()
            dn[mask] = choices[pick[mask]]
            en = loop.energy(w, dn)
            if en > e:
                d = dn
                break
    w = _power(loop, w, d, power_iters)
    e = loop.energy(w, d)
    if e > best[0]:
        best = (e, d.copy(), w.copy())
    # every input is scaled to sum w_k^2 = 1, so int w'w dt = dt
    gain = math.sqrt(best[0] / dt)
    const = math.sqrt(best_const / dt)
    log.info("worst delay: gain >= %.5g (held delay %.5g) over %.3g s, %d iterations, %.1f s", gain, const, horizon_s,
             iterations, time.perf_counter() - t0)
    return WorstDelayResult(gain=gain, constant_gain=const, dt_s=dt, horizon_s=horizon_s, tau_range_s=(h1, h2),
                            iterations=iterations, n_switches=int(np.sum(np.diff(best[1]) != 0)),
                            time_s=time.perf_counter() - t0, delays_s=best[1] * dt, w=best[2])
