"""The generated C firmware loop (``suspension_fw.c``), loaded with ctypes behind :class:`FirmwareLoop`'s interface.

:class:`CFirmwareLoop` wraps ``suspension_fw_init/reset/tick/status`` of ``libsuspension_ctrl.so``
(built by :func:`firmware_model.c_core.render_and_build`): ``tick(now, frames) -> [can.Message]``
takes and returns the same frames as :meth:`firmware_model.loop.FirmwareLoop.tick` (the C takes no
time; ``now`` only stamps the frames sent), and :attr:`CFirmwareLoop.status` is the same
:class:`~firmware_model.loop.LoopStatus`.  So the replica and the C loop can be driven with one
frame sequence and compared byte for byte (``tests/test_c_firmware_loop.py``, :mod:`firmware_model.fuzz`).

Received frames are copied into ``suspension_fw_frame_t`` (identifier, flags, at most 64 data bytes;
a longer payload keeps its length, capped at 255, so the C refuses it exactly as the replica does).

Examples
--------
>>> import tempfile, numpy as np
>>> from can_bus.codec import Codec
>>> from can_bus.frames import PlantSensors
>>> from codegen.fixedpoint import design_fixed_point
>>> d = design_fixed_point(np.full((2, 8), 1000.0), ["x"] * 8, Ts=1e-3, preview_delay=0.224,
...                        umax=1500.0, preview=False)
>>> with tempfile.TemporaryDirectory() as tmp:
...     fw, plant = CFirmwareLoop.build(d, tmp), Codec()
...     out = fw.tick(0.0, [plant.encode(PlantSensors.from_states([1e-3] + [0.0] * 7, 0.0, 0))])
...     [m.arbitration_id for m in out], fw.mode.name, plant.decode(out[0]).value.uf
([256], 'ACTIVE', 1.0)
"""

from __future__ import annotations

import ctypes
import logging
import struct
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import can

from can_bus.codec import Codec
from can_bus.frames import CodecMessage, CtrlMode
from codegen.fixedpoint import FixedPointDesign
from codegen.loop_rules import LoopRules
from codegen.schedule import ScheduledDesign
from firmware_model.c_core import render_and_build, state_struct
from firmware_model.loop import FaultReason, LoopStatus
from firmware_model.replica import ReplicaState

__all__ = [
    "FAULT_CODES",
    "FLAG_BRS",
    "FLAG_ERROR",
    "FLAG_EXTENDED",
    "FLAG_FD",
    "FLAG_REMOTE",
    "MAX_DATA",
    "CFirmwareLoop",
    "CFrame",
    "CStatus",
]

log = logging.getLogger(__name__)

#: payload bytes of ``suspension_fw_frame_t`` (SUSPENSION_FW_MAX_DATA)
MAX_DATA = 64
#: SUSPENSION_FW_FLAG_*
FLAG_EXTENDED, FLAG_REMOTE, FLAG_ERROR, FLAG_FD, FLAG_BRS = 0x01, 0x02, 0x04, 0x08, 0x10
#: SUSPENSION_FW_FAULT_* -> :class:`~firmware_model.loop.FaultReason` (None: no fault yet)
FAULT_CODES: dict[int, str | None] = {0: None, 1: FaultReason.TIMEOUT, 2: FaultReason.E2E,
                                      3: FaultReason.OUT_OF_RANGE}
_STATUS_FIELDS = ("ticks", "mode", "crc_errors", "counter_jumps", "repeated_counters", "wrong_sequence",
                  "lost_frames", "timeouts", "out_of_range", "bad_frames", "foreign_frames", "fail_safe_entries",
                  "recoveries", "good_run", "last_fault")


class CFrame(ctypes.Structure):
    """``suspension_fw_frame_t``."""

    _fields_ = [("id", ctypes.c_uint32), ("flags", ctypes.c_uint8), ("len", ctypes.c_uint8),
                ("data", ctypes.c_uint8 * MAX_DATA)]


class CStatus(ctypes.Structure):
    """``suspension_fw_status_t`` (the fields of :class:`~firmware_model.loop.LoopStatus`)."""

    _fields_ = [(name, ctypes.c_uint32) for name in _STATUS_FIELDS]


#: one CFrame as bytes: id, flags, len, 64 data bytes (zero-padded), 2 bytes of tail padding
_PACK = struct.Struct("<IBB64s2x")
_DATA_OFFSET = CFrame.data.offset
_SIZE = _PACK.size
_frame = CodecMessage.frame
if _PACK.size != ctypes.sizeof(CFrame) or _DATA_OFFSET != 6:  # pragma: no cover - an exotic ABI
    raise ImportError(f"suspension_fw_frame_t layout: {ctypes.sizeof(CFrame)} bytes, data at {_DATA_OFFSET}")


