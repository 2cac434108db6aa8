"""Run the generated controller step as a Cortex-M4 build under ``qemu-system-arm`` and compare it.

The image
---------
A bare-metal ELF for qemu's ``mps2-an386`` machine (ARM MPS2 board with the AN386 FPGA image: a
Cortex-M4; the M3 of ``mps2-an385`` would not run the ``-mcpu=cortex-m4`` build we ship).  Memory map
as qemu models it (``info mtree``; hw/arm/mps2.c): ZBT SSRAM1, 4 MB at ``0x00000000`` (vector table,
code, constants, the load image of ``.data``), ZBT SSRAM2/3, 4 MB at ``0x20000000`` (``.data``, ``.bss``,
the stack from the top down).  ``qemu_harness/`` holds the parts:

* ``startup.c``: the vector table (initial SP, reset and fault handlers), ``.data`` copy, ``.bss``
  clear, ``main()``, exit;
* ``mps2_an386.ld``: the linker script; the controller's code (``suspension_ctrl.o``) is placed
  between ``_sctrl_text`` and ``_ectrl_text`` so its instructions can be counted by address;
* ``semihost.h``: ARM semihosting by ``bkpt 0xAB`` (no library): ``SYS_OPEN``, ``SYS_READ``,
  ``SYS_WRITE``, ``SYS_CLOSE``, ``SYS_WRITE0`` and ``SYS_EXIT_EXTENDED`` with
  ``ADP_Stopped_ApplicationExit`` (qemu exits with ``main()``'s return value);
* ``harness.c``: reads the vectors from the host file ``vectors.bin`` in 512-record chunks, runs each
  through one controller state (:data:`OP_STEP`), a fresh one (:data:`OP_INIT_STEP`) or the fail-safe
  (:data:`OP_FAIL_SAFE`), and writes the returned forces and mode and the whole state (``force``,
  ``eta``, ``mode``) to ``results.bin`` (:data:`RESULT_DTYPE`).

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
``n1`` and ``n2`` steps and returns the difference per step.

Examples
--------
``python -m firmware_model.qemu count --gain tests/data/gain_pang2019_I.json`` prints the Cortex-M4
instructions per controller step; ``python -m firmware_model.qemu compare --gain ... -n 100000``
compares the qemu run with :func:`codegen.fixedpoint.reference_step`.
"""

from __future__ import annotations

import argparse
import ctypes
import logging
import re
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from codegen import build, render
from codegen.fixedpoint import INT32_MAX, INT32_MIN, BatchStep, FixedPointDesign, ramp_to_zero, reference_step
from suspension_core.errors import ToolchainError

