"""The DBC loads strictly; every frame round-trips; out-of-range values are refused."""

from __future__ import annotations

import dataclasses
import math

import cantools
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from can_bus.codec import Codec, from_raw, to_raw
from can_bus.e2e import PROFILES, crc8
from can_bus.frames import FRAME_TYPES, ActuatorCmd, CtrlMode, CtrlStatus, PlantSensors, PlantStatus
from can_bus.layout import DBC_PATH, FORCE_LSB, SignalKind, frame_layout, load_database, raw_limits
from can_bus.specs import message_spec
from codegen.sizing import (
    ENVELOPE,
    RESOLUTION_FRACTION,
    SENSOR_SIGNALS,
    STATE_SIGNALS,
    gain_limits,
    lsb_force_sensitivity,
)
from suspension_core.errors import ArtifactError, SignalRangeError

SEED = settings(derandomize=True, max_examples=60, deadline=None)
DB = cantools.database.load_file(str(DBC_PATH), strict=True)


def test_dbc_loads_strictly_with_expected_frames():
    names = {m.name: m for m in DB.messages}
    assert set(names) == {"ActuatorCmd", "PlantSensors", "CtrlStatus", "PlantStatus"}
    assert (names["ActuatorCmd"].frame_id, names["ActuatorCmd"].length) == (0x100, 6)
    assert (names["PlantSensors"].frame_id, names["PlantSensors"].length) == (0x110, 48)
    assert all(m.is_fd and not m.is_extended_frame for m in DB.messages)
    # every frame starts with the E2E header
    for m in DB.messages:
        assert [s.name for s in m.signals[:2]] == ["Crc", "Counter"]
        assert m.comment
        assert all(s.comment for s in m.signals)


def test_strict_loading_refuses_overlapping_signal(tmp_path):
    text = DBC_PATH.read_text().replace(" SG_ ForceR : 32|16@1-", " SG_ ForceR : 24|16@1-")
    bad = tmp_path / "bad.dbc"
    bad.write_text(text)
    with pytest.raises(ArtifactError, match="bad.dbc"):
        load_database(bad)


def test_mode_value_table_matches_enum():
    for name in ("ActuatorCmd", "CtrlStatus"):
        choices = DB.get_message_by_name(name).get_signal_by_name("Mode").choices
        assert {int(k): str(v) for k, v in choices.items()} == {m.value: m.name for m in CtrlMode}


def test_sensor_ranges_cover_envelope_and_resolution_beats_force_lsb():
    sensors = DB.get_message_by_name("PlantSensors")
    for name in SENSOR_SIGNALS:
        s = sensors.get_signal_by_name(name)
        assert s.maximum >= 5 * ENVELOPE[name] and -s.minimum >= 5 * ENVELOPE[name], name
        assert s.unit in ("m", "m/s") and s.is_signed and s.offset == 0
        # the gain class the scalings serve: one LSB may move the force by 1/20 force LSB, i.e. 5e6 N/m on a
        # deflection, 5e5 N s/m on a velocity -- 2.5x the old fixed bound of 2e5 per SI unit
        assert gain_limits()[name] == pytest.approx(RESOLUTION_FRACTION * FORCE_LSB / s.scale)
        assert gain_limits()[name] >= (5e6 if s.unit == "m" else 5e5) * (1 - 1e-12), name
    f = DB.get_message_by_name("ActuatorCmd").get_signal_by_name("ForceF")
    assert f.scale == FORCE_LSB and f.maximum >= 2 * ENVELOPE["ForceF"] and f.unit == "N"


def test_lsb_force_sensitivity_hand_computed():
    K = np.zeros((2, 8))
    K[0, 0] = 1.0e5        # N/m on zsf - zuf, LSB 1e-9 m -> 1e-4 N
    K[1, 3] = -2.0e4       # N s/m on dzsr, LSB 1e-8 m/s -> 2e-4 N
    s = lsb_force_sensitivity(K, road_gain=[3.0e4, 0.0])   # N s/m on dzrf -> 3e-4 N
    assert s.signals == SENSOR_SIGNALS
    assert s.force_per_lsb[0] == pytest.approx(1e-4) and s.force_per_lsb[3] == pytest.approx(2e-4)
    assert s.worst_signal == "RoadVelF" and s.worst == pytest.approx(3e-4)
    assert s.total == pytest.approx(4e-4)           # row 0: 1e-4 + 3e-4
    assert s.ok and s.ratio == pytest.approx(3e-3) and s.failure() is None
    assert s.gain_per_signal[0] == 1.0e5 and s.gain_per_signal[3] == 2.0e4 and s.units[0] == "m"
    assert lsb_force_sensitivity(np.full((2, 8), 3e5)).ok            # beyond the old 2e5 bound: 0.03 force LSB
    big = lsb_force_sensitivity(np.full((2, 8), 5.1e5))             # 5.1e-3 N per BodyVelF LSB > 5e-3 N
    assert not big.ok and big.worst_signal == "BodyVelF"
    assert big.failure().startswith("sensor resolution: one LSB of PlantSensors.BodyVelF (1e-08 m/s) moves the "
                                    "force by 0.0051 N = 0.051 force LSB")
    deflection = np.zeros((2, 8))
    deflection[1, 5] = 4.9e6                                          # 4.9e-3 N per TyreDeflR LSB: within
    assert lsb_force_sensitivity(deflection).ok
    deflection[1, 5] = 5.2e6
    assert lsb_force_sensitivity(deflection).failure().split(":")[1].strip().startswith(
        "one LSB of PlantSensors.TyreDeflR (1e-09 m)")
    with pytest.raises(ValueError, match="shape"):
        lsb_force_sensitivity(np.zeros((2, 10)))


