"""``suspension demo``: the main job end to end on the embedded default.

1. synthesise the shipped controller (``I-ride``: ride comfort with a certified H-infinity bound for the
   time-varying delay, ~30 s) and the paper's Controllers I, II, III (or reuse each ``gain.json`` when the
   spec is unchanged) and certify them;
2. export each to fixed-point C and build it (gcc; arm-none-eabi-gcc for Cortex-M4 when installed);
3. HIL: the shipped controller on the bump and on an ISO 8608 class-B road over CAN (``vcan0`` when it is
   up, otherwise the in-process virtual bus), with tau = 0 and tau(t), with plots and a run report;
4. the comparison report with the paper (``suspension report``), led by the shipped controller;

printing where everything went.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

from suspension.busargs import add_bus_options
from suspension.progress import StageProgress
from suspension_core.config import DEFAULT_CONFIG

__all__ = ["register", "run"]

#: (label, controller, method): the shipped design first, then the paper's three
DEMO_DESIGNS = (("I-ride", "I", "ride"), ("I", "I", "paper"), ("II", "II", "paper"), ("III", "III", "paper"))
SHIPPED = "I-ride"


def register(sub) -> None:
    p = sub.add_parser("demo", help="synthesise, export, build, HIL (bump + random road) and report, end to end",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="configuration TOML (default: %(default)s)")
    p.add_argument("--build-dir", type=Path, default=Path("build"), help="gains and C (default: %(default)s)")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"), help="HIL runs (default: %(default)s)")
    p.add_argument("--reports-dir", type=Path, default=Path("reports"), help="reports (default: %(default)s)")
    add_bus_options(p, default="auto")
    p.add_argument("--random-duration", type=float, default=10.0, help="random-road runs, s (default: %(default)s)")
    p.add_argument("--bump-duration", type=float, default=3.0, help="bump runs, s (default: %(default)s)")
    p.add_argument("--can-log", default="asc", choices=["asc", "blf", "log", "none"],
                   help="the runs' CAN logs, written by python-can: asc (Vector ASC, can.asc), blf (Vector BLF, "
                        "can.blf), log (can-utils candump log, can.log) or none (default: %(default)s)")
    p.add_argument("--no-arm", action="store_true", help="skip the Cortex-M4 build")
    p.set_defaults(func=run)


def _step(title: str) -> float:
    print(f"\n== {title}", flush=True)
    return time.perf_counter()


def run(args: argparse.Namespace) -> int:
    from can_bus.factory import interface_up, resolve_spec
    from can_bus.fingerprint import dbc_record
    from codegen.export import export_gain
    from hil.plots import plot_run
    from hil.runner import resolve_bus, run_scenario
    from hil.scenario import UNCONTROLLED, Scenario, parse_delay
    from studies.report import make_report
    from studies.run_report import write_run_report
    from suspension.loading import load_project
    from suspension_core.errors import BusError, ConfigError, ToolchainError
    from suspension_core.paths import check_output_dir
    from synthesis.pipeline import synthesize

    t_all = time.perf_counter()
    cfg = load_project(args.config)
    # every argument is checked before the first (minutes-long) step writes anything
    for opt, road, dur in (("--bump-duration", "bump", args.bump_duration),
                           ("--random-duration", "random", args.random_duration)):
        try:
            Scenario(controller=UNCONTROLLED, road=road, duration=dur)
        except ConfigError as exc:
            raise ConfigError(f"{opt} {dur!r}: {exc}") from None
    for opt, d in (("--build-dir", args.build_dir), ("--runs-dir", args.runs_dir), ("--reports-dir", args.reports_dir)):
        check_output_dir(d, opt)
    bus_name = "virtual"
    if args.bus == "auto":
        spec = resolve_spec(None)   # vcan0 when it is up (or python-can's configuration), else virtual
        if spec.interface != "virtual":
            bus_name = f"{spec.interface}:{spec.channel}"
    elif args.bus != "virtual":
        bus_name = resolve_bus(args.bus)[0]   # validated now: a bad bus is refused before anything is written
        if bus_name.startswith("socketcan:") and not interface_up(bus_name.split(":", 1)[1]):
            raise BusError(f"bus {args.bus!r}: interface {bus_name.split(':', 1)[1]} is absent or down "
                           "(scripts/vcan-up, or run inside scripts/uml-run --fd)")

    t0 = _step("1/4 synthesis (reused when the spec is unchanged)")
    gains = {}
    for label, c, method in DEMO_DESIGNS:
        with StageProgress(f"synth: Controller {label}", log_stages=False) as progress:
            art, path, reused = synthesize(cfg, c, args.build_dir, method=method, dbc=dbc_record(),
                                           on_progress=progress)
        gains[label] = path
        cert = art.certificate
        took = f", designed in {art.solver['wall_time_s']:.1f} s" if not reused else ""
        print(f"Controller {label}: certified gamma {art.gamma:.4f}, achieved worst {cert['worst_norm']:.4f} "
              f"(uncontrolled {cert['uncontrolled_norm']:.4f}{took}); {'reused' if reused else 'wrote'} {path}")
    print(f"({time.perf_counter() - t0:.1f} s)")

    t0 = _step("2/4 export to fixed-point C and build")
    from codegen.build import ARM_CC

    arm = not args.no_arm and shutil.which(ARM_CC) is not None
    if not args.no_arm and not arm:
        print(f"{ARM_CC} not found: skipping the Cortex-M4 build (install gcc-arm-none-eabi, or .ci/install-cross)")
    for c, _, _ in DEMO_DESIGNS:
        try:
            r = export_gain(gains[c], cfg, arm=arm, config_label=args.config)
            c_dir, files, host, arm_build = r.c_dir, r.files, r.host, r.arm
        except ToolchainError as exc:
            print(f"Controller {c}: C not built: {exc}")
            continue
        fig = f"; Cortex-M4 flash {arm_build.flash} B, RAM {arm_build.ram} B" if arm_build is not None else ""
        print(f"Controller {c}: {len(files)} files in {c_dir}/, host library {host.shared_library}{fig}")
    print(f"({time.perf_counter() - t0:.1f} s)")

    t0 = _step(f"3/4 HIL over CAN ({bus_name}): the shipped controller {SHIPPED}, bump and ISO 8608 class-B road, "
               "tau = 0 and tau(t)")
    for road, dur, delay in (("bump", args.bump_duration, "sine"), ("random", args.random_duration, "zero"),
                             ("random", args.random_duration, "sine")):
        sc = Scenario(controller=gains[SHIPPED], road=road, duration=dur, delay=parse_delay(delay), label=SHIPPED)
        res = run_scenario(sc, config=cfg, bus=bus_name, runs_dir=args.runs_dir, can_log=args.can_log)
        if res.partial:
            print(f"interrupted: partial run kept in {res.run_dir}/")
            return 130
        plot_run(res.run_dir, cfg)
        write_run_report(res.run_dir)
        r, tm = res.metrics["ride"], res.metrics["timing"]
        print(f"{sc.name} (delay {delay}): RMS d2zc {r['rms_d2zc']:.4f} m/s^2, RMS d2phi {r['rms_d2phi']:.4f} rad/s^2, "
              f"{tm['real_time_factor']:.1f}x real time; {res.run_dir}/ (signals.csv, "
              f"{res.files['can_log'].name + ', ' if 'can_log' in res.files else ''}metrics.json, response.png, "
              "report.md)")
    print(f"({time.perf_counter() - t0:.1f} s)")

    t0 = _step("4/4 comparison report (paper Tables 2-3, requirements, certificates, Fig. 2-3)")
    out = args.reports_dir / cfg.name
    with StageProgress("report") as progress:
        report = make_report(cfg, build_dir=args.build_dir, runs_dir=args.runs_dir, out_dir=out, bus=bus_name,
                             bump_duration=args.bump_duration, random_duration=args.random_duration,
                             on_progress=progress, can_log=args.can_log)
    print(f"report: {report}")
    print(f"({time.perf_counter() - t0:.1f} s)")
    print(f"\ndemo complete in {time.perf_counter() - t_all:.1f} s: gains and C in {args.build_dir}/, HIL runs in "
          f"{args.runs_dir}/, report {report}", file=sys.stdout)
    return 0
