"""The speed-scheduled firmware in the HIL: ``PlantSensors.VehicleSpeed`` reaches the scheduled core, whose forces
are the replica's of the logged frames, bit for bit; a varying-speed drive with the schedule meets the
requirements; what cannot run a schedule says so in one line."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import can
import cantools
import pytest

from can_bus.layout import DBC_PATH
from codegen.export_schedule import load_scheduled_design, scheduled_to_json
from codegen.schedule import ScheduledDesign
from codegen.sizing import SENSOR_SIGNALS
from firmware_model.sched_replica import ScheduledReplica
from hil.runner import run_scenario
from hil.scenario import Scenario, parse_speed
from synthesis.artifact import read_gain, write_gain
from synthesis.schedule import GainSchedule, SchedulePoint, write_schedule

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def toy_schedule(tmp_path_factory, cfg) -> Path:
    """Three grid speeds carrying the shipped 45 km/h ride gain, K scaled per point (so that the interpolated
    forces depend on the speed): a schedule of the file format, not a certified one -- what is tested here is
    the firmware's use of the speed, not the design."""
    root = tmp_path_factory.mktemp("toy-schedule")
    base = read_gain(DATA / "gain_pang2019_I-ride.json")
    L = cfg.vehicle.wheelbase
    points = []
    for v, scale in [(20.0, 0.6), (60.0, 1.0), (120.0, 1.3)]:
        rel = f"v{v:g}/gain.json"
        write_gain(root / rel, dataclasses.replace(base, K=base.K * scale, name=f"toy-v{v:g}"))
        points.append(SchedulePoint(v, L / (v / 3.6), read_gain(root / rel), rel))
    sched = GainSchedule("pang2019_I-ride-sched", "I", "ride", cfg.spec_hash(), L, (20.0, 120.0), tuple(points),
                         check={"passed": False, "note": "test schedule: not certified"}, dbc=base.dbc)
    return write_schedule(root / "schedule.json", sched)


def test_logged_forces_are_the_replicas_of_the_logged_speed(toy_schedule, cfg, tmp_path):
    """Ramp 20 -> 120 km/h in 3 s: every ActuatorCmd in the CAN log is what an offline ScheduledReplica gives for
    the PlantSensors frame before it (its nine inputs and its VehicleSpeed)."""
    prof = parse_speed("ramp:20:120:3").profile
    sc = Scenario(controller=toy_schedule, road="random", road_class="B", speed_profile=prof, duration=3.0)
    assert sc.scheduled
    res = run_scenario(sc, config=cfg, runs_dir=tmp_path)
    db = cantools.database.load_file(str(DBC_PATH))
    sensors, cmd = db.get_message_by_name("PlantSensors"), db.get_message_by_name("ActuatorCmd")
    core = ScheduledReplica(load_scheduled_design(toy_schedule, cfg).design)
    sample, pairs, speeds = None, 0, set()
    for m in can.ASCReader(str(res.files["can_log"])):
        if m.arbitration_id == sensors.frame_id:
            sample = sensors.decode(bytes(m.data), decode_choices=False, scaling=False)
        elif m.arbitration_id == cmd.frame_id and sample is not None:
            got = cmd.decode(bytes(m.data), decode_choices=False, scaling=False)
            _, force = core.step([int(sample[n]) for n in SENSOR_SIGNALS], int(sample["VehicleSpeed"]))
            assert (got["ForceF"], got["ForceR"]) == force, f"step {sample['SampleStep']}"
            speeds.add(int(sample["VehicleSpeed"]))
            pairs += 1
            sample = None
    assert pairs == res.steps == 3000
    assert min(speeds) <= 2100 and max(speeds) >= 11900          # the speed the firmware saw did sweep the grid
    assert res.metrics["e2e"]["firmware"]["mode"] == "ACTIVE"


