"""The compiled firmware node (:mod:`hil.fastnode`) on a machine without vcan0: its refusals and errors.

The split runs themselves (the node process over vcan0 against the compiled plant) are in
tests/test_hil_vcan.py, which tests/test_hil_modes.py runs inside user-mode Linux.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import can
import pytest

from hil.fastnode import CompiledFirmwareProcess, main, serve_compiled, socket_fd
from hil.firmware_node import load_firmware
from suspension_core.errors import ConfigError

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def node_args(design_file):
    return ["--design", str(design_file()), "--steps", "5"]


def test_a_virtual_bus_has_no_socket_for_the_c_loop(design_file):
    fw = load_firmware(design_file(), "c")
    with can.Bus(interface="virtual", channel="fastnode-test") as bus:
        with pytest.raises(ConfigError, match="not a SocketCAN bus") as e:
            socket_fd(bus, 1.0)
        with pytest.raises(ConfigError, match="not a SocketCAN bus"):
            serve_compiled(fw, bus, 3)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("extra, match", [
    (["--bus", "virtual:x"], "--bus 'virtual:x': expected socketcan:<if>"),
    (["--bus", "socketcan:vcan0", "--steps", "-1"], "--steps -1: expected >= 0"),
    (["--bus", "socketcan:vcan0", "--timeout", "0"], "--timeout 0.0: expected > 0 s"),
])
def test_node_refuses_bad_arguments_with_one_line(tmp_path, node_args, extra, match):
    status = tmp_path / "fw.json"
    proc = subprocess.run([sys.executable, "-m", "hil.fastnode", *node_args, "--status", str(status), *extra],
                          capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL, cwd=ROOT)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and match in proc.stderr and "Traceback" not in proc.stderr


def test_node_without_the_interface_fails_cleanly(tmp_path, node_args):
    """No such interface: exit 2 with one line, and the status written (nothing served)."""
    status = tmp_path / "fw.json"
    rc = main([*node_args, "--bus", "socketcan:nosuchcan0", "--status", str(status)])
    assert rc == 2
    assert json.loads(status.read_text())["status"]["ticks"] == 0


def test_process_command_line(tmp_path):
    p = CompiledFirmwareProcess(tmp_path / "fixedpoint.json", "socketcan:vcan0", 10, tmp_path, 0.5)
    assert p.argv[1:3] == ["-m", "hil.fastnode"] and p.argv[6] == "socketcan:vcan0"
    assert p.argv[p.argv.index("--steps") + 1] == "10" and p.argv[p.argv.index("--timeout") + 1] == "0.5"
