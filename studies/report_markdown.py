"""The text of the comparison report, ``report.md``, from the data of ``report.json``
(:func:`studies.report_data.report_data`) and the runs it was computed from.

:func:`comparison_markdown` writes the header, the summary (led by the shipped design's line), the RMS
tables in the form of the paper's Tables 2 and 3 and for the bump, the four design requirements, the
certificates and the designs beyond the paper, the printed gains K1-K3, the frequency and time responses
(the figures of :mod:`studies.figures`), the fault campaign (:mod:`studies.campaign`), and last the one
section that is not deterministic, *This invocation* (run ids and wall-clock times).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

from studies.markdown import arrow, fmt, md_table, yn
from studies.report_data import PAPER_TABLE2, PAPER_TABLE3, SHIPPED, TARGET_DESIGN_S, TARGET_REDUCTION_PCT, pct
from studies.report_designs import UNC, display_name, split_label
from studies.report_runs import DELAY_SHORT, DELAYS, TAIL_RATIO, TAIL_S
from studies.run_report import RUN_REPORT_FILE

__all__ = ["arts_gamma", "comparison_markdown", "q_ratio"]


def _rms_table(runs, labels, road: str, delay: str, paper: dict | None) -> str:
    ref = runs[(UNC, road, delay)].ride or {}
    head = ["Performance index", *(display_name(lab) for lab in labels)]
    rows = []
    for key, sym, unit, k in (("rms_d2zc", "z̈c", "m/s²", 0), ("rms_d2phi", "φ̈", "rad/s²", 1)):
        cells = [f"RMS {sym} [{unit}], this model"]
        for lab in labels:
            v = (runs[(lab, road, delay)].ride or {}).get(key)
            cells.append(fmt(v) + ("" if lab == UNC else arrow(pct(v, ref.get(key)))))
        rows.append(cells)
        if paper is not None:
            cells = [f"RMS {sym} [{unit}], paper"]
            for lab in labels:
                p = paper.get(lab)
                if p is None:
                    cells.append("–")
                else:
                    printed = p[2 + k]
                    cells.append(fmt(p[k]) + ("" if printed is None else f" (↓{printed:.2f} %)"))
            rows.append(cells)
    # ISO 2631-1 frequency weighting (Wk vertical, We rotational): what a passenger feels
    for key, name in (("wk_rms_d2zc", "Wk-weighted RMS z̈c [m/s²], this model"),
                      ("we_rms_d2phi", "We-weighted RMS φ̈ [rad/s²], this model")):
        cells = [name]
        for lab in labels:
            v = (runs[(lab, road, delay)].ride or {}).get(key)
            cells.append(fmt(v) + ("" if lab == UNC else arrow(pct(v, ref.get(key)))))
        rows.append(cells)
    return md_table(head, rows, right=range(1, len(head)))


def _beyond_markdown(data: dict[str, Any], gamma_ref: float) -> list[str]:
    rows = data.get("beyond_paper") or []
    skipped = data.get("skipped_designs") or {}
    if not rows and not skipped:
        return []
    L = ["### Designs beyond the paper, against the shipped design's targets", ""]
    L.append(f"`suspension synth --method <m>` designs (docs/synthesis.md, *The shipped design*), judged by this "
             f"report's own runs: certified γ below the paper's {gamma_ref} (Controller I); RMS z̈c and φ̈ each at least "
             f"{TARGET_REDUCTION_PCT:g} % below Uncontrolled on the random road with τ(t); on the bump with τ(t) the "
             "four design requirements, with the command never at the ±umax limit (no reliance on saturation); "
             f"designed in at most {TARGET_DESIGN_S:g} s (the time recorded in its gain.json).")
    L.append("")
    if rows:
        head = ["design", "certified γ", f"< {gamma_ref}", "certificate worst", "random τ(t): z̈c", "φ̈",
                f"both ≤ −{TARGET_REDUCTION_PCT:g} %", "bump τ(t): requirements", "peak |u| [N]", "at limit",
                "design time [s]", f"≤ {TARGET_DESIGN_S:g} s", "all targets"]
        body = []
        for r in rows:
            pf = r["bump_peak_force_N"] or [math.nan, math.nan]
            body.append([display_name(r["label"]), fmt(r["gamma"]), yn(r["gamma_below_paper"]),
                         f"{fmt(r['certificate_worst'])} ({'passed' if r['certificate_passed'] else 'FAILED'})",
                         arrow(r["random_d2zc_change_pct"]).strip() or "–",
                         arrow(r["random_d2phi_change_pct"]).strip() or "–", yn(r["random_reductions_met"]),
                         yn(r["bump_requirements_met"]), "/".join(f"{x:.0f}" for x in pf),
                         "/".join(str(x) for x in (r["bump_force_at_limit"] or ["–", "–"])),
                         fmt(r["design_time_s"], 1) + (f" ({r['solver']})" if r["solver"] else ""),
                         yn(r["design_time_met"]), yn(r["all_targets_met"])])
        L.append(md_table(head, body, right=(1, 3, 4, 5, 8, 10)))
        L.append("")
    for lab, why in skipped.items():
        L.append(f"- {display_name(lab)} left out (its gain.json is in the build folder but does not match): {why}")
    if skipped:
        L.append("")
    return L


def comparison_markdown(cfg, data, labels, runs, paper, paper_hil, ss, fig3_label, out_dir: Path, wall, timings,
                        total_wall: float, runs_dir: Path, campaign: Any = None) -> str:
    """The text of ``report.md``.

    Parameters
    ----------
    cfg : ProjectConfig
        the configuration.
    data : dict
        the report's data (:func:`studies.report_data.report_data`, with ``beyond_paper`` and ``skipped_designs``).
    labels : list of str
        the uncontrolled car first, then every design.
    runs, paper_hil, wall : dict
        the runs (:class:`studies.report_runs.HilRuns`).
    paper : sequence of PaperGainEvaluation
        the printed gains.
    ss : SigmaSet
        the frequency responses.
    fig3_label : str or None
        the design of Fig. 3 (None: no Fig. 3).
    out_dir : Path
        where the report is published (the links to the run reports are relative to it).
    timings : dict
        phase -> wall-clock time, s; ``total_wall`` the whole report's.
    runs_dir : Path
        parent of the run folders.
    campaign : CampaignResult, optional
        the fault campaign (section 8), None to leave it out.

    Returns
    -------
    str
    """
    from studies import figures
    from studies.paper_gains import ORDERING_DESCRIPTIONS, PAPER_GAINS

    st = data["settings"]
    zmax, umax = float(cfg.design.zmax), float(cfg.design.umax)
    L: list[str] = []
    add = L.append
    add(f"# Comparison with the seed paper: {cfg.name}")
    add("")
    add("Pang, Wang, Zhang, Xu (2019), *Robust state-feedback control design for active suspension system with "
        "time-varying input delay and wheelbase preview information*, J. Franklin Inst. 356:1899–1923 — "
        "against this project's synthesis, certificate and lockstep HIL (firmware replica ↔ plant emulator over CAN).")
    add("")
    add(f"Configuration `{cfg.name}` (spec hash `{cfg.spec_hash()[:12]}`), v = {cfg.vehicle.speed:g} m/s, "
        f"wheelbase preview d = {cfg.vehicle.preview_delay:.4g} s, ECU period Ts = {cfg.controller.Ts * 1e3:g} ms, "
        f"bus `{st['bus']}`. Bump (eq. 63): {st['bump_duration_s']:g} s simulated; random road (eq. 64, ISO 8608 "
        f"class B, f0 = 0.011 v Hz, seed 1, the same road for every controller): {st['random_duration_s']:g} s. "
        f"Delays: {DELAYS['zero']}; {DELAYS['sine']} (over a run of {st['random_duration_s']:g} s it spans "
        f"7.5–{7.5 + 2.5 * math.sin(st['random_duration_s'] / 25.0):.2f} ms; the certificates below cover "
        f"{cfg.design.tau_min_ms:g}–{cfg.design.tau_max_ms:g} ms). Every number below is measured on the HIL "
        "(exact wheelbase delay at the rear wheel, exact actuator delay, ±1500 N saturation, 1 kHz ECU in fixed "
        "point).")
    add("")
    # ---- summary
    add("## Summary")
    add("")
    for line in _summary(data, runs, labels, paper):
        add(f"- {line}")
    add("")
    # ---- tables 2-3
    add("## 1. RMS accelerations under the random road (the paper's Tables 2 and 3)")
    add("")
    add("The paper's own numbers are in the *paper* rows (its printed reductions in brackets); a dash: "
        "not in that table of the paper. Changes are against Uncontrolled on the same road.")
    add("")
    add(f"**Table 2** — random road, {DELAYS['zero']}.")
    add("")
    add(_rms_table(runs, labels, "random", "zero", PAPER_TABLE2))
    add("")
    add(f"**Table 3** — random road, {DELAYS['sine']}.")
    add("")
    add(_rms_table(runs, labels, "random", "sine", PAPER_TABLE3))
    add("")
    ref = runs[(UNC, "random", "zero")].ride or {}
    rz, rp = ref.get("rms_d2zc"), ref.get("rms_d2phi")
    add("The paper gives neither the duration nor f0 nor the noise convention of its random road, so the relative "
        f"changes are what compares. The uncontrolled car of this model (the paper's Table 1 parameters) gives "
        f"RMS z̈c = {fmt(rz)} and φ̈ = {fmt(rp)} over {st['random_duration_s']:g} s, i.e. "
        f"{fmt(rz / PAPER_TABLE2[UNC][0] if rz else None, 2)} and {fmt(rp / PAPER_TABLE2[UNC][1] if rp else None, 2)} "
        "times the paper's 0.3872 and 0.0945.")
    add("")
    add("## 2. RMS accelerations under the bump (no table in the paper)")
    add("")
    for delay in DELAYS:
        add(f"**Bump, {DELAYS[delay]}.**")
        add("")
        add(_rms_table(runs, labels, "bump", delay, None))
        add("")
    # ---- requirements
    add("## 3. The four design requirements")
    add("")
    add("(1) z̈c, φ̈ → small: RMS below Uncontrolled on the same road and delay; on the bump also *converged*: "
        f"the largest |z̈c| and |φ̈| over the last {TAIL_S:g} s at most {TAIL_RATIO * 100:g} % of the run's peak. "
        f"(2) |zsi − zui| < {zmax:g} m; (3) dynamic/static tyre-load ratio < 1; (4) |ui| ≤ {umax:g} N "
        "(the ECU saturates its command at the limit, so (4) holds by construction; *at limit* counts the samples "
        "where the controller asked for the full force). Front/rear values.")
    add("")
    head = ["Controller", "road", "delay", "RMS z̈c", "RMS φ̈", "smaller", "tail z̈c/φ̈ (bump)", "converged",
            "max |zs−zu| [m]", "< 0.1 m", "max tyre-load ratio", "< 1", "max |u| [N]", "at limit [samples]",
            "≤ 1500 N"]
    rows = []
    for q in data["requirements"]:
        r = runs[(q["controller"], q["road"], q["delay"])]
        ride = r.ride or {}
        tail = (f"{q_ratio(r.extra, 'd2zc')}/{q_ratio(r.extra, 'd2phi')}" if q["road"] == "bump" else "–")
        rows.append([display_name(q["controller"]), q["road"], DELAY_SHORT[q["delay"]], fmt(ride.get("rms_d2zc")),
                     fmt(ride.get("rms_d2phi")), "ref." if q["controller"] == UNC else yn(q.get("accel_smaller")),
                     tail, yn(q.get("accel_converged")) if q["road"] == "bump" else "–",
                     "/".join(fmt(x, 4) for x in q["peak_deflection_m"]), yn(q["deflection_ok"]),
                     "/".join(fmt(x, 3) for x in (q["peak_tyre_load_ratio"] or [math.nan] * 2)), yn(q["tyre_ok"]),
                     "/".join(f"{x:.0f}" for x in (q["peak_force_N"] or [math.nan] * 2)),
                     "/".join(str(x) for x in (q["force_at_limit"] or ["–", "–"])), yn(q["force_ok"])])
    add(md_table(head, rows, right=(3, 4)))
    add("")
    # ---- certificates
    add("## 4. Certificates of the synthesis")
    add("")
    add("From each `gain.json` (certified γ of the LMI design, and the project's independent certificate: the "
        "closed-loop H∞ norm żrf → z1 over constant delays × body masses with the exact delay e^(−jωτ), stability "
        "by the generalised Nyquist criterion); *re-checked* is the same certificate run again now on the stored K.")
    add("")
    head = ["Controller", "certified γ", "paper γ", "certificate", "worst ‖Tz1w‖∞", "at (τ, ms, ω)",
            "uncontrolled ‖Tz1w‖∞", "grid", "re-checked", "solver"]
    rows = []
    for c in data["certificates"]:
        tau_c = c["tau_certified_s"]
        where = (f"{c['worst_tau_s'] * 1e3:g} ms, {c['worst_ms_kg']:g} kg, {c['worst_omega_rad_s']:.4g} rad/s"
                 if c["worst_omega_rad_s"] is not None else "–")
        grid = (f"τ = 0 × {c['n_masses']} masses" if tau_c[1] == 0 else
                f"{c['n_taus']} τ in {tau_c[0] * 1e3:g}–{tau_c[1] * 1e3:g} ms × {c['n_masses']} masses")
        rows.append([display_name(c["controller"]), fmt(c["gamma"]), fmt(data["paper"]["gamma_min_I"])
                     if split_label(c["controller"])[0] == "I" else "–", "passed" if c["passed"] else "**FAILED**",
                     fmt(c["worst_norm"]), where, fmt(c["uncontrolled_norm"]), grid,
                     f"{fmt(c['recheck_worst_norm'])} ({'passed' if c['recheck_passed'] else 'FAILED'})",
                     f"{c['solver']} {c['status']}, {c['iterations']} it."])
    add(md_table(head, rows, right=(1, 4, 6)))
    add("")
    iii = data["iii_over_delay_range"]
    if iii is not None:
        add(f"Controller III is certified for its own, delay-free claim only. Over the real delays "
            f"{cfg.design.tau_min_ms:g}–{cfg.design.tau_max_ms:g} ms its worst-case norm is "
            f"{fmt(iii['worst_norm'])} (at τ = {iii['worst_tau_s'] * 1e3:g} ms, {iii['worst_ms_kg']:g} kg; "
            f"{'stable at every grid point' if iii['all_stable'] else 'UNSTABLE at some grid point'}) against its "
            f"γ = {fmt(iii['gamma'])}: the certificate refuses it there.")
        add("")
    add(f"The paper reports γmin = {data['paper']['gamma_min_I']} for Controller I; this model certifies "
        + (f"{fmt(arts_gamma(data, 'I'))}" if arts_gamma(data, "I") is not None else "–")
        + " with the published LMIs (docs/synthesis.md) — the paper's γ2 is not stated, so the generalised-H2 "
          "rows (`design.w_l2_bound`) are this project's choice.")
    add("")
    for line in _beyond_markdown(data, data["paper"]["gamma_min_I"]):
        add(line)
    # ---- paper gains
    add("## 5. The paper's printed gains K1–K3 in this model")
    add("")
    add("The gains are copied as literal constants from the seed (`studies/paper_gains.py`, Section 4 of the paper): "
        + "; ".join(f"{g.name} (Controller {g.controller}) = {g.scale:.0e} × (2 × {len(g.printed[0])})"
                    for g in PAPER_GAINS)
        + ". The paper does not say in which state order they are printed. State orderings evaluated:")
    add("")
    for k, desc in ORDERING_DESCRIPTIONS.items():
        add(f"- **{k}**: {desc}")
    add("")
    add("Each with the printed sign, and (diagnostic only) with u → −u. Units taken as SI. The certificate is "
        "the project's (same grids as for the designs: 11 delays over 5–10 ms × 5 masses; and τ = 0 × 5 masses); "
        "a norm is only a gain when every grid point is stable (∞ otherwise).")
    add("")
    head = ["gain", "order", "sign", "max Re λ, τ = 0, 690 kg [1/s]", "τ = 0: stable", "τ = 0: worst ‖Tz1w‖∞",
            "5–10 ms: stable", "5–10 ms: worst ‖Tz1w‖∞", "≤ paper γ 8.5394"]
    rows = []
    for ev in data["paper_gains"]["evaluations"]:
        t0, td = ev["tau0"], ev["delay"]
        rows.append([f"{ev['gain']} ({ev['controller']})", ev["ordering"], "printed" if ev["sign"] == 1 else "u → −u",
                     f"{ev['spectral_abscissa_tau0_nominal']:.4g}",
                     f"{t0['stable_points']}/{t0['points']}" if t0 else "–",
                     fmt(t0["worst_norm"]) if t0 and t0["worst_norm"] is not None else "∞ (unstable)",
                     f"{td['stable_points']}/{td['points']}" if td else ("not evaluable" if ev["error"] else "–"),
                     fmt(td["worst_norm"]) if td and td["worst_norm"] is not None else "∞ (unstable)",
                     "–" if ev["below_paper_gamma"] is None else yn(ev["below_paper_gamma"])])
    add(md_table(head, rows, right=(3, 5, 7)))
    add("")
    errs = [ev for ev in data["paper_gains"]["evaluations"] if ev["error"]]
    for ev in errs:
        add(f"- {ev['key']}: certificate not evaluable: {ev['error']}")
    if errs:
        add("")
    for line in _paper_findings(data, runs):
        add(f"- {line}")
    add("")
    add("**HIL with the printed gains** (printed sign, run where the loop is stable at the nominal mass for that "
        "delay; RMS change against Uncontrolled on the same road and delay):")
    add("")
    phil = data["paper_gains"]["hil"]
    if phil:
        head = ["gain", "road", "delay", "RMS z̈c", "RMS φ̈", "max |zs−zu| [m]", "max tyre-load ratio", "max |u| [N]",
                "at limit", "constraints met"]
        rows = []
        for p in phil:
            if "error" in p:
                rows.append([p["key"], p["road"], DELAY_SHORT[p["delay"]], f"not run: {p['error']}", "", "", "", "",
                             "", ""])
                continue
            q = p["requirements"]
            rows.append([p["key"], p["road"], DELAY_SHORT[p["delay"]],
                         fmt(p["rms_d2zc"]) + arrow(q.get("d2zc_change_pct")),
                         fmt(p["rms_d2phi"]) + arrow(q.get("d2phi_change_pct")),
                         "/".join(fmt(x, 4) for x in q["peak_deflection_m"]),
                         "/".join(fmt(x, 3) for x in q["peak_tyre_load_ratio"]),
                         "/".join(f"{x:.0f}" for x in q["peak_force_N"]),
                         "/".join(str(x) for x in q["force_at_limit"]), yn(q["constraints_met"])])
        add(md_table(head, rows))
    else:
        add("None: no printed gain gives a stable loop at the nominal mass in this model.")
    add("")
    # ---- frequency responses
    add("## 6. Frequency responses (the paper's Fig. 2 and 3)")
    add("")
    add("Maximum singular value from the front road velocity żrf to the body heave and pitch accelerations on the "
        "true plant (the rear wheel sees the exact wheelbase delay; preview controllers run their Padé filter, as "
        "the ECU does). Top row τ = 0; bottom row constant delays over "
        f"{cfg.design.tau_min_ms:g}–{cfg.design.tau_max_ms:g} ms (upper envelope; band = range). Grey: the ISO 2631 "
        "sensitive bands the paper quotes (4–8 Hz vertical, 1–2 Hz pitch).")
    add("")
    add(f"![Fig. 2: controllers]({figures.FIG2_FILE})")
    add("")
    if fig3_label is not None:
        add(f"![Fig. 3: ±10 % body mass]({figures.FIG3_FILE})")
        add("")
    add("Largest σmax in the sensitive bands (z̈c/żrf in 1/s over 4–8 Hz, φ̈/żrf in rad/(m s) over 1–2 Hz), "
        "worst over the delays of the row:")
    add("")
    head = ["Controller", "ms [kg]", "z̈c 4–8 Hz, τ = 0", "z̈c 4–8 Hz, 5–10 ms", "φ̈ 1–2 Hz, τ = 0",
            "φ̈ 1–2 Hz, 5–10 ms", "stable τ = 0 / 5–10 ms"]
    rows = []
    nominal = float(cfg.vehicle.ms)
    for lab in ss.labels:
        for ms in ss.masses:
            if ms != nominal and lab not in (UNC, fig3_label):
                continue
            f = data["frequency"][f"{lab}@{ms:g}"]
            rows.append([display_name(lab), f"{ms:g}", fmt(f["d2zc_4_8Hz_tau0"], 3), fmt(f["d2zc_4_8Hz_delay"], 3),
                         fmt(f["d2phi_1_2Hz_tau0"], 3), fmt(f["d2phi_1_2Hz_delay"], 3),
                         f"{yn(f['stable_tau0'])} / {yn(f['stable_delay'])}"])
    add(md_table(head, rows, right=(1, 2, 3, 4, 5)))
    add("")
    # ---- time responses
    add("## 7. Time responses (the paper's Fig. 4–7)")
    add("")
    for (road, delay), fname in figures.TIME_FIGURES.items():
        add(f"![{road}, {DELAY_SHORT[delay]}]({fname})")
        add("")
    # ---- faults
    if campaign is not None:
        from studies.campaign import campaign_markdown

        add("## 8. Faults: what the firmware does when things go wrong")
        add("")
        add("Each fault injected into the lockstep HIL (`suspension faults`; `faults.md` and `faults.json` beside "
            "this report). The checks: the command stays within ±umax; a sensor loss of 3 ticks, an "
            "out-of-range frame or more than 3 E2E errors in 20 ticks puts the firmware in FAIL_SAFE, where the "
            "force ramps to 0 N within 0.1 s; it returns to ACTIVE after 100 good samples; every counter equals "
            "what an independent oracle predicts from the injected faults, and the CtrlStatus frame carries it; "
            "the four design requirements.")
        add("")
        add(campaign_markdown(campaign, run_ids=False))
    # ---- this invocation
    add("## This invocation (not deterministic: run ids and wall-clock times)")
    add("")
    head = ["run", "controller", "road", "delay", "wall [s]", "real-time factor"]
    rows = []
    all_runs = list(runs.values()) + [r for r in paper_hil.values() if not isinstance(r, str)]
    for r in all_runs:
        rel = os.path.relpath(r.run_dir, out_dir)
        tm = r.metrics.get("timing") or {}
        rtf = tm.get("real_time_factor")
        rows.append([f"[{r.run_dir.name}]({rel}/{RUN_REPORT_FILE})", display_name(r.label), r.road,
                     DELAY_SHORT[r.delay],
                     f"{wall.get((r.label, r.road, r.delay), math.nan):.1f}", f"{rtf:.2f}×" if rtf else "–"])
    add(md_table(head, rows, right=(4, 5)))
    add("")
    add("Phases: " + ", ".join(f"{k} {v:.1f} s" for k, v in timings.items()) + f"; total {total_wall:.1f} s.")
    add("")
    return "\n".join(L)


def q_ratio(extra: dict, key: str) -> str:
    """A bump run's tail ratio of signal ``key`` (``d2zc``, ``d2phi``) from :attr:`ReportRun.extra` in %,
    ``–`` without."""
    v = extra.get(f"tail_ratio_{key}")
    return "–" if v is None else f"{100 * v:.1f} %"


def arts_gamma(data: dict, c: str) -> float | None:
    """The certified γ of label ``c`` in the report data's certificate rows, None when it is not there."""
    for row in data["certificates"]:
        if row["controller"] == c:
            return row["gamma"]
    return None


