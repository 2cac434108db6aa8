"""Run a generated controller step (the fixed-gain ``suspension_ctrl_step`` or the speed-scheduled
``suspension_sched_step``) as a Cortex-M4 build under ``qemu-system-arm`` and compare it.

The image
---------
A bare-metal ELF for qemu's ``mps2-an386`` machine (ARM MPS2 board with the AN386 FPGA image: a
Cortex-M4; the M3 of ``mps2-an385`` would not run the ``-mcpu=cortex-m4`` build we ship).  Memory map
as qemu models it (``info mtree``; hw/arm/mps2.c): ZBT SSRAM1, 4 MB at ``0x00000000`` (vector table,
code, constants, the load image of ``.data``), ZBT SSRAM2/3, 4 MB at ``0x20000000`` (``.data``, ``.bss``,
the stack from the top down).  ``qemu_harness/`` holds the parts:

* ``startup.c``: the vector table (initial SP, reset and fault handlers), ``.data`` copy, ``.bss``
  clear, ``main()``, exit;
* ``mps2_an386.ld``: the linker script; the controller's code (``suspension_ctrl.o`` or
  ``suspension_sched.o``) is placed between ``_sctrl_text`` and ``_ectrl_text`` so its instructions can be
  counted by address;
* ``semihost.h``: ARM semihosting by ``bkpt 0xAB`` (no library): ``SYS_OPEN``, ``SYS_READ``,
  ``SYS_WRITE``, ``SYS_CLOSE``, ``SYS_WRITE0`` and ``SYS_EXIT_EXTENDED`` with
  ``ADP_Stopped_ApplicationExit`` (qemu exits with ``main()``'s return value);
* ``harness.c``: reads the vectors from the host file ``vectors.bin`` in 512-record chunks, runs each
  through one controller state (:data:`OP_STEP`), a fresh one (:data:`OP_INIT_STEP`) or the fail-safe
  (:data:`OP_FAIL_SAFE`), and writes the returned forces and mode and the whole state (``force``,
  ``eta``, ``mode``) to ``results.bin`` (:data:`RESULT_DTYPE`; the vectors and the models they are
  checked against: :mod:`firmware_model.vectors`).  One harness for both controllers: built for a
  :class:`~codegen.schedule.ScheduledDesign` it is compiled with ``-DHARNESS_SCHEDULED`` and each record
  carries the raw VehicleSpeed as one more word, which :func:`run_image` appends from its ``speeds``.

The generated files are compiled with the project's Cortex-M4 flags (:data:`codegen.build.ARM_FLAGS`,
through :func:`codegen.build.build_arm`); the harness with the same warnings, ``-mcpu=cortex-m4 -mthumb
-Os``; linked with ``-nostdlib`` (libgcc only).  qemu runs it as
``qemu-system-arm -M mps2-an386 -display none -monitor none -serial none
-semihosting-config enable=on,target=native -kernel image.elf`` in the directory of the two files.

Instruction counts
------------------
Debian's qemu ships no TCG plugins (no ``libinsn.so``), and qemu emulates neither the DWT cycle
counter nor a cycle-exact clock.  :func:`count_instructions` therefore runs qemu with one guest
instruction per translation block (``-singlestep``, or ``-accel tcg,one-insn-per-tb=on`` from qemu
8.1) and ``-d exec,nochain`` restricted by ``-dfilter`` to the controller's code: every executed
instruction there logs one ``Trace`` line.  :func:`qemu_instructions_per_step` takes two runs of
``n1`` and ``n2`` steps and returns the difference per step (:func:`image_instructions_per_step` for an image
already built, the scheduled one included).

Examples
--------
``python -m firmware_model.qemu count --gain tests/data/gain_pang2019_I.json`` prints the Cortex-M4
instructions per controller step; ``python -m firmware_model.qemu compare --gain ... -n 100000``
compares the qemu run with :func:`codegen.fxstep.reference_step`.
"""

from __future__ import annotations

import argparse
import logging
import re
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from codegen import build, render
from codegen.fixedpoint import INT32_MAX, INT32_MIN, FixedPointDesign
from codegen.schedule import ScheduledDesign
from firmware_model.vectors import OP_STEP, RESULT_DTYPE, first_mismatch, make_vectors, model_results, vector_block
from suspension_core.errors import ToolchainError

__all__ = [
    "QEMU", "MACHINE", "HARNESS_DIR", "INSTALL_HINT", "QemuError", "QemuImage", "qemu_available", "missing_tools",
    "write_sources", "build_image", "write_vectors", "read_results", "run_image", "count_instructions",
    "image_instructions_per_step", "qemu_instructions_per_step", "main",
]

