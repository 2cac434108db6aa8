"""Design methods beside the paper's Theorem 2, both for Controller I's class ``u(t) = K xg(t - tau(t))``.

* ``method="paper"``: :func:`synthesis.design.design` (Theorem 2 as published / its reduced form).
* ``method="rcc"``: minimise ``gamma`` subject to the descriptor / Jensen / reciprocally-convex criterion
  of :mod:`synthesis.wirtinger` (every vertex), the generalised-H2 constraint rows of the spec
  (``design.w_l2_bound``) and, on the actuator rows, the same bound for the energy of the paper's bump
  (:data:`BUMP_W_L2`), so that ``|u_i| <= umax`` is certified for the bump run without relying on
  the plant's saturation.  One SDP.
* ``method="comfort"``: ride comfort with a certified H-infinity bound, in three steps
  (:func:`design_comfort`): (1) the ``rcc`` gain as the start; (2) a direct tuning of ``K``
  (:mod:`synthesis.tune`) that minimises the stationary RMS body heave / pitch acceleration on the ISO 8608
  class-B road (exact delays, constant-delay and mass grid) subject to ``sigma_max(w -> z1) <= hinf_cap``
  on the grid and the bump's force / deflection / tyre-load peaks below their limits; (3) the analysis
  LMI of :mod:`synthesis.analysis` with ``K`` fixed (Wirtinger + reciprocally convex, augmented
  functional, free descriptor slacks), which certifies ``gamma`` for every **time-varying**
  ``tau(t)`` in ``[tau_min, tau_max]`` and every mass: that LMI is the design's guarantee.
  (The earlier mixed H2/H-infinity LMI of this name ended ``optimal_inaccurate`` and failed its numpy
  re-check; its H2 functional is kept as :func:`synthesis.wirtinger.h2_lmis`.)
* ``method="ride"`` (:func:`design_ride`): the ``comfort`` tuning, then a descent whose every step is one
  SDP of the analysis LMI with the descriptor slacks fixed (:func:`synthesis.analysis.ride_step`), lowering
  the certified gamma and the RMS objective together until ``gamma <= 8.45``; the analysis uses a
  vertex-dependent ``P`` (:data:`synthesis.analysis.VERTEX_P`).  The guarantee is that LMI (K fixed).

What each guarantee covers is stated in the artifact (``design_extra["covers"]``).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from suspension.errors import InfeasibleSpecError, SolverError
from synthesis import sdp, wirtinger as W
from synthesis.design import (CONTROLLERS, SOLVER_PRESETS, GainDesign, SolveInfo, _constraints,
                              _np_block, _scaled_models)
from synthesis.spec import DesignSpec
from vehicle.halfcar import AUG_STATE_NAMES, AUG_STATE_UNITS
from vehicle.params import VehicleParams

__all__ = ["METHODS", "BUMP_W_L2", "MethodOptions", "RideOptions", "design_method", "design_comfort",
           "design_ride"]

log = logging.getLogger(__name__)

#: design methods: name -> one-line description
METHODS = {
    "paper": "Theorem 2 of Pang et al. (2019), as published (reduced form)",
    "rcc": "H-infinity, descriptor + Jensen + reciprocally convex combination (Park-Ko-Jeong 2011)",
    "hinf": "lowest certified gamma: rcc start, slack iteration on the fixed-K Wirtinger/RCC analysis LMI, "
            "certified bump-row descent",
    "comfort": "RMS-tuned gain (exact delays, H-inf cap, bump rows) certified by the fixed-K Wirtinger/RCC "
               "analysis LMI",
    "ride": "RMS-tuned gain, then a certified descent on gamma and comfort together (fixed-K Wirtinger/RCC "
            "analysis LMI with a vertex-dependent P)",
}

#: ``||dzrf||_2`` of the paper's bump (eq. 63), m/s sqrt(s): the actuator rows are certified for it
BUMP_W_L2 = 0.35124


def _json_safe(x):
    """``x`` with non-finite floats as None (gain.json is written with ``allow_nan=False``)."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _json_safe(y) for k, y in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(y) for y in x]
    return x


