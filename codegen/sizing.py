"""Signal sizing: what the DBC's sensor resolutions were sized for and how a gain meets them.

* :data:`GAIN_BOUND`, the gain coefficients the sensor signals' resolutions are sized for, and
  :func:`lsb_force_sensitivity`, the force change one LSB of each sensor signal causes for a real gain (the
  export refuses a gain beyond the bound);
* :data:`STATE_SIGNALS` / :data:`SENSOR_SIGNALS`, the DBC signals of the model's state order (the columns of
  a gain);
* :data:`ENVELOPE`, the design envelope of each signal (the firmware's plausibility ranges are a margin on it);
* :func:`compare`, the bus options of can_bus/CAN.md: load (:mod:`can_bus.busload`) against the force
  resolution each layout gives.

Control knowledge about the frames lives here, not in :mod:`can_bus` (which knows frames, not gains).
"""

from __future__ import annotations

import types
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import cantools
import numpy as np

from can_bus.busload import LOAD_LIMIT, bus_load, classic_frame_bits, classic_repack
from can_bus.layout import load_database

__all__ = ["GAIN_BOUND", "STATE_SIGNALS", "ROAD_SIGNAL", "SENSOR_SIGNALS", "ENVELOPE", "LsbSensitivity",
           "lsb_force_sensitivity", "BusOption", "BUS_OPTIONS", "INT16_VELOCITY_RANGE", "OptionResult", "compare",
           "format_table"]

#: Assumed bound on every state-feedback gain coefficient, in SI units per unit of the state
#: (N/m on deflections, N s/m on velocities, N s/m on the road-velocity path).  The paper prints
#: gains up to ~1e5 N/m and ~1e4 N s/m; the sensor signal resolutions below are sized so that one LSB
#: moves the force by well under one force LSB for any gain up to this bound.  The export stage checks
#: the real gain with :func:`lsb_force_sensitivity`.
GAIN_BOUND = 2.0e5

#: the eight plant states in model order x = [zsf-zuf, zsr-zur, dzsf, dzsr, zuf-zrf, zur-zrr, dzuf, dzur]
STATE_SIGNALS = ("SuspDeflF", "SuspDeflR", "BodyVelF", "BodyVelR",
                 "TyreDeflF", "TyreDeflR", "WheelVelF", "WheelVelR")
#: the preview input dzrf
ROAD_SIGNAL = "RoadVelF"
#: every signal a gain acts on: the states, then the road velocity
SENSOR_SIGNALS = STATE_SIGNALS + (ROAD_SIGNAL,)

#: Design envelope of each sensor signal (|value| expected to stay below), for documentation and the
#: margin check in the tests: zmax = 0.1 m; static tyre load / tyre stiffness = 4014.5 / 200 000 m and
#: 3580.5 / 200 000 m; 3 m/s for every vertical and road velocity (bump peak 0.785 m/s, ISO 8608
#: class B white-noise road sampled at 1 kHz: sigma about 0.56 m/s); umax = 1500 N for the forces.
ENVELOPE: Mapping[str, float] = types.MappingProxyType({
    "SuspDeflF": 0.1, "SuspDeflR": 0.1,
    "BodyVelF": 3.0, "BodyVelR": 3.0,
    "TyreDeflF": 4014.5 / 200_000.0, "TyreDeflR": 3580.5 / 200_000.0,
    "WheelVelF": 3.0, "WheelVelR": 3.0,
    "RoadVelF": 3.0,
    "ForceF": 1500.0, "ForceR": 1500.0,
})


@dataclass(frozen=True)
class LsbSensitivity:
    """Worst force change caused by one LSB of each sensor signal, for a given gain.

    Attributes
    ----------
    signals : tuple of str
        DBC signal names (columns of the gain).
    lsb : tuple of float
        resolution of each signal (SI).
    force_per_lsb : tuple of float
        ``max_j |K[j, i]| * lsb[i]`` in N.
    worst, worst_signal
        the largest of them and its signal.
    total : float
        worst force change if every signal moved by one LSB at once, ``max_j sum_i |K[j, i]| lsb[i]`` (N).
    force_lsb : float
        resolution of the force command (N).
    gain_max : float
        ``max |K|``; ``within_bound`` tells whether it is at most :data:`GAIN_BOUND`.
    """

    signals: tuple[str, ...]
    lsb: tuple[float, ...]
    force_per_lsb: tuple[float, ...]
    worst: float
    worst_signal: str
    total: float
    force_lsb: float
    gain_max: float
    within_bound: bool

    @property
    def ratio(self) -> float:
        """``worst / force_lsb``: below 1 means no single sensor LSB moves the force by a force LSB."""
        return self.worst / self.force_lsb


