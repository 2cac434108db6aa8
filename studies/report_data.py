"""The data of the comparison report: the rows of ``report.json``, computed from the HIL runs, the
certificates in each ``gain.json`` and the printed gains' evaluations.

:func:`report_data` gives the dictionary written to ``report.json`` (format :data:`REPORT_FORMAT`): the
settings, the paper's Tables 2 and 3 (:data:`PAPER_TABLE2`, :data:`PAPER_TABLE3`), one RMS row and one row of
the four design requirements per run, one certificate row per design, the printed gains K1-K3 and their HIL
runs, and the band peaks of the frequency responses; :func:`beyond_rows` judges each design beyond the
paper's against the shipped design's targets (:data:`TARGET_REDUCTION_PCT`, :data:`TARGET_DESIGN_S`).

Examples
--------
>>> pct(0.5, 1.0), pct(1.0, None)
(-50.0, None)
"""

from __future__ import annotations

import math
from typing import Any

from studies.report_designs import UNC, split_label
from studies.report_runs import DELAYS, TAIL_RATIO, TAIL_S, ReportRun

__all__ = ["PAPER_TABLE2", "PAPER_TABLE3", "REPORT_FORMAT", "SHIPPED", "TARGET_DESIGN_S", "TARGET_REDUCTION_PCT",
           "beyond_rows", "pct", "report_data"]

#: the format of ``report.json``
REPORT_FORMAT = "suspension-report/1"

#: the paper's Table 2 (random road, no input delay): scheme -> (RMS d2zc m/s^2, RMS d2phi rad/s^2,
#: printed reduction of d2zc %, printed reduction of d2phi %)
PAPER_TABLE2: dict[str, tuple[float, float, float | None, float | None]] = {
    UNC: (0.3872, 0.0945, None, None),
    "I": (0.1368, 0.0318, 64.66, 66.36),
    "II": (0.2823, 0.0655, 27.09, 30.75),
}
#: the paper's Table 3 (random road, tau(t) = 7.5 + 2.5 sin(t/25) ms), same layout
PAPER_TABLE3: dict[str, tuple[float, float, float | None, float | None]] = {
    UNC: (0.3872, 0.0945, None, None),
    "I": (0.2685, 0.0469, 30.66, 50.37),
    "III": (0.3521, 0.0754, 9.06, 20.21),
}

#: the shipped design's targets (issue 14): RMS reductions on the random road under tau(t), design time
TARGET_REDUCTION_PCT = 50.0
TARGET_DESIGN_S = 30.0

#: the label of the shipped design (``suspension synth --controller I``, method ``ride``)
SHIPPED = "I-ride"


def pct(x: float | None, ref: float | None) -> float | None:
    """Relative change of ``x`` against ``ref`` in %, None when undefined (``ref`` not positive, ``x`` not finite)."""
    if x is None or ref is None or not ref > 0 or not math.isfinite(x):
        return None
    return 100.0 * (x - ref) / ref


def _ride_row(r: ReportRun) -> dict[str, Any]:
    ride = r.ride or {}
    return {"controller": r.label, "road": r.road, "delay": r.delay, "steps": r.metrics.get("steps"),
            **{k: ride.get(k) for k in ("rms_d2zc", "rms_d2phi", "wk_rms_d2zc", "we_rms_d2phi", "peak_d2zc",
                                        "peak_d2phi", "peak_deflection_ratio", "peak_tyre_load_ratio",
                                        "peak_force", "deflection_violations", "tyre_load_violations",
                                        "force_violations")},
            **r.extra}


def _requirements(r: ReportRun, ref: ReportRun | None, zmax: float, umax: float) -> dict[str, Any]:
    ride = r.ride or {}
    d: dict[str, Any] = {"controller": r.label, "road": r.road, "delay": r.delay}
    if ref is not None and r.label != UNC:
        d["d2zc_change_pct"] = pct(ride.get("rms_d2zc"), (ref.ride or {}).get("rms_d2zc"))
        d["d2phi_change_pct"] = pct(ride.get("rms_d2phi"), (ref.ride or {}).get("rms_d2phi"))
        d["accel_smaller"] = (d["d2zc_change_pct"] is not None and d["d2phi_change_pct"] is not None
                              and d["d2zc_change_pct"] < 0 and d["d2phi_change_pct"] < 0)
    if r.road == "bump":
        rz, rp = r.extra.get("tail_ratio_d2zc"), r.extra.get("tail_ratio_d2phi")
        d["accel_converged"] = rz is not None and rp is not None and rz <= TAIL_RATIO and rp <= TAIL_RATIO
    defl = [x * zmax for x in ride.get("peak_deflection_ratio", [math.nan, math.nan])]
    d["peak_deflection_m"] = defl
    d["deflection_ok"] = all(x < zmax for x in defl) and not any(ride.get("deflection_violations", [1]))
    d["peak_tyre_load_ratio"] = ride.get("peak_tyre_load_ratio")
    d["tyre_ok"] = all(x < 1.0 for x in ride.get("peak_tyre_load_ratio", [math.inf])) and \
        not any(ride.get("tyre_load_violations", [1]))
    d["peak_force_N"] = ride.get("peak_force")
    d["force_at_limit"] = r.extra.get("force_at_limit")
    d["force_ok"] = all(x <= umax for x in ride.get("peak_force", [math.inf])) and \
        not any(ride.get("force_violations", [1]))
    d["constraints_met"] = bool(d["deflection_ok"] and d["tyre_ok"] and d["force_ok"])
    return d


