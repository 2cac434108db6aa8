"""Channel analysis LMI: a certified H-infinity bound of ``u(t) = K xg(t - tau(t))`` for every time-varying
``tau(t)`` in ``[h1, h2]`` (no bound on ``d tau/dt``) and every mass of the polytope, with a functional on the
**delayed signal** ``v = K xg`` (``m = 2`` channels) instead of the whole state (``n = 10``).

The delay acts on the two actuator commands only, so the Krasovskii functional needs memory of ``v(t) =
K xg(t)`` alone (the classical input-delay functional; Fridman 2014, ch. 3 and 4)::

    V = eta' P eta + int_{t-h1}^t v'Q1 v + int_{t-h2}^{t-h1} v'Q2 v
        + h1 int_{-h1}^0 int_{t+s}^t dv'R1 dv + h12 int_{-h2}^{-h1} int_{t+s}^t dv'R2 dv,
    eta = [xg; int_{t-h1}^t v; int_{t-h2}^{t-h1} v],   dv = K dxg,   h12 = h2 - h1.

The bounds are those of :mod:`synthesis.analysis` (Wirtinger on ``[t-h1, t]``; on ``[t-h2, t-h1]``, split at
``t - tau(t)``, Wirtinger on both parts combined by the reciprocally convex bound with a slack ``S``) and the
descriptor slack ``0 = 2 (xg'Z1' + dxg'Z2')(-dxg + Ag xg + Bg2 v(t - tau) + Bg1 w)`` with free ``Z1, Z2``
common to both vertices.  With

    xi = [xg, dxg, v(t-h1), v(t-tau), v(t-h2), nu1, nu2, nu3, w]    (size 2n + 6m + nw = 33)

(``nu`` the means of ``v`` over ``[t-h1, t]``, ``[t-tau, t-h1]``, ``[t-h2, t-tau]``; ``v(t) = K xg`` and
``dv = K dxg`` are linear in ``xi``) the derivative satisfies ``dV/dt <= xi' Phi(tau) xi`` with ``Phi`` affine in
``tau``, so ``[[Phi(tau) - g E_w E_w', Gz'], [Gz, -I]] < 0`` at ``tau = h1`` and ``tau = h2`` gives
``dV/dt + z'z - g w'w < 0`` for every admissible ``tau(t)``, and from rest ``||z1||_2 <= sqrt(g) ||w||_2``:
``gamma = sqrt(g)`` is an upper bound of the paper's quantity (the continuous-time L2 gain ``w -> z1`` of the
continuous loop).  Every multiplier may depend on the vertex (the mass is uncertain but constant, so a
parameter-dependent functional is valid and the vertex LMIs, affine in the vertex data and in the vertex
multipliers with ``Z`` common, imply the condition at every mass in between).

Relation to :mod:`synthesis.analysis` (the 83 x 83 state functional): this functional is the special case
``Q = K'Q_v K``, ``R = K'R_v K``, ``P`` acting on ``[xg; K int xg; K int xg]`` of that one, so on its own it can
only certify a larger or equal gamma; what it buys is size (35 x 35 LMIs, a few hundred variables) so that
Clarabel solves it in a fraction of a second and the design can iterate on it.

**The sampled ECU.**  The ECU samples ``xg`` at ``t_k = k Ts`` and the actuator applies ``u_k = K xg(t_k)``
``tau(t)`` later, held: ``u(t) = K xg(t_k)`` with ``t_k <= t - tau(t) < t_k + Ts``, i.e. ``u(t) = K xg(t -
tau_s(t))`` with ``tau_s(t) = t - t_k`` in ``[tau_min, tau_max + Ts)``, again a delay of any rate (the input-delay
model of sample and hold, Fridman 2004).  So :func:`certify_channel` with ``tau_max + Ts`` bounds the
continuous-time L2 gain of the sampled-data loop, intersample behaviour included (for the continuous preview
state; the firmware's discretised filter is checked by the HIL).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from suspension_core.params import DesignSpec, VehicleParams
from synthesis import lmi
from synthesis.polytope import vertex_models
from vehicle.halfcar import PreviewModel

__all__ = ["ChannelResult", "MARGIN", "channel_blocks", "direct_blocks", "certify_channel", "k_step"]

log = logging.getLogger(__name__)

#: strictness margin of the LMIs (scaled coordinates)
MARGIN = 1e-6

_NAMES = ("P", "Q1", "Q2", "R1", "R2", "S")


@dataclass(frozen=True)
class ChannelResult:
    """Outcome of :func:`certify_channel`: the certified ``gamma`` (``inf`` when infeasible)."""

    gamma: float
    status: str
    solve_time_s: float
    wall_time_s: float
    n_variables: int
    lmi_size: int
    tau_range_s: tuple[float, float]
    solver: str
    form: str = "direct"
    margins: dict = field(default_factory=dict)
    #: the multipliers at the returned point (scaled coordinates), for :func:`k_step`
    values: dict | None = None
    #: ``"analysis"`` (:func:`certify_channel`, every multiplier free) or ``"k-step"`` (:func:`k_step`: the
    #: multipliers P, Q1, R1, R2 of the previous analysis kept)
    source: str = "analysis"

    @property
    def verified(self) -> bool:
        """Every LMI recomputed in numpy holds strictly."""
        return bool(self.margins) and all(v < 0 for v in self.margins.values())


def _selectors(*sizes: int):
    """``(N, [E_1, ...])``: the selector matrices (N x size) of the consecutive blocks of ``xi``."""
    N = sum(sizes)
    out, k = [], 0
    for s in sizes:
        e = np.zeros((N, s))
        e[k:k + s] = np.eye(s)
        out.append(e)
        k += s
    return N, out


def channel_blocks(models: list[PreviewModel], Kt, v: dict, h1: float, h2: float, bmat) -> list:
    """The LMI blocks (``lmi.LmiBlock``) of the module's criterion for the scaled gain ``Kt``; ``v`` holds
    per-vertex lists ``P, Q1, Q2, R1, R2, S``, the common slacks ``Z1, Z2`` and ``g`` (cvxpy expressions
    or arrays).  ``Kt`` may be a cvxpy expression only where it enters linearly (it does not: ``v = K xg``
    meets ``P`` and ``Q1``), so it is an array here."""
    n, nw, nz = models[0].n, models[0].Bg1.shape[1], models[0].C1.shape[0]
    m = models[0].Bg2.shape[1]
    _, (X, DX, V1, VT, V2, N1, N2, N3, W) = _selectors(n, n, m, m, m, m, m, m, nw)
    Kt = np.asarray(Kt, float)
    V0, DV = X @ Kt.T, DX @ Kt.T                       # v(t), dv/dt as linear maps of xi
    h12 = h2 - h1
    Hd = np.hstack([DX, V0 - V1, V1 - V2])            # d eta / dt
    chi1 = np.hstack([V0 - V1, V0 + V1 - 2 * N1])
    chi23 = np.hstack([V1 - VT, V1 + VT - 2 * N2, VT - V2, VT + V2 - 2 * N3])
    lhs = X @ v["Z1"].T + DX @ v["Z2"].T
    Zm = np.zeros((m, m))
    out = []
    for i, mo in enumerate(models):
        P, Q1, Q2, R1, R2, S = (v[k][i] for k in _NAMES)
        row = -DX.T + mo.Ag @ X.T + mo.Bg2 @ VT.T + mo.Bg1 @ W.T
        D = lhs @ row
        R1t = bmat([[R1, Zm], [Zm, 3 * R1]])
        R2t = bmat([[R2, Zm], [Zm, 3 * R2]])
        RS = bmat([[R2t, S], [S.T, R2t]])
        base = (D + D.T
                + V0 @ Q1 @ V0.T - V1 @ (Q1 - Q2) @ V1.T - V2 @ Q2 @ V2.T
                + DV @ (h1**2 * R1 + h12**2 * R2) @ DV.T
                - chi1 @ R1t @ chi1.T - chi23 @ RS @ chi23.T
                - v["g"] * (W @ W.T))
        Gz = mo.C1 @ X.T + mo.D1 @ VT.T
        for tau in (h1, h2):
            H = np.hstack([X, h1 * N1, (tau - h1) * N2 + (h2 - tau) * N3])
            T = H @ P @ Hd.T
            Phi = base + T + T.T
            out.append(lmi.LmiBlock(f"channel-hinf[vertex {i + 1}, tau {tau:.4g}]",
                                    bmat([[Phi, Gz.T], [Gz, -np.eye(nz)]]), -1))
        out.append(lmi.LmiBlock(f"channel RCC [vertex {i + 1}]", RS, +1))
        for nm, M in (("P", P), ("Q1", Q1), ("Q2", Q2), ("R1", R1), ("R2", R2)):
            out.append(lmi.LmiBlock(f"channel {nm} > 0 [vertex {i + 1}]", M, +1))
    return out


def direct_blocks(models: list[PreviewModel], Kt, v: dict, h1: float, h2: float, bmat) -> list:
    """The criterion of :func:`channel_blocks` with ``dxg = Ag xg + Bg2 v(t - tau) + Bg1 w`` substituted
    instead of the descriptor slack (``xi = [xg, v(t-h1), v(t-tau), v(t-h2), nu1, nu2, nu3, w]``, size
    ``n + 6m + nw``): with one functional for both vertices the substitution is exact where the descriptor
    form restricts its multiplier to ``[Z1; Z2]`` (Finsler), so it certifies a gamma at least as small, with
    no ``Z``.  ``dv' (h1^2 R1 + h12^2 R2) dv`` enters by a Schur complement so that every block stays affine
    in the vertex data (``P``, ``R1``, ``R2`` common; ``Q1``, ``Q2``, ``S`` may differ per vertex)."""
    n, nw, nz = models[0].n, models[0].Bg1.shape[1], models[0].C1.shape[0]
    m = models[0].Bg2.shape[1]
    _, (X, V1, VT, V2, N1, N2, N3, W) = _selectors(n, m, m, m, m, m, m, nw)
    Kt = np.asarray(Kt, float)
    V0 = X @ Kt.T
    h12 = h2 - h1
    chi1 = np.hstack([V0 - V1, V0 + V1 - 2 * N1])
    chi23 = np.hstack([V1 - VT, V1 + VT - 2 * N2, VT - V2, VT + V2 - 2 * N3])
    Zm = np.zeros((m, m))
    P, R1, R2 = v["P"][0], v["R1"][0], v["R2"][0]
    Rc = h1**2 * R1 + h12**2 * R2
    out = []
    for i, mo in enumerate(models):
        Q1, Q2, S = (v[k][i] for k in ("Q1", "Q2", "S"))
        DXs = X @ mo.Ag.T + VT @ mo.Bg2.T + W @ mo.Bg1.T            # dxg as a linear map of xi (N x n)
        Hd = np.hstack([DXs, V0 - V1, V1 - V2])
        R1t = bmat([[R1, Zm], [Zm, 3 * R1]])
        R2t = bmat([[R2, Zm], [Zm, 3 * R2]])
        RS = bmat([[R2t, S], [S.T, R2t]])
        base = (V0 @ Q1 @ V0.T - V1 @ (Q1 - Q2) @ V1.T - V2 @ Q2 @ V2.T
                - chi1 @ R1t @ chi1.T - chi23 @ RS @ chi23.T - v["g"] * (W @ W.T))
        Gz = mo.C1 @ X.T + mo.D1 @ VT.T
        Gr = Rc @ (Kt @ DXs.T)                                       # Rc dv (m x N)
        for tau in (h1, h2):
            H = np.hstack([X, h1 * N1, (tau - h1) * N2 + (h2 - tau) * N3])
            T = H @ P @ Hd.T
            Phi = base + T + T.T
            out.append(lmi.LmiBlock(f"channel-hinf[vertex {i + 1}, tau {tau:.4g}]",
                                    bmat([[Phi, Gr.T, Gz.T], [Gr, -Rc, np.zeros((m, nz))],
                                          [Gz, np.zeros((nz, m)), -np.eye(nz)]]), -1))
        out.append(lmi.LmiBlock(f"channel RCC [vertex {i + 1}]", RS, +1))
        for nm, M in (("Q1", Q1), ("Q2", Q2)):
            out.append(lmi.LmiBlock(f"channel {nm} > 0 [vertex {i + 1}]", M, +1))
    for nm, M in (("P", P), ("R1", R1), ("R2", R2)):
        out.append(lmi.LmiBlock(f"channel {nm} > 0", M, +1))
    return out


def _solve(prob, solver: str, what: str) -> tuple[str, float]:
    """Solve with the solver's preset; ``(status, solve seconds)``, ``"solver_error"`` when the solver fails."""
    import cvxpy as cp

    from synthesis.design import SOLVER_PRESETS

    t0 = time.perf_counter()
    try:
        prob.solve(solver=solver, **SOLVER_PRESETS.get(solver, {}))
        status = prob.status
    except cp.error.SolverError as exc:
        log.warning("%s: %s failed: %s", what, solver, exc)
        status = "solver_error"
    return status, time.perf_counter() - t0


