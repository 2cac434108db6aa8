"""Designing a speed schedule: the tool chooses the grid, certifies a gain at each grid speed and checks the
*interpolated* controller (the one the ECU runs) on a fine grid in between, refining where it fails.

:func:`design_schedule` for a requested range ``[low, high]`` km/h:

1. **Coarse grid** (:func:`grid_speeds`): ``n_initial`` speeds (default 5) spaced uniformly in ``log v``, i.e.
   at a constant *ratio* of the wheelbase preview delay ``d = L / v`` between neighbours (``rule="log"``, the
   default).  Uniform in ``d`` (``rule="delay"``) puts most points at low speed (20..130 km/h: 20, 25.4, 34.7,
   54.7, then one jump to 130), uniform in ``v`` (``rule="linear"``) most at high speed, where the
   preview changes least (``d`` 0.11 -> 0.078 s over the last 37 km/h against 0.50 -> 0.32 s over the first).
   The preview filter's time scale is ``d`` (its poles scale with ``1/d``), so what the interpolation has to
   follow changes with the *relative* change of ``d``; measured on the ZOH filter at 1 ms (the largest entry
   error of the interpolated ``(Ad, Bd)`` against the filter of ``d(v)``, relative to the largest entry, 20..130
   km/h, 5 points): log v gives 5.4-5.5 % in every interval, uniform in ``d`` 1.4 % at the bottom but 19 % in
   the top interval, uniform in ``v`` 19.6 % in the bottom one (7 / 9 log points: 2.4 % / 1.4 %).
2. **Grid gains**: :func:`synthesis.pipeline.synthesize` on the configuration at each grid speed (its own
   design, certificate and ``gain.json``, reused when unchanged), written under the schedule's folder
   ``<build>/<name>_<C>-<method>-sched/<name>-vNNN.N_<C>-<method>/gain.json``.  Above the configured speed the
   ``ride`` design's bump rows keep the bump at the configured speed (``RideOptions.bump_speed_kmh``): the
   paper's 10 cm, 5 m bump is a low-speed obstacle; taken at 130 km/h it lifts the passive car's front tyre
   (2.2 x the static load, 1.04 x at 81 km/h), so no gain meets those rows and the design refuses.  The grid
   speeds are designed nearest the configured speed first; each later one is **warm-started** from the designed
   grid gain nearest it (``RideOptions.warm_start_kmh``): its tuning runs from the passive car and from that
   gain and keeps the better (stable first, then the tuning objective), so that gammas and ride follow the
   speed smoothly instead of each point landing in its own local minimum.
3. **Fine-grid check** of every interval ``[v_i, v_i+1]``: at ``fine_per_interval`` interior speeds (default 4,
   uniform in ``v``: the interpolation is linear in ``v``) ``K(v)`` and the ECU's filter are the schedule's
   interpolation (:meth:`synthesis.schedule.GainSchedule.gain_at`, ``filter_at``) and

   * the independent certificate (:func:`synthesis.certificate.certify`: constant delays x masses, exact actuator
     delay, generalised-Nyquist stability) on the design model at ``v`` (the Pade filter of ``d(v)``), against
     ``gamma_bound = max(gamma_i, gamma_i+1) * (1 + gamma_tol)``;
   * a sweep of 6 constant delays x 3 masses (ms_min, nominal, ms_max; every point's Nyquist verdict, the peak
     refined at each mass's worst delay) on the model **as run** (:func:`as_run_model`): the car with the
     Pade model of its rear road at ``d(v)`` *and* the ECU's own filter, the continuous equivalent of the
     interpolated ``(Ad, Bd)`` (:func:`ecu_filter`), which is not the filter of ``d(v)``; the difference of the
     two worst norms and the entries of ``(Ad, Bd)`` against the ZOH filter of ``d(v)`` are the recorded
     **filter mismatch**;
   * the predicted ride (:func:`ride_ratios`): RMS body heave / pitch acceleration on ISO 8608 class B at ``v``
     relative to the passive car, averaged over the design's masses and ride delays as for the shipped design
     (``predicted_rms_ratio_mean``), with the ECU's interpolated filter.

   An interval passes when every fine speed is stable in both models, both worst norms are within
   ``gamma_bound`` and both ride ratios are below ``max_ride_ratio`` (1: better than passive).  A failed
   interval gets its midpoint (in the grid rule's coordinate, rounded to 0.1 km/h) and the loop repeats, up to
   ``max_points`` grid points; then :class:`~suspension_core.errors.CertificateError` names the speed and the
   quantity.

What this is, and what it is not: every grid gain has the design's LMI certificate for the time-varying delay at
its speed; between grid points the constant-delay certificate of the interpolated gain is a *necessary*
condition (a check), not a proof for the time-varying delay or for a speed that changes during the run.

Examples
--------
>>> grid_speeds(20.0, 130.0, 5)
(20.0, 31.9, 51.0, 81.4, 130.0)
>>> grid_speeds(20.0, 130.0, 5, rule="delay")
(20.0, 25.4, 34.7, 54.7, 130.0)
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg as sla

from suspension_core.errors import CertificateError, ConfigError, InfeasibleSpecError, SolverError
from suspension_core.params import DesignSpec, VehicleParams
from synthesis.artifact import GainArtifact, artifact_name, package_versions
from synthesis.certificate import certify, closed_loop_response, delay_stability, hinf_norm, norm_grid
from synthesis.comfort import predicted_ride, ride_grid
from synthesis.discretize import preview_filter_zoh
from synthesis.schedule import GainSchedule, SchedulePoint, write_schedule
from vehicle.halfcar import PreviewModel, half_car, preview_model

__all__ = ["GRID_RULES", "ScheduleOptions", "grid_speeds", "ecu_filter", "as_run_model", "as_run_gain",
           "ride_ratios", "check_speed", "schedule_dir", "design_schedule", "ride_options_at"]

log = logging.getLogger(__name__)

#: the coarse-grid spacings: uniform in log v (constant ratio of the preview delay), in d = L / v, in v
GRID_RULES = ("log", "delay", "linear")


@dataclass(frozen=True)
class ScheduleOptions:
    """Settings of :func:`design_schedule` (the defaults are the shipped rule)."""

    n_initial: int = 5              # coarse-grid points, ends included
    rule: str = "log"               # GRID_RULES
    fine_per_interval: int = 4      # interior check speeds per interval
    max_points: int = 9             # refuse beyond this many grid points
    gamma_tol: float = 0.01         # fine-grid worst norm <= max(end gammas) * (1 + gamma_tol)
    max_ride_ratio: float = 1.0     # fine-grid RMS heave and pitch ratios to passive below this


def _round(v: float) -> float:
    return round(float(v), 1)


def _to_coord(v: float, rule: str) -> float:
    return {"log": math.log(v), "delay": 1.0 / v, "linear": v}[rule]


def _from_coord(x: float, rule: str) -> float:
    return {"log": math.exp, "delay": lambda y: 1.0 / y, "linear": float}[rule](x)


def _check_range(low: float, high: float) -> tuple[float, float]:
    lo, hi = float(low), float(high)
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi <= 300):
        raise ConfigError(f"speed range {low!r}..{high!r} km/h: expected 0 < low < high <= 300")
    if _round(lo) != lo or _round(hi) != hi:
        raise ConfigError(f"speed range {low!r}..{high!r} km/h: expected speeds on a 0.1 km/h grid")
    return lo, hi


def grid_speeds(low: float, high: float, n: int, rule: str = "log") -> tuple[float, ...]:
    """``n`` speeds from ``low`` to ``high`` km/h uniformly spaced in the coordinate of ``rule``
    (:data:`GRID_RULES`), the interior ones rounded to 0.1 km/h."""
    lo, hi = _check_range(low, high)
    if rule not in GRID_RULES:
        raise ConfigError(f"grid rule = {rule!r}: expected one of {', '.join(GRID_RULES)}")
    if not (isinstance(n, int) and 2 <= n <= 200):
        raise ConfigError(f"n_initial = {n!r}: expected an integer from 2 to 200")
    a, b = _to_coord(lo, rule), _to_coord(hi, rule)
    inner = [_round(_from_coord(a + (b - a) * k / (n - 1), rule)) for k in range(1, n - 1)]
    out = sorted({lo, hi, *inner})
    if len(out) != n:
        raise ConfigError(f"speed range {lo:g}..{hi:g} km/h is too narrow for {n} grid points 0.1 km/h apart")
    return tuple(out)


def ecu_filter(sched: GainSchedule, v_kmh: float, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """``(A_eta, B_eta)``: the continuous filter whose ZOH sampling at ``Ts`` is the schedule's interpolated
    ``(Ad(v), Bd(v))`` (the matrix logarithm of the sampled system), i.e. the filter the ECU runs at ``v``.

    Raises
    ------
    CertificateError
        the interpolated filter has no real logarithm (an eigenvalue on the negative real axis).
    """
    Ad, Bd = sched.filter_at(v_kmh, Ts)
    n, m = Bd.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:], M[n:, n:] = Ad, Bd, np.eye(m)
    L = sla.logm(M) / Ts
    if np.max(np.abs(np.imag(L))) > 1e-9 * max(1.0, float(np.max(np.abs(L)))):
        raise CertificateError(f"speed schedule: the interpolated preview filter at {v_kmh:g} km/h has no real "
                               f"continuous equivalent (eigenvalues {np.linalg.eigvals(Ad)})")
    L = np.real(L)
    return L[:n, :n], L[:n, n:]


def as_run_model(vehicle: VehicleParams, spec: DesignSpec, ms: float,
                 ecu: tuple[np.ndarray, np.ndarray]) -> PreviewModel:
    """The design model at ``vehicle.speed_kmh`` with the ECU's filter ``ecu = (A_eta, B_eta)`` beside the road's:
    state ``[x (8), eta_road (2), eta_ecu (2)]``, the rear road ``eta_road1 + dzrf`` (Pade of ``d(v)``), the gain
    acting on ``[x, eta_ecu]`` (:func:`as_run_gain`).  With ``ecu`` the Pade filter of ``d(v)`` it has the design
    model's response."""
    car = half_car(vehicle, ms, q1=spec.q1, q2=spec.q2, zmax=spec.zmax, umax=spec.umax, static_mass=vehicle.ms)
    base = preview_model(car, vehicle.preview_delay)
    Ae, Be = (np.asarray(x, dtype=float) for x in ecu)
    n = base.n
    Ag = np.zeros((n + 2, n + 2))
    Ag[:n, :n], Ag[n:, n:] = base.Ag, Ae
    Bg1 = np.vstack([base.Bg1, Be])
    Bg2 = np.vstack([base.Bg2, np.zeros((2, base.Bg2.shape[1]))])
    C1 = np.hstack([base.C1, np.zeros((base.C1.shape[0], 2))])
    C2 = np.hstack([base.C2, np.zeros((base.C2.shape[0], 2))])
    return PreviewModel(base.ms, Ag, Bg1, Bg2, C1, base.D1, C2, base.D2, True)


