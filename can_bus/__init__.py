"""CAN data layer: the DBC (single source of truth for frames), E2E protection, codecs, bus load
and the bus factory.

Modules
-------
frames   the typed frames (one dataclass per DBC frame), raw and decoded views, the codec's can.Message
layout   the DBC: loading, raw <-> physical conversion of a signal, the public frame layout table
specs    the codec's per-signal / per-message specs and generated payload pack / unpack
codec    typed frames <-> raw integers <-> :class:`can.Message` (E2E included): :class:`Codec`
e2e      AUTOSAR E2E profile 2: alive counter + CRC-8H2F, sender and monitor
busload  worst-case bus load (classic CAN, CAN FD) of the DBC's frames
factory  :func:`open_bus` -- socketcan:<if>, virtual:<name>, <adapter>:<channel> (with the hardware opt-in),
         or python-can config / vcan0 / virtual; network transports refused
config   the ``[can]`` table of a configuration file

This package knows nothing about control; see ``CAN.md`` for the frame design and bus choice.
"""

import suspension_core  # noqa: F401  (first: the numerics pin, suspension_core.numerics, before numpy)
from can_bus.codec import Codec
from can_bus.factory import open_bus
from can_bus.layout import DBC_PATH, load_database

__all__ = ["DBC_PATH", "Codec", "load_database", "open_bus"]