@dataclass(frozen=True)
class MethodOptions:
    """Tuning of the ``rcc`` / ``comfort`` methods (defaults are the delivered design)."""

    eps: float = 0.003                 # descriptor parameter (s, scaled coordinates)
    common: bool = True                # one functional for both vertices (vertex-dependent: same gamma, slower)
    u_w_l2_bound: float | None = BUMP_W_L2   # energy for the actuator rows (None: the spec's w_l2_bound)
    gamma_cap_factor: float = 1.02     # comfort: gamma <= factor * gamma_rcc
    q_phi: float = 1.0                 # comfort: pitch weight of the H2 output (heave weight 1)


def _solve(prob, solver: str, options: dict | None):
    import cvxpy as cp

    opts = dict(SOLVER_PRESETS.get(solver, {}))
    opts.update(options or {})
    arg = sdp.SuspensionIPM() if solver == sdp.SOLVER_NAME else solver
    t0 = time.perf_counter()
    try:
        prob.solve(solver=arg, **opts)
        status = prob.status
    except cp.error.SolverError as exc:
        log.warning("%s failed: %s", solver, exc)
        status = "solver_error"
    return status, time.perf_counter() - t0, opts


def _vars(n: int, nv: int, common: bool):
    import cvxpy as cp

    def mat(symmetric: bool):
        if common:
            x = cp.Variable((n, n), symmetric=symmetric)
            return [x] * nv
        return [cp.Variable((n, n), symmetric=symmetric) for _ in range(nv)]

    return dict(P=mat(True), Q1=mat(True), Q2=mat(True), R1=mat(True), R2=mat(True), S12=mat(False))


def _gh2(ms, v, spec: DesignSpec, opts: MethodOptions, bmat):
    out = []
    if spec.gh2:
        out += W.gh2_rows(ms, v, float(spec.w_l2_bound), bmat, rows=(0, 1, 2, 3))
    wu = opts.u_w_l2_bound if opts.u_w_l2_bound is not None else (float(spec.w_l2_bound) if spec.gh2 else None)
    if wu is not None:
        out += W.gh2_rows(ms, v, float(wu), bmat, rows=(4, 5))
    return out


def _h2_outputs(ms, q_phi: float):
    Wq = np.diag([1.0, q_phi])
    return [Wq @ m.C1 for m in ms], [Wq @ m.D1 for m in ms]


def _val(x):
    return None if x is None else np.asarray(x.value, dtype=float)


def _margins(blocks) -> dict[str, float]:
    out = {}
    for b in blocks:
        Mx = np.asarray(b.matrix, dtype=float)
        e = np.linalg.eigvalsh((Mx + Mx.T) / 2)
        out[b.name] = float(e.max()) if b.sign < 0 else float(-e.min())
    return out


