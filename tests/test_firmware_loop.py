"""The firmware loop: frames in and out, E2E, the mode rules (timeout, E2E errors, out of range,
recovery), the C and the replica under the same frame sequence, and the real-time run over a bus."""

from __future__ import annotations

from pathlib import Path

import can
import numpy as np
import pytest

from can_bus.codec import Codec
from can_bus.e2e import E2EMonitor
from can_bus.factory import open_bus, open_buses
from can_bus.frames import CtrlMode
from codegen.fixedpoint import design_from_artifact
from codegen.fxstep import ramp_to_zero
from codegen.sizing import SENSOR_SIGNALS
from firmware_model import loop as L
from firmware_model.c_core import CCore
from firmware_model.loop import FaultReason, FirmwareLoop, LoopRules
from firmware_model.replica import Replica
from suspension_core.config import load_config
from synthesis.artifact import read_gain

DATA = Path(__file__).parent / "data"
TS = 1e-3


@pytest.fixture(scope="module")
def design():
    cfg = load_config()
    return design_from_artifact(read_gain(DATA / "gain_pang2019_I.json"), cfg.controller.Ts, cfg.vehicle.preview_delay,
                                cfg.design.umax)


class Plant:
    """Plant-side frame source: a codec of its own (its own E2E counters) and a monitor for the commands."""

    def __init__(self, seed: int = 0) -> None:
        self.codec = Codec()
        self.rng = np.random.default_rng(seed)
        self.step = 0
        self.cmd_monitor = E2EMonitor(self.codec.profiles["ActuatorCmd"], timeout_s=1.0)

    def raw(self) -> dict[str, int]:
        env = np.array([0.05, 0.05, 1, 1, 0.01, 0.01, 1, 1, 1]) / np.array([1e-9, 1e-9, 1e-8, 1e-8, 1e-9, 1e-9,
                                                                             1e-8, 1e-8, 1e-8])
        v = np.rint(self.rng.uniform(-1, 1, 9) * env).astype(int)
        return dict(zip(SENSOR_SIGNALS, (int(x) for x in v)))

    def frame(self, raw: dict[str, int] | None = None, counter: int | None = None) -> can.Message:
        raw = dict(self.raw() if raw is None else raw)
        raw["SampleStep"] = self.step
        raw.setdefault("VehicleSpeed", 4500)   # 45.00 km/h
        self.step += 1
        return self.codec.encode_raw("PlantSensors", raw, counter)


def corrupt(msg: can.Message) -> can.Message:
    data = bytearray(msg.data)
    data[5] ^= 0x40
    return can.Message(arbitration_id=msg.arbitration_id, data=bytes(data), is_fd=True, is_extended_id=False)


def _inputs(raw: dict[str, int]) -> list[int]:
    return [raw[s] for s in SENSOR_SIGNALS]


def test_rules_are_documented_constants():
    r = LoopRules()
    assert (r.timeout_ticks, r.e2e_window_ticks, r.e2e_max_bad_frames, r.recovery_good_frames,
            r.status_period_ticks) == (L.SENSOR_TIMEOUT_TICKS, L.E2E_WINDOW_TICKS, L.E2E_MAX_BAD_FRAMES,
                                       L.RECOVERY_GOOD_FRAMES, L.STATUS_PERIOD_TICKS) == (3, 20, 3, 100, 10)
    for name in ("SENSOR_TIMEOUT_TICKS", "E2E_WINDOW_TICKS", "E2E_MAX_BAD_FRAMES", "RECOVERY_GOOD_FRAMES",
                 "OUT_OF_RANGE_TRIP", "PLAUSIBILITY_MARGIN"):
        assert name in L.__doc__ or name.lower() in L.__doc__.lower()
    assert L.PLAUSIBLE_RAW["SuspDeflF"] == (-500_000_000, 500_000_000)  # 5 x 0.1 m at 1 nm
    with pytest.raises(ValueError, match="timeout_ticks"):
        LoopRules(timeout_ticks=0)


