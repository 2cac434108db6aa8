"""The bus factory: spec parsing, automatic choice, allow-list of interfaces, virtual exchange, leaks."""

from __future__ import annotations

import logging

import pytest
from conftest_can import bus_guard, isolated_can_config, no_vcan_sysfs  # noqa: F401 - fixtures

from can_bus import factory
from can_bus.codec import Codec
from can_bus.e2e import PROFILES, E2EMonitor
from can_bus.factory import ACCEPTED_FORMS, BusSpec, interface_up, open_bus, open_buses, resolve_spec
from can_bus.frames import PlantSensors
from suspension_core.errors import BusError, ConfigError

pytest_plugins = ["pytester"]


def test_parse_specs():
    assert resolve_spec("socketcan:vcan0") == BusSpec("socketcan", "vcan0", "spec")
    assert resolve_spec("socketcan:can1") == BusSpec("socketcan", "can1", "spec")
    assert resolve_spec("virtual:hil-7") == BusSpec("virtual", "hil-7", "spec")
    assert str(resolve_spec("virtual:x")) == "virtual:x"


@pytest.mark.parametrize("spec", ["vcan0", "socketcan:", "socketcan:this-name-is-far-too-long", "virtual:",
                                  "nonsense:x", "socketcan:vcan 0", ":x", "udp:thing", "PCAN:PCAN_USBBUS1"])
def test_bad_specs_give_one_line_naming_value_and_forms(spec):
    with pytest.raises(ConfigError) as exc:
        resolve_spec(spec)
    msg = str(exc.value)
    assert repr(spec) in msg and ACCEPTED_FORMS in msg and "\n" not in msg


@pytest.mark.parametrize("spec", ["remote:x", "udp:thing"])
def test_unknown_transport_in_a_spec_is_a_user_error(spec):
    with pytest.raises(ConfigError, match="unknown kind"):
        open_bus(spec)


@pytest.mark.parametrize("spec", ["pcan:PCAN_USBBUS1", "kvaser:0"])
def test_hardware_in_a_spec_needs_the_opt_in(spec):
    """(tests/test_can_hardware.py covers the opt-in, the options and the network refusals in full.)"""
    with pytest.raises(ConfigError, match=f"CAN adapter {spec} .*refused.*opt-in"):
        open_bus(spec)


def test_other_interface_from_python_can_config_refused(isolated_can_config, monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "remote")
    monkeypatch.setenv("CAN_CHANNEL", "somegroup")
    with pytest.raises(ConfigError, match="'remote'.*unknown"):
        resolve_spec(None)
    with pytest.raises(ConfigError, match="refused"):
        open_bus("virtual:x", interface="kvaser")


def test_hardware_interface_in_config_file_needs_the_opt_in(isolated_can_config):
    (isolated_can_config / "can.conf").write_text("[default]\ninterface = slcan\nchannel = /dev/ttyX\n")
    with pytest.raises(ConfigError, match="slcan:/dev/ttyX .*python-can configuration.*refused.*opt-in"):
        resolve_spec(None)


