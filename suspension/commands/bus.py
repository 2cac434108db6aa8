"""``suspension bus``: the CAN data layer from the command line.

``suspension bus load``    worst-case bus load of the configured bus, per frame, and the comparison table
``suspension bus frames``  the DBC's frames and signals (id, length, bits, scale, range, unit)
``suspension bus which``   which bus ``open_bus`` would choose for a spec or -i/-c (nothing is opened)
"""

from __future__ import annotations

import argparse
import logging

from suspension.busargs import add_bus_options

__all__ = ["register"]

log = logging.getLogger(__name__)


def _load(args: argparse.Namespace) -> int:
    from can_bus.busload import bus_load
    from codegen.sizing import compare, format_table
    from suspension.loading import DEFAULT_CONFIG, load_project

    cfg = load_project(args.config or DEFAULT_CONFIG).can
    rate = cfg.rate_hz if args.rate is None else args.rate
    bl = bus_load(rate_hz=rate, bitrate_bps=cfg.bitrate_bps,
                  data_bitrate_bps=cfg.data_bitrate_bps if cfg.fd else None, fd=cfg.fd)
    bus = (f"CAN FD {cfg.bitrate_bps / 1e6:g} / {cfg.data_bitrate_bps / 1e6:g} Mbit/s" if cfg.fd
           else f"classic CAN {cfg.bitrate_bps / 1e6:g} Mbit/s")
    print(f"configured bus: {bus}, control rate {rate:g} Hz")
    print("| frame | id | bytes | rate | worst-case time | load |")
    print("|---|---|---:|---:|---:|---:|")
    for f in bl.frames:
        print(f"| {f.name} | 0x{f.frame_id:03X} | {f.length} | {f.rate_hz:g} Hz | {1e6 * f.time_s:.1f} us | "
              f"{100 * f.load:.2f} % |")
    print(f"| total | | | | {1e6 * bl.per_period_s:.1f} us / period | {100 * bl.total:.1f} % |")
    print(f"limit: {100 * cfg.max_bus_load:.0f} %")
    print()
    print(format_table(compare(rate_hz=rate)))
    return 0


def _frames(args: argparse.Namespace) -> int:
    from can_bus.layout import load_database

    db = load_database()
    print("| frame | id | bytes | cycle | signal | bits | type | scale | range | unit |")
    print("|---|---|---:|---:|---|---:|---|---:|---|---|")
    for m in db.messages:
        for i, s in enumerate(m.signals):
            head = f"{m.name} | 0x{m.frame_id:03X} | {m.length} | {m.cycle_time} ms" if i == 0 else " | | |"
            print(f"| {head} | {s.name} | {s.start}+{s.length} | {'int' if s.is_signed else 'uint'}{s.length} | "
                  f"{s.scale:g} | [{s.minimum:.10g}, {s.maximum:.10g}] | {s.unit or ''} |")
    return 0


def _which(args: argparse.Namespace) -> int:
    from can_bus.factory import resolve_spec

    bs = resolve_spec(args.bus)     # args.bus: the spec from SPEC or -i/-c, resolved under --allow-hardware
    if bs.hardware:
        opts = ", ".join(f"{k}={v}" for k, v in bs.options) or "its driver's defaults"
        print(f"{bs} ({bs.source}; hardware adapter, allowed: {opts})")
    else:
        print(f"{bs} ({bs.source})")
    return 0


def register(subparsers) -> None:
    """Add the ``bus`` subcommand."""
    p = subparsers.add_parser("bus", help="CAN frames, bus load and bus choice",
                              description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="bus_command", metavar="ACTION")
    pl = sub.add_parser("load", help="worst-case bus load and the classic / FD comparison")
    pl.add_argument("--config", help="configuration file (default: packaged pang2019.toml)")
    pl.add_argument("--rate", type=float, help="control rate in Hz (default: the config's can.rate_hz)")
    pl.set_defaults(func=_load)
    pf = sub.add_parser("frames", help="the DBC's frames and signals")
    pf.set_defaults(func=_frames)
    pw = sub.add_parser("which", help="the bus open_bus would choose (nothing is opened)")
    pw.add_argument("--config", help="configuration file, for [can] allow_hardware and the bitrates "
                                     "(default: configs/pang2019.toml)")
    add_bus_options(pw, default="auto", positional=True)
    pw.set_defaults(func=_which)

    def _help(args: argparse.Namespace) -> int:
        p.print_help()
        return 2

    p.set_defaults(func=_help)