def _value_for(cls, getter):
    msg = DB.get_message_by_name(cls.FRAME)
    kwargs = {}
    for f in dataclasses.fields(cls):
        sig = msg.get_signal_by_name(f.metadata["signal"])
        v = getter(sig)
        if f.type == "CtrlMode":
            v = CtrlMode(int(v))
        elif f.type == "bool":
            v = bool(int(v))
        elif f.type == "int":
            v = int(v)
        kwargs[f.name] = v
    return cls(**kwargs)


@pytest.mark.parametrize("name", sorted(FRAME_TYPES))
@pytest.mark.parametrize("end", ["minimum", "maximum"])
def test_round_trip_at_range_ends(name, end):
    cls = FRAME_TYPES[name]
    codec = Codec()
    value = _value_for(cls, lambda s: getattr(s, end))
    out = codec.decode(codec.encode(value))
    assert out.valid and out.name == name
    msg = DB.get_message_by_name(name)
    for f in dataclasses.fields(cls):
        sig = msg.get_signal_by_name(f.metadata["signal"])
        assert abs(float(getattr(out.value, f.name)) - float(getattr(value, f.name))) <= sig.scale / 2 + 1e-15
        raw = out.raw[sig.name]
        lo = -(1 << (sig.length - 1)) if sig.is_signed else 0
        hi = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
        if sig.name != "Mode":
            assert raw == (lo if end == "minimum" else hi)
    # a decoded value re-encodes to the same bytes (no float creep past the range ends)
    again = Codec().encode(out.value)
    assert bytes(again.data) == bytes(codec.encode(value, counter=0).data)


def _floats(sig):
    return st.floats(min_value=sig.minimum, max_value=sig.maximum, allow_nan=False)


def _strategy(cls):
    msg = DB.get_message_by_name(cls.FRAME)
    parts = {}
    for f in dataclasses.fields(cls):
        sig = msg.get_signal_by_name(f.metadata["signal"])
        if f.type == "CtrlMode":
            parts[f.name] = st.sampled_from(list(CtrlMode))
        elif f.type == "bool":
            parts[f.name] = st.booleans()
        elif f.type == "int":
            parts[f.name] = st.integers(int(sig.minimum), int(sig.maximum))
        else:
            parts[f.name] = _floats(sig)
    return st.builds(cls, **parts)


@pytest.mark.parametrize("cls", [PlantSensors, ActuatorCmd, CtrlStatus, PlantStatus], ids=lambda c: c.FRAME)
def test_round_trip_hypothesis(cls):
    codec = Codec()
    msg = DB.get_message_by_name(cls.FRAME)

    @SEED
    @given(_strategy(cls))
    def check(value):
        m = codec.encode(value)
        assert m.is_fd and len(m.data) == msg.length
        out = codec.decode(m)
        assert out.valid
        for f in dataclasses.fields(cls):
            sig = msg.get_signal_by_name(f.metadata["signal"])
            assert abs(float(getattr(out.value, f.name)) - float(getattr(value, f.name))) <= sig.scale
        assert from_raw(cls.FRAME, to_raw(value)) == out.value

    check()


@pytest.mark.parametrize("signal,field_name", [("ForceF", "uf"), ("ForceR", "ur")])
def test_out_of_range_raises_naming_signal_value_and_range(signal, field_name):
    codec = Codec()
    for bad in (3276.8, -3276.9, 1e9, math.nan, math.inf):
        kwargs = {"uf": 0.0, "ur": 0.0, "mode": CtrlMode.ACTIVE, field_name: bad}
        with pytest.raises(SignalRangeError) as exc:
            codec.encode(ActuatorCmd(**kwargs))
        msg = str(exc.value)
        assert f"ActuatorCmd.{signal}" in msg and "-3276.8" in msg and "3276.7" in msg and "N" in msg
        assert "\n" not in msg
    # the sender's counter is untouched by a refused frame
    assert codec.sender("ActuatorCmd").next_counter == 0


