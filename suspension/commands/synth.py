"""``suspension synth``: solve Theorem 2 (or the BRL) and write ``build/<name>/gain.json``."""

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
    p.add_argument("--method", default="paper", choices=["paper", "rcc", "hinf", "comfort", "ride"],
                   help="paper: Theorem 2 as published (the reproduction, build/<name>_<C>/); rcc: H-infinity on the "
                        "descriptor/Jensen/reciprocally-convex criterion; hinf: lowest certified gamma (slack iteration on a "
                        "fixed-K Wirtinger/RCC analysis LMI, time-varying tau(t)); comfort: RMS-tuned gain certified by "
                        "that analysis LMI; ride: comfort tuning then a certified descent on gamma and comfort together (analysis "
                        "LMI with a vertex-dependent P) (rcc: controllers I, II; hinf, comfort, ride: I; all write "
                        "build/<name>_<C>-<method>/) (default: %(default)s)")
    p.add_argument("--solver", default=None,
                   help="cvxpy solver name (default: SUSPENSION_IPM for paper, CLARABEL for rcc, COPT "
                        "(else SUSPENSION_IPM) for the comfort analysis LMI)")
    p.add_argument("--form", default="reduced", choices=["reduced", "published"],
                   help="LMI formulation: exact reduced form (default) or eq. 21-22 verbatim")
    p.add_argument("--force", action="store_true", help="solve again even if gain.json matches the spec")
    p.add_argument("--verbose-solver", action="store_true", help="show the solver's iteration log")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from suspension.paths import check_output_dir
    from synthesis.pipeline import synthesize

    cfg = load_config(args.config)
    check_output_dir(args.build_dir, "--build-dir")
    rows = []
    for c in args.controller:
        if args.method != "paper" and c == "III":
            from suspension.errors import ConfigError

            raise ConfigError(f"--method {args.method} designs a delayed controller: use --controller I or II")
        if args.method in ("hinf", "comfort", "ride") and c != "I":
            from suspension.errors import ConfigError

            raise ConfigError(f"--method {args.method} tunes the preview controller: use --controller I")
        with Ticker(f"synth: Controller {c} ({args.method}, {args.solver or 'default solver'})"):
            art, path, reused = synthesize(cfg, c, args.build_dir, force=args.force, solver=args.solver,
                                           form=args.form, verbose=args.verbose_solver, method=args.method)
        s, cert = art.solver, art.certificate
        what = "reused" if reused else "wrote"
        tag = c if args.method == "paper" else f"{c}-{args.method}"
        print(f"Controller {tag}: gamma = {art.gamma:.4f} ({s['status']}, {s['iterations']} iterations, "
              f"{s['wall_time_s']:.1f} s{' when it was solved' if reused else ''}); {what} {path}")
        rows.append((tag, art.gamma, cert["worst_norm"], cert["uncontrolled_norm"], cert["all_stable"], cert["passed"]))
    print()
    print(f"{'controller':<12} {'certified gamma':>15} {'achieved worst':>15} {'uncontrolled':>13} {'stable':>7} {'passed':>7}")
    for c, g, w, u, st, ok in rows:
        print(f"{c:<12} {g:>15.4f} {w:>15.4f} {u:>13.4f} {str(st):>7} {str(ok):>7}")
    return 0
