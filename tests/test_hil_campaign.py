"""The fault campaign (studies.campaign): its oracle, every case's requirements, checks that do fail on a
broken firmware, the babbling node and the command path, and a shortened soak (memory flat, counters
consistent).  The full soak is ``suspension soak --minutes 10`` (README)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import can
import numpy as np
import pytest

import firmware_model.loop as loop_mod
from can_bus.factory import open_buses
from hil.fates import (
    FATE_CRC,
    FATE_MISSING,
    FATE_OK,
    FATE_OUT_OF_RANGE,
    FATE_REPEATED,
    expected_e2e,
    pack_fates,
    unpack_fates,
)
from hil.faults import BABBLE_ID, parse_faults
from hil.runner import run_scenario
from hil.scenario import Scenario
from studies.campaign import (
    CASES,
    FaultCase,
    campaign_markdown,
    run_campaign,
    run_soak,
    write_campaign,
)
from suspension_core.errors import ConfigError

DATA = Path(__file__).parent / "data"
GAIN_I = DATA / "gain_pang2019_I.json"


@pytest.fixture(autouse=True)
def _no_bus_left_open():
    yield
    assert open_buses() == ()


# ------------------------------------------------------------------------------------------ oracle
def _fates(*runs: tuple[int, int]) -> bytes:
    """(fate, count) runs -> bytes."""
    return b"".join(bytes([f]) * m for f, m in runs)


def test_oracle_counts_jumps_losses_and_timeouts():
    seg, = expected_e2e(_fates((FATE_OK, 10), (FATE_MISSING, 2), (FATE_OK, 10)))
    assert seg["counter_jumps"] == 1 and seg["lost_frames"] == 2 and seg["timeouts"] == 0
    seg, = expected_e2e(_fates((FATE_OK, 10), (FATE_MISSING, 5), (FATE_OK, 10)))
    # a gap of 5: a jump of 6 > MaxDeltaCounter 3, the first frame after it refused (wrong sequence)
    assert seg["counter_jumps"] == 1 and seg["lost_frames"] == 5 and seg["wrong_sequence"] == 1
    assert seg["timeouts"] == 1


def test_oracle_alive_counter_aliasing_modulo_16():
    seg, = expected_e2e(_fates((FATE_OK, 5), (FATE_MISSING, 15), (FATE_OK, 5)))
    # 15 frames lost: the next counter equals the last one, so it reads as a repeated counter
    assert seg["repeated_counters"] == 1 and seg["counter_jumps"] == 0
    seg, = expected_e2e(_fates((FATE_OK, 5), (FATE_MISSING, 16), (FATE_OK, 5)))
    assert seg["counter_jumps"] == 0 and seg["lost_frames"] == 0 and seg["timeouts"] == 1   # invisible to E2E


def test_oracle_crc_repeats_out_of_range_and_restarts():
    f = _fates((FATE_OK, 4), (FATE_CRC, 1), (FATE_OK, 4), (FATE_REPEATED, 1), (FATE_OK, 4), (FATE_OUT_OF_RANGE, 1),
               (FATE_OK, 5))
    seg, = expected_e2e(f)
    assert (seg["crc_errors"], seg["repeated_counters"], seg["out_of_range"]) == (1, 1, 1)
    assert seg["counter_jumps"] == 2 and seg["lost_frames"] == 2      # after the CRC error and the repeat
    a, b = expected_e2e(f, restarts=(7,))
    assert a["crc_errors"] == 1 and b["crc_errors"] == 0 and b["repeated_counters"] == 1
    fresh = bytearray(len(f))
    expected_e2e(f, fresh_out=fresh)
    assert fresh[4] == 0 and fresh[5] == 1 and fresh[14] == 0


def test_fates_round_trip():
    f = _fates((FATE_OK, 3), (FATE_MISSING, 4), (FATE_CRC, 1), (FATE_OK, 2), (FATE_REPEATED, 2))
    assert pack_fates(f) == [[3, 4, FATE_MISSING], [7, 1, FATE_CRC], [10, 2, FATE_REPEATED]]
    assert unpack_fates(pack_fates(f), len(f)) == f


# ------------------------------------------------------------------------------------------ the campaign
@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    from suspension_core.config import load_config

    runs = tmp_path_factory.mktemp("campaign")
    return run_campaign(load_config(), GAIN_I, duration=2.0, runs_dir=runs), runs


def test_every_case_meets_the_firmware_requirements(campaign):
    res, _ = campaign
    assert [c.case.key for c in res.cases] == [c.key for c in CASES]
    for c in res.cases:
        for x in c.checks:
            assert x.ok is not False or (x.name == "design" and not c.case.design_expected), (c.case.key, x)
    assert res.ok
    by = {c.case.key: c for c in res.cases}
    # each kind did what it should, and the figures say so
    for key in ("burst-5ms", "burst-50ms", "silence", "babble", "babble-80", "oor"):
        assert by[key].check("fail_safe").ok is True and by[key].check("recovery").ok is True, key
        assert by[key].figures["fail_safe_entries"] == 1 and by[key].figures["recoveries"] == 1, key
    for key in ("loss-1", "restart", "cmd-loss", "delay-15ms"):
        assert by[key].figures["fail_safe_entries"] == 0, key
    assert by["crc"].figures["expected_counters"]["crc_errors"] > 0
    assert by["repeat"].figures["expected_counters"]["repeated_counters"] > 0
    assert by["crc-dense"].check("recovery").detail.startswith("stayed in FAIL_SAFE")
    assert by["babble"].figures["injected"]["starved_cmd"] == 50           # the saturated bus starved the commands
    assert "starved_cmd" not in by["babble-80"].figures["injected"]         # 20 % of the bus is enough for them
    assert by["delay-30ms"].check("design").ok is False                     # 3x tau_max: tyre lift-off, reported
    assert by["delay-15ms"].check("design").ok is True


def test_campaign_files(campaign, tmp_path):
    res, _ = campaign
    files = write_campaign(res, tmp_path)
    md = files["markdown"].read_text()
    assert md.count("\n| ") == len(CASES) + 1 and "All requirements held: yes." in md
    data = json.loads(files["json"].read_text())
    assert data["ok"] and len(data["cases"]) == len(CASES)
    assert campaign_markdown(res) in md


def _one(tmp_path, case: FaultCase, monkeypatch=None):
    from suspension_core.config import load_config

    return run_campaign(load_config(), GAIN_I, duration=1.6, runs_dir=tmp_path, cases=(case,)).cases[0]


def test_recovery_check_fails_when_the_firmware_recovers_too_early(tmp_path, monkeypatch):
    early = dataclasses.replace(loop_mod.LoopRules(), recovery_good_frames=50)
    monkeypatch.setattr(loop_mod, "LoopRules", lambda: early)
    c = _one(tmp_path, FaultCase("silence", "t", "silence:0.5:0.02"))
    assert c.check("recovery").ok is False and "fewer than 100 good samples" in c.check("recovery").detail
    assert not c.ok


def test_fail_safe_check_fails_when_the_ramp_does_not_come_down(tmp_path, monkeypatch):
    from firmware_model.replica import Replica

    orig = Replica.fail_safe

    def stuck(self):   # enters FAIL_SAFE but holds the force
        force = self.state.force
        mode, _ = orig(self)
        self.load_state(dataclasses.replace(self.state, force=force))
        return mode, force
    monkeypatch.setattr(Replica, "fail_safe", stuck)
    c = _one(tmp_path, FaultCase("silence", "t", "silence:0.5:0.02"))
    assert c.check("fail_safe").ok is False


def test_counted_check_fails_when_a_counter_is_missed(tmp_path, monkeypatch):
    orig = loop_mod.FirmwareLoop.status

    def status(self):
        return dataclasses.replace(orig.fget(self), repeated_counters=0)
    monkeypatch.setattr(loop_mod.FirmwareLoop, "status", property(status))
    c = _one(tmp_path, FaultCase("repeat", "t", "repeat:0.02"))
    assert c.check("counted").ok is False and "repeated_counters = 0" in c.check("counted").detail


def test_campaign_refuses_a_run_too_short_for_its_windows(tmp_path):
    from suspension_core.config import load_config

    with pytest.raises(ConfigError, match="campaign duration = 1.0: expected >= 1.6 s"):
        run_campaign(load_config(), GAIN_I, duration=1.0, runs_dir=tmp_path)


# ------------------------------------------------------------------------------------------ babble, commands
def test_babble_and_command_loss_specs():
    p = parse_faults("babble:1:0.05,babble:2:0.01:0.5,cmdloss:0.02", seed=2)
    assert p.babble == ((1.0, 0.05, 1.0), (2.0, 0.01, 0.5)) and p.cmd_loss == 0.02
    assert parse_faults(p.spec()) == p
    for spec, match in [("babble:1:0.05:1.5", r"babble load = 1.5: expected a share of the bus time in \(0, 1\]"),
                        ("babble:1:0.05:0", "babble load = 0.0"), ("babble:1", "expected babble:<start s>"),
                        ("cmdloss:2", r"fault cmdloss = 2.0: expected a probability")]:
        with pytest.raises(ConfigError, match=match):
            parse_faults(spec)


def test_babbling_frames_reach_both_nodes_and_the_can_log(cfg, tmp_path):
    sc = Scenario(controller=GAIN_I, road="random", duration=0.3, label="I")
    res = run_scenario(sc, config=cfg, runs_dir=tmp_path, faults=parse_faults("babble:0.1:0.01"))
    m = res.metrics
    fi = m["faults_injected"]["counts"]
    assert fi["babble_steps"] == 10 and fi["babble_frames"] > 10 * 3
    assert m["e2e"]["plant"]["foreign_frames"] == fi["babble_frames"]
    fw = m["e2e"]["firmware"]
    assert fw["foreign_frames"] == fi["babble_frames"] + (30 - fi["starved_status"])   # babble + PlantStatus
    logged = [m for m in can.ASCReader(str(res.files["can_log"])) if m.arbitration_id == BABBLE_ID]
    assert len(logged) == fi["babble_frames"] and all(m.is_rx for m in logged)
    assert fi["starved_cmd"] == 10 and fw["timeouts"] == 1


def test_lost_commands_leave_the_actuator_on_its_last_setpoint(cfg, tmp_path):
    from hil.outputs import SIGNAL_COLUMNS

    sc = Scenario(controller=GAIN_I, road="random", road_class="D", duration=0.3, label="I")
    res = run_scenario(sc, config=cfg, runs_dir=tmp_path, faults=parse_faults("cmdloss:0.2", seed=3))
    fi = res.metrics["faults_injected"]
    lost = np.frombuffer(unpack_fates(fi["cmd_fates"], res.steps), np.uint8).astype(bool)
    assert fi["counts"]["cmd_lost"] == lost.sum() > 20
    sig = np.loadtxt(res.files["signals"], delimiter=",", skiprows=1)
    u = sig[:, SIGNAL_COLUMNS.index("u_cmd_f")]
    k = np.flatnonzero(lost[1:])[0] + 1
    assert u[k] == u[k - 1]
    assert res.metrics["e2e"]["plant"]["actuator_lost_frames"] > 0


# ------------------------------------------------------------------------------------------ soak
def test_shortened_soak_memory_flat_and_counters_consistent(tmp_path):
    from suspension_core.config import load_config

    s = run_soak(load_config(), GAIN_I, duration=30.0, runs_dir=tmp_path, sample_s=5.0)
    assert s.simulated_s == pytest.approx(30.0)
    assert all(c.ok is not False for c in s.case.checks), s.case.checks
    assert s.case.figures["fail_safe_entries"] >= 3        # the burst, the silence and the babble of the period
    assert s.case.figures["expected_counters"]["crc_errors"] > 0
    # memory flat: a leak of one frame per step (~0.5 MiB per simulated second) would show as > 10 MiB
    assert abs(s.rss_growth_mb) < 3.0, s.rss_mb
    assert len(s.us_per_step) == 6


def test_soak_cli_refuses_bad_minutes(capsys):
    from suspension.cli import main

    assert main(["soak", "--minutes", "0", "--gain", str(GAIN_I)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--minutes 0.0: expected" in err[0]
