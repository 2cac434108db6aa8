"""E2E profile 2: CRC parameters, sender, and the monitor catching each kind of corruption."""

from __future__ import annotations

import random

import crccheck
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from can_bus.codec import Codec
from can_bus.e2e import (
    CRC8_CHECK,
    CRC8_INIT,
    CRC8_POLY,
    CRC8_REFLECT,
    CRC8_XOR_OUT,
    PROFILES,
    E2EMonitor,
    E2EProfile,
    E2ESender,
    E2EStatus,
    crc8,
    crc8h2f,
)
from can_bus.frames import ActuatorCmd, CtrlMode, PlantSensors
from can_bus.layout import DBC_PATH

SEED = settings(derandomize=True, max_examples=80, deadline=None)
P = PROFILES["ActuatorCmd"]


def test_crc_parameters_match_the_library():
    """The constants define the library's CRC-8H2F: crccheck's generic CRC built from them computes what its
    AUTOSAR CRC-8 computes, on the check string and on random data."""
    lib = crccheck.crc.Crc8Autosar
    ours = crccheck.crc.Crc(8, CRC8_POLY, initvalue=CRC8_INIT, reflect_input=CRC8_REFLECT,
                            reflect_output=CRC8_REFLECT, xor_output=CRC8_XOR_OUT)
    rng = random.Random(7)
    randoms = [rng.randbytes(rng.randrange(1, 65)) for _ in range(200)]
    for data in [b"", b"123456789", bytes(64), b"\xff" * 64] + randoms:
        assert ours.calc(data) == lib.calc(data) == crc8h2f(data), data
    assert lib.calc(b"123456789") == CRC8_CHECK == 0xDF


def test_profile2_crc_hand_computed():
    # CRC-8H2F over bytes 1..n-1 then DataIDList[counter]; counter 0 -> data ID 0x10
    payload = bytes([0x00, 0x00, 0x01, 0x02, 0x03, 0x04])
    expected = crccheck.crc.Crc8Autosar.calc(bytes([0x00, 0x01, 0x02, 0x03, 0x04, 0x10]))
    assert crc8(payload, P) == expected


def test_data_ids_match_dbc_and_are_unique():
    import cantools
    db = cantools.database.load_file(str(DBC_PATH), strict=True)
    seen = set()
    for m in db.messages:
        p = PROFILES[m.name]
        ids = tuple(int(t, 0) for t in m.dbc.attributes["E2EDataIDs"].value.split(","))
        assert ids == p.data_ids and (p.frame_id, p.length) == (m.frame_id, m.length)
        assert m.dbc.attributes["E2EProfile"].value == "P02"
        assert not seen & set(ids)
        seen |= set(ids)


def test_sender_counts_modulo_16_and_keeps_high_nibble():
    tx = E2ESender(P)
    counters = []
    for _ in range(20):
        f = tx.protect(bytes([0, 0x20, 0, 0, 0, 0]))
        counters.append(f[1] & 0x0F)
        assert f[1] & 0xF0 == 0x20 and f[0] == crc8(f, P)
    assert counters == [i % 16 for i in range(20)]


def _stream(n, start=0):
    tx = E2ESender(P, start=start)
    return [tx.protect(bytes(6)) for _ in range(n)]


def test_clean_stream_is_ok():
    rx = E2EMonitor(P, timeout_s=0.0015)
    results = [rx.check(f, now=i * 0.001) for i, f in enumerate(_stream(40))]
    assert results[0].status is E2EStatus.INITIAL
    assert all(r.status is E2EStatus.OK for r in results[1:])
    c = rx.counters
    assert (c.received, c.valid, c.crc_errors, c.counter_jumps, c.repeated_counters, c.timeouts) == (40, 40, 0, 0, 0, 0)


@SEED
@given(st.integers(0, 5), st.integers(0, 7))
def test_bad_crc_detected_for_any_single_bit_flip(byte, bit):
    frames = _stream(3)
    bad = bytearray(frames[1])
    bad[byte] ^= 1 << bit
    rx = E2EMonitor(P, timeout_s=1.0)
    assert rx.check(frames[0], 0.0).valid
    r = rx.check(bytes(bad), 0.001)
    assert r.status is E2EStatus.WRONG_CRC and not r.valid
    assert rx.check(frames[1], 0.002).status is E2EStatus.OK    # the intact frame is still in sequence
    assert rx.counters.crc_errors == 1


def test_wrong_data_id_is_a_crc_error():
    other = E2EProfile("ActuatorCmd", 0x100, 6, PROFILES["PlantSensors"].data_ids)
    f = E2ESender(other).protect(bytes(6))
    r = E2EMonitor(P, timeout_s=1.0).check(f, 0.0)
    assert r.status is E2EStatus.WRONG_CRC


