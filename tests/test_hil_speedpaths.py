"""The fast paths of the lockstep HIL against the slow references they replace: the table-driven
CRC-8H2F (crccheck / cantools), the struct-based codec (cantools encode/decode), the codec's
messages and their copies (can.Message), the written-out dataclass constructors, the buffered ASC
log (python-can's ASCWriter), the firmware loop's raw decode, and the plant's integrator (the
numpy per-interval integrator it replaced, and its own generic interval path)."""

from __future__ import annotations

import copy
import dataclasses
import inspect
import math
from pathlib import Path

import can
import crccheck
import numpy as np
import pytest
from cantools.autosar.end_to_end import compute_profile2_crc

from can_bus.codec import Codec, from_raw, to_raw
from can_bus.e2e import (
    CRC8_CHECK,
    CRC8_TABLE,
    PROFILES,
    E2ECounters,
    E2EMonitor,
    E2EResult,
    E2ESender,
    crc8,
    crc8h2f,
)
from can_bus.frames import (
    FRAME_TYPES,
    ActuatorCmd,
    CodecMessage,
    CtrlMode,
    CtrlStatus,
    Decoded,
    PlantSensors,
    PlantStatus,
    RawFrame,
)
from codegen.fixedpoint import design_from_artifact
from firmware_model.loop import FirmwareLoop, TickReport
from hil.outputs import CanLog
from hil.plant import DelaySchedule, PlantEmulator, PlantSample
from suspension_core.errors import SignalRangeError
from synthesis.artifact import read_gain
from vehicle.halfcar import half_car
from vehicle.road import Bump, RandomRoad

DATA = Path(__file__).parent / "data"
SEED = 20240611


# ---------------------------------------------------------------------------------------------- CRC
def test_crc_table_matches_crccheck_on_random_data():
    rng = np.random.default_rng(SEED)
    assert crc8h2f(b"123456789") == CRC8_CHECK == crccheck.crc.Crc8Autosar.calc(b"123456789")
    assert len(CRC8_TABLE) == 256 and CRC8_TABLE[1] == 0x2F
    for n in list(range(70)) + [255, 1000]:
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        assert crc8h2f(data) == crccheck.crc.Crc8Autosar.calc(data), n


def test_profile2_crc_matches_cantools_for_every_frame():
    rng = np.random.default_rng(SEED + 1)
    for p in PROFILES.values():
        for _ in range(300):
            payload = rng.integers(0, 256, p.length, dtype=np.uint8).tobytes()
            want = compute_profile2_crc(payload, p.data_ids[payload[1] & 0x0F])
            assert crc8(payload, p) == want
            framed = E2ESender(p, start=int(rng.integers(0, 16))).protect(payload)
            assert framed[1:] == bytes([(payload[1] & 0xF0) | (framed[1] & 0x0F)]) + payload[2:]
            assert framed[0] == compute_profile2_crc(framed, p.data_ids[framed[1] & 0x0F])


# ---------------------------------------------------------------------------------------------- codec
def _random_raw(rng, msg):
    raw = {}
    for s in msg.signals[2:]:
        lo = -(1 << (s.length - 1)) if s.is_signed else 0
        hi = (1 << (s.length - 1)) - 1 if s.is_signed else (1 << s.length) - 1
        lo = max(lo, math.ceil(s.minimum / s.scale - 1e-6))
        hi = min(hi, math.floor(s.maximum / s.scale + 1e-6))
        raw[s.name] = int(rng.integers(lo, hi + 1))
    return raw


def test_unpack_and_pack_match_cantools():
    codec = Codec()
    rng = np.random.default_rng(SEED + 2)
    for msg in codec.db.messages:
        for _ in range(400):
            data = rng.integers(0, 256, msg.length, dtype=np.uint8).tobytes()
            ref = msg.decode(data, decode_choices=False, scaling=False)
            frame = can.Message(arbitration_id=msg.frame_id, is_extended_id=msg.is_extended_frame, is_fd=True,
                                data=data)
            raw = codec.decode_raw(frame)             # E2E unchecked: every random payload decodes
            assert raw.signals == tuple((s.name, int(ref[s.name])) for s in msg.signals)
            raw = _random_raw(rng, msg)
            m = codec.encode_raw(msg.name, raw, counter=int(rng.integers(0, 16)))
            full = {"Crc": m.data[0], "Counter": m.data[1] & 0x0F, **raw}
            assert bytes(m.data) == bytes(msg.encode(full, scaling=False, padding=False, strict=False))
            assert codec.decode_raw(m).as_dict() == full


