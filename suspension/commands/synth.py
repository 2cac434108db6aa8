"""``suspension synth``: design and certify the gain(s) and write ``build/<name>/gain.json``.

Controller I by default gets the shipped ``ride`` design (ride comfort with an H-infinity bound certified for
the time-varying delay, build/<name>_I-ride/); ``--method paper`` solves Theorem 2 of the paper as published
(build/<name>_<C>/, the default for II and III)."""

from __future__ import annotations

import argparse
from pathlib import Path

from suspension.config import DEFAULT_CONFIG, load_config
from suspension.progress import Ticker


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
    p.add_argument("--verbose-solver", action="store_true", help="show the solver's iteration log")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from suspension.paths import check_output_dir
    from synthesis.pipeline import DEFAULT_METHOD, synthesize

    cfg = load_config(args.config)
    check_output_dir(args.build_dir, "--build-dir")
    rows = []
    from suspension.errors import ConfigError

    for c in args.controller:
        if args.method not in (None, "paper") and c == "III":
            raise ConfigError(f"--method {args.method} designs a delayed controller: use --controller I or II")
        if args.method == "ride" and c != "I":
            raise ConfigError(f"--method {args.method} tunes the preview controller: use --controller I")
    for c in args.controller:
        method = args.method or DEFAULT_METHOD[c]
        with Ticker(f"synth: Controller {c} ({method}, {args.solver or 'default solver'})"):
            art, path, reused = synthesize(cfg, c, args.build_dir, force=args.force, solver=args.solver,
                                           form=args.form, verbose=args.verbose_solver, method=method)
        s, cert = art.solver, art.certificate
        what = "reused" if reused else "wrote"
        tag = c if method == "paper" else f"{c}-{method}"
        print(f"Controller {tag}: gamma = {art.gamma:.4f} ({s['status']}, {s['iterations']} iterations, "
              f"{s['wall_time_s']:.1f} s{' when it was solved' if reused else ''}); {what} {path}")
        rows.append((tag, art.gamma, cert["worst_norm"], cert["uncontrolled_norm"], cert["all_stable"], cert["passed"]))
    print()
    print(f"{'controller':<12} {'certified gamma':>15} {'achieved worst':>15} {'uncontrolled':>13} {'stable':>7} {'passed':>7}")
    for c, g, w, u, st, ok in rows:
        print(f"{c:<12} {g:>15.4f} {w:>15.4f} {u:>13.4f} {str(st):>7} {str(ok):>7}")
    return 0