def test_wrong_length_is_a_crc_error():
    rx = E2EMonitor(P, timeout_s=1.0)
    assert rx.check(bytes(5), 0.0).status is E2EStatus.WRONG_CRC
    assert rx.counters.crc_errors == 1


@pytest.mark.parametrize("skip,status", [(1, E2EStatus.OK_SOME_LOST), (2, E2EStatus.OK_SOME_LOST),
                                         (3, E2EStatus.WRONG_SEQUENCE), (14, E2EStatus.WRONG_SEQUENCE)])
def test_skipped_counter(skip, status):
    frames = _stream(20)
    rx = E2EMonitor(P, timeout_s=1.0, max_delta_counter=3)
    rx.check(frames[0], 0.0)
    r = rx.check(frames[1 + skip], 0.001)
    assert r.status is status and r.lost == skip
    assert r.valid == (status is E2EStatus.OK_SOME_LOST)
    assert rx.counters.counter_jumps == 1 and rx.counters.lost_frames == skip
    # resynchronised: the next frame in sequence is OK again
    assert rx.check(frames[2 + skip], 0.002).status is E2EStatus.OK


def test_counter_wraps_without_a_jump():
    frames = _stream(3, start=14)     # counters 14, 15, 0
    rx = E2EMonitor(P, timeout_s=1.0)
    assert [rx.check(f, i * 1e-3).status for i, f in enumerate(frames)] == \
        [E2EStatus.INITIAL, E2EStatus.OK, E2EStatus.OK]


def test_repeated_counter():
    frames = _stream(3)
    rx = E2EMonitor(P, timeout_s=1.0)
    rx.check(frames[0], 0.0)
    rx.check(frames[1], 0.001)
    r = rx.check(frames[1], 0.002)
    assert r.status is E2EStatus.REPEATED and not r.valid
    assert rx.counters.repeated_counters == 1 and rx.counters.valid == 2
    assert rx.check(frames[2], 0.003).status is E2EStatus.OK


def test_timeout_counted_once_per_episode():
    frames = _stream(4)
    rx = E2EMonitor(P, timeout_s=0.005)
    rx.check(frames[0], 0.000)
    assert not rx.poll(0.004)
    assert rx.poll(0.0051) and rx.poll(0.008)          # same episode
    assert rx.counters.timeouts == 1
    r = rx.check(frames[1], 0.010)                      # late but valid: episode ends
    assert r.valid and r.timed_out
    assert rx.counters.timeouts == 1
    r = rx.check(frames[2], 0.020)                      # second episode, seen only on arrival
    assert r.timed_out and rx.counters.timeouts == 2
    assert not rx.check(frames[3], 0.021).timed_out


def test_invalid_frames_do_not_refresh_the_timeout():
    frames = _stream(3)
    rx = E2EMonitor(P, timeout_s=0.005)
    rx.check(frames[0], 0.0)
    rx.check(frames[0], 0.004)                          # repeated: not a refresh
    assert rx.poll(0.006) and rx.counters.timeouts == 1


def test_codec_decode_uses_monitor():
    tx, rx_codec = Codec(), Codec()
    mon = E2EMonitor(PROFILES["ActuatorCmd"], timeout_s=0.002)
    msgs = [tx.encode(ActuatorCmd(float(i), -float(i), CtrlMode.ACTIVE)) for i in range(4)]
    assert rx_codec.decode(msgs[0], mon, now=0.0).valid
    d = rx_codec.decode(msgs[0], mon, now=0.001)
    assert d.e2e.status is E2EStatus.REPEATED and d.value is None
    corrupted = msgs[1]
    corrupted.data = bytearray(corrupted.data)
    corrupted.data[3] ^= 0x80
    d = rx_codec.decode(corrupted, mon, now=0.0015)
    assert d.e2e.status is E2EStatus.WRONG_CRC and d.value is None and not d.valid
    d = rx_codec.decode(msgs[3], mon, now=0.0019)
    assert d.e2e.status is E2EStatus.OK_SOME_LOST and d.value == ActuatorCmd(3.0, -3.0, CtrlMode.ACTIVE)
    c = mon.counters
    assert (c.crc_errors, c.repeated_counters, c.counter_jumps, c.timeouts) == (1, 1, 1, 0)
    with pytest.raises(ValueError, match="monitor of ActuatorCmd"):
        rx_codec.decode(tx.encode(PlantSensors.from_states([0.0] * 8, 0.0, 0)), mon)


def test_stateless_decode_checks_crc():
    codec = Codec()
    m = codec.encode(ActuatorCmd(1.0, 2.0, CtrlMode.INIT))
    assert codec.decode(m).e2e.status is E2EStatus.OK
    m.data = bytearray(m.data)
    m.data[0] ^= 0x01
    assert codec.decode(m).e2e.status is E2EStatus.WRONG_CRC
