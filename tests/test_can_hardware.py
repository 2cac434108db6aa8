"""Real adapters, safely: the hardware opt-in, python-can's options and configuration sources, and the refusal
of every network transport from every source.

No traffic leaves the machine and no adapter is touched: where a refusal is expected, ``can.Bus`` and the
network transports' classes are tripwires that fail the test if reached (so the refusal comes before any
bus is created); where an adapter is "present", ``can.Bus`` is a fake that records its arguments and hands
back a python-can virtual bus; python-can's configuration lives under a temporary HOME
(``isolated_can_config``).
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import can
import pytest
from can.interfaces.virtual import VirtualBus
from conftest_can import bus_guard, isolated_can_config, no_vcan_sysfs  # noqa: F401 - fixtures

from can_bus.factory import (
    HARDWARE_INTERFACES,
    NETWORK_INTERFACES,
    POLICY_ENV,
    SERIAL_INTERFACES,
    BusOptions,
    HardwarePolicy,
    current_policy,
    hardware_policy,
    is_real_socketcan,
    open_bus,
    open_buses,
    resolve_spec,
    spec_for,
)
from suspension.busargs import add_bus_options, bus_session
from suspension.cli import main
from suspension_core.config import DEFAULT_CONFIG, load_config
from suspension_core.errors import BusError, ConfigError

ALLOW = HardwarePolicy(allowed=True, defaults=BusOptions(bitrate=1_000_000, fd=True, data_bitrate=2_000_000))
GAIN = "tests/data/gain_pang2019_I.json"
#: the network transport given as refused input: socketcand (a TCP client), aimed at loopback; no test opens it,
#: the tripwire fails any that would
NET = "socketcand"
#: the channel and host given with it: loopback only, so that nothing could leave the machine even if it were opened
NET_CHANNEL = "127.0.0.1"


def _channel(interface: str) -> str:
    if interface in SERIAL_INTERFACES:
        return "/dev/ttyACM0"
    return {"etas": "ETAS://USB/1234/CAN:1", "pcan": "PCAN_USBBUS1"}.get(interface, "0")


@pytest.fixture
def tripwire(monkeypatch, isolated_can_config):
    """No bus may be created: ``can.Bus`` and the network transports' constructors fail the test."""
    def no_bus(*args, **kwargs):
        pytest.fail(f"a bus was created: {args} {kwargs}")

    monkeypatch.setattr(can, "Bus", no_bus)
    for name in NETWORK_INTERFACES:           # every network transport's bus class, from python-can's registry
        module, cls = can.interfaces.BACKENDS[name]
        monkeypatch.setattr(getattr(importlib.import_module(module), cls), "__init__", no_bus)
    return isolated_can_config


@pytest.fixture
def fake_adapter(monkeypatch, isolated_can_config):
    """``can.Bus`` records its arguments and returns a virtual bus: an adapter that is "present"."""
    calls = []

    def bus(*, interface, channel, **kwargs):
        calls.append(dict(interface=interface, channel=channel, **kwargs))
        return VirtualBus(channel=f"fake-{interface}-{channel}")

    monkeypatch.setattr(can, "Bus", bus)
    return calls


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


# ---------------------------------------------------------------- which interfaces


def test_hardware_interfaces_are_python_cans_own_local_backends():
    assert {"pcan", "kvaser", "vector", "ixxat", "slcan", "gs_usb", "neovi", "nican", "cantact", "seeedstudio",
            "usb2can", "canalystii", "systec", "etas", "nixnet"} <= HARDWARE_INTERFACES
    assert HARDWARE_INTERFACES <= can.interfaces.VALID_INTERFACES
    # the network transports: python-can's two socket backends (socketcand and one other), none other
    assert len(NETWORK_INTERFACES) == 2 and "socketcand" in NETWORK_INTERFACES
    for name in NETWORK_INTERFACES:           # the module defining each one's bus class opens sockets
        module, cls = can.interfaces.BACKENDS[name]
        defining = getattr(importlib.import_module(module), cls).__module__
        assert "import socket" in inspect.getsource(importlib.import_module(defining)), name
    assert not HARDWARE_INTERFACES & (NETWORK_INTERFACES | {"virtual", "socketcan"})


