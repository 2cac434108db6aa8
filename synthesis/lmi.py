"""Theorem 1 / 2 of Pang et al. (2019) as linear matrix inequalities, in cvxpy.

The published LMIs (eq. 18-22) are written for a Lyapunov-Krasovskii functional with common
``P, Q1, Q2, S1, S2`` and vertex-dependent free-weighting matrices ``X_i, Y_i, M_i``; the congruence
with ``Pbar = P^-1`` and the bound ``-Pbar S Pbar <= Sbar - 2 Pbar`` make them linear in
``Pbar, Qbar, Sbar, Kbar = K Pbar`` and the slack.  Every Lyapunov variable is scaled by
``1/gamma^2`` so that ``g = gamma_inf^2`` enters linearly (``-g I`` in the z1 block, ``-I`` in the w
block) and Theorem 2 is one SDP: ``min g``.

The generalised-H2 (energy-to-peak) condition of eq. 20 is imposed **row by row** on every
constraint output, the actuator rows ``u_j/umax = k_j x(t - tau)`` included (the paper's eq. 20
drops ``D2 K`` and so never bounds the force): with ``x' P x <= ||w||_2^2 <= wbar^2`` along every
trajectory, ``|z2_j| <= 1`` holds if ``[[Pbar, (c_j Pbar + d_j Kbar)'], [., 1/wbar^2]] >= 0``.

The block assembly below is written once for both back ends: with cvxpy expressions it builds the
problem, with numpy arrays it recomputes every LMI from the returned variables so that feasibility is
checked by ``numpy.linalg.eigvalsh``, not taken from the solver.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vehicle.halfcar import PreviewModel

__all__ = [
    "Scaling", "scale_model", "default_scaling", "DelayLmiVars", "delay_lmis", "brl_lmis",
    "gh2_rows", "LmiBlock", "free_weighting_x", "cvx_constraints", "numpy_margins", "np_block",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Scaling:
    """Change of coordinates ``xg = T xt``, ``u = Du ut``, time ``t = t0 t'`` (leaves gamma unchanged).

    ``T`` is any invertible n x n matrix (a diagonal of typical magnitudes, or a factor of a nominal
    Lyapunov matrix so that the LMI variables are near the identity at the optimum); ``Du`` is a
    vector.  In scaled time the delays are ``tau/t0`` and the road-velocity energy is ``||w||^2/t0``.
    """

    T: np.ndarray
    Du: np.ndarray
    t0: float = 1.0

    @property
    def Tinv(self) -> np.ndarray:
        return np.linalg.inv(self.T)

    def gain_from_scaled(self, Kt: np.ndarray) -> np.ndarray:
        """``K = Du Kt T^-1`` so that ``u = K xg``."""
        return (self.Du[:, None] * Kt) @ self.Tinv

    def gain_to_scaled(self, K: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`gain_from_scaled`."""
        return (K / self.Du[:, None]) @ self.T


def scale_model(m: PreviewModel, s: Scaling) -> PreviewModel:
    """The model in scaled coordinates."""
    T, Ti, Du, t0 = s.T, s.Tinv, s.Du, s.t0
    return PreviewModel(
        m.ms, t0 * (Ti @ m.Ag @ T), t0 * (Ti @ m.Bg1), t0 * (Ti @ m.Bg2) * Du[None, :],
        m.C1 @ T, m.D1 * Du[None, :], m.C2 @ T, m.D2 * Du[None, :], m.preview)