def test_init_then_active_with_e2e_protected_commands(design):
    fw, plant = FirmwareLoop(design), Plant()
    ref = Replica(design)
    out = fw.tick(0.0, [])
    assert fw.mode == CtrlMode.INIT and len(out) == 1
    cmd = fw.codec.decode(out[0], plant.cmd_monitor, now=0.0)
    assert cmd.valid and cmd.value.mode == CtrlMode.INIT and (cmd.value.uf, cmd.value.ur) == (0.0, 0.0)
    status = []
    for k in range(1, 40):
        raw = plant.raw()
        out = fw.tick(k * TS, [plant.frame(raw)])
        _, f = ref.step(_inputs(raw))
        dec = [fw.codec.decode(m, plant.cmd_monitor if m.arbitration_id == 0x100 else None, now=k * TS) for m in out]
        assert dec[0].valid and dec[0].raw["ForceF"] == f[0] and dec[0].raw["ForceR"] == f[1]
        assert dec[0].value.mode == CtrlMode.ACTIVE and fw.core.eta == ref.eta
        status += [d for d in dec if d.name == "CtrlStatus"]
    assert plant.cmd_monitor.counters.counter_jumps == 0 and plant.cmd_monitor.counters.crc_errors == 0
    assert len(status) == 4 and all(s.valid and s.value.mode == CtrlMode.ACTIVE for s in status)
    assert fw.ticks == 40


def test_sample_hold_then_timeout_ramps_to_zero(design):
    fw, plant = FirmwareLoop(design), Plant(1)
    big = {s: 0 for s in SENSOR_SIGNALS}
    big["TyreDeflF"] = 50_000_000  # 5 cm: a large force
    ref = Replica(design)
    fw.tick(0.0, [plant.frame(big)])
    ref.step(_inputs(big))
    for k in (1, 2):  # two missing frames: hold the sample, stay ACTIVE, the filter keeps time
        fw.tick(k * TS, [])
        ref.step(_inputs(big))
        assert fw.mode == CtrlMode.ACTIVE and fw.last_report.sample == tuple(_inputs(big))
        assert fw.core.state == ref.state
    force = fw.core.force
    assert max(abs(v) for v in force) > 1000
    fw.tick(3 * TS, [])  # third tick without a frame: timeout
    assert fw.mode == CtrlMode.FAIL_SAFE and fw.last_report.fault == FaultReason.TIMEOUT
    ramp = [ramp_to_zero(v, design.ramp_raw) for v in force]
    assert fw.core.force == tuple(ramp)
    ticks = 0
    while fw.core.force != (0, 0):
        fw.tick((4 + ticks) * TS, [])
        ticks += 1
    assert ticks <= design.umax_raw // design.ramp_raw  # 0 N within 0.1 s
    assert fw.status.timeouts == 1 and fw.status.fail_safe_entries == 1


def test_e2e_errors_beyond_the_threshold(design):
    fw, plant = FirmwareLoop(design), Plant(2)
    k = 0
    for _ in range(30):
        fw.tick(k * TS, [plant.frame()])
        k += 1
    # 3 corrupted frames within 20 ticks (each tick still has a good one): tolerated
    for _ in range(3):
        fw.tick(k * TS, [corrupt(plant.frame()), plant.frame()])
        k += 1
    assert fw.mode == CtrlMode.ACTIVE and fw.status.crc_errors == 3
    # a repeated counter is the 4th bad frame in the window -> fail-safe
    good = plant.frame()
    fw.tick(k * TS, [good, good])
    assert fw.mode == CtrlMode.FAIL_SAFE and fw.last_report.fault == FaultReason.E2E
    assert fw.status.repeated_counters == 1


def test_out_of_range_frame_trips_and_is_not_used(design):
    fw, plant = FirmwareLoop(design), Plant(3)
    for k in range(5):
        fw.tick(k * TS, [plant.frame()])
    eta = fw.core.eta
    raw = plant.raw()
    raw["SuspDeflF"] = L.PLAUSIBLE_RAW["SuspDeflF"][1] + 1  # E2E-valid, but implausible
    fw.tick(5 * TS, [plant.frame(raw)])
    assert fw.mode == CtrlMode.FAIL_SAFE and fw.last_report.fault == FaultReason.OUT_OF_RANGE
    assert fw.core.eta == eta and fw.status.out_of_range == 1


def test_recovery_after_good_frames_reinitialises_the_filter(design):
    fw, plant = FirmwareLoop(design), Plant(4)
    k = 0
    for _ in range(20):
        fw.tick(k * TS, [plant.frame()])
        k += 1
    for _ in range(L.SENSOR_TIMEOUT_TICKS):
        fw.tick(k * TS, [])
        k += 1
    assert fw.mode == CtrlMode.FAIL_SAFE
    n_good, interrupted = 0, False
    while fw.mode == CtrlMode.FAIL_SAFE and k < 1000:
        raw = plant.raw()
        fw.tick(k * TS, [plant.frame(raw)])
        k += 1
        n_good += 1
        if n_good == 50 and not interrupted:  # one bad frame restarts the count
            fw.tick(k * TS, [corrupt(plant.frame())])
            k += 1
            n_good, interrupted = 0, True
    assert n_good == L.RECOVERY_GOOD_FRAMES and fw.last_report.recovered
    ref = Replica(design)  # init() + step(): the filter restarted from rest
    ref.step(_inputs(raw))
    assert fw.core.state == ref.state and fw.status.recoveries == 1