@pytest.mark.parametrize("interface", sorted(HARDWARE_INTERFACES))
def test_every_hardware_interface_needs_the_opt_in(interface, tripwire):
    spec = f"{interface}:{_channel(interface)}"
    with pytest.raises(ConfigError, match=re.escape(f"CAN adapter {spec} (spec {spec!r}) refused") + ".*opt-in"):
        resolve_spec(spec)
    with pytest.raises(ConfigError, match="opt-in"):
        open_bus(spec)
    bs = resolve_spec(spec, policy=ALLOW)
    assert bs.hardware and (bs.interface, bs.channel) == (interface, _channel(interface))
    assert dict(bs.options) == {"bitrate": 1_000_000, "fd": True, "data_bitrate": 2_000_000}


def _child_policy() -> str:
    code = "from can_bus.factory import current_policy; print(current_policy())"
    return subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True,
                          timeout=60).stdout.strip()


def test_policy_is_scoped_off_by_default_and_reaches_child_processes(isolated_can_config, monkeypatch):
    assert current_policy() == HardwarePolicy() and not current_policy().allowed
    assert POLICY_ENV not in os.environ
    with hardware_policy(ALLOW) as p:
        assert current_policy() is p
        assert resolve_spec("pcan:PCAN_USBBUS1").hardware
        assert _child_policy() == repr(ALLOW)        # the HIL's firmware node process inherits it
    assert not current_policy().allowed and POLICY_ENV not in os.environ
    assert _child_policy() == repr(HardwarePolicy())
    with pytest.raises(ConfigError, match="expected a HardwarePolicy"):
        with hardware_policy(True):
            pass
    monkeypatch.setenv(POLICY_ENV, "nonsense")
    with pytest.raises(ConfigError, match=f"environment {POLICY_ENV} = 'nonsense': not a hardware policy"):
        current_policy()


# ---------------------------------------------------------------- network transports: every source


@pytest.mark.parametrize("spec, match", [
    (f"{NET}:{NET_CHANNEL}", f"'{NET}'.*network"),
    (f"{NET}:::1", f"'{NET}'.*network"),
    ("socketcand:can0", "'socketcand'.*network"),
    ("slcan:socket://127.0.0.1:2000", "URL"),
    ("slcan:rfc2217://127.0.0.1:2217", "URL"),
    ("serial:rfc2217://127.0.0.1:2217", "URL"),
    ("robotell:socket://127.0.0.1:2000@115200", "URL"),
    ("seeedstudio:loop://", "URL"),
    ("slcan:hwgrep://ACM", "URL"),
    ("slcan:ttyACM0", "serial device path"),
    ("kvaser:socket://127.0.0.1:1", "URL"),
    ("pcan:PCAN_LANBUS1", "PCAN-LAN"),
    ("pcan:pcan_lanbus16", "PCAN-LAN"),
    ("etas:ETAS://ETH/ES910:1234/CAN:1", "Ethernet"),
])
def test_network_specs_are_refused_even_with_the_opt_in(spec, match, tripwire):
    for policy in (HardwarePolicy(), ALLOW):
        with pytest.raises(ConfigError, match=match) as exc:
            open_bus(spec, policy=policy)
        assert "\n" not in str(exc.value)


@pytest.mark.parametrize("env", [
    {"CAN_INTERFACE": NET, "CAN_CHANNEL": NET_CHANNEL},
    {"CAN_INTERFACE": NET},
    {"CAN_INTERFACE": "socketcand", "CAN_CHANNEL": "can0"},
    {"CAN_CONFIG": json.dumps({"interface": NET, "channel": NET_CHANNEL})},
    {"CAN_CONFIG": json.dumps({"bustype": "socketcand", "channel": "can0", "host": "127.0.0.1"})},
    {"CAN_INTERFACE": "slcan", "CAN_CHANNEL": "socket://127.0.0.1:2000"},
    {"CAN_INTERFACE": "virtual", "CAN_CHANNEL": "x", "CAN_CONFIG": json.dumps({"host": "127.0.0.1"})},
])
def test_network_from_the_environment_is_refused(env, tripwire, monkeypatch):
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    for policy in (HardwarePolicy(), ALLOW):
        with pytest.raises(ConfigError, match="refused"):
            open_bus(None, policy=policy)
        with pytest.raises(ConfigError, match="refused"):      # also when merged into an adapter's options
            open_bus("pcan:PCAN_USBBUS1", policy=ALLOW)


