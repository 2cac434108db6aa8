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
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace

import numpy as np

from suspension_core.errors import InfeasibleSpecError, SolverError
from suspension_core.params import DesignSpec, VehicleParams
from synthesis import lmi
from synthesis.certificate import certify, delay_stability
from synthesis.channel import certify_channel, k_step
from synthesis.design import GainDesign, SolveInfo
from synthesis.polytope import vertex_models

__all__ = ["RideOptions", "FrontierPoint", "FRONTIER_POINTS", "design_ride", "delay_free_floor", "ride_covers",
           "trace_frontier"]

log = logging.getLogger(__name__)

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
    prox: float = 0.01                 # proximal weight of a descent step
    steps: int = 24                    # at most this many descent steps (each one certified SDP)
    refresh: int = 2                   # re-solve the analysis with all multipliers free every this many steps
    radius: float = 1.0                # trust radius of a step (scaled gain coordinates)
    bump_cap: float = 0.98             # linearised bump rows stay below this (or their current value)
    cap_relax: tuple = (1.0, 1.25, 1.6, 2.2)   # H-inf cap factors tried in turn (see design_ride)
    bump_keep: float = 1.05            # a descent step is kept with bump rows up to this (0.89 of the limits)
    bump_speed_kmh: float | None = None  # speed over the bump of the bump rows; None: the vehicle's (a speed
    #                                    schedule caps it at the configured speed: the paper's 10 cm bump at
    #                                    130 km/h lifts the passive car's front tyre, 2.2 x the static load)
    warm_start_kmh: float | None = None  # the speed of the warm-start gain ``design_ride(K_warm=...)`` (a speed
    #                                    schedule's neighbour; recorded so that it decides gain.json reuse)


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
    from synthesis.design import design

    sp = replace(spec, w_l2_bound="none")
    try:
        return float(design(p, sp, "III").gamma)
    except SolverError as exc:                 # the own IPM's point can miss the numpy re-check: Clarabel then
        log.info("delay-free floor: %s; trying Clarabel", exc)
    try:
        return float(design(p, sp, "III", solver="CLARABEL").gamma)
    except SolverError as exc:                 # both miss it at low speed (20 km/h: eigenvalues 3e-7, 9e-7 >= 0
        log.info("delay-free floor: %s; trying Clarabel with tighter tolerances", exc)   # in the re-check)
    return float(design(p, sp, "III", solver="CLARABEL", options=_TIGHT_CLARABEL).gamma)


#: Clarabel settings 100x tighter than the default preset, for the delay-free floor's last attempt
_TIGHT_CLARABEL = dict(tol_gap_rel=1e-8, tol_gap_abs=1e-8, tol_feas=1e-9, static_regularization_constant=1e-8)


