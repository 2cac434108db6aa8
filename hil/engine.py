"""The compiled engine's shared library (``hil/csrc/lockstep.c`` with cantools' pack/unpack C of the DBC for
node ``Plant``, :func:`codegen.render.cantools_sources`): its sources and flags, the build
(:func:`build_library`, cached per sources, flags and compiler), the loader with typed functions
(:func:`load_library`), the C structures it exchanges (public: the lockstep engine, :mod:`hil.fastlock`, and
the firmware process, :mod:`hil.fastnode`, both use them) and its C formatters for ``signals.csv``.

It sits below both users, so neither imports the other for the library (no module cycle in :mod:`hil`).
"""

from __future__ import annotations

import ctypes
import os
import subprocess
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from suspension_core.errors import ToolchainError

__all__ = ["SOURCE", "CFLAGS", "CAN_NODE", "LS_ERR_BUS", "NSIG", "NLAYOUT", "MAXDATA", "CConv", "CMsg", "CConfig",
           "CResult", "CServe", "CServeResult", "build_library", "load_library", "engine_fields", "format_g17",
           "write_signals_csv_c"]

#: the C source of the engine
SOURCE: Path = Path(__file__).resolve().parent / "csrc" / "lockstep.c"
#: gcc flags of the engine's shared library (part of its cache key)
CFLAGS: tuple[str, ...] = ("-O2", "-shared", "-fPIC", "-std=c99", "-Wall", "-Wextra", "-Werror")
#: the DBC node the engine is (the plant emulator): cantools packs the frames it sends, unpacks those it receives
CAN_NODE = "Plant"
#: C structure sizes: signals per frame, layout strings of the CAN log, largest frame payload
NSIG, NLAYOUT, MAXDATA = 16, 5, 64
#: ``ls_run`` / ``ls_serve``: a SocketCAN read or write failed or timed out (``err_rc`` = -errno)
LS_ERR_BUS = -6


c_i32, c_i64, c_u8, c_u32, c_d, c_vp = (ctypes.c_int32, ctypes.c_int64, ctypes.c_uint8, ctypes.c_uint32,
                                        ctypes.c_double, ctypes.c_void_p)


class CConv(ctypes.Structure):
    """``ls_conv_t``: the codec's physical <-> raw rule of one data signal (``identity``: scale 1, offset 0;
    ``div``: a decimal scale 1/div, decoded as raw / div + offset)."""

    _fields_ = [("identity", c_i32), ("pad", c_i32), ("div", c_i64), ("scale", c_d), ("offset", c_d)]


class CMsg(ctypes.Structure):
    """``ls_msg_t``: a frame as the engine's set-up takes it (the C checks ``id``, ``len`` and the extended
    flag against the cantools code it was built with); ``conv`` in the codec dataclass's order."""

    _fields_ = [("id", c_u32), ("len", c_i32), ("flags", c_i32), ("nsig", c_i32), ("data_ids", c_u8 * 16),
                ("conv", CConv * NSIG)]


class CConfig(ctypes.Structure):
    _fields_ = [("n", c_i64), ("Ts", c_d), ("controlled", c_i32), ("status_period", c_i32),
                ("delay_random", c_i32), ("max_delta_counter", c_i32), ("crc_poly", c_i32), ("crc_init", c_i32),
                ("crc_xor", c_i32), ("faults", c_i32),
                ("plant", c_vp), ("io", c_vp), ("sample", c_vp), ("command", c_vp), ("advance", c_vp),
                ("tau", c_vp), ("arrival", c_vp), ("speed_kmh", c_vp),
                ("fw", c_vp), ("tick", c_vp), ("reset", c_vp), ("status", c_vp), ("restart_status", c_vp),
                ("status_words", c_i32), ("restart_cap", c_i32),
                ("sensors", CMsg), ("pstatus", CMsg), ("cmd", CMsg), ("cstatus", CMsg),
                ("babble_id", c_u32), ("babble_len", c_i32), ("babble_flags", c_i32), ("oor_sig", c_i32),
                ("oor_raw", c_i64),
                ("sensor_fate", c_vp), ("crc_byte", c_vp), ("crc_mask", c_vp), ("status_sent", c_vp),
                ("cmd_lost", c_vp), ("restart", c_vp), ("babble_n", c_vp), ("cmd_budget", c_vp),
                ("ft_cmd", c_d), ("ft_cstatus", c_d),
                ("rows", c_vp), ("cmd_fate", c_vp),
                ("log_on", c_i32), ("pad0", c_i32), ("log_buf", c_vp), ("log_cap", c_i64), ("log_step_max", c_i64),
                ("lay_pre", ctypes.c_char_p * NLAYOUT), ("lay_suf", ctypes.c_char_p * NLAYOUT),
                ("can_fd", c_i32), ("pad1", c_i32)]