def _shipped_line(data, runs, labels) -> list[str]:
    """The summary's first line: the shipped design beside the passive car, Controllers I-III and the paper."""
    if SHIPPED not in labels:
        return []
    row = next((r for r in data.get("beyond_paper") or [] if r["label"] == SHIPPED), None)
    parts = []
    for delay in DELAYS:
        key = (SHIPPED, "random", delay)
        if key not in runs or (UNC, "random", delay) not in runs:
            continue
        ref, r = runs[(UNC, "random", delay)].ride or {}, runs[key].ride or {}
        pz, pp = pct(r.get("rms_d2zc"), ref.get("rms_d2zc")), pct(r.get("rms_d2phi"), ref.get("rms_d2phi"))
        others = []
        for lab in ("I", "II", "III"):
            o = (runs.get((lab, "random", delay)).ride or {}) if (lab, "random", delay) in runs else {}
            if o:
                others.append(f"{lab} {arrow(pct(o.get('rms_d2zc'), ref.get('rms_d2zc'))).strip() or '–'}")
        paper = PAPER_TABLE2 if delay == "zero" else PAPER_TABLE3
        pap = (f"; the paper's I: ↓{paper['I'][2]:.2f} % / ↓{paper['I'][3]:.2f} %"
               if "I" in paper and paper["I"][2] is not None and paper["I"][3] is not None else "")
        parts.append(f"{DELAY_SHORT[delay]}: z̈c {arrow(pz).strip() or '–'}, φ̈ {arrow(pp).strip() or '–'} "
                     f"(z̈c of {', '.join(others) or 'no other design'}{pap})")
    g = row["gamma"] if row else None
    head = (f"**Shipped controller ({display_name(SHIPPED)}, `suspension synth --controller I`)**: "
            f"certified γ = {fmt(g)} "
            f"for every τ(t) in the delay range at any rate and every mass of the polytope "
            f"(paper's γmin {data['paper']['gamma_min_I']}); random road vs the passive car, " + "; ".join(parts))
    if row:
        pf = row["bump_peak_force_N"] or [math.nan, math.nan]
        head += (f"; bump τ(t): requirements {'met' if row['bump_requirements_met'] else 'NOT met'}, peak |u| "
                 + "/".join(f"{x:.0f}" for x in pf) + " N"
                 + (", never at the limit" if row["bump_force_within_limit"] else ", AT THE LIMIT")
                 + f"; designed in {fmt(row['design_time_s'], 1)} s.")
    return [head]


