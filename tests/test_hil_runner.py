"""Lockstep HIL runner: files, determinism, delayed application of the logged force, control benefit,
Ctrl-C, scenario validation, buses closed."""

from __future__ import annotations

import json
import math
from pathlib import Path

import can
import numpy as np
import pytest

from can_bus.codec import Codec
from can_bus.factory import open_buses
from hil.outputs import SIGNAL_COLUMNS
from hil.plant import DelaySchedule
from hil.runner import run_scenario
from hil.scenario import UNCONTROLLED, Scenario, parse_delay
from suspension_core.errors import ConfigError

DATA = Path(__file__).parent / "data"
GAIN_I = DATA / "gain_pang2019_I.json"
GAIN_II = DATA / "gain_pang2019_II.json"


def _csv(path: Path) -> np.ndarray:
    return np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


@pytest.fixture(autouse=True)
def _no_bus_left_open():
    yield
    assert open_buses() == ()


def test_bump_and_random_runs_write_the_files(cfg, tmp_path):
    for road in ("bump", "random"):
        res = run_scenario(Scenario(controller=GAIN_I, road=road, duration=0.3, label="I"), config=cfg,
                           runs_dir=tmp_path)
        assert res.steps == 300 and not res.partial
        assert sorted(p.name for p in res.run_dir.iterdir()) == ["can.asc", "metrics.json", "signals.csv"]
        header = res.files["signals"].read_text().splitlines()[0].split(",")
        assert tuple(header) == SIGNAL_COLUMNS
        assert _csv(res.files["signals"]).shape == (300, len(SIGNAL_COLUMNS))
        m = json.loads(res.files["metrics"].read_text())
        assert m["partial"] is False and m["steps"] == 300
        assert m["ride"]["n_samples"] == 300 and m["e2e"]["firmware"]["crc_errors"] == 0
        assert m["e2e"]["firmware"]["mode"] == "ACTIVE" and m["timing"]["real_time_factor"] > 0
        frames = list(can.ASCReader(str(res.files["can_log"])))
        # per step: sensors + actuator; every 10 steps: PlantStatus + CtrlStatus
        assert len(frames) == m["can_frames"] == 2 * 300 + 2 * 30
        assert res.run_dir.name.startswith(f"I-{road}")


def test_same_scenario_twice_is_identical_and_not_overwritten(cfg, tmp_path):
    sc = Scenario(controller=GAIN_I, road="random", duration=0.25, delay=parse_delay("random", seed=3), seed=3)
    a = run_scenario(sc, config=cfg, runs_dir=tmp_path)
    b = run_scenario(sc, config=cfg, runs_dir=tmp_path)
    assert a.run_dir != b.run_dir and b.run_dir.name == a.run_dir.name + "-2"
    assert a.files["signals"].read_bytes() == b.files["signals"].read_bytes()
    fa = [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in can.ASCReader(str(a.files["can_log"]))]
    fb = [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in can.ASCReader(str(b.files["can_log"]))]
    assert fa == fb
    assert a.metrics["ride"] == b.metrics["ride"] and a.metrics["e2e"] == b.metrics["e2e"]
    with pytest.raises(ConfigError, match="already exists"):
        run_scenario(sc, config=cfg, runs_dir=tmp_path, name=a.run_dir.name)


@pytest.mark.parametrize("delay", ["constant:7.5", "sine"])
def test_logged_force_is_applied_one_delay_later(cfg, tmp_path, delay):
    ds = parse_delay(delay)
    res = run_scenario(Scenario(controller=GAIN_I, road="bump", duration=1.3, delay=ds), config=cfg, runs_dir=tmp_path)
    codec = Codec()
    cmds = [codec.decode(m).value for m in can.ASCReader(str(res.files["can_log"])) if m.arbitration_id == 0x100]
    assert len(cmds) == res.steps
    u_log = np.array([[c.uf, c.ur] for c in cmds])
    sig = _csv(res.files["signals"])
    col = {c: i for i, c in enumerate(SIGNAL_COLUMNS)}
    assert np.array_equal(sig[:, [col["u_cmd_f"], col["u_cmd_r"]]], u_log)
    Ts = 1e-3
    arrivals = np.array([ds.arrival(j * Ts) for j in range(res.steps)])
    applied = sig[:, [col["u_applied_f"], col["u_applied_r"]]]
    for k in range(res.steps):
        j = int(np.searchsorted(arrivals, k * Ts + 1e-12, side="right")) - 1
        want = np.clip(u_log[j], -1500, 1500) if j >= 0 else np.zeros(2)
        assert np.array_equal(applied[k], want), k
    if delay.startswith("constant"):
        assert np.array_equal(applied[8:], np.clip(u_log[:-8], -1500, 1500))
    assert np.abs(applied).max() > 100.0   # the bump really made the controller push


def _rms_bump(cfg, tmp_path, controller, **kw):
    res = run_scenario(Scenario(controller=controller, road="bump", duration=2.5, **kw), config=cfg, runs_dir=tmp_path)
    return res.metrics["ride"]["rms_d2zc"]


def test_control_lowers_heave_rms_under_the_bump(cfg, tmp_path):
    assert _rms_bump(cfg, tmp_path, GAIN_II) < 0.8 * _rms_bump(cfg, tmp_path, UNCONTROLLED)


