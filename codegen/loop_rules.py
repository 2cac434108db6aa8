"""The ECU loop's mode and fault rules: the thresholds shared by the generated C loop and its replica.

The generated firmware loop (``suspension_fw.c``, rendered by :mod:`codegen.render`) and its Python
replica :class:`firmware_model.loop.FirmwareLoop` apply the same rules; they live here, next to the
fixed-point design, so that the C generator reads them without importing the replica (the data flow
is ``codegen -> firmware_model``).  :mod:`firmware_model.loop` re-exports every name and documents
what each rule does.

Examples
--------
>>> LoopRules().timeout_ticks, SENSOR_TIMEOUT_TICKS
(3, 3)
>>> sensor_raw_limits()["SuspDeflF"]                  # 5 x 0.1 m at 1 nm
(-500000000, 500000000)
"""

from __future__ import annotations

import math
import types
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from can_bus.layout import load_database, signal_limits
from codegen.sizing import ENVELOPE, SENSOR_SIGNALS

__all__ = [
    "COUNTER_SATURATION",
    "E2E_MAX_BAD_FRAMES",
    "E2E_WINDOW_TICKS",
    "MAX_DELTA_COUNTER",
    "OUT_OF_RANGE_TRIP",
    "PLAUSIBILITY_MARGIN",
    "PLAUSIBLE_RAW",
    "RECOVERY_GOOD_FRAMES",
    "SENSOR_TIMEOUT_TICKS",
    "STATUS_PERIOD_TICKS",
    "LoopRules",
    "sensor_raw_limits",
]

#: sensor timeout: this many consecutive ticks without a good PlantSensors frame (3 Ts = 3 ms)
SENSOR_TIMEOUT_TICKS = 3
#: length of the sliding window of the E2E error rule, ticks (20 ms)
E2E_WINDOW_TICKS = 20
#: fail-safe when MORE than this many bad frames fall within the window (i.e. 4 of the last 20)
E2E_MAX_BAD_FRAMES = 3
#: fail-safe on this many out-of-range frames in one tick (a single implausible frame trips)
OUT_OF_RANGE_TRIP = 1
#: recovery from FAIL_SAFE after this many consecutive good ticks (100 ms), once the ramp reached 0 N
RECOVERY_GOOD_FRAMES = 100
#: CtrlStatus period, ticks (the DBC's CyclePeriods of CtrlStatus)
STATUS_PERIOD_TICKS = 10
#: plausibility envelope = this x the design envelope ENVELOPE of each sensor signal
PLAUSIBILITY_MARGIN = 5.0
#: E2E MaxDeltaCounter: counter steps 2 .. this are accepted (frames lost), larger ones refused
MAX_DELTA_COUNTER = 3
#: the CtrlStatus counters saturate here (16-bit signals)
COUNTER_SATURATION = 0xFFFF


def sensor_raw_limits(codec: Any = None, margin: float = PLAUSIBILITY_MARGIN,
                      extra: Sequence[str] = ()) -> dict[str, tuple[int, int]]:
    """Accepted raw range of each sensor signal: the DBC range intersected with ``+-margin * ENVELOPE``.

    Parameters
    ----------
    codec : Codec or cantools Database, optional
        where the DBC comes from (default: the packaged database).
    margin : float
    extra : sequence of str
        PlantSensors signals beyond the nine controller inputs (a speed-scheduled step's ``VehicleSpeed``):
        accepted over their DBC range.

    Returns
    -------
    dict
        signal name -> ``(lo, hi)`` raw integers (inclusive).
    """
    db = load_database() if codec is None else getattr(codec, "db", codec)
    msg = db.get_message_by_name("PlantSensors")
    out = {}
    for name in (*SENSOR_SIGNALS, *extra):
        sig = msg.get_signal_by_name(name)
        smin, smax = signal_limits(sig)
        lo = math.ceil((smin - sig.offset) / sig.scale - 1e-6)
        hi = math.floor((smax - sig.offset) / sig.scale + 1e-6)
        if name in ENVELOPE:
            env = math.floor(margin * ENVELOPE[name] / sig.scale * (1.0 + 1e-12))
            lo, hi = max(lo, -env), min(hi, env)
        out[name] = (lo, hi)
    return out


#: the default accepted raw ranges (:func:`sensor_raw_limits` with :data:`PLAUSIBILITY_MARGIN`)
PLAUSIBLE_RAW: Mapping[str, tuple[int, int]] = types.MappingProxyType(sensor_raw_limits())


@dataclass(frozen=True)
class LoopRules:
    """The mode and fault thresholds (defaults: the module constants; see :mod:`firmware_model.loop`)."""

    timeout_ticks: int = SENSOR_TIMEOUT_TICKS
    e2e_window_ticks: int = E2E_WINDOW_TICKS
    e2e_max_bad_frames: int = E2E_MAX_BAD_FRAMES
    out_of_range_trip: int = OUT_OF_RANGE_TRIP
    recovery_good_frames: int = RECOVERY_GOOD_FRAMES
    status_period_ticks: int = STATUS_PERIOD_TICKS
    plausibility_margin: float = PLAUSIBILITY_MARGIN
    max_delta_counter: int = MAX_DELTA_COUNTER

    def __post_init__(self) -> None:
        for name in ("timeout_ticks", "e2e_window_ticks", "out_of_range_trip", "recovery_good_frames",
                     "status_period_ticks", "max_delta_counter"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"LoopRules.{name} = {v!r}: expected an integer >= 1")
        if not isinstance(self.e2e_max_bad_frames, int) or self.e2e_max_bad_frames < 0:
            raise ValueError(f"LoopRules.e2e_max_bad_frames = {self.e2e_max_bad_frames!r}: expected an integer >= 0")
        if not self.plausibility_margin > 0:
            raise ValueError(f"LoopRules.plausibility_margin = {self.plausibility_margin!r}: expected > 0")
