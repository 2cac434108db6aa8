"""End-to-end protection: AUTOSAR E2E profile 2 (4-bit alive counter + CRC-8H2F).

Layout of every frame in ``suspension.dbc``::

    byte 0        CRC-8H2F over bytes 1 .. n-1, then one byte DataIDList[counter]
    byte 1 [3:0]  alive counter, +1 modulo 16 per transmission
    byte 1 [7:4]  free for data (covered by the CRC)

The CRC is table-driven (:data:`CRC8_TABLE`, 256 entries built at import from :data:`CRC8_POLY`;
one lookup per byte), about 20x faster than the bit-wise loop of ``crccheck.crc.Crc8Autosar`` behind
:func:`cantools.autosar.end_to_end.compute_profile2_crc`.  The parameters are explicit constants for
the C side, and the tests check the table against both libraries on random payloads (and the check
value of ``b"123456789"``, ``0xDF``).

The sender side is :class:`E2ESender` (fills counter and CRC); the receiver side is
:class:`E2EMonitor`, which classifies every frame (:class:`E2EStatus`), counts CRC errors, counter
jumps, repeated counters and timeouts, and exposes them as an immutable :class:`E2ECounters`.

Examples
--------
>>> tx = E2ESender(PROFILES["ActuatorCmd"])
>>> rx = E2EMonitor(PROFILES["ActuatorCmd"], timeout_s=0.005)
>>> frame = tx.protect(bytes(6))
>>> rx.check(frame, now=0.0).status
<E2EStatus.INITIAL: 'initial'>
>>> rx.check(tx.protect(bytes(6)), now=0.001).status
<E2EStatus.OK: 'ok'>
"""

from __future__ import annotations

import enum
import functools
import logging
from dataclasses import dataclass

from suspension_core.errors import ConfigError

__all__ = [
    "CRC8_POLY", "CRC8_INIT", "CRC8_XOR_OUT", "CRC8_REFLECT", "CRC8_CHECK",
    "COUNTER_MODULO", "CRC_BYTE", "COUNTER_BYTE",
    "E2EProfile", "PROFILES", "E2EStatus", "E2EResult", "E2ECounters",
    "E2ESender", "E2EMonitor", "CRC8_TABLE", "crc8", "crc8h2f", "read_counter", "read_crc",
]

log = logging.getLogger(__name__)

#: CRC-8H2F (AUTOSAR "CRC8H2F", used by E2E profile 2): generator polynomial x^8+x^5+x^3+x^2+x+1
CRC8_POLY = 0x2F
#: initial register value
CRC8_INIT = 0xFF
#: final XOR value
CRC8_XOR_OUT = 0xFF
#: neither input nor output is bit-reflected
CRC8_REFLECT = False
#: CRC of the ASCII bytes ``123456789`` (standard check value of CRC-8/AUTOSAR)
CRC8_CHECK = 0xDF
#: the alive counter counts 0 .. 15
COUNTER_MODULO = 16
#: byte offset of the CRC in every protected frame
CRC_BYTE = 0
#: byte offset of the counter (low nibble) in every protected frame
COUNTER_BYTE = 1


def _crc8_table(poly: int) -> tuple[int, ...]:
    """``table[b]``: the 8-bit CRC register after shifting the byte ``b`` through it (MSB first)."""
    out = []
    for b in range(256):
        c = b
        for _ in range(8):
            c = ((c << 1) ^ poly) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        out.append(c)
    return tuple(out)


#: byte-wise lookup table of CRC-8H2F (no reflection): ``crc = CRC8_TABLE[crc ^ byte]`` per byte
CRC8_TABLE: tuple[int, ...] = _crc8_table(CRC8_POLY)
_BYTES = tuple(bytes((i,)) for i in range(256))   # the one-byte bytes objects


def crc8h2f(data: bytes, init: int = CRC8_INIT) -> int:
    """CRC-8H2F (CRC-8/AUTOSAR) of ``data``: init 0xFF, poly 0x2F, no reflection, final XOR 0xFF.

    Examples
    --------
    >>> hex(crc8h2f(b"123456789"))
    '0xdf'
    """
    table = CRC8_TABLE
    crc = init
    for b in data:
        crc = table[crc ^ b]
    return crc ^ CRC8_XOR_OUT


