"""The generated C firmware loop (suspension_fw.c through ctypes) against the replica FirmwareLoop:
identical frames every tick and identical LoopStatus, on a closed-loop plant run, under HIL fault
plans, and on handcrafted edge cases; plus the generated code itself (constants, ARM build)."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import can
import numpy as np
import pytest
from fwbuild import check_arm_firmware_build

from can_bus.codec import Codec
from can_bus.e2e import PROFILES, crc8
from can_bus.frames import CtrlMode, PlantSensors, PlantStatus
from codegen import build, render
from codegen.fixedpoint import design_from_artifact
from codegen.loop_rules import LoopRules, sensor_raw_limits
from codegen.sizing import SENSOR_SIGNALS
from firmware_model.c_core import render_and_build
from firmware_model.c_loop import CFirmwareLoop
from firmware_model.loop import FaultReason, FirmwareLoop
from firmware_model.replica import Replica
from hil.faults import OOR_RAW, parse_faults
from hil.injector import FaultInjector
from hil.plant import DelaySchedule, PlantEmulator
from synthesis.artifact import read_gain
from vehicle.road import Bump

DATA = Path(__file__).parent / "data"
TS = 1e-3
CASES = ["pang2019_I", "pang2019_II"]     # with preview, without
HAVE_ARM = shutil.which(build.ARM_CC) is not None and shutil.which(build.ARM_SIZE) is not None


@pytest.fixture(scope="module", params=CASES)
def built(request, tmp_path_factory, cfg):
    """(design, libsuspension_ctrl.so) of each test gain, built once for the module."""
    design = design_from_artifact(read_gain(DATA / f"gain_{request.param}.json"), cfg.controller.Ts,
                                  cfg.vehicle.preview_delay, cfg.design.umax)
    lib = render_and_build(design, tmp_path_factory.mktemp(f"cfw_{request.param}"))
    return design, lib


def _key(msgs):
    return [(m.arbitration_id, bytes(m.data), m.is_extended_id, m.is_fd, m.bitrate_switch, m.dlc, m.timestamp)
            for m in msgs]


class Both:
    """The replica loop and the C loop, ticked together; every tick's frames must be identical."""

    def __init__(self, design, lib) -> None:
        self.design = design
        self.r, self.c = FirmwareLoop(design), CFirmwareLoop(design, lib)
        self.k = 0

    def tick(self, frames=()):
        frames = list(frames)
        now = self.k * TS
        a, b = self.r.tick(now, frames), self.c.tick(now, frames)
        assert _key(a) == _key(b), f"tick {self.k}: replica {_key(a)} != C {_key(b)}"
        self.k += 1
        return a

    def check(self):
        assert self.r.status == self.c.status
        assert self.r.core.state == self.c.state
        assert self.r.mode == self.c.mode
        return self.r.status

    def reset(self):
        self.r.reset()
        self.c.reset()


class Sensors:
    """Plant-side PlantSensors source with its own E2E sender."""

    def __init__(self, seed: int = 0) -> None:
        self.codec = Codec()
        self.rng = np.random.default_rng(seed)
        self.step = 0

    def raw(self) -> dict[str, int]:
        v = np.rint(self.rng.uniform(-1, 1, 9) * np.array([5e7, 5e7, 1e8, 1e8, 1e7, 1e7, 1e8, 1e8, 1e8]))
        return dict(zip(SENSOR_SIGNALS, (int(x) for x in v)))

    def frame(self, raw=None, counter=None) -> can.Message:
        raw = dict(self.raw() if raw is None else raw)
        raw["SampleStep"] = self.step
        raw.setdefault("VehicleSpeed", 4500)   # 45.00 km/h
        self.step += 1
        return self.codec.encode_raw("PlantSensors", raw, counter)


def _like(msg, data=None, **kw):
    args = {"arbitration_id": msg.arbitration_id, "data": bytes(msg.data) if data is None else data, "is_fd": True,
            "is_extended_id": False}
    args.update(kw)
    return can.Message(**args)


