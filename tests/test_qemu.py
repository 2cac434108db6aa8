"""The Cortex-M4 build of the generated step under qemu-system-arm (mps2-an386) against the Python model.

Issue 5, agreement test b: the same vectors (100 000 per gain: random int32, range edges, saturating,
sign changes, sequences through one state, re-init between blocks, fail-safe, and the one-LSB
sensitivity blocks) through the bare-metal image under qemu, through
:func:`codegen.fxstep.reference_step` (:func:`firmware_model.vectors.model_results`) and through the
host gcc build: identical outputs and internal state.  A one-LSB change to one generated constant is
caught, and the instruction count per step is measured.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from codegen import build, render
from codegen.fixedpoint import design_from_artifact
from firmware_model import qemu, vectors
from synthesis.artifact import read_gain

DATA = Path(__file__).parent / "data"
TS, D, UMAX = 1e-3, 0.224, 1500.0
CASES = ["pang2019_I", "pang2019_II"]
N_VECTORS = 100_000
MISSING = qemu.missing_tools()
REASON = (f"{', '.join(MISSING)} not installed: run .ci/install-qemu (qemu-system-arm) and .ci/install-cross "
          f"(arm-none-eabi-gcc)")
pytestmark = pytest.mark.skipif(bool(MISSING), reason=REASON)


def _design(case: str):
    return design_from_artifact(read_gain(DATA / f"gain_{case}.json"), TS, D, UMAX)


@pytest.fixture(scope="module", params=CASES)
def built(request, tmp_path_factory):
    """design, its qemu image, the vectors, and the model's results (computed once per gain)."""
    d = _design(request.param)
    root = tmp_path_factory.mktemp(f"qemu_{request.param}")
    c_dir = qemu.write_sources(d, root / "c")
    image = qemu.build_image(c_dir, root / "obj", d)
    ops, inputs = vectors.make_vectors(d, N_VECTORS, seed=5)
    return d, root, c_dir, image, ops, inputs, vectors.model_results(d, ops, inputs)


def test_image_uses_project_flags_and_m4_memory_map(built):
    d, root, _, image, *_ = built
    assert image.arm.flags == build.ARM_FLAGS
    assert {"-mcpu=cortex-m4", "-mthumb", "-Os", "-Werror", "-Wconversion"} <= set(image.arm.flags)
    start, end = image.ctrl_text
    assert 0 < start < end < 0x400000  # the controller's code sits in ZBT SSRAM1
    m = (root / "obj" / "image.map").read_text()
    assert re.search(r"^\.bss\s+0x0*2000", m, re.M), "bss is not in SSRAM2/3 at 0x20000000"


def test_qemu_cortex_m4_bit_exact_with_reference_step_and_host_gcc(built, tmp_path):
    d, _, c_dir, image, ops, inputs, expected = built
    assert len(ops) == N_VECTORS
    got = qemu.run_image(image, ops, inputs, tmp_path / "run")
    bad = vectors.first_mismatch(expected, got)
    assert bad is None, f"qemu Cortex-M4 vs reference_step: {bad}"
    host = vectors.host_results(build.build_host(c_dir, tmp_path / "host").shared_library, d, ops, inputs)
    bad = vectors.first_mismatch(expected, host)
    assert bad is None, f"host gcc vs reference_step: {bad}"
    # what the vectors covered
    force = expected["force"].astype(np.int64)
    active = expected["mode"] == 1
    sat = (np.abs(force) == d.umax_raw).any(axis=1)
    assert (ops == vectors.OP_INIT_STEP).sum() > 100  # many sequences, each from a fresh init
    assert (ops == vectors.OP_FAIL_SAFE).sum() > 0 and (expected["mode"] == 2).sum() > 1000
    assert (sat & active).sum() > 20_000 and (~sat & active).sum() > 20_000
    assert (np.abs(force[active]) == d.umax_raw - 1).sum() > 0  # just inside the clamp
    assert (force > 0).any() and (force < 0).any()
    assert set(inputs.min(axis=0)) == {np.iinfo(np.int32).min} and set(inputs.max(axis=0)) == {np.iinfo(np.int32).max}
    if d.preview:
        eta = expected["eta"].astype(np.int64)
        assert np.abs(eta).max() > 2**29 and (eta < 0).any() and (eta > 0).any()


