"""Compile the generated C: host gcc (objects and a ctypes shared library) and the Cortex-M4 target.

Flags
-----
* host: ``gcc -std=c99 -Wall -Wextra -Wpedantic -Wconversion -Werror -O2`` (objects), plus
  ``-fPIC -shared`` for ``libsuspension_ctrl.so`` (loaded with ctypes by the bit-exactness tests).
* ECU: ``arm-none-eabi-gcc -std=c99 -Wall -Wextra -Wpedantic -Wconversion -Werror -mcpu=cortex-m4
  -mthumb -Os -ffunction-sections -fdata-sections -fstack-usage`` against newlib's headers (the cantools
  code includes ``<string.h>``); objects only (no link).  ``arm-none-eabi-size`` gives text/data/bss:
  flash = text + data, static RAM = data + bss.  ``-fstack-usage`` gives each function's stack frame,
  and a probe object measures ``sizeof(suspension_ctrl_state_t)`` on the target.

Every compiler runs as an argument list with ``check=True``; a missing compiler is a one-line
:class:`ToolchainError`.

The usual environment is honoured by every C build of the project (the generated C, the compiled plant
and lockstep engine, the test harnesses): ``CC`` chooses the host compiler (``clang``, ``ccache gcc``;
default ``gcc``) and ``CFLAGS`` adds host flags, ``ARM_CC`` / ``ARM_CFLAGS`` do the same for the Cortex-M4
build (default ``arm-none-eabi-gcc``).  Added flags come after the project's, so the warnings stay errors;
the build caches key on them.

Examples
--------
>>> HOST_FLAGS[:2]
('-std=c99', '-Wall')
"""

from __future__ import annotations

import logging
import os
import re
import shlex
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

from suspension_core.errors import ToolchainError

__all__ = ["WARNING_FLAGS", "HOST_FLAGS", "ARM_FLAGS", "HOST_CC", "ARM_CC", "ARM_SIZE", "ToolchainError",
           "find_tool", "host_compiler", "host_cflags", "arm_compiler", "arm_cflags", "ObjectSize", "HostBuild",
           "ArmBuild", "build_host", "build_arm"]

log = logging.getLogger(__name__)

WARNING_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Werror")
HOST_FLAGS = WARNING_FLAGS + ("-O2",)
ARM_FLAGS = WARNING_FLAGS + ("-mcpu=cortex-m4", "-mthumb", "-Os", "-ffunction-sections", "-fdata-sections",
                             "-fstack-usage")
HOST_CC = "gcc"
ARM_CC = "arm-none-eabi-gcc"
ARM_SIZE = "arm-none-eabi-size"
_HINTS = {HOST_CC: "apt-get install -y gcc libc6-dev",
          ARM_CC: "apt-get install -y gcc-arm-none-eabi libnewlib-arm-none-eabi, or run .ci/install-cross",
          ARM_SIZE: "apt-get install -y binutils-arm-none-eabi (comes with gcc-arm-none-eabi)"}


def find_tool(name: str) -> str:
    """Absolute path of ``name`` on PATH.

    Raises
    ------
    ToolchainError
        ``"<name> not found on PATH (install: ...)"``.
    """
    path = shutil.which(name)
    if path is None:
        raise ToolchainError(f"{name} not found on PATH (install: {_HINTS.get(name, name)})")
    return path


def _env_words(name: str) -> tuple[str, ...]:
    value = os.environ.get(name, "")
    try:
        return tuple(shlex.split(value))
    except ValueError as exc:
        raise ToolchainError(f"{name}={value!r}: {exc} (expected words as a shell splits them)") from None


def _compiler(env: str, default: str) -> list[str]:
    words = _env_words(env)
    if not words:
        return [find_tool(default)]
    if shutil.which(words[0]) is None:
        raise ToolchainError(f"{env}={os.environ[env]!r}: {words[0]} not found on PATH")
    return [str(shutil.which(words[0])), *words[1:]]