def beyond_rows(cfg, arts, runs, data, gamma_ref: float) -> list[dict[str, Any]]:
    """One row per design beyond the paper's: its figures against issue 7's targets, all from this report's runs.

    Parameters
    ----------
    cfg : ProjectConfig
        the configuration (``zmax``, ``umax``).
    arts : dict
        ``label -> GainArtifact`` of every design (the paper's are passed over).
    runs : dict
        ``(label, road, delay) -> ReportRun`` (:attr:`studies.report_runs.HilRuns.runs`).
    data : dict
        :func:`report_data` of the same runs.
    gamma_ref : float
        the paper's certified γ of Controller I.

    Returns
    -------
    list of dict
        ``report.json``'s ``beyond_paper`` rows, in the order of ``arts``.
    """
    zmax, umax = float(cfg.design.zmax), float(cfg.design.umax)
    out = []
    for lab, art in arts.items():
        c, m = split_label(lab)
        if m == "paper":
            continue
        rnd = _requirements(runs[(lab, "random", "sine")], runs.get((UNC, "random", "sine")), zmax, umax)
        bump = _requirements(runs[(lab, "bump", "sine")], runs.get((UNC, "bump", "sine")), zmax, umax)
        pz, pp = rnd.get("d2zc_change_pct"), rnd.get("d2phi_change_pct")
        at_limit = bump.get("force_at_limit")
        wall = (art.solver or {}).get("wall_time_s")
        row = {"label": lab, "controller": c, "method": m, "gamma": art.gamma,
               "gamma_below_paper": (art.gamma < gamma_ref) if c == "I" else None,
               "certificate_passed": bool(art.certificate.get("passed")),
               "certificate_worst": art.certificate.get("worst_norm"),
               "random_d2zc_change_pct": pz, "random_d2phi_change_pct": pp,
               "random_reductions_met": (pz is not None and pp is not None and pz <= -TARGET_REDUCTION_PCT
                                         and pp <= -TARGET_REDUCTION_PCT),
               "bump_requirements_met": bool(bump.get("accel_smaller") and bump.get("accel_converged")
                                             and bump["constraints_met"]),
               "bump_peak_force_N": bump.get("peak_force_N"), "bump_force_at_limit": at_limit,
               "bump_force_within_limit": at_limit is not None and not any(at_limit),
               "design_time_s": wall, "design_time_met": wall is not None and wall <= TARGET_DESIGN_S,
               "solver": (art.solver or {}).get("solver")}
        row["all_targets_met"] = bool(row["gamma_below_paper"] is not False and row["certificate_passed"]
                                      and row["random_reductions_met"] and row["bump_requirements_met"]
                                      and row["bump_force_within_limit"] and row["design_time_met"])
        out.append(row)
    return out


def _cert_row(c: str, art, recheck) -> dict[str, Any]:
    cert = art.certificate
    return {"controller": c, "method": art.method, "label": art.label, "gamma": art.gamma, "preview": art.preview,
            "tau_certified_s": list(art.tau_certified_s), "passed": cert.get("passed"),
            "worst_norm": cert.get("worst_norm"), "worst_tau_s": cert.get("worst_tau_s"),
            "worst_ms_kg": cert.get("worst_ms_kg"), "worst_omega_rad_s": cert.get("worst_omega_rad_s"),
            "uncontrolled_norm": cert.get("uncontrolled_norm"), "all_stable": cert.get("all_stable"),
            "n_taus": len(cert.get("taus_s", [])), "n_masses": len(cert.get("masses_kg", [])),
            "solver": art.solver.get("solver"), "status": art.solver.get("status"),
            "iterations": art.solver.get("iterations"),
            "recheck_worst_norm": recheck.worst_norm, "recheck_passed": bool(recheck.passed)}


def _paper_row(ev, gamma_ref: float) -> dict[str, Any]:
    def cert(res):
        if res is None:
            return None
        return {"stable_points": sum(sum(r) for r in res.stable), "points": len(res.taus) * len(res.masses),
                "worst_norm": res.worst_norm if math.isfinite(res.worst_norm) else None,
                "worst_tau_s": res.worst_tau, "worst_ms_kg": res.worst_ms,
                "unstable_points": [list(p) for p in res.unstable_points],
                "uncontrolled_norm": res.uncontrolled_norm, "max_peak_on_axis": max(max(r) for r in res.peaks)}
    return {"gain": ev.gain, "controller": ev.controller, "ordering": ev.ordering, "sign": ev.sign, "key": ev.key,
            "K_project_order": [[float(x) for x in row] for row in ev.K],
            "spectral_abscissa_tau0_nominal": ev.spectral_abscissa, "tau0": cert(ev.tau0), "delay": cert(ev.delay),
            "stable_tau0_nominal": ev.stable_tau0_nominal, "stable_delay_nominal": ev.stable_delay_nominal,
            "below_paper_gamma": (bool(ev.delay.passed) if ev.delay is not None else None) if ev.gain == "K1" else None,
            "paper_gamma": gamma_ref if ev.gain == "K1" else None, "error": ev.error}