def default_scaling(models: list[PreviewModel], umax: float) -> Scaling:
    """States scaled to the RMS they reach under unit white road velocity (controllability Gramian of
    the open loop at the mid vertex), inputs scaled by ``umax``."""
    import scipy.linalg as sla

    m = models[len(models) // 2]
    Wc = sla.solve_continuous_lyapunov(m.Ag, -m.Bg1 @ m.Bg1.T)
    T = np.sqrt(np.clip(np.diag(Wc), 1e-30, None))
    return Scaling(T=np.diag(T), Du=np.full(m.Bg2.shape[1], float(umax)))


@dataclass
class LmiBlock:
    """One named matrix inequality ``sign * M >= margin`` (sign -1: negative definite)."""

    name: str
    matrix: Any
    sign: int  # -1: M < 0 required, +1: M > 0 required


def cvx_constraints(blocks, margin: float) -> list:
    """cvxpy constraints ``sym(M) <= -margin I`` (sign < 0) or ``>= margin I`` for each :class:`LmiBlock`."""
    cons = []
    for b in blocks:
        Mx = (b.matrix + b.matrix.T) / 2
        eye = np.eye(Mx.shape[0])
        cons.append(Mx << -margin * eye if b.sign < 0 else Mx >> margin * eye)
    return cons


def np_block(rows) -> np.ndarray:
    """``numpy.block`` of float arrays: the numeric ``bmat`` with which every LMI is assembled for its re-check."""
    return np.block([[np.asarray(b, dtype=float) for b in r] for r in rows])


def numpy_margins(blocks) -> dict[str, float]:
    """Each numeric :class:`LmiBlock` recomputed by ``numpy.linalg.eigvalsh``: the largest eigenvalue of
    ``sign * -sym(M)`` (negative means the block holds strictly)."""
    out = {}
    for b in blocks:
        M = np.asarray(b.matrix, dtype=float)
        e = np.linalg.eigvalsh((M + M.T) / 2)
        out[b.name] = float(e.max()) if b.sign < 0 else float(-e.min())
    return out


@dataclass
class DelayLmiVars:
    """Decision variables of Theorem 1 (barred, scaled by 1/gamma^2), as cvxpy Variables or arrays."""

    P: Any
    Q1: Any
    Q2: Any
    S1: Any
    S2: Any
    K: Any
    X: list = field(default_factory=list)
    Y: list = field(default_factory=list)
    M: list = field(default_factory=list)
    g: Any = None


def _sel(N: int, n: int, k: int, nw: int) -> np.ndarray:
    """Selector E_k (N x n or N x nw) picking block k of xi = [x, x(t-tmin), x(t-tmax), x(t-tau), w]."""
    size = nw if k == 4 else n
    E = np.zeros((N, size))
    E[k * n:k * n + size, :] = np.eye(size)
    return E


def _pi_bar(m: PreviewModel, v: DelayLmiVars, i: int, w_coef: float = 1.0) -> tuple[Any, Any]:
    """Pi-bar of eq. 21 for vertex i (system matrices and slack of vertex i); returns (Pi, WAg)."""
    n, nw = m.n, m.Bg1.shape[1]
    N = 4 * n + nw
    E = [_sel(N, n, k, nw) for k in range(5)]
    WAg = m.Ag @ v.P @ E[0].T + m.Bg2 @ v.K @ E[3].T + m.Bg1 @ E[4].T
    S = (E[0] @ WAg + v.X[i] @ (E[0] - E[1]).T + v.Y[i] @ (E[1] - E[3]).T
         + v.M[i] @ (E[3] - E[2]).T)
    Pi = (S + S.T + E[0] @ v.Q1 @ E[0].T + E[1] @ (v.Q2 - v.Q1) @ E[1].T - E[2] @ v.Q2 @ E[2].T
          - w_coef * (E[4] @ E[4].T))
    return Pi, WAg


def delay_lmis(models: list[PreviewModel], v: DelayLmiVars, tau_min: float, tau_max: float,
               bmat: Callable, zeros: Callable, eye: Callable, *, cross: bool = True,
               form: str = "published") -> list[LmiBlock]:
    """The LMIs of eq. 21 (every vertex i, zeta in {Y, M}) and eq. 22 (vertex pairs i < j).

    ``bmat``/``zeros``/``eye`` select the back end (``cp.bmat`` or ``np.block``).

    ``form="reduced"`` is the same feasible set in (P, Q, S, K, Y, M, g), with two exact
    simplifications (both need ``tau_min > 0``):

    * ``X_i`` enters eq. 21 only through ``sym{X_i (e1 - e2)'}`` and the column ``sqrt(tau_min) X_i``
      against the block ``D = S1 - 2P``.  For ``D < 0`` the Schur complement
      ``F0 + sym{X v'} - tau X D^-1 X'`` is minimised by ``X* = v D / tau`` (the same for every
      vertex and for both zeta), leaving ``F0 + v D v' / tau``.  So the X column is dropped, the term
      ``(e1-e2) D (e1-e2)' / tau_min`` added, and ``D < 0`` imposed on its own;
      :func:`free_weighting_x` returns ``X*`` to rebuild the published LMIs for verification.
    * eq. 22 for the pair (i, j) is term by term the sum of eq. 21 for i and for j (every block is
      affine in the vertex's system matrices or in its slack), so it is implied and left out.
    """
    n = models[0].n
    nw = models[0].Bg1.shape[1]
    N = 4 * n + nw
    nz = models[0].C1.shape[0]
    E = [_sel(N, n, k, nw) for k in range(5)]
    a, c = math.sqrt(tau_min), math.sqrt(tau_max - tau_min)
    reduced = form == "reduced"
    if form not in ("published", "reduced"):
        raise ValueError(f"form = {form!r}: expected 'published' or 'reduced'")
    if reduced and not tau_min > 0:
        raise ValueError(f"tau_min = {tau_min!r}: the reduced form needs tau_min > 0")
    if reduced:
        v = DelayLmiVars(P=v.P, Q1=v.Q1, Q2=v.Q2, S1=v.S1, S2=v.S2, K=v.K,
                         X=[zeros((N, n)) for _ in models], Y=v.Y, M=v.M, g=v.g)
        cross = False
    parts = []
    for i, m in enumerate(models):
        Pi, WAg = _pi_bar(m, v, i)
        if reduced:
            e12 = E[0] - E[1]
            Pi = Pi + (1.0 / tau_min) * (e12 @ (v.S1 - 2 * v.P) @ e12.T)
        Wz1 = m.C1 @ v.P @ E[0].T + m.D1 @ v.K @ E[3].T
        parts.append((Pi, WAg, Wz1, v.X[i], v.Y[i], v.M[i]))

    def block(Pi, WAg, Wz1, Xs, Zs, k):
        # k: multiplicity (1 for eq. 21, 2 for eq. 22)
        Znn, ZN2 = zeros((n, n)), zeros((n, 2 * n))
        if reduced:
            return bmat([
                [Pi, c * Zs, WAg.T @ np.hstack([a * np.eye(n), c * np.eye(n)]), Wz1.T],
                [c * Zs.T, k * (v.S2 - 2 * v.P), ZN2, zeros((n, nz))],
                [np.vstack([a * np.eye(n), c * np.eye(n)]) @ WAg, ZN2.T,
                 -k * bmat([[v.S1, Znn], [Znn, v.S2]]), zeros((2 * n, nz))],
                [Wz1, zeros((nz, n)), zeros((nz, 2 * n)), -k * v.g * eye(nz)],
            ])
        return bmat([
            [Pi, a * Xs, c * Zs, WAg.T @ np.hstack([a * np.eye(n), c * np.eye(n)]), Wz1.T],
            [a * Xs.T, k * (v.S1 - 2 * v.P), Znn, ZN2, zeros((n, nz))],
            [c * Zs.T, Znn, k * (v.S2 - 2 * v.P), ZN2, zeros((n, nz))],
            [np.vstack([a * np.eye(n), c * np.eye(n)]) @ WAg, ZN2.T, ZN2.T,
             -k * bmat([[v.S1, Znn], [Znn, v.S2]]), zeros((2 * n, nz))],
            [Wz1, zeros((nz, n)), zeros((nz, n)), zeros((nz, 2 * n)), -k * v.g * eye(nz)],
        ])

    out = []
    for i, (Pi, WAg, Wz1, X, Y, M) in enumerate(parts):
        for zname, Z in (("Y", Y), ("M", M)):
            out.append(LmiBlock(f"eq21[vertex {i + 1}, zeta={zname}]", block(Pi, WAg, Wz1, X, Z, 1), -1))
    if reduced:
        out.append(LmiBlock("S1 - 2P (eliminated X column)", v.S1 - 2 * v.P, -1))
    if cross:
        for i in range(len(parts)):
            for j in range(i + 1, len(parts)):
                Pi_i, WAg_i, Wz_i, X_i, Y_i, M_i = parts[i]
                Pi_j, WAg_j, Wz_j, X_j, Y_j, M_j = parts[j]
                for zname, Zs in (("Y", Y_i + Y_j), ("M", M_i + M_j)):
                    out.append(LmiBlock(f"eq22[vertices {i + 1},{j + 1}, zeta={zname}]",
                                        block(Pi_i + Pi_j, WAg_i + WAg_j, Wz_i + Wz_j, X_i + X_j, Zs, 2), -1))
    return out


def free_weighting_x(P: np.ndarray, S1: np.ndarray, tau_min: float, nw: int) -> np.ndarray:
    """The minimising free-weighting matrix ``X* = (e1 - e2)(S1 - 2P)/tau_min`` of the reduced form."""
    n = P.shape[0]
    N = 4 * n + nw
    e12 = _sel(N, n, 0, nw) - _sel(N, n, 1, nw)
    return e12 @ (S1 - 2 * P) / tau_min


def brl_lmis(models: list[PreviewModel], P: Any, K: Any, g: Any, bmat: Callable, zeros: Callable,
             eye: Callable) -> list[LmiBlock]:
    """Bounded-real lemma for ``u = K xg`` without delay (Controller III), per vertex."""
    out = []
    for i, m in enumerate(models):
        nw, nz = m.Bg1.shape[1], m.C1.shape[0]
        AP = m.Ag @ P + m.Bg2 @ K
        CP = m.C1 @ P + m.D1 @ K
        L = bmat([[AP + AP.T, m.Bg1, CP.T],
                  [m.Bg1.T, -eye(nw), zeros((nw, nz))],
                  [CP, zeros((nz, nw)), -g * eye(nz)]])
        out.append(LmiBlock(f"BRL[vertex {i + 1}]", L, -1))
    return out


def gh2_rows(model: PreviewModel, P: Any, K: Any, w_l2_bound: float, bmat: Callable) -> list[LmiBlock]:
    """Energy-to-peak bound ``|z2_j(t)| <= 1`` for ``||w||_2 <= w_l2_bound``, one LMI per row."""
    out = []
    inv = 1.0 / w_l2_bound**2
    names = ("defl_f", "defl_r", "tyre_f", "tyre_r", "u_f", "u_r")
    for j in range(model.C2.shape[0]):
        c, d = model.C2[j:j + 1], model.D2[j:j + 1]
        if np.any(c) and np.any(d):
            raise ValueError(f"constraint row {j} mixes state and input terms; split it")
        row = c @ P if np.any(c) else d @ K
        L = bmat([[P, row.T], [row, np.array([[inv]])]])
        out.append(LmiBlock(f"eq20[{names[j] if j < len(names) else j}]", L, +1))
    return out
