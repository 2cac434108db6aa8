"""The compiled C controller step, loaded with ctypes behind the same interface as
:class:`~firmware_model.replica.Replica`.

:class:`CCore` wraps ``libsuspension_ctrl.so`` (built by :func:`codegen.build.build_host`) so that the
same driver code -- the agreement tests, :class:`~firmware_model.loop.FirmwareLoop`, a lockstep HIL --
can run the C and the replica side by side: ``init()``, ``step(inputs)``, ``fail_safe()``, and the
state struct as :class:`~firmware_model.replica.ReplicaState`.

Examples
--------
>>> import tempfile, numpy as np
>>> from codegen.fixedpoint import design_fixed_point
>>> d = design_fixed_point(np.full((2, 8), 1000.0), ["x"] * 8, Ts=1e-3, preview_delay=0.224,
...                        umax=1500.0, preview=False)
>>> with tempfile.TemporaryDirectory() as tmp:
...     core = CCore.build(d, tmp)
...     core.step([1_000_000, 0, 0, 0, 0, 0, 0, 0, 0])
(<CtrlMode.ACTIVE: 1>, (10, 10))
"""

from __future__ import annotations

import ctypes
import logging
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from can_bus.frames import CtrlMode
from codegen.fixedpoint import FixedPointDesign
from codegen.schedule import ScheduledDesign
from firmware_model.replica import ReplicaState

__all__ = ["CCore", "state_struct", "rendered_sources", "render_and_build", "cached_host_library", "cached_library"]

log = logging.getLogger(__name__)


def state_struct(n_eta: int) -> type[ctypes.Structure]:
    """The ctypes mirror of ``suspension_ctrl_state_t`` for a design with ``n_eta`` filter states."""
    fields = ([("eta", ctypes.c_int32 * n_eta)] if n_eta else []) + \
        [("force", ctypes.c_int16 * 2), ("mode", ctypes.c_uint8)]
    return type(f"SuspensionCtrlState{n_eta}", (ctypes.Structure,), {"_fields_": fields})


def render_and_build(design: FixedPointDesign | ScheduledDesign, out_dir: str | Path,
                     patch: Callable[[Mapping[str, str]], Mapping[str, str]] | None = None,
                     extra_sources: Mapping[str, str] | None = None, rules: Any = None,
                     extra_flags: Sequence[str] = ()) -> Path:
    """Render the C of ``design`` (a fixed-gain or a speed schedule's design, :func:`rendered_sources`) into
    ``out_dir/c`` and build the host shared library.

    Parameters
    ----------
    patch : callable, optional
        maps the rendered files (name -> text) to the files actually written (tests use it to change
        one generated constant).
    extra_sources : mapping, optional
        additional C files (name -> text) compiled into the same library (e.g. a test harness).
    rules : LoopRules, optional
        thresholds of the firmware loop (:func:`codegen.render.render_all`; default the constants).
    extra_flags : sequence of str
        more compiler flags (e.g. ``-fsanitize=undefined`` for a fuzz run).

    Returns
    -------
    Path
        ``libsuspension_ctrl.so``.
    """
    from codegen.build import build_host

    files = rendered_sources(design, rules)
    if patch is not None:
        files = dict(patch(files))
    files.update(extra_sources or {})
    out = Path(out_dir)
    c_dir = out / "c"
    c_dir.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        (c_dir / name).write_text(text, encoding="utf-8")
    lib = build_host(c_dir, out / "host", extra_flags=tuple(extra_flags)).shared_library
    if lib is None:  # pragma: no cover - build_host(shared=True) always links one
        raise RuntimeError("build_host returned no shared library")
    return lib


def rendered_sources(design: FixedPointDesign | ScheduledDesign, rules: Any = None) -> dict[str, str]:
    """The generated C of ``design`` (file name -> text): :func:`codegen.render.render_all` of a fixed-gain design,
    :func:`codegen.render_schedule.render_schedule` of a speed schedule's; both with the firmware loop
    (``rules`` its thresholds)."""
    if isinstance(design, ScheduledDesign):
        from codegen.render_schedule import render_schedule

        return dict(render_schedule(design, rules=rules))
    from codegen.render import render_all

    return dict(render_all(design, rules=rules))


def cached_host_library(kind: str, files: Mapping[str, str], build: Callable[[Path], Path],
                        extra_flags: Sequence[str] = ()) -> Path:
    """The host shared library built from the rendered C ``files`` (name -> text) into the per-user build cache
    (:mod:`codegen.cache`, entries of ``kind``): ``build(folder)`` builds it the first time and returns the
    library; it is keyed on the sources, the host flags (``extra_flags`` too), the compiler and its version.

    Returns
    -------
    Path
        the shared library inside the cache.
    """
    from codegen.build import HOST_FLAGS, host_cflags, host_compiler
    from codegen.cache import cached_build, compiler_version

    inputs = [x for name in sorted(files) for x in (name, files[name])]
    cc = host_compiler()
    inputs += ["flags", *HOST_FLAGS, *extra_flags, *host_cflags(), "cc", *cc, compiler_version(cc)]
    names: list[str] = []

    def run(d: Path) -> None:
        names.append(str(build(d).relative_to(d)))

    folder = cached_build(kind, inputs, run)
    if names:
        return folder / names[0]
    libs = sorted((folder / "host").glob("*.so"))
    if len(libs) != 1:   # pragma: no cover - a cache folder someone edited
        raise RuntimeError(f"build cache {folder}: expected one shared library in host/, found {len(libs)}")
    return libs[0]


