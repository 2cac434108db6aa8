"""HIL over real SocketCAN: the plant here, the firmware in a separate process, frames over vcan0.

These need a ``vcan0`` (CAN FD, mtu 72); the host kernels of the dev machines and CI have none, so
``tests/test_hil_modes.py`` runs this file inside user-mode Linux::

    scripts/uml-run --fd -- python -m pytest -m socketcan tests/test_hil_vcan.py
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.runner import run_scenario
from hil.scenario import Scenario, parse_delay

IFACE = "vcan0"
SYS_NET = Path("/sys/class/net") / IFACE
DATA = Path(__file__).parent / "data"
GAIN_I = DATA / "gain_pang2019_I.json"


def _reason() -> str:
    if not SYS_NET.exists():
        return f"{IFACE} not present: run through scripts/uml-run --fd (tests/test_hil_modes.py does)"
    if int((SYS_NET / "mtu").read_text()) != 72:
        return f"{IFACE} mtu is not 72 (CAN FD): scripts/uml-run --fd"
    return ""


pytestmark = [pytest.mark.socketcan, pytest.mark.skipif(bool(_reason()), reason=_reason() or "n/a")]


@pytest.mark.parametrize("delay", ["sine", "random:5:10", "constant:2.5", "zero"])
def test_lockstep_over_vcan0_with_a_firmware_process_equals_the_in_process_run(cfg, tmp_path, delay):
    """Same scenario, virtual bus in one process vs vcan0 with the firmware as its own process,
    pipelined by the least delay (depth 4, 4, 2, 0 steps): lockstep is deterministic, so the signals
    and the frames must be identical."""
    sc = Scenario(controller=GAIN_I, road="random", duration=0.4, delay=parse_delay(delay, seed=7), label="I")
    a = run_scenario(sc, config=cfg, bus="virtual", runs_dir=tmp_path / "virtual")
    b = run_scenario(sc, config=cfg, bus=f"socketcan:{IFACE}", runs_dir=tmp_path / "vcan")
    assert b.metrics["timing"]["firmware"] == "process" and b.metrics["bus"] == "socketcan"
    assert a.steps == b.steps == 400 and not b.partial
    assert a.files["signals"].read_bytes() == b.files["signals"].read_bytes()
    fw = b.metrics["e2e"]["firmware"]
    assert fw["mode"] == "ACTIVE" and fw["ticks"] == 400 and fw["crc_errors"] == 0 and fw["timeouts"] == 0
    assert b.metrics["e2e"] == a.metrics["e2e"]
    assert b.metrics["can_frames"] == a.metrics["can_frames"] == 2 * 400 + 2 * 40
    assert sorted(p.name for p in b.run_dir.iterdir()) == ["can.asc", "metrics.json", "signals.csv"]
    la, lb = _log_lines(a), _log_lines(b)
    assert la == lb      # same frames, same order, same (virtual) timestamps


def test_realtime_over_vcan0_records_timing(cfg, tmp_path):
    sc = Scenario(controller=GAIN_I, road="bump", duration=0.5, label="I")
    r = run_scenario(sc, config=cfg, bus=f"socketcan:{IFACE}", runs_dir=tmp_path, mode="realtime")
    tm = json.loads(r.files["metrics"].read_text())["timing"]
    assert r.steps == 500 and tm["mode"] == "realtime" and tm["firmware"] == "process"
    assert 0 <= tm["deadline_misses"] <= 500 and tm["cycle_jitter_us"]["p99"] >= tm["cycle_jitter_us"]["p50"]
    assert r.metrics["e2e"]["firmware"]["crc_errors"] == 0
    assert r.metrics["e2e"]["firmware"]["ticks"] >= 450      # frame-triggered (plus watchdog ticks)


def test_c_firmware_process_over_vcan0_equals_the_in_process_replica(cfg, tmp_path):
    """The node process running the generated C loop (``--firmware-impl c``) over vcan0 gives the run of the
    Python replica in-process on the virtual bus, byte for byte."""
    sc = Scenario(controller=GAIN_I, road="random", duration=0.3, delay=parse_delay("sine"), label="I")
    a = run_scenario(sc, config=cfg, bus="virtual", runs_dir=tmp_path / "virtual")
    b = run_scenario(sc, config=cfg, bus=f"socketcan:{IFACE}", runs_dir=tmp_path / "vcan", firmware_impl="c")
    tm = b.metrics["timing"]
    assert tm["firmware"] == "process" and tm["firmware_impl"] == "c" and not b.partial
    assert a.files["signals"].read_bytes() == b.files["signals"].read_bytes()
    assert b.metrics["e2e"] == a.metrics["e2e"] and b.metrics["e2e"]["firmware"]["ticks"] == 300


def _log_lines(res):
    """The ASC log's lines but the two header dates (the run's wall-clock start)."""
    return [ln for ln in res.files["can_log"].read_text().splitlines()
            if not ln.startswith(("date ", "Begin Triggerblock"))]


@pytest.mark.parametrize("delay", ["sine", "random:5:10"])
def test_compiled_engine_over_vcan0_with_its_firmware_process_equals_the_in_process_runs(cfg, tmp_path, delay):
    """The compiled engine split over vcan0 (the plant's C loop here, the C firmware served by C in
    ``python -m hil.fastnode``) gives the compiled in-process run and the nodes' vcan0 run byte for byte."""
    from hil.fastlock import run_compiled

    sc = Scenario(controller=GAIN_I, road="random", duration=0.5, delay=parse_delay(delay, seed=3), label="I")
    a = run_compiled(sc, config=cfg, runs_dir=tmp_path / "inprocess")
    b = run_compiled(sc, config=cfg, bus=f"socketcan:{IFACE}", runs_dir=tmp_path / "split")
    c = run_scenario(sc, config=cfg, bus=f"socketcan:{IFACE}", runs_dir=tmp_path / "nodes", plant_impl="c",
                     firmware_impl="c")
    tb = b.metrics["timing"]
    assert tb["engine"] == "compiled" and tb["firmware"] == "process" and b.metrics["bus"] == "socketcan"
    assert a.steps == b.steps == 500 and not b.partial
    assert a.files["signals"].read_bytes() == b.files["signals"].read_bytes() == c.files["signals"].read_bytes()
    assert _log_lines(a) == _log_lines(b) == _log_lines(c)
    assert b.metrics["e2e"] == a.metrics["e2e"] == c.metrics["e2e"]
    fw = b.metrics["e2e"]["firmware"]
    assert fw["mode"] == "ACTIVE" and fw["ticks"] == 500 and fw["crc_errors"] == 0 and fw["timeouts"] == 0
    assert b.metrics["can_frames"] == 2 * 500 + 2 * 50


