"""Typed frames and their CAN encoding (physical <-> raw integers <-> :class:`can.Message`).

The DBC (``suspension.dbc``) is the single source of truth for frame layout, scales and ranges; this
module adds one frozen dataclass per frame, E2E protection on every frame (:mod:`can_bus.e2e`) and
the range rule: a value outside its signal's ``[minimum, maximum]`` raises
:class:`~suspension_core.errors.SignalRangeError` -- it is never clamped and never wrapped.

Examples
--------
>>> codec = Codec()
>>> msg = codec.encode(ActuatorCmd(uf=120.5, ur=-80.0, mode=CtrlMode.ACTIVE))
>>> hex(msg.arbitration_id), len(msg.data), msg.is_fd
('0x100', 6, True)
>>> codec.decode(msg).value
ActuatorCmd(uf=120.5, ur=-80.0, mode=<CtrlMode.ACTIVE: 1>)
>>> codec.decode_raw(msg)["ForceF"]
1205
"""

from __future__ import annotations

import copy
import dataclasses
import enum
import functools
import logging
import math
import operator
import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Generic, TypeVar

import can
import cantools
import numpy as np

from can_bus.e2e import (
    PROFILES,
    E2EMonitor,
    E2EProfile,
    E2EResult,
    E2ESender,
    E2EStatus,
    crc8,
    read_counter,
    read_crc,
)
from suspension_core.errors import ArtifactError, BusError, SignalRangeError

__all__ = [
    "DBC_PATH", "FORCE_LSB", "E2E_SIGNALS",
    "CtrlMode", "PlantSensors", "ActuatorCmd", "CtrlStatus", "PlantStatus", "Frame", "FRAME_TYPES",
    "RawFrame", "Decoded", "Codec", "CodecMessage", "load_database", "to_raw", "from_raw",
    "SignalKind", "SignalLayout", "FrameLayout", "frame_layout", "physical_to_raw",
]

log = logging.getLogger(__name__)

#: the CAN database shipped with the package
DBC_PATH = Path(__file__).resolve().parent / "suspension.dbc"

#: resolution of the force command signals ForceF / ForceR (N), equal to their DBC scale
FORCE_LSB = 0.1

#: signals owned by the E2E layer (filled by the sender, not by the caller)
E2E_SIGNALS = ("Crc", "Counter")



class CtrlMode(enum.IntEnum):
    """Controller mode (DBC value table ``CtrlModeTable``)."""

    INIT = 0
    ACTIVE = 1
    FAIL_SAFE = 2


#: CtrlMode by value (a list index instead of the enum's call)
_MODES = tuple(CtrlMode(v) for v in range(max(CtrlMode) + 1))


def _sig(name: str) -> Any:
    return dataclasses.field(metadata={"signal": name})


# The frozen dataclasses made once per frame (PlantSensors, ActuatorCmd, RawFrame, Decoded) write
# their ``__init__`` out, with the signature dataclass would generate (a test checks it): the
# generated one sets every field through ``object.__setattr__``, which costs 3-4x more than filling
# ``__dict__``; together they were a tenth of a lockstep HIL step.


@dataclass(frozen=True)
class PlantSensors:
    """Frame ``PlantSensors`` (plant -> controller, every period): the states and the road velocity.

    Attributes are SI: deflections in m, velocities in m/s; ``sample_step`` is the plant step.
    """

    FRAME: ClassVar[str] = "PlantSensors"
    susp_defl_f: float = _sig("SuspDeflF")
    susp_defl_r: float = _sig("SuspDeflR")
    body_vel_f: float = _sig("BodyVelF")
    body_vel_r: float = _sig("BodyVelR")
    tyre_defl_f: float = _sig("TyreDeflF")
    tyre_defl_r: float = _sig("TyreDeflR")
    wheel_vel_f: float = _sig("WheelVelF")
    wheel_vel_r: float = _sig("WheelVelR")
    road_vel_f: float = _sig("RoadVelF")
    sample_step: int = _sig("SampleStep")

    def __init__(self, susp_defl_f: float, susp_defl_r: float, body_vel_f: float, body_vel_r: float,
                 tyre_defl_f: float, tyre_defl_r: float, wheel_vel_f: float, wheel_vel_r: float, road_vel_f: float,
                 sample_step: int) -> None:
        # written out (see the note above PlantSensors): one frame per step on each side
        self.__dict__.update(susp_defl_f=susp_defl_f, susp_defl_r=susp_defl_r, body_vel_f=body_vel_f,
                             body_vel_r=body_vel_r, tyre_defl_f=tyre_defl_f, tyre_defl_r=tyre_defl_r,
                             wheel_vel_f=wheel_vel_f, wheel_vel_r=wheel_vel_r, road_vel_f=road_vel_f,
                             sample_step=sample_step)

    @property
    def states(self) -> tuple[float, ...]:
        """The eight states in model order (:data:`codegen.sizing.STATE_SIGNALS` names their signals)."""
        return (self.susp_defl_f, self.susp_defl_r, self.body_vel_f, self.body_vel_r,
                self.tyre_defl_f, self.tyre_defl_r, self.wheel_vel_f, self.wheel_vel_r)

    @classmethod
    def from_states(cls, x: Sequence[float], road_vel_f: float, sample_step: int) -> PlantSensors:
        """Build from a state vector in model order, the front road velocity and the plant step."""
        return cls(*cls.values_from_states(x, road_vel_f, sample_step))

    @staticmethod
    def values_from_states(x: Sequence[float], road_vel_f: float, sample_step: int) -> tuple[Any, ...]:
        """The field values (in field order) of :meth:`from_states`, without the dataclass: what
        :meth:`Codec.encode_values` takes for a sensor frame that is only encoded.

        Raises
        ------
        ValueError
            ``x`` does not have 8 entries.
        """
        if len(x) != 8:
            raise ValueError(f"state vector of length {len(x)}: expected 8")
        if type(x) is not list and isinstance(x, np.ndarray) and x.ndim == 1:
            x = x.tolist()   # Python scalars with the same values: float() of them is cheaper than of numpy's
        return (*map(float, x), float(road_vel_f), int(sample_step))


@dataclass(frozen=True)
class ActuatorCmd:
    """Frame ``ActuatorCmd`` (controller -> plant, every period): forces in N and the mode."""

    FRAME: ClassVar[str] = "ActuatorCmd"
    uf: float = _sig("ForceF")
    ur: float = _sig("ForceR")
    mode: CtrlMode = _sig("Mode")

    def __init__(self, uf: float, ur: float, mode: CtrlMode) -> None:
        # written out (see the note above PlantSensors)
        self.__dict__.update(uf=uf, ur=ur, mode=mode)


@dataclass(frozen=True)
class CtrlStatus:
    """Frame ``CtrlStatus`` (controller, every 10 periods): mode and saturating fault counters."""

    FRAME: ClassVar[str] = "CtrlStatus"
    mode: CtrlMode = _sig("Mode")
    crc_errors: int = _sig("CrcErrors")
    counter_jumps: int = _sig("CounterJumps")
    repeated_counters: int = _sig("RepeatedCounters")
    timeouts: int = _sig("Timeouts")
    out_of_range: int = _sig("OutOfRange")