def as_run_gain(K: np.ndarray) -> np.ndarray:
    """``K`` (2 x 10 on ``[x, eta]``) on the state of :func:`as_run_model`: ``[Kx, 0, K_eta]``."""
    K = np.asarray(K, dtype=float)
    return np.hstack([K[:, :8], np.zeros((K.shape[0], 2)), K[:, 8:]])


def _as_run_sweep(vehicle: VehicleParams, spec: DesignSpec, K: np.ndarray, ecu, taus, masses
                  ) -> tuple[float, bool, float, float]:
    """Worst H-infinity norm (inf if unstable), all stable, and where, over ``taus x masses`` as run: the
    generalised-Nyquist verdict at every point, ``sigma_max`` on the certificate's grid for every delay at once,
    the peak refined at each mass's worst delay (:func:`synthesis.certificate.hinf_norm`)."""
    K12 = as_run_gain(K)
    worst, stable, where = -1.0, True, (math.nan, math.nan)
    w = norm_grid()
    ta = np.asarray(taus, dtype=float)
    for m in masses:
        model = as_run_model(vehicle, spec, m, ecu)
        ok = [delay_stability(model, K12, float(t)).stable for t in ta]
        if not all(ok):
            stable = False
            worst, where = math.inf, (float(ta[ok.index(False)]), float(m))
            continue
        H = closed_loop_response(model, K12, ta, w)
        i = int(np.argmax(np.linalg.svd(H, compute_uv=False)[..., 0].max(axis=1)))
        h = hinf_norm(model, K12, float(ta[i])).norm
        if h > worst:
            worst, where = h, (float(ta[i]), float(m))
    return worst, stable, where[0], where[1]