def test_out_of_range_sensor_and_integer_signals():
    codec = Codec()
    good = PlantSensors.from_states([0.0] * 8, 0.0, 0)
    with pytest.raises(SignalRangeError, match=r"PlantSensors.SuspDeflF = 2.2 m: outside"):
        codec.encode(PlantSensors(2.2, *good.states[1:], 0.0, 0))
    with pytest.raises(SignalRangeError, match="SampleStep = -1"):
        codec.encode(PlantSensors(*good.states, 0.0, -1))
    with pytest.raises(SignalRangeError, match="DelayUs = 65536"):
        codec.encode(PlantStatus(step=0, delay_us=65536, sat_front=False, sat_rear=False))
    with pytest.raises(SignalRangeError, match="CrcErrors = 2.5: expected an integer"):
        codec.encode(CtrlStatus(CtrlMode.INIT, 2.5, 0, 0, 0, 0))
    with pytest.raises(SignalRangeError, match=r"ForceF = raw 32768"):
        codec.encode_raw("ActuatorCmd", {"ForceF": 32768, "ForceR": 0, "Mode": 1})


def test_decode_raw_integers_and_undefined_mode():
    codec = Codec()
    m = codec.encode(ActuatorCmd(uf=-1500.0, ur=0.3, mode=CtrlMode.FAIL_SAFE))
    raw = codec.decode_raw(m)
    assert (raw["ForceF"], raw["ForceR"], raw["Mode"], raw["Counter"]) == (-15000, 3, 2, 0)
    # raw mode 3 is not in the value table: refused on decode even with a valid CRC
    m3 = codec.encode_raw("ActuatorCmd", {"ForceF": 0, "ForceR": 0, "Mode": 2})
    data = bytearray(m3.data)
    data[1] |= 0x30
    data[0] = crc8(bytes(data), PROFILES["ActuatorCmd"])
    m3.data = data
    with pytest.raises(SignalRangeError, match="ActuatorCmd.Mode = 3"):
        codec.decode(m3)


def test_states_in_model_order():
    x = [0.01, -0.02, 0.3, -0.4, 0.005, -0.006, 0.7, -0.8]
    s = PlantSensors.from_states(x, 0.5, 7)
    assert s.states == tuple(x) and s.road_vel_f == 0.5 and s.sample_step == 7
    codec = Codec()
    raw = codec.decode_raw(codec.encode(s))
    assert [raw[n] for n in STATE_SIGNALS] == [10_000_000, -20_000_000, 30_000_000, -40_000_000,
                                               5_000_000, -6_000_000, 70_000_000, -80_000_000]


def test_frame_layout_is_the_table_the_codec_specs_are_built_on():
    """can_bus.layout's public table (what the compiled engine reads) and the codec's specs agree field by field."""
    kinds = {"float": SignalKind.FLOAT, "int": SignalKind.INT, "bool": SignalKind.BOOL, "CtrlMode": SignalKind.MODE}
    for msg in load_database().messages:
        lay, sp = frame_layout(msg), message_spec(msg)
        cls = FRAME_TYPES[msg.name]
        assert [(s.field, s.signal, s.kind) for s in lay.signals] == [
            (f.name, f.metadata["signal"], kinds[f.type]) for f in dataclasses.fields(cls)]
        assert (lay.name, lay.frame_id, lay.length, lay.simple) == (sp.name, sp.frame_id, sp.length, sp.simple)
        assert (lay.extended, lay.fd, lay.brs) == (False, True, True) == tuple(bool(x) for x in sp.msg_args[1:])
        for s, (fname, spec, kind) in zip(lay.signals, sp.fields, strict=True):
            assert (s.field, s.signal, s.start, s.length, s.signed, s.identity, s.kind, s.lo, s.hi, s.div,
                    s.range_text) == (fname, spec.name, spec.start, spec.length, spec.signed, spec.identity, kind,
                                      spec.lo, spec.hi, spec.div, spec.rng)
            assert s.range_checked == ((s.lo, s.hi) != raw_limits(spec.sig))
    uf, _ur, mode = frame_layout(load_database().get_message_by_name("ActuatorCmd")).signals
    assert (uf.start, uf.length, uf.div, uf.lo, uf.hi, uf.range_checked, uf.range_text) == (
        16, 16, 10, -32768, 32767, False, "[-3276.8, 3276.7] N")
    assert (mode.start, mode.length, mode.identity, mode.lo, mode.hi, mode.range_checked) == (12, 2, True, 0, 2, True)


def test_generated_c_source_covers_the_fd_frames(tmp_path):
    from cantools.database.can.c_source import generate
    header, source, *_ = generate(DB, "suspension", "suspension.h", "suspension.c", "suspension_fuzzer.c")
    assert "SUSPENSION_PLANT_SENSORS_LENGTH (48u)" in header
    assert "suspension_actuator_cmd_pack" in source
