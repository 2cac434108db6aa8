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
    p.add_argument("--speeds", action="store_true",
                   help="only the report against speed (no HIL runs): predicted RMS heave/pitch and 3-sigma "
                        "constraint ratios of the speed schedule (`synth --speeds`), the single design of the "
                        "configured speed and the passive car on class B and C roads, 20..130 km/h; writes "
                        "<out>/speed.md and speed.png")
    p.add_argument("--schedule", type=Path,
                   help="with --speeds: the schedule.json (default: <build-dir>/<name>_I-ride-sched/schedule.json)")
    p.add_argument("--hil", action="store_true",
                   help="with --speeds: add the HIL-measured rows (constant speeds of the table, --random-duration s "
                        "each, the schedule's firmware reading VehicleSpeed) and the varying-speed drives (20 -> 120 "
                        "km/h over 30 s and braking 100 -> 30 km/h at 6 m/s^2, class B and C) into <runs-dir>/")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from studies.report import make_report
    from suspension.loading import load_project

    cfg = load_project(args.config)
    if args.speeds:
        return _speeds(cfg, args)
    if args.schedule is not None or args.hil:
        from suspension_core.errors import ConfigError

        raise ConfigError(f"{'--schedule' if args.schedule is not None else '--hil'}: only with --speeds")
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


def _speeds(cfg, args: argparse.Namespace) -> int:
    """``--speeds``: :func:`studies.speed_report.write_speed_report` on the schedule and the single ride design."""
    from studies.speed_report import write_speed_report
    from suspension_core.errors import ArtifactError
    from suspension_core.paths import check_output_dir
    from synthesis.artifact import gain_path, read_gain
    from synthesis.schedule import read_schedule
    from synthesis.schedule_design import schedule_dir

    out = args.out if args.out is not None else Path("reports") / cfg.name
    check_output_dir(out, "--out")
    sp = args.schedule if args.schedule is not None else schedule_dir(args.build_dir, cfg.name) / "schedule.json"
    if not sp.exists():
        raise ArtifactError(f"{sp} not found: expected a schedule from `suspension synth --speeds LOW:HIGH`")
    sched = read_schedule(sp)
    gp = gain_path(args.build_dir, cfg.name, "I", "ride")
    single = read_gain(gp) if gp.exists() else None
    measured, drives = [], []
    if args.hil:
        from studies.speed_report import measured_drive_rows, measured_speed_rows

        check_output_dir(args.runs_dir, "--runs-dir")
        with StageProgress("report --speeds --hil") as progress:
            measured = measured_speed_rows(cfg, sp, gp if single else None, runs_dir=args.runs_dir,
                                           duration=args.random_duration, on_run=progress)
            drives = measured_drive_rows(cfg, sp, gp if single else None, runs_dir=args.runs_dir, on_run=progress)
    md, rows = write_speed_report(cfg, out, sched, single, measured=measured, drives=drives)
    print(f"report against speed ({len(rows)} rows; single design: {gp if single else 'none, not built'}): {md}")
    print(f"  {md.with_name('speed.png')}")
    return 0
