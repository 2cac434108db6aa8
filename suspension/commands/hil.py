"""``suspension hil``: run the firmware replica against the emulated half-car over CAN (lockstep)."""

from __future__ import annotations

import argparse
from pathlib import Path

from suspension.busargs import add_bus_options
from suspension.progress import StepProgress
from suspension_core.config import DEFAULT_CONFIG

__all__ = ["register", "run"]


def register(sub) -> None:
    p = sub.add_parser("hil", help="lockstep HIL run: plant emulator <-> firmware replica over CAN, into runs/<id>/",
                       description=__doc__)
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="configuration TOML (default: %(default)s)")
    p.add_argument("--controller", default="I", choices=["I", "II", "III", "none"],
                   help="controller (its build/pang2019_<C>/gain.json), or none: no force (default: %(default)s)")
    p.add_argument("--gain", type=Path, help="gain.json to use instead of build/<name>_<C>/gain.json")
    p.add_argument("--schedule", type=Path,
                   help="a speed schedule's schedule.json (suspension synth --speeds; export it with suspension export "
                        "--schedule) instead of a gain: the firmware interpolates its gains at the VehicleSpeed of "
                        "each sample (either engine; over SocketCAN the firmware process loads it too)")
    p.add_argument("--build-dir", type=Path, default=Path("build"), help="where synth wrote the gains (default: build)")
    p.add_argument("--road", default="bump", choices=["bump", "random"], help="road (default: %(default)s)")
    p.add_argument("--class", dest="road_class", default="B", help="ISO 8608 class A-H (default: %(default)s)")
    p.add_argument("--seed", type=int, default=1, help="random road / random delay seed (default: %(default)s)")
    p.add_argument("--duration", type=float, default=20.0, help="simulated time, s (default: %(default)s)")
    p.add_argument("--mass", type=float, help="actual body mass, kg (default: the nominal)")
    p.add_argument("--speed", metavar="SPEC",
                   help="vehicle speed: a plain number is a constant m/s; const:<km/h>, "
                        "ramp:<from km/h>:<to km/h>:<over s>[:<start s>] (e.g. ramp:20:120:30), "
                        "brake:<from km/h>:<to km/h>:<decel m/s^2>[:<start s>] (e.g. brake:100:30:6), "
                        "pwl:<t s>:<km/h>,<t s>:<km/h>,... (piecewise linear) (default: the configuration's constant "
                        "speed)")
    p.add_argument("--delay", default="sine",
                   help="sine | zero | constant:<ms> | random[:<lo>:<hi> ms] (default: %(default)s)")
    add_bus_options(p, default="auto")
    p.add_argument("--mode", default="lockstep", choices=["lockstep", "realtime"],
                   help="lockstep: virtual time, deterministic, as fast as possible; realtime: wall clock at Ts, "
                        "jitter and deadline misses recorded (default: %(default)s)")
    p.add_argument("--firmware", choices=["inprocess", "process", "external"],
                   help="where the firmware runs: in this process, a separate process (SocketCAN), or external -- "
                        "a node already on the bus, such as the real ECU on an adapter, which must answer each "
                        "PlantSensors frame with an ActuatorCmd (default: in-process on the virtual bus, a separate "
                        "process on SocketCAN, external on a real adapter)")
    p.add_argument("--firmware-impl", choices=["replica", "c"],
                   help="the firmware the node runs: the Python replica, or the generated C loop (suspension_fw.c, "
                        "compiled for this host and called through ctypes; needs gcc) (default: replica; c with "
                        "--engine compiled)")
    p.add_argument("--plant", dest="plant_impl", choices=["python", "c"],
                   help="the plant emulator: Python, or the same integrator compiled (hil/csrc/plant_core.c, built "
                        "once into the build cache; random and bump roads) (default: python; c with --engine compiled)")
    p.add_argument("--engine", default="nodes", choices=["nodes", "compiled"],
                   help="nodes: the plant and firmware nodes exchanging python-can frames; compiled: the same "
                        "lockstep run with its step loop in C (hil/fastlock.py: the compiled plant and the C firmware, "
                        "the same frames byte for byte, lockstep; over SocketCAN the C firmware runs in its own "
                        "process, served by C: python -m hil.fastnode) (default: %(default)s)")
    p.add_argument("--faults", metavar="SPEC",
                   help="inject faults (lockstep, in-process firmware): comma-separated loss:<p>, crc:<p>, repeat:<p>, "
                        "burst:<t s>:<d s>, silence:<t s>:<d s>, oor:<t s>:<d s>, restart:<t s>, cmdloss:<p>, "
                        "babble:<t s>:<d s>[:<bus share>], seed:<n> "
                        "(default seed: --seed), e.g. loss:0.01,burst:2.0:0.03,restart:4.0")
    p.add_argument("--can-log", default="asc", choices=["asc", "blf", "log", "none"],
                   help="the run's CAN log, written by python-can: asc (Vector ASC, can.asc), blf (Vector BLF, "
                        "can.blf), log (can-utils candump log, can.log) or none (default: %(default)s)")
    p.add_argument("--name", help="run id (refused if it exists; default: <scenario>-<hash>)")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"), help="output root (default: %(default)s)")
    p.add_argument("--no-plots", action="store_true", help="do not write response.png")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from can_bus.fingerprint import dbc_record
    from hil.faults import parse_faults
    from hil.runner import run_scenario
    from hil.scenario import UNCONTROLLED, Scenario, parse_delay, parse_speed
    from suspension.loading import load_project
    from suspension_core.paths import check_output_dir
    from synthesis.artifact import checked_gain

    cfg = load_project(args.config)
    speed = parse_speed(args.speed) if args.speed is not None else None
    faults = parse_faults(args.faults, seed=args.seed) if args.faults is not None else None
    check_output_dir(args.runs_dir, "--runs-dir")
    controller: str | Path
    if args.schedule is not None:
        from codegen.export_schedule import load_scheduled_design
        from suspension_core.errors import ConfigError

        if args.gain is not None or args.controller == "none":
            raise ConfigError("--schedule replaces the gain: give it without --gain and --controller none")
        # refused here, before anything is written: a corrupt or edited schedule or gain, a schedule made for another
        # configuration or DBC, or a stale export beside it
        load_scheduled_design(args.schedule, cfg, config_label=args.config)
        controller, label = args.schedule, "sched"
    elif args.controller == "none":
        controller, label = UNCONTROLLED, None
    else:
        # refused here, before anything is written: a corrupt, old-format or edited gain, or one made for
        # another configuration or DBC (the runner reads the file again to build the firmware)
        gain = checked_gain(cfg, args.config, args.controller, args.gain, args.build_dir,
                            dbc=dbc_record())
        controller, label = gain, args.controller
    sc = Scenario(controller=controller, road=args.road, road_class=args.road_class, seed=args.seed,
                  speed=speed.speed if speed is not None else None, mass=args.mass,
                  speed_profile=speed.profile if speed is not None else None,
                  delay=parse_delay(args.delay, seed=args.seed), duration=args.duration, label=label)
    prog = StepProgress()
    try:
        if args.engine == "compiled":
            from hil.fastlock import run_compiled

            res = run_compiled(sc, config=cfg, bus=args.bus, runs_dir=args.runs_dir, name=args.name,
                               on_sample=prog, mode=args.mode, firmware=args.firmware, faults=faults,
                               firmware_impl=args.firmware_impl or "c", plant_impl=args.plant_impl or "c",
                               can_log=args.can_log)
        else:
            res = run_scenario(sc, config=cfg, bus=args.bus, runs_dir=args.runs_dir, name=args.name, on_step=prog,
                               mode=args.mode, firmware=args.firmware, faults=faults,
                               firmware_impl=args.firmware_impl or "replica", plant_impl=args.plant_impl or "python",
                               can_log=args.can_log)
    finally:
        prog.close()
    m, tm = res.metrics, res.metrics["timing"]
    state = "PARTIAL (interrupted)" if res.partial else "complete"
    print(f"HIL {sc.name}: {res.steps} of {m['steps_planned']} steps, {state}; outputs in {res.run_dir}/")
    for f in res.files.values():
        print(f"  {f}")
    if "can_log" not in res.files:
        print(f"  (no CAN log: --can-log none; {m['can_frames']} frames passed)")
    if not args.no_plots and res.steps >= 2:
        from hil.plots import plot_run

        print(f"  {plot_run(res.run_dir, cfg)}")
    if res.steps >= 2:
        from studies.run_report import write_run_report

        print(f"  {write_run_report(res.run_dir)}")
    r = m["ride"]
    if r is not None:
        print(f"  RMS d2zc {r['rms_d2zc']:.4f} m/s^2 (Wk {r['wk_rms_d2zc']:.4f}), "
              f"RMS d2phi {r['rms_d2phi']:.4f} rad/s^2; "
              f"peaks d2zc {r['peak_d2zc']:.3f}, d2phi {r['peak_d2phi']:.3f}")
        print(f"  peak ratios: deflection {r['peak_deflection_ratio'][0]:.3f}/{r['peak_deflection_ratio'][1]:.3f}, "
              f"tyre load {r['peak_tyre_load_ratio'][0]:.3f}/{r['peak_tyre_load_ratio'][1]:.3f}, "
              f"force {r['peak_force'][0]:.0f}/{r['peak_force'][1]:.0f} N; violations (samples) "
              f"deflection {r['deflection_violations']}, tyre {r['tyre_load_violations']}, "
              f"force {r['force_violations']}")
    fw = m["e2e"].get("firmware")
    if fw:
        print(f"  firmware: mode {fw['mode']}, CRC errors {fw['crc_errors']}, counter jumps {fw['counter_jumps']}, "
              f"timeouts {fw['timeouts']}, out of range {fw['out_of_range']}")
    fi = m.get("faults_injected")
    if fi:
        got = ", ".join(f"{k} {v}" for k, v in fi["counts"].items() if v) or "none"
        print(f"  faults injected ({fi['plan']['spec']}): {got}")
        if fw:
            print(f"  firmware: lost frames {fw['lost_frames']}, repeated counters {fw['repeated_counters']}, "
                  f"fail-safe entries {fw['fail_safe_entries']}, recoveries {fw['recoveries']}")
    if tm["real_time_factor"]:
        print(f"  {tm['mode']}: {tm['us_per_step']:.0f} us/step, {tm['real_time_factor']:.2f}x real time")
    if tm.get("cycle_jitter_us"):
        j = tm["cycle_jitter_us"]
        lat = tm.get("command_latency_us")
        extra = f"; command latency p50 {lat['p50']:.0f} us, p99 {lat['p99']:.0f} us" if lat else ""
        print(f"  cycle jitter p50 {j['p50']:.0f} us, p99 {j['p99']:.0f} us, max {j['max']:.0f} us; deadline misses "
              f"{tm['deadline_misses']}, overruns {tm['overruns']}{extra}")
    return 130 if res.partial else 0
