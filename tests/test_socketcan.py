"""Real SocketCAN: two separate processes exchange frames over vcan0.

Process A (this pytest process) sends sequenced frames; process B (a child
Python process started with ``subprocess``) echoes each one back on another
identifier.  A checks that every echo arrives, in order and unchanged, and
measures the round trip.

These tests need a ``vcan0`` interface, which the host kernels of the dev
machines and CI lack; run them through the UML runner::

    scripts/uml-run --fd -- python -m pytest -m socketcan tests/test_socketcan.py
"""

from __future__ import annotations

import os
import statistics
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

can = pytest.importorskip("can")

IFACE = os.environ.get("SOCKETCAN_IFACE", "vcan0")
SYS_NET = Path("/sys/class/net") / IFACE
ARPHRD_CAN = 280
ECHO_OFFSET = 0x1  # B answers on id + 1
STOP_ID = 0x7FF
DBC_PATH = Path(__file__).resolve().parent.parent / "can_bus" / "suspension.dbc"


def _iface_state() -> tuple[bool, str]:
    if not SYS_NET.exists():
        return False, f"{IFACE} not present: run through scripts/uml-run"
    if int((SYS_NET / "type").read_text()) != ARPHRD_CAN:
        return False, f"{IFACE} is not a CAN interface (type {(SYS_NET / 'type').read_text().strip()}, expected 280)"
    if not int((SYS_NET / "flags").read_text(), 16) & 0x1:
        return False, f"{IFACE} is down: scripts/vcan-up {IFACE}"
    return True, ""


_OK, _REASON = _iface_state()
pytestmark = [pytest.mark.socketcan, pytest.mark.skipif(not _OK, reason=_REASON or "n/a")]


def _mtu() -> int:
    return int((SYS_NET / "mtu").read_text())


# Process B: echo every frame back on id + 1 until STOP_ID arrives.
ECHO_SCRIPT = r"""
import sys, can
iface, fd, offset, stop = sys.argv[1], sys.argv[2] == "1", int(sys.argv[3]), int(sys.argv[4])
bus = can.Bus(interface="socketcan", channel=iface, fd=fd, receive_own_messages=False)
print("READY", flush=True)
n = 0
try:
    while True:
        msg = bus.recv(timeout=30.0)
        if msg is None:
            sys.exit("echo: no frame for 30 s")
        if msg.arbitration_id == stop:
            break
        bus.send(can.Message(arbitration_id=msg.arbitration_id + offset, data=msg.data,
                             is_extended_id=msg.is_extended_id, is_fd=msg.is_fd,
                             bitrate_switch=msg.bitrate_switch))
        n += 1
finally:
    bus.shutdown()
print("ECHOED", n, flush=True)
"""


class Echo:
    """Process B: a separate Python process echoing frames over SocketCAN."""

    def __init__(self, fd: bool, script: str = ECHO_SCRIPT, extra: tuple[str, ...] = ()) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-c", script, IFACE, "1" if fd else "0", str(ECHO_OFFSET), str(STOP_ID), *extra],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        line = self.proc.stdout.readline()
        if line.strip() != "READY":
            self.proc.kill()
            _, err = self.proc.communicate()
            raise AssertionError(f"echo process did not start: {line!r} {err}")

    def stop(self, bus: can.BusABC) -> str:
        bus.send(can.Message(arbitration_id=STOP_ID, data=b"", is_extended_id=False))
        out, err = self.proc.communicate(timeout=30)
        assert self.proc.returncode == 0, f"echo process exited {self.proc.returncode}: {err}"
        return out

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate()


def _recv(bus: can.BusABC, timeout: float = 2.0) -> can.Message:
    msg = bus.recv(timeout=timeout)
    assert msg is not None, f"no frame on {IFACE} within {timeout} s"
    return msg


def _report(label: str, rtts: list[float]) -> None:
    rtts_us = sorted(r * 1e6 for r in rtts)
    p99 = rtts_us[min(len(rtts_us) - 1, int(0.99 * len(rtts_us)))]
    sys.stderr.write(
        f"\n{label}: n={len(rtts_us)} round trip median {statistics.median(rtts_us):.0f} us, "
        f"p99 {p99:.0f} us, max {rtts_us[-1]:.0f} us\n"
    )