def cached_library(design: FixedPointDesign | ScheduledDesign, rules: Any = None,
                   extra_flags: Sequence[str] = ()) -> Path:
    """:func:`render_and_build` into the per-user build cache (:func:`cached_host_library`): the host library
    of ``design``'s generated C, built once per distinct rendered source, flags and compiler.

    Returns
    -------
    Path
        ``libsuspension_ctrl.so`` inside the cache.
    """
    return cached_host_library("fw" if isinstance(design, FixedPointDesign) else "sched",
                               rendered_sources(design, rules),
                               lambda d: render_and_build(design, d, rules=rules, extra_flags=extra_flags),
                               extra_flags)


class CCore:
    """``suspension_ctrl_*`` of a compiled shared library, with the replica's interface.

    Parameters
    ----------
    library : path or ctypes.CDLL
        ``libsuspension_ctrl.so`` of this design.
    design : FixedPointDesign
        the design it was rendered from (for the state layout).
    """

    def __init__(self, library: str | Path | ctypes.CDLL, design: FixedPointDesign) -> None:
        self.design = design
        self.lib = library if isinstance(library, ctypes.CDLL) else ctypes.CDLL(str(library))
        self.n_eta = design.n_eta
        self.State = state_struct(self.n_eta)
        lib = self.lib
        p_state = ctypes.POINTER(self.State)
        lib.suspension_ctrl_init.restype = None
        lib.suspension_ctrl_init.argtypes = [p_state]
        lib.suspension_ctrl_step.restype = ctypes.c_uint8
        lib.suspension_ctrl_step.argtypes = [p_state, ctypes.POINTER(ctypes.c_int32), ctypes.POINTER(ctypes.c_int16)]
        lib.suspension_ctrl_fail_safe.restype = ctypes.c_uint8
        lib.suspension_ctrl_fail_safe.argtypes = [p_state, ctypes.POINTER(ctypes.c_int16)]
        lib.suspension_ctrl_round_shift.restype = ctypes.c_int64
        lib.suspension_ctrl_round_shift.argtypes = [ctypes.c_int64, ctypes.c_uint]
        self.struct = self.State()
        self._ref = ctypes.byref(self.struct)
        self._in = (ctypes.c_int32 * design.n_in)()
        self._out = (ctypes.c_int16 * 2)()
        self.init()

    @classmethod
    def build(cls, design: FixedPointDesign, out_dir: str | Path, **kwargs) -> CCore:
        """Render, compile (:func:`render_and_build`) and load the C of ``design``."""
        return cls(render_and_build(design, out_dir, **kwargs), design)

    @property
    def eta(self) -> tuple[int, ...]:
        return tuple(self.struct.eta) if self.n_eta else ()

    @property
    def force(self) -> tuple[int, int]:
        return (int(self.struct.force[0]), int(self.struct.force[1]))

    @property
    def mode(self) -> CtrlMode:
        return CtrlMode(self.struct.mode)

    @property
    def state(self) -> ReplicaState:
        """The C struct as a :class:`~firmware_model.replica.ReplicaState`."""
        return ReplicaState(self.eta, self.force, self.mode)

    def load_state(self, state: ReplicaState) -> None:
        """Write the C struct."""
        if self.n_eta:
            self.struct.eta[:] = [int(v) for v in state.eta]
        self.struct.force[:] = [int(v) for v in state.force]
        self.struct.mode = int(state.mode)

    def init(self) -> None:
        """``suspension_ctrl_init``."""
        self.lib.suspension_ctrl_init(self._ref)

    def step(self, inputs: Sequence[int]) -> tuple[CtrlMode, tuple[int, int]]:
        """``suspension_ctrl_step``; returns ``(mode, (ForceF, ForceR))``."""
        self._in[:] = inputs   # type: ignore[call-overload]  # ctypes takes any sequence; typeshed wants a list
        mode = self.lib.suspension_ctrl_step(self._ref, self._in, self._out)
        return CtrlMode(mode), (self._out[0], self._out[1])

    def fail_safe(self) -> tuple[CtrlMode, tuple[int, int]]:
        """``suspension_ctrl_fail_safe``; returns ``(mode, (ForceF, ForceR))``."""
        mode = self.lib.suspension_ctrl_fail_safe(self._ref, self._out)
        return CtrlMode(mode), (self._out[0], self._out[1])

    def round_shift(self, acc: int, shift: int) -> int:
        """``suspension_ctrl_round_shift``."""
        return int(self.lib.suspension_ctrl_round_shift(acc, shift))
