"""The one way to open a CAN bus: :func:`open_bus`.

Accepted specifications::

    socketcan:<ifname>   SocketCAN interface, e.g. ``socketcan:vcan0`` (CAN FD enabled)
    virtual:<name>       python-can's in-process virtual bus, channel ``<name>``
    <adapter>:<channel>  a local python-can hardware interface, e.g. ``pcan:PCAN_USBBUS1``,
                         ``kvaser:0``, ``slcan:/dev/ttyACM0@115200`` -- only with the hardware opt-in
    None or "auto"       python-can's own configuration (``can.rc``, ``CAN_INTERFACE`` /
                         ``CAN_CHANNEL`` / ``CAN_BITRATE`` / ``CAN_CONFIG``, ``~/.canrc`` ...) when it names an
                         interface; otherwise ``socketcan:vcan0`` when vcan0 exists and is up; otherwise
                         ``virtual:suspension``

Three classes of interface:

* **in-machine** (opened freely): the virtual bus, and SocketCAN interfaces that are virtual
  (``vcan*`` / ``vxcan*`` without a device behind them) or absent (opening those fails, exit 5);
* **hardware** (:data:`HARDWARE_INTERFACES`: python-can's own local backends -- pcan, kvaser, vector, ixxat,
  slcan, gs_usb, neovi, ... -- and SocketCAN interfaces with a real adapter, ``can0``): a real bus may carry the
  firmware's actuator commands to a real car, so they are opened only under a :class:`HardwarePolicy` that
  allows them (the CLI's ``--allow-hardware``, or ``[can] allow_hardware = true``; the policy in force reaches
  the processes started meanwhile, such as the HIL's firmware node, through :data:`POLICY_ENV`); without it, a
  one-line :class:`~suspension_core.errors.ConfigError` (exit 2);
* **network** (:data:`NETWORK_INTERFACES`: python-can's socket transports; serial interfaces
  given a URL such as ``socket://`` or ``rfc2217://`` instead of a device path; PEAK's PCAN-LAN channels; ETAS devices
  not on USB; connection options such as ``host`` / ``port``; interfaces from third-party python-can plugins, which
  cannot be vetted): always refused, whatever the opt-in and whichever source names them (the spec, keyword arguments,
  ``can.rc``, the environment, python-can's configuration files), before any bus is created.

A hardware bus takes python-can's ``bitrate``, ``fd`` and ``data_bitrate``: the policy's explicit options (the
command line's ``-b`` / ``--fd`` / ``--data-bitrate``) first, then python-can's configuration, then the
policy's defaults (the project's ``[can]`` table).  Adapters whose driver hides a network hop behind an
ordinary channel (a Kvaser BlackBird / Ethercan, an IXXAT CAN@net, a Vector VN56xx set up in the Vector
driver) look local to python-can: the opt-in is the user's statement that the adapter is on this machine's bus.

Every bus opened here is a context manager and is tracked until shut down (:func:`open_buses`), so tests can
fail when one is left open.

Examples
--------
>>> with open_bus("virtual:doc") as a, open_bus("virtual:doc") as b:
...     a.send(can.Message(arbitration_id=0x100, data=b"\\x01", is_extended_id=False))
...     b.recv(1.0).data
bytearray(b'\\x01')
>>> open_buses()
()
>>> resolve_spec("socketcand:127.0.0.1")
Traceback (most recent call last):
...
suspension_core.errors.ConfigError: CAN interface 'socketcand' (spec 'socketcand:127.0.0.1') refused: ...
>>> resolve_spec("kvaser:0")
Traceback (most recent call last):
...
suspension_core.errors.ConfigError: CAN adapter kvaser:0 (spec 'kvaser:0') refused: a real bus may carry ...
>>> with hardware_policy(HardwarePolicy(allowed=True)):
...     resolve_spec("kvaser:0").hardware
True
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import can

from suspension_core.errors import BusError, ConfigError

__all__ = ["BusSpec", "BusOptions", "HardwarePolicy", "open_bus", "resolve_spec", "hardware_policy",
           "current_policy", "spec_for", "interface_up", "is_real_socketcan", "open_buses",
           "DEFAULT_VCAN", "DEFAULT_VIRTUAL_CHANNEL", "ALLOWED_INTERFACES", "NETWORK_INTERFACES",
           "HARDWARE_INTERFACES", "SERIAL_INTERFACES", "NETWORK_OPTIONS", "ACCEPTED_FORMS", "OPT_IN", "POLICY_ENV"]

log = logging.getLogger(__name__)

#: SocketCAN interface preferred by the automatic choice
DEFAULT_VCAN = "vcan0"
#: virtual channel used when nothing else is available
DEFAULT_VIRTUAL_CHANNEL = "suspension"
#: the python-can interfaces opened without the hardware opt-in (a real SocketCAN adapter still needs it)
ALLOWED_INTERFACES = frozenset({"socketcan", "virtual"})
#: python-can's own local hardware backends (USB / PCI / serial adapters), those of this python-can that exist
HARDWARE_INTERFACES = frozenset({
    "canalystii", "cantact", "etas", "gs_usb", "iscan", "ixxat", "kvaser", "neousys", "neovi", "nican", "nixnet",
    "pcan", "robotell", "seeedstudio", "serial", "slcan", "systec", "usb2can", "vector",
}) & frozenset(can.interfaces.BACKENDS)
#: every other interface built into python-can: its network (socket) transports, always refused
#: -- derived, so that a transport a later python-can adds is refused too until it is vetted
NETWORK_INTERFACES = frozenset(
    name for name, (module, _cls) in can.interfaces.BACKENDS.items()
    if module.startswith("can.interfaces.") and name not in ALLOWED_INTERFACES | HARDWARE_INTERFACES)
#: hardware interfaces reached through a serial port (pyserial would also open a network URL: refused)
SERIAL_INTERFACES = frozenset({"slcan", "serial", "robotell", "seeedstudio"}) & HARDWARE_INTERFACES
#: bus options that only a network transport takes: always refused
NETWORK_OPTIONS = frozenset({"host", "port", "group", "hop_limit", "url", "address", "ip"})
#: how a specification may look (quoted in error messages)
ACCEPTED_FORMS = ("'socketcan:<ifname>', 'virtual:<name>', '<adapter>:<channel>' (a local python-can hardware "
                  "interface, with the hardware opt-in) or none/'auto' (python-can config, vcan0, virtual)")
#: how to give the hardware opt-in (quoted in the refusal)
OPT_IN = "--allow-hardware, or allow_hardware = true in the configuration's [can] table"

_IFNAME = re.compile(r"^[A-Za-z0-9_.\-]{1,15}$")
_CHANNEL = re.compile(r"^[A-Za-z0-9_.\-:/]{1,64}$")
_HW_CHANNEL = re.compile(r"^[A-Za-z0-9_.\-:/@,\\ ]{1,128}$")
#: a serial device path (optionally with slcan's / robotell's ``@<baud rate>``)
_SERIAL_PATH = re.compile(r"^(/dev/[A-Za-z0-9_.\-:/]+|COM\d{1,3}|\\\\\.\\COM\d{1,3})(@\d{1,7})?$", re.IGNORECASE)
_VIRTUAL_SOCKETCAN = re.compile(r"^vx?can\d*$")
_IFF_UP = 0x1
#: strong references: a bus dropped without shutdown stays listed, so a leak is detectable
_OPEN: list[can.BusABC] = []


@dataclass(frozen=True)
class BusOptions:
    """python-can's bitrate options of a hardware bus (None: not given).

    Attributes
    ----------
    bitrate : int, optional
        nominal (arbitration) bitrate, bit/s.
    fd : bool, optional
        CAN FD.
    data_bitrate : int, optional
        CAN FD data-phase bitrate, bit/s.
    """

    bitrate: int | None = None
    fd: bool | None = None
    data_bitrate: int | None = None

    def given(self) -> dict[str, Any]:
        """The options that are set, as :class:`can.Bus` keyword arguments."""
        return {k: v for k, v in asdict(self).items() if v is not None}


@dataclass(frozen=True)
class HardwarePolicy:
    """Whether a real CAN adapter may be opened, and its options.

    Attributes
    ----------
    allowed : bool
        the explicit opt-in: a real bus may carry the firmware's actuator commands.
    options : BusOptions
        explicit options (the command line): above python-can's configuration.
    defaults : BusOptions
        fall-backs (the project's ``[can]`` table): below python-can's configuration.
    """

    allowed: bool = False
    options: BusOptions = field(default_factory=BusOptions)
    defaults: BusOptions = field(default_factory=BusOptions)


#: the policies in force, innermost last (:func:`hardware_policy`)
_POLICIES: list[HardwarePolicy] = []
#: how the policy in force reaches the processes started meanwhile (the HIL's firmware node)
POLICY_ENV = "SUSPENSION_CAN_HARDWARE_POLICY"


def _encode(policy: HardwarePolicy) -> str:
    return json.dumps(asdict(policy), sort_keys=True)


def _decode(text: str) -> HardwarePolicy:
    try:
        d = json.loads(text)
        return HardwarePolicy(allowed=d["allowed"] is True, options=BusOptions(**d["options"]),
                              defaults=BusOptions(**d["defaults"]))
    except (ValueError, TypeError, KeyError) as exc:
        raise ConfigError(f"environment {POLICY_ENV} = {text!r}: not a hardware policy ({exc}); it is set by "
                          f"`suspension` for its node processes, not by hand") from None


@contextlib.contextmanager
def hardware_policy(policy: HardwarePolicy) -> Iterator[HardwarePolicy]:
    """Put ``policy`` in force for the buses resolved and opened inside the ``with`` block: in this process,
    and in the processes started meanwhile (the HIL's firmware node inherits it through ``POLICY_ENV``).

    Outside any such block no hardware adapter is opened.  The CLI enters one per command, from
    ``--allow-hardware`` / ``[can] allow_hardware`` and ``-b`` / ``--fd`` / ``--data-bitrate``.
    """
    if not isinstance(policy, HardwarePolicy):
        raise ConfigError(f"hardware policy {policy!r}: expected a HardwarePolicy")
    before = os.environ.get(POLICY_ENV)
    _POLICIES.append(policy)
    os.environ[POLICY_ENV] = _encode(policy)
    try:
        yield policy
    finally:
        _POLICIES.remove(policy)
        if before is None:
            os.environ.pop(POLICY_ENV, None)
        else:
            os.environ[POLICY_ENV] = before


def current_policy() -> HardwarePolicy:
    """The :class:`HardwarePolicy` in force: the innermost :func:`hardware_policy`, else the one this process
    inherited from the ``suspension`` command that started it, else no hardware."""
    if _POLICIES:
        return _POLICIES[-1]
    inherited = os.environ.get(POLICY_ENV)
    return _decode(inherited) if inherited else HardwarePolicy()


@dataclass(frozen=True)
class BusSpec:
    """A resolved bus choice.

    Attributes
    ----------
    interface : str
        python-can interface name (``socketcan``, ``virtual``, or a hardware interface such as ``pcan``).
    channel : str
    source : str
        why it was chosen (``spec``, ``python-can config``, ``vcan0 up``, ``fallback``).
    options : tuple of (str, object)
        extra keyword arguments (python-can's configuration; for hardware the bitrates, merged).
    hardware : bool
        a real adapter (opened only under a policy that allows it).
    """

    interface: str
    channel: str
    source: str
    options: tuple[tuple[str, Any], ...] = ()
    hardware: bool = False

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


def is_real_socketcan(name: str, sysfs: str | Path = "/sys/class/net") -> bool:
    """Whether SocketCAN interface ``name`` exists and is a real adapter (not a vcan / vxcan).

    An interface with a device behind it (``<sysfs>/<name>/device``), or one not named ``vcan*`` / ``vxcan*``
    (``can0``, ``slcan0``), is real.  An absent interface is not: nothing can be sent on it.
    """
    base = Path(sysfs) / name
    if not base.exists():
        return False
    return (base / "device").exists() or not _VIRTUAL_SOCKETCAN.match(name)


def _where(spec: Any) -> str:
    return f"spec {spec!r}"


def _check_transport(interface: Any, channel: Any, where: str) -> str:
    """Refuse a network transport, an unknown interface or a plugin; return the interface's class
    (``"virtual"``, ``"socketcan"`` or ``"hardware"``)."""
    name = str(interface)
    if name.lower() in NETWORK_INTERFACES:
        raise ConfigError(f"CAN interface {name!r} ({where}) refused: it carries frames over the network, and this "
                          f"project's frames never leave the machine (always refused, with or without the hardware "
                          f"opt-in); use {ACCEPTED_FORMS}")
    if name in ALLOWED_INTERFACES:
        return name
    if name not in HARDWARE_INTERFACES:
        if name in can.interfaces.BACKENDS:
            module = can.interfaces.BACKENDS[name][0]
            raise ConfigError(f"CAN interface {name!r} ({where}) refused: a third-party python-can plugin "
                              f"({module}) that may carry frames off this machine; local hardware interfaces: "
                              f"{', '.join(sorted(HARDWARE_INTERFACES))}")
        raise ConfigError(f"CAN interface {name!r} ({where}) unknown: expected socketcan, virtual or a local "
                          f"python-can hardware interface ({', '.join(sorted(HARDWARE_INTERFACES))}); "
                          f"use {ACCEPTED_FORMS}")
    ch = "" if channel is None else str(channel).strip()
    if "://" in ch and name != "etas":
        raise ConfigError(f"CAN interface {name!r} channel {ch!r} ({where}) refused: a URL (socket://, rfc2217://, "
                          f"...) carries frames over the network; expected a local channel")
    if name in SERIAL_INTERFACES and ("://" in ch or not _SERIAL_PATH.match(ch)):
        raise ConfigError(f"CAN interface {name!r} channel {ch!r} ({where}) refused: expected a local serial "
                          f"device path (/dev/ttyACM0, /dev/ttyUSB0@115200, COM3); serial URLs such as socket:// "
                          f"or rfc2217:// carry frames over the network")
    if name == "pcan" and "LAN" in ch.upper():
        raise ConfigError(f"CAN interface 'pcan' channel {ch!r} ({where}) refused: a PCAN-LAN channel carries "
                          f"frames over the network; expected a local one such as PCAN_USBBUS1")
    if name == "etas" and not ch.upper().startswith("ETAS://USB/"):
        raise ConfigError(f"CAN interface 'etas' channel {ch!r} ({where}) refused: expected a local USB device "
                          f"(ETAS://USB/...); ETAS devices reached over Ethernet carry frames over the network")
    return "hardware"


def _check_options(options: dict[str, Any], where: str) -> None:
    bad = sorted(k for k in options if k in NETWORK_OPTIONS)
    if bad:
        raise ConfigError(f"CAN bus option {bad[0]!r} = {options[bad[0]]!r} ({where}) refused: connection options "
                          f"belong to network transports, and this project's frames never leave the machine")
    if "device_id" in options:
        raise ConfigError(f"CAN bus option 'device_id' = {options['device_id']!r} ({where}) refused: name the "
                          f"adapter's channel instead (a device id may select a network channel)")


def _bitrate(options: dict[str, Any], key: str, limit: int, where: str) -> None:
    if key not in options:
        return
    v = options[key]
    if isinstance(v, bool) or not isinstance(v, int) or not 0 < v <= limit:
        raise ConfigError(f"CAN {key} = {v!r} ({where}): expected an integer in (0, {limit}] bit/s")


def _hardware_options(interface: str, channel: str, policy: HardwarePolicy, where: str) -> dict[str, Any]:
    """python-can's configuration for this adapter: explicit options > can.rc / environment / files > defaults."""
    given = {"interface": interface, "channel": channel, **policy.options.given()}
    _python_can_config()        # every source checked: a network transport named anywhere is refused
    try:
        cfg = dict(can.util.load_config(config=given))
    except (can.CanInterfaceNotImplementedError, ValueError, TypeError) as exc:
        raise ConfigError(f"python-can configuration for {interface}:{channel}: {exc}") from None
    cfg.pop("interface", None)
    cfg.pop("channel", None)
    for key, value in policy.defaults.given().items():
        cfg.setdefault(key, value)
    _check_options(cfg, where)
    _bitrate(cfg, "bitrate", 1_000_000, where)
    _bitrate(cfg, "data_bitrate", 8_000_000, where)
    if "fd" in cfg:
        cfg["fd"] = bool(cfg["fd"])
    if not cfg.get("fd"):
        cfg.pop("data_bitrate", None)
    return {k: v for k, v in cfg.items() if v is not None}


def _classify(interface: str, channel: str, source: str, where: str, sysfs: str | Path,
              policy: HardwarePolicy, options: tuple[tuple[str, Any], ...] = ()) -> BusSpec:
    kind = _check_transport(interface, channel, where)
    _check_options(dict(options), where)
    real = kind == "hardware" or (kind == "socketcan" and is_real_socketcan(channel, sysfs))
    if not real:
        return BusSpec(interface, channel, source, options)
    if not policy.allowed:
        what = "SocketCAN adapter" if kind == "socketcan" else "CAN adapter"
        raise ConfigError(f"{what} {interface}:{channel} ({where}) refused: a real bus may carry the firmware's "
                          f"actuator commands to a real vehicle; opened only with the explicit opt-in ({OPT_IN})")
    if kind == "socketcan":     # bitrates of a SocketCAN interface are set with `ip link`, not by python-can
        return BusSpec(interface, channel, source, options, hardware=True)
    opts = _hardware_options(interface, channel, policy, where)
    return BusSpec(interface, channel, source, tuple(sorted(opts.items())), hardware=True)


def _python_can_config() -> dict[str, Any] | None:
    """python-can's merged configuration if any source names an interface, else None.

    Every source is checked, not only the winning one: a network transport named anywhere is refused.
    """
    sources: list[tuple[str, dict[str, Any]]] = [("can.rc", dict(can.rc))]
    try:
        sources.append(("environment CAN_INTERFACE / CAN_CHANNEL / CAN_CONFIG", can.util.load_environment_config()))
    except ValueError as exc:      # CAN_CONFIG is not JSON
        raise ConfigError(f"python-can configuration: environment CAN_CONFIG is not valid JSON ({exc})") from None
    try:
        sources.append(("python-can configuration file", can.util.load_file_config()))
    except Exception as exc:
        raise ConfigError(f"python-can configuration file: cannot read ({exc})") from None
    named = [(where, s.get("interface") or s.get("bustype")) for where, s in sources]
    if not any(iface for _, iface in named):
        return None
    for (where, s), (_, iface) in zip(sources, named):
        if iface:
            _check_transport(iface, s.get("channel"), where)
        _check_options(s, where)
    try:
        cfg = dict(can.util.load_config())
    except (can.CanInterfaceNotImplementedError, ValueError, TypeError) as exc:
        raise ConfigError(f"python-can configuration: {exc}") from None
    return cfg


def spec_for(interface: str | None, channel: str | None) -> str:
    """The specification for python-can style ``interface`` and ``channel`` (the CLI's ``-i`` / ``-c``).

    A missing one comes from python-can's configuration; nothing is checked here beyond that
    (:func:`resolve_spec` checks the result).

    Examples
    --------
    >>> spec_for("pcan", "PCAN_USBBUS1")
    'pcan:PCAN_USBBUS1'
    """
    if interface is not None and channel is not None:
        return f"{interface}:{channel}"
    cfg = _python_can_config() or {}
    interface = interface if interface is not None else cfg.get("interface")
    if channel is None and interface == cfg.get("interface"):
        channel = cfg.get("channel")
    if interface is None:
        raise ConfigError(f"CAN channel {channel!r} without an interface: give -i/--interface (or CAN_INTERFACE, "
                          f"or 'interface' in python-can's configuration file)")
    if channel is None:
        raise ConfigError(f"CAN interface {interface!r} without a channel: give -c/--channel (or CAN_CHANNEL, "
                          f"or 'channel' in python-can's configuration file)")
    return f"{interface}:{channel}"


def resolve_spec(spec: str | None = None, sysfs: str | Path = "/sys/class/net", *,
                 policy: HardwarePolicy | None = None) -> BusSpec:
    """Turn a specification into a :class:`BusSpec` without opening anything.

    Parameters
    ----------
    spec : str, optional
        see the module docstring.
    sysfs : path
        where network interfaces are listed (for tests).
    policy : HardwarePolicy, optional
        default :func:`current_policy`.

    Raises
    ------
    ConfigError
        a malformed specification (one line naming it and the accepted forms); a network transport from any
        source; a hardware adapter without the opt-in; a bad option value.
    """
    policy = current_policy() if policy is None else policy
    if spec is None or (isinstance(spec, str) and spec.strip().lower() == "auto"):
        cfg = _python_can_config()
        if cfg is not None:
            iface = cfg.pop("interface")
            channel = cfg.pop("channel", None)
            if channel is None:
                raise ConfigError(f"python-can configuration: interface {iface!r} without a channel "
                                  f"(set CAN_CHANNEL or 'channel' in the config file)")
            opts = tuple(sorted((k, v) for k, v in cfg.items() if v is not None))
            return _classify(str(iface), str(channel), "python-can config", "python-can configuration", sysfs,
                             policy, opts)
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
        return _classify("socketcan", rest, "spec", _where(spec), sysfs, policy)
    if kind == "virtual":
        if not _CHANNEL.match(rest):
            raise ConfigError(f"bus spec {spec!r}: channel name {rest!r} is not valid; expected {ACCEPTED_FORMS}")
        return BusSpec("virtual", rest, "spec")
    if kind.lower() in NETWORK_INTERFACES or kind in can.interfaces.BACKENDS:
        if not _HW_CHANNEL.match(rest.strip()):
            _check_transport(kind, rest, _where(spec))      # a network one is refused as such first
            raise ConfigError(f"bus spec {spec!r}: channel {rest!r} is not valid (1-128 of A-Z a-z 0-9 _ . - : / @ "
                              f", \\ and spaces); expected {ACCEPTED_FORMS}")
        return _classify(kind, rest.strip(), "spec", _where(spec), sysfs, policy)
    raise ConfigError(f"bus spec {spec!r}: unknown kind {kind!r}; expected {ACCEPTED_FORMS}")


def open_buses() -> tuple[can.BusABC, ...]:
    """Buses opened by :func:`open_bus` and not shut down yet."""
    _OPEN[:] = [b for b in _OPEN if not getattr(b, "_is_shutdown", False)]
    return tuple(_OPEN)


def open_bus(spec: str | None = None, *, fd: bool = True, receive_own_messages: bool = False,
             sysfs: str | Path = "/sys/class/net", policy: HardwarePolicy | None = None,
             **kwargs: Any) -> can.BusABC:
    """Open the bus named by ``spec`` (see the module docstring); use it as a context manager.

    Parameters
    ----------
    spec : str, optional
        ``socketcan:<ifname>``, ``virtual:<name>``, ``<adapter>:<channel>``, or None/"auto" for the
        automatic choice.
    fd : bool
        enable CAN FD frames on SocketCAN (the virtual bus carries them anyway; a hardware adapter takes
        ``fd`` from the policy and python-can's configuration).
    receive_own_messages : bool
        deliver this bus's own transmissions back to it.
    sysfs : path
        where network interfaces are listed (for tests).
    policy : HardwarePolicy, optional
        default :func:`current_policy`.
    **kwargs
        passed to :class:`can.Bus` (never ``interface``, nor a network option).

    Raises
    ------
    ConfigError
        a malformed specification, a network transport, a hardware adapter without the opt-in.
    BusError
        the bus could not be opened (for an adapter: its driver or the device is missing).
    """
    bs = resolve_spec(spec, sysfs, policy=policy)
    if "interface" in kwargs or "bustype" in kwargs:
        raise ConfigError(f"CAN interface {kwargs.get('interface', kwargs.get('bustype'))!r} (keyword arguments) "
                          f"refused: the interface comes from the bus spec ({ACCEPTED_FORMS})")
    _check_options(kwargs, "keyword arguments")
    args: dict[str, Any] = dict(bs.options)
    args.update(kwargs)
    args["receive_own_messages"] = receive_own_messages
    if bs.interface == "socketcan":
        args.setdefault("fd", fd)
    try:
        if bs.hardware:
            # only what was resolved and checked: python-can must not merge its configuration in again
            bus = can.Bus(interface=bs.interface, channel=bs.channel, ignore_config=True, **args)
        else:
            bus = can.Bus(interface=bs.interface, channel=bs.channel, **args)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise BusError(f"CAN bus {bs} ({bs.source}): cannot open ({type(exc).__name__}: {exc})") from None
    except Exception as exc:
        if not bs.hardware:
            raise
        raise BusError(f"CAN bus {bs} ({bs.source}): cannot open ({type(exc).__name__}: {exc})") from None
    _OPEN.append(bus)
    log.info("CAN bus %s opened (%s%s)", bs, bs.source, ", hardware adapter" if bs.hardware else "")
    return bus
