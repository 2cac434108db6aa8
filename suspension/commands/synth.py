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