@pytest.mark.xfail(strict=True, reason="Controller I (as synthesised) saturates on the bump and raises RMS d2zc "
                                       "above the uncontrolled car (1.72 vs 1.41 m/s^2 over 3 s, also offline "
                                       "in float)")
def test_controller_I_lowers_heave_rms_under_the_bump(cfg, tmp_path):
    assert _rms_bump(cfg, tmp_path, GAIN_I) < _rms_bump(cfg, tmp_path, UNCONTROLLED)


def test_ctrl_c_keeps_a_partial_run(cfg, tmp_path):
    def stop(k, n):
        if k == 149:
            raise KeyboardInterrupt

    res = run_scenario(Scenario(controller=GAIN_I, road="bump", duration=1.0), config=cfg, runs_dir=tmp_path,
                       on_step=stop)
    assert res.partial and res.steps == 150
    m = json.loads(res.files["metrics"].read_text())
    assert m["partial"] is True and m["steps"] == 150 and m["steps_planned"] == 1000
    assert _csv(res.files["signals"]).shape[0] == 150
    assert len(list(can.ASCReader(str(res.files["can_log"])))) == 2 * 150 + 2 * 15
    assert not list(res.run_dir.glob(".*.tmp"))


def test_uncontrolled_run_has_zero_force(cfg, tmp_path):
    res = run_scenario(Scenario(road="random", duration=0.2), config=cfg, runs_dir=tmp_path)
    sig = _csv(res.files["signals"])
    col = {c: i for i, c in enumerate(SIGNAL_COLUMNS)}
    assert np.all(sig[:, col["u_applied_f"]] == 0) and np.all(sig[:, col["mode"]] == -1)
    assert "firmware" not in res.metrics["e2e"]


@pytest.mark.parametrize("kw, match", [
    (dict(road="gravel"), "scenario road = 'gravel'"),
    (dict(road_class="Z"), "road class = 'Z'"),
    (dict(seed=-1), "seed = -1"),
    (dict(duration=0.0), "duration = 0.0"),
    (dict(duration=math.inf), "duration = inf"),
    (dict(mass=-690.0), "mass = -690.0"),
    (dict(speed=float("nan")), "speed = nan"),
    (dict(controller=""), "controller = ''"),
    (dict(delay="sine"), "delay = 'sine'"),
])
def test_bad_scenarios_are_refused_in_one_line(kw, match):
    with pytest.raises(ConfigError, match=match) as ei:
        Scenario(**kw)
    assert "\n" not in str(ei.value)


@pytest.mark.parametrize("spec, match", [("wobble", "delay 'wobble'"), ("constant:x", "milliseconds"),
                                         ("constant:-1", "mean = -0.001")])
def test_bad_delay_specs(spec, match):
    with pytest.raises(ConfigError, match=match):
        parse_delay(spec)


def test_missing_gain_file(cfg, tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        run_scenario(Scenario(controller=tmp_path / "nope.json"), config=cfg, runs_dir=tmp_path)
    assert DelaySchedule() == parse_delay("sine")


def test_cli_hil(tmp_path, capsys):
    from suspension.cli import main

    rc = main(["-q", "hil", "--controller", "I", "--gain", str(GAIN_I), "--road", "random", "--duration", "0.2",
               "--runs-dir", str(tmp_path), "--name", "cli"])
    out = capsys.readouterr().out
    assert rc == 0 and (tmp_path / "cli" / "metrics.json").is_file() and "RMS d2zc" in out
    rc = main(["hil", "--controller", "III", "--build-dir", str(tmp_path / "none"), "--runs-dir", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 2 and "suspension synth --controller III" in err and len(err.strip().splitlines()) == 1
    # Controller I: `synth` writes the ride design unless told --method paper, so the hint says so and names the
    # ride design's gain when it is there (following the hint must give the file asked for)
    ride = tmp_path / "b" / "pang2019_I-ride" / "gain.json"
    ride.parent.mkdir(parents=True)
    ride.write_text("{}")
    rc = main(["hil", "--build-dir", str(tmp_path / "b"), "--runs-dir", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and not (tmp_path / "r").exists()
    assert f"run `suspension synth --controller I --method paper --build-dir {tmp_path / 'b'}` first" in err
    assert f"or give --gain {ride} (the ride design)" in err


def test_progress_line_writes_to_the_current_stderr(capsys):
    """The progress line resolves sys.stderr when created (pytest swaps it per test)."""
    from suspension.progress import StepProgress

    p = StepProgress(after_s=0.0)
    p(0, 128)          # the first step starts the clock (setup such as a node process is not in the eta)
    p(64, 128)
    err = capsys.readouterr().err
    assert "hil: step 65/128 (50.8 %)" in err and "s left" in err       # a log: plain lines


def test_cli_writes_the_response_plot(tmp_path, capsys):
    from suspension.cli import main

    rc = main(["-q", "hil", "--controller", "none", "--road", "bump", "--duration", "0.3",
               "--runs-dir", str(tmp_path), "--name", "plot"])
    assert rc == 0
    png = tmp_path / "plot" / "response.png"
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert str(png) in capsys.readouterr().out


def test_plot_refuses_a_folder_without_signals(tmp_path):
    from hil.plots import plot_run
    from suspension_core.errors import ArtifactError

    with pytest.raises(ArtifactError, match="signals.csv"):
        plot_run(tmp_path)