def _setup(vehicle: VehicleParams, spec: DesignSpec, tau_max: float | None = None):
    """The scaled vertex models: states by the open-loop Gramian, inputs by ``umax`` (as
    :func:`synthesis.lmi.default_scaling`) and time by the largest delay, so that the delays are O(1) in the
    SDP (gamma is invariant under all three)."""
    models = vertex_models(vehicle, spec, True)
    sc = lmi.default_scaling(models, spec.umax)
    sc = lmi.Scaling(T=sc.T, Du=sc.Du, t0=float(tau_max if tau_max is not None else spec.tau_max))
    return [lmi.scale_model(mo, sc) for mo in models], sc


def certify_channel(vehicle: VehicleParams, spec: DesignSpec, K: np.ndarray, *, tau_range: tuple | None = None,
                    solver: str = "CLARABEL", margin: float = MARGIN, retries: int = 2,
                    vertex: bool = True, form: str = "direct") -> ChannelResult:
    """Smallest ``gamma`` the channel criterion certifies for the physical gain ``K`` (2 x n) over
    ``tau(t)`` in ``tau_range`` (default the spec's ``[tau_min, tau_max]``; any rate) and the mass polytope.

    Every LMI is recomputed in numpy at the returned point (``margins``, negative = holds); when the
    solver's point fails the re-check the SDP is solved again with a 10x larger strictness margin, up to
    ``retries`` times.  ``vertex``: vertex-dependent multipliers where the form allows them (default) or one
    functional for both.  ``form``: ``"direct"`` (:func:`direct_blocks`, default) or ``"descriptor"``
    (:func:`channel_blocks`).
    """
    t0 = time.perf_counter()
    r: ChannelResult | None = None
    for _ in range(retries + 1):
        r = _certify_once(vehicle, spec, K, tau_range, solver, margin, vertex, form, t0)
        if r.verified or r.status in ("infeasible", "solver_error", "unbounded"):
            return r
        log.info("channel LMI: point fails the numpy re-check at margin %.0e; retrying", margin)
        margin *= 10
    assert r is not None   # retries >= 0: one attempt at least
    return r