def test_raw_frames_round_trip_in_order() -> None:
    """Classic frames with a sequence number: ping-pong for RTT, then a burst in order."""
    n_ping, n_burst, window, base = 200, 500, 50, 0x123
    bus = can.Bus(interface="socketcan", channel=IFACE, fd=False)
    bus.set_filters([{"can_id": base + ECHO_OFFSET, "can_mask": 0x7FF, "extended": False}])
    echo = Echo(fd=False)
    try:
        rtts = []
        for seq in range(n_ping):
            data = struct.pack(">I", seq) + bytes([seq & 0xFF, 0xA5, 0x5A, 0xFF - (seq & 0xFF)])
            t0 = time.perf_counter()
            bus.send(can.Message(arbitration_id=base, data=data, is_extended_id=False))
            msg = _recv(bus)
            rtts.append(time.perf_counter() - t0)
            assert msg.arbitration_id == base + ECHO_OFFSET
            assert bytes(msg.data) == data, f"frame {seq}: sent {data.hex()}, echoed {bytes(msg.data).hex()}"
        _report("classic ping-pong", rtts)
        assert statistics.median(rtts) < 0.05, f"median round trip {statistics.median(rtts):.4f} s, expected < 50 ms"

        # Bursts: windows of frames sent back to back; the echoes must come back complete and
        # in order.  A window stays well below the ~250 frames a default socket receive
        # buffer (rmem_default) holds, which a slower reader would otherwise overflow.
        got = []
        for start in range(n_ping, n_ping + n_burst, window):
            for seq in range(start, start + window):
                bus.send(can.Message(arbitration_id=base, data=struct.pack(">I", seq), is_extended_id=False))
            for _ in range(window):
                msg = bus.recv(timeout=2.0)
                if msg is None:
                    break
                got.append(struct.unpack(">I", bytes(msg.data))[0])
        want = list(range(n_ping, n_ping + n_burst))
        missing = sorted(set(want) - set(got))
        assert got == want, f"burst: {len(got)}/{n_burst} echoes, missing {missing[:10]}, first {got[:5]}"
        out = echo.stop(bus)
        assert out.split() == ["ECHOED", str(n_ping + n_burst)]
    finally:
        echo.kill()
        bus.shutdown()


@pytest.mark.skipif(_OK and _mtu() != 72, reason=f"{IFACE} mtu is not 72 (classic CAN only): "
                    f"run scripts/uml-run --fd for the CAN FD test")
def test_fd_frames_round_trip() -> None:
    """CAN FD frames (64 bytes, bit-rate switch) survive the round trip."""
    base, n = 0x321, 100
    bus = can.Bus(interface="socketcan", channel=IFACE, fd=True)
    bus.set_filters([{"can_id": base + ECHO_OFFSET, "can_mask": 0x7FF, "extended": False}])
    echo = Echo(fd=True)
    try:
        rtts = []
        for seq in range(n):
            data = struct.pack(">I", seq) + bytes((seq + i) & 0xFF for i in range(60))
            t0 = time.perf_counter()
            bus.send(can.Message(arbitration_id=base, data=data, is_extended_id=False, is_fd=True,
                                 bitrate_switch=True))
            msg = _recv(bus)
            rtts.append(time.perf_counter() - t0)
            assert msg.is_fd and msg.bitrate_switch, f"frame {seq}: echo lost the FD/BRS flags"
            assert bytes(msg.data) == data, f"frame {seq}: FD payload changed"
        _report("CAN FD ping-pong (64 B)", rtts)
        assert echo.stop(bus).split() == ["ECHOED", str(n)]
    finally:
        echo.kill()
        bus.shutdown()