@pytest.mark.parametrize("name", ["can.conf", ".canrc", ".can", "can.ini"])
@pytest.mark.parametrize("body", [f"interface = {NET}\nchannel = {NET_CHANNEL}\n",
                                  "bustype = socketcand\nchannel = can0\nhost = 127.0.0.1\n",
                                  "interface = slcan\nchannel = rfc2217://127.0.0.1:2217\n",
                                  "interface = pcan\nchannel = PCAN_LANBUS1\n"])
def test_network_from_python_can_files_is_refused(name, body, tripwire):
    (tripwire / name).write_text("[default]\n" + body)
    for policy in (HardwarePolicy(), ALLOW):
        with pytest.raises(ConfigError, match="refused"):
            open_bus("auto", policy=policy)


def test_network_from_can_rc_is_refused(tripwire, monkeypatch):
    monkeypatch.setattr(can, "rc", {"interface": NET, "channel": NET_CHANNEL})
    with pytest.raises(ConfigError, match=f"'{NET}' \\(can.rc\\) refused"):
        open_bus(None, policy=ALLOW)


@pytest.mark.parametrize("kwargs, match", [
    (dict(interface=NET), "keyword arguments"),
    (dict(bustype="socketcand"), "keyword arguments"),
    (dict(host="127.0.0.1"), "'host'"),
    (dict(port=29536), "'port'"),
    (dict(device_id=0x801), "'device_id'"),
])
def test_network_from_keyword_arguments_is_refused(kwargs, match, tripwire):
    for spec in ("virtual:x", "pcan:PCAN_USBBUS1"):
        with pytest.raises(ConfigError, match=match):
            open_bus(spec, policy=ALLOW, **kwargs)


def test_a_third_party_plugin_is_refused(tripwire, monkeypatch):
    monkeypatch.setitem(can.interfaces.BACKENDS, "remote", ("can_remote", "RemoteBus"))
    with pytest.raises(ConfigError, match="'remote'.*third-party python-can plugin \\(can_remote\\)"):
        open_bus("remote:ws://127.0.0.1:54701/", policy=ALLOW)


def test_the_project_config_key_is_a_strict_boolean(tmp_path):
    text = DEFAULT_CONFIG.read_text()
    for value, ok in (("true", True), ("false", True), ('"yes"', False), ("1", False)):
        f = tmp_path / "c.toml"
        f.write_text(re.sub(r"^\[can\].*$", f"[can]\nallow_hardware = {value}", text, count=1, flags=re.M))
        if ok:
            assert load_config(f).can.allow_hardware is (value == "true")
        else:
            with pytest.raises(ConfigError, match="can.allow_hardware"):
                load_config(f)
    assert load_config(DEFAULT_CONFIG).can.allow_hardware is False


# ---------------------------------------------------------------- options and opening


