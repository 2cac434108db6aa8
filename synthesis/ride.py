"""The shipped design (``method="ride"``): a ride-comfort gain whose H-infinity bound is certified for every
time-varying delay ``tau(t)`` in ``[tau_min, tau_max]`` (any rate) and every mass of the polytope, designed in
seconds with open-source solvers.

1. **Tuning** (:mod:`synthesis.tune`, exact gradients): from the passive car (``K = 0``, stable), minimise the
   stationary RMS body heave and pitch acceleration on the ISO 8608 road of the spec speed, relative to the
   passive car, with the exact actuator and wheelbase delays, under a constant-delay H-infinity cap, a
   small-gain cap on the delay variation and the bump rows (force, deflection, tyre load below a margin of
   their limits).
2. **Certification** (:mod:`synthesis.channel`): the channel Krasovskii LMI with ``K`` fixed (35 x 35 at most,
   a few hundred variables, Clarabel) gives the certified ``gamma``; every LMI is re-checked in numpy.
3. **Certified descent** (:func:`synthesis.channel.k_step`): with the functional's ``P, Q1, R1, R2`` fixed at
   the last analysis the channel LMI is convex in ``K``, so one SDP lowers ``gamma^2 + lam * (linearised
   comfort)`` under the linearised bump rows and a trust region; the gain it returns satisfies the LMI with
   those multipliers, re-checked in numpy, so **every iterate is certified**.  Every ``refresh`` steps (and at
   the end) the analysis is solved again with all multipliers free, which lowers the certified ``gamma`` and
   gives the next step its multipliers.  The descent stops at the target.

The target is ``gamma_target`` or, by default, ``target_factor`` (1.2) times the vehicle's delay-free robust
floor (the bounded-real optimum of the preview state feedback, which no delayed design can beat: 7.0553 for the
paper's car, so the target is 8.466, under the paper's 8.5394); the tuning's constant-delay cap is
``hinf_cap_factor`` (1.134) times the floor, rounded to 0.01 (8.00): below the target, since the time-varying delay
costs more than any constant one.  The tuning is a local method on a nonconvex objective: which minimum it finds
depends on the cap (measured: cap 8.00 certifies 8.66 before the descent, 7.9999 and 8.0007 certify 10.6 and 10.5,
synthesis/METHODS.md), so the certified descent, not the tuning, is what brings gamma to the target.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass

import numpy as np

from suspension.errors import InfeasibleSpecError, SolverError
from synthesis import lmi
from synthesis.channel import certify_channel, k_step
from synthesis.design import GainDesign, SolveInfo
from synthesis.polytope import vertex_models
from synthesis.spec import DesignSpec
from vehicle.params import VehicleParams

__all__ = ["RideOptions", "design_ride", "ride_covers"]

log = logging.getLogger(__name__)

#: the paper's certified gamma for Controller I (the bar the shipped design must beat on the paper's car)
PAPER_GAMMA = 8.5394


@dataclass(frozen=True)
class RideOptions:
    """Settings of the ``ride`` design; the defaults are the shipped design."""

    w_phi: float = 1.5                 # pitch weight of the RMS objective J = mean rz^2 + w_phi mean rp^2
    hinf_cap: float | None = None      # constant-delay H-infinity cap of the tuning; None: hinf_cap_factor * floor
    hinf_cap_factor: float = 1.134     # ... (8.0 on the paper's car: a margin below the certified target, which
    #                                    the time-varying delay needs; at the target itself the tuned gain
    #                                    certifies 8.9 and the descent is slow, synthesis/METHODS.md)
    sg_cap: float = 0.25               # small-gain cap of the tuning (synthesis/tune.py)
    tune_iter: int = 300               # L-BFGS iterations of the tuning (exact gradients)
    gamma_target: float | None = None  # certified gamma to reach; None: target_factor * floor
    target_factor: float = 1.2         # ... times the delay-free robust floor of the vehicle
    lam: float = 0.05                  # comfort weight of a descent step (relative to gamma^2)
    prox: float = 0.05                 # proximal weight of a descent step
    steps: int = 24                    # at most this many descent steps (each one certified SDP)
    refresh: int = 2                   # re-solve the analysis with all multipliers free every this many steps
    radius: float = 0.5                # trust radius of a step (scaled gain coordinates)
    bump_cap: float = 0.98             # linearised bump rows stay below this (or their current value)


def _to_scaled_grad(sc: lmi.Scaling, G: np.ndarray, shape) -> np.ndarray:
    """Gradient rows w.r.t. the physical ``K`` (flattened, C order) -> w.r.t. the scaled gain ``Kt``
    (``K = diag(Du) Kt T^-1``)."""
    G = np.atleast_2d(G)
    out = np.empty_like(G)
    for i, g in enumerate(G):
        out[i] = (sc.Du[:, None] * (g.reshape(shape) @ sc.Tinv.T)).ravel()
    return out


def delay_free_floor(p: VehicleParams, spec: DesignSpec) -> float:
    """The robust delay-free H-infinity optimum of the preview state feedback (bounded-real lemma,
    :func:`synthesis.design.design` for Controller III without the generalised-H2 rows): no delayed design
    can certify less."""
    from dataclasses import replace

    from synthesis.design import design

    d = design(p, replace(spec, w_l2_bound="none"), "III")
    return float(d.gamma)


def _sumsq(x):
    import cvxpy as cp

    return cp.sum_squares(x)


def design_ride(p: VehicleParams, spec: DesignSpec, controller: str = "I", *, options: RideOptions | None = None,
                solver: str = "CLARABEL", K0: np.ndarray | None = None) -> GainDesign:
    """The ``ride`` design (module docstring).

    Parameters
    ----------
    p, spec
        the vehicle and the design specification (delay range, mass polytope, limits).
    controller
        ``"I"`` (the preview controller; the only one this method designs).
    options
        :class:`RideOptions` (default: the shipped design).
    solver
        the certification SDPs' solver (default Clarabel).
    K0
        start gain (default the passive car, ``K = 0``).

    Returns
    -------
    GainDesign
        the gain with its certified gamma; ``extra`` records the stages, the trace, predicted comfort and
        bump peaks.

    Raises
    ------
    SolverError
        the certification SDP fails for the tuned gain, or its point fails the numpy re-check.
    InfeasibleSpecError
        no gain of the descent reaches a certified gamma (the LMI is infeasible for every tried gain).
    """
    from synthesis.tune import TuneProblem, TuneSettings, tune_gain

    if controller != "I":
        raise ValueError(f"controller = {controller!r}: method 'ride' designs the preview controller I")
    o = options or RideOptions()
    t_start = time.perf_counter()
    models = vertex_models(p, spec, True)
    sc = lmi.default_scaling(models, spec.umax)
    n = models[0].n
    t_floor = time.perf_counter()
    floor = delay_free_floor(p, spec)
    target = o.gamma_target if o.gamma_target is not None else o.target_factor * floor
    t_floor = time.perf_counter() - t_floor
    settings = TuneSettings(w_phi=o.w_phi, hinf_cap=o.hinf_cap if o.hinf_cap is not None
                            else round(o.hinf_cap_factor * floor, 2),
                            sg_cap=o.sg_cap, maxiter=o.tune_iter)
    t1 = time.perf_counter()
    pb = TuneProblem(p, spec, settings)
    K_start = np.zeros((2, n)) if K0 is None else np.asarray(K0, float)
    tr = tune_gain(p, spec, K_start, settings, problem=pb)
    t_tune = time.perf_counter() - t1

    t2 = time.perf_counter()
    K = tr.K
    a = certify_channel(p, spec, K, solver=solver)
    if not math.isfinite(a.gamma):
        raise SolverError(f"Controller I/ride: the channel LMI of the tuned gain ended with status {a.status!r} "
                          f"({solver})")
    f, G = pb.comfort_terms_grad(K)
    trace = [dict(stage="tune", J=float(f[0]), evaluations=tr.n_eval, time_s=tr.time_s, gamma=a.gamma,
                  verified=a.verified, bump=[float(x) for x in f[1:]])]
    J0 = float(f[0])
    radius = o.radius
    for it in range(o.steps):
        if a.gamma <= target or not a.verified:
            break
        Gs = _to_scaled_grad(sc, G, K.shape)
        lim = np.maximum(o.bump_cap, f[1:])
        scale = a.gamma**2

        def objective(dk, cons, Gs=Gs, f=f, lim=lim, scale=scale):
            cons.append(f[1:] + Gs[1:] @ dk <= lim)
            return scale * (o.lam * (Gs[0] @ dk) / J0 + o.prox * _sumsq(dk))

        K1, a1 = k_step(p, spec, K, a, objective=objective, radius=radius, solver=solver)
        if K1 is None or not a1.verified:
            trace.append(dict(stage="descent", step=it, status=a1.status, gamma=a1.gamma, verified=a1.verified,
                              radius=radius))
            log.info("ride step %d: no certified point (%s)", it, a1.status)
            if a.duals is None:                      # multipliers from a k-step: refresh them, all free
                a = certify_channel(p, spec, K, solver=solver)
            else:
                radius *= 0.5
            if radius < 1e-3:
                break
            continue
        if (it + 1) % o.refresh == 0 or a1.gamma <= target:
            a2 = certify_channel(p, spec, K1, solver=solver)      # fresh multipliers (all free): a lower gamma
            if a2.verified and a2.gamma <= a1.gamma:
                a1 = a2
        f1, G1 = pb.comfort_terms_grad(K1)
        trace.append(dict(stage="descent", step=it, status=a1.status, gamma=a1.gamma, verified=a1.verified,
                          J=float(f1[0]), bump=[float(x) for x in f1[1:]]))
        log.info("ride step %d: certified gamma %.4f, J %.4f", it, a1.gamma, f1[0])
        K, a, f, G = K1, a1, f1, G1
    if a.values is not None and a.duals is None:
        a = certify_channel(p, spec, K, solver=solver)            # the reported certificate: all multipliers free
    t_desc = time.perf_counter() - t2
    if not a.verified:
        worst = max(a.margins, key=a.margins.get) if a.margins else "the channel LMI"
        raise SolverError(f"Controller I/ride: the certification point violates {worst} when recomputed in numpy")
    if not math.isfinite(a.gamma):
        raise InfeasibleSpecError("Controller I/ride: no certified gain")
    _, info_t = pb.evaluate(K)
    rz, rp = pb.ride_ratios(K)
    wall = time.perf_counter() - t_start
    info = SolveInfo(solver=solver, status=a.status, iterations=len(trace), setup_time_s=t_floor,
                     solve_time_s=t_tune + t_desc, wall_time_s=wall,
                     formulation="ride (tuning with exact gradients from the passive car, certified SQP descent; "
                                 "fixed-K channel Krasovskii LMI, direct form)",
                     n_variables=a.n_variables, n_lmis=len(a.margins), options=asdict(o))
    extra = {
        "floor_gamma_delay_free": floor, "gamma_target": target, "tune_time_s": t_tune, "descent_time_s": t_desc,
        "analysis_time_s": a.wall_time_s, "analysis_lmi_size": a.lmi_size, "trace": trace,
        "tune": {"hinf_cap": settings.hinf_cap, "sg_cap": settings.sg_cap, "taus_hinf_s": list(settings.taus_hinf),
                 "taus_rms_s": list(settings.taus_rms), "bump_margin": settings.bump_margin,
                 "w_phi": settings.w_phi, "maxiter": settings.maxiter},
        "predicted_rms_ratio_worst": {"d2zc": info_t["rz"], "d2phi": info_t["rp"]},
        "predicted_rms_ratio_mean": {"d2zc": float(rz.mean()), "d2phi": float(rp.mean())},
        "hinf_grid_worst": info_t["hinf"],
        "bump_predicted_worst": {"u_N": info_t["bump_u"], "defl_ratio": info_t["bump_defl"],
                                 "tyre_ratio": info_t["bump_tyre"]},
    }
    log.info("Controller I/ride: certified gamma = %.5g (tune %.1f s, descent %.1f s)", a.gamma, t_tune, t_desc)
    from vehicle.halfcar import AUG_STATE_NAMES, AUG_STATE_UNITS

    return GainDesign(controller="I", K=K, state_names=AUG_STATE_NAMES, state_units=AUG_STATE_UNITS,
                      gamma=float(a.gamma), preview=True, delay_certified=(spec.tau_min, spec.tau_max),
                      masses=(spec.ms_min, spec.ms_max), w_l2_bound=None, solve=info, lmi_margins=a.margins,
                      method="ride", extra=_json_safe(extra))


def _json_safe(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _json_safe(y) for k, y in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(y) for y in x]
    return x


def ride_covers() -> dict[str, str]:
    """What the ``ride`` artifact proves and what it only checks (``design_extra.covers``)."""
    return {
        "gamma": "LMI (synthesis/channel.py, K fixed, channel Krasovskii functional, Wirtinger + reciprocally "
                 "convex, direct form): continuous-time L2 gain w -> z1 < gamma for every time-varying tau(t) in "
                 "[tau_min, tau_max] (no rate bound) and every mass of the polytope; every LMI re-checked in numpy",
        "constraint_rows": "not an LMI: bump peaks (|u_i| <= bump_margin*umax, deflection, tyre load) checked by FFT "
                           "with exact delays at constant tau in {tau_min, tau_max} x 3 masses; measured in HIL",
        "comfort": "not an LMI: stationary RMS on ISO 8608 at the spec speed, exact delays, constant-delay x mass grid "
                   "(synthesis/tune.py); a prediction, measured in HIL",
        "certificate": "frequency sweep, exact e^{-j w tau}, constant delays x masses (necessary condition only)",
    }