def ride_ratios(vehicle: VehicleParams, spec: DesignSpec, K: np.ndarray | None, Ts: float, *,
                road_class: str = "B", preview_filter: tuple[np.ndarray, np.ndarray] | None = None
                ) -> tuple[float, float]:
    """Predicted RMS body heave and pitch acceleration relative to the passive car on ISO 8608 ``road_class`` at
    ``vehicle.speed_kmh``, exact wheelbase and actuator delays, the mean over the masses ``(ms_min, ms, ms_max)``
    and the delays ``(tau_c + Ts, tau_max + Ts/2)`` (the ride design's grid, its ``predicted_rms_ratio_mean``:
    the delay plus the ECU's sample-and-hold); ``preview_filter`` the ECU's filter (default Pade of ``d(v)``)."""
    tc = 0.5 * (spec.tau_min + spec.tau_max)
    masses = (spec.ms_min, vehicle.ms, spec.ms_max)
    taus = (tc + Ts, spec.tau_max + 0.5 * Ts)
    f = ride_grid(0.05, 100.0, 2000)
    p0 = [predicted_ride(vehicle, spec, None, 0.0, m, road_class=road_class, f=f).rms for m in masses]
    base = (float(np.mean([r["d2zc"] for r in p0])), float(np.mean([r["d2phi"] for r in p0])))
    rz, rp = [], []
    for m in masses:
        for t in taus:
            r = predicted_ride(vehicle, spec, K, t, m, road_class=road_class, preview_filter=preview_filter,
                               f=f).rms
            rz.append(r["d2zc"] / base[0])
            rp.append(r["d2phi"] / base[1])
    return float(np.mean(rz)), float(np.mean(rp))


