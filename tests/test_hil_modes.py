"""HIL driving modes: real time over the virtual bus, the firmware as a separate process (through
user-mode Linux for vcan0), and the refusals."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from can_bus.factory import open_buses
from hil.drive import pipeline_depth
from hil.firmware_node import FirmwareProcess
from hil.runner import run_scenario
from hil.scenario import Scenario, parse_delay
from suspension.cli import main
from suspension_core.errors import BusError, ConfigError
from umlrun.host import UmlNotInstalled, discover

ROOT = Path(__file__).resolve().parent.parent
DATA = Path(__file__).parent / "data"
GAIN_I = DATA / "gain_pang2019_I.json"
GAIN_II = DATA / "gain_pang2019_II.json"

try:
    discover()
    _NO_UML = ""
except UmlNotInstalled as exc:
    _NO_UML = str(exc)


@pytest.fixture(autouse=True)
def _no_bus_left_open():
    yield
    assert open_buses() == ()


def test_realtime_over_the_virtual_bus_matches_lockstep_and_records_timing(cfg, tmp_path):
    sc = Scenario(controller=GAIN_II, road="bump", duration=1.6, label="II")
    lock = run_scenario(sc, config=cfg, runs_dir=tmp_path)
    rt = run_scenario(sc, config=cfg, runs_dir=tmp_path, mode="realtime")
    assert rt.steps == lock.steps == 1600 and not rt.partial
    tm = json.loads(rt.files["metrics"].read_text())["timing"]
    assert tm["mode"] == "realtime" and tm["firmware"] == "inprocess" and tm["period_us"] == 1000.0
    j = tm["cycle_jitter_us"]
    assert j["p50"] <= j["p99"] <= j["max"]
    assert 0 <= tm["deadline_misses"] <= 1600 and 0 <= tm["overruns"] <= 1600
    lat = tm["command_latency_us"]
    assert 0 < lat["p50"] <= lat["p99"]
    # wall clock: about real time, never much faster (a lockstep run is several times faster)
    assert tm["wall_time_s"] >= 0.95 * 1.6
    fw = rt.metrics["e2e"]["firmware"]
    assert fw["crc_errors"] == 0 and fw["counter_jumps"] == 0
    # a late firmware thread drains several sensor frames in one tick (the newest one counts)
    assert fw["ticks"] >= 0.5 * 1600
    if tm["deadline_misses"] <= 16 and fw["timeouts"] == 0:
        # on a machine that kept up, the loop's latency (~0.2 ms) adds to tau and the ride barely changes
        a, b = lock.metrics["ride"]["rms_d2zc"], rt.metrics["ride"]["rms_d2zc"]
        assert abs(b - a) / a < 0.05, (a, b)


def test_realtime_uncontrolled_equals_lockstep_uncontrolled(cfg, tmp_path):
    """Without firmware the plant's wall-clock schedule changes nothing but timing."""
    sc = Scenario(road="bump", duration=1.3)
    a = run_scenario(sc, config=cfg, runs_dir=tmp_path)
    b = run_scenario(sc, config=cfg, runs_dir=tmp_path, mode="realtime")
    assert np.isclose(a.metrics["ride"]["rms_d2zc"], b.metrics["ride"]["rms_d2zc"], rtol=1e-12)
    assert "cycle_jitter_us" in b.metrics["timing"] and b.metrics["timing"]["firmware"] is None


@pytest.mark.parametrize(("kwargs", "match"), [
    (dict(mode="fast"), r"HIL mode 'fast': expected one of lockstep, realtime"),
    (dict(firmware="cloud"), r"firmware placement 'cloud'"),
    (dict(firmware="process"), r"the virtual bus is in-process; a firmware outside this process needs SocketCAN"),
    (dict(firmware="external"), r"firmware = .external. over .*the virtual bus is in-process"),
])
def test_bad_mode_or_placement_is_refused_and_leaves_nothing(cfg, tmp_path, kwargs, match):
    with pytest.raises(ConfigError, match=match):
        run_scenario(Scenario(controller=GAIN_I, duration=0.1), config=cfg, runs_dir=tmp_path / "runs", **kwargs)
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


def test_cli_realtime_prints_jitter(tmp_path, capsys):
    rc = main(["hil", "--gain", str(GAIN_II), "--controller", "II", "--road", "bump", "--duration", "0.3",
               "--mode", "realtime", "--runs-dir", str(tmp_path), "--no-plots"])
    out = capsys.readouterr().out
    assert rc == 0 and "realtime:" in out and "cycle jitter p50" in out and "deadline misses" in out


def test_firmware_process_that_cannot_open_its_bus_is_one_line(tmp_path, design_file):
    p = FirmwareProcess(design_file(), "socketcan:nosuchcan0", "lockstep", 10, tmp_path)
    with pytest.raises(BusError) as ei:
        p.start(timeout_s=60)
    msg = str(ei.value)
    assert "\n" not in msg and "before opening the bus" in msg and "nosuchcan0" in msg
    assert p.proc is not None and p.proc.returncode is not None      # reaped


def test_firmware_process_refuses_a_bad_design_in_one_line(tmp_path):
    bad = tmp_path / "fixedpoint.json"
    bad.write_text("{not json")
    proc = subprocess.run([sys.executable, "-m", "hil.firmware_node", "--design", str(bad), "--bus", "virtual:x",
                           "--steps", "1", "--status", str(tmp_path / "s.json")], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "firmware_node: error:" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize(("spec", "depth"), [("sine", 4), ("constant:5", 4), ("constant:4.2", 4), ("constant:2.5", 2),
                                             ("constant:1", 0), ("zero", 0), ("random:5:10", 4), ("random:0.5:9", 0)])
def test_pipeline_depth(spec, depth):
    """The plant may run ahead by ceil(tau_lo / Ts - 1) steps: the commands it holds cover the next sample."""
    assert pipeline_depth(parse_delay(spec), 1e-3) == depth


@pytest.mark.skipif(bool(_NO_UML), reason=f"UML not installed: {_NO_UML}")
def test_hil_over_vcan0_with_separate_processes_through_uml():
    """The socketcan HIL tests (tests/test_hil_vcan.py) inside user-mode Linux with a CAN FD vcan0."""
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "uml-run"), "--fd", "--timeout", "300", "--",
                           "python", "-m", "pytest", "-m", "socketcan", "tests/test_hil_vcan.py", "-q",
                           "-p", "no:cacheprovider", "-rs"], cwd=ROOT, capture_output=True, text=True, timeout=400,
                          stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, f"stdout:\n{proc.stdout}\nstderr:\n{proc.stderr}"
    assert "12 passed" in proc.stdout and "skipped" not in proc.stdout, proc.stdout