def test_encode_of_physical_frames_matches_the_reference_path():
    """Codec.encode (struct/int fast path) == to_raw + cantools encode + the E2E sender, for the four frames."""
    rng = np.random.default_rng(SEED + 3)
    fast, ref = Codec(), Codec()
    frames = []
    for k in range(300):
        x = rng.normal(0, 1, 8) * np.array([0.02, 0.02, 0.5, 0.5, 0.005, 0.005, 1.0, 1.0])
        frames.append(PlantSensors.from_states(x, float(rng.normal(0, 0.6)), k))
        frames.append(PlantSensors(*(float(v) for v in x), float(rng.normal()), k))            # plain floats
        frames.append(ActuatorCmd(float(rng.uniform(-3000, 3000)), np.float64(rng.uniform(-3000, 3000)),
                                  CtrlMode(int(rng.integers(0, 3)))))
        frames.append(CtrlStatus(CtrlMode.ACTIVE, *(int(v) for v in rng.integers(0, 65536, 5))))
        frames.append(PlantStatus(int(rng.integers(0, 2**32)), int(rng.integers(0, 65536)), bool(k % 2),
                                  np.bool_(k % 3 == 0)))
    for f in frames:
        got = fast.encode(f)
        msg = ref.db.get_message_by_name(f.FRAME)
        payload = bytes(msg.encode({"Crc": 0, "Counter": 0, **to_raw(f, ref.db)}, scaling=False, padding=False,
                                   strict=False))
        want = ref.sender(f.FRAME).protect(payload)
        assert bytes(got.data) == want, f


def test_out_of_range_values_still_raise_the_same_errors():
    codec = Codec()
    with pytest.raises(SignalRangeError, match=r"PlantSensors.SuspDeflF = 3 m: outside the signal range"):
        codec.encode(PlantSensors(3.0, *([0.0] * 8), 0))
    with pytest.raises(SignalRangeError, match="PlantSensors.BodyVelF = nan"):
        codec.encode(PlantSensors(0.0, 0.0, math.nan, *([0.0] * 6), 0))
    with pytest.raises(SignalRangeError, match="PlantSensors.SampleStep = 1.5: expected an integer"):
        codec.encode(PlantSensors(*([0.0] * 9), 1.5))
    with pytest.raises(SignalRangeError, match="ActuatorCmd.ForceF = 'x': expected a number"):
        codec.encode(ActuatorCmd("x", 0.0, CtrlMode.INIT))   # type: ignore[arg-type]


def _frame_values(rng, k):
    """Field values of each frame: in range, at the edges, of other types (numpy scalars, enums, bools)."""
    x = rng.normal(0, 1, 8) * np.array([0.02, 0.02, 0.5, 0.5, 0.005, 0.005, 1.0, 1.0])
    yield "PlantSensors", (*x.tolist(), float(rng.normal(0, 0.6)), k)
    yield "PlantSensors", (*x, np.float32(0.25), np.int64(k))                                  # numpy scalars
    yield "PlantSensors", (2.147483647, -2.147483648, 21.47483647, -21.47483648, -0.0, 0.0, 0, True, 1e-9,
                           4294967295)
    yield "ActuatorCmd", (float(rng.uniform(-3000, 3000)), float(rng.uniform(-3000, 3000)),
                          CtrlMode(int(rng.integers(0, 3))))
    yield "ActuatorCmd", (np.float64(12.34), 7, 1)
    yield "CtrlStatus", (CtrlMode.ACTIVE, *(int(v) for v in rng.integers(0, 65536, 5)))
    yield "PlantStatus", (int(rng.integers(0, 2**32)), int(rng.integers(0, 65536)), bool(k % 2), np.bool_(k % 3 == 0))


