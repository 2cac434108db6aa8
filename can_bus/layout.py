"""What the DBC says about each frame: the packaged database, the raw <-> physical conversion of a signal,
and the public frame layout table.

``suspension.dbc`` is the single source of truth for frame layout, scales and ranges.  This module loads it
strictly (:func:`load_database`), converts one signal's values with the range rule -- a value outside the
signal's ``[minimum, maximum]`` raises :class:`~suspension_core.errors.SignalRangeError`, it is never
clamped and never wrapped (:func:`physical_to_raw`, :func:`raw_to_physical`) -- and describes each frame's
data signals in the order of its frame dataclass (:func:`frame_layout`): the table a compiled engine reads,
and the one the codec's specs (:mod:`can_bus.specs`) are built on.

Examples
--------
>>> msg = load_database().get_message_by_name("ActuatorCmd")
>>> physical_to_raw("ActuatorCmd", msg.get_signal_by_name("ForceF"), 120.5)
1205
>>> lay = frame_layout(msg)
>>> [(s.field, s.signal, s.kind.name) for s in lay.signals]
[('uf', 'ForceF', 'FLOAT'), ('ur', 'ForceR', 'FLOAT'), ('mode', 'Mode', 'MODE')]
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cantools
import numpy as np

from can_bus.frames import FRAME_TYPES
from suspension_core.errors import ArtifactError, SignalRangeError

__all__ = [
    "DBC_PATH", "FORCE_LSB", "E2E_SIGNALS", "load_database",
    "format_number", "signal_limits", "raw_limits", "raw_range", "decimal_divisor", "range_text", "physical_to_raw",
    "raw_to_physical",
    "SignalKind", "field_kind", "SignalLayout", "FrameLayout", "frame_layout",
]

#: the CAN database shipped with the package
DBC_PATH = Path(__file__).resolve().parent / "suspension.dbc"

#: resolution of the force command signals ForceF / ForceR (N), equal to their DBC scale
FORCE_LSB = 0.1

#: signals owned by the E2E layer (filled by the sender, not by the caller)
E2E_SIGNALS = ("Crc", "Counter")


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


def format_number(x: float) -> str:
    """A physical value as the range errors print it (10 significant digits)."""
    return f"{x:.10g}"


def signal_limits(sig: Any) -> tuple[float, float]:
    """The physical ``[minimum, maximum]`` of the cantools signal ``sig`` (every signal of the project's DBC has both).

    Examples
    --------
    >>> signal_limits(load_database().get_message_by_name("ActuatorCmd").get_signal_by_name("ForceF"))
    (-3276.8, 3276.7)
    """
    if sig.minimum is None or sig.maximum is None:
        raise ArtifactError(f"DBC signal {sig.name}: no [minimum, maximum] range")
    return sig.minimum, sig.maximum


def raw_limits(sig: Any) -> tuple[int, int]:
    """The raw integers the cantools signal ``sig`` can hold (its bit length and signedness)."""
    if sig.is_signed:
        return -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    return 0, (1 << sig.length) - 1


def raw_range(sig: Any) -> tuple[int, int]:
    """Raw integers whose physical value lies in the signal's [minimum, maximum] (rounding-safe)."""
    lo, hi = raw_limits(sig)
    rmin = math.ceil((sig.minimum - sig.offset) / sig.scale - 1e-6)
    rmax = math.floor((sig.maximum - sig.offset) / sig.scale + 1e-6)
    return max(lo, rmin), min(hi, rmax)


def decimal_divisor(sig: Any) -> int | None:
    """``N`` when the signal's scale is a decimal 1/N (applied as ``raw / N``, correctly rounded); None for
    scale 1 and offset 0 (the raw integer is the value) or any other scale."""
    if sig.scale == 1 and sig.offset == 0:
        return None
    inv = 1.0 / sig.scale
    if abs(inv - round(inv)) < 1e-9 * inv:
        return round(inv)
    return None


def range_text(sig: Any) -> str:
    """The signal's range as the range errors print it: ``"[minimum, maximum] unit"``."""
    unit = f" {sig.unit}" if sig.unit else ""
    return f"[{format_number(sig.minimum)}, {format_number(sig.maximum)}]{unit}"


def physical_to_raw(frame: str, sig: Any, value: Any) -> int:
    """The raw integer of the physical ``value`` of the cantools signal ``sig`` of frame ``frame``, with the
    encoder's checks.

    Raises
    ------
    SignalRangeError
        naming ``<frame>.<signal>``, the value and the signal's range.
    """
    unit = f" {sig.unit}" if sig.unit else ""
    rng = range_text(sig)
    if isinstance(value, (bool, np.bool_)):
        value = int(value)
    if not isinstance(value, (int, float, np.integer, np.floating)):
        raise SignalRangeError(f"{frame}.{sig.name} = {value!r}: expected a number in {rng}")
    v = float(value)
    if not math.isfinite(v) or not sig.minimum <= v <= sig.maximum:
        raise SignalRangeError(f"{frame}.{sig.name} = {format_number(v)}{unit}: outside the signal range {rng}")
    if sig.scale == 1 and sig.offset == 0:
        if v != int(v):
            raise SignalRangeError(f"{frame}.{sig.name} = {format_number(v)}: expected an integer in {rng}")
        raw = int(v)
    else:
        raw = round((v - sig.offset) / sig.scale)
    lo, hi = raw_range(sig)
    if not lo <= raw <= hi:  # pragma: no cover - a value in [minimum, maximum] rounds into the raw range
        raise SignalRangeError(f"{frame}.{sig.name} = {format_number(v)}{unit}: raw {raw} outside [{lo}, {hi}]")
    return raw


def raw_to_physical(sig: Any, raw: int) -> float:
    """``raw * scale + offset``; a decimal scale 1/N is applied as ``raw / N`` (correctly rounded, so
    the top raw value maps exactly onto the DBC maximum and re-encodes; :func:`decimal_divisor`)."""
    if sig.scale == 1 and sig.offset == 0:
        return raw
    div = decimal_divisor(sig)
    if div is not None:
        return raw / div + sig.offset
    return raw * sig.scale + sig.offset


class SignalKind(enum.IntEnum):
    """How a raw signal integer becomes the frame dataclass's attribute (:class:`SignalLayout`)."""

    FLOAT = 0
    INT = 1
    BOOL = 2
    MODE = 3


def field_kind(f: dataclasses.Field) -> SignalKind:
    """The :class:`SignalKind` of a frame dataclass's field, from its annotation: ``CtrlMode``, ``bool``,
    ``int``, anything else a float."""
    tp = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
    return {"CtrlMode": SignalKind.MODE, "bool": SignalKind.BOOL, "int": SignalKind.INT}.get(tp, SignalKind.FLOAT)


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
    """The :class:`FrameLayout` of the cantools message ``msg`` (a frame of
    :data:`~can_bus.frames.FRAME_TYPES`; another frame has no data signals here)."""
    cls = FRAME_TYPES.get(msg.name)
    by_name = {s.name: s for s in msg.signals}
    fields = () if cls is None else [f for f in dataclasses.fields(cls) if f.metadata["signal"] in by_name]
    sigs = []
    for f in fields:
        sig = by_name[f.metadata["signal"]]
        lo, hi = raw_range(sig)
        sigs.append(SignalLayout(field=f.name, signal=sig.name, start=sig.start, length=sig.length,
                                 signed=bool(sig.is_signed), identity=bool(sig.scale == 1 and sig.offset == 0),
                                 kind=field_kind(f), lo=lo, hi=hi, div=decimal_divisor(sig), scale=float(sig.scale),
                                 offset=float(sig.offset), minimum=float(sig.minimum), maximum=float(sig.maximum),
                                 range_checked=(lo, hi) != raw_limits(sig), range_text=range_text(sig)))
    # plain little-endian integer signals, no multiplexing: pack/unpack as one little-endian integer
    simple = (not msg.is_multiplexed()
              and all(s.byte_order == "little_endian" and not s.is_float and s.multiplexer_ids is None
                      and s.start + s.length <= 8 * msg.length for s in msg.signals))
    brs = msg.dbc.attributes.get("CANFD_BRS") if msg.dbc else None
    return FrameLayout(name=msg.name, frame_id=msg.frame_id, length=msg.length, extended=bool(msg.is_extended_frame),
                       fd=bool(msg.is_fd), brs=bool(msg.is_fd) and (brs is None or int(brs.value) == 1),
                       simple=bool(simple), signals=tuple(sigs))