def test_options_follow_python_cans_precedence(fake_adapter, monkeypatch):
    policy = HardwarePolicy(allowed=True, defaults=BusOptions(bitrate=1_000_000, fd=True, data_bitrate=2_000_000))
    assert dict(resolve_spec("pcan:PCAN_USBBUS1", policy=policy).options)["bitrate"] == 1_000_000
    rc = os.path.expanduser("~/.canrc")
    with open(rc, "w") as f:
        f.write("[default]\nbitrate = 500000\ndata_bitrate = 4000000\n")
    assert dict(resolve_spec("pcan:PCAN_USBBUS1", policy=policy).options) == \
        {"bitrate": 500_000, "fd": True, "data_bitrate": 4_000_000}                 # file > defaults
    monkeypatch.setenv("CAN_BITRATE", "250000")
    assert dict(resolve_spec("pcan:PCAN_USBBUS1", policy=policy).options)["bitrate"] == 250_000    # env > file
    explicit = HardwarePolicy(allowed=True, options=BusOptions(bitrate=125_000), defaults=policy.defaults)
    with open_bus("kvaser:0", policy=explicit) as bus:                                # explicit > env
        assert bus in open_buses()
    call = fake_adapter[-1]
    assert call == dict(interface="kvaser", channel="0", ignore_config=True, receive_own_messages=False,
                        bitrate=125_000, fd=True, data_bitrate=4_000_000)
    classic = HardwarePolicy(allowed=True, defaults=BusOptions(bitrate=1_000_000, fd=False, data_bitrate=2_000_000))
    monkeypatch.delenv("CAN_BITRATE")
    assert "data_bitrate" not in dict(resolve_spec("vector:0", policy=classic).options)


@pytest.mark.parametrize("env, match", [("abc", "bitrate = 'abc'"), ("5000000", "bitrate = 5000000"),
                                        ("0", "bitrate = 0")])
def test_bad_bitrates_are_refused(env, match, tripwire, monkeypatch):
    monkeypatch.setenv("CAN_BITRATE", env)
    with pytest.raises(ConfigError, match=match):
        resolve_spec("pcan:PCAN_USBBUS1", policy=ALLOW)


@pytest.mark.parametrize("exc", [can.CanInterfaceNotImplementedError("no PCANBasic library"),
                                 can.CanInitializationError("no device"), OSError("pcanbasic library not found."),
                                 NameError("name 'canGetNumberOfChannels' is not defined")])
def test_a_missing_adapter_or_driver_is_a_bus_error(exc, monkeypatch, isolated_can_config):
    def bus(**kwargs):
        raise exc

    monkeypatch.setattr(can, "Bus", bus)
    with pytest.raises(BusError, match=f"CAN bus pcan:PCAN_USBBUS1 \\(spec\\): cannot open \\({type(exc).__name__}"):
        open_bus("pcan:PCAN_USBBUS1", policy=ALLOW)
    assert open_buses() == ()


def test_real_socketcan_adapters_need_the_opt_in(tmp_path, tripwire):
    net = tmp_path / "net"
    for name, device in (("can0", True), ("slcan0", False), ("vcan0", False), ("vcan1", True)):
        (net / name).mkdir(parents=True)
        if device:
            (net / name / "device").mkdir()
    assert [is_real_socketcan(n, net) for n in ("can0", "slcan0", "vcan0", "vcan1", "can7")] == \
        [True, True, False, True, False]
    for name in ("can0", "slcan0", "vcan1"):
        with pytest.raises(ConfigError, match=f"SocketCAN adapter socketcan:{name} .*opt-in"):
            resolve_spec(f"socketcan:{name}", sysfs=net)
        bs = resolve_spec(f"socketcan:{name}", sysfs=net, policy=ALLOW)
        assert bs.hardware and bs.options == ()           # bitrates of SocketCAN: `ip link`, not python-can
    assert not resolve_spec("socketcan:vcan0", sysfs=net).hardware
    assert not resolve_spec("socketcan:can7", sysfs=net).hardware    # absent: opening fails (exit 5), nothing sent


def test_spec_for_follows_python_cans_configuration(isolated_can_config, monkeypatch):
    assert spec_for("pcan", "PCAN_USBBUS1") == "pcan:PCAN_USBBUS1"
    with pytest.raises(ConfigError, match="'pcan' without a channel: give -c"):
        spec_for("pcan", None)
    with pytest.raises(ConfigError, match="without an interface: give -i"):
        spec_for(None, "0")
    monkeypatch.setenv("CAN_INTERFACE", "kvaser")
    monkeypatch.setenv("CAN_CHANNEL", "1")
    assert spec_for("kvaser", None) == "kvaser:1"
    assert spec_for(None, "0") == "kvaser:0"
    with pytest.raises(ConfigError, match="'pcan' without a channel"):
        spec_for("pcan", None)           # CAN_CHANNEL belongs to CAN_INTERFACE's adapter, not to -i pcan


