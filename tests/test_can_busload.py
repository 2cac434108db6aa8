"""Worst-case bus load: formulas against hand-computed values, and config validation."""

from __future__ import annotations

import math

import pytest

from can_bus.busload import (
    FD_LENGTHS,
    bus_load,
    check_bus_load,
    classic_frame_bits,
    classic_repack,
    fd_frame_bits,
    frame_time_s,
)
from codegen.sizing import compare, format_table
from suspension_core.config import DEFAULT_CONFIG, load_config, parse_config
from suspension_core.errors import ConfigError
from suspension_core.params import CanConfig


def test_classic_bits_hand_computed():
    # 8 bytes: 47 + 64 + floor(97 / 4) = 47 + 64 + 24
    assert classic_frame_bits(8) == 135
    # 6 bytes: 47 + 48 + floor(81 / 4) = 115;  0 bytes: 47 + floor(33 / 4) = 55
    assert classic_frame_bits(6) == 115 and classic_frame_bits(0) == 55
    assert classic_frame_bits(8, extended=True) == 67 + 64 + (54 + 64 - 1) // 4 == 160
    with pytest.raises(ValueError):
        classic_frame_bits(9)


def test_fd_bits_hand_computed_for_the_sensor_frame():
    # 48 bytes, CRC-21: nominal 17 + 4 + 13 = 34;
    # data 1 + 4 + 384 + (floor((22 + 384 - 1) / 4) - 4 = 97) + 4 + 21 + ceil(25 / 4) = 7  -> 518
    b = fd_frame_bits(48)
    assert (b.nominal, b.data) == (34, 518)
    # at 1 Mbit/s / 2 Mbit/s: 34 us + 259 us
    assert frame_time_s(48, fd=True, bitrate_bps=1e6, data_bitrate_bps=2e6) == pytest.approx(293e-6)
    # 8 bytes, CRC-17: data 1 + 4 + 64 + (floor(85 / 4) - 4 = 17) + 4 + 17 + 6 = 113
    assert fd_frame_bits(8).data == 113
    with pytest.raises(ValueError):
        fd_frame_bits(40)


@pytest.mark.parametrize("p", FD_LENGTHS)
def test_fd_bound_dominates_bordoloi_samii(p):
    # Bordoloi & Samii (RTSS 2014): 32 nominal bits + (28 + 5 ceil((p - 16) / 64) + 10 p) data bits
    b = fd_frame_bits(p)
    assert b.nominal >= 32
    assert b.data >= 28 + 5 * math.ceil((p - 16) / 64) + 10 * p
    assert b.data - (28 + 5 * math.ceil((p - 16) / 64) + 10 * p) <= 8   # and stays close to it


def test_bus_load_of_the_dbc_at_1khz():
    bl = bus_load(rate_hz=1000.0, bitrate_bps=1_000_000, data_bitrate_bps=2_000_000)
    by = {f.name: f for f in bl.frames}
    assert by["PlantSensors"].load == pytest.approx(0.293)
    assert by["ActuatorCmd"].time_s == pytest.approx((34 + fd_frame_bits(6).data / 2) * 1e-6)
    assert by["CtrlStatus"].rate_hz == 100.0 and by["PlantStatus"].rate_hz == 100.0
    assert bl.total == pytest.approx(0.293 + 0.0805 + 0.01105 + 0.00905)
    assert bl.total < 0.6


def test_classic_bus_refuses_fd_frames():
    with pytest.raises(ConfigError, match="PlantSensors .48 bytes. needs CAN FD"):
        bus_load(rate_hz=1000.0, bitrate_bps=1_000_000, fd=False)


def test_classic_repack_and_comparison():
    packed = {n: d for n, d, _ in classic_repack()}
    # nine 4-byte signals and the 2-byte VehicleSpeed: one classic frame carries a 4-byte signal and the speed
    assert packed["PlantSensors"] == (8,) + (6,) * 9 and packed["ActuatorCmd"] == (6,)
    rows = {r.option.label: r for r in compare(rate_hz=1000.0)}
    assert not rows["classic 1 Mbit/s, DBC signals repacked"].ok
    assert rows["classic 1 Mbit/s, DBC signals repacked"].load == pytest.approx(
        (10 * 115 + 135 + 0.1 * (135 + 115) + 0.1 * 135) / 1000)
    assert not rows["classic 500 kbit/s, 16-bit sensor signals"].ok
    assert rows["classic 1 Mbit/s, 16-bit sensor signals"].force_per_lsb > 100 * rows[
        "CAN FD 1 Mbit/s / 2 Mbit/s"].force_per_lsb
    assert rows["CAN FD 1 Mbit/s / 2 Mbit/s"].ok
    table = format_table(compare())
    assert "| CAN FD 1 Mbit/s / 2 Mbit/s | 2.2 | 39.4 % | yes |" in table


def _cfg_table(**over):
    import tomllib
    data = tomllib.loads(DEFAULT_CONFIG.read_text())
    data["can"].update(over)
    return data


def _load(data):
    """The schema (suspension_core), then the bus-load check the CLI runs on every configuration."""
    check_bus_load(parse_config(data).can)


def test_shipped_config_validates():
    cfg = load_config()
    assert cfg.can.fd and cfg.can.data_bitrate_bps == 2_000_000
    assert check_bus_load(cfg.can).total < cfg.can.max_bus_load


@pytest.mark.parametrize("over,needle", [
    ({"rate_hz": 2000.0}, "78.7 %"),
    ({"data_bitrate_bps": 1_000_000}, "%"),
    ({"bitrate_bps": 500_000, "rate_hz": 1500.0}, "%"),
])
def test_validation_refuses_load_above_60_percent(over, needle):
    with pytest.raises(ConfigError) as exc:
        _load(_cfg_table(**over))
    msg = str(exc.value)
    assert needle in msg and "60 %" in msg and "can.max_bus_load" in msg and "\n" not in msg


def test_validation_refuses_classic_bus_and_bad_limits():
    with pytest.raises(ConfigError, match=r"can.fd = false: frame PlantSensors \(48 bytes\) needs CAN FD"):
        _load(_cfg_table(fd=False))
    with pytest.raises(ConfigError, match=r"can.max_bus_load = 0.7: expected <= 0.6"):
        parse_config(_cfg_table(max_bus_load=0.7))
    with pytest.raises(ConfigError, match="can.data_bitrate_bps = 500000: expected >= can.bitrate_bps"):
        parse_config(_cfg_table(data_bitrate_bps=500_000))
    # a tighter limit of the user's own is honoured
    with pytest.raises(ConfigError, match="39.4 % .* exceeds can.max_bus_load = 30 %"):
        check_bus_load(CanConfig(bitrate_bps=1_000_000, rate_hz=1000.0, max_bus_load=0.3))
