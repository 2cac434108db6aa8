"""Fuzzing the frame input path: >= 1e5 seeded frames into the replica's FirmwareLoop.tick and the same
corpus into the generated C loop (built with UBSan) through ctypes; no exception, no crash, forces
within UMAX_RAW, modes valid, C == replica byte for byte.  Plus a hypothesis property test and the
``python -m firmware_model.fuzz`` command line."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from can_bus.codec import Codec
from codegen.fixedpoint import INT32_MAX, INT32_MIN, design_from_artifact
from codegen.loop_rules import sensor_raw_limits
from codegen.sizing import SENSOR_SIGNALS
from firmware_model import fuzz
from firmware_model.c_loop import CFirmwareLoop
from firmware_model.fuzz import SANITIZE_FLAGS, FuzzTick, generate_corpus, run_fuzz
from firmware_model.loop import FirmwareLoop
from synthesis.artifact import read_gain

DATA = Path(__file__).parent / "data"
FUZZ_FRAMES = 100_000


def _design(cfg, case: str):
    return design_from_artifact(read_gain(DATA / f"gain_{case}.json"), cfg.controller.Ts, cfg.vehicle.preview_delay,
                                cfg.design.umax)


@pytest.fixture(scope="module")
def preview(cfg, tmp_path_factory):
    d = _design(cfg, "pang2019_I")
    return d, CFirmwareLoop.build(d, tmp_path_factory.mktemp("fuzz_I"), extra_flags=SANITIZE_FLAGS)


@pytest.fixture(scope="module")
def no_preview(cfg, tmp_path_factory):
    d = _design(cfg, "pang2019_II")
    return d, CFirmwareLoop.build(d, tmp_path_factory.mktemp("fuzz_II"), extra_flags=SANITIZE_FLAGS)


def test_fuzz_1e5_frames_replica_and_c_agree(preview):
    design, c = preview
    corpus = generate_corpus(FUZZ_FRAMES, seed=20_240)
    rep = run_fuzz(design, corpus, c)
    assert rep.ok, rep.summary()
    assert rep.frames >= FUZZ_FRAMES and rep.c == rep.replica
    t = rep.totals
    # the corpus reaches every branch of the receive path and of the mode logic
    for name in ("crc_errors", "repeated_counters", "wrong_sequence", "counter_jumps", "out_of_range",
                 "foreign_frames", "timeouts", "fail_safe_entries", "recoveries", "saturated_ticks"):
        assert t[name] > 10, (name, rep.summary())
    assert all(n > 0 for n in rep.modes.values()) and rep.resets > 0
    assert rep.frames_per_s > 5_000, rep.summary()     # ~3e4 frames/s on the 2-core CI machine


def test_fuzz_no_preview_design(no_preview):
    design, c = no_preview
    rep = run_fuzz(design, generate_corpus(20_000, seed=7), c)
    assert rep.ok, rep.summary()
    assert rep.totals["recoveries"] > 0 and rep.totals["saturated_ticks"] > 0


def test_fuzz_catches_a_c_that_differs(cfg, tmp_path):
    """A C loop rendered with one threshold changed (MaxDeltaCounter 3 -> 4) is caught."""
    d = _design(cfg, "pang2019_II")

    def patch(files):
        h = files["suspension_fw.h"]
        assert "#define SUSPENSION_FW_MAX_DELTA_COUNTER (3u)" in h
        return {**files, "suspension_fw.h": h.replace("SUSPENSION_FW_MAX_DELTA_COUNTER (3u)",
                                                      "SUSPENSION_FW_MAX_DELTA_COUNTER (4u)")}

    c = CFirmwareLoop.build(d, tmp_path, patch=patch)
    rep = run_fuzz(d, generate_corpus(20_000, seed=1), c, max_findings=3)
    assert not rep.ok and {f.kind for f in rep.findings} & {"mismatch", "status"}
    assert "FINDING" in rep.summary()


def test_corpus_is_deterministic_and_seeded():
    a, b, c = generate_corpus(2000, seed=5), generate_corpus(2000, seed=5), generate_corpus(2000, seed=6)
    key = [[(m.arbitration_id, bytes(m.data), m.is_extended_id, m.is_remote_frame) for m in t.frames] for t in a]
    assert key == [[(m.arbitration_id, bytes(m.data), m.is_extended_id, m.is_remote_frame) for m in t.frames]
                   for t in b]
    assert [t.reset for t in a] == [t.reset for t in b]
    assert key != [[(m.arbitration_id, bytes(m.data), m.is_extended_id, m.is_remote_frame) for m in t.frames]
                   for t in c]
    lengths = {len(m.data) for t in a for m in t.frames}
    assert 0 in lengths and 48 in lengths and max(lengths) <= 64
    with pytest.raises(ValueError, match="n_frames"):
        generate_corpus(-1)


def test_cli_one_line_summary_and_exit_status(capsys, monkeypatch):
    assert fuzz.main(["--frames", "3000", "--seed", "3", "--gain", str(DATA / "gain_pang2019_II.json"),
                      "--no-sanitize"]) == 0
    out = capsys.readouterr().out.strip()
    assert len(out.splitlines()) == 1 and out.startswith("fuzz OK: ") and "frames/s" in out

    real = fuzz.run_fuzz

    def failing(*args, **kwargs):
        rep = real(*args, **kwargs)
        return dataclasses.replace(rep, findings=(fuzz.Finding(7, "force", "injected"),))

    monkeypatch.setattr(fuzz, "run_fuzz", failing)
    assert fuzz.main(["--frames", "500", "--seed", "3", "--no-c"]) == 1
    out = capsys.readouterr().out.strip()
    assert len(out.splitlines()) == 1 and "1 FINDING(S), first: tick 7 force: injected" in out


# ---------------------------------------------------------------------------------------------- hypothesis
_LIMITS = sensor_raw_limits()
_CODEC = Codec()


@st.composite
def _frame(draw):
    kind = draw(st.sampled_from(["raw", "protected", "protected", "flags"]))
    if kind == "raw":
        aid = draw(st.sampled_from([0x110, 0x100, 0x200, 0x210, 0x111, 0x7FF]) | st.integers(0, 0x1FFFFFFF))
        return can.Message(arbitration_id=aid, data=draw(st.binary(max_size=64)), is_fd=True,
                           is_extended_id=draw(st.booleans()) if aid <= 0x7FF else True)
    raw = {}
    for name in SENSOR_SIGNALS:
        lo, hi = _LIMITS[name]
        raw[name] = draw(st.sampled_from([lo, hi, lo - 1, hi + 1, 0, INT32_MIN, INT32_MAX])
                         | st.integers(lo, hi) | st.integers(INT32_MIN, INT32_MAX))
    raw["SampleStep"] = draw(st.integers(0, 2**32 - 1))
    raw["VehicleSpeed"] = draw(st.integers(0, 2**16 - 1))      # the fixed-gain firmware ignores it
    m = _CODEC.encode_raw("PlantSensors", raw, counter=draw(st.integers(0, 15)))   # valid CRC, chosen counter
    if kind == "flags":
        return can.Message(arbitration_id=m.arbitration_id, data=bytes(m.data), is_fd=True,
                           is_extended_id=draw(st.booleans()), is_remote_frame=draw(st.booleans()),
                           is_error_frame=draw(st.booleans()))
    return m


@settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(ticks=st.lists(st.lists(_frame(), max_size=4), min_size=1, max_size=40))
def test_property_c_equals_replica_on_any_frames(preview, ticks):
    design, c = preview
    rep = run_fuzz(design, [FuzzTick(tuple(t)) for t in ticks], c, checkpoint_every=1, max_findings=1)
    assert rep.ok, rep.findings
    fw = FirmwareLoop(design)
    for k, t in enumerate(ticks):
        fw.tick(k * 1e-3, t)
    assert fw.status == rep.replica