# ---------------------------------------------------------------- the command line


def test_cli_hardware_without_the_opt_in_exits_2(tmp_path, capsys, tripwire):
    for args in (["--bus", "pcan:PCAN_USBBUS1"], ["-i", "pcan", "-c", "PCAN_USBBUS1"], ["-i", "kvaser", "-c", "0"]):
        rc = main(["hil", "--gain", GAIN, "--duration", "0.1", "--runs-dir", str(tmp_path / "runs"), *args])
        err = _one_line_error(capsys)
        assert rc == 2 and "refused" in err and "--allow-hardware" in err, err
    rc = main(["demo", "--bus", "pcan:PCAN_USBBUS1", "--build-dir", str(tmp_path / "build")])
    assert rc == 2 and "--allow-hardware" in _one_line_error(capsys)
    rc = main(["report", "--bus", "kvaser:0", "--out", str(tmp_path / "reports")])
    assert rc == 2 and "--allow-hardware" in _one_line_error(capsys)
    assert not any(tmp_path.iterdir())


def _allowing_config(tmp_path):
    f = tmp_path / "allow.toml"
    f.write_text(re.sub(r"^\[can\].*$", "[can]\nallow_hardware = true", DEFAULT_CONFIG.read_text(), count=1,
                        flags=re.M))
    return f


def test_cli_hardware_with_the_opt_in_and_no_adapter_exits_5(tmp_path, capsys, monkeypatch, isolated_can_config):
    def no_driver(**kwargs):
        raise can.CanInterfaceNotImplementedError("Cannot load PCANBasic library")

    monkeypatch.setattr(can, "Bus", no_driver)
    runs = tmp_path / "runs"
    for args in (["--bus", "pcan:PCAN_USBBUS1", "--allow-hardware"],
                 ["-i", "pcan", "-c", "PCAN_USBBUS1", "-b", "500000", "--allow-hardware"],
                 ["--bus", "pcan:PCAN_USBBUS1", "--config", str(_allowing_config(tmp_path))]):
        rc = main(["hil", "--gain", GAIN, "--duration", "0.1", "--runs-dir", str(runs), *args])
        err = _one_line_error(capsys)
        assert rc == 5 and "BusError: CAN bus pcan:PCAN_USBBUS1" in err and "PCANBasic" in err, err
    assert not runs.exists()


def test_cli_network_is_refused_from_every_source(tmp_path, capsys, monkeypatch, tripwire):
    cases = [(["--bus", f"{NET}:{NET_CHANNEL}", "--allow-hardware"], {}, None),
             (["-i", NET, "-c", NET_CHANNEL, "--allow-hardware"], {}, None),
             (["-i", "socketcand", "-c", "can0", "--allow-hardware"], {}, None),
             (["-i", "slcan", "-c", "socket://127.0.0.1:2000", "--allow-hardware"], {}, None),
             (["--bus", "auto", "--allow-hardware"], {"CAN_INTERFACE": NET}, None),
             (["--bus", "auto"], {"CAN_CONFIG": '{"interface": "socketcand", "channel": "can0"}'}, None),
             (["--bus", "auto", "--allow-hardware"], {}, f"interface = {NET}\nchannel = {NET_CHANNEL}\n"),
             (["-i", "pcan", "-c", "PCAN_USBBUS1", "--allow-hardware"], {"CAN_CONFIG": '{"host": "127.0.0.1"}'}, None)]
    for args, env, canrc in cases:
        with monkeypatch.context() as m:
            for k, v in env.items():
                m.setenv(k, v)
            rc_file = tripwire / ".canrc"
            if canrc:
                rc_file.write_text("[default]\n" + canrc)
            rc = main(["hil", "--gain", GAIN, "--duration", "0.1", "--runs-dir", str(tmp_path / "runs"), *args])
            err = _one_line_error(capsys)
            assert rc == 2 and "refused" in err, (args, err)
            rc_file.unlink(missing_ok=True)
    assert not (tmp_path / "runs").exists()