def test_compiled_engine_over_vcan0_uncontrolled_still_puts_its_frames_on_the_bus(cfg, tmp_path):
    """No firmware: the plant's frames go out on vcan0 (a listener sees them) and the run is the in-process one."""
    import can

    from hil.fastlock import run_compiled

    sc = Scenario(controller="uncontrolled", road="bump", duration=0.2)
    with can.Bus(interface="socketcan", channel=IFACE, fd=True) as listener:
        b = run_compiled(sc, config=cfg, bus=f"socketcan:{IFACE}", runs_dir=tmp_path / "split")
        seen = 0
        while listener.recv(timeout=0.2) is not None:
            seen += 1
    a = run_compiled(sc, config=cfg, runs_dir=tmp_path / "inprocess")
    assert seen == b.metrics["can_frames"] == 200 + 20
    assert a.files["signals"].read_bytes() == b.files["signals"].read_bytes() and _log_lines(a) == _log_lines(b)


def test_compiled_firmware_node_without_a_plant_times_out_with_one_line(tmp_path, design_file):
    """``python -m hil.fastnode`` with nobody sending: exit 1, one error line, its status still written."""
    import subprocess
    import sys

    status = tmp_path / "fw.json"
    proc = subprocess.run([sys.executable, "-m", "hil.fastnode", "--design", str(design_file()),
                           "--bus", f"socketcan:{IFACE}", "--steps", "5", "--timeout", "0.3", "--status", str(status)],
                          capture_output=True, text=True, timeout=120,
                          stdin=subprocess.DEVNULL)
    assert proc.returncode == 1, proc.stderr
    assert proc.stderr.count("\n") == 1 and "fastnode: error: step 0:" in proc.stderr and "Traceback" not in proc.stderr
    out = json.loads(status.read_text())
    assert out["exit"] == 1 and out["status"]["ticks"] == 0


