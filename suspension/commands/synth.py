"""``suspension synth``: design and certify the gain(s) and write ``build/<name>/gain.json``.

Controller I by default gets the shipped ``ride`` design (ride comfort with an H-infinity bound certified for
the time-varying delay, build/<name>_I-ride/); ``--method paper`` solves Theorem 2 of the paper as published
(build/<name>_<C>/, the default for II and III)."""

from __future__ import annotations

import argparse
from pathlib import Path

from suspension.loading import DEFAULT_CONFIG, load_project
from suspension.progress import StageProgress, Ticker


def register(sub) -> None:
    p = sub.add_parser("synth", help="design the robust gain(s) and write build/<name>/gain.json",
                       description=__doc__)
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="configuration TOML (default: %(default)s)")
    p.add_argument("--controller", nargs="+", default=["I"], choices=["I", "II", "III"],
                   help="I: preview + delay, II: no preview + delay, III: preview without delay (default: I)")
    p.add_argument("--build-dir", type=Path, default=Path("build"), help="output root (default: %(default)s)")
    p.add_argument("--method", default=None, choices=["paper", "rcc", "ride"],
                   help="ride: the shipped design, a ride-comfort gain certified for the time-varying delay (channel "
                        "Krasovskii LMI), build/<name>_I-ride/; paper: Theorem 2 as published (the reproduction, "
                        "build/<name>_<C>/); rcc: H-infinity on the descriptor/Jensen/reciprocally-convex criterion, "
                        "build/<name>_<C>-rcc/ (default: ride for Controller I, paper for II and III)")
    p.add_argument("--solver", default=None,
                   help="cvxpy solver name (default: SUSPENSION_IPM for paper, CLARABEL for rcc and ride)")
    p.add_argument("--form", default="reduced", choices=["reduced", "published"],
                   help="LMI formulation: exact reduced form (default) or eq. 21-22 verbatim")
    p.add_argument("--force", action="store_true", help="solve again even if gain.json matches the spec")
    p.add_argument("--pareto", action="store_true",
                   help="trace the ride design's frontier instead (Controller I): certified gamma against "
                        "predicted RMS heave and pitch for several pitch weights and tuning caps (~5 min); writes "
                        "build/<name>_I-ride/frontier.json and frontier.png")
    p.add_argument("--speeds", metavar="LOW:HIGH",
                   help="a speed-scheduled Controller I over LOW..HIGH km/h (e.g. 20:130): the tool chooses the grid "
                        "(--grid-points speeds uniform in log v, refined where the interpolated controller fails its "
                        "fine-grid check), certifies a gain at each grid speed and writes "
                        "build/<name>_I-<method>-sched/schedule.json")
    p.add_argument("--grid-points", type=int, default=5,
                   help="with --speeds: the coarse grid's speeds, ends included (default: %(default)s)")
    p.add_argument("--fine-per-interval", type=int, default=4,
                   help="with --speeds: check speeds between each pair of grid speeds (default: %(default)s)")
    p.add_argument("--max-points", type=int, default=9,
                   help="with --speeds: refuse if refinement needs more grid speeds (default: %(default)s)")
    p.add_argument("--verbose-solver", action="store_true", help="show the solver's iteration log")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from can_bus.fingerprint import dbc_record
    from suspension_core.paths import check_output_dir
    from synthesis.pipeline import DEFAULT_METHOD, synthesize

    cfg = load_project(args.config)
    check_output_dir(args.build_dir, "--build-dir")
    rows = []
    from suspension_core.errors import ConfigError

    if args.speeds is not None:
        if args.pareto:
            raise ConfigError("--speeds and --pareto: expected one of them")
        return _schedule(cfg, args)
    if args.pareto:
        if args.controller != ["I"] or args.method not in (None, "ride"):
            raise ConfigError("--pareto traces the ride design's frontier: use it with --controller I and no other "
                              "--method")
        return _pareto(cfg, args.build_dir)
    for c in args.controller:
        if args.method not in (None, "paper") and c == "III":
            raise ConfigError(f"--method {args.method} designs a delayed controller: use --controller I or II")
        if args.method == "ride" and c != "I":
            raise ConfigError(f"--method {args.method} tunes the preview controller: use --controller I")
    for c in args.controller:
        method = args.method or DEFAULT_METHOD[c]
        with StageProgress(f"synth: Controller {c} ({method})", log_stages=False) as progress:
            art, path, reused = synthesize(cfg, c, args.build_dir, force=args.force, solver=args.solver,
                                           form=args.form, verbose=args.verbose_solver, method=method,
                                           dbc=dbc_record(), on_progress=progress)
        s, cert = art.solver, art.certificate
        what = "reused" if reused else "wrote"
        tag = c if method == "paper" else f"{c}-{method}"
        print(f"Controller {tag}: gamma = {art.gamma:.4f} ({s['status']}, {s['iterations']} iterations, "
              f"{s['wall_time_s']:.1f} s{' when it was solved' if reused else ''}); {what} {path}")
        rows.append((tag, art.gamma, cert["worst_norm"], cert["uncontrolled_norm"], cert["all_stable"], cert["passed"]))
    print()
    print(f"{'controller':<12} {'certified gamma':>15} {'achieved worst':>15} {'uncontrolled':>13} {'stable':>7} "
          f"{'passed':>7}")
    for c, g, w, u, st, ok in rows:
        print(f"{c:<12} {g:>15.4f} {w:>15.4f} {u:>13.4f} {str(st):>7} {str(ok):>7}")
    return 0