def _certify_once(vehicle, spec, K, tau_range, solver, margin, vertex, form, t0) -> ChannelResult:
    import cvxpy as cp

    lo, hi = tau_range if tau_range is not None else (spec.tau_min, spec.tau_max)
    ms, sc = _setup(vehicle, spec, hi)
    Kt = sc.gain_to_scaled(np.asarray(K, dtype=float))
    n, nv, m = ms[0].n, len(ms), ms[0].Bg2.shape[1]
    h1, h2 = lo / sc.t0, hi / sc.t0

    def per(shape, symmetric):
        if vertex:
            return [cp.Variable(shape, symmetric=symmetric) for _ in range(nv)]
        x = cp.Variable(shape, symmetric=symmetric)
        return [x] * nv

    if form not in ("direct", "descriptor"):
        raise ValueError(f"form = {form!r}: expected 'direct' or 'descriptor'")
    direct = form == "direct"
    v = dict(P=per((n + 2 * m, n + 2 * m), True), Q1=per((m, m), True), Q2=per((m, m), True),
             R1=per((m, m), True), R2=per((m, m), True), S=per((2 * m, 2 * m), False), g=cp.Variable(nonneg=True))
    if direct:
        for k in ("P", "R1", "R2"):
            v[k] = [v[k][0]] * nv
    else:
        v.update(Z1=cp.Variable((n, n)), Z2=cp.Variable((n, n)))
    assemble = direct_blocks if direct else channel_blocks
    blocks = assemble(ms, Kt, v, h1, h2, cp.bmat)
    prob = cp.Problem(cp.Minimize(v["g"]), lmi.cvx_constraints(blocks, margin))
    status, t_solve = _solve(prob, solver, "channel LMI")
    nvar = int(sum(x.size for x in prob.variables()))
    size = (n if direct else 2 * n) + 6 * m + ms[0].Bg1.shape[1] + ms[0].C1.shape[0] + (m if direct else 0)
    rng = (float(lo), float(hi))
    if status not in ("optimal", "optimal_inaccurate") or v["g"].value is None:
        return ChannelResult(math.inf, status, t_solve, time.perf_counter() - t0, nvar, size, rng, solver, form)
    val: dict[str, Any] = {k: ([np.asarray(x.value, float) for x in v[k]] if isinstance(v[k], list) else
               (float(v[k].value) if k == "g" else np.asarray(v[k].value, float))) for k in v}
    margins = lmi.numpy_margins(assemble(ms, Kt, val, h1, h2, lmi.np_block))
    gamma = math.sqrt(val["g"])
    log.info("channel LMI: gamma = %.5g over [%.4g, %.4g] ms (%s, %.2f s solve)", gamma, lo * 1e3, hi * 1e3,
             status, t_solve)
    return ChannelResult(gamma, status, t_solve, time.perf_counter() - t0, nvar, size, rng, solver, form, margins,
                         values=val)


