"""The CLI's bus options, shared by every command that opens a bus (``hil``, ``report``, ``demo``, ``bus which``).

python-can's own conventions (as in ``python -m can.logger``): ``-i/--interface``, ``-c/--channel``,
``-b/--bitrate``, ``--fd``, ``--data-bitrate``, and python-can's configuration sources (``CAN_INTERFACE`` /
``CAN_CHANNEL`` / ``CAN_BITRATE`` / ``CAN_CONFIG``, ``~/.canrc``, ``can.ini``); ``--bus <kind>:<channel>`` is the
shorthand (``--bus pcan:PCAN_USBBUS1`` = ``-i pcan -c PCAN_USBBUS1``).  A real adapter is opened only with
``--allow-hardware`` or ``[can] allow_hardware = true`` in the configuration; network transports never.

:func:`add_bus_options` adds the options to a subcommand's parser; :func:`bus_session` (entered by
:func:`suspension.cli.main` around every command) turns them into the bus spec the command passes on
(``args.bus``) and puts the :class:`can_bus.factory.HardwarePolicy` in force while the command runs.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
from collections.abc import Iterator

__all__ = ["add_bus_options", "bus_session"]

log = logging.getLogger(__name__)


def add_bus_options(p: argparse.ArgumentParser, *, default: str, positional: bool = False) -> None:
    """Add ``--bus`` (or a positional ``SPEC`` with ``positional``), ``-i``, ``-c``, ``-b``, ``--fd``,
    ``--data-bitrate`` and ``--allow-hardware`` to ``p``; ``default`` is the bus without any of them."""
    g = p.add_argument_group("CAN bus", "python-can's options; a real adapter needs --allow-hardware, network "
                                        "transports (socketcand, socket:// URLs, host/port ...) are always refused")
    forms = ("virtual | vcan0 (= socketcan:vcan0) | socketcan:<if> | virtual:<name> | <adapter>:<channel> "
             "(pcan:PCAN_USBBUS1, kvaser:0, slcan:/dev/ttyACM0@115200, ...) | auto (python-can's configuration, "
             f"else vcan0 when up, else virtual) (default: {default})")
    if positional:
        g.add_argument("bus", nargs="?", default=None, metavar="SPEC", help=forms)
    else:
        g.add_argument("--bus", default=None, metavar="SPEC", help=forms)
    g.add_argument("-i", "--interface", help="python-can interface of a local adapter (pcan, kvaser, vector, ixxat, "
                                             "slcan, gs_usb, ...); instead of --bus")
    g.add_argument("-c", "--channel", help="its channel (PCAN_USBBUS1, 0, /dev/ttyACM0, can0, ...)")
    g.add_argument("-b", "--bitrate", type=int, help="nominal bitrate, bit/s (default: python-can's configuration, "
                                                     "else the configuration's can.bitrate_bps)")
    g.add_argument("--fd", action="store_true", default=None, help="CAN FD (default: the configuration's can.fd)")
    g.add_argument("--data-bitrate", type=int, help="CAN FD data-phase bitrate, bit/s (default: python-can's "
                                                    "configuration, else the configuration's can.data_bitrate_bps)")
    g.add_argument("--allow-hardware", action="store_true",
                   help="allow a real CAN adapter: its bus may carry the firmware's actuator commands to a real "
                        "vehicle (also: allow_hardware = true in the configuration's [can] table)")
    p.set_defaults(bus_default=default)


def _spec(args: argparse.Namespace) -> str:
    from can_bus.factory import spec_for
    from suspension_core.errors import ConfigError

    if args.interface is None and args.channel is None:
        return args.bus if args.bus is not None else args.bus_default
    if args.bus is not None:
        raise ConfigError(f"bus {args.bus!r} and -i/-c {args.interface}:{args.channel}: give one of the two")
    return spec_for(args.interface, args.channel)


@contextlib.contextmanager
def _quiet_drivers(quiet: bool) -> Iterator[None]:
    """python-can's warnings while a vendor driver is first loaded (``uptime library not available`` ...) off:
    a missing adapter is reported in one line."""
    lg = logging.getLogger("can")
    level = lg.level
    if quiet:
        lg.setLevel(logging.ERROR)
    try:
        yield
    finally:
        lg.setLevel(level)


@contextlib.contextmanager
def bus_session(args: argparse.Namespace) -> Iterator[None]:
    """Resolve the command's bus options into ``args.bus`` and keep the hardware policy in force meanwhile.

    A command without bus options runs unchanged.  A hardware adapter is opened once and closed at once
    (no frame sent) before a command other than ``bus`` starts, so a missing adapter or driver is reported
    (exit 5) before anything is written.
    """
    if not hasattr(args, "bus_default"):
        yield
        return
    from can_bus.factory import BusOptions, HardwarePolicy, hardware_policy, open_bus, resolve_spec
    from suspension.loading import DEFAULT_CONFIG, load_project
    from suspension_core.errors import ConfigError

    for opt, value in (("--bitrate", args.bitrate), ("--data-bitrate", args.data_bitrate)):
        if value is not None and value <= 0:
            raise ConfigError(f"{opt} {value}: expected a positive bitrate in bit/s")
    can_cfg = load_project(getattr(args, "config", None) or DEFAULT_CONFIG).can
    policy = HardwarePolicy(
        allowed=bool(args.allow_hardware or can_cfg.allow_hardware),
        options=BusOptions(bitrate=args.bitrate, fd=args.fd, data_bitrate=args.data_bitrate),
        defaults=BusOptions(bitrate=can_cfg.bitrate_bps, fd=can_cfg.fd,
                            data_bitrate=can_cfg.data_bitrate_bps if can_cfg.fd else None))
    with hardware_policy(policy):
        args.bus = _spec(args)
        named = args.bus.lower() == "auto" or ":" in args.bus     # "virtual" and bare "vcan0" are the runner's
        bs = resolve_spec(args.bus) if named else None
        given = [o for o, v in (("-b", args.bitrate), ("--fd", args.fd), ("--data-bitrate", args.data_bitrate))
                 if v is not None]
        if given and (bs is None or not bs.hardware or bs.interface == "socketcan"):
            log.warning("%s: only for a hardware adapter (SocketCAN bitrates are set with `ip link`); ignored "
                        "on bus %s", " ".join(given), args.bus)
        if bs is not None and bs.hardware and args.command != "bus":
            with _quiet_drivers(not getattr(args, "debug", False)), open_bus(args.bus):
                log.info("CAN adapter %s present", bs)
        yield