log = logging.getLogger(__name__)

#: the emulator (Debian package qemu-system-arm)
QEMU = "qemu-system-arm"
#: qemu machine with a Cortex-M4 (MPS2 + AN386)
MACHINE = "mps2-an386"
HARNESS_DIR = Path(__file__).resolve().parent / "qemu_harness"
INSTALL_HINT = "run .ci/install-qemu (apt-get install -y qemu-system-arm)"
LINKER_SCRIPT = "mps2_an386.ld"
HARNESS_SOURCES = ("startup.c", "harness.c")
VECTORS_FILE = "vectors.bin"
RESULTS_FILE = "results.bin"
HARNESS_MAGIC = 0x49565153  # "SQVI"
#: the harness's define that selects the speed-scheduled controller
SCHEDULED_DEFINE = "-DHARNESS_SCHEDULED"

_HARNESS_EXIT = {2: "cannot open vectors.bin", 3: "bad vectors.bin header", 4: "short read of vectors.bin",
                 5: "cannot open results.bin", 6: "short write of results.bin", 7: "vectors.bin n_in differs from "
                 "the controller's inputs", 8: "unknown op in vectors.bin", 100: "processor fault",
                 101: "unexpected exception"}
_HARNESS_FLAGS = build.WARNING_FLAGS + ("-mcpu=cortex-m4", "-mthumb", "-Os", "-ffunction-sections",
                                        "-fdata-sections", "-ffreestanding", "-fno-tree-loop-distribute-patterns")
_LINK_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-nostdlib", "-nostartfiles", "-Wl,--gc-sections")


class QemuError(ToolchainError):
    """qemu or the harness failed (one line: what, and the harness's exit reason)."""


def missing_tools() -> list[str]:
    """Names of the tools this module needs that are not on PATH (empty: all present)."""
    return [t for t in (QEMU, build.ARM_CC, build.ARM_SIZE, "arm-none-eabi-nm") if shutil.which(t) is None]


def qemu_available() -> bool:
    """Whether qemu-system-arm and the ARM toolchain are all on PATH."""
    return not missing_tools()


def _run(argv: list[str], cwd: Path, timeout: float, what: str) -> subprocess.CompletedProcess:
    try:
        return subprocess.run(argv, cwd=cwd, check=True, capture_output=True, text=True, timeout=timeout,
                              stdin=subprocess.DEVNULL)
    except subprocess.CalledProcessError as exc:
        lines = [ln for ln in (exc.stderr or exc.stdout or "").splitlines() if ln.strip()]
        first = next((ln for ln in lines if ("error" in ln.lower() or "undefined" in ln) and "collect2" not in ln),
                     lines[0] if lines else "")
        raise QemuError(f"{what} failed (exit status {exc.returncode}): {first.strip()}".rstrip(": ")) from None
    except subprocess.TimeoutExpired:
        raise QemuError(f"{what} timed out after {timeout:g} s") from None


@dataclass(frozen=True)
class QemuImage:
    """A linked harness image.

    Attributes
    ----------
    elf : Path
        the ELF qemu loads with ``-kernel``.
    arm : codegen.build.ArmBuild
        the build of the generated files (project flags).
    ctrl_text : (int, int)
        ``[start, end)`` addresses of the controller's code (``suspension_ctrl.o`` or ``suspension_sched.o``).
    n_in, n_eta : int
        words per vector (the scheduled harness's include the speed) and filter states of the design it was
        built for.
    scheduled : bool
        the speed-scheduled controller's image (:func:`run_image` then needs the speeds).
    """

    elf: Path
    arm: build.ArmBuild
    ctrl_text: tuple[int, int]
    n_in: int
    n_eta: int
    scheduled: bool = False


def write_sources(design: FixedPointDesign | ScheduledDesign, c_dir: Path) -> Path:
    """Render the generated C of ``design`` (:func:`codegen.render.render_all`, or
    :func:`codegen.render_schedule.render_schedule` for a schedule) into ``c_dir``."""
    from codegen.render_schedule import render_schedule

    c_dir = Path(c_dir)
    c_dir.mkdir(parents=True, exist_ok=True)
    files = render_schedule(design) if isinstance(design, ScheduledDesign) else render.render_all(design)
    for name, text in files.items():
        (c_dir / name).write_text(text, encoding="utf-8")
    return c_dir