# ---------------------------------------------------------------------------------------------- closed loop
def _lockstep(both: Both, cfg, n: int, plan=None, checkpoint: int = 250):
    """A lockstep HIL as hil.runner builds it (PlantStatus every 10th step, then PlantSensors; the
    fault injector on the plant's frames; restarts before the firmware's tick), both loops on the
    same frames, the replica's command fed back to the plant."""
    v = cfg.vehicle
    plant = PlantEmulator(v, Bump(speed=v.speed), DelaySchedule(), TS, float(cfg.design.umax))
    pcodec = Codec()
    injector = FaultInjector(plan, pcodec, TS, n) if plan is not None else None
    modes = []
    for k in range(n):
        s = plant.sample()
        msgs = []
        if k % 10 == 0:
            msgs.append(pcodec.encode(PlantStatus(step=k, delay_us=min(65535, round(s.tau * 1e6)),
                                                  sat_front=s.saturated[0], sat_rear=s.saturated[1])))
        msgs.append(pcodec.encode(PlantSensors.from_states(s.x, s.road_vel_front, k)))
        if injector is not None:
            msgs, _ = injector.apply(k, msgs)
            if injector.restart_at(k):
                both.reset()
        out = both.tick(msgs)
        cmd = pcodec.decode(out[0]).value
        plant.command(k, (float(cmd.uf), float(cmd.ur)))
        plant.advance()
        modes.append(both.r.mode)
        if (k + 1) % checkpoint == 0:
            both.check()
    return both.check(), modes, injector


def test_clean_closed_loop_run_is_identical(built, cfg):
    design, lib = built
    both = Both(design, lib)
    st, modes, _ = _lockstep(both, cfg, 1500)
    assert st.mode == CtrlMode.ACTIVE and st.ticks == 1500 and st.fail_safe_entries == 0
    assert st.bad_frames == 0 and st.foreign_frames == 150 and st.crc_errors == 0
    assert max(abs(f) for f in both.c.state.force) > 0
    assert modes.count(CtrlMode.ACTIVE) == 1500


@pytest.mark.parametrize("spec", [
    "loss:0.1,crc:0.01,repeat:0.01,burst:0.8:0.004,seed:4",
    "silence:0.3:0.01,oor:0.7:0.003,burst:1.2:0.005,crc:0.002,repeat:0.002,restart:1.6,silence:1.9:0.02,seed:3",
])
def test_fault_campaign_is_identical(built, cfg, spec):
    design, lib = built
    both = Both(design, lib)
    n = 2300
    st, modes, inj = _lockstep(both, cfg, n, parse_faults(spec))
    c = inj.counts
    assert c["lost"] + c["burst_lost"] + c["silenced"] > 0
    assert CtrlMode.FAIL_SAFE in modes and CtrlMode.ACTIVE in modes
    if spec.startswith("loss"):
        assert c["lost"] > 150 and st.counter_jumps > 100 and st.crc_errors > 0 and st.repeated_counters > 0
        assert st.wrong_sequence > 0            # the 4-step burst: counter step 5 > MAX_DELTA_COUNTER
    else:
        assert c["restarts"] == 1 and c["out_of_range"] == 3
        assert st.timeouts == 1 and st.recoveries >= 1 and st.last_fault == FaultReason.TIMEOUT
        assert modes[-1] in (CtrlMode.FAIL_SAFE, CtrlMode.ACTIVE)


# ---------------------------------------------------------------------------------------------- edge cases
def test_foreign_and_malformed_frames(built):
    design, lib = built
    both, p = Both(design, lib), Sensors(1)
    good = p.frame()
    both.tick([good])
    assert both.r.mode == CtrlMode.ACTIVE
    both.tick([_like(good, arbitration_id=0x100), _like(good, arbitration_id=0x111), p.frame(),
               can.Message(arbitration_id=0x7FF, data=b"\x01", is_extended_id=False),
               can.Message(arbitration_id=0x1FFFFFFF, data=bytes(8), is_extended_id=True),
               can.Message(arbitration_id=0x210, is_error_frame=True, is_extended_id=False)])
    st = both.check()
    assert (st.foreign_frames, st.bad_frames) == (5, 0)
    f = p.frame()
    both.tick([_like(f, is_extended_id=True)])                    # the sensor id, 29-bit: malformed
    both.tick([_like(p.frame(), is_remote_frame=True)])
    both.tick([_like(p.frame(), is_error_frame=True)])
    st = both.check()
    assert (st.bad_frames, st.crc_errors, st.foreign_frames) == (3, 3, 5)
    assert st.mode == CtrlMode.FAIL_SAFE and st.last_fault == FaultReason.TIMEOUT  # 3 ticks without a good frame