class CResult(ctypes.Structure):
    _fields_ = [(name, c_i64) for name in (
        "k", "log_len", "frames_logged", "restarts", "bad_cmd", "foreign", "cmd_lost", "starved_cmd",
        "starved_ctrl_status", "mon_received", "mon_valid", "mon_crc_errors", "mon_counter_jumps", "mon_lost_frames",
        "mon_repeated", "have_ctrl_status", "first_pending", "first_kind", "first_len", "err_step", "err_kind",
        "err_sig", "err_rc", "err_len")] + \
        [(name, c_d) for name in ("first_t", "started", "err_value", "fw_s", "total_s")] + \
        [(name, c_u8 * MAXDATA) for name in ("first_data", "ctrl_status", "err_data")]


_lib: ctypes.CDLL | None = None


def build_library() -> Path:
    """Compile ``hil/csrc/lockstep.c`` with cantools' ``suspension_can.c`` for node :data:`CAN_NODE`
    (:func:`codegen.render.cantools_sources`), once per sources, flags and compiler
    (:func:`codegen.cache.cached_build`).

    Returns
    -------
    Path
        ``liblockstep.so`` in the per-user build cache.

    Raises
    ------
    ToolchainError
        no gcc, or gcc refused the source (its first error line).
    """
    from codegen.build import host_cflags, host_compiler
    from codegen.cache import cached_build, compiler_version
    from codegen.render import CAN_SOURCE_NAME, cantools_sources

    sources = {"lockstep.c": SOURCE.read_text(encoding="utf-8"), **cantools_sources(node_name=CAN_NODE)}
    inputs = [part for name in sorted(sources) for part in (name, sources[name])]
    cc = host_compiler()
    flags = (*CFLAGS, *host_cflags())
    inputs += ["flags", *flags, "cc", *cc, compiler_version(cc)]

    def build(d: Path) -> None:
        for name, text in sources.items():
            (d / name).write_text(text, encoding="utf-8")
        proc = subprocess.run([*cc, *flags, "lockstep.c", CAN_SOURCE_NAME, "-o", str(d / "liblockstep.so"), "-lm"],
                              cwd=d, stdin=subprocess.DEVNULL, capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            lines = [ln for ln in (proc.stderr or proc.stdout).splitlines() if ln.strip()]
            first = next((ln for ln in lines if "error" in ln), lines[0] if lines else f"exit status {proc.returncode}")
            raise ToolchainError(f"{Path(cc[0]).name} failed on lockstep.c / {CAN_SOURCE_NAME}: {first.strip()}")

    return cached_build("lockstep", inputs, build) / "liblockstep.so"


def load_library() -> ctypes.CDLL:
    """The engine's shared library (built on first use, :func:`build_library`), its functions typed."""
    global _lib
    if _lib is not None:
        return _lib
    lib = ctypes.CDLL(str(build_library()))
    lib.ls_sizes.restype = ctypes.c_int
    lib.ls_sizes.argtypes = [c_vp]
    sizes = (c_i64 * 4)()
    lib.ls_sizes(sizes)
    want = (ctypes.sizeof(CConfig), ctypes.sizeof(CResult), ctypes.sizeof(CMsg), 6 + MAXDATA + 2)
    if tuple(sizes) != want:   # pragma: no cover - the source and this module disagree
        raise ToolchainError(f"lockstep.c structure sizes {tuple(sizes)}, expected {want}")
    lib.ls_new.restype = c_vp
    lib.ls_new.argtypes = [ctypes.POINTER(CConfig)]
    lib.ls_free.restype = None
    lib.ls_free.argtypes = [c_vp]
    lib.ls_run.restype = c_i64
    lib.ls_run.argtypes = [c_vp, c_i64]
    lib.ls_result.restype = None
    lib.ls_result.argtypes = [c_vp, ctypes.POINTER(CResult)]
    lib.ls_log_taken.restype = None
    lib.ls_log_taken.argtypes = [c_vp]
    lib.ls_fields.restype = ctypes.c_char_p
    lib.ls_fields.argtypes = [ctypes.c_int]
    lib.ls_format_g17.restype = None
    lib.ls_format_g17.argtypes = [c_vp, c_i64, c_vp]
    lib.ls_write_csv.restype = ctypes.c_int
    lib.ls_write_csv.argtypes = [ctypes.c_char_p, c_vp, c_i64, c_i32, c_vp]
    lib.ls_can_prepare.restype = ctypes.c_int
    lib.ls_can_prepare.argtypes = [ctypes.c_int, ctypes.c_int]
    lib.ls_serve.restype = c_i64
    lib.ls_serve.argtypes = [c_vp, c_vp, c_i64]
    lib.ls_serve_sizes.restype = ctypes.c_int
    lib.ls_serve_sizes.argtypes = [c_vp]
    ssizes = (c_i64 * 2)()
    lib.ls_serve_sizes(ssizes)
    if tuple(ssizes) != (ctypes.sizeof(CServe), ctypes.sizeof(CServeResult)):   # pragma: no cover
        raise ToolchainError(f"lockstep.c serve structure sizes {tuple(ssizes)}, expected "
                             f"{(ctypes.sizeof(CServe), ctypes.sizeof(CServeResult))}")
    _lib = lib
    return lib


class CServe(ctypes.Structure):
    _fields_ = [("fd", ctypes.c_int32), ("pad", ctypes.c_int32), ("sensors_id", ctypes.c_uint32),
                ("sensors_flags", ctypes.c_uint32), ("fw", ctypes.c_void_p), ("tick", ctypes.c_void_p)]


class CServeResult(ctypes.Structure):
    _fields_ = [(name, ctypes.c_int64) for name in ("served", "frames_in", "frames_out", "dropped", "err_rc")]


def engine_fields(kind: int) -> tuple[str, ...]:
    """The cantools field names (``susp_defl_f``, ...) of the data signals the engine's C fills or reads for
    frame kind ``kind`` (``LS_K_*`` of ``lockstep.c``: 0 PlantStatus, 1 PlantSensors, 3 CtrlStatus,
    4 ActuatorCmd), in the order it takes their values."""
    text = load_library().ls_fields(kind).decode("ascii")
    return tuple(text.split(",")) if text else ()


def format_g17(values: np.ndarray) -> list[str]:
    """``"%.17g" % v`` of each value, by the engine's CSV formatter (for tests)."""
    v = np.ascontiguousarray(values, dtype=float).reshape(-1)
    out = ctypes.create_string_buffer(32 * max(1, v.size))
    load_library().ls_format_g17(v.ctypes.data, v.size, out)
    raw = out.raw
    return [raw[32 * i:32 * i + 32].split(b"\0", 1)[0].decode("ascii") for i in range(v.size)]


def write_signals_csv_c(path: Path, data: np.ndarray, columns: Sequence[str], int_columns: Sequence[str]) -> None:
    """Atomic ``signals.csv`` of ``data`` (one column per name of ``columns``; ``int_columns`` printed as
    integers), byte for byte :func:`hil.outputs.write_signals_csv`'s, by the engine's C formatter (about 10x
    faster; the runner uses it with the compiled plant, :func:`hil.fastlock.run_compiled` always)."""
    data = np.ascontiguousarray(data, dtype=float)
    if data.ndim != 2 or data.shape[1] != len(columns):
        raise ValueError(f"signals of shape {data.shape} for {len(columns)} columns")
    lib = load_library()
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", encoding="utf-8", newline="\n") as f:
        f.write(",".join(columns) + "\n")
    is_int = np.array([c in int_columns for c in columns], dtype=np.uint8)
    if data.shape[0] and lib.ls_write_csv(os.fsencode(tmp), data.ctypes.data, data.shape[0], data.shape[1],
                                          is_int.ctypes.data) != 0:
        raise OSError(f"cannot write {tmp}")
    fd = os.open(tmp, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)