def design_method(p: VehicleParams, spec: DesignSpec, controller: str = "I", method: str = "rcc", *,
                  solver: str = "CLARABEL", options: dict | None = None, opts: MethodOptions | None = None,
                  verbose: bool = False) -> GainDesign:
    """Solve the ``rcc`` design (module docstring) for a delayed controller (``I`` or ``II``); ``hinf`` and
    ``comfort`` are passed to :func:`design_comfort` (Controller I).

    Every LMI is recomputed in numpy from the returned variables (``lmi_margins``, negative = holds).

    Raises
    ------
    InfeasibleSpecError, SolverError
    """
    import cvxpy as cp

    if method in ("comfort", "hinf"):
        return design_comfort(p, spec, controller, solver=solver, opts=opts, direct=(method == "comfort"))
    if method == "ride":
        return design_ride(p, spec, controller, solver=solver, opts=opts)
    if method != "rcc":
        raise ValueError(f"method = {method!r}: expected 'rcc', 'hinf', 'comfort' or 'ride' "
                         f"(or 'paper' via synthesis.design)")
    if controller not in CONTROLLERS or not CONTROLLERS[controller]["delay"]:
        raise ValueError(f"controller = {controller!r}: method {method!r} designs a delayed controller (I or II)")
    opts = opts or MethodOptions()
    c = CONTROLLERS[controller]
    ms, sc = _scaled_models(p, spec, c["preview"])
    n, nv = ms[0].n, len(ms)
    h1, h2 = spec.tau_min, spec.tau_max
    t_start = time.perf_counter()

    # ---- minimal gamma on the rcc criterion
    v = W.RccVars(X=cp.Variable((n, n)), K=cp.Variable((2, n)), g=cp.Variable(nonneg=True), **_vars(n, nv, opts.common))
    blocks = W.rcc_lmis(ms, v, h1, h2, opts.eps, cp.bmat, np.zeros, np.eye) + _gh2(ms, v, spec, opts, cp.bmat)
    prob = cp.Problem(cp.Minimize(v.g), _constraints(blocks))
    status, t_a, used = _solve(prob, solver, options)
    iters = [getattr(prob.solver_stats, "num_iters", None)]
    nvar = int(sum(x.size for x in prob.variables()))
    if status in ("infeasible", "infeasible_inaccurate"):
        raise InfeasibleSpecError(f"Controller {controller}/{method}: the rcc criterion with the constraint rows is "
                                  f"infeasible for tau in [{spec.tau_min_ms}, {spec.tau_max_ms}] ms")
    if status not in ("optimal", "optimal_inaccurate") or v.g.value is None:
        raise SolverError(f"Controller {controller}/{method}: solver {solver} ended with status {status!r}")
    g_rcc = float(v.g.value)
    final_v, extra = v, {"gamma_rcc": math.sqrt(g_rcc), "eps": opts.eps, "common": opts.common,
                                        "u_w_l2_bound": opts.u_w_l2_bound}
    n_lmis = len(blocks)
    t_b = 0.0
    # ---- numpy re-check of every LMI at the returned point
    vals = W.RccVars(X=_val(final_v.X), K=_val(final_v.K), g=float(final_v.g.value),
                     **{k: [_val(x) for x in getattr(final_v, k)] for k in ("P", "Q1", "Q2", "R1", "R2", "S12")})
    nb = W.rcc_lmis(ms, vals, h1, h2, opts.eps, _np_block, np.zeros, np.eye) + _gh2(ms, vals, spec, opts, _np_block)
    margins = _margins(nb)
    worst = max(margins, key=margins.get)
    if margins[worst] >= 0:
        raise SolverError(f"Controller {controller}/{method}: returned point violates {worst} "
                          f"(eigenvalue {margins[worst]:.3g} >= 0) when recomputed in numpy")
    K = sc.gain_from_scaled(vals.K @ np.linalg.inv(vals.X))
    gamma = float(math.sqrt(vals.g))
    wall = time.perf_counter() - t_start
    info = SolveInfo(solver=solver, status=status, iterations=int(sum(i or 0 for i in iters)), setup_time_s=wall - t_a - t_b,
                     solve_time_s=t_a + t_b, wall_time_s=wall, formulation=f"{method} (descriptor, Jensen + RCC)",
                     n_variables=nvar, n_lmis=n_lmis, options=used)
    log.info("Controller %s/%s: gamma = %.5g (%s, %.1f s)", controller, method, gamma, status, wall)
    names = AUG_STATE_NAMES if c["preview"] else None
    from vehicle.halfcar import STATE_NAMES, STATE_UNITS

    return GainDesign(controller=controller, K=K, state_names=names or STATE_NAMES,
                      state_units=AUG_STATE_UNITS if c["preview"] else STATE_UNITS, gamma=gamma,
                      preview=c["preview"], delay_certified=(spec.tau_min, spec.tau_max),
                      masses=(spec.ms_min, spec.ms_max),
                      w_l2_bound=float(spec.w_l2_bound) if spec.gh2 else None, solve=info, lmi_margins=margins,
                      method=method, extra=extra)


