"""CAN logs through python-can's writers (issue 16, item 4): ``--can-log {asc,blf,log,none}``.

For each format a short HIL run (virtual bus, 0.2 s) writes its log; python-can's reader reads it back
frame for frame (the count the run logged, identifiers, data, direction, timestamps within the format's
resolution), cantools decodes the frames to the values of ``signals.csv``; the channel is 1 (ASC, BLF) and
the header dates are the run's wall-clock start; the compiled engine writes the same frames; ``none``
writes no log; a bad format is refused in one line, with nothing written.
"""

from __future__ import annotations

import datetime
import json
import re
import time
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from can_bus.layout import DBC_PATH
from hil.outputs import CAN_LOG_FORMATS, SIGNAL_COLUMNS, CanLog, can_log_file
from hil.runner import run_scenario
from hil.scenario import Scenario, parse_delay
from suspension.cli import main
from suspension_core.errors import ConfigError

DATA = Path(__file__).parent / "data"
GAIN_I = DATA / "gain_pang2019_I.json"
DURATION, STEPS = 0.2, 200
#: per step PlantSensors + ActuatorCmd, every 10 steps PlantStatus + CtrlStatus
FRAMES = 2 * STEPS + 2 * (STEPS // 10)
READERS = {"asc": can.ASCReader, "blf": can.BLFReader, "log": can.CanutilsLogReader}
#: how close a timestamp read back is to the frame's time: ASC and candump logs print microseconds; BLF
#: keeps nanoseconds, after the run's start (~1.8e9 s: doubles of 0.24 us)
RESOLUTION = {"asc": 1e-6, "blf": 1e-6, "log": 1.5e-6}


def _scenario() -> Scenario:
    return Scenario(controller=GAIN_I, road="random", duration=DURATION, delay=parse_delay("sine"), label="I")


def _run(cfg, tmp_path: Path, fmt: str, name: str = "run", **kw):
    return run_scenario(_scenario(), config=cfg, runs_dir=tmp_path, name=name, can_log=fmt, **kw)


def _read(res) -> list[can.Message]:
    path = res.files["can_log"]
    return list(READERS[path.suffix[1:]](str(path)))


def _times(res, frames: list[can.Message]) -> np.ndarray:
    """The frames' times read back, as run time (ASC: relative to the first frame, at t = 0)."""
    t = np.array([m.timestamp for m in frames])
    return t if res.files["can_log"].suffix == ".asc" else t - res.metrics["timing"]["wall_clock_start"]


def _expected_times(frames: list[can.Message], Ts: float) -> np.ndarray:
    """Each frame's virtual time: the step it belongs to (its SampleStep / Step, or the step of the last
    PlantSensors for the firmware's frames) times Ts."""
    db = cantools.database.load_file(str(DBC_PATH))
    out, k = [], 0
    for m in frames:
        msg = db.get_message_by_frame_id(m.arbitration_id)
        if msg.name == "PlantSensors":
            k = db.decode_message(m.arbitration_id, bytes(m.data), decode_choices=False)["SampleStep"]
        elif msg.name == "PlantStatus":
            k = db.decode_message(m.arbitration_id, bytes(m.data), decode_choices=False)["Step"]
        out.append(k * Ts)
    return np.array(out)


def _asc_date(text: str) -> datetime.datetime:
    """An ASC header date (``can.ASCWriter.FORMAT_DATE``: ``Fri Dec 18 17:03:08.5 2026``, milliseconds unpadded)."""
    m = re.fullmatch(r"(\w+ \w+ \d+ \d+:\d+:\d+)\.(\d+) (\d+)", text)
    assert m, text
    return datetime.datetime.strptime(f"{m[1]} {m[3]}", "%a %b %d %H:%M:%S %Y") + \
        datetime.timedelta(milliseconds=int(m[2]))


@pytest.mark.parametrize("fmt", ["asc", "blf", "log"])
def test_each_format_reads_back_frame_for_frame_and_decodes_to_the_signals(cfg, tmp_path, fmt):
    before = time.time()
    res = _run(cfg, tmp_path, fmt)
    after = time.time()
    assert res.steps == STEPS and not res.partial
    assert sorted(p.name for p in res.run_dir.iterdir()) == sorted([f"can.{fmt}", "metrics.json", "signals.csv"])
    assert res.metrics["can_log"] == {"format": fmt, "file": f"can.{fmt}"}
    assert json.loads(res.files["metrics"].read_text())["can_log"] == res.metrics["can_log"]
    start = res.metrics["timing"]["wall_clock_start"]
    assert before <= start <= after
    frames = _read(res)
    assert len(frames) == res.metrics["can_frames"] == FRAMES
    # the frames are those of the ASC log (the reference, line for line python-can's ASCWriter)
    ref = _read(_run(cfg, tmp_path, "asc", name="ref")) if fmt != "asc" else frames
    assert [(m.arbitration_id, bytes(m.data), m.is_rx, m.is_fd, m.bitrate_switch) for m in frames] == \
        [(m.arbitration_id, bytes(m.data), m.is_rx, m.is_fd, m.bitrate_switch) for m in ref]
    Ts = float(cfg.controller.Ts)
    assert np.allclose(_times(res, frames), _expected_times(frames, Ts), rtol=0, atol=RESOLUTION[fmt])
    # one bus: ASC / BLF channel 1 (python-can's readers give 0), the candump log names the interface
    assert {m.channel for m in frames} == ({"vcan0"} if fmt == "log" else {0})
    # cantools decodes the frames to the values of signals.csv
    db = cantools.database.load_file(str(DBC_PATH))
    sig = np.loadtxt(res.files["signals"], delimiter=",", skiprows=1)
    col = {c: i for i, c in enumerate(SIGNAL_COLUMNS)}
    states = [("SuspDeflF", "zsf_zuf"), ("SuspDeflR", "zsr_zur"), ("BodyVelF", "dzsf"), ("BodyVelR", "dzsr"),
              ("TyreDeflF", "zuf_zrf"), ("TyreDeflR", "zur_zrr"), ("WheelVelF", "dzuf"), ("WheelVelR", "dzur"),
              ("RoadVelF", "road_vel_f")]
    sensors = [db.decode_message(m.arbitration_id, bytes(m.data), decode_choices=False) for m in frames
               if m.arbitration_id == db.get_message_by_name("PlantSensors").frame_id]
    cmds = [db.decode_message(m.arbitration_id, bytes(m.data), decode_choices=False) for m in frames
            if m.arbitration_id == db.get_message_by_name("ActuatorCmd").frame_id]
    assert len(sensors) == len(cmds) == STEPS
    assert [s["SampleStep"] for s in sensors] == list(range(STEPS))
    for name, column in states:
        lsb = db.get_message_by_name("PlantSensors").get_signal_by_name(name).scale
        got = np.array([s[name] for s in sensors])
        assert np.all(np.abs(got - sig[:, col[column]]) <= 0.5 * lsb * (1 + 1e-9)), name
    u = np.array([[c["ForceF"], c["ForceR"]] for c in cmds])
    assert np.allclose(u, sig[:, [col["u_cmd_f"], col["u_cmd_r"]]], rtol=1e-12, atol=1e-9)
    assert [c["Mode"] for c in cmds] == sig[:, col["mode"]].astype(int).tolist()


def test_asc_channel_1_and_header_dated_by_the_run(cfg, tmp_path):
    before = time.time()
    res = _run(cfg, tmp_path, "asc")
    lines = res.files["can_log"].read_text().splitlines()
    start = res.metrics["timing"]["wall_clock_start"]
    assert before <= start
    assert lines[0].startswith("date ") and lines[3].startswith("Begin Triggerblock ")
    date, block = _asc_date(lines[0].removeprefix("date ")), _asc_date(lines[3].removeprefix("Begin Triggerblock "))
    local = datetime.datetime.fromtimestamp(start)
    for d in (date, block):     # local time, milliseconds (what Vector tools read)
        assert abs((d - local).total_seconds()) < 2e-3, (d, local)
    frames = [ln.split() for ln in lines if ln.lstrip()[:1].isdigit() and "CANFD" in ln]
    assert len(frames) == FRAMES and {f[2] for f in frames} == {"1"}      # "<time> CANFD 1 Rx|Tx ..."
    assert float(frames[0][0]) == 0.0 and float(frames[-1][0]) == pytest.approx((STEPS - 1) * 1e-3)


def test_none_writes_no_log(cfg, tmp_path):
    res = _run(cfg, tmp_path, "none")
    assert sorted(p.name for p in res.run_dir.iterdir()) == ["metrics.json", "signals.csv"]
    assert "can_log" not in res.files and res.metrics["can_log"] == {"format": "none", "file": None}
    assert res.metrics["can_frames"] == FRAMES
    ref = _run(cfg, tmp_path, "asc", name="ref")
    assert ref.files["signals"].read_bytes() == res.files["signals"].read_bytes()


@pytest.mark.parametrize("fmt", ["asc", "blf", "log", "none"])
def test_compiled_engine_writes_the_same_log(cfg, tmp_path, fmt):
    from hil.fastlock import run_compiled

    sc = Scenario(controller=GAIN_I, road="random", duration=DURATION, delay=parse_delay("sine"), label="I",
                  seed=2)
    faults = None
    if fmt == "blf":        # babble: frames of a third kind, in the records too
        from hil.faults import parse_faults

        faults = parse_faults("babble:0.05:0.02,loss:0.05", seed=3)
    ref = run_scenario(sc, config=cfg, runs_dir=tmp_path, name="ref", can_log=fmt, plant_impl="c",
                       firmware_impl="c", faults=faults)
    fast = run_compiled(sc, config=cfg, runs_dir=tmp_path, name="fast", can_log=fmt, faults=faults)
    assert fast.metrics["can_frames"] == ref.metrics["can_frames"] and fast.metrics["can_log"] == ref.metrics["can_log"]
    if fmt == "none":
        assert "can_log" not in fast.files and sorted(p.name for p in fast.run_dir.iterdir()) == \
            ["metrics.json", "signals.csv"]
        return
    if fmt == "asc":     # line for line, but the header's dates
        body = [[ln for ln in r.files["can_log"].read_text().splitlines()
                 if not ln.startswith(("date ", "Begin Triggerblock"))] for r in (ref, fast)]
        assert body[0] == body[1]
    a, b = _read(ref), _read(fast)
    assert len(a) == len(b) == ref.metrics["can_frames"]
    assert [(m.arbitration_id, bytes(m.data), m.is_rx, m.is_fd, m.bitrate_switch, m.channel) for m in a] == \
        [(m.arbitration_id, bytes(m.data), m.is_rx, m.is_fd, m.bitrate_switch, m.channel) for m in b]
    assert np.allclose(_times(ref, a), _times(fast, b), rtol=0, atol=2 * RESOLUTION[fmt])
    if faults is not None:
        assert fast.metrics["e2e"]["plant"]["foreign_frames"] > 0


def test_can_log_writers_by_suffix(tmp_path):
    start = 1.8e9
    m = can.Message(arbitration_id=0x110, data=bytes(range(48)), is_fd=True, bitrate_switch=True)
    for fmt in ("asc", "blf", "log"):
        with CanLog(tmp_path / f"can.{fmt}", start=start, channel_name="vcan3") as log:
            for k in range(3):
                log.write(m, 0.5 + k * 1e-3, tx=bool(k % 2))
                assert m.timestamp == 0.5 + k * 1e-3       # left at the virtual time
        got = list(READERS[fmt](str(tmp_path / f"can.{fmt}")))
        assert [bytes(g.data) for g in got] == [bytes(m.data)] * 3 and [g.is_rx for g in got] == [True, False, True]
        t = np.array([g.timestamp for g in got]) - (0 if fmt == "asc" else start + 0.5)
        assert np.allclose(t, [0, 1e-3, 2e-3], atol=RESOLUTION[fmt])
        assert {g.channel for g in got} == ({"vcan3"} if fmt == "log" else {0})
    with CanLog(None) as log:
        log.write(m, 0.0, tx=True)
    assert log.frames == 1 and log.format == "none"
    with pytest.raises(ConfigError, match="expected a .asc, .blf or .log file"):
        CanLog(tmp_path / "can.mf4")
    assert [can_log_file(f) for f in CAN_LOG_FORMATS] == ["can.asc", "can.blf", "can.log", None]


def test_bad_format_is_refused_in_one_line_and_nothing_is_written(cfg, tmp_path, capsys):
    with pytest.raises(ConfigError, match=r"CAN log format 'mf4': expected one of asc, blf, log, none"):
        _run(cfg, tmp_path / "runs", "mf4")
    assert not (tmp_path / "runs").exists()
    for cmd in (["hil", "--controller", "I", "--gain", str(GAIN_I)], ["demo"], ["report"], ["faults"], ["soak"]):
        with pytest.raises(SystemExit) as ei:     # argparse: the usage, then one error line
            main([*cmd, "--can-log", "mf4", "--runs-dir", str(tmp_path / "cli")])
        lines = capsys.readouterr().err.strip().splitlines()
        errors = [ln for ln in lines if "error:" in ln]
        assert ei.value.code == 2 and errors == [lines[-1]], (cmd, lines)
        assert "--can-log" in errors[0] and "'mf4'" in errors[0] and "asc" in errors[0], errors
    assert not (tmp_path / "cli").exists()
