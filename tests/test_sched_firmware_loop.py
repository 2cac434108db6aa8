"""The generated C firmware loop around the speed-scheduled step (``suspension_fw.c`` rendered for a
``ScheduledDesign``, around ``suspension_sched.c``) against the replica loop (``FirmwareLoop`` with the
``ScheduledReplica`` fed each sample's ``VehicleSpeed``): the same frames every tick and the same counters and
controller state, on a fuzz corpus whose speed walks and jumps over the whole DBC range; a C loop that ignored the
speed is caught; the loop's speed range is the DBC's, in the header and in the replica."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from fwbuild import check_arm_firmware_build

from can_bus.codec import Codec
from codegen import build
from codegen.export_schedule import load_scheduled_design
from codegen.render import FW_HEADER_NAME, FW_SOURCE_NAME, render_all
from codegen.render_schedule import render_schedule
from firmware_model.c_core import render_and_build
from firmware_model.c_loop import CFirmwareLoop
from firmware_model.firmware import firmware_loop
from firmware_model.fuzz import SANITIZE_FLAGS, generate_corpus, run_fuzz

DATA = Path(__file__).parent / "data"
SHIPPED = DATA / "schedule_pang2019_I-ride" / "schedule.json"
HAVE_ARM = shutil.which(build.ARM_CC) is not None


@pytest.fixture(scope="module")
def design(cfg):
    return load_scheduled_design(SHIPPED, cfg).design


@pytest.fixture(scope="module")
def c_loop(design, tmp_path_factory):
    """The shipped schedule's C loop, built with UBSan (undefined behaviour aborts the test process)."""
    return CFirmwareLoop(design, render_and_build(design, tmp_path_factory.mktemp("sched-fw"),
                                                  extra_flags=SANITIZE_FLAGS))


def test_c_loop_is_the_replica_loop_under_fuzzing_with_a_varying_speed(design, c_loop):
    """40 000 frames: clean stretches, chaos, silences, floods, restarts, extreme values; VehicleSpeed a random
    walk with jumps to anywhere in 0 .. 655.35 km/h (the grid's ends held beyond 20 / 130 km/h)."""
    corpus = generate_corpus(40_000, seed=11, speed=True)
    sensors = Codec().db.get_message_by_name("PlantSensors")
    speeds = {sensors.decode(bytes(m.data), scaling=False)["VehicleSpeed"] for t in corpus for m in t.frames
              if m.arbitration_id == sensors.frame_id and len(m.data) == sensors.length}
    assert len(speeds) > 1000 and min(speeds) < design.speed_raw[0] and max(speeds) > design.speed_raw[-1]
    rep = run_fuzz(design, corpus, c_loop, checkpoint_every=500)
    assert rep.ok, rep.findings[:3]
    assert rep.modes["ACTIVE"] > 1000 and rep.totals["recoveries"] > 0 and rep.totals["out_of_range"] > 0


def test_speed_stream_leaves_the_rest_of_the_corpus_alone():
    a, b = generate_corpus(3000, seed=5), generate_corpus(3000, seed=5, speed=True)
    assert [len(t.frames) for t in a] == [len(t.frames) for t in b]
    diff = [(bytes(x.data), bytes(y.data)) for s, t in zip(a, b) for x, y in zip(s.frames, t.frames)
            if bytes(x.data) != bytes(y.data)]
    sig = Codec().db.get_message_by_name("PlantSensors").get_signal_by_name("VehicleSpeed")
    lo, hi = sig.start // 8, (sig.start + sig.length) // 8
    assert diff and all(len(x) == len(y) and x[1:lo] + x[hi:] == y[1:lo] + y[hi:] for x, y in diff)  # speed, CRC


def test_a_loop_that_ignores_the_speed_is_caught(design, tmp_path):
    """The same C with the step's speed argument replaced by a constant 45 km/h: the fuzz run reports mismatches."""
    def constant_speed(files):
        src = files[FW_SOURCE_NAME]
        assert src.count("(uint16_t)fw->last_sample[SUSPENSION_FW_IN_VEHICLE_SPEED]") == 2
        return {**files, FW_SOURCE_NAME: src.replace("(uint16_t)fw->last_sample[SUSPENSION_FW_IN_VEHICLE_SPEED]",
                                                     "(uint16_t)4500u")}

    broken = CFirmwareLoop(design, render_and_build(design, tmp_path, patch=constant_speed))
    rep = run_fuzz(design, generate_corpus(5000, seed=2, speed=True), broken, max_findings=3)
    assert [f.kind for f in rep.findings][:1] == ["mismatch"]


def test_speed_range_is_the_dbcs_in_header_and_replica(design):
    header = render_schedule(design)[FW_HEADER_NAME]
    lo = int(re.search(r"#define SUSPENSION_FW_RAW_VEHICLE_SPEED_MIN \(INT32_C\((-?\d+)\)\)", header).group(1))
    hi = int(re.search(r"#define SUSPENSION_FW_RAW_VEHICLE_SPEED_MAX \(INT32_C\((-?\d+)\)\)", header).group(1))
    assert (lo, hi) == firmware_loop(design).raw_limits["VehicleSpeed"] == (0, 65535)
    assert '#include "suspension_sched.h"' in header and "suspension_sched_state_t ctrl;" in header


def test_fixed_gain_loop_has_no_speed(cfg):
    """The fixed-gain firmware loop is rendered from the same template without the speed: no sample constants."""
    from codegen.export import load_design

    files = render_all(load_design(DATA / "gain_pang2019_I-ride.json", cfg).design)
    assert "VEHICLE_SPEED" not in files[FW_HEADER_NAME] + files[FW_SOURCE_NAME]
    assert "last_sample[SUSPENSION_CTRL_N_IN]" in files[FW_HEADER_NAME]


@pytest.mark.skipif(not HAVE_ARM, reason=f"{build.ARM_CC} not installed (CI installs it with .ci/install-cross)")
def test_scheduled_firmware_builds_for_cortex_m4_without_warnings_or_static_ram(design, tmp_path):
    check_arm_firmware_build(render_schedule(design), tmp_path, "suspension_sched")


def test_fuzz_cli_takes_a_schedule():
    r = subprocess.run([sys.executable, "-m", "firmware_model.fuzz", "--frames", "3000", "--seed", "4", "--schedule",
                        str(SHIPPED)], capture_output=True, text=True, cwd=Path(__file__).parent.parent)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("fuzz OK:") and "schedule pang2019_I-ride-sched" in r.stdout
    both = subprocess.run([sys.executable, "-m", "firmware_model.fuzz", "--gain", "x.json", "--schedule",
                           str(SHIPPED)], capture_output=True, text=True)
    assert both.returncode == 2 and "--gain and --schedule" in both.stderr