def test_one_lsb_change_in_a_generated_constant_is_caught(built, tmp_path):
    d, _, c_dir, _, ops, inputs, expected = built
    r, j = 0, 3
    name = f"SUSPENSION_CTRL_K_{r}_{j}"
    header = (c_dir / render.HEADER_NAME).read_text(encoding="utf-8")
    pat = re.compile(rf"^(#define {name} \(INT32_C\()(-?\d+)(\)\))", re.M)
    m = pat.search(header)
    assert m and int(m.group(2)) == d.gain_rows[r].coeffs[j]
    patched = tmp_path / "c"
    patched.mkdir()
    for f in c_dir.iterdir():
        if f.suffix in (".c", ".h"):
            (patched / f.name).write_text(f.read_text(encoding="utf-8"), encoding="utf-8")
    (patched / render.HEADER_NAME).write_text(pat.sub(lambda mm: f"{mm.group(1)}{int(mm.group(2)) + 1}{mm.group(3)}",
                                                      header), encoding="utf-8")
    image = qemu.build_image(patched, tmp_path / "obj", d)
    got = qemu.run_image(image, ops, inputs, tmp_path / "run")
    bad = vectors.first_mismatch(expected, got)
    assert bad is not None, f"{name} + 1 went unnoticed"
    n_diff = int((expected != got).sum())
    # and the qemu run is exactly the model of the patched design: the change, and nothing else
    assert vectors.first_mismatch(vectors.model_results(vectors.perturb(d, "K", r, j, +1), ops, inputs), got) is None
    assert n_diff >= 1


def test_sensitivity_vectors_expose_every_constant(built):
    """Model-level check of the sensitivity blocks (the tail of the vectors) on constants of every kind:
    gain on a state, gain on eta, filter; the qemu test above covers one constant end to end."""
    d, *_ = built
    sops, sin = vectors.sensitivity_vectors(d, seed=5)
    base = vectors.model_results(d, sops, sin)
    consts = [("K", 1, 0, -1), ("K", 0, 7, +1)] + ([("K", 1, 9, +1), ("F", 1, 2, -1), ("F", 0, 0, +1)]
                                                   if d.preview else [])
    for table, r, j, delta in consts:
        got = vectors.model_results(vectors.perturb(d, table, r, j, delta), sops, sin)
        assert vectors.first_mismatch(base, got) is not None, (table, r, j, delta)


def test_qemu_bit_exact_with_firmware_replica(built, tmp_path):
    """The colleague's replica (firmware_model.replica) on the same vectors as the qemu run."""
    d, _, _, image, ops, inputs, expected = built
    got = qemu.run_image(image, ops, inputs, tmp_path / "run")
    bad = vectors.first_mismatch(vectors.replica_results(d, ops, inputs), got)
    assert bad is None, f"qemu Cortex-M4 vs firmware_model.replica: {bad}"


def test_harness_errors_are_named(built, tmp_path):
    d, _, _, image, *_ = built
    wrong = qemu.QemuImage(image.elf, image.arm, image.ctrl_text, d.n_in + 1, d.n_eta)  # lie about n_in
    ops = np.array([vectors.OP_INIT_STEP], np.uint32)
    with pytest.raises(qemu.QemuError, match=r"exit status 7 \(vectors.bin n_in differs"):
        qemu.run_image(wrong, ops, np.zeros((1, d.n_in + 1), np.int64), tmp_path)
    with pytest.raises(qemu.QemuError, match=r"exit status 8 \(unknown op"):
        qemu.run_image(image, np.array([7], np.uint32), np.zeros((1, d.n_in), np.int64), tmp_path)


def test_instructions_per_step(built, tmp_path):
    d, *_ = built
    per = qemu.qemu_instructions_per_step(d, n1=100, n2=600, workdir=tmp_path)
    assert 60 < per < 600, per