@pytest.mark.parametrize("length", [0, 1, 2, 8, 47, 49, 64, 100, 300])
def test_wrong_lengths_are_crc_errors(built, length):
    design, lib = built
    both, p = Both(design, lib), Sensors(2)
    both.tick([p.frame()])
    data = (bytes(p.frame().data) * 7)[:length]
    both.tick([_like(p.frame(), data=data), p.frame()])
    st = both.check()
    assert (st.crc_errors, st.bad_frames, st.mode) == (1, 1, CtrlMode.ACTIVE)


def test_counter_rules_repeat_jump_wrong_sequence(built):
    design, lib = built
    both, p = Both(design, lib), Sensors(3)
    f0 = p.frame()
    both.tick([f0])
    both.tick([f0])                                               # repeated
    f2 = p.frame(counter=3)                                       # step 3: accepted, 2 lost
    both.tick([f2])
    f3 = p.frame(counter=8)                                       # step 5 > 3: refused, resynchronised
    both.tick([f3])
    both.tick([p.frame()])                                        # 9: in sequence again
    both.tick([_like(f3), p.frame()])                             # a stale one (step 15: resync on 8), then 10
    st = both.check()
    assert st.repeated_counters == 1 and st.wrong_sequence == 2 and st.counter_jumps == 4
    assert st.lost_frames == 2 + 4 + 14 + 1 and st.bad_frames == 3
    assert st.mode == CtrlMode.ACTIVE and st.fail_safe_entries == 0


def test_latest_good_frame_of_a_tick_is_the_sample(built):
    design, lib = built
    both, p = Both(design, lib), Sensors(4)
    ref = Replica(design)
    a, b = p.raw(), p.raw()
    both.tick([p.frame(a), p.frame(b)])
    ref.step([b[s] for s in SENSOR_SIGNALS])
    assert both.c.state == ref.state == both.r.core.state
    # a bad frame after a good one does not replace it, nor does a foreign one
    c = p.raw()
    both.tick([p.frame(c), _like(p.frame(), data=bytes(48)), _like(p.frame(), arbitration_id=0x100)])
    ref.step([c[s] for s in SENSOR_SIGNALS])
    assert both.c.state == ref.state
    # sample hold: a tick without a frame steps on the last good sample again
    both.tick([])
    ref.step([c[s] for s in SENSOR_SIGNALS])
    assert both.c.state == ref.state and both.check().mode == CtrlMode.ACTIVE


@pytest.mark.parametrize("order", ["valid_then_oor", "oor_then_valid", "oor_alone"])
def test_out_of_range_in_a_tick_trips(built, order):
    design, lib = built
    both, p = Both(design, lib), Sensors(5)
    both.tick([p.frame()])
    bad = p.raw()
    bad["SuspDeflF"] = OOR_RAW
    frames = {"valid_then_oor": lambda: [p.frame(), p.frame(bad)], "oor_then_valid": lambda: [p.frame(bad), p.frame()],
              "oor_alone": lambda: [p.frame(bad)]}[order]()
    both.tick(frames)
    st = both.check()
    assert st.out_of_range == 1 and st.bad_frames == 0 and st.mode == CtrlMode.FAIL_SAFE
    assert st.last_fault == FaultReason.OUT_OF_RANGE


def test_range_limits_are_inclusive_for_every_signal(built):
    design, lib = built
    limits = sensor_raw_limits()
    for name in SENSOR_SIGNALS:
        lo, hi = limits[name]
        for v, inside in ((lo, True), (hi, True), (lo - 1, False), (hi + 1, False)):
            both, p = Both(design, lib), Sensors(6)
            raw = p.raw()
            raw[name] = v
            both.tick([p.frame(raw)])
            st = both.check()
            assert (st.out_of_range == 0) == inside, (name, v)