def _analysis_solver(solver: str | None) -> str:
    import cvxpy as cp

    if solver and solver != "CLARABEL":
        return solver
    # COPT's SDP barrier solves the 83 x 83 analysis LMIs in ~2 s (Clarabel ~100 s, SUSPENSION_IPM ~50 s)
    return "COPT" if "COPT" in cp.installed_solvers() else sdp.SOLVER_NAME


def design_comfort(p: VehicleParams, spec: DesignSpec, controller: str = "I", *, solver: str | None = None,
                   opts: MethodOptions | None = None, settings=None, K0: np.ndarray | None = None,
                   gamma_target: float = 8.45, gamma_cap: float = 8.5, vk_steps: int = 12,
                   comfort_steps: int = 10, direct: bool = False) -> GainDesign:
    """The ``comfort`` design (module docstring).

    1. start: the ``rcc`` gain (or ``K0``), certified by :func:`synthesis.analysis.certify_gain_lmi`;
    2. slack iteration (:func:`synthesis.analysis.gamma_step`, at most ``vk_steps``): with the descriptor
       slacks fixed the analysis LMI is convex in ``K``; alternating it with the analysis (``K`` fixed)
       lowers the certified gamma monotonically, until ``gamma <= gamma_target``;
    3. certified comfort descent (:func:`synthesis.analysis.certified_descent`, ``comfort_steps``): the RMS
       objective of :mod:`synthesis.tune` linearised, subject to the analysis LMI with ``gamma <= gamma_cap``
       and the linearised bump rows; every accepted iterate is certified;
    4. the final analysis LMI (``K`` fixed) gives the reported gamma; every LMI is re-checked in numpy.

    ``direct=True`` replaces 2-3 by the unconstrained direct tuning (:func:`synthesis.tune.tune_gain`),
    whose gain the analysis then certifies at whatever gamma it can (better comfort, larger gamma).
    ``solver`` is the analysis SDPs' solver (default COPT if installed, else SUSPENSION_IPM).

    Raises
    ------
    SolverError
        the analysis LMI is infeasible for the gain or fails its numpy re-check.
    """
    from synthesis.analysis import certified_descent, certify_gain_lmi, gamma_step
    from synthesis.tune import TuneProblem, TuneSettings, tune_gain

    if controller != "I":
        raise ValueError(f"controller = {controller!r}: methods 'hinf' / 'comfort' tune the preview controller I")
    method = "comfort" if direct else "hinf"
    # comfort: the setting whose gain the analysis LMI certifies with COPT (METHODS.md: without the small-gain
    # cap, or with more pitch weight, the tuned gains were not certifiable by COPT / SUSPENSION_IPM)
    settings = settings or (TuneSettings(w_phi=1.5, hinf_cap=8.45, sg_cap=0.25, maxiter=600) if direct
                            else TuneSettings(w_phi=1.7))
    asolver = _analysis_solver(solver)
    t_start = time.perf_counter()
    t_rcc = 0.0
    if K0 is None:
        d0 = design_method(p, spec, controller, "rcc", opts=opts)
        K0, t_rcc, g_rcc = d0.K, d0.solve.wall_time_s, d0.gamma
    else:
        g_rcc = math.nan
    trace: list[dict] = []
    t1 = time.perf_counter()
    pb = TuneProblem(p, spec, settings)
    if direct:
        tr = tune_gain(p, spec, K0, settings, problem=pb)
        K = tr.K
        a = certify_gain_lmi(p, spec, K, solver=asolver, common=True,
                             fallback=sdp.SOLVER_NAME if asolver != sdp.SOLVER_NAME else "CLARABEL")
        trace.append(dict(stage="tune", w_phi=settings.w_phi, J=tr.objective, evaluations=tr.n_eval,
                          time_s=tr.time_s, gamma=a.gamma, status=a.status, verified=a.verified))
    else:
        K = np.asarray(K0, float)
        a = certify_gain_lmi(p, spec, K, solver=asolver, common=True)
        if getattr(a, "Z", None) is None or not math.isfinite(a.gamma):
            raise SolverError(f"Controller I/{method}: the analysis LMI of the start gain ended with status "
                              f"{a.status!r} ({asolver}); these 83 x 83 SDPs need COPT (pip install coptpy): "
                              f"SUSPENSION_IPM fails on them and Clarabel takes minutes (synthesis/METHODS.md)")
        trace.append(dict(stage="start", gamma=a.gamma, verified=a.verified))
        for it in range(vk_steps):
            if a.verified and a.gamma <= gamma_target:
                break
            if getattr(a, "Z", None) is None:
                break
            K1, _, _ = gamma_step(p, spec, a.Z, solver=asolver)
            if K1 is None:
                break
            a1 = certify_gain_lmi(p, spec, K1, solver=asolver, common=True)
            trace.append(dict(stage="slack", step=it, gamma=a1.gamma, verified=a1.verified))
            if not (a1.verified and a1.gamma < a.gamma * (1 - 1e-4)):
                break
            K, a = K1, a1
        if comfort_steps > 0 and a.verified and a.gamma <= gamma_cap:
            K1, hist = certified_descent(p, spec, K, a.Z, gamma_cap, pb.comfort_terms, steps=comfort_steps,
                                         solver=asolver)
            trace += [dict(stage="comfort", **h) for h in hist]
            a1 = certify_gain_lmi(p, spec, K1, solver=asolver, common=True)
            if a1.verified and a1.gamma <= gamma_cap * (1 + 1e-6):
                K, a = K1, a1
    t_search = time.perf_counter() - t1
    if not math.isfinite(a.gamma):
        raise SolverError(f"Controller I/{method}: the analysis LMI ({asolver}) ended with status {a.status!r}")
    if not a.verified:
        worst = max(a.margins, key=a.margins.get)
        raise SolverError(f"Controller I/{method}: analysis point violates {worst} "
                          f"(eigenvalue {a.margins[worst]:.3g} >= 0) when recomputed in numpy")
    _, info_t = pb.evaluate(K)
    wall = time.perf_counter() - t_start
    info = SolveInfo(solver=a.solver or asolver, status=a.status, iterations=len(trace) or None, setup_time_s=t_rcc,
                     solve_time_s=t_search, wall_time_s=wall,
                     formulation="hinf (rcc start, slack iteration, certified bump/comfort descent; fixed-K "
                                 "Wirtinger/RCC analysis LMI)" if not direct else
                                 "comfort (rcc start, direct RMS tuning; fixed-K Wirtinger/RCC analysis LMI)",
                     n_variables=a.n_variables, n_lmis=len(a.margins), options={})

    trace = _json_safe(trace)
    extra = {
        "gamma_rcc_start": _json_safe(g_rcc), "rcc_time_s": t_rcc, "search_time_s": t_search,
        "analysis_time_s": a.wall_time_s, "analysis_lmi_size": a.lmi_size, "direct": direct,
        "gamma_target": gamma_target, "gamma_cap": gamma_cap, "trace": trace,
        "tune": {"hinf_cap": settings.hinf_cap,
                 "sg_cap": settings.sg_cap if math.isfinite(settings.sg_cap) else None, "taus_hinf_s": list(settings.taus_hinf),
                 "taus_rms_s": list(settings.taus_rms), "bump_margin": settings.bump_margin,
                 "w_phi": settings.w_phi},
        "predicted_rms_ratio_worst": {"d2zc": info_t["rz"], "d2phi": info_t["rp"]},
        "hinf_grid_worst": info_t["hinf"],
        "bump_predicted_worst": {"u_N": info_t["bump_u"], "defl_ratio": info_t["bump_defl"],
                                 "tyre_ratio": info_t["bump_tyre"]},
    }
    log.info("Controller I/%s: certified gamma = %.5g (search %.1f s)", method, a.gamma, t_search)
    from vehicle.halfcar import AUG_STATE_NAMES, AUG_STATE_UNITS

    return GainDesign(controller="I", K=K, state_names=AUG_STATE_NAMES, state_units=AUG_STATE_UNITS,
                      gamma=float(a.gamma), preview=True, delay_certified=(spec.tau_min, spec.tau_max),
                      masses=(spec.ms_min, spec.ms_max), w_l2_bound=None, solve=info, lmi_margins=a.margins,
                      method=method, extra=extra)


