"""A less conservative delay-range criterion for the same controller class ``u(t) = K xg(t - tau(t))``.

Theorem 1 of Pang et al. bounds the Krasovskii derivative with free-weighting matrices and then makes the
LMIs linear with ``-Pbar S Pbar <= Sbar - 2 Pbar``, a bound that is tight only where ``Sbar = Pbar``.
This module replaces both steps (the module name follows the issue; the inequality used by default is
Jensen's with the reciprocally convex combination, see below):

* **Functional** (delay range ``h1 <= tau(t) <= h2``, no bound on ``d tau/dt``; ``h12 = h2 - h1``)::

      V = x'P x + int_{t-h1}^t x'Q1 x + int_{t-h2}^{t-h1} x'Q2 x
          + h1 int_{-h1}^0 int_{t+s}^t dx'R1 dx + h12 int_{-h2}^{-h1} int_{t+s}^t dx'R2 dx

* **Integral bounds**: Jensen on ``[t-h1, t]``; on ``[t-h2, t-h1]`` the interval is split at
  ``t - tau(t)`` and the two Jensen terms, weighted ``h12/(h2 - tau)`` and ``h12/(tau - h1)``, are bounded
  together by the **reciprocally convex combination** (Park, Ko, Jeong 2011)::

      -h12 int_{t-h2}^{t-h1} dx'R2 dx <= -[x1 - xtau; xtau - x2]' [[R2, S12], [S12', R2]] [..]

  for any ``S12`` with ``[[R2, S12], [S12', R2]] >= 0``; this is exact in the delay (no free-weighting
  matrices, one LMI per vertex instead of one per ``zeta in {Y, M}``).
* **Descriptor form** (Fridman): ``0 = 2 (x'Z' + dx' eps Z')(-dx + A x + B K xtau + Bw w)`` adds the dynamics
  with a slack ``Z``; the congruence with ``X = Z^-1`` and ``Kbar = K X`` makes everything linear in
  ``X, Kbar`` and the barred Lyapunov matrices ``Pbar = X'P X``, ... for a fixed scalar ``eps`` (a tuning
  parameter, :data:`DEFAULT_EPS` in scaled time; :func:`synthesis.design_rcc.design_rcc` can search it).
  ``X`` need not be symmetric; ``X + X' > 0`` follows from the ``dx`` diagonal block.
* **Polytope**: only ``X`` and ``Kbar`` are common; ``Pbar, Q, R, S12`` may be **vertex-dependent**
  (the LMI is affine in the vertex's system matrices and its own Lyapunov matrices jointly, so the
  vertex LMIs imply it for every mass in between).  This is a parameter-dependent functional, valid
  because the body mass is constant in time.

With ``xi = [x, dx, x(t-h1), x(t-tau), x(t-h2), w]`` the H-infinity LMI per vertex is
``[[Phi, Gamma'], [Gamma, -g I]] < 0`` with ``Gamma = [C1 X, 0, 0, D1 Kbar, 0, 0]``; it gives
``dV/dt + z1'z1/g - w'w < 0``, i.e. ``||z1||_2 < sqrt(g) ||w||_2`` for every ``tau(t)`` in the range, and
``V(t) <= ||w||_2^2`` along every trajectory from rest, which is what the generalised-H2 constraint
rows need (:func:`gh2_rows`).  Its size is ``5n + nw + nz`` (53 for Controller I) against
``7n + nw + nz`` (73) for the reduced and ``8n + nw + nz`` (83) for the published Theorem 1.

**H2 (comfort) part** (:func:`h2_lmis`): a second functional ``Vh`` of the same form, sharing only ``X`` and
``Kbar``, with ``dVh/dt + z'z < 0`` for ``w = 0`` and ``Z >= Bw' Ph Bw``; ``trace(Z)`` bounds the squared
H2 norm from ``w`` to ``z`` (``z`` = the H2 output, by default ``z1``) for initial states ``Bw`` with a
zero history.  ``Bw' X^-T Pbar_h X^-1 Bw`` is not linear in ``X``: it is bounded with the matrix-convex
``X Pbar_h^-1 X' >= X0 Pbar0^-1 X' + X Pbar0^-1 X0' - X0 Pbar0^-1 Pbar_h Pbar0^-1 X0'`` around a
previous point ``(X0, Pbar0)`` (``X0 = Pbar0 = I`` gives the usual ``X + X' - Pbar_h``), which is a global
under-estimator, so every iterate is a valid bound and the bound decreases from one iterate to the next.
Caveat, stated where it is used: the impulse response starts from a *discontinuous* history (the state
jumps by ``Bw`` at ``t = 0``), and the Jensen steps assume ``int dx = x(t) - x(t - h)``, so for
``t < h2`` the bound is the standard guaranteed-cost bound rather than a theorem; it is therefore checked
independently (:func:`synthesis.comfort.h2_norm` with the exact delay over constant delays and masses).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from synthesis.lmi import LmiBlock
from vehicle.halfcar import PreviewModel

__all__ = ["DEFAULT_EPS", "RccVars", "H2Vars", "rcc_lmis", "h2_lmis", "gh2_rows", "lmi_size"]

log = logging.getLogger(__name__)

#: descriptor parameter ``eps`` (seconds, in the scaled coordinates of :func:`synthesis.lmi.default_scaling`)
DEFAULT_EPS = 0.01


@dataclass
class RccVars:
    """Decision variables of one functional, barred (``X' (.) X``), per vertex lists; ``X, K`` common."""

    X: Any
    K: Any
    P: list = field(default_factory=list)
    Q1: list = field(default_factory=list)
    Q2: list = field(default_factory=list)
    R1: list = field(default_factory=list)
    R2: list = field(default_factory=list)
    S12: list = field(default_factory=list)
    g: Any = None


@dataclass
class H2Vars:
    """The H2 functional (same structure, its own matrices) and the cost matrix ``Z`` per vertex."""

    P: list = field(default_factory=list)
    Q1: list = field(default_factory=list)
    Q2: list = field(default_factory=list)
    R1: list = field(default_factory=list)
    R2: list = field(default_factory=list)
    S12: list = field(default_factory=list)
    Z: list = field(default_factory=list)


def lmi_size(n: int, nw: int, nz: int) -> int:
    """Order of the main LMI block: ``5n + nw + nz``."""
    return 5 * n + nw + nz


def _E(N: int, n: int, k: int, nw: int) -> np.ndarray:
    size = nw if k == 5 else n
    E = np.zeros((N, size))
    E[k * n:k * n + size, :] = np.eye(size)
    return E


def _phi(m: PreviewModel, X, K, P, Q1, Q2, R1, R2, S12, h1: float, h2: float, eps: float, nw: int,
         bmat: Callable, with_w: bool):
    """The quadratic form Phi of ``dV/dt`` (descriptor, Jensen + reciprocally convex), xi of size 5n + nw."""
    n = m.n
    N = 5 * n + nw
    E = [_E(N, n, k, nw) for k in range(6)]
    h12 = h2 - h1
    lhs = E[0] + eps * E[1]                                       # [Z'; eps Z'] after the congruence
    row = -X @ E[1].T + m.Ag @ X @ E[0].T + m.Bg2 @ K @ E[3].T
    if with_w:
        row = row + m.Bg1 @ E[5].T
    D = lhs @ row
    F13 = np.hstack([E[2] - E[3], E[3] - E[4]])                  # [x1 - xtau, xtau - x2]
    RS = bmat([[R2, S12], [S12.T, R2]])
    Phi = (D + D.T + E[0] @ P @ E[1].T + E[1] @ P @ E[0].T
           + E[0] @ Q1 @ E[0].T - E[2] @ (Q1 - Q2) @ E[2].T - E[4] @ Q2 @ E[4].T
           + E[1] @ (h1**2 * R1 + h12**2 * R2) @ E[1].T
           - (E[0] - E[2]) @ R1 @ (E[0] - E[2]).T
           - F13 @ RS @ F13.T)
    if with_w:
        Phi = Phi - E[5] @ E[5].T
    return Phi, RS, E


def rcc_lmis(models: list[PreviewModel], v: RccVars, h1: float, h2: float, eps: float, bmat: Callable,
             zeros: Callable, eye: Callable) -> list[LmiBlock]:
    """H-infinity LMIs of the descriptor / Jensen / reciprocally-convex criterion, one per vertex, plus the
    positivity conditions of the functional (module docstring)."""
    if not 0 <= h1 <= h2:
        raise ValueError(f"delay range [{h1!r}, {h2!r}]: expected 0 <= tau_min <= tau_max")
    out = []
    nw, nz = models[0].Bg1.shape[1], models[0].C1.shape[0]
    for i, m in enumerate(models):
        Phi, RS, E = _phi(m, v.X, v.K, v.P[i], v.Q1[i], v.Q2[i], v.R1[i], v.R2[i], v.S12[i], h1, h2, eps,
                          nw, bmat, with_w=True)
        G = m.C1 @ v.X @ E[0].T + m.D1 @ v.K @ E[3].T
        out.append(LmiBlock(f"rcc-hinf[vertex {i + 1}]", bmat([[Phi, G.T], [G, -v.g * eye(nz)]]), -1))
        out.append(LmiBlock(f"[[R2, S12], [S12', R2]] > 0 [vertex {i + 1}]", RS, +1))
        for nm in ("P", "Q1", "Q2", "R1"):
            out.append(LmiBlock(f"{nm} > 0 [vertex {i + 1}]", getattr(v, nm)[i], +1))
    return out


def h2_lmis(models: list[PreviewModel], v: RccVars, h: H2Vars, h1: float, h2: float, eps: float,
            bmat: Callable, zeros: Callable, eye: Callable, *, Cz: list | None = None, Dz: list | None = None,
            lin: tuple[np.ndarray, np.ndarray] | None = None, rho: float = 1.0) -> list[LmiBlock]:
    """H2 guaranteed-cost LMIs: ``dVh/dt + z'z < 0`` (w = 0) and ``Z_i >= Bw_i' Ph_i Bw_i`` per vertex.

    ``Cz, Dz``: the H2 output ``z = Cz x + Dz u(t - tau)`` per vertex (default ``C1, D1``).  ``lin`` is the
    linearisation point ``(X0, Pbar0)`` of ``X Pbar^-1 X'`` (default: the identity, i.e. ``X + X' - Pbar``).
    """
    out = []
    n, nw = models[0].n, models[0].Bg1.shape[1]
    X0, P0 = (np.eye(n), np.eye(n)) if lin is None else lin
    P0i = np.linalg.inv((P0 + P0.T) / 2)
    A0 = X0 @ P0i                                      # X0 Pbar0^-1
    for i, m in enumerate(models):
        C = m.C1 if Cz is None else Cz[i]
        Dd = m.D1 if Dz is None else Dz[i]
        nz = C.shape[0]
        # xi without w: drop the last nw rows/cols of the full form (w-terms are not built with with_w=False)
        Phi, RS, E = _phi(m, v.X, v.K, h.P[i], h.Q1[i], h.Q2[i], h.R1[i], h.R2[i], h.S12[i], h1, h2, eps, nw,
                          bmat, with_w=False)
        Nn = 5 * n
        keep = np.eye(5 * n + nw)[:, :Nn]
        Phi = keep.T @ Phi @ keep
        G = (C @ v.X @ E[0].T + Dd @ v.K @ E[3].T) @ keep
        out.append(LmiBlock(f"rcc-h2[vertex {i + 1}]", bmat([[Phi, G.T], [G, -rho * eye(nz)]]), -1))
        out.append(LmiBlock(f"h2 [[R2, S12], [S12', R2]] > 0 [vertex {i + 1}]", RS, +1))
        for nm in ("P", "Q1", "Q2", "R1"):
            out.append(LmiBlock(f"h2 {nm} > 0 [vertex {i + 1}]", getattr(h, nm)[i], +1))
        if not h.Z:   # the caller bounds the cost itself (e.g. with a fixed gauge X bbar = Bw)
            continue
        # X Pbar^-1 X' >= A0 X' + X A0' - A0 Pbar A0'  (tangent of a matrix-convex function)
        Lx = A0 @ v.X.T + v.X @ A0.T - A0 @ h.P[i] @ A0.T
        Bw = m.Bg1
        out.append(LmiBlock(f"h2 cost [vertex {i + 1}]", bmat([[h.Z[i], Bw.T], [Bw, Lx]]), +1))
    return out


def gh2_rows(models: list[PreviewModel], v: RccVars, w_l2_bound: float, bmat: Callable,
             rows: tuple[int, ...] | None = None) -> list[LmiBlock]:
    """Energy-to-peak bounds ``|z2_j(t)| <= 1`` for ``||w||_2 <= w_l2_bound`` per vertex and row.

    ``V(t) <= ||w||_2^2`` and ``V >= x'P x``: a state row ``c x`` needs ``Pbar >= w^2 (c X)'(c X)``, an actuator
    row ``u_j = k_j x(t - tau)`` needs ``Pbar >= w^2 Kbar_j' Kbar_j`` (``V(t - tau) <= ||w||^2`` too).
    """
    names = ("defl_f", "defl_r", "tyre_f", "tyre_r", "u_f", "u_r")
    inv = 1.0 / w_l2_bound**2
    out = []
    m0 = models[0]
    for j in range(m0.C2.shape[0]) if rows is None else rows:
        c, d = m0.C2[j:j + 1], m0.D2[j:j + 1]
        if np.any(c) and np.any(d):
            raise ValueError(f"constraint row {j} mixes state and input terms; split it")
        r = c @ v.X if np.any(c) else d @ v.K
        for i in range(len(models)):
            out.append(LmiBlock(f"gh2[{names[j] if j < len(names) else j}, vertex {i + 1}]",
                                bmat([[v.P[i], r.T], [r, np.array([[inv]])]]), +1))
    return out