def test_e2e_window_threshold_and_recovery(built):
    design, lib = built
    both, p = Both(design, lib), Sensors(7)

    def junk():                                                   # wrong CRC
        return _like(p.frame(), data=bytes(48))

    both.tick([p.frame()])
    for k in range(19):                                           # 3 bad frames in a 20-tick window: tolerated
        both.tick([p.frame()] + ([junk()] if k in (0, 9, 18) else []))
    assert both.check().mode == CtrlMode.ACTIVE
    both.tick([p.frame()])                                        # the first bad one leaves the window
    both.tick([p.frame(), junk()])
    assert both.check().mode == CtrlMode.ACTIVE
    both.tick([p.frame(), junk(), junk()])                        # 4 in the window
    st = both.check()
    assert st.mode == CtrlMode.FAIL_SAFE and st.last_fault == FaultReason.E2E
    # good ticks count once the bad frames left the window (no fault condition); recovery after 100
    runs = []
    for _ in range(200):
        both.tick([p.frame()])
        st = both.check()
        runs.append(st.good_run)
        if st.mode != CtrlMode.FAIL_SAFE:
            break
    assert st.mode == CtrlMode.ACTIVE and st.recoveries == 1 and st.good_run == 0
    first = runs.index(1)
    assert 0 < first < 20 and runs[first:-1] == list(range(1, 100))


def test_timeout_episodes_hold_and_init_rules(built):
    design, lib = built
    both, p = Both(design, lib), Sensors(8)
    for _ in range(5):                                            # INIT: no timeout before the first sample
        both.tick([])
    assert both.check().mode == CtrlMode.INIT
    both.tick([p.frame()])
    both.tick([])
    both.tick([])                                                 # two held ticks: still ACTIVE
    assert both.check().mode == CtrlMode.ACTIVE
    for _ in range(30):                                           # one episode, however long
        both.tick([])
    st = both.check()
    assert (st.mode, st.timeouts, st.fail_safe_entries) == (CtrlMode.FAIL_SAFE, 1, 1)
    both.tick([p.frame()])
    for _ in range(3):
        both.tick([])
    assert both.check().timeouts == 2
    # bad and implausible frames in INIT enter FAIL_SAFE too
    both.reset()
    for _ in range(4):
        both.tick([_like(p.frame(), data=bytes(48))])
    st = both.check()
    assert st.mode == CtrlMode.FAIL_SAFE and st.last_fault == FaultReason.E2E and st.ticks == 4


def test_status_counters_saturate_and_reset_keeps_sender_counters(built):
    design, lib = built
    both, p = Both(design, lib), Sensors(9)
    flood = [_like(p.frame(), data=b"\x00" * 8)] * 70_000          # 70000 length errors in one tick
    both.tick(flood)
    for _ in range(9):
        out = both.tick([p.frame()])
    status = Codec().decode_raw(out[1])
    assert status["CrcErrors"] == 65535 and both.check().crc_errors == 70_000
    before = bytes(out[0].data)[1] & 0x0F
    both.reset()                                                   # the E2E sender counters continue
    out = both.tick([p.frame()])
    assert bytes(out[0].data)[1] & 0x0F == (before + 1) % 16
    assert both.check().ticks == 1
    both.c.power_on()                                              # the C's power-on restarts them at 0
    assert bytes(both.c.tick(0.0, [])[0].data)[1] & 0x0F == 0


def test_non_fd_frames_and_status_period(built):
    design, lib = built
    both, p = Both(design, lib), Sensors(10)
    ids = []
    for k in range(25):
        f = p.frame()
        out = both.tick([_like(f, is_fd=False)] if k % 2 else [f])
        ids.append([m.arbitration_id for m in out])
    assert [k for k, i in enumerate(ids) if i == [0x100, 0x200]] == [9, 19]
    assert both.check().bad_frames == 0


def test_random_streams_agree(built):
    """Seeded random mixes of everything above, 4000 ticks."""
    design, lib = built
    both, p, rng = Both(design, lib), Sensors(11), np.random.default_rng(11)
    entries = 0
    for k in range(4000):
        r, fr = rng.random(), []
        if r < 0.6:
            fr = [p.frame()]
        elif r < 0.7:
            raw = p.raw()
            raw[SENSOR_SIGNALS[int(rng.integers(9))]] = int(rng.choice([-(1 << 31), (1 << 31) - 1, 0]))
            fr = [p.frame(raw)]
        elif r < 0.8:
            f = p.frame()
            d = bytearray(f.data)
            d[int(rng.integers(48))] ^= 1 << int(rng.integers(8))
            fr = [_like(f, data=bytes(d))]
        elif r < 0.85:
            fr = [p.frame(counter=int(rng.integers(16))) for _ in range(int(rng.integers(1, 4)))]
        elif r < 0.9:
            fr = [can.Message(arbitration_id=int(rng.choice([0x110, 0x100, 0x210, 0x5])),
                              data=bytes(rng.integers(0, 256, int(rng.integers(0, 65)), dtype=np.uint8)),
                              is_extended_id=bool(rng.random() < 0.2), is_fd=True)]
        if rng.random() < 0.002:
            entries += both.check().fail_safe_entries
            both.reset()
        both.tick(fr)
        if k % 500 == 499:
            both.check()
    entries += both.check().fail_safe_entries
    assert entries > 5