def _fault_sequence(plant: Plant, n: int, rng: np.random.Generator):
    """Per tick: the frames received, with seeded losses, corruption, repeats, bursts of silence and
    out-of-range values."""
    ticks = []
    silence = 0
    for _ in range(n):
        if silence:
            silence -= 1
            ticks.append([])
            continue
        r = rng.random()
        f = plant.frame()
        if r < 0.01:
            silence = int(rng.integers(1, 10))
            ticks.append([])
        elif r < 0.03:
            ticks.append([corrupt(f)])
        elif r < 0.04:
            ticks.append([f, f])
        elif r < 0.045:
            raw = plant.raw()
            raw["RoadVelF"] = int(rng.choice([-(1 << 31), (1 << 31) - 1, 20 * 10**8]))  # 20 m/s: implausible
            ticks.append([plant.frame(raw)])
        elif r < 0.05:
            ticks.append([can.Message(arbitration_id=0x110, data=bytes(rng.integers(0, 256, 48, dtype=np.uint8)),
                                      is_fd=True, is_extended_id=False),
                          can.Message(arbitration_id=0x7FF, data=b"\x00", is_extended_id=False), f])
        else:
            ticks.append([f])
    return ticks


def test_c_and_replica_loops_send_identical_frames_under_faults(design, tmp_path):
    """The same seeded fault sequence into a loop around the compiled C and one around the replica:
    every frame sent is byte-identical, every mode transition happens at the same tick."""
    core = CCore.build(design, tmp_path)
    fw_c, fw_r = FirmwareLoop(design, core=core), FirmwareLoop(design)
    frames = _fault_sequence(Plant(5), 6000, np.random.default_rng(5))
    modes = []
    for k, fr in enumerate(frames):
        a, b = fw_c.tick(k * TS, fr), fw_r.tick(k * TS, fr)
        assert [(m.arbitration_id, bytes(m.data)) for m in a] == [(m.arbitration_id, bytes(m.data)) for m in b], k
        assert core.state == fw_r.core.state
        modes.append(fw_r.mode)
    s = fw_r.status
    assert s == fw_c.status
    assert s.fail_safe_entries >= 3 and s.recoveries >= 1 and s.timeouts >= 1 and s.out_of_range >= 1
    assert s.crc_errors > 0 and s.repeated_counters > 0 and s.foreign_frames > 0
    assert CtrlMode.ACTIVE in modes and CtrlMode.FAIL_SAFE in modes
    assert all(abs(v) <= design.umax_raw for v in fw_r.core.force)


def test_garbage_never_raises_and_never_exceeds_umax(design):
    fw, rng = FirmwareLoop(design), np.random.default_rng(6)
    for k in range(3000):
        n = int(rng.integers(0, 4))
        fr = []
        for _ in range(n):
            length = int(rng.choice([0, 1, 8, 12, 47, 48]))
            fr.append(can.Message(arbitration_id=int(rng.choice([0x110, 0x100, 0x200, 0x1FFFFFFF & 0x110])),
                                  data=bytes(rng.integers(0, 256, length, dtype=np.uint8)), is_fd=length > 8,
                                  is_extended_id=bool(rng.random() < 0.1), is_remote_frame=bool(rng.random() < 0.05)))
        out = fw.tick(k * TS, fr)
        cmd = fw.codec.decode_raw(out[0])
        assert abs(cmd["ForceF"]) <= design.umax_raw and abs(cmd["ForceR"]) <= design.umax_raw
    assert fw.status.bad_frames > 0


def test_run_over_a_virtual_bus(design):
    """run(): real time on python-can's virtual bus; frames queued by the plant are received."""
    fw, plant = FirmwareLoop(design), Plant(7)
    with open_bus("virtual:fw_test") as ecu, open_bus("virtual:fw_test") as pbus:
        for _ in range(3):
            pbus.send(plant.frame())
        status = fw.run(ecu, ticks=20)
        got = []
        while (m := pbus.recv(timeout=0.05)) is not None:
            got.append(m)
    assert status.ticks == 20 and fw.mode == CtrlMode.FAIL_SAFE and status.timeouts == 1
    ids = [m.arbitration_id for m in got]
    assert ids.count(0x100) == 20 and ids.count(0x200) == 2
    # the string form opens and shuts its own bus
    FirmwareLoop(design).run("virtual:fw_test2", ticks=3)
    assert open_buses() == ()
    with pytest.raises(ValueError, match="ticks"):
        fw.run(ecu)
