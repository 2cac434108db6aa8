"""The speed-scheduled controller's Cortex-M4 build under ``qemu-system-arm``, against the replica.

The image is :mod:`firmware_model.qemu`'s (the ``mps2-an386`` start-up, linker script and semihosting of
``qemu_harness/``) with ``harness_sched.c``: each vector is ``op, in[9], speed`` (the raw VehicleSpeed as a
tenth word), run through one ``suspension_sched_state_t`` by ``suspension_sched_step`` / ``_init`` /
``_fail_safe``, and the returned forces and mode and the whole state are written back as
:data:`firmware_model.vectors.RESULT_DTYPE` records.  The generated files are compiled with the project's
Cortex-M4 flags (:func:`codegen.build.build_arm`), the harness with the same warnings.
"""

from __future__ import annotations

import logging
import subprocess
from pathlib import Path

import numpy as np

from codegen import build
from codegen.schedule import ScheduledDesign
from firmware_model.qemu import HARNESS_DIR, LINKER_SCRIPT, QemuError, QemuImage, run_image
from firmware_model.sched_replica import ScheduledReplica
from firmware_model.vectors import OP_FAIL_SAFE, OP_INIT_STEP, OP_STEP, RESULT_DTYPE

__all__ = ["SCHED_HARNESS_SOURCES", "build_sched_image", "run_sched_image", "replica_results"]

log = logging.getLogger(__name__)

SCHED_HARNESS_SOURCES = ("startup.c", "harness_sched.c")
_FLAGS = build.WARNING_FLAGS + ("-mcpu=cortex-m4", "-mthumb", "-Os", "-ffunction-sections", "-fdata-sections",
                                "-ffreestanding", "-fno-tree-loop-distribute-patterns")
_LINK = ("-mcpu=cortex-m4", "-mthumb", "-nostdlib", "-nostartfiles", "-Wl,--gc-sections")


def _run(argv: list[str], cwd: Path, what: str, timeout: float) -> None:
    try:
        subprocess.run(argv, cwd=cwd, check=True, capture_output=True, text=True, timeout=timeout,
                       stdin=subprocess.DEVNULL)
    except subprocess.CalledProcessError as exc:
        lines = [ln for ln in (exc.stderr or exc.stdout or "").splitlines() if ln.strip()]
        raise QemuError(f"{what} failed (exit status {exc.returncode}): {lines[0] if lines else ''}") from None
    except subprocess.TimeoutExpired:
        raise QemuError(f"{what} timed out after {timeout:g} s") from None


def build_sched_image(c_dir: Path, out_dir: Path, design: ScheduledDesign, timeout: float = 120.0) -> QemuImage:
    """Compile the scheduled C in ``c_dir`` (project ARM flags) and ``harness_sched.c``, link ``image.elf``.

    Raises
    ------
    ToolchainError
        a compiler is missing or failed.
    """
    c_dir, out_dir = Path(c_dir).resolve(), Path(out_dir).resolve()
    arm = build.build_arm(c_dir, out_dir / "generated")
    cc = build.arm_compiler()
    objs = []
    for src in SCHED_HARNESS_SOURCES:
        obj = out_dir / (Path(src).stem + ".o")
        _run([*cc, *_FLAGS, *build.arm_cflags(), "-I", str(HARNESS_DIR), "-I", str(c_dir), "-c",
              str(HARNESS_DIR / src), "-o", str(obj)], out_dir, f"{build.ARM_CC} {src}", timeout)
        objs.append(obj)
    elf = out_dir / "image.elf"
    _run([*cc, *_LINK, "-T", str(HARNESS_DIR / LINKER_SCRIPT), *map(str, objs), *map(str, arm.objects), "-lgcc",
          "-o", str(elf)], out_dir, "link", timeout)
    return QemuImage(elf, arm, (0, 0), design.n_in + 1, design.n_eta)


def run_sched_image(image: QemuImage, ops: np.ndarray, inputs: np.ndarray, speeds: np.ndarray, workdir: Path,
                    timeout: float = 300.0) -> np.ndarray:
    """Run ``(op, inputs[k], speeds[k])`` through the image under qemu: one ``RESULT_DTYPE`` record each."""
    vec = np.concatenate([np.asarray(inputs, np.int64), np.asarray(speeds, np.int64)[:, None]], axis=1)
    return run_image(image, np.asarray(ops, np.uint32), vec, workdir, timeout)


def replica_results(design: ScheduledDesign, ops: np.ndarray, inputs: np.ndarray, speeds: np.ndarray) -> np.ndarray:
    """What the harness must write, computed by :class:`~firmware_model.sched_replica.ScheduledReplica`."""
    rep = ScheduledReplica(design)
    out = np.zeros(len(ops), RESULT_DTYPE)
    for k, (op, x, v) in enumerate(zip(np.asarray(ops).tolist(), np.asarray(inputs).tolist(),
                                       np.asarray(speeds).tolist())):
        if op == OP_FAIL_SAFE:
            mode, f = rep.fail_safe()
        else:
            if op == OP_INIT_STEP:
                rep.init()
            elif op != OP_STEP:
                raise ValueError(f"op {op!r}: expected OP_STEP, OP_INIT_STEP or OP_FAIL_SAFE")
            mode, f = rep.step(x, v)
        st = rep.state
        out[k]["force"] = f
        out[k]["state_force"] = st.force
        out[k]["eta"] = st.eta
        out[k]["mode"] = int(mode)
        out[k]["state_mode"] = int(st.mode)
    return out