def design_ride(p: VehicleParams, spec: DesignSpec, controller: str = "I", *, options: RideOptions | None = None,
                solver: str = "CLARABEL", K0: np.ndarray | None = None, K_warm: np.ndarray | None = None,
                on_progress: Callable[[int, int, str], None] | None = None) -> GainDesign:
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
    K_warm
        a second start gain (e.g. a speed schedule's neighbour, ``options.warm_start_kmh`` its speed): the
        tuning runs from ``K0`` and from ``K_warm`` and keeps the better result (closed-loop stable for the
        delays of the tuning and the masses first, then the lower tuning objective).
    on_progress
        ``on_progress(i, n, what)`` before each stage: the tuning, its certification, then each descent step
        (``n`` counts them all; the descent may stop early, once gamma is below the target).

    Returns
    -------
    GainDesign
        the gain with its certified gamma; ``extra`` records the stages, the trace, predicted comfort and
        bump peaks.

    Raises
    ------
    InfeasibleSpecError
        the certified gain does not lower both RMS accelerations below the passive car's (predicted), e.g.
        because the bump rows cannot be met with this force limit; the message names the limiting row.
    SolverError
        the channel LMI certifies none of the tuned gain scaled by 1, 1/2, ..., 1/64 (the passive car is always
        certifiable, so this means the solver failed), or the final point fails the numpy re-check.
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
    tc = 0.5 * (spec.tau_min + spec.tau_max)
    settings = TuneSettings(w_phi=o.w_phi, hinf_cap=o.hinf_cap if o.hinf_cap is not None
                            else round(o.hinf_cap_factor * floor, 2),
                            sg_cap=o.sg_cap, maxiter=o.tune_iter,
                            # the design's delay range; RMS at the mean and the largest delay plus the ECU's
                            # sample-and-hold (1 ms at 1 kHz: half a period on average, one at the mean)
                            taus_hinf=(spec.tau_min, tc, spec.tau_max), taus_rms=(tc + 1e-3, spec.tau_max + 5e-4),
                            bump_speed=None if o.bump_speed_kmh is None else o.bump_speed_kmh / 3.6)
    t1 = time.perf_counter()
    n_stages = 2 + o.steps

    def stage(i: int, what: str) -> None:
        if on_progress is not None:
            on_progress(i, n_stages, what)

    stage(1, "tuning (exact-gradient ride objective)")
    K_start = np.zeros((2, n)) if K0 is None else np.asarray(K0, float)
    base_settings = settings
    cands: list[tuple] = []
    for k_init in [K_start] + ([] if K_warm is None else [np.asarray(K_warm, float)]):
        settings, relaxed = base_settings, []
        for relax in o.cap_relax:
            # the H-infinity cap is relaxed (continuation) until the tuned gain rides better than the passive car
            # with its bump rows met: on a vehicle whose passive gain is far above the cap the penalty otherwise
            # trades comfort for the cap (the paper's car needs no relaxation)
            settings = replace(settings, hinf_cap=round(settings.hinf_cap * relax, 2)) if relax != 1.0 else settings
            pb = TuneProblem(p, spec, settings)
            tr = tune_gain(p, spec, k_init, settings, problem=pb)
            rz0, rp0 = pb.ride_ratios(tr.K)
            ft = pb.comfort_terms(tr.K)
            relaxed.append(dict(hinf_cap=settings.hinf_cap, rz=float(rz0.mean()), rp=float(rp0.mean()),
                                bump=[float(x) for x in ft[1:]]))
            if rz0.mean() < 1.0 and rp0.mean() < 1.0 and bool(np.all(ft[1:] <= 1.0 + 1e-3)):
                break
            log.info("ride: tuned gain with H-inf cap %.2f rides no better than passive (rz %.3f, rp %.3f): "
                     "relaxing", settings.hinf_cap, rz0.mean(), rp0.mean())
        # the tuning's terms are frequency responses, blind to a slow unstable pole (measured at 31.9 km/h: a real
        # pole at +0.32 rad/s, which the channel LMI's solver still called "optimal" at gamma 8.9 and only the
        # numpy re-check refused): the stability of the delayed loop is checked here, before any certification
        stable = _stable(models, tr.K, settings.taus_hinf)
        cands.append((not stable, float(tr.objective), len(cands), tr, pb, settings, relaxed))
        if K_warm is not None:
            log.info("ride: tuned from the %s gain: objective %.4f, H-inf cap %.2f, %s",
                     "warm-start" if len(cands) == 2 else "start", tr.objective, settings.hinf_cap,
                     "stable" if stable else "UNSTABLE")
    best = min(cands, key=lambda c: c[:3])
    unstable, _, i_best, tr, pb, settings, relaxed = best
    tune_start = "warm" if i_best == 1 else "start"
    t_tune = time.perf_counter() - t1

    t2 = time.perf_counter()
    K = tr.K
    stage(2, "certification (channel LMI)")
    top = 1.0
    if unstable:
        # the largest stable scale of the tuned gain (bisection on the exact delayed-loop Nyquist test; the
        # passive car, scale 0, is stable): the pull-back below starts there instead of at 1
        lo_s, hi_s = 0.0, 1.0
        for _ in range(7):
            mid = 0.5 * (lo_s + hi_s)
            lo_s, hi_s = (mid, hi_s) if _stable(models, mid * tr.K, settings.taus_hinf) else (lo_s, mid)
        top = 0.95 * lo_s
        K = top * tr.K
        log.info("ride: the tuned gain is unstable for the delayed loop; largest stable scale %.3f, starting at %.3f",
                 lo_s, top)
    a = certify_channel(p, spec, K, solver=solver)
    trace = [dict(stage="tune", evaluations=tr.n_eval, time_s=tr.time_s, gamma=a.gamma, verified=a.verified,
                  **({} if K_warm is None and not unstable else
                     {"start": tune_start, "stable": not unstable, "scale": top}))]
    # a tuned gain the LMI cannot certify (not robustly stable for the time-varying delay, or a point that fails
    # the numpy re-check) is pulled back towards the passive car, which the LMI always certifies (the open loop is
    # stable): the first certified gain of K * 2^-j is the descent's start
    scale = top
    while not (a.verified and math.isfinite(a.gamma)) and scale > 1 / 64:
        scale *= 0.5
        K = scale * tr.K
        a = certify_channel(p, spec, K, solver=solver)
        trace.append(dict(stage="pull-back", scale=scale, gamma=a.gamma, verified=a.verified, status=a.status))
    if not (a.verified and math.isfinite(a.gamma)):
        raise SolverError(f"Controller I/ride: the channel LMI certifies no gain between the tuned one and 1/64 of it "
                          f"(last status {a.status!r}, {solver}) for tau(t) in [{spec.tau_min_ms:g}, "
                          f"{spec.tau_max_ms:g}] ms")
    f, G = pb.comfort_terms_grad(K)
    trace[-1].update(J=float(f[0]), bump=[float(x) for x in f[1:]])
    J0 = float(f[0])
    J_passive = 1.0 + o.w_phi            # comfort objective of the passive car (both ratios 1)
    radius = o.radius
    for it in range(o.steps):
        if a.gamma <= target or not a.verified:
            break
        stage(3 + it, f"descent step {it + 1} (gamma {a.gamma:.4f}, target {target:.4f})")
        Gs = _to_scaled_grad(sc, G, K.shape)
        lim = np.maximum(o.bump_cap, f[1:])
        scale = a.gamma**2

        def objective(dk, cons, Gs=Gs, f=f, lim=lim, scale=scale):
            cons.append(f[1:] + Gs[1:] @ dk <= lim)
            import cvxpy as cp

            return scale * (o.lam * (Gs[0] @ dk) / J0 + o.prox * cp.sum_squares(dk))

        K1, a1 = k_step(p, spec, K, a, objective=objective, radius=radius, solver=solver)
        if K1 is None or not a1.verified:
            trace.append(dict(stage="descent", step=it, status=a1.status, gamma=a1.gamma, verified=a1.verified,
                              radius=radius))
            log.info("ride step %d: no certified point (%s)", it, a1.status)
            if a.source == "k-step":                # multipliers from a k-step: refresh them, all free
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
        # a step is kept only if the ride stays better than the passive car's and no bump row grows past
        # bump_keep (the linearised rows of the step can be exceeded by the true ones)
        keep = f1[0] < J_passive and bool(np.all(f1[1:] <= np.maximum(o.bump_keep, f[1:])))
        trace.append(dict(stage="descent", step=it, status=a1.status, gamma=a1.gamma, verified=a1.verified,
                          J=float(f1[0]), bump=[float(x) for x in f1[1:]], kept=keep, radius=radius))
        log.info("ride step %d: certified gamma %.4f, J %.4f%s", it, a1.gamma, f1[0], "" if keep else " (not kept)")
        if not keep:
            radius *= 0.5
            if radius < 1e-3:
                break
            continue
        K, a, f, G = K1, a1, f1, G1
    if a.source == "k-step":       # the last point came from a k-step: solve the analysis with all multipliers free
        a2 = certify_channel(p, spec, K, solver=solver)
        if a2.verified and a2.gamma <= a.gamma:
            a = a2
    t_desc = time.perf_counter() - t2
    if not a.verified:
        worst = max(a.margins, key=lambda k: a.margins[k]) if a.margins else "the channel LMI"
        raise SolverError(f"Controller I/ride: the certification point violates {worst} when recomputed in numpy")
    if a.gamma > target:
        log.warning("Controller I/ride: certified gamma %.4f is above the target %.4f after %d steps", a.gamma,
                    target, o.steps)
    _, info_t = pb.evaluate(K)
    rz, rp = pb.ride_ratios(K)
    if rz.mean() >= 1.0 or rp.mean() >= 1.0:
        worst = max((("bump |u|", info_t["bump_u"] / (settings.bump_margin * spec.umax)),
                     ("bump deflection", info_t["bump_defl"] / settings.bump_margin),
                     ("bump tyre load", info_t["bump_tyre"] / settings.bump_margin)), key=lambda x: x[1])
        raise InfeasibleSpecError(
            f"Controller I/ride: no certified gain rides better than the passive car here (predicted RMS ratios "
            f"d2zc {rz.mean():.3f}, d2phi {rp.mean():.3f}); limiting: {worst[0]} at {worst[1]:.2f} of its allowed "
            f"{settings.bump_margin:g} x limit (umax = {spec.umax:g} N, zmax = {spec.zmax:g} m)")
    wall = time.perf_counter() - t_start
    info = SolveInfo(solver=solver, status=a.status, iterations=len(trace), setup_time_s=t_floor,
                     solve_time_s=t_tune + t_desc, wall_time_s=wall,
                     formulation="ride (tuning with exact gradients from the passive car, certified k-step descent; "
                                 "fixed-K channel Krasovskii LMI, direct form)",
                     n_variables=a.n_variables, n_lmis=len(a.margins), options=asdict(o))
    extra = {
        "floor_gamma_delay_free": floor, "gamma_target": target, "gamma_target_met": bool(a.gamma <= target),
        "tune_time_s": t_tune, "descent_time_s": t_desc,
        "analysis_time_s": a.wall_time_s, "analysis_lmi_size": a.lmi_size, "trace": trace,
        "tune_caps_tried": relaxed,
        "tune": {"hinf_cap": settings.hinf_cap, "sg_cap": settings.sg_cap, "taus_hinf_s": list(settings.taus_hinf),
                 "taus_rms_s": list(settings.taus_rms), "bump_margin": settings.bump_margin,
                 "w_phi": settings.w_phi, "maxiter": settings.maxiter,
                 **({} if settings.bump_speed is None else {"bump_speed_m_s": settings.bump_speed})},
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


def _stable(models, K: np.ndarray, taus) -> bool:
    """The delayed loop ``u = K xg(t - tau)`` is stable at every vertex model and every constant ``tau`` of
    ``taus`` (:func:`synthesis.certificate.delay_stability`, exact delay)."""
    return all(delay_stability(mo, K, float(t)).stable for mo in models for t in taus)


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


#: (w_phi, hinf_cap) of :func:`trace_frontier`'s default points; ``None``: the shipped cap (1.134 x floor)
FRONTIER_POINTS = ((1.5, None), (1.5, 8.2), (2.5, 8.0), (2.5, 8.2), (4.0, 8.2), (4.0, 8.45))


@dataclass(frozen=True)
class FrontierPoint:
    """One design of :func:`trace_frontier`: its settings, certified gamma and predicted comfort."""

    w_phi: float
    hinf_cap: float
    gamma: float
    gamma_target_met: bool
    predicted_rz: float
    predicted_rp: float
    bump_u_N: float
    design_time_s: float
    #: the worst exact H-infinity norm over constant delays x masses (synthesis.certificate.certify): a lower
    #: bound of the gain's time-varying-delay L2 gain, so no certificate of this gain can go below it
    constant_norm: float
    #: the whole design (gain, LMI margins, solve record, trace)
    design: GainDesign

    @property
    def K(self) -> np.ndarray:
        return self.design.K


def trace_frontier(p: VehicleParams, spec: DesignSpec, points=None, *,
                   options: RideOptions | None = None) -> list[FrontierPoint]:
    """The trade-off between the certified gamma and ride comfort: the ``ride`` design for each
    ``(w_phi, hinf_cap)`` of ``points`` (default :data:`FRONTIER_POINTS`; other settings from ``options``), each
    certified like the shipped one, with its worst constant-delay norm (the lower end of what any certificate
    of that gain could give; :mod:`synthesis.bounds` for the relaxation over all gains).

    Returns one :class:`FrontierPoint` per setting, in order; HIL figures for them come from
    ``benchmarks/bench_ride.py --frontier``.
    """
    base = options or RideOptions()
    out = []
    for w_phi, cap in (FRONTIER_POINTS if points is None else points):
        t0 = time.perf_counter()
        d = design_ride(p, spec, options=replace(base, w_phi=w_phi, hinf_cap=cap))
        pr = d.extra["predicted_rms_ratio_mean"]
        lower = certify(p, spec, d.K, d.gamma, controller="I", preview=True).worst_norm
        out.append(FrontierPoint(w_phi=w_phi, hinf_cap=d.extra["tune"]["hinf_cap"], gamma=d.gamma,
                                 gamma_target_met=bool(d.extra["gamma_target_met"]), predicted_rz=pr["d2zc"],
                                 predicted_rp=pr["d2phi"], bump_u_N=d.extra["bump_predicted_worst"]["u_N"],
                                 design_time_s=time.perf_counter() - t0, constant_norm=float(lower),
                                 design=d))
        log.info("frontier w_phi %g, cap %g: gamma %.4f, predicted %.3f / %.3f", w_phi, out[-1].hinf_cap, d.gamma,
                 pr["d2zc"], pr["d2phi"])
    return out