def host_compiler() -> list[str]:
    """The host C compiler as an argument list: ``$CC`` (e.g. ``clang``, ``ccache gcc``) or :data:`HOST_CC`,
    its program resolved on PATH.

    Raises
    ------
    ToolchainError
        the compiler is not on PATH (one line naming ``CC`` when it came from there).
    """
    return _compiler("CC", HOST_CC)


def host_cflags() -> tuple[str, ...]:
    """The host flags the user adds (``$CFLAGS``), passed after :data:`HOST_FLAGS` to every host build."""
    return _env_words("CFLAGS")


def arm_compiler() -> list[str]:
    """The Cortex-M4 compiler: ``$ARM_CC`` or :data:`ARM_CC` (see :func:`host_compiler`)."""
    return _compiler("ARM_CC", ARM_CC)


def arm_cflags() -> tuple[str, ...]:
    """The Cortex-M4 flags the user adds (``$ARM_CFLAGS``), passed after :data:`ARM_FLAGS`."""
    return _env_words("ARM_CFLAGS")


def _run(argv: list[str], cwd: Path) -> str:
    try:
        res = subprocess.run(argv, cwd=cwd, check=True, capture_output=True, text=True)
    except subprocess.CalledProcessError as exc:
        lines = [ln for ln in (exc.stderr or exc.stdout or "").splitlines() if ln.strip()]
        first = next((ln for ln in lines if "error:" in ln), lines[0] if lines else f"exit status {exc.returncode}")
        raise ToolchainError(f"{Path(argv[0]).name} failed: {first.strip()}") from None
    return res.stdout


@dataclass(frozen=True)
class ObjectSize:
    """``arm-none-eabi-size`` of one object (bytes)."""

    name: str
    text: int
    data: int
    bss: int

    @property
    def flash(self) -> int:
        return self.text + self.data

    @property
    def ram(self) -> int:
        return self.data + self.bss


@dataclass(frozen=True)
class HostBuild:
    """The host build: objects and the ctypes shared library."""

    compiler: str
    flags: tuple[str, ...]
    objects: tuple[Path, ...]
    shared_library: Path | None


@dataclass(frozen=True)
class ArmBuild:
    """The Cortex-M4 build: objects, their sizes, stack frames and the state size."""

    compiler: str
    flags: tuple[str, ...]
    objects: tuple[Path, ...]
    sizes: tuple[ObjectSize, ...]
    stack_bytes: tuple[tuple[str, int], ...]
    state_bytes: int

    @property
    def flash(self) -> int:
        """Total flash of the objects: text + data."""
        return sum(s.flash for s in self.sizes)

    @property
    def ram(self) -> int:
        """Static RAM of the objects (data + bss), without the caller-owned state."""
        return sum(s.ram for s in self.sizes)

    def size_of(self, name: str) -> ObjectSize:
        for s in self.sizes:
            if s.name == name:
                return s
        raise KeyError(name)

    @property
    def step_stack(self) -> int:
        """Upper bound on the stack of one control period: the frames of ``suspension_ctrl_step_frame``,
        ``suspension_ctrl_step`` and ``suspension_ctrl_round_shift`` added up (as if none were inlined)."""
        want = ("suspension_ctrl_step_frame", "suspension_ctrl_step", "suspension_ctrl_round_shift")
        return sum(b for n, b in self.stack_bytes if n in want)

    @property
    def max_stack(self) -> int:
        """Largest single stack frame (step_frame calls step, so the step path uses at most the sum
        of those two)."""
        return max((b for _, b in self.stack_bytes), default=0)


def _sources(c_dir: Path) -> list[Path]:
    srcs = sorted(Path(c_dir).glob("*.c"))
    if not srcs:
        raise ToolchainError(f"no C sources in {c_dir}")
    return srcs