def _summary(data, runs, labels, paper) -> list[str]:
    out = _shipped_line(data, runs, labels)
    for table, delay, pt in (("Table 2", "zero", PAPER_TABLE2), ("Table 3", "sine", PAPER_TABLE3)):
        ref = runs[(UNC, "random", delay)].ride or {}
        parts = []
        for lab in labels[1:]:
            r = runs[(lab, "random", delay)].ride or {}
            pz, pp = pct(r.get("rms_d2zc"), ref.get("rms_d2zc")), pct(r.get("rms_d2phi"), ref.get("rms_d2phi"))
            paper_s = ""
            if lab in pt:
                paper_s = f"; paper ↓{pt[lab][2]:.2f} % / ↓{pt[lab][3]:.2f} %"
            parts.append(f"{lab}: z̈c {arrow(pz).strip() or '–'}, φ̈ {arrow(pp).strip() or '–'}{paper_s}")
        out.append(f"Random road, {DELAY_SHORT[delay]} ({table} form): "
                   + ("; ".join(parts) if parts else "no controllers") + ".")
    for delay in DELAYS:
        ref = runs[(UNC, "bump", delay)].ride or {}
        worse = []
        for lab in labels[1:]:
            r = runs[(lab, "bump", delay)].ride or {}
            p = pct(r.get("rms_d2zc"), ref.get("rms_d2zc"))
            if p is not None and p > 0:
                worse.append(f"Controller {lab} raises RMS z̈c on the bump ({DELAY_SHORT[delay]}): "
                             f"{fmt(r.get('rms_d2zc'))} against {fmt(ref.get('rms_d2zc'))} m/s² uncontrolled"
                             f"{arrow(p)}.")
        out.extend(worse)
    bad = [q for q in data["requirements"] if not q["constraints_met"]]
    if bad:
        out.append("Constraints (2)-(4) violated in: " + ", ".join(f"{display_name(q['controller'])} {q['road']} "
                                                                  f"{DELAY_SHORT[q['delay']]}" for q in bad) + ".")
    else:
        out.append("Constraints (2)-(4) — travel < 0.1 m, tyre-load ratio < 1, |u| ≤ 1500 N — hold in every run.")
    g = arts_gamma(data, "I")
    if g is not None:
        out.append(f"Controller I certified γ = {fmt(g)} here against the paper's "
                   f"γmin = {data['paper']['gamma_min_I']}.")
    for r in data.get("beyond_paper") or []:
        missed = [what for what, ok in (("γ below the paper's", r["gamma_below_paper"] is not False),
                                        ("−50 % on both accelerations", r["random_reductions_met"]),
                                        ("the bump requirements", r["bump_requirements_met"]),
                                        ("force below the limit", r["bump_force_within_limit"]),
                                        (f"≤ {TARGET_DESIGN_S:g} s design time", r["design_time_met"])) if not ok]
        out.append(f"{display_name(r['label'])}: certified γ = {fmt(r['gamma'])}; random road τ(t): z̈c "
                   f"{arrow(r['random_d2zc_change_pct']).strip() or '–'}, "
                   f"φ̈ {arrow(r['random_d2phi_change_pct']).strip() or '–'}; "
                   + ("every target met." if not missed else "misses " + ", ".join(missed) + "."))
    out.extend(_paper_findings(data, runs)[:1])
    return out