def build_image(c_dir: Path, out_dir: Path, design: FixedPointDesign | ScheduledDesign,
                timeout: float = 120.0) -> QemuImage:
    """Compile the generated C in ``c_dir`` (project ARM flags) and the harness, and link the image.

    Parameters
    ----------
    c_dir : Path
        the generated files (``suspension_ctrl.c/.h`` or ``suspension_sched.c/.h``, the cantools pair), e.g.
        from :func:`write_sources`.
    out_dir : Path
        objects and ``image.elf`` go here.
    design : FixedPointDesign or ScheduledDesign
        the design they were rendered from (its ``n_in``, ``n_eta``; a schedule's selects the scheduled
        harness).

    Raises
    ------
    ToolchainError
        a compiler is missing or failed.
    """
    scheduled = isinstance(design, ScheduledDesign)
    c_dir, out_dir = Path(c_dir).resolve(), Path(out_dir).resolve()
    arm = build.build_arm(c_dir, out_dir / "generated")
    cc = build.arm_compiler()
    defines = (SCHEDULED_DEFINE,) if scheduled else ()
    hobjs = []
    for src in HARNESS_SOURCES:
        obj = out_dir / (Path(src).stem + ".o")
        _run([*cc, *_HARNESS_FLAGS, *defines, *build.arm_cflags(), "-I", str(HARNESS_DIR), "-I", str(c_dir), "-c",
              str(HARNESS_DIR / src),
              "-o", str(obj)], out_dir, timeout, f"{build.ARM_CC} {src}")
        hobjs.append(obj)
    elf = out_dir / "image.elf"
    _run([*cc, *_LINK_FLAGS, "-T", str(HARNESS_DIR / LINKER_SCRIPT), f"-Wl,-Map={out_dir / 'image.map'}",
          *map(str, hobjs), *map(str, arm.objects), "-lgcc", "-o", str(elf)], out_dir, timeout, "link")
    syms = _symbols(elf, out_dir, timeout)
    start, end = syms["_sctrl_text"], syms["_ectrl_text"]
    if not end > start:
        raise ToolchainError(f"{elf}: the controller's code is empty ({start:#x}..{end:#x})")
    log.debug("qemu image %s: controller code %#x..%#x (%d B)", elf, start, end, end - start)
    return QemuImage(elf, arm, (start, end), design.n_in + int(scheduled), design.n_eta, scheduled)


def _symbols(elf: Path, cwd: Path, timeout: float) -> dict[str, int]:
    nm = build.find_tool("arm-none-eabi-nm")
    out = _run([nm, str(elf)], cwd, timeout, "arm-none-eabi-nm").stdout
    syms = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 3:
            syms[parts[2]] = int(parts[0], 16)
    return syms


def _record_dtype(n_in: int) -> np.dtype:
    return np.dtype([("op", "<u4"), ("in", "<i4", (n_in,))])


def write_vectors(path: Path, ops: np.ndarray, inputs: np.ndarray) -> None:
    """Write the harness's input file: header ``magic, n_in, n_records, 0`` then ``op, in[n_in]`` each."""
    ops = np.asarray(ops)
    inputs = np.asarray(inputs)
    if inputs.ndim != 2 or ops.shape != (inputs.shape[0],):
        raise ValueError(f"ops {ops.shape} and inputs {inputs.shape}: expected (n,) and (n, n_in)")
    if inputs.size and (inputs.min() < INT32_MIN or inputs.max() > INT32_MAX):
        raise ValueError("inputs outside int32")
    rec = np.empty(len(ops), _record_dtype(inputs.shape[1]))
    rec["op"] = ops
    rec["in"] = inputs
    with open(path, "wb") as fh:
        fh.write(np.array([HARNESS_MAGIC, inputs.shape[1], len(ops), 0], "<u4").tobytes())
        fh.write(rec.tobytes())


def read_results(path: Path, n: int) -> np.ndarray:
    """The harness's output file as ``n`` :data:`RESULT_DTYPE` records."""
    data = Path(path).read_bytes()
    if len(data) != n * RESULT_DTYPE.itemsize:
        raise QemuError(f"{path}: {len(data)} bytes, expected {n} records of {RESULT_DTYPE.itemsize}")
    return np.frombuffer(data, RESULT_DTYPE).copy()


def _qemu_argv(image: QemuImage, extra: Sequence[str] = ()) -> list[str]:
    return [_qemu_path(), "-M", MACHINE, "-display", "none",
            "-monitor", "none", "-serial", "none", "-semihosting-config", "enable=on,target=native",
            *extra, "-kernel", str(image.elf)]


def _qemu_path() -> str:
    path = shutil.which(QEMU)
    if path is None:
        raise QemuError(f"{QEMU} not found on PATH ({INSTALL_HINT})")
    return path