# Process B as the controller: decode the project's PlantSensors frames (E2E-checked with a
# monitor) and answer each with an encoded ActuatorCmd derived from it.
CONTROLLER_SCRIPT = r"""
import sys, time, can
from can_bus.codec import Codec
from can_bus.e2e import PROFILES, E2EMonitor
from can_bus.frames import ActuatorCmd, CtrlMode
iface, stop = sys.argv[1], int(sys.argv[4])
codec = Codec()
monitor = E2EMonitor(PROFILES["PlantSensors"], timeout_s=30.0)
sensors_id = codec.db.get_message_by_name("PlantSensors").frame_id
bus = can.Bus(interface="socketcan", channel=iface, fd=True)
bus.set_filters([{"can_id": sensors_id, "can_mask": 0x7FF, "extended": False},
                 {"can_id": stop, "can_mask": 0x7FF, "extended": False}])
print("READY", flush=True)
n = 0
try:
    while True:
        msg = bus.recv(timeout=30.0)
        if msg is None:
            sys.exit("controller: no frame for 30 s")
        if msg.arbitration_id == stop:
            break
        d = codec.decode(msg, monitor=monitor, now=time.time())
        if not d.valid:
            sys.exit(f"controller: frame {n} refused by E2E: {d.e2e}")
        x = d.value
        bus.send(codec.encode(ActuatorCmd(uf=round(x.susp_defl_f * 1e4, 1), ur=(x.sample_step % 30000 - 15000) / 10,
                                          mode=CtrlMode.ACTIVE)))
        n += 1
finally:
    bus.shutdown()
c = monitor.counters
print("ECHOED", n, c.valid, c.crc_errors, c.counter_jumps, c.lost_frames, flush=True)
"""


@pytest.mark.skipif(_OK and _mtu() != 72, reason=f"{IFACE} mtu is not 72 and the project's PlantSensors frame is "
                    f"CAN FD (48 bytes): run scripts/uml-run --fd")
def test_project_frames_plant_controller_exchange() -> None:
    """The project's encoded frames (codec + E2E) between a plant and a controller process."""
    codec_mod = pytest.importorskip("can_bus.codec")
    e2e = pytest.importorskip("can_bus.e2e")
    frames = pytest.importorskip("can_bus.frames")
    codec = codec_mod.Codec()
    monitor = e2e.E2EMonitor(e2e.PROFILES["ActuatorCmd"], timeout_s=30.0)
    cmd_id = codec.db.get_message_by_name("ActuatorCmd").frame_id
    n = 200
    bus = can.Bus(interface="socketcan", channel=IFACE, fd=True)
    bus.set_filters([{"can_id": cmd_id, "can_mask": 0x7FF, "extended": False}])
    controller = Echo(fd=True, script=CONTROLLER_SCRIPT)
    try:
        rtts = []
        for step in range(n):
            x = frames.PlantSensors.from_states(
                [step * 1e-5, -step * 1e-5, 0.01, -0.02, 0.001, 0.002, 0.3, -0.3], road_vel_f=0.5, sample_step=step)
            out = codec.encode(x)
            assert out.is_fd and len(out.data) == 48
            t0 = time.perf_counter()
            bus.send(out)
            reply = _recv(bus)
            rtts.append(time.perf_counter() - t0)
            d = codec.decode(reply, monitor=monitor, now=time.time())
            assert d.name == "ActuatorCmd" and d.valid, f"step {step}: reply refused: {d.e2e}"
            assert d.value.uf == pytest.approx(round(step * 0.1, 1), abs=0.051), f"step {step}: uf {d.value.uf}"
            assert d.value.ur == pytest.approx((step - 15000) / 10, abs=0.051), f"step {step}: ur {d.value.ur}"
            assert d.value.mode == frames.CtrlMode.ACTIVE
        _report("project frames PlantSensors -> ActuatorCmd", rtts)
        c = monitor.counters
        assert (c.valid, c.crc_errors, c.counter_jumps, c.lost_frames) == (n, 0, 0, 0), c
        assert controller.stop(bus).split() == ["ECHOED", str(n), str(n), "0", "0", "0"]
    finally:
        controller.kill()
        bus.shutdown()