def check_speed(sched: GainSchedule, vehicle: VehicleParams, spec: DesignSpec, Ts: float, v_kmh: float,
                gamma_bound: float, *, max_ride_ratio: float = 1.0) -> dict:
    """The fine-grid check of the interpolated controller at ``v_kmh`` (module notes, step 3): a JSON-able
    record with ``passed`` and, when it fails, ``failure`` (the quantity)."""
    veh = replace(vehicle, speed_kmh=float(v_kmh))
    K = sched.gain_at(v_kmh)
    cert = certify(veh, spec, K, gamma_bound, controller=f"I@{v_kmh:g}km/h", preview=True)
    ecu = ecu_filter(sched, v_kmh, Ts)
    taus_run = np.linspace(spec.tau_min, spec.tau_max, 6)
    masses_run = (spec.ms_min, veh.ms, spec.ms_max)
    run_worst, run_stable, run_tau, run_ms = _as_run_sweep(veh, spec, K, ecu, taus_run, masses_run)
    Ad, Bd = sched.filter_at(v_kmh, Ts)
    Ad0, Bd0 = preview_filter_zoh(veh.preview_delay, Ts)
    rz, rp = ride_ratios(veh, spec, K, Ts, preview_filter=ecu)
    rec: dict[str, Any] = {
        "speed_kmh": float(v_kmh), "preview_delay_s": veh.preview_delay, "gamma_bound": float(gamma_bound),
        "worst_norm": cert.worst_norm if math.isfinite(cert.worst_norm) else None,
        "worst_tau_s": cert.worst_tau, "worst_ms_kg": cert.worst_ms, "stable": bool(cert.all_stable),
        "as_run_worst_norm": run_worst if math.isfinite(run_worst) else None, "as_run_stable": bool(run_stable),
        "as_run_worst_tau_s": run_tau, "as_run_worst_ms_kg": run_ms,
        "ride_ratio_d2zc": rz, "ride_ratio_d2phi": rp,
        "filter_mismatch": {
            "Ad_max_abs_error": float(np.max(np.abs(Ad - Ad0))),
            "Ad_max_rel_error": float(np.max(np.abs(Ad - Ad0)) / np.max(np.abs(Ad0))),
            "Bd_max_rel_error": float(np.max(np.abs(Bd - Bd0)) / np.max(np.abs(Bd0))),
            "norm_effect": (run_worst - cert.worst_norm) if math.isfinite(run_worst + cert.worst_norm) else None,
        },
    }
    failure = None
    if not cert.all_stable:
        failure = "unstable (design model, Pade filter of d(v))"
    elif not run_stable:
        failure = "unstable as run (the ECU's interpolated filter)"
    elif cert.worst_norm > gamma_bound:
        failure = f"worst norm {cert.worst_norm:.4f} > bound {gamma_bound:.4f}"
    elif run_worst > gamma_bound:
        failure = f"worst norm as run {run_worst:.4f} > bound {gamma_bound:.4f}"
    elif rz >= max_ride_ratio or rp >= max_ride_ratio:
        failure = f"ride ratio heave {rz:.3f} / pitch {rp:.3f} not below {max_ride_ratio:g}"
    rec["passed"] = failure is None
    if failure is not None:
        rec["failure"] = failure
    return rec