def _words(image: QemuImage, inputs: np.ndarray, speeds: np.ndarray | None) -> np.ndarray:
    """The input words of each vector: the inputs, then (scheduled image) the raw speed."""
    if not image.scheduled:
        return inputs
    if speeds is None:
        raise ValueError(f"{image.elf.name} is the scheduled controller's image: give the raw speeds")
    return np.concatenate([np.asarray(inputs, np.int64), np.asarray(speeds, np.int64)[:, None]], axis=1)


def _run_qemu(image: QemuImage, ops: np.ndarray, inputs: np.ndarray, workdir: Path, timeout: float,
              extra: Sequence[str] = (), speeds: np.ndarray | None = None) -> np.ndarray:
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    inputs = _words(image, inputs, speeds)
    if np.asarray(inputs).shape[1:] != (image.n_in,):
        raise ValueError(f"inputs of shape {np.asarray(inputs).shape}: the image takes {image.n_in} per vector")
    write_vectors(workdir / VECTORS_FILE, ops, inputs)
    out = workdir / RESULTS_FILE
    out.unlink(missing_ok=True)
    argv = _qemu_argv(image, extra)
    try:
        subprocess.run(argv, cwd=workdir, check=True, capture_output=True, text=True, timeout=timeout,
                       stdin=subprocess.DEVNULL)
    except subprocess.CalledProcessError as exc:
        tail = (exc.stderr or "").strip().splitlines()
        why = _HARNESS_EXIT.get(exc.returncode) or (tail[-1].strip() if tail else "no message")
        raise QemuError(f"{QEMU} -M {MACHINE} {image.elf.name}: exit status {exc.returncode} ({why})") from None
    except subprocess.TimeoutExpired:
        raise QemuError(f"{QEMU} -M {MACHINE} {image.elf.name}: timed out after {timeout:g} s") from None
    return read_results(out, len(ops))


def run_image(image: QemuImage, ops: np.ndarray, inputs: np.ndarray, workdir: Path,
              timeout: float = 120.0, speeds: np.ndarray | None = None) -> np.ndarray:
    """Run the vectors ``(ops[k], inputs[k])`` through the image under qemu; return one :data:`RESULT_DTYPE`
    record per vector.

    ``speeds`` (the raw VehicleSpeed of each vector) is the scheduled image's operating point, required for it;
    the fixed-gain controller's step takes no speed (given, it is not used).

    Raises
    ------
    QemuError
        qemu is missing, timed out, or the harness exited with an error (named).
    ValueError
        inputs of the wrong width, or a scheduled image without ``speeds``.
    """
    return _run_qemu(image, np.asarray(ops, np.uint32), inputs, workdir, timeout, speeds=speeds)


# ---- instruction counts ----------------------------------------------------------------------------

def _one_insn_per_tb() -> list[str]:
    out = subprocess.run([_qemu_path(), "--version"],
                         check=True, capture_output=True, text=True, timeout=30).stdout
    m = re.search(r"version (\d+)\.(\d+)", out)
    ver = (int(m.group(1)), int(m.group(2))) if m else (0, 0)
    return ["-accel", "tcg,one-insn-per-tb=on"] if ver >= (8, 1) else ["-singlestep"]


_TRACE = re.compile(r"^Trace \d+: ", re.M)


def count_instructions(image: QemuImage, ops: np.ndarray, inputs: np.ndarray, workdir: Path,
                       timeout: float = 300.0, speeds: np.ndarray | None = None) -> int:
    """Guest instructions executed inside the controller's code (``suspension_ctrl.o`` or
    ``suspension_sched.o``) over the vectors (``speeds`` as for :func:`run_image`).

    One instruction per translation block, no block chaining, and ``-d exec`` logging restricted by
    ``-dfilter`` to ``[_sctrl_text, _ectrl_text)``: each executed controller instruction (a skipped one
    in an IT block included) is one ``Trace`` line in the log.
    """
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    logfile = workdir / "exec.log"
    logfile.unlink(missing_ok=True)
    start, end = image.ctrl_text
    extra = [*_one_insn_per_tb(), "-d", "exec,nochain", "-dfilter", f"{start:#x}..{end - 1:#x}", "-D", str(logfile)]
    _run_qemu(image, ops, inputs, workdir, timeout, extra, speeds)
    n = 0
    with open(logfile, encoding="utf-8", errors="replace") as fh:
        while chunk := fh.read(1 << 22):
            n += len(_TRACE.findall(chunk))
    logfile.unlink()
    return n