def build_host(c_dir: Path, out_dir: Path, shared: bool = True, extra_flags: tuple[str, ...] = ()) -> HostBuild:
    """Compile every ``*.c`` in ``c_dir`` with the host compiler (:func:`host_compiler`) and
    :data:`HOST_FLAGS` (then ``extra_flags``, then ``$CFLAGS``); optionally link ``libsuspension_ctrl.so``
    (``-fPIC -shared``) from them."""
    cc = host_compiler()
    c_dir, out_dir = Path(c_dir).resolve(), Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    flags = HOST_FLAGS + tuple(extra_flags) + host_cflags()
    objs = []
    for src in _sources(c_dir):
        obj = out_dir / (src.stem + ".o")
        _run([*cc, *flags, "-I", str(c_dir), "-c", str(src), "-o", str(obj)], out_dir)
        objs.append(obj)
    lib = None
    if shared:
        lib = out_dir / "libsuspension_ctrl.so"
        _run([*cc, *flags, "-fPIC", "-shared", "-I", str(c_dir), *map(str, _sources(c_dir)), "-o", str(lib)],
             out_dir)
    log.debug("host build: %d objects%s in %s", len(objs), " + shared library" if lib else "", out_dir)
    return HostBuild(" ".join(cc), flags, tuple(objs), lib)


_SIZE_LINE = re.compile(r"^\s*(\d+)\s+(\d+)\s+(\d+)\s+\d+\s+[0-9a-fA-F]+\s+(\S+)\s*$")


def _sizes(size_tool: str, objs: list[Path], cwd: Path) -> list[ObjectSize]:
    out = _run([size_tool, "-B", *map(str, objs)], cwd)
    sizes = []
    for line in out.splitlines()[1:]:
        m = _SIZE_LINE.match(line)
        if m:
            sizes.append(ObjectSize(Path(m.group(4)).name, int(m.group(1)), int(m.group(2)), int(m.group(3))))
    if len(sizes) != len(objs):
        raise ToolchainError(f"{Path(size_tool).name}: could not parse its output ({out.strip()[:80]!r})")
    return sizes


def build_arm(c_dir: Path, out_dir: Path, extra_flags: tuple[str, ...] = ()) -> ArmBuild:
    """Compile every ``*.c`` in ``c_dir`` for Cortex-M4 and measure flash, RAM, stack and state size."""
    cc, size = arm_compiler(), find_tool(ARM_SIZE)
    c_dir, out_dir = Path(c_dir).resolve(), Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    flags = ARM_FLAGS + tuple(extra_flags) + arm_cflags()
    objs = []
    for src in _sources(c_dir):
        obj = out_dir / (src.stem + ".o")
        _run([*cc, *flags, "-I", str(c_dir), "-c", str(src), "-o", str(obj)], out_dir)
        objs.append(obj)
    sizes = _sizes(size, objs, out_dir)
    stack = []
    for su in sorted(out_dir.glob("*.su")):
        for line in su.read_text().splitlines():
            parts = line.split("\t")
            if len(parts) >= 2 and parts[1].strip().isdigit():
                stack.append((parts[0].rsplit(":", 1)[-1], int(parts[1])))
    # sizeof(suspension_ctrl_state_t) on the target: the bss of a probe object holding one.
    state_bytes = 0
    if (c_dir / "suspension_ctrl.h").is_file():
        probe_dir = out_dir / "probe"
        probe_dir.mkdir(exist_ok=True)
        probe = probe_dir / "state_size_probe.c"
        probe.write_text('#include "suspension_ctrl.h"\nsuspension_ctrl_state_t suspension_ctrl_probe_state;\n')
        pobj = probe_dir / "state_size_probe.o"
        _run([*cc, *WARNING_FLAGS, "-mcpu=cortex-m4", "-mthumb", "-Os", "-fno-common", "-I", str(c_dir), "-c",
              str(probe), "-o", str(pobj)], probe_dir)
        state_bytes = _sizes(size, [pobj], probe_dir)[0].bss
    log.debug("arm build: flash %d B, static RAM %d B, state %d B", sum(s.flash for s in sizes),
             sum(s.ram for s in sizes), state_bytes)
    return ArmBuild(" ".join(cc), flags, tuple(objs), tuple(sizes), tuple(stack), state_bytes)
