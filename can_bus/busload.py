"""Worst-case CAN bus load of the frames in the DBC (classic CAN and CAN FD).

Bit counts, with worst-case bit stuffing, include the 3-bit interframe space.

Classic CAN (ISO 11898-1, base frame, Davis et al., "Controller Area Network (CAN) schedulability
analysis: refuted, revisited and revised", Real-Time Systems 35, 2007, eq. 1)::

    bits(n) = 47 + 8 n + floor((34 + 8 n - 1) / 4)          n = data bytes (DLC), 0 .. 8
    (extended 29-bit identifier: 67 + 8 n + floor((54 + 8 n - 1) / 4))

CAN FD (ISO 11898-1:2015 frame layout, base format), split at the bit-rate switch::

    nominal bits = 17 (SOF, 11-bit ID, RRS, IDE, FDF, res, BRS) + 4 (dynamic stuff bits that can
                   fall before the switch: floor((17 - 1) / 4)) + 13 (CRC delimiter, ACK, ACK
                   delimiter, EOF 7, IFS 3)
    data bits    = 1 (ESI) + 4 (DLC) + 8 p + (floor((22 + 8 p - 1) / 4) - 4)   dynamic stuff bits of
                   SOF .. data not already counted above
                 + 4 (stuff count: 3 Gray-coded bits + parity) + L + ceil((4 + L) / 4)
                   (fixed stuff bits of the stuff-count and CRC fields)
    L = 17 for p <= 16 bytes, 21 above; p in {0..8, 12, 16, 20, 24, 32, 48, 64}

Counting the CRC delimiter and all possible pre-switch stuff bits at the (slower) nominal rate makes
this an upper bound.  It dominates the closed form of Bordoloi & Samii ("The frame packing problem for
CAN-FD", RTSS 2014): 32 nominal bits + (28 + 5 ceil((p - 16) / 64) + 10 p) data bits; a test checks
that for every length (that closed form is quoted from memory and still to be checked against the paper).

The load of a set of periodic frames is ``sum(rate_i * time_i)``; a frame's rate is the control rate
divided by its ``CyclePeriods`` DBC attribute (1 for the loop frames, 10 for the status frames).

Examples
--------
>>> classic_frame_bits(8)
135
>>> fd_frame_bits(48)
FdFrameBits(nominal=34, data=518)
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import cantools

from suspension_core.errors import ConfigError
from suspension_core.params import CanConfig

__all__ = [
    "FD_LENGTHS", "E2E_HEADER_BYTES", "LOAD_LIMIT",
    "classic_frame_bits", "fd_frame_bits", "FdFrameBits", "frame_time_s",
    "FrameLoad", "BusLoad", "bus_load", "check_bus_load", "classic_repack",

]

log = logging.getLogger(__name__)

#: valid CAN FD data lengths (bytes)
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
#: bytes taken by the E2E header (CRC, counter nibble) in every frame
E2E_HEADER_BYTES = 2
#: the project's bus-load ceiling
LOAD_LIMIT = 0.60


def classic_frame_bits(dlc: int, extended: bool = False) -> int:
    """Worst-case length in bits of a classic CAN data frame with ``dlc`` bytes, IFS included."""
    if not 0 <= dlc <= 8:
        raise ValueError(f"classic CAN DLC = {dlc}: expected 0 .. 8")
    if extended:
        return 67 + 8 * dlc + (54 + 8 * dlc - 1) // 4
    return 47 + 8 * dlc + (34 + 8 * dlc - 1) // 4


@dataclass(frozen=True)
class FdFrameBits:
    """Worst-case bits of one CAN FD frame, at the nominal and at the data bit rate."""

    nominal: int
    data: int


def fd_frame_bits(length: int, extended: bool = False) -> FdFrameBits:
    """Worst-case bits of a CAN FD data frame with ``length`` bytes (see the module docstring).

    With ``extended`` the arbitration field grows by 18 bits (SRR, IDE and 18 identifier bits) and
    its stuff bits accordingly.
    """
    if length not in FD_LENGTHS:
        raise ValueError(f"CAN FD length = {length}: expected one of {', '.join(map(str, FD_LENGTHS))}")
    head = 17 + (18 if extended else 0)          # SOF .. BRS
    pre_stuff = (head - 1) // 4                   # stuff bits that can fall before the switch
    nominal = head + pre_stuff + 13
    stuffed_region = head + 1 + 4 + 8 * length    # SOF .. end of data: dynamic stuffing
    crc_len = 17 if length <= 16 else 21
    data = (1 + 4 + 8 * length + ((stuffed_region - 1) // 4 - pre_stuff)
            + 4 + crc_len + math.ceil((4 + crc_len) / 4))
    return FdFrameBits(nominal, data)


def frame_time_s(length: int, *, fd: bool, bitrate_bps: float, data_bitrate_bps: float | None = None,
                 brs: bool = True, extended: bool = False) -> float:
    """Worst-case transmission time of one frame in seconds."""
    if fd:
        b = fd_frame_bits(length, extended)
        rd = (data_bitrate_bps or bitrate_bps) if brs else bitrate_bps
        return b.nominal / bitrate_bps + b.data / rd
    return classic_frame_bits(length, extended) / bitrate_bps


@dataclass(frozen=True)
class FrameLoad:
    """One frame's share of the bus."""

    name: str
    frame_id: int
    length: int
    rate_hz: float
    time_s: float

    @property
    def load(self) -> float:
        """Fraction of bus time this frame takes."""
        return self.rate_hz * self.time_s