@dataclass(frozen=True)
class PlantStatus:
    """Frame ``PlantStatus`` (plant, every 10 periods): step, applied delay, saturation flags."""

    FRAME: ClassVar[str] = "PlantStatus"
    step: int = _sig("Step")
    delay_us: int = _sig("DelayUs")
    sat_front: bool = _sig("SatFront")
    sat_rear: bool = _sig("SatRear")


Frame = PlantSensors | ActuatorCmd | CtrlStatus | PlantStatus
#: frame name -> dataclass
FRAME_TYPES: dict[str, type] = {c.FRAME: c for c in (ActuatorCmd, PlantSensors, CtrlStatus, PlantStatus)}

T = TypeVar("T")


@dataclass(frozen=True)
class RawFrame:
    """A frame's raw integers, as the firmware sees them (DBC signal name -> integer).

    Index it like a mapping: ``raw["ForceF"]``.
    """

    name: str
    frame_id: int
    signals: tuple[tuple[str, int], ...]

    def __init__(self, name: str, frame_id: int, signals: tuple[tuple[str, int], ...]) -> None:
        # written out (see the note above PlantSensors)
        self.__dict__.update(name=name, frame_id=frame_id, signals=signals)

    def __getitem__(self, signal: str) -> int:
        for n, v in self.signals:
            if n == signal:
                return v
        raise KeyError(f"{self.name} has no signal {signal!r}")

    def as_dict(self) -> dict[str, int]:
        """The signals as a new dict."""
        return dict(self.signals)


@dataclass(frozen=True)
class Decoded(Generic[T]):
    """A received frame: E2E verdict, raw integers and physical values.

    ``value`` (and ``raw`` for a frame of the wrong length) is None when the E2E check refused the
    frame: never use data that failed its CRC.
    """

    name: str
    frame_id: int
    timestamp: float
    e2e: E2EResult
    raw: RawFrame | None
    value: T | None

    def __init__(self, name: str, frame_id: int, timestamp: float, e2e: E2EResult, raw: RawFrame | None,
                 value: T | None) -> None:
        # written out (see the note above PlantSensors)
        self.__dict__.update(name=name, frame_id=frame_id, timestamp=timestamp, e2e=e2e, raw=raw, value=value)

    @property
    def valid(self) -> bool:
        """Whether the frame passed the E2E check."""
        return self.e2e.valid


#: the slots of :class:`can.Message` (python-can 4); CodecMessage fills them directly only if they are these
_MESSAGE_SLOTS = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "channel",
                  "dlc", "data", "is_fd", "is_rx", "bitrate_switch", "error_state_indicator")
_DIRECT_SLOTS = set(getattr(can.Message, "__slots__", ())) - {"__weakref__"} == set(_MESSAGE_SLOTS)


class CodecMessage(can.Message):
    """The :class:`can.Message` the codec builds: the same fields, cheaper to make and to copy.

    python-can's virtual bus hands every receiver a ``copy.deepcopy`` of each frame sent, and the
    generic deep copy of the payload ``bytearray`` (through ``__reduce_ex__``) is most of the cost
    of a send.  This subclass copies the fields directly (a new ``bytearray`` for the data; the
    channel deep-copied unless it is None, an int or a str), so the copy equals the one
    :meth:`can.Message.__deepcopy__` makes, field by field.  When :class:`can.Message` has the slots
    of python-can 4 (:data:`_MESSAGE_SLOTS`), the codec's frames and their copies fill the slots
    directly instead of going through ``Message.__init__`` and its keyword arguments; a test checks
    that the result equals ``can.Message(...)``.
    """

    __slots__ = ()

    @classmethod
    def frame(cls, data: bytes, arbitration_id: int, is_extended_id: bool, is_fd: bool,
              bitrate_switch: bool) -> CodecMessage:
        """``CodecMessage(data=data, arbitration_id=..., is_extended_id=..., is_fd=..., bitrate_switch=...)``."""
        if not _DIRECT_SLOTS:  # pragma: no cover - another python-can
            return cls(data=data, arbitration_id=arbitration_id, is_extended_id=is_extended_id, is_fd=is_fd,
                       bitrate_switch=bitrate_switch)
        m = _new_object(cls)
        buf = bytearray(data)
        m.timestamp = 0.0
        m.arbitration_id = arbitration_id
        m.is_extended_id = is_extended_id
        m.is_remote_frame = False
        m.is_error_frame = False
        m.channel = None
        m.is_fd = is_fd
        m.is_rx = True
        m.bitrate_switch = bitrate_switch
        m.error_state_indicator = False
        m.data = buf
        m.dlc = len(buf)
        return m

    def __deepcopy__(self, memo: dict[int, Any] | None) -> CodecMessage:
        data = self.data
        if type(data) is bytearray and (memo is None or id(data) not in memo):
            dup = bytearray(data)
            if memo is not None:
                memo[id(data)] = dup
        else:
            dup = copy.deepcopy(data, memo)
        ch = self.channel
        if not (ch is None or type(ch) is int or type(ch) is str):
            ch = copy.deepcopy(ch, memo)
        if not _DIRECT_SLOTS:  # pragma: no cover - another python-can
            return CodecMessage(timestamp=self.timestamp, arbitration_id=self.arbitration_id,
                                is_extended_id=self.is_extended_id, is_remote_frame=self.is_remote_frame,
                                is_error_frame=self.is_error_frame, channel=ch, dlc=self.dlc, data=dup,
                                is_fd=self.is_fd, is_rx=self.is_rx, bitrate_switch=self.bitrate_switch,
                                error_state_indicator=self.error_state_indicator)
        m = _new_object(CodecMessage)
        m.timestamp = self.timestamp
        m.arbitration_id = self.arbitration_id
        m.is_extended_id = self.is_extended_id
        m.is_remote_frame = self.is_remote_frame
        m.is_error_frame = self.is_error_frame
        m.channel = ch
        m.dlc = self.dlc
        m.data = dup
        m.is_fd = self.is_fd
        m.is_rx = self.is_rx
        m.bitrate_switch = self.bitrate_switch
        m.error_state_indicator = self.error_state_indicator
        return m


_new_object = object.__new__


@functools.lru_cache(maxsize=4)
def load_database(path: str | Path = DBC_PATH) -> cantools.database.can.Database:
    """Load a DBC strictly (overlapping signals, bad ranges, duplicate names refused).

    Raises
    ------
    ArtifactError
        the file is missing or refused by cantools.
    """
    try:
        db = cantools.database.load_file(str(path), strict=True)
    except (OSError, cantools.database.UnsupportedDatabaseFormatError, cantools.database.Error) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ArtifactError(f"DBC {str(path)!r}: cannot load ({first})") from None
    if not isinstance(db, cantools.database.can.Database):  # pragma: no cover
        raise ArtifactError(f"DBC {str(path)!r}: not a CAN database")
    return db


def _fmt(x: float) -> str:
    return f"{x:.10g}"