def _kstep_blocks(models, Kv, K0t: np.ndarray, fixed: dict, free: dict, h1: float, h2: float, bmat):
    """:func:`direct_blocks` as a function of the gain ``Kv`` (a cvxpy variable, scaled) with ``P, Q1, R1, R2``
    fixed at ``fixed`` and ``Q2, S, g`` free (``free``): ``T = H P Hd'`` and ``Rc K dxg`` are then linear in
    ``K``, ``v' Q1 v`` is convex in ``K`` (a Schur complement), and the concave ``-chi1' R1~ chi1`` is replaced
    by its tangent at ``K0`` (an upper bound), so every block is affine in ``K`` and each point that satisfies
    them satisfies :func:`direct_blocks` with the same multipliers: its gamma is certified."""
    n, nw, nz = models[0].n, models[0].Bg1.shape[1], models[0].C1.shape[0]
    m = models[0].Bg2.shape[1]
    _, (X, V1, VT, V2, N1, N2, N3, W) = _selectors(n, m, m, m, m, m, m, nw)
    V0 = X @ Kv.T
    V00 = X @ K0t.T
    h12 = h2 - h1
    chi1 = bmat([[V0 - V1, V0 + V1 - 2 * N1]])
    chi10 = np.hstack([V00 - V1, V00 + V1 - 2 * N1])
    chi23 = np.hstack([V1 - VT, V1 + VT - 2 * N2, VT - V2, VT + V2 - 2 * N3])
    Zm = np.zeros((m, m))
    P, R1, R2 = fixed["P"][0], fixed["R1"][0], fixed["R2"][0]
    Rc = h1**2 * R1 + h12**2 * R2
    R1t = np.block([[R1, Zm], [Zm, 3 * R1]])
    R2t = np.block([[R2, Zm], [Zm, 3 * R2]])
    out = []
    for i, mo in enumerate(models):
        Q1 = fixed["Q1"][i]
        L1 = np.linalg.cholesky((Q1 + Q1.T) / 2)
        Q2, S = free["Q2"][i], free["S"][i]
        DXs = X @ mo.Ag.T + VT @ mo.Bg2.T + W @ mo.Bg1.T
        Hd = bmat([[DXs, V0 - V1, V1 - V2]])
        RS = bmat([[R2t, S], [S.T, R2t]])
        lin1 = chi10 @ R1t @ chi1.T
        base = (- V1 @ (Q1 - Q2) @ V1.T - V2 @ Q2 @ V2.T
                - (lin1 + lin1.T - chi10 @ R1t @ chi10.T) - chi23 @ RS @ chi23.T - free["g"] * (W @ W.T))
        Gz = mo.C1 @ X.T + mo.D1 @ VT.T
        Gr = Rc @ (Kv @ DXs.T)
        Gq = (V0 @ L1).T                                             # (Q1^1/2 v)' : v'Q1 v by Schur
        for tau in (h1, h2):
            H = np.hstack([X, h1 * N1, (tau - h1) * N2 + (h2 - tau) * N3])
            T = H @ P @ Hd.T
            Phi = base + T + T.T
            out.append(lmi.LmiBlock(
                f"channel-kstep[vertex {i + 1}, tau {tau:.4g}]",
                bmat([[Phi, Gq.T, Gr.T, Gz.T],
                      [Gq, -np.eye(m), np.zeros((m, m)), np.zeros((m, nz))],
                      [Gr, np.zeros((m, m)), -Rc, np.zeros((m, nz))],
                      [Gz, np.zeros((nz, m)), np.zeros((nz, m)), -np.eye(nz)]]), -1))
        out.append(lmi.LmiBlock(f"channel RCC [vertex {i + 1}]", RS, +1))
        out.append(lmi.LmiBlock(f"channel Q2 > 0 [vertex {i + 1}]", Q2, +1))
    return out


