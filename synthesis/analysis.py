"""Analysis LMI with the gain fixed: a certified H-infinity bound of ``u(t) = K xg(t - tau(t))`` for every
time-varying ``tau(t)`` in ``[h1, h2]`` (no bound on ``d tau/dt``) and every mass of the polytope.

With ``K`` fixed the Krasovskii conditions are linear in *all* multipliers, so no congruence, no
``-P S P <= S - 2P`` bound and no fixed descriptor scalar is needed: this is where most of the
conservatism of a synthesis LMI goes away.  The criterion (Seuret and Gouaisbaut 2013, with the
reciprocally convex combination of Park, Ko and Jeong 2011 in its Wirtinger form):

* **Functional**, ``h12 = h2 - h1``::

      V = eta' P eta + int_{t-h1}^t x'Q1 x + int_{t-h2}^{t-h1} x'Q2 x
          + h1 int_{-h1}^0 int_{t+s}^t dx'R1 dx + h12 int_{-h2}^{-h1} int_{t+s}^t dx'R2 dx,
      eta = [x; int_{t-h1}^t x; int_{t-h2}^{t-h1} x]

  (``P`` couples the state with the integrals over both delay segments: the augmented term is what lets
  the Wirtinger bound pay off).
* **Integral bounds**: the Wirtinger-based inequality ``h int_a^b dx'R dx >= chi' diag(R, 3R) chi`` with
  ``chi = [x(b) - x(a); x(b) + x(a) - 2/h int_a^b x]`` on ``[t-h1, t]``; on ``[t-h2, t-h1]``, split at
  ``t - tau(t)``, the two Wirtinger terms are combined by the reciprocally convex bound with one slack
  ``S`` (``[[R2~, S], [S', R2~]] >= 0``, ``R2~ = diag(R2, 3 R2)``).
* **Descriptor slack** ``0 = 2 (x'Z1' + dx'Z2')(-dx + A x + B2 K x(t - tau) + B1 w)`` with *free* ``Z1, Z2``
  (common to both vertices), so every vertex LMI is affine in the vertex data *and* its own
  ``P, Q, R, S``: the vertex LMIs imply the condition at every mass in between (the mass is constant,
  so the parameter-dependent functional is valid).
* The derivative is affine in ``tau`` (through ``int_{t-h2}^{t-h1} x = (tau - h1) nu2 + (h2 - tau) nu3``
  with ``nu`` the segment means), so the LMI is imposed at ``tau = h1`` and ``tau = h2``.

``xi = [x, dx, x(t-h1), x(t-tau), x(t-h2), nu1, nu2, nu3, w]``; the H-infinity LMI per vertex and delay end
is ``[[Phi - g E_w E_w', Gz'], [Gz, -I]] < 0`` (size ``8n + nw + nz``) which gives
``dV/dt + z'z - g w'w < 0`` and so ``||z||_2 < sqrt(g) ||w||_2`` from rest, for every admissible ``tau(t)``.
Minimising ``g`` is one SDP.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from synthesis import lmi
from synthesis.polytope import vertex_models
from synthesis.spec import DesignSpec
from vehicle.halfcar import PreviewModel
from vehicle.params import VehicleParams

__all__ = ["AnalysisResult", "VERTEX_P", "analysis_blocks", "certify_gain_lmi", "certified_descent", "gamma_step",
           "ride_step"]

log = logging.getLogger(__name__)

#: strictness margin of the LMIs (scaled coordinates)
MARGIN = 1e-5

#: multipliers made vertex-dependent in the ``ride`` design: a vertex-dependent ``P`` (common ``Q, R, S``)
#: recovers the whole gain of a fully vertex-dependent functional (comfort gain: 9.948 common, 9.382 with
#: ``P`` per vertex, 9.382 fully vertex-dependent by SDPA in 41 s) and stays within COPT's size-limited
#: licence (the fully vertex-dependent LMI does not)
VERTEX_P = ("P",)


@dataclass(frozen=True)
class AnalysisResult:
    """Outcome of :func:`certify_gain_lmi`: the certified ``gamma`` (``inf`` when infeasible)."""

    gamma: float
    status: str
    solve_time_s: float
    wall_time_s: float
    n_variables: int
    lmi_size: int
    margins: dict = field(default_factory=dict)
    #: the descriptor slacks at the optimum (scaled coordinates), for :func:`certified_descent`
    Z: tuple | None = None
    solver: str = ""

    @property
    def verified(self) -> bool:
        return bool(self.margins) and all(v < 0 for v in self.margins.values())


def _sel(N: int, n: int, nw: int):
    """Selectors of xi = [x, dx, x1, xt, x2, v1, v2, v3, w] (N x size)."""
    E = []
    for k in range(9):
        size = nw if k == 8 else n
        e = np.zeros((N, size))
        e[k * n:k * n + size, :] = np.eye(size)
        E.append(e)
    return E


def analysis_blocks(models: list[PreviewModel], K: np.ndarray, v: dict, h1: float, h2: float, bmat) -> list:
    """The LMI blocks (``lmi.LmiBlock``) of the module's criterion; ``v`` holds per-vertex lists
    ``P, Q1, Q2, R1, R2, S`` and common ``Z1, Z2`` and ``g`` (cvxpy expressions or arrays)."""
    n, nw, nz = models[0].n, models[0].Bg1.shape[1], models[0].C1.shape[0]
    N = 8 * n + nw
    E = _sel(N, n, nw)
    x, dx, x1, xt, x2, v1, v2, v3, w = E
    h12 = h2 - h1
    out = []
    Hd = np.hstack([dx, x - x1, x1 - x2])                               # d eta / dt
    chi1 = np.hstack([x - x1, x + x1 - 2 * v1])
    chi23 = np.hstack([x1 - xt, x1 + xt - 2 * v2, xt - x2, xt + x2 - 2 * v3])
    lhs = x @ v["Z1"].T + dx @ v["Z2"].T
    for i, m in enumerate(models):
        P, Q1, Q2, R1, R2, S = (v[k][i] for k in ("P", "Q1", "Q2", "R1", "R2", "S"))
        row = -dx.T + m.Ag @ x.T + (m.Bg2 @ K) @ xt.T + m.Bg1 @ w.T
        D = lhs @ row
        Zn = np.zeros((n, n))
        R1t = bmat([[R1, Zn], [Zn, 3 * R1]])
        R2t = bmat([[R2, Zn], [Zn, 3 * R2]])
        RS = bmat([[R2t, S], [S.T, R2t]])
        base = (D + D.T
                + x @ Q1 @ x.T - x1 @ (Q1 - Q2) @ x1.T - x2 @ Q2 @ x2.T
                + dx @ (h1**2 * R1 + h12**2 * R2) @ dx.T
                - chi1 @ R1t @ chi1.T - chi23 @ RS @ chi23.T
                - v["g"] * (w @ w.T))
        Gz = m.C1 @ x.T + (m.D1 @ K) @ xt.T
        for tau in (h1, h2):
            H = np.hstack([x, h1 * v1, (tau - h1) * v2 + (h2 - tau) * v3])
            T = H @ P @ Hd.T
            Phi = base + T + T.T
            out.append(lmi.LmiBlock(f"analysis-hinf[vertex {i + 1}, tau {tau:.4g}]",
                                    bmat([[Phi, Gz.T], [Gz, -np.eye(nz)]]), -1))
        out.append(lmi.LmiBlock(f"analysis RCC [vertex {i + 1}]", RS, +1))
        for nm, M in (("P", P), ("Q1", Q1), ("Q2", Q2), ("R1", R1), ("R2", R2)):
            out.append(lmi.LmiBlock(f"analysis {nm} > 0 [vertex {i + 1}]", M, +1))
    return out


def _np_block(rows):
    return np.block([[np.asarray(b, dtype=float) for b in r] for r in rows])


def _setup(vehicle, spec, preview):
    models = vertex_models(vehicle, spec, preview)
    sc = lmi.default_scaling(models, spec.umax)
    return [lmi.scale_model(m, sc) for m in models], sc


def _vars(n, nv, common, vertex=()):
    """The functional's multipliers; ``common``: one for both vertices, except the names in ``vertex``
    (e.g. ``("P",)``: a vertex-dependent ``P`` with common ``Q, R, S``)."""
    import cvxpy as cp

    def per(name, shape, symmetric):
        if common and name not in vertex:
            x = cp.Variable(shape, symmetric=symmetric)
            return [x] * nv
        return [cp.Variable(shape, symmetric=symmetric) for _ in range(nv)]

    return dict(P=per("P", (3 * n, 3 * n), True), Q1=per("Q1", (n, n), True), Q2=per("Q2", (n, n), True),
                R1=per("R1", (n, n), True), R2=per("R2", (n, n), True), S=per("S", (2 * n, 2 * n), False))


def _cons(blocks, margin: float = MARGIN):
    """The design module's LMI constraints, with this module's (larger) default margin."""
    from synthesis.design import _constraints

    return _constraints(blocks, margin)


def _run(prob, solver, options):
    import cvxpy as cp

    from synthesis import sdp
    from synthesis.design import SOLVER_PRESETS

    opts = dict(SOLVER_PRESETS.get(solver, {}))
    opts.update(options or {})
    arg = sdp.SuspensionIPM() if solver == sdp.SOLVER_NAME else solver
    try:
        prob.solve(solver=arg, **opts)
        return prob.status
    except cp.error.SolverError as exc:
        log.warning("analysis LMI: %s failed: %s", solver, exc)
        return "solver_error"


def gamma_step(vehicle: VehicleParams, spec: DesignSpec, Z: tuple[np.ndarray, np.ndarray], *, K0: np.ndarray | None = None,
               radius: float | None = None, solver: str = "COPT") -> tuple[np.ndarray, float, str]:
    """One synthesis half-step of the slack iteration: with the descriptor slacks ``Z1, Z2`` fixed the
    analysis LMI is linear in ``K`` and every multiplier, so ``min gamma`` over ``K`` is one SDP (the
    previous ``K`` is feasible, so ``gamma`` never increases).  Alternating it with
    :func:`certify_gain_lmi` (``K`` fixed, ``Z`` free) is a descent on the certified ``gamma``.
    ``radius`` optionally bounds ``||K - K0||_F`` in scaled coordinates.  Returns ``(K, gamma, status)``."""
    import cvxpy as cp

    ms, sc = _setup(vehicle, spec, True)
    n, nv = ms[0].n, len(ms)
    h1, h2 = spec.tau_min / sc.t0, spec.tau_max / sc.t0
    K = cp.Variable((ms[0].Bg2.shape[1], n))
    v = _vars(n, nv, True)
    g = cp.Variable(nonneg=True)
    v.update(Z1=Z[0], Z2=Z[1], g=g)
    cons = _cons(analysis_blocks(ms, K, v, h1, h2, cp.bmat))
    if radius is not None and K0 is not None:
        cons.append(cp.norm(cp.vec(K - sc.gain_to_scaled(np.asarray(K0, float)), order="C")) <= radius)
    prob = cp.Problem(cp.Minimize(g), cons)
    status = _run(prob, solver, None)
    if status not in ("optimal", "optimal_inaccurate") or K.value is None:
        return (None if K0 is None else np.asarray(K0, float)), math.inf, status
    return sc.gain_from_scaled(np.asarray(K.value, float)), math.sqrt(float(g.value)), status


def _fd_jacobian(terms, sc, kt: np.ndarray, f0: np.ndarray, fd_step: float) -> np.ndarray:
    """Forward-difference Jacobian of ``terms(K)`` in the scaled gain ``kt`` (one column per entry)."""
    G = np.zeros((len(f0), kt.size))
    for j in range(kt.size):
        d = np.zeros(kt.size)
        d[j] = fd_step
        G[:, j] = (np.asarray(terms(sc.gain_from_scaled(kt + d.reshape(kt.shape)))) - f0) / fd_step
    return G


def _merit(f: np.ndarray) -> float:
    return float(f[0] + 10.0 * np.sum(np.maximum(f[1:] - 1.0, 0.0)))


def certified_descent(vehicle: VehicleParams, spec: DesignSpec, K0: np.ndarray, Z: tuple[np.ndarray, np.ndarray],
                      gamma_cap: float, terms, *, steps: int = 8, radius: float = 0.3, solver: str = "COPT",
                      fd_step: float = 1e-4) -> tuple[np.ndarray, list[dict]]:
    """Improve ride comfort while **keeping the analysis certificate**: with the descriptor slacks ``Z1, Z2``
    fixed (from a previous :func:`certify_gain_lmi`), the analysis LMI is linear in ``K`` *and* all other
    multipliers, so each step solves one SDP: minimise the linearised comfort objective
    ``terms(K)[0]`` (finite-difference gradient) with a proximal term, subject to the analysis LMI with
    ``gamma <= gamma_cap`` and the linearised bump rows ``terms(K)[1:] <= 1``.  Every accepted iterate is
    certified by the LMI it was solved with; a step that does not decrease the true objective or breaks
    a bump row is rejected and the trust radius halved.  ``K`` is parameterised in the scaled
    coordinates; ``radius`` bounds ``||K - K_prev||_F`` there.
    """
    import cvxpy as cp

    ms, sc = _setup(vehicle, spec, True)
    n, nv = ms[0].n, len(ms)
    h1, h2 = spec.tau_min / sc.t0, spec.tau_max / sc.t0
    kt = sc.gain_to_scaled(np.asarray(K0, float))
    f0 = np.asarray(terms(sc.gain_from_scaled(kt)))
    hist = []
    r = radius
    for it in range(steps):
        G = _fd_jacobian(terms, sc, kt, f0, fd_step)
        K = cp.Variable(kt.shape)
        v = _vars(n, nv, True)
        v.update(Z1=Z[0], Z2=Z[1], g=gamma_cap**2)
        dk = cp.vec(K - kt, order="C")
        cons = _cons(analysis_blocks(ms, K, v, h1, h2, cp.bmat))
        # bump rows: a satisfied row stays below 0.98 (linearised); a violated one must not grow and is
        # pushed down through the objective; acceptance uses the merit J + 10 * sum(violations)
        lim = np.maximum(0.98, f0[1:])
        cons += [f0[1:] + G[1:] @ dk <= lim, cp.norm(dk) <= r]
        wv = 10.0 * (f0[1:] > 1.0)
        gobj = G[0] + wv @ G[1:]
        obj = gobj @ dk + (0.5 * float(np.linalg.norm(gobj)) / r) * cp.sum_squares(dk)
        prob = cp.Problem(cp.Minimize(obj), cons)
        status = _run(prob, solver, None)
        if status not in ("optimal", "optimal_inaccurate") or K.value is None:
            hist.append(dict(step=it, status=status, radius=r))
            r *= 0.5
            continue
        kn = np.asarray(K.value, float)
        fn = np.asarray(terms(sc.gain_from_scaled(kn)))
        ok = _merit(fn) < _merit(f0)
        hist.append(dict(step=it, status=status, radius=r, J=float(fn[0]), bump=[float(x) for x in fn[1:]],
                         accepted=bool(ok)))
        if ok:
            kt, f0 = kn, fn
            r = min(2 * r, radius * 4)
        else:
            r *= 0.5
    return sc.gain_from_scaled(kt), hist


def ride_step(vehicle: VehicleParams, spec: DesignSpec, K0: np.ndarray, Z: tuple[np.ndarray, np.ndarray], terms, *,
              lam: float = 0.3, radius: float = 0.5, prox: float = 0.05, g_scale: float = 70.0,
              bump_cap: float = 0.98, vertex: tuple = VERTEX_P, solver: str = "COPT", fd_step: float = 1e-4,
              gradient: np.ndarray | None = None, f0: np.ndarray | None = None, n_obj: int = 1,
              g_cap: float | None = None):
    """One step of the ``ride`` design's descent: with the descriptor slacks ``Z1, Z2`` fixed the analysis LMI
    is linear in ``K`` and every multiplier, so

        min  g / g_scale + lam * (grad J . dK) / J(K0) + prox * ||dK||^2
        s.t. analysis LMI (Z fixed, gamma^2 = g), linearised bump rows <= max(bump_cap, current),
             ||dK||_F <= radius   (scaled coordinates)     [and gamma <= g_cap if given]

    is one SDP: it lowers the certified gamma and the comfort objective ``J = terms(K)[0]`` together.
    ``terms(K) = [J, bump ratios...]`` (:meth:`synthesis.tune.TuneProblem.comfort_terms`); with ``n_obj > 1``
    the first ``n_obj`` terms are objectives and ``J`` is their maximum (epigraph variable; e.g.
    :meth:`synthesis.tune.TuneProblem.ride_terms`: heave and pitch separately).  The Jacobian is
    taken by finite differences unless ``gradient`` (and ``f0``) are given.  The returned point satisfies the
    analysis LMI *with these slacks*, so its gamma is certified (re-checked by :func:`certify_gain_lmi`,
    which also returns the slacks for the next step).  Returns ``(K, status)`` (``K`` None on failure).
    """
    import cvxpy as cp

    ms, sc = _setup(vehicle, spec, True)
    n, nv = ms[0].n, len(ms)
    h1, h2 = spec.tau_min / sc.t0, spec.tau_max / sc.t0
    kt = sc.gain_to_scaled(np.asarray(K0, float))
    f0 = np.asarray(terms(np.asarray(K0, float)) if f0 is None else f0, float)
    G = gradient
    if G is None:
        G = _fd_jacobian(terms, sc, kt, f0, fd_step)
    K = cp.Variable(kt.shape)
    g = cp.Variable(nonneg=True)
    v = _vars(n, nv, True, vertex)
    v.update(Z1=Z[0], Z2=Z[1], g=g)
    dk = cp.vec(K - kt, order="C")
    cons = _cons(analysis_blocks(ms, K, v, h1, h2, cp.bmat))
    k = n_obj
    cons += [f0[k:] + G[k:] @ dk <= np.maximum(bump_cap, f0[k:]), cp.norm(dk) <= radius]
    if k == 1:
        lin = (G[0] @ dk) / f0[0]
    else:
        t = cp.Variable()
        J0 = float(np.max(f0[:k]))
        cons += [f0[j] + G[j] @ dk <= J0 + J0 * t for j in range(k)]
        lin = t
    if g_cap is not None:                  # comfort only, the certified gamma kept below g_cap
        cons.append(g <= g_cap**2)
    obj = g / g_scale + lam * lin + prox * cp.sum_squares(dk)
    prob = cp.Problem(cp.Minimize(obj), cons)
    status = _run(prob, solver, None)
    if status not in ("optimal", "optimal_inaccurate") or K.value is None:
        return None, status
    return sc.gain_from_scaled(np.asarray(K.value, float)), status


def certify_gain_lmi(vehicle: VehicleParams, spec: DesignSpec, K: np.ndarray, *, preview: bool = True,
                     solver: str = "CLARABEL", options: dict | None = None,
                     common: bool = False, retries: int = 2, fallback: str | None = None,
                     vertex: tuple = ()) -> AnalysisResult:
    """Smallest ``gamma`` the module's criterion certifies for the physical gain ``K`` (2 x n).

    Every LMI is recomputed in numpy at the returned point (``margins``, negative = holds); the result is
    only reported as verified when all hold.  When the solver's point fails the re-check (a first-order
    accurate solver can leave eigenvalues ~ +1e-6), the SDP is solved again with a 10x larger
    strictness margin, up to ``retries`` times.  ``common``: one functional for both vertices, except the
    multipliers named in ``vertex`` (``("P",)``: vertex-dependent ``P``, see :data:`VERTEX_P`).
    ``fallback``: a second solver used when ``solver`` ends with an error (COPT's barrier stops with
    ``solver_error`` on some tuned gains where SUSPENSION_IPM still solves, in ~1 min).
    """
    t0 = time.perf_counter()
    r = None
    for sv, op in ((solver, options), (fallback, None)):
        if sv is None or (r is not None and sv == solver):
            continue
        if r is not None:
            log.info("analysis LMI: %s gave no verified point (%s); trying %s", solver, r.status, sv)
        margin = MARGIN
        for _ in range(retries + 1):
            r = _certify_once(vehicle, spec, K, preview, sv, op, common, margin, t0, vertex)
            if r.verified or r.status in ("infeasible", "solver_error"):
                break
            log.info("analysis LMI: point fails the numpy re-check at margin %.0e; retrying", margin)
            margin *= 10
        if r.verified or r.status == "infeasible":
            return r
    return r


def _certify_once(vehicle, spec, K, preview, solver, options, common, margin, t0, vertex=()) -> AnalysisResult:
    import cvxpy as cp

    ms, sc = _setup(vehicle, spec, preview)
    Kt = sc.gain_to_scaled(np.asarray(K, dtype=float))
    n, nv = ms[0].n, len(ms)
    h1, h2 = spec.tau_min / sc.t0, spec.tau_max / sc.t0
    v = _vars(n, nv, common, vertex)
    v.update(Z1=cp.Variable((n, n)), Z2=cp.Variable((n, n)), g=cp.Variable(nonneg=True))
    prob = cp.Problem(cp.Minimize(v["g"]), _cons(analysis_blocks(ms, Kt, v, h1, h2, cp.bmat), margin))
    t1 = time.perf_counter()
    status = _run(prob, solver, options)
    t_solve = time.perf_counter() - t1
    nvar = int(sum(x.size for x in prob.variables()))
    size = 8 * n + ms[0].Bg1.shape[1] + ms[0].C1.shape[0]
    if status not in ("optimal", "optimal_inaccurate") or v["g"].value is None:
        return AnalysisResult(math.inf, status, t_solve, time.perf_counter() - t0, nvar, size, solver=solver)
    val = {k: ([np.asarray(x.value, float) for x in v[k]] if isinstance(v[k], list) else
               (float(v[k].value) if k == "g" else np.asarray(v[k].value, float))) for k in v}
    margins = {}
    for b in analysis_blocks(ms, Kt, val, h1, h2, _np_block):
        M = np.asarray(b.matrix, float)
        e = np.linalg.eigvalsh((M + M.T) / 2)
        margins[b.name] = float(e.max()) if b.sign < 0 else float(-e.min())
    gamma = math.sqrt(val["g"])
    log.info("analysis LMI: gamma = %.5g (%s, %.2f s solve)", gamma, status, t_solve)
    return AnalysisResult(gamma, status, t_solve, time.perf_counter() - t0, nvar, size, margins,
                          Z=(val["Z1"], val["Z2"]), solver=solver)