def _raw_limits(sig: Any) -> tuple[int, int]:
    if sig.is_signed:
        return -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    return 0, (1 << sig.length) - 1


def _raw_range(sig: Any) -> tuple[int, int]:
    """Raw integers whose physical value lies in the signal's [minimum, maximum] (rounding-safe)."""
    lo, hi = _raw_limits(sig)
    rmin = math.ceil((sig.minimum - sig.offset) / sig.scale - 1e-6)
    rmax = math.floor((sig.maximum - sig.offset) / sig.scale + 1e-6)
    return max(lo, rmin), min(hi, rmax)


def physical_to_raw(frame: str, sig: Any, value: Any) -> int:
    """The raw integer of the physical ``value`` of the cantools signal ``sig`` of frame ``frame``, with the
    encoder's checks.

    Raises
    ------
    SignalRangeError
        naming ``<frame>.<signal>``, the value and the signal's range.
    """
    unit = f" {sig.unit}" if sig.unit else ""
    rng = f"[{_fmt(sig.minimum)}, {_fmt(sig.maximum)}]{unit}"
    if isinstance(value, (bool, np.bool_)):
        value = int(value)
    if not isinstance(value, (int, float, np.integer, np.floating)):
        raise SignalRangeError(f"{frame}.{sig.name} = {value!r}: expected a number in {rng}")
    v = float(value)
    if not math.isfinite(v) or not sig.minimum <= v <= sig.maximum:
        raise SignalRangeError(f"{frame}.{sig.name} = {_fmt(v)}{unit}: outside the signal range {rng}")
    if sig.scale == 1 and sig.offset == 0:
        if v != int(v):
            raise SignalRangeError(f"{frame}.{sig.name} = {_fmt(v)}: expected an integer in {rng}")
        raw = int(v)
    else:
        raw = round((v - sig.offset) / sig.scale)
    lo, hi = _raw_range(sig)
    if not lo <= raw <= hi:  # pragma: no cover - a value in [minimum, maximum] rounds into the raw range
        raise SignalRangeError(f"{frame}.{sig.name} = {_fmt(v)}{unit}: raw {raw} outside [{lo}, {hi}]")
    return raw


def _raw_to_physical(sig: Any, raw: int) -> float:
    """``raw * scale + offset``; a decimal scale 1/N is applied as ``raw / N`` (correctly rounded, so
    the top raw value maps exactly onto the DBC maximum and re-encodes)."""
    if sig.scale == 1 and sig.offset == 0:
        return raw
    inv = 1.0 / sig.scale
    if abs(inv - round(inv)) < 1e-9 * inv:
        return raw / round(inv) + sig.offset
    return raw * sig.scale + sig.offset


def _fields(cls: type) -> list[dataclasses.Field]:
    return list(dataclasses.fields(cls))


_NUMBER_TYPES = (int, float, np.integer, np.floating)
_RAW_INT_TYPES = (int, np.integer)
#: field kinds of the frame dataclasses (how a raw integer becomes the attribute)
_K_FLOAT, _K_INT, _K_BOOL, _K_MODE = 0, 1, 2, 3


class _SigSpec:
    """Everything the hot path needs about one signal, computed once from the cantools signal."""

    __slots__ = ("sig", "name", "start", "length", "mask", "signed", "signbit", "lo", "hi", "minimum", "maximum",
                 "scale", "offset", "unit", "rng", "identity", "div")

    def __init__(self, sig: Any) -> None:
        self.sig = sig
        self.name = sig.name
        self.start = sig.start
        self.length = sig.length
        self.mask = (1 << sig.length) - 1
        self.signed = bool(sig.is_signed)
        self.signbit = 1 << (sig.length - 1)
        self.minimum, self.maximum, self.scale, self.offset = sig.minimum, sig.maximum, sig.scale, sig.offset
        self.unit = f" {sig.unit}" if sig.unit else ""
        self.rng = f"[{_fmt(sig.minimum)}, {_fmt(sig.maximum)}]{self.unit}"
        self.lo, self.hi = _raw_range(sig)
        self.identity = sig.scale == 1 and sig.offset == 0
        self.div: int | None = None
        if not self.identity:
            inv = 1.0 / sig.scale
            if abs(inv - round(inv)) < 1e-9 * inv:
                self.div = round(inv)

    def to_physical(self, raw: int) -> Any:
        """Same result as :func:`_raw_to_physical`."""
        if self.identity:
            return raw
        if self.div is not None:
            return raw / self.div + self.offset
        return raw * self.scale + self.offset

    def to_raw(self, frame: str, value: Any) -> int:
        """Same checks, messages and result as :func:`physical_to_raw`."""
        if isinstance(value, (bool, np.bool_)):
            value = int(value)
        if not isinstance(value, _NUMBER_TYPES):
            raise SignalRangeError(f"{frame}.{self.name} = {value!r}: expected a number in {self.rng}")
        v = float(value)
        if not math.isfinite(v) or not self.minimum <= v <= self.maximum:
            raise SignalRangeError(f"{frame}.{self.name} = {_fmt(v)}{self.unit}: outside the signal range {self.rng}")
        if self.identity:
            if v != int(v):
                raise SignalRangeError(f"{frame}.{self.name} = {_fmt(v)}: expected an integer in {self.rng}")
            raw = int(v)
        else:
            raw = round((v - self.offset) / self.scale)
        if not self.lo <= raw <= self.hi:  # pragma: no cover - a value in [minimum, maximum] rounds into range
            raise SignalRangeError(f"{frame}.{self.name} = {_fmt(v)}{self.unit}: raw {raw} outside "
                                   f"[{self.lo}, {self.hi}]")
        return raw


def _field_kind(f: dataclasses.Field) -> int:
    tp = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
    return {"CtrlMode": _K_MODE, "bool": _K_BOOL, "int": _K_INT}.get(tp, _K_FLOAT)