def image_instructions_per_step(image: QemuImage, inputs: np.ndarray, workdir: Path, n1: int = 200,
                                n2: int = 1200, speeds: np.ndarray | None = None) -> float:
    """Cortex-M4 instructions of one ACTIVE step of ``image``'s controller under qemu: two runs of the first
    ``n1`` and ``n2`` vectors of ``inputs`` (and ``speeds``, the scheduled image's) as steps through one state;
    the instructions executed in the controller's code (:func:`count_instructions`) differ by ``n2 - n1`` steps,
    so the result excludes the harness and the one-off init.

    Raises
    ------
    ValueError
        not ``0 <= n1 < n2``.
    """
    if not 0 <= n1 < n2:
        raise ValueError(f"need 0 <= n1 < n2, got {n1}, {n2}")
    counts = []
    for n in (n1, n2):
        counts.append(count_instructions(image, np.full(n, OP_STEP, np.uint32), inputs[:n], Path(workdir) / f"run{n}",
                                         speeds=None if speeds is None else speeds[:n]))
    return (counts[1] - counts[0]) / (n2 - n1)


def qemu_instructions_per_step(design: FixedPointDesign, n1: int = 200, n2: int = 1200, seed: int = 0,
                               workdir: Path | None = None) -> float:
    """Cortex-M4 instructions of one ACTIVE ``suspension_ctrl_step`` under qemu (``-Os`` build).

    Two runs of ``n1`` and ``n2`` steps on physical-envelope inputs through one state (one init at the
    start): :func:`image_instructions_per_step` on the image of ``design``.

    Parameters
    ----------
    design : FixedPointDesign
    n1, n2 : int
        step counts of the two runs (``0 <= n1 < n2``).
    workdir : Path, optional
        where to build and run (default: a temporary directory, removed afterwards).

    Returns
    -------
    float
        instructions per step.
    """
    if not 0 <= n1 < n2:
        raise ValueError(f"need 0 <= n1 < n2, got {n1}, {n2}")
    with tempfile.TemporaryDirectory(prefix="qemu-count-") as tmp:
        root = Path(workdir) if workdir is not None else Path(tmp)
        image = build_image(write_sources(design, root / "c"), root / "obj", design)
        rng = np.random.default_rng(seed)
        per = image_instructions_per_step(image, vector_block("envelope", n2, design, rng), root, n1, n2)
    log.info("%s: %.2f controller instructions per step (%d and %d steps)", design.gain_name, per, n1, n2)
    return per


# ---- command line ----------------------------------------------------------------------------------

def _design(gain: str, config: str | None) -> FixedPointDesign:
    from codegen.export import load_design
    from suspension_core.config import DEFAULT_CONFIG, load_config

    cfg = load_config(config) if config else load_config()
    return load_design(gain, cfg, config_label=config or DEFAULT_CONFIG).design


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m firmware_model.qemu {count,compare} --gain GAIN.json [--config CFG.toml]``."""
    p = argparse.ArgumentParser(prog="python -m firmware_model.qemu", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    for name, help_ in (("count", "Cortex-M4 instructions per controller step under qemu"),
                        ("compare", "qemu run of the Cortex-M4 build against reference_step")):
        s = sub.add_parser(name, help=help_)
        s.add_argument("--gain", required=True, help="gain.json")
        s.add_argument("--config", help="configuration TOML (default: the packaged one)")
        if name == "count":
            s.add_argument("--n1", type=int, default=200)
            s.add_argument("--n2", type=int, default=1200)
        else:
            s.add_argument("-n", type=int, default=100_000, help="number of vectors")
            s.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    missing = missing_tools()
    if missing:
        log.error("%s not installed: %s", ", ".join(missing), INSTALL_HINT)
        return 2
    design = _design(args.gain, args.config)
    if args.cmd == "count":
        per = qemu_instructions_per_step(design, args.n1, args.n2)
        sys.stdout.write(f"{design.gain_name}: {per:.2f} Cortex-M4 instructions per step "
                         f"({QEMU} -M {MACHINE}, -Os)\n")
        return 0
    with tempfile.TemporaryDirectory(prefix="qemu-compare-") as tmp:
        root = Path(tmp)
        image = build_image(write_sources(design, root / "c"), root / "obj", design)
        ops, inputs = make_vectors(design, args.n, args.seed)
        got = run_image(image, ops, inputs, root / "run")
    bad = first_mismatch(model_results(design, ops, inputs), got)
    if bad is None:
        sys.stdout.write(f"{design.gain_name}: {args.n} vectors identical ({QEMU} -M {MACHINE} vs reference_step)\n")
        return 0
    sys.stdout.write(f"{design.gain_name}: MISMATCH at {bad}\n")
    return 4


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