@dataclass(frozen=True)
class RideOptions:
    """Settings of the ``ride`` design (:func:`design_ride`); the defaults are the delivered design."""

    w_phi: float = 1.5                 # pitch weight of the RMS objective (tuning and descent)
    hinf_cap: float = 8.45             # constant-delay H-inf cap of the tuning (tau in {5, 7.5, 10} ms)
    sg_cap: float = 0.25               # small-gain cap of the tuning (synthesis/tune.py)
    tune_iter: int = 600               # L-BFGS iterations of the tuning
    gamma_target: float = 8.45         # descent until the certified gamma is below this
    steps: int = 24                    # at most this many descent steps (each: one K-step SDP + one analysis)
    lam: tuple = (0.3, 0.1)            # comfort weight of a step (synthesis.analysis.ride_step): lam[0] while
    lam_switch: float = 8.6            # ... the certified gamma is above lam_switch, lam[1] below
    radius: float = 0.5                # trust radius of a step (scaled coordinates)
    vertex: tuple = ("P",)             # vertex-dependent multipliers of the analysis LMI


def design_ride(p: VehicleParams, spec: DesignSpec, controller: str = "I", *, solver: str | None = None,
                opts: MethodOptions | None = None, ride: RideOptions | None = None,
                K0: np.ndarray | None = None) -> GainDesign:
    """The ``ride`` design (synthesis/METHODS.md):

    1. start: the ``rcc`` gain (or ``K0``);
    2. direct RMS tuning (:func:`synthesis.tune.tune_gain`, the ``comfort`` method's settings: constant-delay
       H-infinity cap, small-gain cap, bump rows);
    3. analysis LMI (``K`` fixed, vertex-dependent ``P``: 9.38 instead of 9.95 for the tuned gain) for the
       certified gamma and the descriptor slacks;
    4. certified descent (:func:`synthesis.analysis.ride_step`): one SDP per step lowers gamma and the
       comfort objective together, each iterate re-certified by 3., until ``gamma <= gamma_target``.

    The reported gamma is the analysis LMI of the final gain, every LMI re-checked in numpy.

    Raises
    ------
    SolverError
        the analysis LMI fails for the tuned gain (or its numpy re-check fails).
    """
    from synthesis.analysis import certify_gain_lmi, ride_step
    from synthesis.tune import TuneProblem, TuneSettings, tune_gain

    if controller != "I":
        raise ValueError(f"controller = {controller!r}: method 'ride' tunes the preview controller I")
    ro = ride or RideOptions()
    asolver = _analysis_solver(solver)
    t_start = time.perf_counter()
    t_rcc, g_rcc = 0.0, math.nan
    if K0 is None:
        d0 = design_method(p, spec, controller, "rcc", opts=opts)
        K0, t_rcc, g_rcc = d0.K, d0.solve.wall_time_s, d0.gamma
    settings = TuneSettings(w_phi=ro.w_phi, hinf_cap=ro.hinf_cap, sg_cap=ro.sg_cap, maxiter=ro.tune_iter)
    t1 = time.perf_counter()
    pb = TuneProblem(p, spec, settings)
    tr = tune_gain(p, spec, K0, settings, problem=pb)
    t_tune = time.perf_counter() - t1

    def cert(K):
        return certify_gain_lmi(p, spec, K, solver=asolver, common=True, vertex=tuple(ro.vertex))

    t2 = time.perf_counter()
    K = tr.K
    a = cert(K)
    if getattr(a, "Z", None) is None or not math.isfinite(a.gamma):
        raise SolverError(f"Controller I/ride: the analysis LMI of the tuned gain ended with status {a.status!r} "
                          f"({asolver})")
    trace = [dict(stage="tune", J=tr.objective, evaluations=tr.n_eval, time_s=tr.time_s, gamma=a.gamma,
                  verified=a.verified)]
    r = ro.radius
    for it in range(ro.steps):
        if a.verified and a.gamma <= ro.gamma_target:
            break
        lam = ro.lam[0] if a.gamma > ro.lam_switch else ro.lam[1]
        K1, st = ride_step(p, spec, K, a.Z, pb.comfort_terms, lam=lam, radius=r, vertex=tuple(ro.vertex),
                           solver=asolver)
        if K1 is None:
            trace.append(dict(stage="descent", step=it, status=st, radius=r))
            r *= 0.5
            continue
        a1 = cert(K1)
        f1 = pb.comfort_terms(K1)
        trace.append(dict(stage="descent", step=it, status=st, lam=lam, radius=r, gamma=a1.gamma, verified=a1.verified,
                          J=float(f1[0]), bump=[float(x) for x in f1[1:]]))
        if a1.verified and getattr(a1, "Z", None) is not None:
            K, a = K1, a1
        else:
            r *= 0.5
    t_desc = time.perf_counter() - t2
    if not math.isfinite(a.gamma):
        raise SolverError(f"Controller I/ride: the analysis LMI ({asolver}) ended with status {a.status!r}")
    if not a.verified:
        worst = max(a.margins, key=a.margins.get)
        raise SolverError(f"Controller I/ride: analysis point violates {worst} "
                          f"(eigenvalue {a.margins[worst]:.3g} >= 0) when recomputed in numpy")
    _, info_t = pb.evaluate(K)
    rz, rp = pb._ride_ratios(K)
    wall = time.perf_counter() - t_start
    info = SolveInfo(solver=a.solver or asolver, status=a.status, iterations=len(trace), setup_time_s=t_rcc,
                     solve_time_s=t_tune + t_desc, wall_time_s=wall,
                     formulation="ride (rcc start, direct RMS tuning, certified gamma/comfort descent; fixed-K "
                                 "Wirtinger/RCC analysis LMI, vertex-dependent P)",
                     n_variables=a.n_variables, n_lmis=len(a.margins), options={})


    extra = _json_safe({
        "gamma_rcc_start": g_rcc, "rcc_time_s": t_rcc, "tune_time_s": t_tune, "descent_time_s": t_desc,
        "analysis_time_s": a.wall_time_s, "analysis_lmi_size": a.lmi_size, "analysis_vertex": list(ro.vertex),
        "gamma_target": ro.gamma_target, "trace": trace,
        "tune": {"hinf_cap": settings.hinf_cap, "sg_cap": settings.sg_cap, "taus_hinf_s": list(settings.taus_hinf),
                 "taus_rms_s": list(settings.taus_rms), "bump_margin": settings.bump_margin,
                 "w_phi": settings.w_phi, "maxiter": settings.maxiter},
        "descent": {"lam": list(ro.lam), "lam_switch": ro.lam_switch, "radius": ro.radius, "steps": ro.steps},
        "predicted_rms_ratio_worst": {"d2zc": info_t["rz"], "d2phi": info_t["rp"]},
        "predicted_rms_ratio_mean": {"d2zc": float(rz.mean()), "d2phi": float(rp.mean())},
        "hinf_grid_worst": info_t["hinf"],
        "bump_predicted_worst": {"u_N": info_t["bump_u"], "defl_ratio": info_t["bump_defl"],
                                 "tyre_ratio": info_t["bump_tyre"]},
    })
    log.info("Controller I/ride: certified gamma = %.5g (tune %.1f s, descent %.1f s)", a.gamma, t_tune, t_desc)
    from vehicle.halfcar import AUG_STATE_NAMES, AUG_STATE_UNITS

    return GainDesign(controller="I", K=K, state_names=AUG_STATE_NAMES, state_units=AUG_STATE_UNITS,
                      gamma=float(a.gamma), preview=True, delay_certified=(spec.tau_min, spec.tau_max),
                      masses=(spec.ms_min, spec.ms_max), w_l2_bound=None, solve=info, lmi_margins=a.margins,
                      method="ride", extra=extra)
