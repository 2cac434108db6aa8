"""``suspension report``: the comparison with the seed paper (HIL runs of Uncontrolled, I, II, III and the
designs beyond the paper under the bump and the random road, tau = 0 and tau(t); Tables 2-3 with the
paper's numbers; requirements; certificates; the paper's printed gains; Fig. 2-7-like figures) into
reports/<config name>/."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from suspension.busargs import add_bus_options
from suspension.progress import StageProgress
from suspension_core.config import DEFAULT_CONFIG

__all__ = ["register", "run"]


def register(sub) -> None:
    p = sub.add_parser("report", help="comparison with the seed paper: HIL matrix, Tables 2-3, requirements, "
                                      "certificates, printed gains, figures", description=__doc__)
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="configuration TOML (default: %(default)s)")
    p.add_argument("--build-dir", type=Path, default=Path("build"),
                   help="where synth wrote <name>_<C>/gain.json (default: %(default)s)")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"),
                   help="parent of the HIL run folders (default: %(default)s)")
    p.add_argument("--out", type=Path, help="report folder (default: reports/<config name>)")
    add_bus_options(p, default="auto")
    p.add_argument("--bump-duration", type=float, default=3.0,
                   help="simulated time of the bump runs, s (default: %(default)s)")
    p.add_argument("--random-duration", type=float, default=10.0,
                   help="simulated time of the random-road runs, s (default: %(default)s)")
    p.add_argument("--fault-duration", type=float, default=2.0,
                   help="simulated time of each fault-campaign case, s (>= 1.6; 0: no campaign; default: %(default)s)")
    p.add_argument("--can-log", default="asc", choices=["asc", "blf", "log", "none"],
                   help="the runs' CAN logs, written by python-can: asc (Vector ASC, can.asc), blf (Vector BLF, "
                        "can.blf), log (can-utils candump log, can.log) or none (default: %(default)s)")
    p.add_argument("--controllers", nargs="+", metavar="C",
                   help="designs to compare: I, II, III, and <C>-<method> for `synth --method` designs, e.g. I-hinf "
                        "(default: I II III and every <C>-<method> design in --build-dir that matches the "
                        "configuration)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from studies.report import make_report
    from suspension.loading import load_project

    cfg = load_project(args.config)
    t0 = time.perf_counter()
    with StageProgress("report") as progress:
        path = make_report(cfg, build_dir=args.build_dir, runs_dir=args.runs_dir, out_dir=args.out, bus=args.bus,
                           bump_duration=args.bump_duration, random_duration=args.random_duration,
                           controllers=args.controllers, on_progress=progress,
                           fault_duration=args.fault_duration or None, can_log=args.can_log)
    wall = time.perf_counter() - t0
    print(f"report written in {wall:.0f} s: {path}")
    for f in sorted(path.parent.iterdir()):
        if f != path:
            print(f"  {f}")
    print(f"  HIL runs (each with its report.md) in {args.runs_dir}/")
    return 0
