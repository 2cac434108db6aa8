"""Fault injection in the lockstep HIL (hil.faults): the plan and its refusals, and what the firmware's
E2E and mode logic makes of each kind of fault, compared with what was injected."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from can_bus.factory import open_buses
from firmware_model.loop import RECOVERY_GOOD_FRAMES, SENSOR_TIMEOUT_TICKS
from hil.faults import FaultPlan, parse_faults
from hil.outputs import SIGNAL_COLUMNS
from hil.runner import run_scenario
from hil.scenario import UNCONTROLLED, Scenario
from suspension_core.errors import ConfigError

DATA = Path(__file__).parent / "data"
GAIN_I = DATA / "gain_pang2019_I.json"
GAIN_II = DATA / "gain_pang2019_II.json"
COL = {c: i for i, c in enumerate(SIGNAL_COLUMNS)}
UMAX = 1500.0
#: the fail-safe ramp: 150 LSB of 0.1 N per tick (umax to 0 in 0.1 s)
RAMP_N = 15.0


@pytest.fixture(autouse=True)
def _no_bus_left_open():
    yield
    assert open_buses() == ()


def _run(cfg, tmp_path, spec, duration=0.4, seed=1, gain=GAIN_I, road_class="D"):
    sc = Scenario(controller=gain, road="random", road_class=road_class, duration=duration, label="I")
    res = run_scenario(sc, config=cfg, runs_dir=tmp_path, faults=parse_faults(spec, seed=seed) if spec else None)
    sig = np.loadtxt(res.files["signals"], delimiter=",", skiprows=1, ndmin=2)
    return res, json.loads(res.files["metrics"].read_text()), sig


# ------------------------------------------------------------------------------------------ the plan
def test_parse_full_spec_and_round_trip():
    p = parse_faults("loss:0.01,burst:2.0:0.03,crc:0.001,silence:5.0:0.02,oor:3.0:0.005,restart:4.0,"
                     "repeat:0.002,burst:1:0.005", seed=4)
    assert p == FaultPlan(seed=4, loss=0.01, crc=0.001, repeat=0.002, bursts=((1.0, 0.005), (2.0, 0.03)),
                          silences=((5.0, 0.02),), out_of_range=((3.0, 0.005),), restarts=(4.0,))
    assert parse_faults(p.spec()) == p
    assert parse_faults("loss:0.1,seed:9", seed=4).seed == 9
    assert FaultPlan().empty and not p.empty


@pytest.mark.parametrize("spec, match", [
    ("loss:1.5", r"fault loss = 1.5: expected a probability in \[0, 1\]"),
    ("crc:-0.1", r"fault crc = -0.1: expected a probability"),
    ("loss:x", r"fault item 'loss:x': the values must be numbers"),
    ("loss:0.1:2", r"fault item 'loss:0.1:2': expected loss:<p>"),
    ("burst:2.0", r"fault item 'burst:2.0': expected burst:<start s>:<duration s>"),
    ("silence:1:0", r"fault silence duration = 0.0: expected a finite time in \(0, 3600\] s"),
    ("oor:-1:0.01", r"fault oor start = -1.0: expected a finite time"),
    ("restart:nan", r"fault restart = nan: expected a finite time"),
    ("drop:0.1", r"fault kind 'drop' in 'drop:0.1': expected one of"),
    ("loss:0.1,loss:0.2", r"loss given twice"),
    ("loss:0.6,crc:0.6", r"fault loss \+ crc \+ repeat = 1.2: expected <= 1"),
    ("seed:-1,loss:0.1", r"fault seed = -1: expected an integer >= 0"),
    ("", r"expected comma-separated items"),
    ("loss:0", r"injects nothing"),
])
def test_bad_specs_are_refused_in_one_line(spec, match):
    with pytest.raises(ConfigError, match=match) as ei:
        parse_faults(spec)
    assert "\n" not in str(ei.value)


def test_run_refuses_unsupported_combinations_and_windows(cfg, tmp_path):
    sc = Scenario(controller=GAIN_I, duration=0.05)
    plan = parse_faults("loss:0.1")
    for kw, match in [({"mode": "realtime"}, "lockstep with an in-process firmware only"),
                      ({"faults": "loss:0.1"}, "expected a FaultPlan")]:
        with pytest.raises(ConfigError, match=match):
            run_scenario(sc, config=cfg, runs_dir=tmp_path, **{"faults": plan, **kw})
    with pytest.raises(ConfigError, match="needs a firmware node"):
        run_scenario(Scenario(controller=UNCONTROLLED, duration=0.05), config=cfg, runs_dir=tmp_path, faults=plan)
    with pytest.raises(ConfigError, match=r"fault burst window \(1 s, 0.01 s\): starts after the run's 0.05 s"):
        run_scenario(sc, config=cfg, runs_dir=tmp_path, faults=parse_faults("burst:1:0.01"))
    with pytest.raises(ConfigError, match=r"expected a duration >= Ts = 0.001 s"):
        run_scenario(sc, config=cfg, runs_dir=tmp_path, faults=parse_faults("silence:0.01:0.0002"))
    with pytest.raises(ConfigError, match=r"fault restart at 0.5 s: after the run's 0.05 s"):
        run_scenario(sc, config=cfg, runs_dir=tmp_path, faults=parse_faults("restart:0.5"))
    assert list(tmp_path.iterdir()) == []   # nothing left behind


# ------------------------------------------------------------------------------------------ the runs
def test_ten_percent_loss_completes_and_the_counters_match(cfg, tmp_path):
    res, m, sig = _run(cfg, tmp_path, "loss:0.1", seed=1)
    assert res.steps == 400 and not res.partial and "-faults-" in res.run_dir.name
    fi, fw = m["faults_injected"], m["e2e"]["firmware"]
    c = fi["counts"]
    assert 20 <= c["lost"] <= 60 and c["lost"] == fi["sensor_frames_missing"]
    assert fw["ticks"] == 400                                  # the firmware ticked on every step
    # every run of lost frames is one counter jump of the frames lost (runs < 16: no aliasing)
    assert fi["longest_loss_run"] < 16
    assert fw["lost_frames"] == c["lost"] and fw["counter_jumps"] == fi["loss_runs"]
    assert fw["crc_errors"] == fw["repeated_counters"] == fw["out_of_range"] == 0
    assert (fw["timeouts"] >= 1) == (fi["longest_loss_run"] >= SENSOR_TIMEOUT_TICKS)
    assert np.abs(sig[:, [COL["u_cmd_f"], COL["u_cmd_r"]]]).max() <= UMAX
    # seeded: the same plan gives the same run
    _, m2, sig2 = _run(cfg, tmp_path, "loss:0.1", seed=1)
    assert np.array_equal(sig, sig2) and m2["faults_injected"] == fi and m2["e2e"] == m["e2e"]
    _, m3, _ = _run(cfg, tmp_path, "loss:0.1", seed=2)
    assert m3["faults_injected"]["counts"] != c or m3["faults_injected"]["loss_runs"] != fi["loss_runs"]


def test_sensor_silence_enters_fail_safe_ramps_down_and_recovers(cfg, tmp_path):
    _, m, sig = _run(cfg, tmp_path, "silence:0.1:0.02", duration=0.4)
    fi, fw = m["faults_injected"], m["e2e"]["firmware"]
    assert fi["counts"]["silenced"] == 20 and fi["longest_loss_run"] == 20
    assert fw["timeouts"] == 1 and fw["fail_safe_entries"] == 1 and fw["last_fault"] == "sensor_timeout"
    mode = sig[:, COL["mode"]]
    fs = np.flatnonzero(mode == 2)
    k0, k1 = fs[0], fs[-1] + 1
    assert k0 == 100 + SENSOR_TIMEOUT_TICKS - 1               # the third silent tick
    assert np.all(mode[k0:k1] == 2) and np.all(mode[:k0] == 1)
    u = np.abs(sig[:, [COL["u_cmd_f"], COL["u_cmd_r"]]])
    assert u[k0 - 1].max() > 10 * RAMP_N                       # something to ramp down
    expected = np.maximum(u[k0 - 1:k1 - 1] - RAMP_N, 0.0)
    assert np.allclose(u[k0:k1], expected, atol=1e-6)         # 15 N per tick towards 0
    assert np.all(u[k1 - 10:k1] == 0.0)
    # 20 lost frames alias to a counter step of 5 (> MaxDeltaCounter): the first frame back is refused
    assert fw["wrong_sequence"] == 1 and fw["bad_frames"] == 1
    # back to ACTIVE after RECOVERY_GOOD_FRAMES good ticks (from tick 121 on), then ACTIVE to the end
    assert k1 == 121 + RECOVERY_GOOD_FRAMES - 1 and np.all(mode[k1:] == 1)
    assert fw["recoveries"] == 1 and fw["mode"] == "ACTIVE"
    assert u.max() <= UMAX


def test_silence_without_time_to_recover_stays_in_fail_safe(cfg, tmp_path):
    _, m, sig = _run(cfg, tmp_path, "silence:0.1:0.02", duration=0.2)
    fw = m["e2e"]["firmware"]
    assert fw["mode"] == "FAIL_SAFE" and fw["recoveries"] == 0 and sig[-1, COL["mode"]] == 2


def test_loss_burst_drops_status_frames_too(cfg, tmp_path):
    _, m, _ = _run(cfg, tmp_path, "burst:0.1:0.005", duration=0.2)
    c, fw = m["faults_injected"]["counts"], m["e2e"]["firmware"]
    assert c["burst_lost"] == 5 and c["status_lost"] == 1      # step 100 carries a PlantStatus
    assert fw["foreign_frames"] == 20 - 1 and fw["timeouts"] == 1 and fw["fail_safe_entries"] == 1
    assert fw["lost_frames"] == 5 and fw["wrong_sequence"] == 1   # counter step 6 > 3: refused once


def test_crc_corruption_is_counted_exactly(cfg, tmp_path):
    _, m, _ = _run(cfg, tmp_path, "crc:0.02", duration=0.4, seed=3)
    c, fw = m["faults_injected"]["counts"], m["e2e"]["firmware"]
    assert c["crc_corrupted"] >= 3
    assert fw["crc_errors"] == c["crc_corrupted"] and fw["bad_frames"] == c["crc_corrupted"]
    assert fw["lost_frames"] == c["crc_corrupted"]           # a refused frame is a gap in the counter


def test_repeated_counters_are_counted_exactly(cfg, tmp_path):
    _, m, _ = _run(cfg, tmp_path, "repeat:0.02", duration=0.4, seed=3)
    c, fw = m["faults_injected"]["counts"], m["e2e"]["firmware"]
    assert c["repeated"] >= 3 and fw["repeated_counters"] == c["repeated"] and fw["crc_errors"] == 0


def test_out_of_range_values_are_counted_and_trip(cfg, tmp_path):
    _, m, sig = _run(cfg, tmp_path, "oor:0.1:0.002", duration=0.2)
    c, fw = m["faults_injected"]["counts"], m["e2e"]["firmware"]
    assert c["out_of_range"] == 2 and fw["out_of_range"] == 2
    assert fw["crc_errors"] == 0 and fw["counter_jumps"] == 0   # re-protected: E2E-valid, in sequence
    assert fw["fail_safe_entries"] == 1 and fw["last_fault"] == "out_of_range"
    assert np.flatnonzero(sig[:, COL["mode"]] == 2)[0] == 100


def test_restart_reinitialises_the_firmware_which_becomes_active_again(cfg, tmp_path):
    _, _, ref = _run(cfg, tmp_path, None, duration=0.3, road_class="B")
    _, m, sig = _run(cfg, tmp_path, "restart:0.2", duration=0.3, road_class="B")
    fi, fw = m["faults_injected"], m["e2e"]["firmware"]
    assert fi["counts"]["restarts"] == 1
    assert fi["firmware_before_restart"][0]["ticks"] == 200 and fi["firmware_before_restart"][0]["mode"] == "ACTIVE"
    assert fw["ticks"] == 100 and fw["mode"] == "ACTIVE"       # counters since the power-on reset
    assert fw["timeouts"] == fw["crc_errors"] == fw["counter_jumps"] == 0
    u = [COL["u_cmd_f"], COL["u_cmd_r"]]
    assert np.array_equal(sig[:200], ref[:200])                # nothing changes before the restart
    assert not np.array_equal(sig[200:, u], ref[200:, u])      # the preview filter restarted from rest
    assert np.all(sig[:, COL["mode"]] == 1)


def test_cli_faults(tmp_path, capsys):
    from suspension.cli import main

    rc = main(["hil", "--gain", str(GAIN_II), "--controller", "II", "--duration", "0.15", "--no-plots",
               "--faults", "loss:0.1,crc:0.02", "--runs-dir", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 0 and "faults injected (loss:0.1,crc:0.02,seed:1): lost" in out
    rc = main(["hil", "--gain", str(GAIN_II), "--controller", "II", "--duration", "0.15",
               "--faults", "loss:2", "--runs-dir", str(tmp_path)])
    assert rc == 2 and "fault loss = 2.0: expected a probability in [0, 1]" in capsys.readouterr().err
