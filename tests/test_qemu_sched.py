"""The speed-scheduled controller's Cortex-M4 build under qemu-system-arm (mps2-an386) against the replica and
the host build: 100 000 vectors through one state with random walks, ramps, jumps and holds of the raw speed
across and outside the grid, physical and full-int32 sensor values, re-inits and fail-safe calls; identical
forces, modes and state.  Skips when qemu or the ARM toolchain is absent.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_sched_fixedpoint import make_schedule, raw_inputs, speed_sequence

from codegen.schedule import design_scheduled
from firmware_model import qemu
from firmware_model.sched_replica import ScheduledCCore
from firmware_model.vectors import OP_FAIL_SAFE, OP_INIT_STEP, OP_STEP, first_mismatch, replica_results
from synthesis.schedule import read_schedule

MISSING = qemu.missing_tools()
pytestmark = pytest.mark.skipif(bool(MISSING), reason=f"{', '.join(MISSING)} not installed: run .ci/install-qemu "
                                                      "and .ci/install-cross")
N = 100_000


def test_qemu_cortex_m4_bit_exact_with_the_replica_and_host_gcc(tmp_path):
    design = design_scheduled(read_schedule(make_schedule(tmp_path / "sched")), Ts=1e-3, umax=1500.0)
    image = qemu.build_image(qemu.write_sources(design, tmp_path / "c"), tmp_path / "obj", design)
    rng = np.random.default_rng(23)
    inputs = raw_inputs(rng, N, design)
    speeds = speed_sequence(rng, N, design)
    ev = rng.random(N)
    ops = np.where(ev < 1e-3, OP_FAIL_SAFE, np.where(ev < 2e-3, OP_INIT_STEP, OP_STEP)).astype(np.uint32)
    ops[0] = OP_INIT_STEP
    got = qemu.run_image(image, ops, inputs, tmp_path / "run", speeds=speeds)
    expected = replica_results(design, ops, inputs, speeds)
    assert first_mismatch(expected, got) is None, first_mismatch(expected, got)
    # the host build agrees as well
    core = ScheduledCCore.build(design, tmp_path / "host")
    for k in range(N):
        if ops[k] == OP_FAIL_SAFE:
            mode, f = core.fail_safe()
        else:
            if ops[k] == OP_INIT_STEP:
                core.init()
            mode, f = core.step(inputs[k].tolist(), int(speeds[k]))
        assert (tuple(f), int(mode)) == (tuple(got[k]["force"]), int(got[k]["mode"])), k
        assert core.state.eta == tuple(got[k]["eta"]), k
    assert len(set(speeds.tolist())) > 1000