def k_step(vehicle: VehicleParams, spec: DesignSpec, K0: np.ndarray, r: ChannelResult, *,
           objective=None, radius: float = 0.5, g_weight: float = 1.0, solver: str = "CLARABEL",
           margin: float = MARGIN) -> tuple[np.ndarray | None, ChannelResult]:
    """One certified gain step: with ``P, Q1, R1, R2`` fixed at the analysis point ``r`` (of ``K0``, direct
    form) the criterion is convex in ``K`` (:func:`_kstep_blocks`), so

        min  g_weight * g + objective(dk)    s.t.  the blocks,  ||dk|| <= radius

    is one SDP (``dk`` the change of the scaled gain, flattened; ``objective(dk, cons)`` returns a cvxpy
    expression and may append constraints, e.g. the linearised comfort and bump rows).  ``K0`` is feasible
    (the tangent is exact there), so the certified ``gamma`` of the returned gain is at most ``r.gamma``
    for ``objective = None``.  Returns ``(K, result)``: ``result`` certifies ``K`` with the fixed and the new
    multipliers, every block of :func:`direct_blocks` recomputed in numpy (``K`` None on failure)."""
    import cvxpy as cp

    if r.values is None or r.form != "direct":
        raise ValueError("k_step needs a solved direct-form analysis point")
    lo, hi = r.tau_range_s
    ms, sc = _setup(vehicle, spec, hi)
    h1, h2 = lo / sc.t0, hi / sc.t0
    nv, m = len(ms), ms[0].Bg2.shape[1]
    K0t = sc.gain_to_scaled(np.asarray(K0, float))
    Kv = cp.Variable(K0t.shape)
    free: dict[str, Any] = dict(Q2=[cp.Variable((m, m), symmetric=True) for _ in range(nv)],
                S=[cp.Variable((2 * m, 2 * m)) for _ in range(nv)], g=cp.Variable(nonneg=True))
    cons = lmi.cvx_constraints(_kstep_blocks(ms, Kv, K0t, r.values, free, h1, h2, cp.bmat), margin)
    dk = cp.vec(Kv - K0t, order="C")
    cons.append(cp.norm(dk) <= radius)
    obj = g_weight * free["g"]
    if objective is not None:
        obj = obj + objective(dk, cons)
    prob = cp.Problem(cp.Minimize(obj), cons)
    status, t_solve = _solve(prob, solver, "channel k-step")
    nvar = int(sum(x.size for x in prob.variables()))
    if status not in ("optimal", "optimal_inaccurate") or Kv.value is None:
        return None, ChannelResult(math.inf, status, t_solve, t_solve, nvar, r.lmi_size, r.tau_range_s, solver)
    K1t = np.asarray(Kv.value, float)
    val = dict(r.values)
    val.update(Q2=[np.asarray(x.value, float) for x in free["Q2"]], S=[np.asarray(x.value, float) for x in free["S"]],
               g=float(free["g"].value))
    margins = lmi.numpy_margins(direct_blocks(ms, K1t, val, h1, h2, lmi.np_block))
    res = ChannelResult(math.sqrt(val["g"]), status, t_solve, t_solve, nvar, r.lmi_size, r.tau_range_s, solver,
                        "direct", margins, values=val, source="k-step")
    return sc.gain_from_scaled(K1t), res