def _paper_findings(data, runs) -> list[str]:
    evs = [e for e in data["paper_gains"]["evaluations"] if e["sign"] == 1]
    lines = []
    def verdict(e):
        td = e["delay"]
        s0 = "stable at τ = 0" if e["stable_tau0_nominal"] else "unstable at τ = 0"
        if td is None:
            sd = "delay range not evaluable"
        elif td["worst_norm"] is not None:
            sd = (f"stable over 5–10 ms with worst ‖Tz1w‖∞ = {td['worst_norm']:.4g} "
                  f"(uncontrolled {td['uncontrolled_norm']:.4g})")
        else:
            sd = f"unstable at {td['points'] - td['stable_points']} of {td['points']} delay/mass points"
        return f"{s0} (max Re λ = {e['spectral_abscissa_tau0_nominal']:.3g} 1/s), {sd}"
    a = [e for e in evs if e["ordering"] == "A"]
    if a:
        lines.append("Printed gains, assumed state order A, as printed: " +
                     "; ".join(f"{e['gain']} {verdict(e)}" for e in a) + ".")
    b = [e for e in evs if e["ordering"] == "B"]
    if b:
        lines.append("Alternative order B, as printed: " + "; ".join(f"{e['gain']} {verdict(e)}" for e in b) + ".")
    return lines