def _pareto(cfg, build_dir: Path) -> int:
    """``--pareto``: :func:`synthesis.ride.trace_frontier` on the configuration, a JSON record and a plot."""
    import json

    from studies.figures import plot_frontier
    from studies.paper_gains import PAPER_GAMMA_I
    from synthesis.artifact import gain_path
    from synthesis.ride import trace_frontier

    out = gain_path(build_dir, cfg.name, "I", "ride").parent
    with Ticker("synth --pareto: the ride design at each frontier point"):
        pts = trace_frontier(cfg.vehicle, cfg.design)
    out.mkdir(parents=True, exist_ok=True)
    rows = [dict(w_phi=p.w_phi, hinf_cap=p.hinf_cap, gamma=p.gamma, gamma_target_met=p.gamma_target_met,
                 predicted_rms_ratio_d2zc=p.predicted_rz, predicted_rms_ratio_d2phi=p.predicted_rp,
                 bump_peak_force_N=p.bump_u_N, design_time_s=p.design_time_s,
                 constant_delay_norm=p.constant_norm, K=p.K.tolist()) for p in pts]
    tmp = out / ".frontier.json.tmp"
    tmp.write_text(json.dumps(dict(config=cfg.name, spec_hash=cfg.spec_hash(), points=rows), indent=2) + "\n")
    tmp.replace(out / "frontier.json")
    plot_frontier(out / "frontier.png", pts, PAPER_GAMMA_I, title=f"ride design: certified γ against ride comfort "
                                                                  f"({cfg.name}, predicted)")
    print(f"{'w_phi':>6} {'cap':>6} {'certified gamma':>15} {'const-delay norm':>16} {'heave ratio':>11} "
          f"{'pitch ratio':>11} {'time [s]':>8}")
    for p in pts:
        print(f"{p.w_phi:>6g} {p.hinf_cap:>6.2f} {p.gamma:>15.4f} {p.constant_norm:>16.4f} {p.predicted_rz:>11.3f} "
              f"{p.predicted_rp:>11.3f} {p.design_time_s:>8.1f}")
    print(f"wrote {out / 'frontier.json'} and {out / 'frontier.png'}")
    return 0