def test_cli_bus_which(capsys, monkeypatch, isolated_can_config, no_vcan_sysfs):
    monkeypatch.setenv("CAN_INTERFACE", NET)
    assert main(["bus", "which"]) == 2 and f"'{NET}'" in _one_line_error(capsys)
    assert main(["bus", "which", "--allow-hardware"]) == 2
    capsys.readouterr()
    monkeypatch.delenv("CAN_INTERFACE")
    assert main(["bus", "which", "pcan:PCAN_USBBUS1"]) == 2 and "opt-in" in _one_line_error(capsys)
    assert main(["bus", "which", "-i", "pcan", "-c", "PCAN_USBBUS1", "-b", "500000", "--allow-hardware"]) == 0
    assert capsys.readouterr().out == ("pcan:PCAN_USBBUS1 (spec; hardware adapter, allowed: bitrate=500000, "
                                       "data_bitrate=2000000, fd=True)\n")
    assert main(["bus", "which", "virtual:x", "-i", "pcan", "-c", "PCAN_USBBUS1"]) == 2
    assert "give one of the two" in _one_line_error(capsys)


def test_cli_adapter_present_is_probed_and_closed(fake_adapter, capsys):
    """With the adapter present, a command's session opens and closes it once (no frame) before the command
    runs, under the policy of its options; ``bus which`` never opens it."""
    assert main(["bus", "which", "gs_usb:0", "--allow-hardware"]) == 0
    assert fake_adapter == []
    assert "gs_usb:0 (spec; hardware adapter" in capsys.readouterr().out
    p = argparse.ArgumentParser()
    p.add_argument("--config", default=None)
    add_bus_options(p, default="virtual")
    args = p.parse_args(["-i", "gs_usb", "-c", "0", "--fd", "--data-bitrate", "5000000", "--allow-hardware"])
    args.command = "hil"
    with bus_session(args):
        assert args.bus == "gs_usb:0" and current_policy().allowed
        assert open_buses() == ()
    assert not current_policy().allowed
    assert fake_adapter == [dict(interface="gs_usb", channel="0", ignore_config=True, receive_own_messages=False,
                                 bitrate=1_000_000, fd=True, data_bitrate=5_000_000)]


# ---------------------------------------------------------------- the HIL on a real adapter


def test_hil_on_a_real_adapter_leaves_the_firmware_to_the_ecu(fake_adapter, tmp_path):
    """On a real bus the firmware is the ECU connected to it: the runner's default placement is ``external``
    (nothing here sends ActuatorCmd), an emulated firmware there is refused in one line, and ``external`` is
    refused on the in-process virtual bus; with no ECU answering, the run stops with a bus timeout (exit 5)."""
    from hil.runner import run_scenario
    from hil.scenario import Scenario
    from suspension_core.errors import BusTimeoutError

    sc = Scenario(controller=str(Path(__file__).parent / "data" / "gain_pang2019_I.json"), road="bump", duration=0.01,
                  label="I")
    with hardware_policy(ALLOW):
        for place in ("process", "inprocess"):
            with pytest.raises(ConfigError, match=rf"firmware = '{place}' over the adapter 'gs_usb:0'.*ECU") as ei:
                run_scenario(sc, bus="gs_usb:0", firmware=place, runs_dir=tmp_path / "r")
            assert "\n" not in str(ei.value)
        with pytest.raises(BusTimeoutError):
            run_scenario(sc, bus="gs_usb:0", runs_dir=tmp_path / "r")             # external: no ECU here answers
    assert fake_adapter and all(c["interface"] == "gs_usb" for c in fake_adapter)
    with pytest.raises(ConfigError, match="firmware = 'external' over 'virtual'"):
        run_scenario(sc, bus="virtual", firmware="external", runs_dir=tmp_path / "r")
    assert not (tmp_path / "r").exists() or not any((tmp_path / "r").iterdir())