def report_data(cfg, arts, gains, runs, recheck, iii_delay, paper, paper_hil, ss, bump_duration, random_duration,
                bus, gamma_ref) -> dict[str, Any]:
    """The contents of ``report.json`` (before ``beyond_paper``, ``skipped_designs`` and ``faults`` are added).

    Parameters
    ----------
    cfg : ProjectConfig
        the configuration.
    arts, gains : dict
        ``label -> GainArtifact`` and ``label -> gain.json`` of the designs.
    runs, paper_hil : dict
        :attr:`studies.report_runs.HilRuns.runs` and :attr:`~studies.report_runs.HilRuns.paper_hil`.
    recheck : dict
        ``label ->`` the certificate run again on the stored K (:func:`synthesis.certificate.certify`).
    iii_delay : CertificateResult or None
        Controller III's certificate over the real delay range (None without Controller III).
    paper : sequence of PaperGainEvaluation
        the printed gains (:func:`studies.paper_gains.evaluate_paper_gains`).
    ss : SigmaSet
        the frequency responses (:func:`studies.figures.sigma_set`).
    bump_duration, random_duration : float
        simulated time of the runs, s.
    bus : str or None
        the bus asked for (its kind is recorded).
    gamma_ref : float
        the paper's certified γ of Controller I.

    Returns
    -------
    dict
        of format :data:`REPORT_FORMAT`.
    """
    from studies import figures
    from studies.paper_gains import ORDERING_DESCRIPTIONS

    zmax, umax = float(cfg.design.zmax), float(cfg.design.umax)
    req = []
    for (_lab, road, delay), r in runs.items():
        req.append(_requirements(r, runs.get((UNC, road, delay)), zmax, umax))
    dtaus = [t for t in ss.taus if t > 0]
    freq = {}
    for lab in ss.labels:
        for ms in ss.masses:
            z0, p0 = figures.band_peaks(ss, lab, ms, [0.0])
            zd, pd = figures.band_peaks(ss, lab, ms, dtaus) if dtaus else (None, None)
            freq[f"{lab}@{ms:g}"] = {"controller": lab, "ms": ms, "d2zc_4_8Hz_tau0": z0, "d2phi_1_2Hz_tau0": p0,
                                     "d2zc_4_8Hz_delay": zd, "d2phi_1_2Hz_delay": pd,
                                     "stable_tau0": ss.stable[(lab, ms, 0.0)],
                                     "stable_delay": ss.all_stable(lab, ms, dtaus) if dtaus else None}
    phil = []
    for (key, road, delay), r in paper_hil.items():
        if isinstance(r, str):
            phil.append({"key": key, "road": road, "delay": delay, "error": r})
        else:
            ref = runs.get((UNC, road, delay))
            row = _ride_row(r)
            row["requirements"] = _requirements(r, ref, zmax, umax)
            phil.append({"key": key, **row})
    return {
        "format": REPORT_FORMAT, "config": cfg.name, "spec_hash": cfg.spec_hash(),
        "settings": {"bump_duration_s": bump_duration, "random_duration_s": random_duration,
                     "bus": (bus or "auto").split(":")[0], "road_class": "B", "seed": 1,
                     "delays": dict(DELAYS), "Ts_s": cfg.controller.Ts, "preview_delay_s": cfg.vehicle.preview_delay,
                     "tail_window_s": TAIL_S, "tail_ratio": TAIL_RATIO},
        "gains": {c: str(p) for c, p in gains.items()},
        "paper": {"table2": {k: list(v) for k, v in PAPER_TABLE2.items()},
                  "table3": {k: list(v) for k, v in PAPER_TABLE3.items()}, "gamma_min_I": gamma_ref},
        "rms": [_ride_row(r) for r in runs.values()],
        "requirements": req,
        "certificates": [_cert_row(c, a, recheck[c]) for c, a in arts.items()],
        "iii_over_delay_range": None if iii_delay is None else {
            "worst_norm": iii_delay.worst_norm, "all_stable": bool(iii_delay.all_stable),
            "worst_tau_s": iii_delay.worst_tau, "worst_ms_kg": iii_delay.worst_ms, "gamma": iii_delay.gamma},
        "paper_gains": {"orderings": dict(ORDERING_DESCRIPTIONS),
                        "evaluations": [_paper_row(ev, gamma_ref) for ev in paper], "hil": phil},
        "frequency": freq,
    }