def schedule_dir(build_dir: Path, config_name: str, controller: str = "I", method: str = "ride") -> Path:
    """``<build_dir>/<name>_<C>-<method>-sched`` (``<name>_<C>-sched`` for the paper's method)."""
    return Path(build_dir) / f"{artifact_name(config_name, controller, method)}-sched"


def ride_options_at(method: str, v: float, nominal_kmh: float, warm_kmh: float | None = None) -> Any:
    """The ``ride`` design above the configured speed keeps the bump rows at the configured speed (the paper's
    10 cm bump is a low-speed obstacle: at 130 km/h it lifts the passive car's front tyre, 2.2 x the static load,
    so no gain meets the rows there); at or below it the plain design at ``v``.  ``warm_kmh``: the grid speed
    whose gain seeds the tuning (``RideOptions.warm_start_kmh``, so that it decides reuse).  None: the method's
    defaults (any method but ``ride``, or ``ride`` at or below the configured speed without a warm start).  The
    design sweep (:mod:`studies.sweep`) uses the same rule for its points above a variant's speed."""
    if method != "ride" or (v <= nominal_kmh and warm_kmh is None):
        return None
    from synthesis.ride import RideOptions

    return RideOptions(bump_speed_kmh=nominal_kmh if v > nominal_kmh else None, warm_start_kmh=warm_kmh)


def _design_order(todo: Sequence[float], nominal_kmh: float) -> list[float]:
    """The grid speeds to design, nearest the configured speed (in ``log v``) first, so that each one after the
    first can be warm-started from a designed neighbour nearer the configured speed."""
    return sorted(todo, key=lambda v: (abs(math.log(v / nominal_kmh)), v))


def _warm_neighbour(v: float, designed: Sequence[float], nominal_kmh: float) -> float | None:
    """The designed grid speed nearest ``v`` in ``log v`` (ties: the one nearer the configured speed), or None."""
    if not designed:
        return None
    return min(designed, key=lambda u: (abs(math.log(u / v)), abs(math.log(u / nominal_kmh))))


def _point_name(config_name: str, v: float) -> str:
    return f"{config_name}-v{v:05.1f}"


