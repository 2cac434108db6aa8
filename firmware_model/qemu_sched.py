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

__all__ = ["SCHED_HARNESS_SOURCES", "build_sched_image", "run_sched_image", "replica_results",
           "sched_instructions_per_step"]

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
    return QemuImage(elf, arm, _sched_text(elf, out_dir, timeout), design.n_in + 1, design.n_eta)


def _sched_text(elf: Path, cwd: Path, timeout: float) -> tuple[int, int]:
    """``[start, end)`` of the scheduled controller's functions (``suspension_sched_*`` and its static helpers,
    placed together from ``suspension_sched.o``), from ``arm-none-eabi-nm -S``."""
    nm = build.find_tool("arm-none-eabi-nm")
    try:
        out = subprocess.run([nm, "-S", "--defined-only", str(elf)], cwd=cwd, check=True, capture_output=True,
                             text=True, timeout=timeout).stdout
    except (subprocess.CalledProcessError, subprocess.TimeoutExpired) as exc:
        raise QemuError(f"arm-none-eabi-nm {elf.name} failed: {exc}") from None
    spans = []
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[2] in "tT" and (parts[3].startswith("suspension_sched_")
                                                    or parts[3] in ("segment_weight", "interpolate", "active_step",
                                                                    "ramp_to_zero")):
            start = int(parts[0], 16) & ~1
            spans.append((start, start + int(parts[1], 16)))
    if not spans:
        raise QemuError(f"{elf.name}: no suspension_sched_* function")
    return min(a for a, _ in spans), max(b for _, b in spans)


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


def sched_instructions_per_step(image: QemuImage, inputs: np.ndarray, speeds: np.ndarray, workdir: Path,
                                n1: int = 200, n2: int = 1200) -> float:
    """Cortex-M4 instructions of one ACTIVE ``suspension_sched_step`` (coefficients interpolated every step)
    under qemu: two runs of ``n1`` and ``n2`` steps, the instructions executed in the scheduled controller's
    code (:func:`firmware_model.qemu.count_instructions`) differ by ``n2 - n1`` steps."""
    from firmware_model.qemu import count_instructions

    counts = []
    for n in (n1, n2):
        vec = np.concatenate([np.asarray(inputs[:n], np.int64), np.asarray(speeds[:n], np.int64)[:, None]], axis=1)
        counts.append(count_instructions(image, np.full(n, OP_STEP, np.uint32), vec, Path(workdir) / f"run{n}"))
    return (counts[1] - counts[0]) / (n2 - n1)