def test_compiled_pack_equals_the_reference():
    """encode_values(name, values) (the pack written out per frame) == encode(cls(*values)) == to_raw +
    cantools encode + the E2E sender, message, counter and all; decode_values (the unpack written out per
    frame) == from_raw of cantools' raw decode, field by field."""
    rng = np.random.default_rng(SEED + 11)
    a, b, ref = Codec(), Codec(), Codec()
    for k in range(200):
        for name, values in _frame_values(rng, k):
            cls = FRAME_TYPES[name]
            got, want = a.encode_values(name, values), b.encode(cls(*values))
            assert _fields_of(got) == _fields_of(want) and type(got) is type(want)
            msg = ref.db.get_message_by_name(name)
            payload = bytes(msg.encode({"Crc": 0, "Counter": 0, **to_raw(cls(*values), ref.db)}, scaling=False,
                                       padding=False, strict=False))
            assert bytes(got.data) == ref.sender(name).protect(payload)
            ints = msg.decode(bytes(got.data), decode_choices=False, scaling=False)
            fields, want_fields = a.decode_values(got), dataclasses.astuple(from_raw(name, ints, ref.db))
            assert fields == list(want_fields) and list(map(type, fields)) == list(map(type, want_fields))
    vals = PlantSensors.values_from_states(np.arange(8) * 1e-3, 0.5, 3)
    assert PlantSensors(*vals) == PlantSensors.from_states(np.arange(8) * 1e-3, 0.5, 3)
    assert vals == PlantSensors.values_from_states(list(np.arange(8) * 1e-3), 0.5, 3)
    with pytest.raises(ValueError, match="length 7"):
        PlantSensors.values_from_states([0.0] * 7, 0.0, 0)


@pytest.mark.parametrize("values, match", [
    ((3.0, *([0.0] * 8), 0), r"PlantSensors.SuspDeflF = 3 m: outside the signal range"),
    ((0.0, 0.0, math.nan, *([0.0] * 6), 0), "PlantSensors.BodyVelF = nan"),
    ((0.0, 0.0, 0.0, math.inf, *([0.0] * 5), 0), "PlantSensors.BodyVelR = inf"),
    ((*([0.0] * 9), 1.5), "PlantSensors.SampleStep = 1.5: expected an integer"),
    ((*([0.0] * 9), -1), "PlantSensors.SampleStep = -1: outside the signal range"),
    ((*([0.0] * 8), "x", 0), "PlantSensors.RoadVelF = 'x': expected a number"),
])
def test_encode_values_raises_what_encode_raises(values, match):
    codec = Codec()
    for enc in (lambda: codec.encode(PlantSensors(*values)), lambda: codec.encode_values("PlantSensors", values)):
        with pytest.raises(SignalRangeError, match=match):
            enc()
    assert codec.sender("PlantSensors").next_counter == 0   # nothing was sent
    with pytest.raises(KeyError):
        codec.encode_values("NoSuchFrame", ())


def test_decode_values_is_decode_value_and_verdict_is_check():
    """Codec.decode_values == the fields of decode().value (None when refused), with the same monitor
    counters; E2EMonitor.verdict == the fields of check()."""
    tx, ra, rb = Codec(), Codec(), Codec()
    ma = E2EMonitor(ra.profiles["ActuatorCmd"], timeout_s=0.005)
    mb = E2EMonitor(rb.profiles["ActuatorCmd"], timeout_s=0.005)
    rng = np.random.default_rng(SEED + 12)
    for k in range(400):
        m = tx.encode(ActuatorCmd(float(rng.uniform(-3000, 3000)), -1.5, CtrlMode(k % 3)),
                      counter=int(rng.integers(0, 16)) if k % 7 == 0 else None)
        if k % 11 == 0:
            m.data[3] ^= 0x10                       # CRC error
        if k % 13 == 0:
            m.data = m.data[:5]                     # wrong length
        t = k * 1e-3 + (0.01 if k % 17 == 0 else 0.0)   # late: a timeout
        want = rb.decode(copy.deepcopy(m), mb, now=t)
        got = ra.decode_values(copy.deepcopy(m), ma, now=t)
        assert got == (None if want.value is None else [want.value.uf, want.value.ur, want.value.mode])
        assert ma.counters == mb.counters
    sender = E2ESender(PROFILES["PlantSensors"])
    ma, mb = (E2EMonitor(PROFILES["PlantSensors"], timeout_s=0.002, max_delta_counter=2) for _ in range(2))
    for k in range(300):
        frame = bytearray(sender.protect(bytes(rng.integers(0, 256, 48, dtype=np.uint8)),
                                         counter=int(rng.integers(0, 16)) if k % 5 == 0 else None))
        if k % 9 == 0:
            frame[7] ^= 1
        res = mb.check(bytes(frame), k * 1e-3)
        assert ma.verdict(bytes(frame), k * 1e-3) == (res.status, res.counter, res.lost, res.crc_received,
                                                        res.crc_expected, res.timed_out)
    assert ma.counters == mb.counters
    bad = tx.encode_raw("ActuatorCmd", {"ForceF": 0, "ForceR": 0, "Mode": 0})
    bad.data[1] |= 0x30   # Mode 3, CRC refreshed below: a valid frame with an undefined mode
    bad.data[0] = crc8(bytes(bad.data), PROFILES["ActuatorCmd"])
    for dec in (ra.decode, ra.decode_values):
        with pytest.raises(SignalRangeError, match=r"ActuatorCmd.Mode = 3 \(raw 3\): outside the signal range"):
            dec(copy.deepcopy(bad))


