"""Fixtures shared by the CAN tests (imported explicitly by tests/test_can_*.py).

``bus_guard`` (autouse where imported) fails a test that leaves a bus opened by
:func:`can_bus.factory.open_bus` open, and shuts the leaked buses down so later tests are unaffected.
``isolated_can_config`` removes every source of python-can configuration (environment, ``can.rc``,
config files): ``HOME`` is a temporary folder and python-can's file list is ``<tmp>/can.conf`` and the
user files under that HOME (``~/can.conf``, ``~/.can``, ``~/.canrc``) plus ``<tmp>/can.ini`` (the Windows
file), so the automatic bus choice is deterministic and a test may write any of them.
"""

from __future__ import annotations

import can
import pytest

from can_bus import factory

__all__ = ["bus_guard", "isolated_can_config", "no_vcan_sysfs"]


@pytest.fixture(autouse=True)
def bus_guard():
    before = set(map(id, factory.open_buses()))
    yield
    leaked = [b for b in factory.open_buses() if id(b) not in before]
    for b in leaked:
        b.shutdown()
    if leaked:
        pytest.fail(f"{len(leaked)} CAN bus(es) left open: {', '.join(b.channel_info for b in leaked)}")


@pytest.fixture
def isolated_can_config(monkeypatch, tmp_path):
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG", factory.POLICY_ENV):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setattr(can, "rc", {})
    monkeypatch.setattr(can.util, "CONFIG_FILES", [str(tmp_path / "can.conf"), "~/can.conf", "~/.can", "~/.canrc",
                                                   str(tmp_path / "can.ini")])
    return tmp_path


@pytest.fixture
def no_vcan_sysfs(tmp_path):
    """An empty stand-in for /sys/class/net (no vcan0)."""
    d = tmp_path / "sysnet"
    d.mkdir()
    return d
