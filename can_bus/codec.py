"""Typed frames <-> raw integers <-> :class:`can.Message`, with E2E protection: :class:`Codec`.

The DBC (``suspension.dbc``, :mod:`can_bus.layout`) is the single source of truth for frame layout, scales
and ranges; this module encodes and decodes the frame dataclasses of :mod:`can_bus.frames` with E2E
protection on every frame (:mod:`can_bus.e2e`) and the range rule: a value outside its signal's
``[minimum, maximum]`` raises :class:`~suspension_core.errors.SignalRangeError` -- it is never clamped and
never wrapped.  The hot paths run on the precomputed specs of :mod:`can_bus.specs`.

Examples
--------
>>> from can_bus.frames import ActuatorCmd, CtrlMode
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

import dataclasses
import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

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
from can_bus.frames import FRAME_TYPES, CodecMessage, CtrlMode, Decoded, Frame, RawFrame
from can_bus.layout import (
    DBC_PATH,
    E2E_SIGNALS,
    SignalKind,
    field_kind,
    format_number,
    load_database,
    physical_to_raw,
    raw_limits,
    raw_range,
    raw_to_physical,
    signal_limits,
)
from can_bus.specs import MsgSpec, message_spec
from suspension_core.errors import ArtifactError, BusError, SignalRangeError

__all__ = ["Codec", "to_raw", "from_raw"]

log = logging.getLogger(__name__)

#: what encode_raw takes for a raw integer (bool refused)
_RAW_INT_TYPES = (int, np.integer)


def _fields(cls: type) -> list[dataclasses.Field]:
    return list(dataclasses.fields(cls))


def to_raw(value: Frame, db: cantools.database.can.Database | None = None) -> dict[str, int]:
    """Physical frame -> raw integers of its data signals (E2E signals excluded).

    Raises
    ------
    SignalRangeError
        naming the signal, the value and the range.
    """
    db = db or load_database()
    msg = db.get_message_by_name(value.FRAME)
    sp = message_spec(msg)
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
    sp = message_spec(msg)
    if sp.cls is cls and len(sp.fields) == len(dataclasses.fields(cls)):
        return sp.value_from_raw(raw)
    kwargs: dict[str, Any] = {}
    for f in _fields(cls):
        sname = f.metadata["signal"]
        sig = msg.get_signal_by_name(sname)
        r = int(raw[sname])
        phys = raw_to_physical(sig, r)
        rlo, rhi = raw_range(sig)
        if not rlo <= r <= rhi:
            unit = f" {sig.unit}" if sig.unit else ""
            smin, smax = signal_limits(sig)
            raise SignalRangeError(f"{name}.{sname} = {format_number(phys)}{unit} (raw {r}): outside the signal range "
                                   f"[{format_number(smin)}, {format_number(smax)}]{unit}")
        kind = field_kind(f)
        if kind is SignalKind.MODE:
            kwargs[f.name] = CtrlMode(r)
        elif kind is SignalKind.BOOL:
            kwargs[f.name] = bool(r)
        elif kind is SignalKind.INT:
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
        self._specs = {m.name: message_spec(m) for m in self.db.messages}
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
                lo, hi = raw_limits(s)
                smin, smax = signal_limits(s)
                if not (lo * s.scale + s.offset <= smin + 1e-12 * abs(smin)
                        and smax <= hi * s.scale + s.offset + 1e-12 * abs(smax)):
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
            sp = message_spec(self.db.get_message_by_name(name))  # pragma: no cover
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

    def _message(self, sp: MsgSpec, payload: bytes, counter: int | None) -> can.Message:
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
            sp = message_spec(self.db.get_message_by_name(name))  # raises for an unknown frame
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

    def _frame_parts(self, message: can.Message, now: float | None) -> tuple[Any, MsgSpec, str, bytes, float]:
        """The DBC message, spec and name of a received frame, its payload and reception time (BusError
        for an error/remote frame or an identifier not in the DBC)."""
        hit = None if (message.is_error_frame or message.is_remote_frame) else self._rx.get(message.arbitration_id)
        if hit is None or bool(message.is_extended_id) != hit[3]:
            self._lookup(message)   # raises the BusError
            raise BusError(f"frame 0x{message.arbitration_id:X}: not decodable")   # not reached
        m, sp, name, _ext = hit
        return m, sp, name, bytes(message.data), float(message.timestamp if now is None else now)

    def _decode_parts(self, message: can.Message, monitor: E2EMonitor | None,
                      now: float | None) -> tuple[Any, MsgSpec, float, E2EResult, tuple[int, ...] | None]:
        m, sp, name, data, t = self._frame_parts(message, now)
        if monitor is not None and monitor.profile is self.profiles[name]:
            res = monitor.check(data, t)                   # _check_e2e, the usual case
        else:
            res = self._check_e2e(m, data, t, monitor, name)
        vals = sp.unpack_values(data) if len(data) == sp.length else None
        if not res.valid:
            log.debug("%s: E2E %s", name, res.status.value)
        return m, sp, t, res, vals