def lsb_force_sensitivity(K: Any, road_gain: Any = None,
                          db: cantools.database.can.Database | None = None) -> LsbSensitivity:
    """Worst force change caused by one LSB of each sensor signal.

    Parameters
    ----------
    K : array_like, shape (2, 8) or (2, 9)
        force gain on the states in model order (:data:`STATE_SIGNALS`), SI units (N/m, N s/m);
        a ninth column is the gain of the road-velocity path (N per m/s of dzrf).
    road_gain : array_like, shape (2,), optional
        the road-velocity path gain, if not given as the ninth column (e.g. the preview filter's
        steady-state gain K_eta (-A_eta^-1 B_eta), computed by the caller).
    db : cantools Database, optional

    Examples
    --------
    >>> import numpy as np
    >>> s = lsb_force_sensitivity(np.full((2, 9), GAIN_BOUND))
    >>> s.worst_signal, round(s.worst, 6), s.ratio < 0.05
    ('BodyVelF', 0.002, True)
    """
    db = db or load_database()
    k = np.asarray(K, dtype=float)
    if k.ndim != 2 or k.shape[0] != 2 or k.shape[1] not in (8, 9):
        raise ValueError(f"gain of shape {k.shape}: expected (2, 8) or (2, 9)")
    if road_gain is not None:
        if k.shape[1] == 9:
            raise ValueError("road_gain given twice (ninth column and road_gain)")
        rg = np.asarray(road_gain, dtype=float).reshape(-1)
        if rg.shape != (2,):
            raise ValueError(f"road_gain of shape {rg.shape}: expected (2,)")
        k = np.column_stack([k, rg])
    if not np.all(np.isfinite(k)):
        raise ValueError("gain has non-finite entries")
    names = SENSOR_SIGNALS[: k.shape[1]]
    sensors = db.get_message_by_name("PlantSensors")
    lsb = tuple(float(sensors.get_signal_by_name(n).scale) for n in names)
    contrib = np.abs(k) * np.asarray(lsb)
    per = tuple(float(v) for v in contrib.max(axis=0))
    i_worst = int(np.argmax(per))
    force_lsb = float(db.get_message_by_name("ActuatorCmd").get_signal_by_name("ForceF").scale)
    gmax = float(np.max(np.abs(k)))
    return LsbSensitivity(names, lsb, per, per[i_worst], names[i_worst], float(contrib.sum(axis=1).max()), force_lsb,
                          gmax, gmax <= GAIN_BOUND)


@dataclass(frozen=True)
class BusOption:
    """One candidate bus configuration and layout for the comparison table."""

    label: str
    fd: bool
    bitrate_bps: int
    data_bitrate_bps: int | None
    #: "dbc" = the DBC as it is; "repack" = its signals repacked into classic frames;
    #: "int16" = a classic layout with the nine sensor signals cut to 16 bits
    layout: str


#: the options compared in CAN.md and by ``suspension bus load``
BUS_OPTIONS = (
    BusOption("classic 500 kbit/s, DBC signals repacked", False, 500_000, None, "repack"),
    BusOption("classic 1 Mbit/s, DBC signals repacked", False, 1_000_000, None, "repack"),
    BusOption("classic 500 kbit/s, 16-bit sensor signals", False, 500_000, None, "int16"),
    BusOption("classic 1 Mbit/s, 16-bit sensor signals", False, 1_000_000, None, "int16"),
    BusOption("CAN FD 500 kbit/s / 2 Mbit/s", True, 500_000, 2_000_000, "dbc"),
    BusOption("CAN FD 1 Mbit/s / 2 Mbit/s", True, 1_000_000, 2_000_000, "dbc"),
    BusOption("CAN FD 1 Mbit/s / 5 Mbit/s", True, 1_000_000, 5_000_000, "dbc"),
)

#: 16-bit alternative: nine sensor signals of 2 bytes (sample step dropped), status frames as in the DBC
_INT16_SIZES: dict[str, Sequence[int]] = {"PlantSensors": [2] * 9}
#: range the 16-bit alternative needs on the velocity signals (m/s): the 3 m/s envelope with margin
INT16_VELOCITY_RANGE = 4.0


@dataclass(frozen=True)
class OptionResult:
    """Figures of one :class:`BusOption`."""

    option: BusOption
    frames_per_period: float
    load: float
    #: worst force change (N) caused by one LSB of a sensor signal, gains at GAIN_BOUND
    force_per_lsb: float

    @property
    def ok(self) -> bool:
        """Whether the load stays at or below :data:`LOAD_LIMIT`."""
        return self.load <= LOAD_LIMIT


def compare(db: cantools.database.can.Database | None = None, rate_hz: float = 1000.0,
            options: Sequence[BusOption] = BUS_OPTIONS) -> tuple[OptionResult, ...]:
    """Worst-case load of each option at ``rate_hz``."""
    db = db or load_database()
    dbc_lsb = lsb_force_sensitivity(np.full((2, 9), GAIN_BOUND), db=db).worst
    int16_lsb = GAIN_BOUND * INT16_VELOCITY_RANGE / 2 ** 15
    out = []
    for opt in options:
        if opt.layout == "dbc":
            bl = bus_load(db, rate_hz=rate_hz, bitrate_bps=opt.bitrate_bps,
                          data_bitrate_bps=opt.data_bitrate_bps, fd=opt.fd)
            n = sum(f.rate_hz for f in bl.frames) / rate_hz
            out.append(OptionResult(opt, n, bl.total, dbc_lsb))
            continue
        packed = classic_repack(db, _INT16_SIZES if opt.layout == "int16" else None)
        load = n = 0.0
        for _, dlcs, periods in packed:
            for d in dlcs:
                load += rate_hz / periods * classic_frame_bits(d) / opt.bitrate_bps
                n += 1.0 / periods
        out.append(OptionResult(opt, n, load, int16_lsb if opt.layout == "int16" else dbc_lsb))
    return tuple(out)


def format_table(results: Sequence[OptionResult]) -> str:
    """A Markdown table of :func:`compare` results."""
    lines = ["| bus | frames / period | worst-case load | <= 60 % | force per sensor LSB at 2e5 |",
             "|---|---:|---:|:---:|---:|"]
    for r in results:
        lines.append(f"| {r.option.label} | {r.frames_per_period:.1f} | {100 * r.load:.1f} % | "
                     f"{'yes' if r.ok else 'no'} | {r.force_per_lsb:.3g} N |")
    return "\n".join(lines)
