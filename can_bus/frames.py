"""Typed CAN frames: one frozen dataclass per DBC frame, the raw and decoded views of a received frame,
and the :class:`can.Message` the codec builds.

The frames' fields name their DBC signals (``dataclasses.field(metadata={"signal": ...})``); the DBC
(:mod:`can_bus.layout`) says how each is laid out, :mod:`can_bus.codec` encodes and decodes them.

Examples
--------
>>> ActuatorCmd(uf=120.5, ur=-80.0, mode=CtrlMode.ACTIVE)
ActuatorCmd(uf=120.5, ur=-80.0, mode=<CtrlMode.ACTIVE: 1>)
>>> FRAME_TYPES["PlantStatus"].FRAME
'PlantStatus'
"""

from __future__ import annotations

import copy
import dataclasses
import enum
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Generic, TypeVar

import can
import numpy as np

from can_bus.e2e import E2EResult

__all__ = ["CtrlMode", "PlantSensors", "ActuatorCmd", "CtrlStatus", "PlantStatus", "Frame", "FRAME_TYPES",
           "RawFrame", "Decoded", "CodecMessage"]


class CtrlMode(enum.IntEnum):
    """Controller mode (DBC value table ``CtrlModeTable``)."""

    INIT = 0
    ACTIVE = 1
    FAIL_SAFE = 2


def _sig(name: str) -> Any:
    return dataclasses.field(metadata={"signal": name})


# The frozen dataclasses made once per frame (PlantSensors, ActuatorCmd, RawFrame, Decoded) write
# their ``__init__`` out, with the signature dataclass would generate (a test checks it): the
# generated one sets every field through ``object.__setattr__``, which costs 3-4x more than filling
# ``__dict__``; together they were a tenth of a lockstep HIL step.


@dataclass(frozen=True)
class PlantSensors:
    """Frame ``PlantSensors`` (plant -> controller, every period): the states, the road velocity and the
    vehicle speed.

    Attributes are SI (deflections in m, velocities in m/s) except ``vehicle_speed_kmh``, the vehicle
    speed in km/h as the ESC/ABS reports it (DBC ``VehicleSpeed``, 0.01 km/h); ``sample_step`` is the
    plant step.  ``vehicle_speed_kmh`` defaults to 0 (a sender that does not know the speed).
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
    vehicle_speed_kmh: float = dataclasses.field(default=0.0, metadata={"signal": "VehicleSpeed"})

    def __init__(self, susp_defl_f: float, susp_defl_r: float, body_vel_f: float, body_vel_r: float,
                 tyre_defl_f: float, tyre_defl_r: float, wheel_vel_f: float, wheel_vel_r: float, road_vel_f: float,
                 sample_step: int, vehicle_speed_kmh: float = 0.0) -> None:
        # written out (see the note above PlantSensors): one frame per step on each side
        self.__dict__.update(susp_defl_f=susp_defl_f, susp_defl_r=susp_defl_r, body_vel_f=body_vel_f,
                             body_vel_r=body_vel_r, tyre_defl_f=tyre_defl_f, tyre_defl_r=tyre_defl_r,
                             wheel_vel_f=wheel_vel_f, wheel_vel_r=wheel_vel_r, road_vel_f=road_vel_f,
                             sample_step=sample_step, vehicle_speed_kmh=vehicle_speed_kmh)

    @property
    def states(self) -> tuple[float, ...]:
        """The eight states in model order (:data:`codegen.sizing.STATE_SIGNALS` names their signals)."""
        return (self.susp_defl_f, self.susp_defl_r, self.body_vel_f, self.body_vel_r,
                self.tyre_defl_f, self.tyre_defl_r, self.wheel_vel_f, self.wheel_vel_r)

    @classmethod
    def from_states(cls, x: Sequence[float], road_vel_f: float, sample_step: int,
                    vehicle_speed_kmh: float = 0.0) -> PlantSensors:
        """Build from a state vector in model order, the front road velocity, the plant step and the vehicle
        speed (km/h)."""
        return cls(*cls.values_from_states(x, road_vel_f, sample_step, vehicle_speed_kmh))

    @staticmethod
    def values_from_states(x: Sequence[float], road_vel_f: float, sample_step: int,
                           vehicle_speed_kmh: float = 0.0) -> tuple[Any, ...]:
        """The field values (in field order) of :meth:`from_states`, without the dataclass: what
        :meth:`can_bus.codec.Codec.encode_values` takes for a sensor frame that is only encoded.

        Raises
        ------
        ValueError
            ``x`` does not have 8 entries.
        """
        if len(x) != 8:
            raise ValueError(f"state vector of length {len(x)}: expected 8")
        if type(x) is not list and isinstance(x, np.ndarray) and x.ndim == 1:
            x = x.tolist()   # Python scalars with the same values: float() of them is cheaper than of numpy's
        return (*map(float, x), float(road_vel_f), int(sample_step), float(vehicle_speed_kmh))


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