@dataclass(frozen=True)
class BusLoad:
    """Worst-case load of a set of periodic frames on one bus configuration."""

    fd: bool
    bitrate_bps: int
    data_bitrate_bps: int | None
    rate_hz: float
    frames: tuple[FrameLoad, ...]

    @property
    def total(self) -> float:
        """Fraction of bus time used (1.0 = saturated)."""
        return sum(f.load for f in self.frames)

    @property
    def per_period_s(self) -> float:
        """Bus time used per control period (s)."""
        return self.total / self.rate_hz


def _cycle_periods(msg: cantools.database.can.Message) -> int:
    attr = msg.dbc.attributes.get("CyclePeriods") if msg.dbc else None
    if attr is not None:
        return int(attr.value)
    if msg.dbc and "CyclePeriods" in msg.dbc.attribute_definitions:  # pragma: no cover
        default = msg.dbc.attribute_definitions["CyclePeriods"].default_value
        return 1 if default is None else int(default)
    return 1


def _db(db: cantools.database.can.Database | None) -> cantools.database.can.Database:
    if db is None:
        from can_bus.layout import load_database
        return load_database()
    return db


def bus_load(db: cantools.database.can.Database | None = None, *, rate_hz: float, bitrate_bps: int,
             data_bitrate_bps: int | None = None, fd: bool = True) -> BusLoad:
    """Worst-case load of every frame of the DBC.

    Parameters
    ----------
    db : cantools Database, optional
        default: the packaged DBC.
    rate_hz : float
        control rate; a frame is sent at ``rate_hz / CyclePeriods``.
    bitrate_bps, data_bitrate_bps : int
        nominal (arbitration) and CAN FD data-phase bit rates.
    fd : bool
        CAN FD bus; with ``False`` frames of up to 8 bytes are counted as classic frames and a
        longer frame is refused.

    Raises
    ------
    ConfigError
        a frame needs CAN FD on a classic bus, or a rate is not positive.
    """
    db = _db(db)
    if not rate_hz > 0 or not bitrate_bps > 0:
        raise ConfigError(f"bus load: rate_hz = {rate_hz!r}, bitrate_bps = {bitrate_bps!r}: expected > 0")
    frames = []
    for m in db.messages:
        if not fd and m.length > 8:
            raise ConfigError(f"can.fd = false: frame {m.name} ({m.length} bytes) needs CAN FD")
        brs_attr = m.dbc.attributes.get("CANFD_BRS") if m.dbc else None
        brs = brs_attr is None or int(brs_attr.value) == 1
        t = frame_time_s(m.length, fd=fd, bitrate_bps=bitrate_bps, data_bitrate_bps=data_bitrate_bps,
                         brs=brs, extended=m.is_extended_frame)
        frames.append(FrameLoad(m.name, m.frame_id, m.length, rate_hz / _cycle_periods(m), t))
    return BusLoad(fd, int(bitrate_bps), int(data_bitrate_bps) if fd and data_bitrate_bps else None,
                   float(rate_hz), tuple(frames))


def check_bus_load(can: CanConfig, db: cantools.database.can.Database | None = None) -> BusLoad:
    """Refuse a ``[can]`` table whose worst-case load of the DBC's frames exceeds its ``max_bus_load``.

    The CLI runs it on every configuration it loads (``suspension/loading.py``); returns the computed load.

    Raises
    ------
    ConfigError
        one line naming the load, the limit and the largest frame.
    """
    load = bus_load(db, rate_hz=can.rate_hz, bitrate_bps=can.bitrate_bps,
                    data_bitrate_bps=can.data_bitrate_bps if can.fd else None, fd=can.fd)
    if load.total > can.max_bus_load:
        big = max(load.frames, key=lambda f: f.load)
        bus = (f"CAN FD {can.bitrate_bps / 1e6:g}/{can.data_bitrate_bps / 1e6:g} Mbit/s" if can.fd
               else f"classic CAN {can.bitrate_bps / 1e6:g} Mbit/s")
        raise ConfigError(f"can: worst-case bus load {100 * load.total:.1f} % at {can.rate_hz:g} Hz on {bus} "
                          f"exceeds can.max_bus_load = {100 * can.max_bus_load:.0f} % (limit 60 %; "
                          f"largest frame {big.name} {100 * big.load:.1f} %)")
    return load


def classic_repack(db: cantools.database.can.Database | None = None,
                   sizes: dict[str, Sequence[int]] | None = None) -> tuple[tuple[str, tuple[int, ...], int], ...]:
    """The classic-CAN frames needed to carry each DBC frame's signals.

    Each DBC frame's data signals (whole bytes; bits in the free nibble of byte 1 stay in the
    header) are packed first-fit-decreasing, without splitting a signal, into classic frames of
    ``8 - 2`` payload bytes, each with its own 2-byte E2E header.

    Parameters
    ----------
    sizes : dict, optional
        frame name -> signal sizes in bytes, overriding the DBC (for an alternative layout).

    Returns
    -------
    tuple of (name, DLCs, cycle periods)
    """
    db = _db(db)
    out = []
    for m in db.messages:
        if sizes is not None and m.name in sizes:
            sz = list(sizes[m.name])
        else:
            sz = [math.ceil(s.length / 8) for s in m.signals
                  if s.name not in ("Crc", "Counter") and s.start >= 8 * E2E_HEADER_BYTES]
        bins: list[int] = []
        cap = 8 - E2E_HEADER_BYTES
        for s in sorted(sz, reverse=True):
            if s > cap:
                raise ValueError(f"{m.name}: a {s}-byte signal does not fit a classic frame")
            for i, used in enumerate(bins):
                if used + s <= cap:
                    bins[i] += s
                    break
            else:
                bins.append(s)
        dlcs = tuple(E2E_HEADER_BYTES + b for b in bins) or (E2E_HEADER_BYTES,)
        out.append((m.name, dlcs, _cycle_periods(m)))
    return tuple(out)
