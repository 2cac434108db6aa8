"""The HIL with the generated C firmware loop as the firmware node (``--firmware-impl c``): the same run as
with the Python replica, byte for byte, including under injected faults; the choice is recorded and
refused when unknown."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.faults import parse_faults
from hil.runner import run_scenario
from hil.scenario import Scenario, parse_delay
from suspension_core.errors import ConfigError

GAIN = Path(__file__).parent / "data" / "gain_pang2019_I.json"
#: every fault kind whose effect reaches the firmware (lost, corrupted, repeated, silenced, out-of-range
#: frames, restarts, lost commands, a babbling node)
FAULTS = ("loss:0.05,crc:0.02,repeat:0.02,burst:0.3:0.02,silence:0.5:0.01,oor:0.7:0.002,restart:0.8,"
          "cmdloss:0.02,babble:0.9:0.01")


def _run(cfg, tmp_path: Path, impl: str, road: str, faults: str | None, name: str):
    sc = Scenario(controller=GAIN, road=road, duration=1.2, delay=parse_delay("sine"), label="I", seed=3)
    return run_scenario(sc, config=cfg, runs_dir=tmp_path, name=name, firmware_impl=impl,
                        faults=parse_faults(faults, seed=5) if faults else None)


@pytest.mark.parametrize("road, faults", [("random", None), ("bump", None), ("random", FAULTS)])
def test_c_firmware_run_equals_the_replica_run(cfg, tmp_path, road, faults):
    py = _run(cfg, tmp_path, "replica", road, faults, "py")
    c = _run(cfg, tmp_path, "c", road, faults, "c")
    # every signal of every step, and every frame on the bus (but the header's wall-clock dates)
    assert py.files["signals"].read_bytes() == c.files["signals"].read_bytes()
    logs = [[ln for ln in r.files["can_log"].read_text().splitlines()
             if not ln.startswith(("date ", "Begin Triggerblock"))] for r in (py, c)]
    assert len(logs[0]) > 1000
    assert logs[0] == logs[1]
    mp, mc = (json.loads(r.files["metrics"].read_text()) for r in (py, c))
    assert mp["e2e"] == mc["e2e"] and mp["ride"] == mc["ride"]
    assert mp["timing"]["firmware_impl"] == "replica" and mc["timing"]["firmware_impl"] == "c"
    if faults:
        assert mp["faults_injected"] == mc["faults_injected"]
        fw = mc["e2e"]["firmware"]
        assert fw["crc_errors"] > 0 and fw["lost_frames"] > 0 and fw["fail_safe_entries"] > 0
    else:
        assert mc["e2e"]["firmware"]["mode"] == "ACTIVE"


def test_unknown_firmware_implementation_is_refused(cfg, tmp_path):
    sc = Scenario(controller=GAIN, road="bump", duration=0.1, delay=parse_delay("sine"), label="I")
    with pytest.raises(ConfigError, match=r"firmware implementation 'rust': expected one of replica, c"):
        run_scenario(sc, config=cfg, runs_dir=tmp_path, firmware_impl="rust")
    assert not any(tmp_path.iterdir())


def test_cli_firmware_impl(tmp_path, capsys):
    from suspension.cli import main

    rc = main(["hil", "--gain", str(GAIN), "--road", "bump", "--duration", "0.3", "--firmware-impl", "c",
               "--runs-dir", str(tmp_path), "--name", "c", "--no-plots"])
    assert rc == 0
    m = json.loads((tmp_path / "c" / "metrics.json").read_text())
    assert m["timing"]["firmware_impl"] == "c" and m["e2e"]["firmware"]["mode"] == "ACTIVE"
    capsys.readouterr()
    with pytest.raises(SystemExit) as ei:
        main(["hil", "--gain", str(GAIN), "--firmware-impl", "rust", "--runs-dir", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert ei.value.code == 2 and "--firmware-impl: invalid choice: 'rust'" in err[-1]


def test_the_c_firmware_is_built_once_per_design_in_the_cache(cfg, tmp_path, monkeypatch):
    from codegen.fixedpoint import design_from_artifact
    from firmware_model.c_core import cached_library
    from synthesis.artifact import read_gain

    monkeypatch.setenv("SUSPENSION_CACHE", str(tmp_path / "cache"))
    d = design_from_artifact(read_gain(GAIN), cfg.controller.Ts, cfg.vehicle.preview_delay, cfg.design.umax)
    a = cached_library(d)
    mtime = a.stat().st_mtime_ns
    assert cached_library(d) == a and a.stat().st_mtime_ns == mtime      # not rebuilt
    assert a.is_file() and a.parent.parent.parent == tmp_path / "cache"
    other = cached_library(d, extra_flags=("-DSUSPENSION_TEST_FLAG=1",))   # other inputs, other build
    assert other != a and other.is_file()
    assert sorted(p.name for p in (tmp_path / "cache").iterdir()) == sorted([a.parent.parent.name,
                                                                             other.parent.parent.name])
    # a build that fails leaves nothing behind
    from codegen.cache import cached_build

    def broken(folder):
        (folder / "half").write_text("x")
        raise RuntimeError("compiler crashed")

    with pytest.raises(RuntimeError, match="compiler crashed"):
        cached_build("fw", ["nothing like it"], broken)
    assert len(list((tmp_path / "cache").iterdir())) == 2


@pytest.mark.parametrize("road", ["random", "bump"])
def test_compiled_plant_run_equals_the_python_plant_run(cfg, tmp_path, road):
    """``--plant c`` (hil.cplant) in the runner: the same run as the Python plant to the last bits of the
    states (the C core equals the Python integrator bit for bit in modal coordinates; only the final
    modal-to-state sum rounds differently), and the same frames, counters and modes."""
    import numpy as np

    from hil.plots import load_signals

    sc = Scenario(controller=GAIN, road=road, duration=1.5, delay=parse_delay("sine"), label="I")
    py = run_scenario(sc, config=cfg, runs_dir=tmp_path, name="py")
    c = run_scenario(sc, config=cfg, runs_dir=tmp_path, name="c", plant_impl="c", firmware_impl="c")
    assert c.metrics["timing"]["plant_impl"] == "c" and py.metrics["timing"]["plant_impl"] == "python"
    a, b = load_signals(py.run_dir), load_signals(c.run_dir)
    assert set(a) == set(b) and len(a["t"]) == len(b["t"]) == 1500
    moved = 0
    for k in a:
        scale = max(1.0, float(np.abs(a[k]).max()))
        assert np.allclose(a[k], b[k], rtol=0.0, atol=1e-13 * scale), k
        moved += int(np.any(a[k] != b[k]))
    assert np.array_equal(a["mode"], b["mode"]) and np.array_equal(a["u_cmd_f"], b["u_cmd_f"])
    assert np.abs(a["zsf_zuf"]).max() > 1e-3        # the car moved: the comparison is not of zeros
    assert c.metrics["e2e"] == py.metrics["e2e"] and c.metrics["can_frames"] == py.metrics["can_frames"]
    with pytest.raises(ConfigError, match=r"plant implementation 'fortran': expected one of python, c"):
        run_scenario(sc, config=cfg, runs_dir=tmp_path, plant_impl="fortran")


def test_cli_compiled_engine(tmp_path, capsys):
    from suspension.cli import main

    rc = main(["hil", "--gain", str(GAIN), "--road", "random", "--duration", "0.5", "--engine", "compiled",
               "--runs-dir", str(tmp_path), "--name", "fast", "--no-plots"])
    assert rc == 0
    m = json.loads((tmp_path / "fast" / "metrics.json").read_text())
    assert m["timing"]["engine"] == "compiled" and m["steps"] == 500
    assert m["timing"]["plant_impl"] == "c" and m["timing"]["firmware_impl"] == "c"
    capsys.readouterr()
    for extra, needle in ((["--mode", "realtime"], "mode 'realtime' is not supported"),
                          (["--plant", "python"], "plant implementation 'python' is not supported"),
                          (["--firmware-impl", "replica"], "'replica'"),
                          (["--bus", "vcan0", "--faults", "loss:0.1"], "faults over 'socketcan:vcan0'"),
                          (["--bus", "vcan0", "--firmware", "inprocess"], "firmware placement 'inprocess'")):
        rc = main(["hil", "--gain", str(GAIN), "--duration", "0.1", "--engine", "compiled",
                   "--runs-dir", str(tmp_path / "refused"), *extra])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and needle in err[0], (extra, err)
    assert not (tmp_path / "refused").exists() or not any((tmp_path / "refused").iterdir())