def test_the_speed_changes_the_force(toy_schedule, cfg, tmp_path):
    """The same road at two constant speeds gives other forces than the fixed 45 km/h export would: the schedule
    is in the loop (a firmware that ignored VehicleSpeed would command the same forces at 30 and 100 km/h on the
    same road samples)."""
    outs = []
    for v in ("const:30", "const:100"):
        sc = Scenario(controller=toy_schedule, road="bump", speed_profile=parse_speed(v).profile, duration=1.5)
        outs.append(run_scenario(sc, config=cfg, runs_dir=tmp_path).metrics["ride"]["peak_force"])
    assert outs[0] != outs[1]


def test_a_firmware_process_loads_the_schedule_it_is_handed(toy_schedule, cfg, tmp_path):
    """What the runner hands a firmware node process for a schedule (``design_file``: the export's
    ``schedule_fixedpoint.json``, or one written from the design derived in memory) is what the node loads
    (``load_firmware``, by file or folder): the same scheduled design, in the replica and in the C loop.  Over
    vcan0 the node processes run it (tests/test_hil_vcan.py)."""
    from hil.firmware_node import load_firmware

    loaded = load_scheduled_design(toy_schedule, cfg)
    assert loaded.export is None
    path = loaded.design_file(tmp_path)
    assert path == tmp_path / "schedule_fixedpoint.json"
    want = scheduled_to_json(loaded.design)
    for fw in (load_firmware(path), load_firmware(tmp_path), load_firmware(path, "c", build_dir=tmp_path / "c")):
        assert isinstance(fw.design, ScheduledDesign) and scheduled_to_json(fw.design) == want


def test_compiled_engine_runs_the_schedule_as_the_nodes_do(toy_schedule, cfg, tmp_path):
    """The compiled engine steps the generated C firmware loop around the scheduled step (suspension_fw.c around
    suspension_sched.c): over a 20 -> 120 km/h ramp it writes the nodes engine's signals and CAN frames byte for
    byte (the nodes engine: the same C loop and C plant through ctypes, over the virtual bus)."""
    from hil.fastlock import run_compiled

    prof = parse_speed("ramp:20:120:2").profile
    sc = Scenario(controller=toy_schedule, road="random", road_class="B", speed_profile=prof, duration=2.0)
    fast = run_compiled(sc, config=cfg, runs_dir=tmp_path, name="compiled")
    slow = run_scenario(sc, config=cfg, runs_dir=tmp_path, name="nodes", firmware_impl="c", plant_impl="c")
    assert fast.metrics["timing"]["engine"] == "compiled" and fast.steps == slow.steps == 2000
    assert fast.files["signals"].read_bytes() == slow.files["signals"].read_bytes()

    def frames(path):
        return path.read_text().splitlines()[4:]        # after the header and its wall-clock date
    assert frames(fast.files["can_log"]) == frames(slow.files["can_log"])
    assert fast.metrics["ride"] == slow.metrics["ride"]
    assert fast.metrics["e2e"]["firmware"]["mode"] == "ACTIVE"