def test_decode_ints_is_decode_without_physical_values():
    codec, rx = Codec(), Codec()
    rng = np.random.default_rng(SEED + 4)
    names = rx.signal_names("PlantSensors")
    for k in range(50):
        m = codec.encode(PlantSensors.from_states(rng.normal(0, 0.01, 8), 0.1, k))
        if k == 7:
            m.data[5] ^= 0x10                      # a corrupted frame: E2E refuses it
        dec = rx.decode(m)
        res, ints = rx.decode_ints(m)
        assert res == dec.e2e and ints == tuple(v for _n, v in dec.raw.signals)
        assert tuple(n for n, _v in dec.raw.signals) == names
        assert (dec.value is None) == (not res.valid) == (k == 7)
    # a valid frame with a raw value outside its range raises in both (Mode 3 of ActuatorCmd)
    bad = codec.encode_raw("ActuatorCmd", {"Mode": 2, "ForceF": 0, "ForceR": 0})
    data = bytearray(bad.data)
    data[1] |= 0x30
    data[0] = crc8(bytes(data), PROFILES["ActuatorCmd"])
    bad.data = data
    for f in (rx.decode, rx.decode_ints):
        with pytest.raises(SignalRangeError, match="ActuatorCmd.Mode = 3"):
            f(bad)


_FIELDS = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "channel", "dlc",
           "data", "is_fd", "is_rx", "bitrate_switch", "error_state_indicator")


def _fields_of(m: can.Message) -> tuple:
    return tuple(getattr(m, f) for f in _FIELDS)


def test_codec_messages_equal_can_messages_and_copy_like_them():
    codec = Codec()
    m = codec.encode(PlantSensors.from_states(np.full(8, 1e-3), 0.2, 3))
    ref = can.Message(data=bytes(m.data), arbitration_id=0x110, is_extended_id=False, is_fd=True, bitrate_switch=True)
    assert isinstance(m, can.Message) and _fields_of(m) == _fields_of(ref) and m.equals(ref)
    for channel in (None, 1, "vcan0", ["a", "list"]):
        m.channel, ref.channel = channel, channel
        m.timestamp = ref.timestamp = 12.5
        a, b = copy.deepcopy(m), copy.deepcopy(ref)
        assert type(a) is CodecMessage and _fields_of(a) == _fields_of(b)
        assert a.data is not m.data and (channel is None or not isinstance(channel, list) or a.channel is not channel)
    shared = copy.deepcopy([m, m.data])          # the memo keeps a shared payload shared
    assert shared[0].data is shared[1]


# ---------------------------------------------------------------------------------------------- dataclasses
@pytest.mark.parametrize("cls", [PlantSample, E2EResult, E2ECounters, PlantSensors, ActuatorCmd, RawFrame, Decoded,
                                 TickReport])
def test_written_out_constructors_keep_the_dataclass_signature(cls):
    params = list(inspect.signature(cls.__init__).parameters.values())[1:]
    fields = dataclasses.fields(cls)
    assert [p.name for p in params] == [f.name for f in fields]
    for p, f in zip(params, fields):
        assert p.default == (inspect.Parameter.empty if f.default is dataclasses.MISSING else f.default)
    values = [object() for _ in fields]
    a, b = cls(*values), cls(**{f.name: v for f, v in zip(fields, values)})
    assert a == b and [getattr(a, f.name) for f in fields] == values
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(a, fields[0].name, 1)
    assert dataclasses.replace(a, **{fields[0].name: 5}) == cls(5, *values[1:])