def test_socketcan_from_python_can_config_is_allowed(isolated_can_config, monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    monkeypatch.setenv("CAN_CHANNEL", "vcan7")
    bs = resolve_spec(None)
    assert (bs.interface, bs.channel, bs.source) == ("socketcan", "vcan7", "python-can config")


def test_auto_picks_virtual_without_vcan0(isolated_can_config, no_vcan_sysfs, caplog):
    assert not interface_up("vcan0", no_vcan_sysfs)
    with caplog.at_level(logging.INFO, logger="can_bus.factory"):
        with open_bus(None, sysfs=no_vcan_sysfs) as bus:
            assert bus.__class__.__name__ == "VirtualBus"
            assert bus.channel_info.endswith("suspension") or "suspension" in str(bus.channel_info)
    assert any("virtual:suspension" in r.getMessage() and "fallback" in r.getMessage() for r in caplog.records)


def test_this_machine_has_no_vcan0_so_auto_is_virtual(isolated_can_config):
    if interface_up("vcan0"):
        pytest.skip("vcan0 is up here; covered by test_auto_prefers_vcan0_when_up")
    assert resolve_spec(None).interface == "virtual"


def test_auto_prefers_vcan0_when_up(isolated_can_config, tmp_path):
    net = tmp_path / "net" / "vcan0"
    net.mkdir(parents=True)
    (net / "flags").write_text("0xc1\n")                 # IFF_UP | IFF_NOARP | IFF_RUNNING
    (net / "operstate").write_text("unknown\n")
    assert resolve_spec(None, sysfs=tmp_path / "net") == BusSpec("socketcan", "vcan0", "vcan0 up")
    (net / "flags").write_text("0xc0\n")                 # down
    assert resolve_spec(None, sysfs=tmp_path / "net").interface == "virtual"


def test_auto_uses_python_can_environment(isolated_can_config, no_vcan_sysfs, monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    assert resolve_spec(None, sysfs=no_vcan_sysfs) == BusSpec("virtual", "from-env", "python-can config")


def test_auto_uses_can_rc(isolated_can_config, no_vcan_sysfs, monkeypatch):
    import can
    monkeypatch.setattr(can, "rc", {"interface": "virtual", "channel": "from-rc"})
    bs = resolve_spec("auto", sysfs=no_vcan_sysfs)
    assert (bs.interface, bs.channel, bs.source) == ("virtual", "from-rc", "python-can config")
    with open_bus(sysfs=no_vcan_sysfs) as bus:
        assert "from-rc" in str(bus.channel_info)


def test_python_can_config_without_channel_or_unknown_interface(isolated_can_config, monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    with pytest.raises(ConfigError, match="without a channel"):
        resolve_spec(None)
    monkeypatch.setenv("CAN_INTERFACE", "nonsense")
    monkeypatch.setenv("CAN_CHANNEL", "x")
    with pytest.raises(ConfigError, match="nonsense"):
        resolve_spec(None)


def test_socketcan_missing_interface_is_a_bus_error():
    if interface_up("vcan9"):
        pytest.skip("vcan9 exists here")
    with pytest.raises(BusError, match="socketcan:vcan9"):
        open_bus("socketcan:vcan9")
    assert open_buses() == ()


def test_two_virtual_buses_exchange_an_encoded_frame():
    tx_codec, rx_codec = Codec(), Codec()
    mon = E2EMonitor(PROFILES["PlantSensors"], timeout_s=0.5)
    sent = PlantSensors.from_states([0.05, -0.03, 0.4, -0.2, 0.004, -0.002, 1.1, -0.9], 0.785, 42)
    with open_bus("virtual:exchange-test") as a, open_bus("virtual:exchange-test") as b:
        assert len(open_buses()) >= 2
        a.send(tx_codec.encode(sent))
        msg = b.recv(timeout=1.0)
        assert msg is not None and msg.is_fd and len(msg.data) == 48
        got = rx_codec.decode(msg, mon)
        assert got.valid and got.value.sample_step == 42
        assert all(abs(x - y) <= 1e-8 for x, y in zip(got.value.states, sent.states))
        assert a.recv(timeout=0.0) is None            # no own echo by default
    assert a not in open_buses() and b not in open_buses()


def test_leaked_bus_is_detected():
    """The guard sees a bus left open (here it is closed by hand so this test passes)."""
    bus = open_bus("virtual:leak-test")
    assert bus in open_buses()
    bus.shutdown()
    assert bus not in open_buses()


def test_guard_fails_a_test_that_leaks(pytester):
    pytester.makeconftest("")
    import pathlib
    pytester.syspathinsert(pathlib.Path(__file__).parent)
    pytester.makepyfile(test_leak="""
from conftest_can import bus_guard  # noqa: F401
from can_bus.factory import open_bus

def test_leaks():
    open_bus("virtual:leaky")
""")
    result = pytester.runpytest_inprocess("-q", "-p", "no:cacheprovider")
    result.assert_outcomes(passed=1, errors=1)
    result.stdout.fnmatch_lines(["*1 CAN bus(es) left open*"])
    assert factory.open_buses() == ()


@pytest.mark.socketcan
def test_vcan0_exchanges_an_fd_frame():
    """Over a real SocketCAN vcan0 (CI runs it inside user-mode Linux via scripts/uml-run)."""
    if not interface_up("vcan0"):
        pytest.skip("needs a SocketCAN vcan0 that is up (run through scripts/uml-run)")
    codec = Codec()
    sent = PlantSensors.from_states([0.01] * 8, -0.5, 9)
    with open_bus("socketcan:vcan0") as a, open_bus("socketcan:vcan0") as b:
        a.send(codec.encode(sent))
        msg = b.recv(timeout=1.0)
        assert msg is not None and msg.is_fd and len(msg.data) == 48
        got = Codec().decode(msg)
        assert got.valid and got.value.sample_step == 9