class _MsgSpec:
    """Per-message precomputation: signals, raw ranges, field mapping and bit layout."""

    __slots__ = ("msg", "name", "frame_id", "length", "all", "data", "data_names", "n_data", "fields", "cls",
                 "simple", "msg_kwargs", "msg_args", "names", "enc_plan", "enc_fast", "enc_values", "raw_plan",
                 "dec_plan", "check_plan", "unpack_plan", "unpack_struct", "unpack_order", "unpack_table",
                 "unpack_bits_at", "pack_struct", "pack_order", "pack_fields", "unpack_fields")

    def __init__(self, msg: Any) -> None:
        self.msg = msg
        self.name = msg.name
        self.frame_id = msg.frame_id
        self.length = msg.length
        self.all = tuple(_SigSpec(s) for s in msg.signals)
        self.data = self.all[2:]
        self.data_names = frozenset(s.name for s in self.data)
        self.n_data = len(self.data)
        by_name = {s.name: s for s in self.all}
        self.cls = FRAME_TYPES.get(msg.name)
        self.fields: tuple[tuple[str, _SigSpec, int], ...] = ()
        if self.cls is not None:
            self.fields = tuple((f.name, by_name[f.metadata["signal"]], _field_kind(f)) for f in _fields(self.cls)
                                if f.metadata["signal"] in by_name)
        # plain little-endian integer signals, no multiplexing: pack/unpack as one little-endian integer
        self.simple = (not msg.is_multiplexed()
                       and all(s.byte_order == "little_endian" and not s.is_float and s.multiplexer_ids is None
                               and s.start + s.length <= 8 * msg.length for s in msg.signals))
        brs = msg.dbc.attributes.get("CANFD_BRS") if msg.dbc else None
        self.msg_kwargs = dict(arbitration_id=msg.frame_id, is_extended_id=msg.is_extended_frame, is_fd=bool(msg.is_fd),
                               bitrate_switch=bool(msg.is_fd) and (brs is None or int(brs.value) == 1))
        self.msg_args = (self.msg_kwargs["arbitration_id"], self.msg_kwargs["is_extended_id"], self.msg_kwargs["is_fd"],
                         self.msg_kwargs["bitrate_switch"])
        # flat tuples for the hot paths (one tuple unpack per signal instead of attribute look-ups)
        self.names = tuple(s.name for s in self.all)
        index = {s.name: i for i, s in enumerate(self.all)}
        #: encode: (spec, fast float path?, fast int path?, min, max, offset, scale, lo, hi, mask, start) per
        #: field, and the fields' values of a frame in one call
        self.enc_plan = tuple((s, not s.identity, s.identity, s.minimum, s.maximum, s.offset, s.scale, s.lo, s.hi,
                               s.mask, s.start) for _fname, s, _kind in self.fields)
        names_ = [fname for fname, _s, _kind in self.fields]
        getter = operator.attrgetter(*names_) if names_ else None
        self.enc_values = getter if len(names_) > 1 else (lambda v: (getter(v),) if getter else ())
        #: pack_values: (spec, scaled?, min, max, offset, scale, lo, hi) per field (the short paths of pack_value)
        self.enc_fast = tuple((s, not s.identity, s.minimum, s.maximum, s.offset, s.scale, s.lo, s.hi)
                              for _fname, s, _kind in self.fields)
        #: encode_raw: (signal, lo, hi, mask, start) of the data signals
        self.raw_plan = tuple((s.name, s.lo, s.hi, s.mask, s.start) for s in self.data)
        #: decode: (index in the signals, spec, kind, range check?, lo, hi, identity, divisor, offset, scale)
        #: per field; the range check is skipped where [lo, hi] is the whole raw range of the signal
        self.dec_plan = tuple((index[s.name], s, kind, (s.lo, s.hi) != _raw_limits(s.sig), s.lo, s.hi, s.identity,
                               s.div, s.offset, s.scale) for _fname, s, kind in self.fields)
        self.check_plan = tuple(e for e in self.dec_plan if e[3])
        self._plan_unpack()
        self.pack_fields = self._compile_pack() if self.simple else None
        self.unpack_fields = self._compile_fields() if self.cls is not None else self._field_values_loop

    def _plan_unpack(self) -> None:
        """Struct layouts for the hot paths (payloads of plain little-endian integer signals).

        unpack: the byte-aligned 8/16/32/64-bit signals are fields of one :class:`struct.Struct`;
        the others (a few bits) must share one byte, which is a field of the struct too and indexes
        a 256-entry table of their values; ``unpack_order`` puts everything back in DBC order.  Any
        other layout unpacks with shifts of ``int.from_bytes`` (``unpack_plan``).

        pack (:meth:`pack_value`): one struct when every data field is byte-aligned (the E2E bytes
        are left 0 for the sender).
        """
        codes = {8: "b", 16: "h", 32: "i", 64: "q"}
        self.unpack_plan: tuple[tuple[int, int, int, int], ...] = tuple(
            (s.start, s.mask, s.signbit if s.signed else 0, s.mask + 1) for s in self.all)
        self.unpack_struct = self.unpack_order = self.unpack_table = None
        self.unpack_bits_at = -1
        self.pack_struct = self.pack_order = None
        if not self.simple:
            return
        aligned = [i for i, s in enumerate(self.all) if s.start % 8 == 0 and s.length in codes]
        other = [i for i in range(len(self.all)) if i not in aligned]

        def code(s: _SigSpec) -> str:
            return codes[s.length] if s.signed else codes[s.length].upper()

        # struct fields (first byte, code, what): "what" is a signal index or -1 for the shared byte
        fields = [(self.all[i].start // 8, code(self.all[i]), i) for i in aligned]
        if other:
            first = {self.all[i].start // 8 for i in other}
            last = {(self.all[i].start + self.all[i].length - 1) // 8 for i in other}
            if len(first | last) != 1:
                return
            byte = first.pop()
            fields.append((byte, "B", -1))
        fields.sort()
        fmt, pos = "<", 0
        for b, c, _i in fields:
            fmt += "x" * (b - pos) + c
            pos = b + struct.calcsize("<" + c)
        self.unpack_struct = struct.Struct(fmt + "x" * (self.length - pos))
        where = {i: k for k, (_b, _c, i) in enumerate(fields)}     # signal -> index in the unpacked tuple
        if other:
            self.unpack_bits_at = where[-1]
            shift = 8 * byte
            table = []
            for w in range(256):
                n = w << shift
                vals = []
                for start, mask, signbit, mod in (self.unpack_plan[i] for i in other):
                    v = (n >> start) & mask
                    vals.append(v - mod if v & signbit else v)
                table.append(tuple(vals))
            self.unpack_table = tuple(table)
            for j, i in enumerate(other):
                where[i] = len(fields) + j
        inverse = [where[i] for i in range(len(self.all))]
        self.unpack_order = operator.itemgetter(*inverse) if len(inverse) > 1 else (lambda v: (v[inverse[0]],))
        # packing: one struct when every field's signal is aligned (the E2E bytes are left 0)
        field_sigs = [self.all.index(s) for _f, s, _k in self.fields]
        if len(field_sigs) > 1 and all(i in aligned for i in field_sigs):
            by_start = sorted(range(len(field_sigs)), key=lambda j: self.all[field_sigs[j]].start)
            fmt, pos = "<", 0
            for j in by_start:
                s = self.all[field_sigs[j]]
                fmt += "x" * (s.start // 8 - pos) + code(s)
                pos = s.start // 8 + s.length // 8
            self.pack_struct = struct.Struct(fmt + "x" * (self.length - pos))
            self.pack_order = operator.itemgetter(*by_start)

    def _compile_pack(self) -> Callable[[Sequence[Any]], bytes]:
        """:meth:`pack_values` of a simple frame written out for its fields (no loop, no per-field tuple):
        the same short paths, formulas, fall-backs to :meth:`_SigSpec.to_raw` and payload.

        The constants are bound as default arguments (fast locals); an offset of exactly 0 is not
        subtracted (``v - 0 == v`` for every finite float, -0.0 included).
        """
        n = len(self.enc_fast)
        env: dict[str, Any] = {"_frame": self.name, "_round": round, "_float": float, "_int": int, "_bool": bool}
        body = [f"    if len(values) != {n}:", "        return _slow(values)"]
        if n:
            body.append("    " + "".join(f"v{i}, " for i in range(n)) + "= values")
        for i, (s, scaled, mn, mx, off, sc, lo, hi) in enumerate(self.enc_fast):
            env.update({f"_s{i}": s.to_raw, f"_mn{i}": mn, f"_mx{i}": mx, f"_off{i}": off, f"_sc{i}": sc,
                        f"_lo{i}": lo, f"_hi{i}": hi})
            v = f"v{i}"
            if scaled:
                num = v if (type(off) in (int, float) and off == 0) else f"({v} - _off{i})"
                body += [f"    if type({v}) is _float and _mn{i} <= {v} <= _mx{i}:",
                         f"        r{i} = _round({num} / _sc{i})",
                         f"        if not _lo{i} <= r{i} <= _hi{i}:",
                         f"            r{i} = _s{i}(_frame, {v})",
                         "    else:",
                         f"        r{i} = _s{i}(_frame, {v})"]
            else:
                body += [f"    if (type({v}) is _int or type({v}) is _bool) and _mn{i} <= {v} <= _mx{i}:",
                         f"        r{i} = _int({v})",
                         "    else:",
                         f"        r{i} = _s{i}(_frame, {v})"]
        if self.pack_struct is not None:
            order = self.pack_order(list(range(n)))
            env["_pack"] = self.pack_struct.pack
            body.append("    return _pack(" + ", ".join(f"r{j}" for j in order) + ")")
        else:
            terms = [f"((r{i} & {e[9]}) << {e[10]})" for i, e in enumerate(self.enc_plan)] or ["0"]
            body.append(f"    return ({' | '.join(terms)}).to_bytes({self.length}, 'little')")
        env["_slow"] = lambda values: self.pack_value(self.cls(*values))
        args = "".join(f", {k}={k}" for k in env)
        src = f"def pack_fields(values{args}):\n" + "\n".join(body) + "\n"
        ns: dict[str, Any] = {}
        exec(compile(src, f"<pack_fields {self.name}>", "exec"), env, ns)   # noqa: S102 - our own source
        return ns["pack_fields"]

    def pack(self, full: Mapping[str, int]) -> bytes:
        """Raw integers of every signal -> payload (as ``msg.encode(scaling=False, padding=False, strict=False)``)."""
        if not self.simple:
            return bytes(self.msg.encode(full, scaling=False, padding=False, strict=False))
        n = 0
        for s in self.all:
            n |= (full[s.name] & s.mask) << s.start
        return n.to_bytes(self.length, "little")

    def pack_value(self, value: Any) -> bytes:
        """Physical frame -> payload with Crc and Counter 0 (the checks, messages and raw integers of
        :meth:`raw_from_value`, then :meth:`pack`): :meth:`pack_values` of its field values."""
        if not self.simple:
            full: dict[str, int] = {"Crc": 0, "Counter": 0}
            full.update(self.raw_from_value(value))
            return self.pack(full)
        return self.pack_values(self.enc_values(value))

    def pack_values(self, values: Sequence[Any]) -> bytes:
        """The field values of a frame (in :attr:`fields` order) -> payload with Crc and Counter 0:
        :meth:`pack_value` of ``cls(*values)``, without the dataclass.

        Plain floats of scaled signals and plain ints/bools of unscaled ones take a short path with the
        same formula as :meth:`_SigSpec.to_raw`; anything else (numpy scalars, enums, out-of-range or
        non-finite values) goes through :meth:`_SigSpec.to_raw` itself (same errors and messages).
        """
        if not self.simple:
            return self.pack_value(self.cls(*values))
        return self.pack_fields(values)

    def _pack_values_loop(self, values: Sequence[Any]) -> bytes:
        """:meth:`pack_values` of a simple frame as a loop over the fields (the reference of :meth:`_compile_pack`)."""
        frame = self.name
        raws = []
        append = raws.append
        for v, (s, scaled, mn, mx, off, sc, lo, hi) in zip(values, self.enc_fast):
            t = type(v)
            if scaled:
                if t is float and mn <= v <= mx:
                    r = round((v - off) / sc)
                    if lo <= r <= hi:   # a value in [minimum, maximum] rounds into range
                        append(r)
                        continue
            elif (t is int or t is bool) and mn <= v <= mx:
                append(int(v))
                continue
            append(s.to_raw(frame, v))
        if self.pack_struct is not None:   # in-range raw integers fit their struct fields
            return self.pack_struct.pack(*self.pack_order(raws))
        n = 0
        for r, e in zip(raws, self.enc_plan):
            n |= (r & e[9]) << e[10]
        return n.to_bytes(self.length, "little")

    def unpack_values(self, data: bytes) -> tuple[int, ...]:
        """Payload -> raw integer of every signal, in :attr:`names` order (as ``msg.decode(scaling=False)``)."""
        if not self.simple:
            vals = self.msg.decode(data, decode_choices=False, scaling=False)
            return tuple(int(vals[s.name]) for s in self.all)
        if self.unpack_order is not None:
            vals = self.unpack_struct.unpack(data)
            if self.unpack_table is not None:
                vals += self.unpack_table[vals[self.unpack_bits_at]]
            return self.unpack_order(vals)
        n = int.from_bytes(data, "little")
        out = []
        for start, mask, signbit, mod in self.unpack_plan:
            v = (n >> start) & mask
            if v & signbit:
                v -= mod
            out.append(v)
        return tuple(out)

    def unpack(self, data: bytes) -> tuple[tuple[str, int], ...]:
        """Payload -> (signal name, raw integer) of every signal (as ``msg.decode(scaling=False)``)."""
        return tuple(zip(self.names, self.unpack_values(data)))

    def check_values(self, vals: Sequence[int]) -> None:
        """Raise :class:`SignalRangeError` (as :meth:`value_from_raw`) for a raw value outside its range."""
        for i, s, _kind, _chk, lo, hi, *_ in self.check_plan:
            r = vals[i]
            if not lo <= r <= hi:
                raise SignalRangeError(f"{self.name}.{s.name} = {_fmt(s.to_physical(r))}{s.unit} (raw {r}): outside "
                                       f"the signal range {s.rng}")

    def value_from_values(self, vals: Sequence[int]) -> Any:
        """:meth:`value_from_raw` of the raw integers ``vals`` in :attr:`names` order (same checks and result)."""
        return self.cls(*self.field_values(vals))

    def field_values(self, vals: Sequence[int]) -> list[Any]:
        """The field values (in :attr:`fields` order) of :meth:`value_from_values`, without the dataclass."""
        return self.unpack_fields(vals)

    def _compile_fields(self) -> Callable[[Sequence[int]], list[Any]]:
        """:meth:`field_values` written out for the frame's fields (no loop, no per-field tuple): the same
        range checks, error, formulas and values as :meth:`_field_values_loop`."""
        env: dict[str, Any] = {"_float": float, "_bool": bool, "_modes": _MODES, "_n_modes": len(_MODES),
                               "_mode": CtrlMode, "_error": self._range_error}
        body = []
        for j, (i, s, kind, chk, lo, hi, ident, div, off, sc) in enumerate(self.dec_plan):
            env.update({f"_s{j}": s, f"_lo{j}": lo, f"_hi{j}": hi, f"_div{j}": div, f"_off{j}": off, f"_sc{j}": sc})
            body.append(f"    r{j} = vals[{int(i)}]")
            if chk:
                body += [f"    if not _lo{j} <= r{j} <= _hi{j}:", f"        raise _error(_s{j}, r{j})"]
            if kind == _K_FLOAT:   # float(s.to_physical(r))
                expr = (f"r{j}" if ident else f"r{j} / _div{j} + _off{j}" if div is not None
                        else f"r{j} * _sc{j} + _off{j}")
                body.append(f"    a{j} = _float({expr})")
            elif kind == _K_INT:
                body.append(f"    a{j} = r{j}")
            elif kind == _K_MODE:
                body.append(f"    a{j} = _modes[r{j}] if 0 <= r{j} < _n_modes else _mode(r{j})")
            else:
                body.append(f"    a{j} = _bool(r{j})")
        body.append("    return [" + ", ".join(f"a{j}" for j in range(len(self.dec_plan))) + "]")
        args = "".join(f", {k}={k}" for k in env)
        src = f"def unpack_fields(vals{args}):\n" + "\n".join(body) + "\n"
        ns: dict[str, Any] = {}
        exec(compile(src, f"<unpack_fields {self.name}>", "exec"), env, ns)   # noqa: S102 - our own source
        return ns["unpack_fields"]

    def _range_error(self, s: _SigSpec, r: int) -> SignalRangeError:
        return SignalRangeError(f"{self.name}.{s.name} = {_fmt(s.to_physical(r))}{s.unit} (raw {r}): outside "
                                f"the signal range {s.rng}")

    def _field_values_loop(self, vals: Sequence[int]) -> list[Any]:
        """:meth:`field_values` as a loop over the fields (the reference of :meth:`_compile_fields`)."""
        args = []
        append = args.append
        for i, s, kind, chk, lo, hi, ident, div, off, sc in self.dec_plan:
            r = vals[i]
            if chk and not lo <= r <= hi:
                raise SignalRangeError(f"{self.name}.{s.name} = {_fmt(s.to_physical(r))}{s.unit} (raw {r}): outside "
                                       f"the signal range {s.rng}")
            if kind == _K_FLOAT:   # float(s.to_physical(r))
                append(float(r if ident else (r / div + off if div is not None else r * sc + off)))
            elif kind == _K_INT:
                append(r)
            elif kind == _K_MODE:
                append(_MODES[r] if 0 <= r < len(_MODES) else CtrlMode(r))
            else:
                append(bool(r))
        return args

    def value_from_raw(self, raw: Mapping[str, int]) -> Any:
        """Same checks, messages and result as :func:`from_raw`."""
        name = self.name
        args = []
        for _fname, s, kind in self.fields:
            r = int(raw[s.name])
            if not s.lo <= r <= s.hi:
                raise SignalRangeError(f"{name}.{s.name} = {_fmt(s.to_physical(r))}{s.unit} (raw {r}): outside the "
                                       f"signal range {s.rng}")
            if kind == _K_FLOAT:
                args.append(float(s.to_physical(r)))
            elif kind == _K_INT:
                args.append(r)
            elif kind == _K_MODE:
                args.append(CtrlMode(r))
            else:
                args.append(bool(r))
        return self.cls(*args)

    def raw_from_value(self, value: Any) -> dict[str, int]:
        """Same checks, messages and result as :func:`to_raw`."""
        frame = value.FRAME
        return {s.name: s.to_raw(frame, getattr(value, fname)) for fname, s, _kind in self.fields}


#: id(message) -> (message, spec); the message is kept so that its id cannot be reused
_SPECS: dict[int, tuple[Any, _MsgSpec]] = {}


def _spec(msg: Any) -> _MsgSpec:
    hit = _SPECS.get(id(msg))
    if hit is not None and hit[0] is msg:
        return hit[1]
    sp = _MsgSpec(msg)
    _SPECS[id(msg)] = (msg, sp)
    return sp


class SignalKind(enum.IntEnum):
    """How a raw signal integer becomes the frame dataclass's attribute (:class:`SignalLayout`)."""

    FLOAT = _K_FLOAT
    INT = _K_INT
    BOOL = _K_BOOL
    MODE = _K_MODE


@dataclass(frozen=True)
class SignalLayout:
    """One data signal of a frame, as the frame dataclass's field sees it (:func:`frame_layout`)."""

    field: str              # the dataclass attribute
    signal: str             # the DBC signal
    start: int
    length: int
    signed: bool
    identity: bool          # scale 1 and offset 0: the raw integer is the value
    kind: SignalKind
    lo: int                 # raw integers whose value lies in [minimum, maximum]
    hi: int
    div: int | None         # a decimal scale 1/div, applied as raw / div (correctly rounded)
    scale: float
    offset: float
    minimum: float
    maximum: float
    range_checked: bool     # [lo, hi] is narrower than what the raw integer can hold
    range_text: str         # "[minimum, maximum] unit", as the codec's errors print it


@dataclass(frozen=True)
class FrameLayout:
    """The bit layout of a DBC frame's data signals in the order of its frame dataclass (E2E signals
    excluded): the public table a compiled engine reads instead of the codec's internals."""

    name: str
    frame_id: int
    length: int
    extended: bool
    fd: bool
    brs: bool
    simple: bool            # plain little-endian integer signals only
    signals: tuple[SignalLayout, ...]


def frame_layout(msg: Any) -> FrameLayout:
    """The :class:`FrameLayout` of the cantools message ``msg`` (a frame of :data:`FRAME_TYPES`)."""
    sp = _spec(msg)
    _aid, ext, fd, brs = sp.msg_args
    sigs = tuple(SignalLayout(field=f, signal=s.name, start=s.start, length=s.length, signed=s.signed,
                              identity=bool(s.identity), kind=SignalKind(kind), lo=s.lo, hi=s.hi, div=s.div,
                              scale=float(s.scale), offset=float(s.offset), minimum=float(s.minimum),
                              maximum=float(s.maximum), range_checked=(s.lo, s.hi) != _raw_limits(s.sig),
                              range_text=s.rng)
                 for f, s, kind in sp.fields)
    return FrameLayout(name=sp.name, frame_id=sp.frame_id, length=sp.length, extended=bool(ext), fd=bool(fd),
                       brs=bool(brs), simple=bool(sp.simple), signals=sigs)


def to_raw(value: Frame, db: cantools.database.can.Database | None = None) -> dict[str, int]:
    """Physical frame -> raw integers of its data signals (E2E signals excluded).

    Raises
    ------
    SignalRangeError
        naming the signal, the value and the range.
    """
    db = db or load_database()
    msg = db.get_message_by_name(value.FRAME)
    sp = _spec(msg)
    if sp.cls is not type(value) or len(sp.fields) != len(dataclasses.fields(value)):
        out = {}
        for f in _fields(type(value)):
            name = f.metadata["signal"]
            out[name] = physical_to_raw(value.FRAME, msg.get_signal_by_name(name), getattr(value, f.name))
        return out
    return sp.raw_from_value(value)


def from_raw(name: str, raw: Mapping[str, int], db: cantools.database.can.Database | None = None) -> Frame:
    """Raw integers -> physical frame dataclass.

    Raises
    ------
    SignalRangeError
        a raw value lies outside its signal's range (e.g. an undefined mode).
    """
    db = db or load_database()
    msg = db.get_message_by_name(name)
    cls = FRAME_TYPES[name]
    sp = _spec(msg)
    if sp.cls is cls and len(sp.fields) == len(dataclasses.fields(cls)):
        return sp.value_from_raw(raw)
    kwargs: dict[str, Any] = {}
    for f in _fields(cls):
        sname = f.metadata["signal"]
        sig = msg.get_signal_by_name(sname)
        r = int(raw[sname])
        phys = _raw_to_physical(sig, r)
        rlo, rhi = _raw_range(sig)
        if not rlo <= r <= rhi:
            unit = f" {sig.unit}" if sig.unit else ""
            raise SignalRangeError(f"{name}.{sname} = {_fmt(phys)}{unit} (raw {r}): outside the signal range "
                                   f"[{_fmt(sig.minimum)}, {_fmt(sig.maximum)}]{unit}")
        tp = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
        if tp == "CtrlMode":
            kwargs[f.name] = CtrlMode(r)
        elif tp == "bool":
            kwargs[f.name] = bool(r)
        elif tp == "int":
            kwargs[f.name] = r
        else:
            kwargs[f.name] = float(phys)
    return cls(**kwargs)


class Codec:
    """Encode and decode the frames of one DBC, with E2E protection.

    Parameters
    ----------
    dbc : path, optional
        the database (default: the packaged ``suspension.dbc``).
    profiles : mapping, optional
        E2E profiles by frame name (default :data:`can_bus.e2e.PROFILES`); must match the DBC.

    Notes
    -----
    One :class:`~can_bus.e2e.E2ESender` per frame lives in the codec, so each node (controller,
    plant) should own one codec for the frames it sends.
    """

    def __init__(self, dbc: str | Path = DBC_PATH, profiles: Mapping[str, E2EProfile] | None = None) -> None:
        self.db = load_database(dbc)
        self.profiles = dict(PROFILES if profiles is None else profiles)
        self._check_database()
        self._senders = {n: E2ESender(p) for n, p in self.profiles.items()}
        self._by_id = {m.frame_id: m for m in self.db.messages}
        self._specs = {m.name: _spec(m) for m in self.db.messages}
        #: frame id -> (message, spec, name, extended?) for the receive path
        self._rx = {m.frame_id: (m, self._specs[m.name], m.name, bool(m.is_extended_frame)) for m in self.db.messages}

    def _check_database(self) -> None:
        for m in self.db.messages:
            p = self.profiles.get(m.name)
            if p is None:
                raise ArtifactError(f"DBC frame {m.name}: no E2E profile (every frame is protected)")
            if (p.frame_id, p.length) != (m.frame_id, m.length):
                raise ArtifactError(f"DBC frame {m.name}: id/length 0x{m.frame_id:X}/{m.length} differ from "
                                    f"the E2E profile 0x{p.frame_id:X}/{p.length}")
            attr = m.dbc.attributes.get("E2EDataIDs") if m.dbc else None
            if attr is not None and attr.value:
                ids = tuple(int(t, 0) for t in str(attr.value).split(","))
                if ids != p.data_ids:
                    raise ArtifactError(f"DBC frame {m.name}: E2EDataIDs {attr.value!r} differ from the E2E profile")
            names = [s.name for s in m.signals]
            if names[:2] != list(E2E_SIGNALS) or m.get_signal_by_name("Crc").start != 0 \
                    or m.get_signal_by_name("Counter").start != 8 or m.get_signal_by_name("Counter").length != 4:
                raise ArtifactError(f"DBC frame {m.name}: Crc must be bits 0-7 and Counter bits 8-11")
            for s in m.signals:
                lo, hi = _raw_limits(s)
                if not (lo * s.scale + s.offset <= s.minimum + 1e-12 * abs(s.minimum)
                        and s.maximum <= hi * s.scale + s.offset + 1e-12 * abs(s.maximum)):
                    raise ArtifactError(f"DBC {m.name}.{s.name}: range [{s.minimum}, {s.maximum}] exceeds its "
                                        f"{s.length}-bit raw range")
            cls = FRAME_TYPES.get(m.name)
            if cls is None or {f.metadata["signal"] for f in _fields(cls)} != set(names[2:]):
                raise ArtifactError(f"DBC frame {m.name}: signals {names[2:]} do not match the codec dataclass")

    def sender(self, name: str) -> E2ESender:
        """The E2E sender (counter state) of frame ``name``."""
        return self._senders[name]

    def encode_raw(self, name: str, raw: Mapping[str, int], counter: int | None = None) -> can.Message:
        """Raw integers (E2E signals excluded) -> protected :class:`can.Message`.

        Raises
        ------
        SignalRangeError
            a raw value does not fit its signal or lies outside its range.
        """
        sp = self._specs.get(name)
        if sp is None:
            self.db.get_message_by_name(name)  # raises for an unknown frame
            sp = _spec(self.db.get_message_by_name(name))  # pragma: no cover
        full: dict[str, int] = {"Crc": 0, "Counter": 0}
        n = 0
        for sname, lo, hi, mask, start in sp.raw_plan:
            if sname not in raw:
                raise SignalRangeError(f"{name}.{sname}: missing raw value")
            r = raw[sname]
            if type(r) is not int and (isinstance(r, bool) or not isinstance(r, _RAW_INT_TYPES)):
                raise SignalRangeError(f"{name}.{sname} = {r!r}: expected a raw integer")
            if not lo <= r <= hi:
                raise SignalRangeError(f"{name}.{sname} = raw {int(r)}: outside the signal range [{lo}, {hi}] raw")
            r = int(r)
            full[sname] = r
            n |= (r & mask) << start
        if len(raw) != sp.n_data:
            extra = set(raw) - sp.data_names
            if extra:
                raise SignalRangeError(f"{name}: unknown signal {sorted(extra)[0]!r}")
        payload = n.to_bytes(sp.length, "little") if sp.simple else sp.pack(full)
        return self._message(sp, payload, counter)

    def _message(self, sp: _MsgSpec, payload: bytes, counter: int | None) -> can.Message:
        return CodecMessage.frame(self._senders[sp.name].protect(payload, counter), *sp.msg_args)

    def encode(self, value: Frame, counter: int | None = None) -> can.Message:
        """Physical frame -> protected :class:`can.Message` (counter advanced, CRC filled).

        Raises
        ------
        SignalRangeError
            naming the signal, the value and the range (never clamped, never wrapped).
        """
        sp = self._specs.get(value.FRAME)
        if sp is None or sp.cls is not type(value):
            return self.encode_raw(value.FRAME, to_raw(value, self.db), counter)
        # pack_value yields in-range ints for exactly the data signals: encode_raw's checks cannot fail
        return self._message(sp, sp.pack_value(value), counter)

    def encode_values(self, name: str, values: Sequence[Any], counter: int | None = None) -> can.Message:
        """:meth:`encode` of ``FRAME_TYPES[name](*values)`` without building the dataclass: the same
        message, counter, checks and errors, for a frame that is only encoded (the plant's sensor frame
        every step: ``encode_values("PlantSensors", PlantSensors.values_from_states(x, v, k))``).

        Raises
        ------
        SignalRangeError
            naming the signal, the value and the range (never clamped, never wrapped).
        """
        sp = self._specs.get(name)
        if sp is None or sp.cls is None or not sp.simple or len(values) != len(sp.fields):
            self.db.get_message_by_name(name)   # raises for an unknown frame
            return self.encode(FRAME_TYPES[name](*values), counter)
        return self._message(sp, sp.pack_values(values), counter)

    def _lookup(self, message: can.Message) -> Any:
        if message.is_error_frame or message.is_remote_frame:
            raise BusError(f"frame 0x{message.arbitration_id:X}: error/remote frame, not decodable")
        m = self._by_id.get(message.arbitration_id)
        if m is None or bool(message.is_extended_id) != bool(m.is_extended_frame):
            known = ", ".join(f"0x{k:X}" for k in sorted(self._by_id))
            raise BusError(f"frame 0x{message.arbitration_id:X}: not in the DBC (known: {known})")
        return m

    def _check_e2e(self, m: Any, data: bytes, now: float, monitor: E2EMonitor | None,
                   name: str | None = None) -> E2EResult:
        name = m.name if name is None else name
        p = self.profiles[name]
        if monitor is not None:
            mp = monitor.profile
            if mp is not p and mp != p:
                raise ValueError(f"monitor of {mp.name} used on frame {name}")
            return monitor.check(data, now)
        if len(data) != p.length:
            return E2EResult(E2EStatus.WRONG_CRC, -1, 0, -1, -1)
        exp, rec = crc8(data, p), read_crc(data)
        return E2EResult(E2EStatus.OK if exp == rec else E2EStatus.WRONG_CRC, read_counter(data), 0, rec, exp)

    def signal_names(self, name: str) -> tuple[str, ...]:
        """Signal names of frame ``name`` in DBC order (the order of :meth:`decode_ints`' integers)."""
        sp = self._specs.get(name)
        if sp is None:
            sp = _spec(self.db.get_message_by_name(name))  # raises for an unknown frame
        return sp.names

    def decode_raw(self, message: can.Message) -> RawFrame:
        """:class:`can.Message` -> raw integers of every signal (E2E signals included), E2E unchecked.

        Use :meth:`decode` (its ``raw`` attribute) for raw integers checked by an E2E monitor.

        Raises
        ------
        BusError
            unknown identifier or wrong length.
        """
        m = self._lookup(message)
        data = bytes(message.data)
        if len(data) != m.length:
            raise BusError(f"frame {m.name}: {len(data)} bytes, expected {m.length}")
        return RawFrame(m.name, m.frame_id, self._specs[m.name].unpack(data))

    def decode(self, message: can.Message, monitor: E2EMonitor | None = None,
               now: float | None = None) -> Decoded[Any]:
        """:class:`can.Message` -> E2E verdict, raw integers and physical values.

        Parameters
        ----------
        message : can.Message
        monitor : E2EMonitor, optional
            the receiver's monitor of this frame (counter sequence, timeout, counts); without one only
            the CRC is checked (status OK or WRONG_CRC).
        now : float, optional
            reception time; default ``message.timestamp``.

        Raises
        ------
        BusError
            the identifier is not in the DBC.
        SignalRangeError
            a frame that passed E2E carries a raw value outside its signal's range.
        """
        m, sp, t, res, vals = self._decode_parts(message, monitor, now)
        raw = None if vals is None else RawFrame(m.name, m.frame_id, tuple(zip(sp.names, vals)))
        value = sp.value_from_values(vals) if (res.valid and vals is not None) else None
        return Decoded(m.name, m.frame_id, t, res, raw, value)

    def decode_values(self, message: can.Message, monitor: E2EMonitor | None = None,
                      now: float | None = None) -> list[Any] | None:
        """:meth:`decode` for a receiver that wants the physical values alone: ``decode(...).value`` as
        the list of its fields' values (dataclass field order), None for a frame the E2E check refused
        (or of the wrong length), without the :class:`Decoded`, :class:`RawFrame` and frame objects.

        The same checks, monitor update, logging and errors as :meth:`decode`.
        """
        # _decode_parts, with the monitor's verdict instead of its E2EResult
        m, sp, name, data, t = self._frame_parts(message, now)
        if monitor is not None and monitor.profile is self.profiles[name]:
            status = monitor.verdict(data, t)[0]
        else:
            status = self._check_e2e(m, data, t, monitor, name).status
        vals = sp.unpack_values(data) if len(data) == sp.length else None
        if not status.valid:
            log.debug("%s: E2E %s", name, status.value)
            return None
        return None if vals is None else sp.unpack_fields(vals)

    def decode_ints(self, message: can.Message, monitor: E2EMonitor | None = None,
                    now: float | None = None) -> tuple[E2EResult, tuple[int, ...] | None]:
        """:meth:`decode` without the physical values: the E2E verdict and the raw integers.

        The same checks, monitor update and errors as :meth:`decode` (a frame that passed E2E with a
        raw value outside its signal's range raises :class:`SignalRangeError`), for a receiver that
        works on raw integers (the firmware).

        Returns
        -------
        (E2EResult, tuple of int or None)
            the integers of every signal in :meth:`signal_names` order (E2E signals included), None
            for a frame of the wrong length.
        """
        _m, sp, _t, res, vals = self._decode_parts(message, monitor, now)
        if res.valid and vals is not None:
            sp.check_values(vals)
        return res, vals

    def _frame_parts(self, message: can.Message, now: float | None) -> tuple[Any, _MsgSpec, str, bytes, float]:
        """The DBC message, spec and name of a received frame, its payload and reception time (BusError
        for an error/remote frame or an identifier not in the DBC)."""
        hit = None if (message.is_error_frame or message.is_remote_frame) else self._rx.get(message.arbitration_id)
        if hit is None or bool(message.is_extended_id) != hit[3]:
            self._lookup(message)   # raises the BusError
        m, sp, name, _ext = hit
        return m, sp, name, bytes(message.data), float(message.timestamp if now is None else now)

    def _decode_parts(self, message: can.Message, monitor: E2EMonitor | None,
                      now: float | None) -> tuple[Any, _MsgSpec, float, E2EResult, tuple[int, ...] | None]:
        m, sp, name, data, t = self._frame_parts(message, now)
        if monitor is not None and monitor.profile is self.profiles[name]:
            res = monitor.check(data, t)                   # _check_e2e, the usual case
        else:
            res = self._check_e2e(m, data, t, monitor, name)
        vals = sp.unpack_values(data) if len(data) == sp.length else None
        if not res.valid:
            log.debug("%s: E2E %s", name, res.status.value)
        return m, sp, t, res, vals