# ---------------------------------------------------------------------------------------------- CAN log
def _frames(rng):
    out = []
    for k in range(400):
        t = k * 1e-3 + 0.25
        kind = k % 9
        if kind == 6:
            m = can.Message(arbitration_id=0x123, data=bytes(rng.integers(0, 256, 8, dtype=np.uint8)), is_fd=False,
                            is_extended_id=False)
        elif kind == 7:
            m = can.Message(arbitration_id=0x1ABCDE, is_remote_frame=True, dlc=4, is_extended_id=True)
        elif kind == 8:
            m = can.Message(is_error_frame=True)
        else:
            n = int(rng.choice([0, 6, 8, 12, 20, 48, 64]))
            m = can.Message(arbitration_id=int(rng.integers(0, 0x800)) if kind != 5 else 0x18FF1234,
                            is_extended_id=kind == 5, data=bytes(rng.integers(0, 256, n, dtype=np.uint8)), is_fd=True,
                            bitrate_switch=bool(kind % 2), error_state_indicator=kind == 3)
        out.append((m, t if k != 200 else 0.1, bool(kind % 3)))   # one timestamp before the start
    return out


@pytest.mark.parametrize("buffer_lines", [1, 7, 100000])
def test_buffered_asc_log_is_the_ascwriter_file(tmp_path, buffer_lines):
    rng = np.random.default_rng(SEED + 5)
    frames = _frames(rng)
    with CanLog(tmp_path / "fast.asc", buffer_lines=buffer_lines) as log:
        for m, t, tx in frames:
            log.write(copy.deepcopy(m), t, tx)
    ref = can.ASCWriter(str(tmp_path / "ref.asc"))
    for m, t, tx in frames:
        m.timestamp, m.is_rx, m.channel = t, not tx, None     # the writer's default channel, 1
        ref.on_message_received(m)
    ref.stop()
    fast = (tmp_path / "fast.asc").read_text().splitlines()
    want = (tmp_path / "ref.asc").read_text().splitlines()
    # but the two header dates (the run's wall-clock start; the reference's Begin Triggerblock dates virtual time)
    assert fast[0].startswith("date ") and fast[3].startswith("Begin Triggerblock ")
    assert fast[1:3] + fast[4:] == want[1:3] + want[4:]
    assert log.frames == len(frames) and len(list(can.ASCReader(str(tmp_path / "fast.asc")))) == len(frames)
    log.close()   # idempotent


def test_can_log_is_flushed_when_closed_early(tmp_path):
    log = CanLog(tmp_path / "can.asc")
    codec = Codec()
    for k in range(5):
        log.write(codec.encode(PlantSensors.from_states(np.zeros(8), 0.0, k)), k * 1e-3, tx=True)
    log.close()
    assert [m.timestamp for m in can.ASCReader(str(tmp_path / "can.asc"))] == pytest.approx([0, 1e-3, 2e-3, 3e-3, 4e-3])
    with pytest.raises(ValueError, match="buffer_lines"):
        CanLog(tmp_path / "x.asc", buffer_lines=0)


# ---------------------------------------------------------------------------------------------- firmware loop
def test_loop_calls_an_overridden_decode(cfg):
    """A codec whose decode() is overridden (fault injection) is used through decode(), with the same result."""
    design = design_from_artifact(read_gain(DATA / "gain_pang2019_I.json"), cfg.controller.Ts,
                                  cfg.vehicle.preview_delay, cfg.design.umax)
    calls = []

    class Spy(Codec):
        def decode(self, message, monitor=None, now=None):
            calls.append(message.arbitration_id)
            return super().decode(message, monitor, now)

    fast, slow, plant = FirmwareLoop(design), FirmwareLoop(design, codec=Spy()), Codec()
    rng = np.random.default_rng(SEED + 6)
    for k in range(60):
        m = plant.encode(PlantSensors.from_states(rng.normal(0, 0.01, 8), float(rng.normal(0, 0.3)), k))
        if k == 20:
            m.data[9] ^= 1
        a = fast.tick(k * 1e-3, [copy.deepcopy(m)] if k != 30 else [])
        b = slow.tick(k * 1e-3, [copy.deepcopy(m)] if k != 30 else [])
        assert [bytes(x.data) for x in a] == [bytes(x.data) for x in b]
        assert fast.last_report == slow.last_report
    assert fast.status == slow.status and len(calls) == 59