def test_cli_schedule(toy_schedule, tmp_path):
    """``suspension hil --schedule`` runs it; a schedule for another configuration is refused in one line."""
    run = [sys.executable, "-m", "suspension.cli", "hil", "--schedule", str(toy_schedule), "--road", "random",
           "--speed", "ramp:30:90:1", "--duration", "1", "--runs-dir", str(tmp_path / "runs"), "--no-plots",
           "--can-log", "none"]
    r = subprocess.run(run, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "of 1000 steps, complete" in r.stdout
    bad = subprocess.run(run[:-2] + ["--config", "configs/van_light.toml"], capture_output=True, text=True,
                         cwd=Path(__file__).parent.parent)
    assert bad.returncode == 2
    assert len(bad.stderr.strip().splitlines()) == 1 and "spec_hash" in bad.stderr, bad.stderr


def test_measured_rows_of_the_speed_report(toy_schedule, cfg, tmp_path):
    """The report's HIL rows: one per controller, speed and road; ratios against the passive run of the same
    speed and road; the drives' violations counted; both written into speed.md."""
    from studies.speed_report import measured_drive_rows, measured_speed_rows, write_speed_report

    single = DATA / "gain_pang2019_I-ride.json"
    rows = measured_speed_rows(cfg, toy_schedule, single, runs_dir=tmp_path / "runs", speeds_kmh=(30.0, 90.0),
                               road_classes=("B",), duration=1.0)
    assert [(r.controller, r.speed_kmh) for r in rows] == [
        (c, v) for v in (30.0, 90.0) for c in ("scheduled", "single 45 km/h", "passive")]
    assert all(r.source == "HIL" for r in rows)
    for r in rows:
        if r.controller == "passive":
            assert (r.heave_ratio, r.pitch_ratio, r.force_ratio) == (1.0, 1.0, 0.0)
        else:
            assert r.force_ratio > 0 and r.heave_ratio != 1.0
    drives = measured_drive_rows(cfg, toy_schedule, None, runs_dir=tmp_path / "runs", drives=(("ramp:30:90:1", "B"),),
                                 duration=1.5)
    assert [(d.controller, d.drive) for d in drives] == [("scheduled", "ramp30-90"), ("passive", "ramp30-90")]
    assert drives[1].heave_ratio == 1.0 and drives[1].peak_force_n == 0.0
    md, _ = write_speed_report(cfg, tmp_path / "report", None, None, speeds_kmh=(30.0,), road_classes=("B",),
                               measured=rows, drives=drives)
    text = md.read_text()
    assert sum("| HIL " in line for line in text.splitlines()) == len(rows)     # every measured row in the table
    assert "## Drives with a varying speed (HIL)" in text and "ramp30-90" in text


SHIPPED = DATA / "schedule_pang2019_I-ride" / "schedule.json"


def test_shipped_schedule_is_certified_at_every_point():
    """tests/data's schedule is `suspension synth --speeds 20:130` of the packaged configuration: every grid gain
    passed its independent certificate at its own speed, and the interpolated controller its fine-grid check."""
    from synthesis.schedule import read_schedule

    s = read_schedule(SHIPPED)
    assert len(s.points) >= 5 and s.speed_range_kmh == (20.0, 130.0)
    assert all(p.gain.certificate["passed"] for p in s.points)
    assert s.check["passed"] is True


@pytest.mark.parametrize("drive, road_class", [("ramp:20:120:10", "B"), ("brake:100:30:6:1", "B")])
def test_varying_speed_drive_with_the_schedule_meets_the_requirements(cfg, tmp_path, drive, road_class):
    """Accelerating 20 -> 120 km/h and braking 100 -> 30 km/h over an ISO 8608 class B road (the road by position,
    the sine delay 5-10 ms): the scheduled firmware keeps every sample within the travel, tyre-load and force
    limits, stays ACTIVE, and rides better than the passive car on the same drive."""
    from hil.scenario import UNCONTROLLED

    prof = parse_speed(drive).profile
    got = {}
    for ctrl in (SHIPPED, UNCONTROLLED):
        sc = Scenario(controller=ctrl, road="random", road_class=road_class, speed_profile=prof, duration=10.0)
        got[ctrl] = run_scenario(sc, config=cfg, runs_dir=tmp_path, can_log="none")
    r, p = got[SHIPPED].metrics["ride"], got[UNCONTROLLED].metrics["ride"]
    for k in ("deflection_violations", "tyre_load_violations", "force_violations"):
        assert list(r[k]) == [0, 0], k
    assert max(abs(f) for f in r["peak_force"]) <= cfg.design.umax
    assert got[SHIPPED].metrics["e2e"]["firmware"]["mode"] == "ACTIVE"
    assert r["rms_d2zc"] < p["rms_d2zc"] and r["rms_d2phi"] < p["rms_d2phi"]
