"""Configuration: the shipped file holds Table 1; every bad file gives one line naming key and value, exit 2.

Bad configurations are made by mutating the parsed shipped config and writing it back as TOML under
``tmp_path`` (a tiny writer below; a round-trip test shows it reproduces the shipped config), so each
case differs from a valid file in exactly one place.
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from tomlcases import DROP, dumps, mutate

from suspension_core.config import DEFAULT_CONFIG, ProjectConfig, load_config, parse_config
from suspension_core.errors import ConfigError, SuspensionError

# ---------------------------------------------------------------------------------------------------------
# helpers


@pytest.fixture(scope="module")
def shipped() -> dict:
    return tomllib.loads(DEFAULT_CONFIG.read_text("utf-8"))


def write(tmp_path: Path, data: dict | str, name: str = "bad.toml") -> Path:
    f = tmp_path / name
    f.write_text(data if isinstance(data, str) else dumps(data), encoding="utf-8")
    return f


def assert_one_line_naming(msg: str, key: str, value: str | None) -> None:
    assert msg and len(msg.splitlines()) == 1 and msg == msg.strip(), f"not one line: {msg!r}"
    assert re.search(rf"(?<![\w.]){re.escape(key)}(?![\w])", msg), f"{key!r} not named in {msg!r}"
    if value is not None:
        assert value in msg, f"{value!r} not in {msg!r}"


# ---------------------------------------------------------------------------------------------------------
# the shipped configuration


def test_shipped_config_holds_table1():
    cfg = load_config()
    assert isinstance(cfg, ProjectConfig) and cfg.name == "pang2019"
    v = cfg.vehicle
    assert (v.ms, v.Iy, v.muf, v.mur, v.a, v.b) == (690.0, 1222.0, 40.0, 45.0, 1.3, 1.5)
    assert (v.kf, v.kr, v.cf, v.cr, v.ktf, v.ktr) == (18000.0, 22000.0, 1000.0, 1000.0, 200000.0, 200000.0)
    assert (v.g, v.speed_kmh) == (9.8, 45.0)
    assert all(isinstance(getattr(v, f), float) for f in ("ms", "Iy", "kf", "speed_kmh"))
    d = cfg.design
    assert (d.tau_min_ms, d.tau_max_ms, d.tau_min, d.tau_max) == (5.0, 10.0, 5e-3, 10e-3)
    assert (d.ms_min, d.ms_max) == pytest.approx((0.9 * 690, 1.1 * 690), rel=1e-15)
    assert (d.q1, d.zmax, d.umax) == (1.0, 0.1, 1500.0)
    assert d.q2 == pytest.approx(math.sqrt(1.3 * 1.5), rel=1e-15)
    # the energy-to-peak rows are on; the shipped bound is below the paper's bump energy
    # (hb 5 pi/2)^2 * 0.2 s = (0.7854)^2 * 0.2 = 0.12337 -> sqrt = 0.35124, for which the row-wise
    # bounds are jointly infeasible (see tests/test_synthesis.py)
    assert d.w_l2_bound == 0.05 and d.gh2
    assert d.w_l2_bound < math.sqrt((0.1 * 5 * math.pi / 2) ** 2 * 0.2)
    assert cfg.controller.Ts_ms == 1.0 and cfg.controller.Ts == 1e-3
    assert (cfg.can.bitrate_bps, cfg.can.data_bitrate_bps, cfg.can.fd) == (1_000_000, 2_000_000, True)
    # derived: static loads 4014.5 / 3580.5 N, preview delay 2.8/12.5 = 0.224 s
    assert v.static_tyre_loads() == pytest.approx((4014.5, 3580.5), abs=0.05)
    assert v.preview_delay == pytest.approx(0.224, rel=1e-14)
    # the spec hash is deterministic and covers vehicle + design only
    h = cfg.spec_hash()
    assert re.fullmatch(r"[0-9a-f]{64}", h) and h == load_config(DEFAULT_CONFIG).spec_hash()


def test_round_trip_through_the_test_writer(tmp_path, shipped):
    # the writer used for the bad files reproduces the shipped config exactly
    assert load_config(write(tmp_path, shipped, "same.toml")) == load_config()


def test_integers_are_accepted_for_numbers(tmp_path, shipped):
    cfg = load_config(write(tmp_path, mutate(shipped, "vehicle.ms", 690)))
    assert cfg.vehicle.ms == 690.0 and isinstance(cfg.vehicle.ms, float)
    assert parse_config(mutate(shipped, "design.w_l2_bound", "none")).design.gh2 is False


def test_config_error_is_a_value_error_with_exit_code_2():
    assert issubclass(ConfigError, ValueError) and issubclass(ConfigError, SuspensionError)
    assert ConfigError.exit_code == 2


# ---------------------------------------------------------------------------------------------------------
# bad values: (dotted key to change, new value, key the message must name, value text it must show)

HUGE = 10**400   # a TOML integer too large for a float

BAD = [
    # unknown keys, at top level and in sections
    pytest.param("colour", "red", "colour", "'red'", id="unknown-top-level"),
    pytest.param("vehicle.mass", 690.0, "vehicle.mass", "690.0", id="unknown-in-vehicle"),
    pytest.param("design.tau_ms", 7.5, "design.tau_ms", "7.5", id="unknown-in-design"),
    pytest.param("can.bitrate", 500000, "can.bitrate", "500000", id="unknown-in-can"),
    # missing keys (no value to show)
    pytest.param("vehicle.Iy", DROP, "vehicle.Iy", "missing", id="missing-Iy"),
    pytest.param("design.umax", DROP, "design.umax", "missing", id="missing-umax"),
    pytest.param("design", DROP, "design", "missing", id="missing-section"),
    pytest.param("name", DROP, "name", "missing", id="missing-name"),
    # wrong types
    pytest.param("vehicle.ms", "690", "vehicle.ms", "'690'", id="string-for-number"),
    pytest.param("vehicle.kf", True, "vehicle.kf", "True", id="bool-for-number"),
    pytest.param("design.tau_max_ms", False, "design.tau_max_ms", "False", id="bool-for-number-design"),
    pytest.param("can.bitrate_bps", True, "can.bitrate_bps", "True", id="bool-for-integer"),
    pytest.param("can.bitrate_bps", 1e6, "can.bitrate_bps", "1000000.0", id="float-for-integer"),
    pytest.param("can.fd", "yes", "can.fd", "'yes'", id="string-for-bool"),
    pytest.param("vehicle.a", [1.3], "vehicle.a", "[1.3]", id="list-for-number"),
    pytest.param("vehicle", 3, "vehicle", "3", id="number-for-section"),
    pytest.param("name", 2019, "name", "2019", id="number-for-name"),
    # non-physical values
    pytest.param("vehicle.ms", -690.0, "vehicle.ms", "-690.0", id="negative-mass"),
    pytest.param("vehicle.ms", 0.0, "vehicle.ms", "0.0", id="zero-mass"),
    pytest.param("vehicle.muf", -40.0, "vehicle.muf", "-40.0", id="negative-unsprung-mass"),
    pytest.param("vehicle.mur", 0, "vehicle.mur", "0", id="zero-unsprung-mass"),
    pytest.param("vehicle.Iy", -1222.0, "vehicle.Iy", "-1222.0", id="negative-inertia"),
    pytest.param("vehicle.kf", 0.0, "vehicle.kf", "0.0", id="zero-stiffness"),
    pytest.param("vehicle.kr", -22000.0, "vehicle.kr", "-22000.0", id="negative-stiffness"),
    pytest.param("vehicle.ktf", 0.0, "vehicle.ktf", "0.0", id="zero-tyre-stiffness"),
    pytest.param("vehicle.ktr", -200000.0, "vehicle.ktr", "-200000.0", id="negative-tyre-stiffness"),
    pytest.param("vehicle.cf", -1000.0, "vehicle.cf", "-1000.0", id="negative-damping"),
    pytest.param("vehicle.a", 0.0, "vehicle.a", "0.0", id="zero-lever-arm"),
    pytest.param("vehicle.g", -9.8, "vehicle.g", "-9.8", id="negative-gravity"),
    pytest.param("vehicle.speed_kmh", 0.0, "vehicle.speed_kmh", "0.0", id="zero-speed"),
    pytest.param("vehicle.speed_kmh", 400.0, "vehicle.speed_kmh", "400.0", id="speed-too-high"),
    pytest.param("design.tau_min_ms", -1.0, "design.tau_min_ms", "-1.0", id="negative-delay"),
    pytest.param("design.tau_min_ms", 12.0, "design.tau_min_ms", "12.0", id="tau-min-above-tau-max"),
    pytest.param("design.tau_max_ms", 4.0, "design.tau_min_ms", "4.0", id="tau-max-below-tau-min"),
    pytest.param("design.ms_min", 700.0, "design.ms_min", "700.0", id="mass-range-above-nominal"),
    pytest.param("design.ms_max", 680.0, "design.ms_max", "680.0", id="mass-range-below-nominal"),
    pytest.param("vehicle.ms", 800.0, "vehicle.ms", "800.0", id="nominal-above-mass-range"),
    pytest.param("vehicle.ms", 600.0, "vehicle.ms", "600.0", id="nominal-below-mass-range"),
    pytest.param("design.ms_min", -621.0, "design.ms_min", "-621.0", id="negative-mass-bound"),
    pytest.param("design.zmax", 0.0, "design.zmax", "0.0", id="zero-travel"),
    pytest.param("design.umax", -1500.0, "design.umax", "-1500.0", id="negative-force-limit"),
    pytest.param("design.q1", 0.0, "design.q1", "0.0", id="zero-weight"),
    pytest.param("controller.Ts_ms", 0.0, "controller.Ts_ms", "0.0", id="zero-sample-period"),
    pytest.param("can.max_bus_load", 0.9, "can.max_bus_load", "0.9", id="bus-load-limit-above-60"),
    pytest.param("name", "pang 2019", "name", "'pang 2019'", id="name-with-space"),
    pytest.param("name", "", "name", "''", id="empty-name"),
    # non-finite numbers
    pytest.param("vehicle.ms", math.inf, "vehicle.ms", "inf", id="inf-mass"),
    pytest.param("vehicle.kf", -math.inf, "vehicle.kf", "-inf", id="minus-inf-stiffness"),
    pytest.param("vehicle.Iy", math.nan, "vehicle.Iy", "nan", id="nan-inertia"),
    pytest.param("design.tau_max_ms", math.nan, "design.tau_max_ms", "nan", id="nan-delay"),
    pytest.param("design.w_l2_bound", math.inf, "design.w_l2_bound", "inf", id="inf-bound"),
    pytest.param("vehicle.ms", HUGE, "vehicle.ms", str(HUGE), id="integer-too-large-for-float"),
    # w_l2_bound: a positive number or "none"
    pytest.param("design.w_l2_bound", 0.0, "design.w_l2_bound", "0.0", id="zero-l2-bound"),
    pytest.param("design.w_l2_bound", -0.35, "design.w_l2_bound", "-0.35", id="negative-l2-bound"),
    pytest.param("design.w_l2_bound", math.nan, "design.w_l2_bound", "nan", id="nan-l2-bound"),
    pytest.param("design.w_l2_bound", "None", "design.w_l2_bound", "'None'", id="l2-bound-None"),
    pytest.param("design.w_l2_bound", "off", "design.w_l2_bound", "'off'", id="l2-bound-off"),
    pytest.param("design.w_l2_bound", "", "design.w_l2_bound", "''", id="l2-bound-empty"),
    pytest.param("design.w_l2_bound", True, "design.w_l2_bound", "True", id="l2-bound-bool"),
]


@pytest.mark.parametrize("dotted, value, key, shown", BAD)
def test_bad_config_file_gives_one_line_naming_key_and_value(tmp_path, shipped, dotted, value, key, shown):
    f = write(tmp_path, mutate(shipped, dotted, value))
    with pytest.raises(ConfigError) as ei:
        load_config(f)
    assert_one_line_naming(str(ei.value), key, shown)


@pytest.mark.parametrize("dotted, value, key, shown", BAD)
def test_bad_parsed_document_gives_the_same_error(shipped, dotted, value, key, shown):
    with pytest.raises(ConfigError) as ei:
        parse_config(mutate(shipped, dotted, value))
    assert_one_line_naming(str(ei.value), key, shown)


def test_cross_field_messages_name_both_sides(shipped):
    with pytest.raises(ConfigError) as ei:
        parse_config(mutate(shipped, "design.tau_min_ms", 12.0))
    assert_one_line_naming(str(ei.value), "design.tau_max_ms", "10.0")
    with pytest.raises(ConfigError) as ei:
        parse_config(mutate(shipped, "vehicle.ms", 800.0))
    assert_one_line_naming(str(ei.value), "design.ms_max", "759.0")


def test_unknown_key_with_a_newline_still_gives_one_line(tmp_path, shipped):
    text = DEFAULT_CONFIG.read_text("utf-8").replace("[vehicle]", '[vehicle]\n"m\\ns" = 690.0', 1)
    with pytest.raises(ConfigError) as ei:
        load_config(write(tmp_path, text))
    assert_one_line_naming(str(ei.value), "vehicle.'m\\ns'", "690.0")


@pytest.mark.parametrize("text", [
    pytest.param("name = \n", id="missing-value"),
    pytest.param("[vehicle\nms = 690.0\n", id="unclosed-table"),
    pytest.param("name = 'a'\nname = 'b'\n", id="duplicate-key"),
    pytest.param("name = \"pang2019\n", id="unterminated-string"),
    pytest.param("[vehicle]\nms = 690,0\n", id="decimal-comma"),
    pytest.param("[vehicle]\nms = " + "9" * 5000 + "\n", id="integer-beyond-4300-digits"),
])
def test_bad_toml_syntax(tmp_path, text):
    f = write(tmp_path, text)
    with pytest.raises(ConfigError) as ei:
        load_config(f)
    msg = str(ei.value)
    assert_one_line_naming(msg, "TOML", None)
    assert str(f) in msg


def test_not_utf8(tmp_path):
    f = tmp_path / "latin1.toml"
    f.write_bytes(DEFAULT_CONFIG.read_bytes().replace(b"# Pang", b"# Pa\xefng", 1))
    with pytest.raises(ConfigError) as ei:
        load_config(f)
    assert len(str(ei.value).splitlines()) == 1 and str(f) in str(ei.value)


@pytest.mark.parametrize("what", ["missing", "directory"])
def test_unreadable_file(tmp_path, what):
    f = tmp_path / "nope.toml"
    if what == "directory":
        f.mkdir()
    with pytest.raises(ConfigError) as ei:
        load_config(f)
    msg = str(ei.value)
    assert len(msg.splitlines()) == 1 and str(f) in msg and "cannot read" in msg


# ---------------------------------------------------------------------------------------------------------
# the console script


def _script() -> list[str]:
    exe = Path(sys.executable).with_name("suspension")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "suspension.cli"]


def run_cli(args: list[str], cwd: Path, entry: list[str] | None = None) -> subprocess.CompletedProcess:
    # check=False on purpose: the exit status is what is tested
    return subprocess.run((entry or [sys.executable, "-m", "suspension.cli"]) + args, cwd=cwd,
                          capture_output=True, text=True, timeout=60, check=False)


CLI_BAD = [
    pytest.param("vehicle.ms", -690.0, "vehicle.ms", id="negative-mass"),
    pytest.param("vehicle.ms", "690", "vehicle.ms", id="string-for-number"),
    pytest.param("vehicle.kf", True, "vehicle.kf", id="bool-for-number"),
    pytest.param("design.tau_min_ms", 12.0, "design.tau_min_ms", id="tau-min-above-tau-max"),
    pytest.param("design.ms_min", 700.0, "design.ms_min", id="mass-range-excludes-nominal"),
    pytest.param("vehicle.wheelbase", 2.8, "vehicle.wheelbase", id="unknown-key"),
    pytest.param("vehicle.Iy", DROP, "vehicle.Iy", id="missing-key"),
    pytest.param("vehicle.ms", math.nan, "vehicle.ms", id="nan"),
    pytest.param("design.w_l2_bound", "off", "design.w_l2_bound", id="l2-bound"),
    # checks above the base, run by the shell's loader (suspension/loading.py)
    pytest.param("design.umax", 5000.0, "design.umax", id="force-beyond-the-dbc"),
    pytest.param("can.rate_hz", 2000.0, "can.max_bus_load", id="bus-load-above-the-limit"),
]


@pytest.mark.parametrize("dotted, value, key", CLI_BAD)
def test_cli_bad_config_exits_2_with_one_line(tmp_path, shipped, dotted, value, key):
    f = write(tmp_path, mutate(shipped, dotted, value))
    r = run_cli(["bus", "load", "--config", str(f)], tmp_path)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("suspension bus: error: ConfigError: ")
    assert_one_line_naming(lines[0], key, None)
    assert r.stdout == ""


@pytest.mark.parametrize("kind", ["bad-syntax", "missing-file"])
def test_cli_unreadable_config_via_entry_point(tmp_path, kind):
    f = tmp_path / "bad.toml"
    if kind == "bad-syntax":
        f.write_text("[vehicle\n", encoding="utf-8")
    r = run_cli(["bus", "load", "--config", str(f)], tmp_path, entry=_script())
    assert r.returncode == 2 and "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(f) in lines[0], r.stderr


def test_cli_debug_shows_the_traceback(tmp_path, shipped):
    f = write(tmp_path, mutate(shipped, "vehicle.ms", -690.0))
    r = run_cli(["--debug", "bus", "load", "--config", str(f)], tmp_path)
    assert r.returncode != 0 and "Traceback" in r.stderr and "vehicle.ms = -690.0" in r.stderr


def test_the_base_loader_checks_the_schema_and_the_shell_adds_the_dbc_and_bus_checks(tmp_path, shipped):
    """``suspension_core`` knows no DBC: its loader accepts a force limit the DBC cannot carry and a bus load
    above the limit; the shell's loader (every command) refuses both in one line."""
    from suspension.loading import load_project

    for dotted, value, needle in (("design.umax", 5000.0, "design.umax = 5000.0: expected <= "),
                                  ("can.rate_hz", 2000.0, "exceeds can.max_bus_load")):
        data = mutate(shipped, dotted, value)
        assert isinstance(parse_config(data), ProjectConfig)
        with pytest.raises(ConfigError, match=needle):
            load_project(write(tmp_path, data))


def test_cli_good_config_exits_0(tmp_path, shipped):
    r = run_cli(["bus", "load", "--config", str(write(tmp_path, shipped, "good.toml"))], tmp_path)
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