# ---------------------------------------------------------------------------------------------- plant
@pytest.mark.parametrize("impl", ["python", "c"])
def test_sample_row_is_sample(cfg, impl):
    """plant.sample_row() == the values of plant.sample() that the runner uses, step by step (saturating
    commands included), for both emulators."""
    v = cfg.vehicle
    road = RandomRoad.generate("B", speed=v.speed, duration=1.0, seed=3)
    if impl == "c":
        from hil.cplant import CPlantEmulator as P
    else:
        P = PlantEmulator
    a, b = (P(v, road, DelaySchedule(), 1e-3, 1500.0) for _ in range(2))
    rng = np.random.default_rng(SEED + 13)
    for k in range(300):
        s, row = a.sample(), b.sample_row()
        fa = s.force_applied
        assert row == (s.x.tolist(), s.road_vel_front, float(fa[0]), float(fa[1]), s.tau, *s.saturated)
        assert type(row[0]) is list and all(type(e) is float for e in (*row[0], *row[1:5]))
        u = (float(rng.normal(0, 1200)), float(rng.normal(0, 1200)))
        for p in (a, b):
            p.command(k, u)
            p.advance()


class _NumpyIntervalPlant:
    """The integrator the plant had before, built from the public model alone (the reference here): the
    half-car of :func:`vehicle.halfcar.half_car`, the road's own ``velocity`` and ``breakpoints``, its own
    queue of commands (arrivals from the delay schedule with the same seeded generator, newest wins), and
    every interval between events through numpy's complex exponentials of all eight modes, sub-interval
    by sub-interval (``max_substep`` on the bump, first-order hold of the road velocity)."""

    def __init__(self, vehicle, road, delay: DelaySchedule, Ts: float, umax: float, max_substep: float = 2.5e-4):
        car = half_car(vehicle)
        self.lam, self.V = np.linalg.eig(car.A)
        self.Bt = np.linalg.inv(self.V) @ np.hstack([car.B1, car.B2])
        self.road, self.delay, self.Ts, self.umax, self.max_substep = road, delay, Ts, umax, max_substep
        self.d = vehicle.preview_delay
        base = [(road.start_time, road.end_time)] if isinstance(road, Bump) else []   # where the velocity is smooth
        self.smooth = base + [(lo + self.d, hi + self.d) for lo, hi in base]
        self.rng = np.random.default_rng(delay.seed)
        self.k, self.z = 0, np.zeros(8, dtype=complex)
        self.queue: list[tuple[float, int, np.ndarray]] = []      # (arrival, j, u) by (arrival, j), stable
        self.u, self.j = np.zeros(2), -1

    def command(self, j: int, u) -> float:
        a = self.delay.arrival(j * self.Ts, self.rng)
        self.queue.append((a, j, np.asarray(u, dtype=float)))
        self.queue.sort(key=lambda e: (e[0], e[1]))
        return a

    def _arrivals(self, t: float) -> None:
        while self.queue and self.queue[0][0] <= t + 1e-12:
            _a, j, u = self.queue.pop(0)
            if j > self.j:
                self.u, self.j = u, j

    def force(self) -> tuple[np.ndarray, tuple[bool, bool]]:
        """The force acting at ``k Ts`` and the saturation flags."""
        self._arrivals(self.k * self.Ts)
        return np.clip(self.u, -self.umax, self.umax), (bool(abs(self.u[0]) > self.umax),
                                                       bool(abs(self.u[1]) > self.umax))

    def advance(self) -> np.ndarray:
        road, d = self.road, self.d
        t0, t1 = self.k * self.Ts, (self.k + 1) * self.Ts
        ev = {t0, t1} | {a for a, _, _ in self.queue if t0 < a < t1}
        ev |= {min(max(float(b), t0), t1) for b in road.breakpoints(t0, t1)}
        ev |= {min(max(float(b) + d, t0), t1) for b in road.breakpoints(t0 - d, t1 - d)}
        ev = sorted(ev)
        edges = [ev[0]]
        for ta, tb in zip(ev[:-1], ev[1:]):
            n = 1
            if any(ta < hi and tb > lo for lo, hi in self.smooth):
                n = max(1, int(math.ceil((tb - ta) / self.max_substep - 1e-9)))
            edges.extend([tb] if n == 1 else np.linspace(ta, tb, n + 1)[1:].tolist())
        z, Bt = self.z, self.Bt

        def vel(t: float) -> float:
            return float(road.velocity(t))

        for ta, tb in zip(edges[:-1], edges[1:]):
            self._arrivals(ta)
            u = np.clip(self.u, -self.umax, self.umax)
            h = tb - ta
            eps = min(1e-9, 0.25 * h)
            fa, ra, fb, rb = vel(ta + eps), vel(ta + eps - d), vel(tb - eps), vel(tb - eps - d)
            sf = (fb - fa) / max(h - 2 * eps, 1e-30) if h > 2 * eps else 0.0
            sr = (rb - ra) / max(h - 2 * eps, 1e-30) if h > 2 * eps else 0.0
            wa = np.array([fa - sf * eps, ra - sr * eps])
            wb = np.array([fb + sf * eps, rb + sr * eps])
            lh = self.lam * h
            e = np.exp(lh)
            small = np.abs(lh) < 1e-4
            lam = np.where(small, 1.0, self.lam)
            phi1 = np.where(small, h * (1 + lh / 2 + lh**2 / 6), (e - 1) / lam)
            phi2 = np.where(small, h * (0.5 + lh / 6 + lh**2 / 24), (e - 1 - lh) / (lam**2 * h))
            z = e * z + phi1 * (Bt[:, :2] @ wa + Bt[:, 2:] @ u) + phi2 * (Bt[:, :2] @ (wb - wa))
        self.z = z
        self.k += 1
        self._arrivals(self.k * self.Ts)
        return (self.V @ z).real