def test_cli_hil_compiled_over_vcan0(tmp_path, capsys):
    """``suspension hil --engine compiled --bus vcan0``: the split run from the command line."""
    from suspension.cli import main

    rc = main(["hil", "--gain", str(GAIN_I), "--road", "random", "--duration", "0.3", "--bus", IFACE,
               "--engine", "compiled", "--runs-dir", str(tmp_path), "--no-plots"])
    out = capsys.readouterr().out
    assert rc == 0, out
    m = json.loads(next(tmp_path.glob("*/metrics.json")).read_text())
    assert m["timing"]["engine"] == "compiled" and m["timing"]["firmware"] == "process" and m["steps"] == 300


SCHEDULE = DATA / "schedule_pang2019_I-ride" / "schedule.json"


def test_speed_schedule_over_vcan0_in_both_firmware_processes_equals_the_in_process_runs(cfg, tmp_path):
    """A speed schedule over vcan0: the replica node (``python -m hil.firmware_node``) and the compiled engine's C
    node (``python -m hil.fastnode``) load the schedule's ``schedule_fixedpoint.json`` and, over a 30 -> 110 km/h
    ramp, give the in-process runs byte for byte (the VehicleSpeed signal crosses the bus to the scheduled step)."""
    import shutil

    from codegen.export_schedule import load_scheduled_design
    from hil.fastlock import run_compiled
    from hil.scenario import parse_speed

    shutil.copytree(SCHEDULE.parent, tmp_path / "sched")
    schedule = tmp_path / "sched" / SCHEDULE.name
    # its fixed-point table beside it, as `suspension export --schedule` leaves it: each run loads it (a run would
    # otherwise derive the table and its proofs, seconds inside user-mode Linux)
    load_scheduled_design(schedule, cfg).design_file(schedule.parent)
    sc = Scenario(controller=schedule, road="random", road_class="B", duration=0.4, delay=parse_delay("sine"),
                  speed_profile=parse_speed("ramp:30:110:0.4").profile)
    assert sc.scheduled
    a = run_scenario(sc, config=cfg, bus="virtual", runs_dir=tmp_path / "virtual")
    b = run_scenario(sc, config=cfg, bus=f"socketcan:{IFACE}", runs_dir=tmp_path / "vcan")
    assert b.metrics["timing"]["firmware"] == "process" and not b.partial
    assert a.files["signals"].read_bytes() == b.files["signals"].read_bytes()
    assert _log_lines(a) == _log_lines(b) and b.metrics["e2e"] == a.metrics["e2e"]
    c = run_compiled(sc, config=cfg, runs_dir=tmp_path / "compiled")
    d = run_compiled(sc, config=cfg, bus=f"socketcan:{IFACE}", runs_dir=tmp_path / "split")
    assert d.metrics["timing"]["firmware"] == "process" and d.metrics["timing"]["engine"] == "compiled"
    assert c.files["signals"].read_bytes() == d.files["signals"].read_bytes()
    assert _log_lines(c) == _log_lines(d) and d.metrics["e2e"] == c.metrics["e2e"]
    assert d.metrics["e2e"]["firmware"]["mode"] == "ACTIVE" and d.metrics["e2e"]["firmware"]["ticks"] == 400
