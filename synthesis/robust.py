"""Design methods beside the paper's Theorem 2, both for Controller I's class ``u(t) = K xg(t - tau(t))``.

* ``method="paper"``: :func:`synthesis.design.design` (Theorem 2 as published / its reduced form).
* ``method="rcc"``: minimise ``gamma`` subject to the descriptor / Jensen / reciprocally-convex criterion
  of :mod:`synthesis.wirtinger` (every vertex), the generalised-H2 constraint rows of the spec
  (``design.w_l2_bound``) and, on the actuator rows, the same bound for the energy of the paper's bump
  (:data:`BUMP_W_L2`), so that ``|u_i| <= umax`` is certified for the bump run without relying on
  the plant's saturation.  One SDP.
* ``method="ride"``: the shipped ride-comfort design with a certified H-infinity bound for every
  time-varying ``tau(t)`` (:mod:`synthesis.ride`: tuning with exact gradients, certified descent on the
  channel Krasovskii LMI of :mod:`synthesis.channel`).

What each guarantee covers is stated in the artifact (``design_extra["covers"]``).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sdpipm import cvxpy_interface as sdp
from suspension_core.errors import InfeasibleSpecError, SolverError
from suspension_core.params import DesignSpec, VehicleParams
from synthesis import lmi
from synthesis import wirtinger as W
from synthesis.design import CONTROLLERS, MARGIN, SOLVER_PRESETS, GainDesign, SolveInfo, scaled_models
from vehicle.halfcar import AUG_STATE_NAMES, AUG_STATE_UNITS

__all__ = ["METHODS", "BUMP_W_L2", "MethodOptions", "design_method"]

log = logging.getLogger(__name__)

#: design methods: name -> one-line description
METHODS = {
    "paper": "Theorem 2 of Pang et al. (2019), as published (reduced form)",
    "rcc": "H-infinity, descriptor + Jensen + reciprocally convex combination (Park-Ko-Jeong 2011)",
    "ride": "the shipped design: RMS-tuned gain (exact gradients), then a certified descent on gamma and comfort "
            "(fixed-K channel Krasovskii LMI, time-varying tau(t), Clarabel)",
}

#: ``||dzrf||_2`` of the paper's bump (eq. 63), m/s sqrt(s): the actuator rows are certified for it
BUMP_W_L2 = 0.35124


@dataclass(frozen=True)
class MethodOptions:
    """Tuning of the ``rcc`` / ``comfort`` methods (defaults are the delivered design)."""

    eps: float = 0.003                 # descriptor parameter (s, scaled coordinates)
    common: bool = True                # one functional for both vertices (vertex-dependent: same gamma, slower)
    u_w_l2_bound: float | None = BUMP_W_L2   # energy for the actuator rows (None: the spec's w_l2_bound)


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


def _val(x):
    return None if x is None else np.asarray(x.value, dtype=float)


def design_method(p: VehicleParams, spec: DesignSpec, controller: str = "I", method: str = "rcc", *,
                  solver: str = "CLARABEL", options: dict | None = None, opts: MethodOptions | None = None,
                  verbose: bool = False, on_progress: Callable[[int, int, str], None] | None = None,
                  ride_options=None, ride_warm_start=None) -> GainDesign:
    """Solve the ``rcc`` design (module docstring) for a delayed controller (``I`` or ``II``); ``ride`` is
    passed to :func:`synthesis.ride.design_ride` (Controller I) with ``on_progress`` (its stages) and
    ``ride_options`` (:class:`synthesis.ride.RideOptions`, default the shipped design) and ``ride_warm_start``
    (its ``K_warm``: a second start gain of the tuning).

    Every LMI is recomputed in numpy from the returned variables (``lmi_margins``, negative = holds).

    Raises
    ------
    InfeasibleSpecError, SolverError
    """
    import cvxpy as cp

    if method == "ride":
        from synthesis.ride import design_ride

        return design_ride(p, spec, controller, solver=solver, on_progress=on_progress, options=ride_options,
                           K_warm=ride_warm_start)
    if method != "rcc":
        raise ValueError(f"method = {method!r}: expected 'rcc' or 'ride' "
                         f"(or 'paper' via synthesis.design)")
    if controller not in CONTROLLERS or not CONTROLLERS[controller]["delay"]:
        raise ValueError(f"controller = {controller!r}: method {method!r} designs a delayed controller (I or II)")
    opts = opts or MethodOptions()
    c = CONTROLLERS[controller]
    ms, sc = scaled_models(p, spec, c["preview"])
    n, nv = ms[0].n, len(ms)
    h1, h2 = spec.tau_min, spec.tau_max
    t_start = time.perf_counter()

    # ---- minimal gamma on the rcc criterion
    v = W.RccVars(X=cp.Variable((n, n)), K=cp.Variable((2, n)), g=cp.Variable(nonneg=True), **_vars(n, nv, opts.common))
    blocks = W.rcc_lmis(ms, v, h1, h2, opts.eps, cp.bmat, np.zeros, np.eye) + _gh2(ms, v, spec, opts, cp.bmat)
    prob = cp.Problem(cp.Minimize(v.g), lmi.cvx_constraints(blocks, MARGIN))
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
    nb = (W.rcc_lmis(ms, vals, h1, h2, opts.eps, lmi.np_block, np.zeros, np.eye)
          + _gh2(ms, vals, spec, opts, lmi.np_block))
    margins = lmi.numpy_margins(nb)
    worst = max(margins, key=lambda k: margins[k])
    if margins[worst] >= 0:
        raise SolverError(f"Controller {controller}/{method}: returned point violates {worst} "
                          f"(eigenvalue {margins[worst]:.3g} >= 0) when recomputed in numpy")
    K = sc.gain_from_scaled(vals.K @ np.linalg.inv(vals.X))
    gamma = float(math.sqrt(vals.g))
    wall = time.perf_counter() - t_start
    info = SolveInfo(solver=solver, status=status, iterations=int(sum(i or 0 for i in iters)),
                     setup_time_s=wall - t_a - t_b,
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
