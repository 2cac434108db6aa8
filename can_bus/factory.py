"""The one way to open a CAN bus: :func:`open_bus`.

Accepted specifications::

    socketcan:<ifname>   SocketCAN interface, e.g. ``socketcan:vcan0`` (CAN FD enabled)
    virtual:<name>       python-can's in-process virtual bus, channel ``<name>``
    None or "auto"       python-can's own configuration (``can.rc``, ``CAN_INTERFACE`` /
                         ``CAN_CHANNEL``, ``~/.canrc`` ...) when present; otherwise ``socketcan:vcan0``
                         when vcan0 exists and is up; otherwise ``virtual:suspension``

Only two python-can interfaces are ever opened: ``socketcan`` and ``virtual``.  Any other interface,
from a keyword argument or python-can's configuration, is refused: several of python-can's transports
carry frames over the network, and this project's frames must never leave the machine.  Every bus opened here is
a context manager and is tracked until shut down (:func:`open_buses`), so tests can fail when one is left open.

Examples
--------
>>> with open_bus("virtual:doc") as a, open_bus("virtual:doc") as b:
...     a.send(can.Message(arbitration_id=0x100, data=b"\\x01", is_extended_id=False))
...     b.recv(1.0).data
bytearray(b'\\x01')
>>> open_buses()
()
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from suspension_core.errors import BusError, ConfigError

__all__ = ["BusSpec", "open_bus", "resolve_spec", "interface_up", "open_buses",
           "DEFAULT_VCAN", "DEFAULT_VIRTUAL_CHANNEL", "ALLOWED_INTERFACES", "ACCEPTED_FORMS"]

log = logging.getLogger(__name__)

#: SocketCAN interface preferred by the automatic choice
DEFAULT_VCAN = "vcan0"
#: virtual channel used when nothing else is available
DEFAULT_VIRTUAL_CHANNEL = "suspension"
#: the only python-can interfaces ever opened (others may send frames off the machine)
ALLOWED_INTERFACES = frozenset({"socketcan", "virtual"})
#: how a specification may look (quoted in error messages)
ACCEPTED_FORMS = "'socketcan:<ifname>', 'virtual:<name>' or none/'auto' (python-can config, vcan0, virtual)"

_IFNAME = re.compile(r"^[A-Za-z0-9_.\-]{1,15}$")
_CHANNEL = re.compile(r"^[A-Za-z0-9_.\-:/]{1,64}$")
_IFF_UP = 0x1
#: strong references: a bus dropped without shutdown stays listed, so a leak is detectable
_OPEN: list[can.BusABC] = []


@dataclass(frozen=True)
class BusSpec:
    """A resolved bus choice.

    Attributes
    ----------
    interface : str
        python-can interface name (``socketcan``, ``virtual``, or one from python-can's config).
    channel : str
    source : str
        why it was chosen (``spec``, ``python-can config``, ``vcan0 up``, ``fallback``).
    options : tuple of (str, object)
        extra keyword arguments from python-can's configuration.
    """

    interface: str
    channel: str
    source: str
    options: tuple[tuple[str, Any], ...] = ()

    def __str__(self) -> str:
        return f"{self.interface}:{self.channel}"


def interface_up(name: str, sysfs: str | Path = "/sys/class/net") -> bool:
    """Whether network interface ``name`` exists and is administratively up (IFF_UP in its flags).

    vcan interfaces report ``operstate`` "unknown" even when up, so the flags are read first.
    """
    base = Path(sysfs) / name
    try:
        return bool(int((base / "flags").read_text().strip(), 16) & _IFF_UP)
    except (OSError, ValueError):
        pass
    try:
        return (base / "operstate").read_text().strip() in ("up", "unknown")
    except OSError:
        return False


def _refuse(interface: Any, where: str) -> None:
    if interface and str(interface).lower() not in ALLOWED_INTERFACES:
        raise ConfigError(f"CAN interface {interface!r} ({where}) refused: only 'socketcan' and 'virtual' are "
                       f"opened, other transports may send frames off this machine; use {ACCEPTED_FORMS}")


def _python_can_config() -> dict[str, Any] | None:
    """python-can's merged configuration if any source names an interface, else None."""
    sources: list[dict[str, Any]] = [dict(can.rc)]
    sources.append(can.util.load_environment_config())
    try:
        sources.append(can.util.load_file_config())
    except Exception as exc:  # a broken file is a configuration error
        raise ConfigError(f"python-can configuration file: cannot read ({exc})") from None
    if not any(s.get("interface") or s.get("bustype") for s in sources):
        return None
    for s in sources:
        _refuse(s.get("interface") or s.get("bustype") or "", "python-can configuration")
    try:
        cfg = dict(can.util.load_config())
    except (can.CanInterfaceNotImplementedError, ValueError, TypeError) as exc:
        raise ConfigError(f"python-can configuration: {exc}") from None
    return cfg


def resolve_spec(spec: str | None = None, sysfs: str | Path = "/sys/class/net") -> BusSpec:
    """Turn a specification into a :class:`BusSpec` without opening anything.

    Raises
    ------
    ConfigError
        a malformed specification (one line naming it and the accepted forms), or python-can's
        configuration names an interface other than socketcan or virtual.
    """
    if spec is None or spec.strip().lower() == "auto":
        cfg = _python_can_config()
        if cfg is not None:
            iface = cfg.pop("interface")
            channel = cfg.pop("channel", None)
            _refuse(iface, "python-can configuration")
            if channel is None:
                raise ConfigError(f"python-can configuration: interface {iface!r} without a channel "
                                  f"(set CAN_CHANNEL or 'channel' in the config file)")
            opts = tuple(sorted((k, v) for k, v in cfg.items() if v is not None))
            return BusSpec(str(iface), str(channel), "python-can config", opts)
        if interface_up(DEFAULT_VCAN, sysfs):
            return BusSpec("socketcan", DEFAULT_VCAN, f"{DEFAULT_VCAN} up")
        return BusSpec("virtual", DEFAULT_VIRTUAL_CHANNEL, f"fallback ({DEFAULT_VCAN} absent or down)")
    if not isinstance(spec, str):
        raise ConfigError(f"bus spec {spec!r}: expected a string, {ACCEPTED_FORMS}")
    kind, sep, rest = spec.strip().partition(":")
    if not sep:
        raise ConfigError(f"bus spec {spec!r}: expected {ACCEPTED_FORMS}")
    if kind == "socketcan":
        if not _IFNAME.match(rest):
            raise ConfigError(f"bus spec {spec!r}: interface name {rest!r} is not valid (1-15 of A-Z a-z 0-9 _ . -); "
                              f"expected {ACCEPTED_FORMS}")
        return BusSpec("socketcan", rest, "spec")
    if kind == "virtual":
        if not _CHANNEL.match(rest):
            raise ConfigError(f"bus spec {spec!r}: channel name {rest!r} is not valid; expected {ACCEPTED_FORMS}")
        return BusSpec("virtual", rest, "spec")
    raise ConfigError(f"bus spec {spec!r}: unknown kind {kind!r}; expected {ACCEPTED_FORMS}")


def open_buses() -> tuple[can.BusABC, ...]:
    """Buses opened by :func:`open_bus` and not shut down yet."""
    _OPEN[:] = [b for b in _OPEN if not getattr(b, "_is_shutdown", False)]
    return tuple(_OPEN)


def open_bus(spec: str | None = None, *, fd: bool = True, receive_own_messages: bool = False,
             sysfs: str | Path = "/sys/class/net", **kwargs: Any) -> can.BusABC:
    """Open the bus named by ``spec`` (see the module docstring); use it as a context manager.

    Parameters
    ----------
    spec : str, optional
        ``socketcan:<ifname>``, ``virtual:<name>``, or None/"auto" for the automatic choice.
    fd : bool
        enable CAN FD frames on SocketCAN (the virtual bus carries them anyway).
    receive_own_messages : bool
        deliver this bus's own transmissions back to it.
    sysfs : path
        where network interfaces are listed (for tests).
    **kwargs
        passed to :class:`can.Bus`.

    Raises
    ------
    ConfigError
        a malformed specification, or an interface other than socketcan or virtual.
    BusError
        the bus could not be opened.
    """
    bs = resolve_spec(spec, sysfs)
    args: dict[str, Any] = dict(bs.options)
    args.update(kwargs)
    _refuse(args.get("interface", bs.interface), "keyword arguments")
    args.pop("interface", None)
    args.pop("bustype", None)
    args["receive_own_messages"] = receive_own_messages
    if bs.interface == "socketcan":
        args.setdefault("fd", fd)
    try:
        bus = can.Bus(interface=bs.interface, channel=bs.channel, **args)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise BusError(f"CAN bus {bs} ({bs.source}): cannot open ({exc})") from None
    _OPEN.append(bus)
    log.info("CAN bus %s opened (%s)", bs, bs.source)
    return bus