def _force(k: int) -> tuple[float, float]:
    return 900.0 * math.sin(0.05 * k) + 400.0 * math.sin(0.7 * k), -700.0 * math.cos(0.031 * k) + 900.0 * math.sin(k)


@pytest.mark.parametrize("road, delay, n", [
    ("random", DelaySchedule(), 3000),
    ("random", DelaySchedule(kind="random", lo=2e-3, hi=12e-3, seed=4), 2000),
    ("bump", DelaySchedule(), 1500),
    ("bump", DelaySchedule(kind="zero"), 1300),
])
def test_integrator_agrees_with_the_numpy_per_interval_one(cfg, road, delay, n):
    v = cfg.vehicle
    rd = RandomRoad.generate("B", speed=v.speed, duration=4.0, seed=11) if road == "random" else Bump(speed=v.speed)
    fast, ref = PlantEmulator(v, rd, delay, 1e-3, 1500.0), _NumpyIntervalPlant(v, rd, delay, 1e-3, 1500.0)
    xs, rs = [], []
    for k in range(n):
        a, (f, sat) = fast.sample(), ref.force()
        assert np.array_equal(a.force_applied, f) and a.saturated == sat
        assert fast.command(k, _force(k)) == ref.command(k, np.array(_force(k)))
        fast.advance()
        xs.append(fast.x.copy())
        rs.append(ref.advance())
    xs, rs = np.array(xs), np.array(rs)
    scale = np.abs(rs).max(axis=0)
    assert np.max(np.abs(xs - rs) / scale) < 1e-11


def test_constant_road_path_equals_the_generic_interval_path(cfg):
    """The jump sums of a piecewise-constant road step, with and without the generic interval walk: the
    same road declared smooth everywhere (a road's ``smooth_windows()``, which the emulator asks for) takes
    the first-order-hold walk over every interval, one sub-step per event interval (``max_substep`` 1 s),
    with zero ramps."""
    v = cfg.vehicle
    road = RandomRoad.generate("C", speed=v.speed, duration=2.0, seed=3)
    smooth = copy.copy(road)                 # still a RandomRoad: the same velocity look-up and knots
    object.__setattr__(smooth, "smooth_windows", lambda: [(-math.inf, math.inf)])   # (a frozen dataclass)
    a = PlantEmulator(v, road, DelaySchedule(), 1e-3, 1500.0)
    b = PlantEmulator(v, smooth, DelaySchedule(), 1e-3, 1500.0, max_substep=1.0)
    assert a.modal_form().smooth == () and b.modal_form().smooth == ((-math.inf, math.inf),) * 2
    for k in range(1500):
        a.sample(), b.sample()
        a.command(k, _force(k)), b.command(k, _force(k))
        a.advance(), b.advance()
        assert np.allclose(a.x, b.x, rtol=0, atol=1e-15 * (1 + np.abs(b.x).max()))