def parse_speeds(text: str) -> tuple[float, float]:
    """``"LOW:HIGH"`` (km/h) -> ``(low, high)``; a one-line :class:`ConfigError` otherwise."""
    import math

    from suspension_core.errors import ConfigError

    parts = text.split(":")
    try:
        lo, hi = (float(x) for x in parts) if len(parts) == 2 else (math.nan, math.nan)
    except ValueError:
        lo = hi = math.nan
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi <= 300):
        raise ConfigError(f"--speeds {text!r}: expected LOW:HIGH in km/h with 0 < LOW < HIGH <= 300 (e.g. 20:130)")
    if round(lo, 1) != lo or round(hi, 1) != hi:
        raise ConfigError(f"--speeds {text!r}: expected speeds on a 0.1 km/h grid")
    return lo, hi


def _schedule(cfg, args: argparse.Namespace) -> int:
    """``--speeds``: :func:`synthesis.schedule_design.design_schedule` and its summary."""
    import time

    from can_bus.fingerprint import dbc_record
    from suspension_core.errors import ConfigError
    from synthesis.schedule_design import ScheduleOptions, design_schedule

    lo, hi = parse_speeds(args.speeds)
    if args.controller != ["I"]:
        raise ConfigError(f"--speeds schedules the preview Controller I: expected --controller I, not "
                          f"{' '.join(args.controller)}")
    method = args.method or "ride"
    opts = ScheduleOptions(n_initial=args.grid_points, max_points=args.max_points,
                           fine_per_interval=args.fine_per_interval)
    if not 2 <= args.grid_points <= args.max_points:
        raise ConfigError(f"--grid-points {args.grid_points}: expected from 2 to --max-points = {args.max_points}")
    t0 = time.perf_counter()
    with StageProgress(f"synth --speeds {lo:g}:{hi:g} (Controller I, {method})", log_stages=False) as progress:
        sched, path = design_schedule(cfg, (lo, hi), controller="I", method=method, dbc=dbc_record(),
                                      build_dir=args.build_dir, options=opts, solver=args.solver, force=args.force,
                                      on_progress=progress)
    wall = time.perf_counter() - t0
    c = sched.check
    print(f"speed schedule {lo:g}..{hi:g} km/h, Controller I ({method}): {len(sched.points)} grid speeds "
          f"({c['grid_rule']})")
    for r in c["refinements"]:
        print(f"  refined {r['interval_kmh'][0]:g}..{r['interval_kmh'][1]:g} km/h: inserted {r['inserted_kmh']:g} "
              f"(failed at {r['speed_kmh']:g} km/h: {r['failure']})")
    print(f"{'speed [km/h]':>12} {'d [s]':>7} {'certified gamma':>15} {'worst const-delay':>17}")
    for p, g in zip(sched.points, c["grid"]):
        print(f"{p.speed_kmh:>12g} {p.preview_delay_s:>7.4f} {p.gain.gamma:>15.4f} {g['worst_norm']:>17.4f}")
    print(f"fine-grid check of the interpolated controller ({len(c['fine'])} speeds):")
    print(f"{'speed [km/h]':>12} {'bound':>8} {'worst':>8} {'as run':>8} {'heave':>6} {'pitch':>6} {'passed':>6}")
    for r in c["fine"]:
        w = "inf" if r["worst_norm"] is None else f"{r['worst_norm']:.4f}"
        a = "inf" if r["as_run_worst_norm"] is None else f"{r['as_run_worst_norm']:.4f}"
        print(f"{r['speed_kmh']:>12g} {r['gamma_bound']:>8.4f} {w:>8} {a:>8} {r['ride_ratio_d2zc']:>6.3f} "
              f"{r['ride_ratio_d2phi']:>6.3f} {str(r['passed']):>6}")
    worst = c["worst_norm"]
    print(f"worst fine-grid norm {worst:.4f}; filter mismatch (interpolated vs ZOH of d(v)): max relative entry "
          f"error {c['max_filter_rel_error']:.3g}, effect on the worst norm {c['max_filter_norm_effect']:.3g}; "
          f"passed: {c['passed']}")
    print(f"wrote {path} in {wall:.1f} s")
    return 0
