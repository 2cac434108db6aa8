"""``suspension export``: gain.json -> fixed-point C for the ECU in ``build/<name>/c/``, checked and built.

Steps: read the gain and the configuration (their spec hashes must match, and the gain must have been
made for the frames of the current DBC; see :func:`synthesis.artifact.check_gain_matches`), choose the fixed-point
formats (refusing a gain that does not fit), run the sampled-data check at Ts (both mass vertices
and the nominal mass, every delay on a grid over [tau_min, tau_max]), render the C and the cantools
pack/unpack code, compile it with gcc (objects + ctypes shared library) and arm-none-eabi-gcc for
Cortex-M4, and print the flash/RAM figures.  Everything is staged in a temporary directory next to
the output and renamed into place only when every step passed, so a refused gain leaves nothing
half-written; an ``--out`` (or its sibling ``obj/``) that holds anything but a previous export's files
is refused before any work is done.

With ``--schedule schedule.json`` (a speed schedule: one certified gain per grid speed) it exports the
speed-scheduled controller instead: the fixed-point table over the grid with its integer interpolation and
proofs (``suspension_sched.{h,c}``, ``schedule_fixedpoint.json``), built with both compilers likewise.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from suspension.loading import DEFAULT_CONFIG, load_project
from suspension.progress import StageProgress

__all__ = ["register", "run"]


def register(sub) -> None:
    p = sub.add_parser("export", help="fixed-point C for the ECU from build/<name>/gain.json",
                       description=__doc__)
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--gain", type=Path, help="gain artifact, e.g. build/pang2019_I/gain.json")
    which.add_argument("--schedule", type=Path,
                       help="speed schedule (schedule.json): export the speed-scheduled controller")
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="configuration TOML (default: %(default)s)")
    p.add_argument("--out", type=Path, default=None,
                   help="output directory (default: c/ next to the gain); objects go to obj/ beside it")
    p.add_argument("--no-arm", action="store_true", help="skip the Cortex-M4 build (not for CI)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from codegen.build import ARM_CC
    from codegen.export import export_gain
    from codegen.fixedpoint import output_error_bound

    if args.schedule is not None:
        return _run_schedule(args)
    with StageProgress("export", log_stages=False) as progress:
        r = export_gain(args.gain, load_project(args.config), args.out, arm=not args.no_arm, config_label=args.config,
                        on_progress=progress)
    c_dir, files, d, rep, host, arm = r.c_dir, r.files, r.design, r.sampled, r.host, r.arm
    print(f"sampled-data check at Ts = {rep.Ts * 1e3:g} ms: worst spectral radius {rep.worst_radius:.6f} "
          f"(tau = {rep.worst_tau * 1e3:.3g} ms, ms = {rep.worst_ms:g} kg) over {len(rep.taus)} delays x "
          f"{len(rep.masses)} masses: passed")
    print(f"  sampled vs continuous loop (nominal mass, mid delay): H-infinity {rep.hinf_sampled:.4f} vs "
          f"{rep.hinf_continuous:.4f}, RMS of z1 under white road {rep.rms_sampled:.4f} vs {rep.rms_continuous:.4f}; "
          f"worst sampled H-infinity over the grid {rep.hinf_sampled_worst:.4f} <= certified gamma {rep.gamma:.4f}")
    rows = ", ".join(f"{r.name} {r.qformat}" for r in d.gain_rows)
    print(f"fixed point: gain rows {rows}; int64 accumulators (bounds "
          + ", ".join(f"{r.acc_bound / 2.0 ** 63:.3f}" for r in d.gain_rows) + " of 2^63)")
    if d.preview:
        print("preview filter: " + ", ".join(
            f"eta{i + 1} LSB {lsb:.3g} {u} (|eta| <= {b / 2.0 ** 31:.3f} x 2^31), row {r.qformat}"
            for i, (lsb, u, b, r) in enumerate(zip(d.eta_lsb, d.eta_units, d.eta_bound, d.filter_rows))))
    err = output_error_bound(d)
    print(f"saturation +-{d.umax_raw} LSB (+-{d.umax_raw * d.force_lsb:g} N); |u_fixed - u_float| <= "
          f"{err[0]:.4f} N / {err[1]:.4f} N (any int32 inputs)")
    for name in files:
        print(f"wrote {c_dir / name}")
    print(f"wrote {r.fixedpoint} (the fixed-point design)")
    print(f"built {len(host.objects)} host objects and {host.shared_library} (gcc {' '.join(host.flags)})")
    if arm is not None:
        print(f"Cortex-M4 ({ARM_CC} -mcpu=cortex-m4 -mthumb -Os): flash {arm.flash} B, static RAM {arm.ram} B, "
              f"controller state {arm.state_bytes} B (caller-owned), stack per period <= {arm.step_stack} B")
        for s in arm.sizes:
            print(f"  {s.name}: text {s.text} B, data {s.data} B, bss {s.bss} B")
    return 0


def _run_schedule(args: argparse.Namespace) -> int:
    from codegen.build import ARM_CC
    from codegen.export_schedule import export_schedule
    from codegen.schedule import scheduled_output_error_bound

    with StageProgress("export", log_stages=False) as progress:
        r = export_schedule(args.schedule, load_project(args.config), args.out, arm=not args.no_arm,
                            config_label=args.config, on_progress=progress)
    d, host, arm = r.design, r.host, r.arm
    print(f"speed schedule {d.name}: {d.n_points} grid speeds "
          + ", ".join(f"{v:g}" for v in d.speeds_kmh) + " km/h (VehicleSpeed raw "
          + ", ".join(str(v) for v in d.speed_raw) + "), Q16 weights, the ends held")
    print("fixed point (one format for the whole table): gain rows "
          + ", ".join(f"{n} Q{31 - s}.{s}" for n, s in zip(d.force_signals, d.gain_shift))
          + "; int64 accumulators (bounds " + ", ".join(f"{b / 2.0 ** 63:.3f}" for b in d.gain_acc_bound)
          + " of 2^63)")
    print("preview filter: " + ", ".join(
        f"eta{i + 1} LSB {lsb:.3g} {u} (|eta| <= {b / 2.0 ** 31:.3f} x 2^31)"
        for i, (lsb, u, b) in enumerate(zip(d.eta_lsb, d.eta_units, d.eta_bound)))
        + f"; proven on {d.proof_cells} cells per segment (small gain <= {d.proof_gain:.3g})")
    err = scheduled_output_error_bound(d)
    print(f"saturation +-{d.umax_raw} LSB; |u_fixed - u_float| <= {err[0]:.4f} N / {err[1]:.4f} N at any constant "
          "speed (any int32 inputs)")
    for name in r.files:
        print(f"wrote {r.c_dir / name}")
    print(f"wrote {r.fixedpoint} (the scheduled fixed-point design)")
    print(f"built {len(host.objects)} host objects and {host.shared_library} (gcc {' '.join(host.flags)})")
    if arm is not None:
        print(f"Cortex-M4 ({ARM_CC} -mcpu=cortex-m4 -mthumb -Os): flash {arm.flash} B, static RAM {arm.ram} B")
        for s in arm.sizes:
            print(f"  {s.name}: text {s.text} B, data {s.data} B, bss {s.bss} B")
    return 0
