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
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

from suspension.loading import DEFAULT_CONFIG, load_project
from suspension_core.errors import ConfigError
from suspension.paths import check_replaceable_dir

__all__ = ["register", "run", "export"]


def register(sub) -> None:
    p = sub.add_parser("export", help="fixed-point C for the ECU from build/<name>/gain.json",
                       description=__doc__)
    p.add_argument("--gain", type=Path, required=True, help="gain artifact, e.g. build/pang2019_I/gain.json")
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="configuration TOML (default: %(default)s)")
    p.add_argument("--out", type=Path, default=None,
                   help="output directory (default: c/ next to the gain); objects go to obj/ beside it")
    p.add_argument("--no-arm", action="store_true", help="skip the Cortex-M4 build (not for CI)")
    p.set_defaults(func=run)


def _replace_dir(src: Path, dst: Path) -> None:
    if dst.exists():
        old = dst.with_name(f".{dst.name}.old")
        shutil.rmtree(old, ignore_errors=True)
        dst.rename(old)
        src.rename(dst)
        shutil.rmtree(old, ignore_errors=True)
    else:
        src.rename(dst)


def _remove_empty(dirs: list[Path]) -> None:
    for d in dirs:   # deepest first
        try:
            d.rmdir()
        except OSError:
            return


def export(gain_path: Path, config_path: Path = DEFAULT_CONFIG, out: Path | None = None, arm: bool = True):
    """Run the export; returns ``(c_dir, files, design, report, host, arm_build)``.

    Raises
    ------
    ArtifactError
        corrupt gain, spec-hash or DBC mismatch.
    ConfigError
        the sampled-data check refused Ts; an output directory that cannot be written or holds
        files export did not write.
    GainOverflowError
        a gain coefficient does not fit its format.
    ToolchainError
        a compiler is missing or refused the code.
    """
    from codegen.build import build_arm, build_host
    from codegen.fixedpoint import design_from_artifact
    from codegen.render import render_all
    from synthesis.artifact import check_gain_matches, read_gain
    from synthesis.discretize import check_gain_sampled

    art = read_gain(gain_path)
    cfg = load_project(config_path)
    check_gain_matches(art, gain_path, spec_hash=cfg.spec_hash(), config=config_path)
    c_dir = Path(out) if out is not None else Path(gain_path).resolve().parent / "c"
    obj_dir = c_dir.with_name("obj")
    check_replaceable_dir(c_dir, "--out", suffixes=(".c", ".h"))
    check_replaceable_dir(obj_dir, "object directory (beside --out)", subdirs=("host", "arm"))
    design = design_from_artifact(art, cfg.controller.Ts, cfg.vehicle.preview_delay, cfg.design.umax)
    report = check_gain_sampled(cfg.vehicle, cfg.design, art.K, art.preview, cfg.controller.Ts, gamma=art.gamma,
                                gamma_delays=tuple(art.tau_certified_s))
    files = render_all(design)

    created = []   # the parents of --out made here, removed again if the export fails
    a = c_dir.parent
    while not a.exists() and a != a.parent:
        created.append(a)
        a = a.parent
    ok = False
    try:
        c_dir.parent.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=".export-", dir=c_dir.parent))
    except OSError as exc:
        _remove_empty(created)
        raise ConfigError(f"--out {str(c_dir)!r}: cannot write ({exc.strerror or exc})") from None
    try:
        s_c, s_obj = stage / "c", stage / "obj"
        s_c.mkdir()
        for name, text in files.items():
            (s_c / name).write_text(text, encoding="utf-8")
        host = build_host(s_c, s_obj / "host")
        arm_build = build_arm(s_c, s_obj / "arm") if arm else None
        _replace_dir(s_c, c_dir)
        _replace_dir(s_obj, obj_dir)
        ok = True
    finally:
        shutil.rmtree(stage, ignore_errors=True)
        if not ok:
            _remove_empty(created)
    host = type(host)(host.compiler, host.flags, tuple(obj_dir / "host" / p.name for p in host.objects),
                      obj_dir / "host" / host.shared_library.name if host.shared_library else None)
    return c_dir, sorted(files), design, report, host, arm_build


def run(args: argparse.Namespace) -> int:
    from codegen.build import ARM_CC
    from codegen.fixedpoint import output_error_bound

    c_dir, files, d, rep, host, arm = export(args.gain, args.config, args.out, arm=not args.no_arm)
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
    print(f"built {len(host.objects)} host objects and {host.shared_library} (gcc {' '.join(host.flags)})")
    if arm is not None:
        print(f"Cortex-M4 ({ARM_CC} -mcpu=cortex-m4 -mthumb -Os): flash {arm.flash} B, static RAM {arm.ram} B, "
              f"controller state {arm.state_bytes} B (caller-owned), stack per period <= {arm.step_stack} B")
        for s in arm.sizes:
            print(f"  {s.name}: text {s.text} B, data {s.data} B, bss {s.bss} B")
    return 0