@dataclass(frozen=True)
class E2EProfile:
    """E2E profile-2 parameters of one frame.

    Attributes
    ----------
    name : str
        DBC message name.
    frame_id : int
        CAN identifier.
    length : int
        payload length in bytes (the CRC covers bytes 1 .. length-1).
    data_ids : tuple of int
        DataIDList: 16 one-byte data IDs, ``data_ids[counter]`` enters the CRC.
    """

    name: str
    frame_id: int
    length: int
    data_ids: tuple[int, ...]

    def __post_init__(self) -> None:
        if len(self.data_ids) != COUNTER_MODULO or not all(0 <= d <= 0xFF for d in self.data_ids):
            raise ConfigError(f"E2E data IDs of {self.name} = {self.data_ids!r}: expected 16 bytes")
        if self.length < 2:
            raise ConfigError(f"E2E length of {self.name} = {self.length}: expected >= 2 bytes")


#: The DataIDLists, one per frame (mirrored in the DBC attribute ``E2EDataIDs``; a test keeps them equal).
PROFILES: dict[str, E2EProfile] = {
    "ActuatorCmd": E2EProfile("ActuatorCmd", 0x100, 6, (
        0x10, 0x11, 0x12, 0x13, 0x14, 0x15, 0x16, 0x17, 0x18, 0x19, 0x1A, 0x1B, 0x1C, 0x1D, 0x1E, 0x1F)),
    "PlantSensors": E2EProfile("PlantSensors", 0x110, 48, (
        0x20, 0x21, 0x22, 0x23, 0x24, 0x25, 0x26, 0x27, 0x28, 0x29, 0x2A, 0x2B, 0x2C, 0x2D, 0x2E, 0x2F)),
    "CtrlStatus": E2EProfile("CtrlStatus", 0x200, 12, (
        0x30, 0x31, 0x32, 0x33, 0x34, 0x35, 0x36, 0x37, 0x38, 0x39, 0x3A, 0x3B, 0x3C, 0x3D, 0x3E, 0x3F)),
    "PlantStatus": E2EProfile("PlantStatus", 0x210, 8, (
        0x40, 0x41, 0x42, 0x43, 0x44, 0x45, 0x46, 0x47, 0x48, 0x49, 0x4A, 0x4B, 0x4C, 0x4D, 0x4E, 0x4F)),
}


def read_counter(payload: bytes) -> int:
    """The alive counter (low nibble of byte 1)."""
    return payload[COUNTER_BYTE] & 0x0F


def read_crc(payload: bytes) -> int:
    """The transmitted CRC (byte 0)."""
    return payload[CRC_BYTE]


@functools.lru_cache(maxsize=256)
def _profile2_crc(covered: bytes, data_id: int) -> int:
    """Profile-2 CRC of a payload whose bytes 1 .. n-1 are ``covered``: CRC-8H2F over ``covered``
    followed by the data ID byte (as :func:`cantools.autosar.end_to_end.compute_profile2_crc`).

    Memoised: the CRC is a pure function of the covered bytes and the data ID, and in a lockstep
    simulation the receiver checks exactly the bytes the sender protected, so each frame's CRC is
    computed once instead of twice.
    """
    table = CRC8_TABLE
    crc = CRC8_INIT
    for b in covered:
        crc = table[crc ^ b]
    return table[crc ^ data_id] ^ CRC8_XOR_OUT


def crc8(payload: bytes, profile: E2EProfile) -> int:
    """Profile-2 CRC of ``payload`` (byte 0 ignored) with the data ID selected by its counter.

    Parameters
    ----------
    payload : bytes
        the whole frame payload, ``profile.length`` bytes.
    profile : E2EProfile
        the frame's parameters.
    """
    if len(payload) != profile.length:
        raise ValueError(f"{profile.name}: payload of {len(payload)} bytes, expected {profile.length}")
    return _profile2_crc(bytes(payload[1:]), profile.data_ids[payload[COUNTER_BYTE] & 0x0F])