__all__ = [
    "QEMU", "MACHINE", "HARNESS_DIR", "INSTALL_HINT", "OP_STEP", "OP_INIT_STEP", "OP_FAIL_SAFE", "RESULT_DTYPE",
    "QemuError", "QemuImage", "Mismatch", "qemu_available", "missing_tools", "write_sources", "build_image",
    "write_vectors", "read_results", "run_image", "make_vectors", "sensitivity_vectors", "perturb", "model_results",
    "replica_results", "host_results", "first_mismatch", "count_instructions", "qemu_instructions_per_step", "main",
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

#: harness operations (the ``op`` word of a vector record)
OP_STEP = 0
OP_INIT_STEP = 1
OP_FAIL_SAFE = 2

#: one output record of the harness (little-endian, 20 bytes)
RESULT_DTYPE = np.dtype([("force", "<i2", (2,)), ("state_force", "<i2", (2,)), ("eta", "<i4", (2,)),
                         ("mode", "u1"), ("state_mode", "u1"), ("pad", "<u2")])
assert RESULT_DTYPE.itemsize == 20

_HARNESS_EXIT = {2: "cannot open vectors.bin", 3: "bad vectors.bin header", 4: "short read of vectors.bin",
                 5: "cannot open results.bin", 6: "short write of results.bin", 7: "vectors.bin n_in differs from "
                 "SUSPENSION_CTRL_N_IN", 8: "unknown op in vectors.bin", 100: "processor fault",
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
        ``[start, end)`` addresses of the controller's code (``suspension_ctrl.o``).
    n_in, n_eta : int
        inputs per vector and filter states of the design it was built for.
    """

    elf: Path
    arm: build.ArmBuild
    ctrl_text: tuple[int, int]
    n_in: int
    n_eta: int


def write_sources(design: FixedPointDesign, c_dir: Path) -> Path:
    """Render the generated C of ``design`` (:func:`codegen.render.render_all`) into ``c_dir``."""
    c_dir = Path(c_dir)
    c_dir.mkdir(parents=True, exist_ok=True)
    for name, text in render.render_all(design).items():
        (c_dir / name).write_text(text, encoding="utf-8")
    return c_dir


def build_image(c_dir: Path, out_dir: Path, design: FixedPointDesign, timeout: float = 120.0) -> QemuImage:
    """Compile the generated C in ``c_dir`` (project ARM flags) and the harness, and link the image.

    Parameters
    ----------
    c_dir : Path
        the generated files (``suspension_ctrl.c/.h``, the cantools pair), e.g. from :func:`write_sources`.
    out_dir : Path
        objects and ``image.elf`` go here.
    design : FixedPointDesign
        the design they were rendered from (its ``n_in``, ``n_eta``).

    Raises
    ------
    ToolchainError
        a compiler is missing or failed.
    """
    c_dir, out_dir = Path(c_dir).resolve(), Path(out_dir).resolve()
    arm = build.build_arm(c_dir, out_dir / "generated")
    cc = build.find_tool(build.ARM_CC)
    hobjs = []
    for src in HARNESS_SOURCES:
        obj = out_dir / (Path(src).stem + ".o")
        _run([cc, *_HARNESS_FLAGS, "-I", str(HARNESS_DIR), "-I", str(c_dir), "-c", str(HARNESS_DIR / src),
              "-o", str(obj)], out_dir, timeout, f"{build.ARM_CC} {src}")
        hobjs.append(obj)
    elf = out_dir / "image.elf"
    _run([cc, *_LINK_FLAGS, "-T", str(HARNESS_DIR / LINKER_SCRIPT), f"-Wl,-Map={out_dir / 'image.map'}",
          *map(str, hobjs), *map(str, arm.objects), "-lgcc", "-o", str(elf)], out_dir, timeout, "link")
    syms = _symbols(elf, out_dir, timeout)
    start, end = syms["_sctrl_text"], syms["_ectrl_text"]
    if not end > start:
        raise ToolchainError(f"{elf}: the controller's code is empty ({start:#x}..{end:#x})")
    log.debug("qemu image %s: controller code %#x..%#x (%d B)", elf, start, end, end - start)
    return QemuImage(elf, arm, (start, end), design.n_in, design.n_eta)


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


def _run_qemu(image: QemuImage, ops: np.ndarray, inputs: np.ndarray, workdir: Path, timeout: float,
              extra: Sequence[str] = ()) -> np.ndarray:
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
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
              timeout: float = 120.0) -> np.ndarray:
    """Run the vectors through the image under qemu; return one :data:`RESULT_DTYPE` record per vector.

    Raises
    ------
    QemuError
        qemu is missing, timed out, or the harness exited with an error (named).
    """
    return _run_qemu(image, ops, inputs, workdir, timeout)


# ---- test vectors and the models -------------------------------------------------------------------

def _envelope(design: FixedPointDesign) -> np.ndarray:
    """Physical envelope of each input in LSB: 0.1 m deflections, 3 m/s velocities, 2 cm tyres, 3 m/s road."""
    phys = np.array([0.1, 0.1, 3.0, 3.0, 0.02, 0.02, 3.0, 3.0, 3.0])[: design.n_in]
    return np.minimum(phys / np.asarray(design.input_lsb), INT32_MAX)


def _block(kind: str, n: int, design: FixedPointDesign, rng: np.random.Generator) -> np.ndarray:
    m = design.n_in
    env = _envelope(design)
    if kind == "envelope":
        v = rng.uniform(-1, 1, (n, m)) * env
    elif kind == "int32":
        v = rng.integers(INT32_MIN, INT32_MAX, (n, m), endpoint=True)
    elif kind == "edges":
        v = rng.choice(np.array([INT32_MIN, INT32_MIN + 1, -2, -1, 0, 1, 2, INT32_MAX - 1, INT32_MAX]), (n, m))
    elif kind == "small":
        v = rng.integers(-20000, 20001, (n, m))
    elif kind == "smooth":  # sinusoids through zero: sign changes of every input, a moving filter state
        t = np.arange(n)[:, None]
        f = rng.uniform(1e-3, 5e-2, m)
        ph = rng.uniform(0, 2 * np.pi, m)
        v = np.sin(2 * np.pi * f * t + ph) * env * rng.uniform(0.05, 1.0, m)
    elif kind == "alternate":  # +-full scale alternating: drives the forces and the filter to their extremes
        s = np.where(rng.random(m) < 0.5, 1, -1)
        sign = np.where(np.arange(n)[:, None] % rng.integers(1, 50) == 0, -1, 1) * s
        v = np.where(np.cumprod(sign, axis=0) > 0, INT32_MAX, INT32_MIN)
    elif kind == "clamp":  # forces within a few LSB of +-UMAX_RAW (the saturation edge)
        d = rng.uniform(-1, 1, (n, m)) * env
        u = np.abs(d[:, :8] @ np.array([r.values[:8] for r in design.gain_rows]).T).max(axis=1)
        target = design.umax_raw + rng.integers(-3, 4, n)
        v = d * (target / np.maximum(u, 1e-9))[:, None]
        if design.n_eta:
            v[:, design.road_index] = 0  # eta stays 0 from the block's init: |u| lands at the target
    else:  # pragma: no cover
        raise ValueError(kind)
    return np.clip(np.rint(np.asarray(v, float)) if kind in ("envelope", "smooth", "clamp") else v,
                   INT32_MIN, INT32_MAX).astype(np.int64)


_KINDS = ("envelope", "int32", "edges", "small", "smooth", "alternate", "clamp")


def make_vectors(design: FixedPointDesign, n: int, seed: int = 0, max_block: int = 1000,
                 fail_safe_fraction: float = 0.08, sensitivity: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Test vectors: sequences (blocks) through one state, each starting with a re-init.

    Each block (length 1..``max_block``) is one kind: ``envelope`` (uniform in the physical range),
    ``int32`` (anywhere: saturating), ``edges`` (``INT32_MIN``, ``-1``, ``0``, ``INT32_MAX``...),
    ``small`` (around zero, sign changes), ``smooth`` (sinusoids), ``alternate`` (full scale with sign
    flips), ``clamp`` (forces at the saturation limit +-3 LSB); about ``fail_safe_fraction`` of the blocks
    enter the fail-safe part way and keep stepping in it (ramp to 0, inputs ignored).  With
    ``sensitivity`` the last vectors are :func:`sensitivity_vectors` (a few hundred), so that a one-LSB
    change in any generated constant changes the results.

    Returns
    -------
    (ops, inputs) : ndarray (n,) uint32, ndarray (n, n_in) int64
    """
    rng = np.random.default_rng(seed)
    sens = sensitivity_vectors(design, seed=seed) if sensitivity else None
    n_rand = n - (len(sens[0]) if sens else 0)
    if n_rand < 0:
        raise ValueError(f"n = {n} is fewer than the {len(sens[0])} sensitivity vectors")
    ops = np.full(n_rand, OP_STEP, np.uint32)
    inputs = np.zeros((n_rand, design.n_in), np.int64)
    k = 0
    while k < n_rand:
        length = int(min(n_rand - k, rng.integers(1, max_block + 1) if rng.random() < 0.9 else rng.integers(1, 8)))
        kind = _KINDS[int(rng.integers(len(_KINDS)))]
        inputs[k:k + length] = _block(kind, length, design, rng)
        ops[k] = OP_INIT_STEP
        if length > 2 and rng.random() < fail_safe_fraction:
            at = k + int(rng.integers(1, length))
            ops[at:at + int(rng.integers(1, 4))] = OP_FAIL_SAFE
        k += length
    if sens:
        ops, inputs = np.concatenate([ops, sens[0]]), np.concatenate([inputs, sens[1]])
    return ops, inputs


def perturb(design: FixedPointDesign, table: str, row: int, col: int, delta: int) -> FixedPointDesign:
    """``design`` with one generated constant changed by ``delta`` LSB.

    ``table`` ``"K"``: coefficient ``col`` of gain row ``row`` (``SUSPENSION_CTRL_K_<row>_<col>``);
    ``"F"``: coefficient ``col`` of filter row ``row`` (``AD_<row>_<col>``, or ``BD_<row>`` for
    ``col == n_eta``).
    """
    import dataclasses

    attr = {"K": "gain_rows", "F": "filter_rows"}[table]
    rows = list(getattr(design, attr))
    c = list(rows[row].coeffs)
    c[col] += delta
    rows[row] = dataclasses.replace(rows[row], coeffs=tuple(c))
    return dataclasses.replace(design, **{attr: tuple(rows)})


def _simulate(K: np.ndarray, ks: Sequence[int], F: np.ndarray, fs: Sequence[int], umax: int,
              X: np.ndarray, eta0: np.ndarray | None = None) -> np.ndarray:
    """Batch of blocks ``step(X[:, 0]); ...; step(X[:, L-1])`` from eta ``eta0`` (default 0, after init):
    the saturated forces and the new eta after every step, shape ``(N, L, 2 + n_eta)``
    (:class:`codegen.fixedpoint.BatchStep` with these coefficients: the exact int64 model of the C)."""
    N, L, m = X.shape
    n = F.shape[0]
    step = BatchStep(K, ks, F, fs, umax, road_index=m - 1)
    eta = np.zeros((N, n), np.int64) if eta0 is None else eta0.astype(np.int64)
    out = np.empty((N, L, 2 + n), np.int64)
    for k in range(L):
        _, out[:, k, :2], eta = step(eta, X[:, k])
        out[:, k, 2:] = eta
    return out


#: steps of full-scale road input that charge the preview filter before an eta column is probed
_ETA_CHARGE_STEPS = 200


def sensitivity_vectors(design: FixedPointDesign, per_constant: int = 2, seed: int = 0,
                        candidates: int = 32768) -> tuple[np.ndarray, np.ndarray]:
    """Short blocks that expose a change of ONE LSB (+1 and -1) in any single generated constant.

    For every coefficient of the gain rows (``K_r_j``) and of the filter rows (``AD_i_j``, ``BD_i``),
    candidate blocks (init, then a few steps) are searched with an exact int64 batch model for ones
    whose forces or eta differ when that coefficient alone is changed by +-1; ``per_constant`` of them
    are kept per coefficient and sign.  The shifts are large (2^-41 for the gain rows of Controller I),
    so random inputs almost never reveal such a change: the gain candidates put one large input
    (``|in_j|`` up to 2^31) against a cancelling one, so the force stays unsaturated while the changed
    product moves the accumulator by ``in_j``; for an eta column, :data:`_ETA_CHARGE_STEPS` steps of
    full-scale road velocity charge the filter first and the last step cancels the eta contribution.

    Returns
    -------
    (ops, inputs) : as :func:`make_vectors` (each block: ``OP_INIT_STEP`` then ``OP_STEP`` s).
    """
    rng = np.random.default_rng(seed)
    n, m = design.n_eta, design.n_in
    K = np.array([r.coeffs for r in design.gain_rows], np.int64)
    ks = [r.shift for r in design.gain_rows]
    F = np.array([r.coeffs for r in design.filter_rows], np.int64).reshape(n, n + 1)
    fs = [r.shift for r in design.filter_rows]
    env = _envelope(design)
    targets = [("K", r, j) for r in range(2) for j in range(8 + n)] + [("F", i, j) for i in range(n)
                                                                        for j in range(n + 1)]
    blocks = []

    def cancel(x: np.ndarray, r: int, pull: np.ndarray, exclude: int) -> None:
        i = max((c for c in range(8) if c != exclude), key=lambda c: abs(int(K[r, c])))
        x[:, i] = np.clip(x[:, i] - np.rint(pull / float(K[r, i])), INT32_MIN, INT32_MAX).astype(np.int64)

    for table, r, j in targets:
        N = candidates
        eta_col = table == "K" and j >= 8
        X = np.rint(rng.uniform(-1, 1, (N, 2, m)) * env * 10.0 ** rng.uniform(-4, -1, (N, 1, 1))).astype(np.int64)
        big = (rng.integers(1 << 30, 1 << 31, N) * rng.choice([-1, 1], N)).astype(np.int64)
        if table == "K" and j < 8:
            other = max(abs(int(K[r, c])) for c in range(8) if c != j)
            scale = min(1.0, 0.99 * other / max(1, abs(int(K[r, j]))))
            X[:, 0, j] = np.rint(big * scale).astype(np.int64)
            cancel(X[:, 0], r, K[r, j] * X[:, 0, j].astype(float), j)
        elif eta_col:
            # charge: full-scale road with sign flips every `period` steps; probe at the step of largest |eta_l|
            R, W, col = 64, _ETA_CHARGE_STEPS, 2 + j - 8
            period = rng.integers(1, W + 1, R)
            sign = np.where((np.arange(W)[None, :] // period[:, None]) % 2 == 0, 1, -1)
            P = np.zeros((R, W, m), np.int64)
            P[:, :, m - 1] = np.clip(big[:R, None] * sign, INT32_MIN, INT32_MAX)
            pre = _simulate(K, ks, F, fs, design.umax_raw, P)
            best = np.abs(pre[:, :, col]).argmax(axis=1)
            idx = np.arange(N) % R
            eta0 = pre[idx, best[idx], 2:]
            X = X[:, :1]
            pull = sum(K[r, 8 + l] * eta0[:, l].astype(float) for l in range(n))
            cancel(X[:, 0], r, pull, -1)
            ref = _simulate(K, ks, F, fs, design.umax_raw, X, eta0).reshape(N, -1)
            for delta in (1, -1):
                K2 = K.copy()
                K2[r, j] += delta
                hit = np.flatnonzero((_simulate(K2, ks, F, fs, design.umax_raw, X, eta0).reshape(N, -1)
                                      != ref).any(axis=1))
                if hit.size < per_constant:
                    log.warning("K[%d,%d]%+d: only %d of %d candidate blocks reveal it", r, j, delta, hit.size, N)
                blocks.extend(np.concatenate([P[idx[h], :best[idx[h]] + 1], X[h]]) for h in hit[:per_constant])
            continue
        else:
            X[:, 0, m - 1] = big
            X[:, 1, m - 1] = big[::-1] // 2
        ref = _simulate(K, ks, F, fs, design.umax_raw, X).reshape(N, -1)
        for delta in (1, -1):
            K2, F2 = K.copy(), F.copy()
            (K2 if table == "K" else F2)[r, j] += delta
            hit = np.flatnonzero((_simulate(K2, ks, F2, fs, design.umax_raw, X).reshape(N, -1) != ref).any(axis=1))
            if hit.size < per_constant:
                log.warning("%s[%d,%d]%+d: only %d of %d candidate blocks reveal it", table, r, j, delta,
                            hit.size, N)
            blocks.extend(X[h] for h in hit[:per_constant])
    ops = np.concatenate([np.array([OP_INIT_STEP] + [OP_STEP] * (len(b) - 1), np.uint32) for b in blocks])
    inputs = np.concatenate(blocks).astype(np.int64)
    return ops, inputs


def _modes() -> dict[str, int]:
    from can_bus.layout import load_database

    sig = load_database().get_message_by_name("ActuatorCmd").get_signal_by_name("Mode")
    return {str(name): int(v) for v, name in sig.choices.items()}


StepFn = Callable[[FixedPointDesign, Sequence[int], Sequence[int]],
                  tuple[tuple[int, int], tuple[int, int], tuple[int, ...]]]


def model_results(design: FixedPointDesign, ops: np.ndarray, inputs: np.ndarray,
                  step: StepFn = reference_step) -> np.ndarray:
    """What the harness must write, from the Python integer model of the C.

    ``step`` (default :func:`codegen.fixedpoint.reference_step`) gives the ACTIVE step; init, the
    mode transitions and the fail-safe ramp (:func:`codegen.fixedpoint.ramp_to_zero`) are modelled
    here as ``suspension_ctrl.c`` does them.
    """
    modes = _modes()
    m_init, m_active, m_fail = modes["INIT"], modes["ACTIVE"], modes["FAIL_SAFE"]
    out = np.zeros(len(ops), RESULT_DTYPE)
    eta: tuple[int, ...] = (0,) * design.n_eta
    force = (0, 0)
    mode = m_init
    rows = inputs.tolist()
    for k, op in enumerate(np.asarray(ops).tolist()):
        if op == OP_INIT_STEP:
            eta, force, mode = (0,) * design.n_eta, (0, 0), m_init
        if op == OP_FAIL_SAFE or mode == m_fail:
            mode = m_fail
            force = (ramp_to_zero(force[0], design.ramp_raw), ramp_to_zero(force[1], design.ramp_raw))
        elif op in (OP_STEP, OP_INIT_STEP):
            _, force, eta = step(design, eta, rows[k])
            mode = m_active
        else:
            raise ValueError(f"op {op} at {k}")
        r = out[k]
        r["force"] = force
        r["state_force"] = force
        r["eta"] = tuple(eta) + (0,) * (2 - len(eta))
        r["mode"] = mode
        r["state_mode"] = mode
    return out


def replica_results(design: FixedPointDesign, ops: np.ndarray, inputs: np.ndarray) -> np.ndarray:
    """The same records from the firmware replica (:class:`firmware_model.replica.Replica`): its
    ``init``, ``step`` and ``fail_safe`` called as the harness calls the C, and its state read after each."""
    from firmware_model.replica import Replica

    rep = Replica(design)
    out = np.zeros(len(ops), RESULT_DTYPE)
    rows = np.asarray(inputs).tolist()
    for k, op in enumerate(np.asarray(ops).tolist()):
        if op == OP_INIT_STEP:
            rep.init()
        mode, force = rep.fail_safe() if op == OP_FAIL_SAFE else rep.step(rows[k])
        st = rep.state
        r = out[k]
        r["force"] = force
        r["state_force"] = st.force
        r["eta"] = tuple(st.eta) + (0,) * (2 - len(st.eta))
        r["mode"] = int(mode)
        r["state_mode"] = int(st.mode)
    return out


def host_results(shared_library: Path, design: FixedPointDesign, ops: np.ndarray, inputs: np.ndarray) -> np.ndarray:
    """The same records from the host gcc build (``libsuspension_ctrl.so`` of
    :func:`codegen.build.build_host`), called through ctypes exactly as the harness calls the target."""
    lib = ctypes.CDLL(str(shared_library))
    fields = ([("eta", ctypes.c_int32 * design.n_eta)] if design.n_eta else []) + \
        [("force", ctypes.c_int16 * 2), ("mode", ctypes.c_uint8)]
    State = type("State", (ctypes.Structure,), {"_fields_": fields})
    lib.suspension_ctrl_step.restype = ctypes.c_uint8
    lib.suspension_ctrl_step.argtypes = [ctypes.POINTER(State), ctypes.POINTER(ctypes.c_int32),
                                         ctypes.POINTER(ctypes.c_int16)]
    lib.suspension_ctrl_fail_safe.restype = ctypes.c_uint8
    lib.suspension_ctrl_fail_safe.argtypes = [ctypes.POINTER(State), ctypes.POINTER(ctypes.c_int16)]
    lib.suspension_ctrl_init.argtypes = [ctypes.POINTER(State)]
    st = State()
    lib.suspension_ctrl_init(ctypes.byref(st))
    inp = (ctypes.c_int32 * design.n_in)()
    force = (ctypes.c_int16 * 2)()
    out = np.zeros(len(ops), RESULT_DTYPE)
    rows = np.asarray(inputs).tolist()
    for k, op in enumerate(np.asarray(ops).tolist()):
        force[0] = force[1] = 0
        if op == OP_INIT_STEP:
            lib.suspension_ctrl_init(ctypes.byref(st))
        if op == OP_FAIL_SAFE:
            mode = lib.suspension_ctrl_fail_safe(ctypes.byref(st), force)
        else:
            inp[:] = rows[k]
            mode = lib.suspension_ctrl_step(ctypes.byref(st), inp, force)
        r = out[k]
        r["force"] = tuple(force)
        r["state_force"] = tuple(st.force)
        r["eta"] = (tuple(st.eta) if design.n_eta else ()) + (0,) * (2 - design.n_eta)
        r["mode"] = mode
        r["state_mode"] = st.mode
    return out


@dataclass(frozen=True)
class Mismatch:
    """The first record where two result arrays differ."""

    index: int
    expected: tuple
    got: tuple

    def __str__(self) -> str:
        names = ("force", "state_force", "eta", "mode", "state_mode")
        fields = [f"{n}: expected {e}, got {g}" for n, e, g in zip(names, self.expected, self.got) if e != g]
        return f"vector {self.index}: " + "; ".join(fields)


def _as_tuple(rec: np.void) -> tuple:
    return (tuple(int(v) for v in rec["force"]), tuple(int(v) for v in rec["state_force"]),
            tuple(int(v) for v in rec["eta"]), int(rec["mode"]), int(rec["state_mode"]))


def first_mismatch(expected: np.ndarray, got: np.ndarray) -> Mismatch | None:
    """``None`` if the two :data:`RESULT_DTYPE` arrays are identical, else the first differing record."""
    if expected.shape != got.shape:
        raise ValueError(f"{expected.shape} vs {got.shape} records")
    diff = np.flatnonzero(expected.view(np.uint8).reshape(len(expected), -1)
                          != got.view(np.uint8).reshape(len(got), -1))
    if diff.size == 0:
        return None
    i = int(diff[0] // RESULT_DTYPE.itemsize)
    return Mismatch(i, _as_tuple(expected[i]), _as_tuple(got[i]))


# ---- instruction counts ----------------------------------------------------------------------------

def _one_insn_per_tb() -> list[str]:
    out = subprocess.run([_qemu_path(), "--version"],
                         check=True, capture_output=True, text=True, timeout=30).stdout
    m = re.search(r"version (\d+)\.(\d+)", out)
    ver = (int(m.group(1)), int(m.group(2))) if m else (0, 0)
    return ["-accel", "tcg,one-insn-per-tb=on"] if ver >= (8, 1) else ["-singlestep"]


_TRACE = re.compile(r"^Trace \d+: ", re.M)


def count_instructions(image: QemuImage, ops: np.ndarray, inputs: np.ndarray, workdir: Path,
                       timeout: float = 300.0) -> int:
    """Guest instructions executed inside the controller's code (``suspension_ctrl.o``) over the vectors.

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
    _run_qemu(image, ops, inputs, workdir, timeout, extra)
    n = 0
    with open(logfile, encoding="utf-8", errors="replace") as fh:
        while chunk := fh.read(1 << 22):
            n += len(_TRACE.findall(chunk))
    logfile.unlink()
    return n


def qemu_instructions_per_step(design: FixedPointDesign, n1: int = 200, n2: int = 1200, seed: int = 0,
                               workdir: Path | None = None) -> float:
    """Cortex-M4 instructions of one ACTIVE ``suspension_ctrl_step`` under qemu (``-Os`` build).

    Two runs of ``n1`` and ``n2`` steps on physical-envelope inputs through one state (one init at the
    start); the instructions executed in the controller's code (:func:`count_instructions`) differ by
    ``(n2 - n1)`` steps, so the result excludes the harness and the one-off init.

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
        inputs = _block("envelope", n2, design, rng)
        counts = []
        for n in (n1, n2):
            ops = np.full(n, OP_STEP, np.uint32)
            counts.append(count_instructions(image, ops, inputs[:n], root / f"run{n}"))
    per = (counts[1] - counts[0]) / (n2 - n1)
    log.info("%s: %d and %d controller instructions for %d and %d steps: %.2f per step", design.gain_name,
             counts[0], counts[1], n1, n2, per)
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