class CFirmwareLoop:
    """``suspension_fw_*`` of a compiled shared library, with :class:`~firmware_model.loop.FirmwareLoop`'s interface.

    Parameters
    ----------
    design : FixedPointDesign or ScheduledDesign
        the design the library was rendered from (``Ts``, the controller state layout): a fixed-gain one, or a
        speed schedule's (the loop around ``suspension_sched_step``, run at each sample's ``VehicleSpeed``).
    library : path or ctypes.CDLL
        the host library of the design's generated C with the firmware loop (``libsuspension_ctrl.so``:
        :func:`firmware_model.firmware.firmware_library`).
    rules : LoopRules, optional
        the rules it was rendered with (informative; default the constants).
    codec : Codec, optional
        the DBC the library was rendered for (default :class:`~can_bus.codec.Codec`): the frame
        identifiers a node serving this loop waits for (the C itself never uses it).
    """

    def __init__(self, design: FixedPointDesign | ScheduledDesign, library: str | Path | ctypes.CDLL,
                 rules: LoopRules | None = None, codec: Codec | None = None) -> None:
        self.design = design
        self.codec = codec if codec is not None else Codec()
        self.Ts = float(design.Ts)
        self.rules = rules if rules is not None else LoopRules()
        self.lib = library if isinstance(library, ctypes.CDLL) else ctypes.CDLL(str(library))
        lib = self.lib
        lib.suspension_fw_state_size.restype = ctypes.c_uint32
        lib.suspension_fw_state_size.argtypes = []
        size = int(lib.suspension_fw_state_size())
        self._state = (ctypes.c_uint64 * ((size + 7) // 8))()   # 8-byte aligned, caller-owned
        self._ref = ctypes.byref(self._state)
        lib.suspension_fw_init.restype = None
        lib.suspension_fw_init.argtypes = [ctypes.c_void_p]
        lib.suspension_fw_reset.restype = None
        lib.suspension_fw_reset.argtypes = [ctypes.c_void_p]
        lib.suspension_fw_tick.restype = ctypes.c_uint8
        lib.suspension_fw_tick.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_uint32, ctypes.c_void_p]
        lib.suspension_fw_status.restype = None
        lib.suspension_fw_status.argtypes = [ctypes.c_void_p, ctypes.POINTER(CStatus)]
        lib.suspension_fw_mode.restype = ctypes.c_uint8
        lib.suspension_fw_mode.argtypes = [ctypes.c_void_p]
        self.State = state_struct(design.n_eta)
        lib.suspension_fw_ctrl_state.restype = ctypes.POINTER(self.State)
        lib.suspension_fw_ctrl_state.argtypes = [ctypes.c_void_p]
        lib.suspension_fw_e2e_crc.restype = ctypes.c_uint8
        lib.suspension_fw_e2e_crc.argtypes = [ctypes.c_char_p, ctypes.c_uint8, ctypes.c_uint8]
        self._tick_fn = lib.suspension_fw_tick
        # the per-tick call: a function object of its own (``lib[name]`` makes a new one) without argtypes,
        # called with prepared pointers (no per-call argument conversion; the count is a small int)
        self._tick_raw = lib["suspension_fw_tick"]
        self._tick_raw.restype = ctypes.c_uint8
        self._p_state = ctypes.c_void_p(ctypes.addressof(self._state))
        self._tx = (CFrame * 2)()
        self._tx_addr = ctypes.addressof(self._tx)
        self._p_tx = ctypes.c_void_p(self._tx_addr)
        self._rx_cap = 0
        self._rx: Any = None
        self._grow(16)
        self._status = CStatus()
        self._ctrl = lib.suspension_fw_ctrl_state(self._ref).contents
        lib.suspension_fw_init(self._ref)

    @classmethod
    def build(cls, design: FixedPointDesign, out_dir: str | Path, rules: LoopRules | None = None,
              codec: Codec | None = None, **kwargs: Any) -> CFirmwareLoop:
        """Render, compile (:func:`~firmware_model.c_core.render_and_build`, ``kwargs`` passed on) and load a
        fixed-gain design's loop (a schedule's: :func:`firmware_model.firmware.firmware_loop`)."""
        return cls(design, render_and_build(design, out_dir, rules=rules, **kwargs), rules, codec=codec)

    def _grow(self, n: int) -> None:
        cap = max(n, 2 * self._rx_cap)
        self._rx = (CFrame * cap)()
        self._rx_cap = cap
        self._p_rx = ctypes.c_void_p(ctypes.addressof(self._rx))

    # -- state ---------------------------------------------------------------------------------
    def power_on(self) -> None:
        """``suspension_fw_init``: as :meth:`reset`, and the E2E sender counters restart at 0."""
        self.lib.suspension_fw_init(self._ref)

    def reset(self) -> None:
        """``suspension_fw_reset``: :meth:`FirmwareLoop.reset <firmware_model.loop.FirmwareLoop.reset>`."""
        self.lib.suspension_fw_reset(self._ref)

    @property
    def state_address(self) -> int:
        """Address of the loop's state (``suspension_fw_state_t``, caller-owned), for a driver in C that calls
        ``suspension_fw_tick`` itself (:mod:`hil.fastlock`)."""
        return ctypes.addressof(self._state)

    @property
    def mode(self) -> CtrlMode:
        """``suspension_fw_mode``."""
        return CtrlMode(self.lib.suspension_fw_mode(self._ref))

    @property
    def state(self) -> ReplicaState:
        """The controller step's state inside the loop, as a :class:`~firmware_model.replica.ReplicaState`."""
        c = self._ctrl
        eta = tuple(c.eta) if self.design.n_eta else ()
        return ReplicaState(eta, (int(c.force[0]), int(c.force[1])), CtrlMode(c.mode))

    @property
    def ticks(self) -> int:
        """Ticks run since init/reset."""
        return self.status.ticks

    @property
    def status(self) -> LoopStatus:
        """``suspension_fw_status`` as a :class:`~firmware_model.loop.LoopStatus`."""
        s = self._status
        self.lib.suspension_fw_status(self._ref, ctypes.byref(s))
        kw: dict[str, Any] = {name: int(getattr(s, name)) for name in _STATUS_FIELDS}
        kw["mode"] = CtrlMode(kw["mode"])
        kw["last_fault"] = FAULT_CODES[kw["last_fault"]]
        return LoopStatus(**kw)

    def e2e_crc(self, data: bytes, data_id: int) -> int:
        """``suspension_fw_e2e_crc``: CRC-8H2F of ``data[1:]`` followed by ``data_id``."""
        return int(self.lib.suspension_fw_e2e_crc(bytes(data), len(data), data_id))

    # -- one period ----------------------------------------------------------------------------
    def tick(self, now: float, frames: Iterable[can.Message] = ()) -> list[can.Message]:
        """Run one control period (``suspension_fw_tick``); see :meth:`FirmwareLoop.tick
        <firmware_model.loop.FirmwareLoop.tick>`.

        Returns
        -------
        list of can.Message
            ``ActuatorCmd``, followed on every ``status_period_ticks``-th tick by ``CtrlStatus``,
            stamped ``now``.
        """
        if type(frames) is not list:
            frames = list(frames)
        n = len(frames)
        if n > self._rx_cap:
            self._grow(n)
        rx = self._rx
        pack_into = _PACK.pack_into
        pos = 0
        for m in frames:   # straight into the receive array: no joined buffer, no memmove
            data = m.data
            if type(data) is not bytearray and type(data) is not bytes:
                data = bytes(data)
            flags = ((FLAG_EXTENDED if m.is_extended_id else 0) | (FLAG_REMOTE if m.is_remote_frame else 0)
                     | (FLAG_ERROR if m.is_error_frame else 0) | (FLAG_FD if m.is_fd else 0)
                     | (FLAG_BRS if m.bitrate_switch else 0))   # the SUSPENSION_FW_FLAG_* bits
            # the 64s field takes the first MAX_DATA bytes, zero-padded; the length keeps up to 255
            pack_into(rx, pos, m.arbitration_id, flags, min(len(data), 255), data)
            pos += _SIZE
        k = self._tick_raw(self._p_state, self._p_rx, n, self._p_tx)
        out: list[can.Message] = []
        tx = self._tx
        for i in range(k):
            fid, flags, length, data = _PACK.unpack_from(tx, i * _SIZE)
            data = data[:length] if length <= MAX_DATA else ctypes.string_at(self._tx_addr + i * _SIZE + _DATA_OFFSET,
                                                                            length)
            m = _frame(data, fid, bool(flags & FLAG_EXTENDED), bool(flags & FLAG_FD), bool(flags & FLAG_BRS))
            m.timestamp = now
            out.append(m)
        return out