def test_all_modes_fallback_agrees_with_the_conjugate_pairs(cfg, monkeypatch):
    """An eigen-decomposition whose complex modes are not in exact conjugate pairs (one eigenvector turned
    by a phase: still an eigenvector) makes the emulator integrate every mode (weight 1, ``x = Re(V z)``):
    the same states as one mode of each pair (weight 2)."""
    v = cfg.vehicle
    road = RandomRoad.generate("B", speed=v.speed, duration=1.0, seed=5)
    a = PlantEmulator(v, road, DelaySchedule(), 1e-3, 1500.0)
    assert len(a.modal_form().lam) == 4   # four complex pairs: body heave, pitch, two wheel hops
    eig = np.linalg.eig

    def unpaired(A):
        lam, V = eig(A)
        V = V.copy()
        V[:, int(np.flatnonzero(lam.imag)[0])] *= np.exp(0.25j)
        return lam, V

    with monkeypatch.context() as m:
        m.setattr(np.linalg, "eig", unpaired)
        b = PlantEmulator(v, road, DelaySchedule(), 1e-3, 1500.0)
    assert len(b.modal_form().lam) == 8
    for k in range(800):
        a.sample(), b.sample()
        a.command(k, _force(k)), b.command(k, _force(k))
        a.advance(), b.advance()
    assert np.allclose(a.x, b.x, rtol=1e-12, atol=1e-15)


def test_commands_keep_the_arrival_order_of_a_stable_sort(cfg):
    plant = PlantEmulator(cfg.vehicle, Bump(), DelaySchedule(kind="random", lo=0.0, hi=5e-3, seed=2), 1e-3, 1500.0)
    rng = np.random.default_rng(SEED + 7)
    keys = []
    for j in rng.permutation(200):
        a = plant.command(int(j), [float(j), -float(j)])
        keys.append((a, int(j)))
    assert [(a, j) for a, j, _ in plant.pending()] == sorted(keys)
    with pytest.raises(ValueError, match="expected 2 forces"):
        plant.command(0, [1.0, 2.0, 3.0])
    car = half_car(cfg.vehicle)
    assert plant.A.shape == car.A.shape


# ---------------------------------------------------------------------------------------------- runner
@pytest.mark.parametrize("plant_impl", ["python", "c"])
def test_runner_lean_paths_equal_the_typed_calls(tmp_path, plant_impl):
    """The plant node's lean encode/decode (no frame dataclasses) and the plain lockstep loop write the
    same files as a run whose codec overrides encode() and decode() (which the node then calls)."""
    from hil.runner import run_scenario
    from hil.scenario import Scenario

    calls = {"encode": 0, "decode": 0}

    class Spy(Codec):
        def encode(self, value, counter=None):
            calls["encode"] += 1
            return super().encode(value, counter)

        def decode(self, message, monitor=None, now=None):
            calls["decode"] += 1
            return super().decode(message, monitor, now)

    sc = Scenario(controller=DATA / "gain_pang2019_I.json", road="random", duration=0.3, label="I")
    runs = [run_scenario(sc, runs_dir=tmp_path, name=f"r{i}", plant_impl=plant_impl, firmware_impl="c",
                         codec_factory=f) for i, f in enumerate((Codec, Spy))]
    assert calls["encode"] >= 300 and calls["decode"] >= 300
    a, b = (r.run_dir for r in runs)
    assert (a / "signals.csv").read_bytes() == (b / "signals.csv").read_bytes()
    asc = [[ln for ln in (d / "can.asc").read_text().splitlines() if not ln.startswith(("date ", "Begin Triggerblock"))]
           for d in (a, b)]
    assert asc[0] == asc[1] and len(asc[0]) > 600
    assert runs[0].metrics["e2e"] == runs[1].metrics["e2e"]