class E2ESender:
    """Fills the alive counter and the CRC of outgoing frames of one profile.

    Parameters
    ----------
    profile : E2EProfile
        the frame's parameters.
    start : int
        counter value of the first frame (0 .. 15).
    """

    def __init__(self, profile: E2EProfile, start: int = 0) -> None:
        if not 0 <= start < COUNTER_MODULO:
            raise ValueError(f"E2E start counter = {start}: expected 0 .. 15")
        self.profile = profile
        self._next = start

    @property
    def next_counter(self) -> int:
        """Counter the next :meth:`protect` call will use."""
        return self._next

    def protect(self, payload: bytes, counter: int | None = None) -> bytes:
        """Return ``payload`` with counter and CRC filled in, and advance the counter.

        Parameters
        ----------
        payload : bytes
            the encoded frame; bytes 0 and the low nibble of byte 1 are overwritten.
        counter : int, optional
            force this counter value (fault injection); the internal counter then continues from it.
        """
        c = self._next if counter is None else counter
        if not 0 <= c < COUNTER_MODULO:
            raise ValueError(f"E2E counter = {c}: expected 0 .. 15")
        p = self.profile
        if len(payload) != p.length:
            raise ValueError(f"{p.name}: payload of {len(payload)} bytes, expected {p.length}")
        # bytes 1 .. n-1 with the counter in byte 1 (COUNTER_BYTE), then the CRC in front (CRC_BYTE)
        covered = _BYTES[(payload[COUNTER_BYTE] & 0xF0) | c] + bytes(payload[2:])
        crc = _profile2_crc(covered, p.data_ids[c])   # = crc8(frame, p)
        self._next = (c + 1) % COUNTER_MODULO
        return _BYTES[crc] + covered


class E2EStatus(enum.Enum):
    """Classification of one received frame (after AUTOSAR E2E_P02CheckStatusType)."""

    #: first valid frame (or the first after a resynchronisation): accepted
    INITIAL = "initial"
    #: counter advanced by exactly one: accepted
    OK = "ok"
    #: counter advanced by 2 .. max_delta_counter: accepted, frames were lost (a counter jump)
    OK_SOME_LOST = "ok_some_lost"
    #: counter advanced by more than max_delta_counter: refused, the monitor resynchronises on it
    WRONG_SEQUENCE = "wrong_sequence"
    #: counter equal to the previous one: stale data, refused
    REPEATED = "repeated"
    #: CRC mismatch (or wrong length): refused, state unchanged
    WRONG_CRC = "wrong_crc"

    @property
    def valid(self) -> bool:
        """Whether the frame's data may be used."""
        return self is _OK or self is _INITIAL or self is _OK_SOME_LOST


_OK, _INITIAL, _OK_SOME_LOST = E2EStatus.OK, E2EStatus.INITIAL, E2EStatus.OK_SOME_LOST
_WRONG_SEQUENCE = E2EStatus.WRONG_SEQUENCE


@dataclass(frozen=True)
class E2EResult:
    """Outcome of checking one frame.

    Attributes
    ----------
    status : E2EStatus
    counter : int
        received counter (-1 when the length was wrong).
    lost : int
        frames skipped before this one (0 unless the counter jumped).
    crc_received, crc_expected : int
        transmitted and recomputed CRC (-1 when the length was wrong).
    timed_out : bool
        the gap since the last valid frame exceeded the timeout.
    """

    status: E2EStatus
    counter: int
    lost: int
    crc_received: int
    crc_expected: int
    timed_out: bool = False

    def __init__(self, status: E2EStatus, counter: int, lost: int, crc_received: int, crc_expected: int,
                 timed_out: bool = False) -> None:
        # written out (the generated signature): the generated __init__ of a frozen dataclass sets
        # every field through object.__setattr__, 3-4x slower, and every received frame makes one
        d = self.__dict__   # item stores: cheaper than update() with keywords
        d["status"] = status
        d["counter"] = counter
        d["lost"] = lost
        d["crc_received"] = crc_received
        d["crc_expected"] = crc_expected
        d["timed_out"] = timed_out

    @property
    def valid(self) -> bool:
        """Whether the frame's data may be used."""
        return self.status.valid


@dataclass(frozen=True)
class E2ECounters:
    """Fault counters of one monitor (totals since creation or :meth:`E2EMonitor.reset`)."""

    received: int = 0
    valid: int = 0
    crc_errors: int = 0
    counter_jumps: int = 0
    lost_frames: int = 0
    repeated_counters: int = 0
    timeouts: int = 0

    def __init__(self, received: int = 0, valid: int = 0, crc_errors: int = 0, counter_jumps: int = 0,
                 lost_frames: int = 0, repeated_counters: int = 0, timeouts: int = 0) -> None:
        # written out (the generated signature), as E2EResult's: a firmware status frame reads them
        self.__dict__.update(received=received, valid=valid, crc_errors=crc_errors, counter_jumps=counter_jumps,
                             lost_frames=lost_frames, repeated_counters=repeated_counters, timeouts=timeouts)