def design_schedule(cfg, speed_range_kmh: Sequence[float], *, controller: str = "I", method: str = "ride",
                    dbc: dict, build_dir: Path = Path("build"), options: ScheduleOptions | None = None,
                    solver: str | None = None, force: bool = False,
                    on_progress: Callable[[int, int, str], None] | None = None) -> tuple[GainSchedule, Path]:
    """Design, certify and check a speed schedule over ``speed_range_kmh = (low, high)`` and write its
    ``schedule.json`` (module notes); returns ``(schedule, path)``.

    ``cfg`` is the :class:`~suspension_core.config.ProjectConfig` (its ``vehicle.speed_kmh`` is ignored but for
    the schedule's ``spec_hash``); ``dbc`` the frames' record as for :func:`synthesis.pipeline.synthesize`;
    ``on_progress(i, n, what)`` before each design and each fine-grid check (``n`` grows when the grid is
    refined).

    Raises
    ------
    ConfigError
        a bad range (not ``0 < low < high <= 300`` km/h on a 0.1 km/h grid), controller, method or option.
    CertificateError
        a grid gain's certificate fails, or the interpolated controller still fails the fine-grid check with
        ``max_points`` grid points: one line naming the speed and the quantity.
    InfeasibleSpecError, SolverError
        the design at a grid speed fails (the message names the speed).
    """
    from synthesis.pipeline import synthesize
    from synthesis.robust import METHODS

    o = options or ScheduleOptions()
    if controller != "I":
        raise ConfigError(f"controller = {controller!r}: a speed schedule interpolates the preview controller I")
    if method not in METHODS:
        raise ConfigError(f"method = {method!r}: expected one of {', '.join(METHODS)}")
    if len(speed_range_kmh) != 2:
        raise ConfigError(f"speed range {speed_range_kmh!r}: expected (low, high) km/h")
    lo, hi = _check_range(*speed_range_kmh)
    if not (isinstance(o.fine_per_interval, int) and 1 <= o.fine_per_interval <= 50):
        raise ConfigError(f"fine_per_interval = {o.fine_per_interval!r}: expected an integer from 1 to 50")
    if not (isinstance(o.max_points, int) and o.max_points >= o.n_initial):
        raise ConfigError(f"max_points = {o.max_points!r}: expected an integer >= n_initial = {o.n_initial}")
    if not (o.gamma_tol >= 0 and math.isfinite(o.gamma_tol)):
        raise ConfigError(f"gamma_tol = {o.gamma_tol!r}: expected a finite number >= 0")
    if not (0 < o.max_ride_ratio <= 1):
        raise ConfigError(f"max_ride_ratio = {o.max_ride_ratio!r}: expected in (0, 1]")
    speeds = list(grid_speeds(lo, hi, o.n_initial, o.rule))
    out_dir = schedule_dir(build_dir, cfg.name, controller, method)
    Ts = cfg.controller.Ts
    gains: dict[float, tuple[GainArtifact, Path]] = {}
    checks: dict[tuple[float, float], list[dict]] = {}
    refinements: list[dict] = []
    step = [0]

    def progress(n_left: int, what: str) -> None:
        step[0] += 1
        if on_progress is not None:
            on_progress(step[0], step[0] + n_left, what)

    while True:
        todo = [v for v in speeds if v not in gains]
        intervals = list(zip(speeds[:-1], speeds[1:]))
        n_checks = sum(o.fine_per_interval for iv in intervals if iv not in checks)
        nominal = cfg.vehicle.speed_kmh
        for k, v in enumerate(_design_order(todo, nominal)):
            progress(len(todo) - k - 1 + n_checks, f"design at {v:g} km/h")
            c = replace(cfg, vehicle=replace(cfg.vehicle, speed_kmh=v), name=_point_name(cfg.name, v))
            warm = _warm_neighbour(v, list(gains), nominal) if method == "ride" else None
            try:
                art, path, reused = synthesize(c, controller, out_dir, force=force, solver=solver, method=method,
                                               dbc=dbc, ride_options=ride_options_at(method, v, nominal, warm),
                                               ride_warm_start=None if warm is None else gains[warm][0].K)
            except (InfeasibleSpecError, SolverError, CertificateError) as exc:   # name the grid speed
                raise type(exc)(f"speed schedule, grid speed {v:g} km/h: {exc}") from exc
            log.info("schedule: %s gain at %g km/h, gamma %.4f (%s)", method, v, art.gamma,
                     "reused" if reused else "designed")
            gains[v] = (art, path)
        sched = _schedule(cfg, controller, method, lo, hi, speeds, gains, out_dir, {}, dbc)
        left = n_checks
        for a, b in intervals:
            if (a, b) in checks:
                continue
            bound = max(gains[a][0].gamma, gains[b][0].gamma) * (1.0 + o.gamma_tol)
            recs = []
            for k in range(1, o.fine_per_interval + 1):
                v = round(a + (b - a) * k / (o.fine_per_interval + 1), 3)
                left -= 1
                progress(left, f"check {v:g} km/h (interval {a:g}..{b:g})")
                recs.append(check_speed(sched, cfg.vehicle, cfg.design, Ts, v, bound, max_ride_ratio=o.max_ride_ratio))
            checks[(a, b)] = recs
        failed = [(a, b) for a, b in intervals if not all(r["passed"] for r in checks[(a, b)])]
        if not failed:
            break
        if len(speeds) + len(failed) > o.max_points:
            a, b = failed[0]
            r = next(r for r in checks[(a, b)] if not r["passed"])
            raise CertificateError(
                f"speed schedule {lo:g}..{hi:g} km/h: the interpolated controller fails at {r['speed_kmh']:g} km/h "
                f"({r['failure']}) between grid speeds {a:g} and {b:g}, and refining needs more than max_points = "
                f"{o.max_points} grid points")
        for a, b in failed:
            mid = _round(_from_coord(0.5 * (_to_coord(a, o.rule) + _to_coord(b, o.rule)), o.rule))
            if not a < mid < b:
                raise CertificateError(f"speed schedule: the interval {a:g}..{b:g} km/h fails "
                                       f"({next(r for r in checks[(a, b)] if not r['passed'])['failure']}) and is too "
                                       f"narrow to refine on a 0.1 km/h grid")
            bad = next(r for r in checks[(a, b)] if not r["passed"])
            refinements.append({"interval_kmh": [a, b], "inserted_kmh": mid, "speed_kmh": bad["speed_kmh"],
                                "failure": bad["failure"]})
            log.info("schedule: interval %g..%g km/h fails at %g km/h (%s): inserting %g km/h", a, b,
                     bad["speed_kmh"], bad["failure"], mid)
            del checks[(a, b)]
            speeds.append(mid)
        speeds.sort()
    fine = [r for iv in zip(speeds[:-1], speeds[1:]) for r in checks[iv]]
    finite = [r["worst_norm"] for r in fine] + [r["as_run_worst_norm"] for r in fine]
    check = {
        "grid_rule": (f"{o.n_initial} speeds uniform in {o.rule}"
                      f"{' v' if o.rule == 'log' else ' d = L/v' if o.rule == 'delay' else ' v'}"
                      f" (ends included, interior rounded to 0.1 km/h); a failed interval gets its midpoint in "
                      f"the same coordinate, at most {o.max_points} points"),
        "options": {"n_initial": o.n_initial, "rule": o.rule, "fine_per_interval": o.fine_per_interval,
                    "max_points": o.max_points, "gamma_tol": o.gamma_tol, "max_ride_ratio": o.max_ride_ratio},
        "criterion": "per fine speed: stable and worst constant-delay norm <= max(gamma of the interval's ends) * "
                     "(1 + gamma_tol) on the design model at v (Pade filter of d(v)) and as run (the ECU's "
                     "interpolated filter), RMS heave and pitch ratios to passive (ISO 8608 B) < max_ride_ratio",
        "refinements": refinements,
        "grid": [{"speed_kmh": v, "gamma": gains[v][0].gamma,
                  "worst_norm": gains[v][0].certificate.get("worst_norm"),
                  "certificate_passed": bool(gains[v][0].certificate.get("passed"))} for v in speeds],
        "fine_speeds_kmh": [r["speed_kmh"] for r in fine],
        "fine": fine,
        "worst_norm": max(x for x in finite) if all(x is not None for x in finite) else None,
        "max_filter_rel_error": max(max(r["filter_mismatch"]["Ad_max_rel_error"],
                                        r["filter_mismatch"]["Bd_max_rel_error"]) for r in fine),
        "max_filter_norm_effect": max(abs(r["filter_mismatch"]["norm_effect"] or 0.0) for r in fine),
        "passed": all(r["passed"] for r in fine) and all(g.certificate.get("passed") for g, _ in gains.values()),
    }
    sched = _schedule(cfg, controller, method, lo, hi, speeds, gains, out_dir, check, dbc)
    path = write_schedule(out_dir / "schedule.json", sched)
    log.info("schedule: %d grid points %s, %d fine speeds checked, worst norm %.4f; wrote %s", len(speeds),
             speeds, len(fine), check["worst_norm"] or math.inf, path)
    return sched, path


def _schedule(cfg, controller: str, method: str, lo: float, hi: float, speeds: Sequence[float],
              gains: dict[float, tuple[GainArtifact, Path]], out_dir: Path, check: dict, dbc: dict) -> GainSchedule:
    L = cfg.vehicle.wheelbase
    pts = tuple(SchedulePoint(v, L / (v / 3.6), gains[v][0], gains[v][1].relative_to(out_dir).as_posix())
                for v in speeds)
    return GainSchedule(name=out_dir.name, controller=controller, method=method, spec_hash=cfg.spec_hash(),
                        wheelbase_m=L, speed_range_kmh=(lo, hi), points=pts, check=check, dbc=dbc,
                        versions=package_versions())