# ---------------------------------------------------------------------------------------------- the C itself
def test_c_crc_matches_python(built):
    design, lib = built
    c = CFirmwareLoop(design, lib)
    rng = np.random.default_rng(12)
    for name, prof in PROFILES.items():
        for _ in range(200):
            data = bytes(rng.integers(0, 256, prof.length, dtype=np.uint8))
            assert c.e2e_crc(data, prof.data_ids[data[1] & 0x0F]) == crc8(data, prof), name
    assert c.e2e_crc(b"\x00" + b"123456789"[:-1], ord("9")) == 0xDF   # CRC-8H2F check value of "123456789"


def test_other_rules_render_into_the_c(built, tmp_path):
    """LoopRules other than the defaults reach the C (and the replica with the same rules agrees)."""
    design, _ = built
    rules = LoopRules(timeout_ticks=5, e2e_max_bad_frames=0, recovery_good_frames=7, status_period_ticks=3,
                      max_delta_counter=1, plausibility_margin=2.0)
    c = CFirmwareLoop.build(design, tmp_path, rules=rules)
    r, p = FirmwareLoop(design, rules=rules), Sensors(13)
    frames = [[p.frame()] for _ in range(5)] + [[]] * 6 + [[p.frame()] for _ in range(120)] + \
        [[p.frame(counter=3)]] + [[p.frame()] for _ in range(12)]
    for k, fr in enumerate(frames):
        assert _key(r.tick(k * TS, fr)) == _key(c.tick(k * TS, fr)), k
    st = r.status
    assert st == c.status and st.recoveries == 1 and st.timeouts == 1 and st.wrong_sequence == 1
    assert st.fail_safe_entries == 2 and st.last_fault == FaultReason.E2E


def test_fw_header_constants_are_exact_literals_from_the_dbc_and_rules(built):
    design, _ = built
    files = render.render_all(design)
    h = files[render.FW_HEADER_NAME]
    defines = re.findall(r"^#define (SUSPENSION_FW_\w+) \((.*?)\)( /\* .* \*/)?$", h, re.MULTILINE)
    assert len(defines) > 40
    for name, lit, comment in defines:
        assert re.fullmatch(r"INT32_C\(-?\d+\)|-?\d+u|0x[0-9A-F]+u", lit), (name, lit)
        assert comment, f"{name} has no comment"
    vals = {n: int(re.sub(r"INT32_C\((.*)\)", r"\1", lit).rstrip("u"), 0) for n, lit, _ in defines}
    r = LoopRules()
    assert vals["SUSPENSION_FW_SENSOR_TIMEOUT_TICKS"] == r.timeout_ticks
    assert vals["SUSPENSION_FW_RECOVERY_GOOD_FRAMES"] == r.recovery_good_frames
    assert vals["SUSPENSION_FW_MAX_DELTA_COUNTER"] == r.max_delta_counter
    for name, (lo, hi) in sensor_raw_limits().items():
        up = re.sub(r"(?<=[a-z])(?=[A-Z])", "_", name).upper()
        assert (vals[f"SUSPENSION_FW_RAW_{up}_MIN"], vals[f"SUSPENSION_FW_RAW_{up}_MAX"]) == (lo, hi)
    src = files[render.FW_SOURCE_NAME]
    for name, prof in PROFILES.items():
        if name != "PlantStatus":
            assert ", ".join(f"0x{v:02X}u" for v in prof.data_ids) in src, name
    code = re.sub(r"/\*.*?\*/", "", src, flags=re.DOTALL)
    assert not re.search(r"\b(float|double|malloc|free)\b", code) and not re.search(r"\d\.\d", code)


@pytest.mark.skipif(not HAVE_ARM, reason=f"{build.ARM_CC} not installed (CI installs it with .ci/install-cross)")
def test_fw_builds_for_cortex_m4_without_warnings_or_static_ram(built, tmp_path):
    design, _ = built
    check_arm_firmware_build(render.render_all(design), tmp_path, "suspension_ctrl")
