"""``suspension faults`` and ``suspension soak``: the fault campaign and the long run with random faults."""


from __future__ import annotations

import argparse
from pathlib import Path

from suspension.progress import StageProgress
from suspension_core.config import DEFAULT_CONFIG

__all__ = ["register", "run_faults", "run_soak_cmd", "FAULTS_DESCRIPTION", "SOAK_DESCRIPTION"]

FAULTS_DESCRIPTION = """suspension faults: the fault campaign. Each fault kind (lost and burst-lost sensor frames,
silences, corrupted CRCs, repeated counters, out-of-range values, lost status and commands, a babbling node,
controller restarts, delays beyond the design range) in its own lockstep HIL run of the controller on an
ISO 8608 class-B road, and the firmware's requirements checked against what was injected: run completed,
force limit, fail-safe entry and ramp, recovery, E2E counters as predicted, design requirements.  The
table goes to faults.md and faults.json."""

SOAK_DESCRIPTION = """suspension soak: the long lockstep run with random faults (loss, CRC errors, repeats, command
loss, and every 20 s a burst, a silence, a babble and every other time a restart) on an ISO 8608 class-B road,
the process's memory and the stepping speed sampled as it goes, the E2E counters checked; soak.json."""


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="configuration TOML (default: %(default)s)")
    p.add_argument("--controller", default="I", choices=["I", "II", "III"],
                   help="controller (its build/<name>_<C>/gain.json) (default: %(default)s)")
    p.add_argument("--gain", type=Path, help="gain.json to use instead of build/<name>_<C>/gain.json")
    p.add_argument("--build-dir", type=Path, default=Path("build"), help="where synth wrote the gains (default: build)")
    p.add_argument("--seed", type=int, default=1, help="road and fault seed (default: %(default)s)")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"),
                   help="parent of the run folders (default: %(default)s)")
    p.add_argument("--can-log", default="asc", choices=["asc", "blf", "log", "none"],
                   help="the runs' CAN logs, written by python-can: asc (Vector ASC, can.asc), blf (Vector BLF, "
                        "can.blf), log (can-utils candump log, can.log) or none (default: %(default)s)")


def register(sub) -> None:
    p = sub.add_parser("faults", help="fault campaign: every fault kind in the lockstep HIL, requirements checked",
                       description=FAULTS_DESCRIPTION)
    _common(p)
    p.add_argument("--duration", type=float, default=2.0, help="simulated time per case, s (>= 1.6; default: 2)")
    p.add_argument("--engine", choices=["nodes", "compiled"], default="nodes",
                   help="nodes: the plant and firmware nodes over python-can's virtual bus; compiled: the same runs "
                        "with the step loop in C (the C plant and the C firmware) (default: %(default)s)")
    p.add_argument("--firmware-impl", choices=["replica", "c"],
                   help="the firmware of the nodes engine: the Python replica (default) or the generated C loop")
    p.add_argument("--out", type=Path, help="where faults.md / faults.json go (default: reports/<config name>)")
    p.set_defaults(func=run_faults)
    s = sub.add_parser("soak", help="long lockstep run with random faults: memory, speed and E2E counters checked",
                       description=SOAK_DESCRIPTION)
    _common(s)
    s.add_argument("--minutes", type=float, default=10.0, help="simulated time, minutes (default: %(default)s)")
    s.add_argument("--out", type=Path, help="soak.json path (default: reports/<config name>/soak.json)")
    s.add_argument("--engine", choices=["compiled", "nodes"], default="compiled",
                   help="lockstep engine: the step loop in C (hil.fastlock) or the Python nodes over python-can's "
                        "virtual bus (default: %(default)s)")
    s.set_defaults(func=run_soak_cmd)


def _gain(args: argparse.Namespace, cfg) -> Path:
    from can_bus.fingerprint import dbc_record
    from synthesis.artifact import checked_gain

    return checked_gain(cfg, args.config, args.controller, args.gain, args.build_dir, dbc=dbc_record())


def run_faults(args: argparse.Namespace) -> int:
    from studies.campaign import run_campaign, write_campaign
    from suspension.loading import load_project
    from suspension_core.paths import check_output_dir

    cfg = load_project(args.config)
    check_output_dir(args.runs_dir, "--runs-dir")
    gain = _gain(args, cfg)

    with StageProgress("faults") as progress:
        res = run_campaign(cfg, gain, label=args.controller, duration=args.duration, runs_dir=args.runs_dir,
                           seed=args.seed, on_progress=progress, engine=args.engine,
                           firmware_impl=args.firmware_impl, can_log=args.can_log)
    files = write_campaign(res, args.out or Path("reports") / cfg.name)
    for c in res.cases:
        bad = [x.name for x in c.checks if x.ok is False]
        note = ""
        if bad and c.ok:      # only the design check, where it is not expected to hold
            note = " (design requirements not met: outside the certified delay range)"
        elif bad:
            note = " (" + ", ".join(bad) + ")"
        print(f"  {c.case.key:<11} {'ok' if c.ok else 'FAILED'}{note}  {c.behaviour}")
    print(f"fault campaign: {sum(c.ok for c in res.cases)} of {len(res.cases)} cases held; "
          f"table in {files['markdown']}, data in {files['json']}")
    return 0 if res.ok else 4


def run_soak_cmd(args: argparse.Namespace) -> int:
    from studies.campaign import run_soak, soak_summary, write_soak
    from suspension.loading import load_project
    from suspension_core.errors import ConfigError
    from suspension_core.paths import check_output_dir

    cfg = load_project(args.config)
    if not (args.minutes == args.minutes and 10 / 60 <= args.minutes <= 600):
        raise ConfigError(f"--minutes {args.minutes!r}: expected 10/60 .. 600 minutes")
    check_output_dir(args.runs_dir, "--runs-dir")
    gain = _gain(args, cfg)

    total = 60.0 * args.minutes
    with StageProgress("soak") as progress:
        def sample(t: float, rss: float, us: float) -> None:
            progress(max(1, round(t)), max(1, round(total)),
                     f"{t:.0f} s simulated, RSS {rss:.1f} MiB, {us:.1f} us/step")

        s = run_soak(cfg, gain, duration=total, seed=args.seed, label=args.controller,
                     runs_dir=args.runs_dir, on_sample=sample, engine=args.engine, can_log=args.can_log)
    path = write_soak(s, args.out or Path("reports") / cfg.name / "soak.json")
    print(soak_summary(s))
    print(f"  run {Path(args.runs_dir) / s.run_id}/, soak record {path}")
    return 0 if s.case.ok else 4