class E2EMonitor:
    """Receiver-side E2E check of one frame: CRC, counter sequence and timeout.

    Parameters
    ----------
    profile : E2EProfile
        the frame's parameters.
    timeout_s : float
        a timeout is counted when no valid frame arrived for longer than this (seconds, same clock
        as the ``now`` arguments; python-can timestamps are ``time.time()``).
    max_delta_counter : int
        largest counter step still accepted (AUTOSAR MaxDeltaCounter); steps 2 .. this are counter
        jumps with data accepted, larger steps are refused and resynchronise.

    Notes
    -----
    Every jump (any step > 1, accepted or not) increments ``counter_jumps``; ``lost_frames`` adds the
    skipped count ``step - 1``.  A timeout episode is counted once, either by :meth:`poll` or when the
    next valid frame arrives late, whichever comes first.
    """

    def __init__(self, profile: E2EProfile, timeout_s: float, max_delta_counter: int = 3) -> None:
        if not timeout_s > 0:
            raise ValueError(f"E2E timeout_s = {timeout_s!r}: expected > 0")
        if not 1 <= max_delta_counter < COUNTER_MODULO:
            raise ValueError(f"E2E max_delta_counter = {max_delta_counter!r}: expected 1 .. 15")
        self.profile = profile
        self.timeout_s = float(timeout_s)
        self.max_delta_counter = int(max_delta_counter)
        self.reset()

    def reset(self) -> None:
        """Forget the counter state, the last reception time and all fault counts."""
        self._last_counter: int | None = None
        self._last_valid_time: float | None = None
        self._timeout_counted = False
        self._counts = dict(received=0, valid=0, crc_errors=0, counter_jumps=0, lost_frames=0,
                            repeated_counters=0, timeouts=0)

    @property
    def counters(self) -> E2ECounters:
        """The fault counters so far."""
        return E2ECounters(**self._counts)

    @property
    def last_valid_time(self) -> float | None:
        """Time of the last accepted frame, or None."""
        return self._last_valid_time

    def poll(self, now: float) -> bool:
        """Return whether the frame is timed out at ``now``; counts a new timeout episode once.

        Before the first valid frame the reference time is the first call of :meth:`poll`.
        """
        if self._last_valid_time is None:
            self._last_valid_time = now
            return False
        late = now - self._last_valid_time > self.timeout_s
        if late and not self._timeout_counted:
            self._timeout_counted = True
            self._counts["timeouts"] += 1
            log.debug("%s: timeout (%.6f s without a valid frame)", self.profile.name,
                      now - self._last_valid_time)
        return late

    def check(self, payload: bytes, now: float) -> E2EResult:
        """Check one received payload and update the counters.

        Parameters
        ----------
        payload : bytes
            the received frame data.
        now : float
            reception time in seconds (e.g. ``can.Message.timestamp``).
        """
        return E2EResult(*self.verdict(payload, now))

    def verdict(self, payload: bytes, now: float) -> tuple[E2EStatus, int, int, int, int, bool]:
        """:meth:`check` without the result object (the same counters updated, the same logging):
        ``(status, counter, lost, crc_received, crc_expected, timed_out)``, the fields of its
        :class:`E2EResult`, for a receiver that only looks at the status."""
        counts = self._counts
        counts["received"] += 1
        p = self.profile
        if len(payload) != p.length:
            counts["crc_errors"] += 1
            return E2EStatus.WRONG_CRC, -1, 0, -1, -1, self.poll(now)
        received = payload[CRC_BYTE]                      # read_crc
        counter = payload[COUNTER_BYTE] & 0x0F            # read_counter
        expected = _profile2_crc(bytes(payload[1:]), p.data_ids[counter])   # crc8(payload, p)
        if received != expected:
            counts["crc_errors"] += 1
            log.debug("%s: CRC 0x%02X, expected 0x%02X", p.name, received, expected)
            return E2EStatus.WRONG_CRC, counter, 0, received, expected, self.poll(now)
        last = self._last_counter
        if last is None:
            status, lost = _INITIAL, 0
        else:
            delta = (counter - last) % COUNTER_MODULO
            if delta == 0:
                counts["repeated_counters"] += 1
                return E2EStatus.REPEATED, counter, 0, received, expected, self.poll(now)
            lost = delta - 1
            if delta == 1:
                status = _OK
            else:
                counts["counter_jumps"] += 1
                counts["lost_frames"] += lost
                status = E2EStatus.OK_SOME_LOST if delta <= self.max_delta_counter else E2EStatus.WRONG_SEQUENCE
        timed_out = self.poll(now)
        self._last_counter = counter
        if status is _WRONG_SEQUENCE:
            # refused, but resynchronised on it: the next frame in sequence is OK again
            return status, counter, lost, received, expected, timed_out
        counts["valid"] += 1
        self._last_valid_time = now
        self._timeout_counted = False
        return status, counter, lost, received, expected, timed_out
