"""Signal sizing: the resolution rule every gain must meet on the DBC's signals, and the envelope they cover.

* :data:`RESOLUTION_FRACTION` and :func:`lsb_force_sensitivity`: one LSB of any sensor signal may move a
  force command by at most this fraction of the force LSB, ``max_j |K[j, i]| * lsb_i <= RESOLUTION_FRACTION *
  force_lsb`` for every signal ``i``; the export refuses a gain that does not meet it (naming the signal).
  :func:`gain_limits` is the same rule read as the largest gain coefficient each signal serves;
* :data:`STATE_SIGNALS` / :data:`SENSOR_SIGNALS`, the DBC signals of the model's state order (the columns of
  a gain);
* :data:`ENVELOPE`, the reference envelope the firmware's plausibility ranges are a margin on
  (:mod:`codegen.loop_rules`), and :func:`config_envelope`, a configuration's own envelope (checked against
  the DBC and those ranges by :func:`codegen.envelope.check_vehicle_envelope`);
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

__all__ = ["RESOLUTION_FRACTION", "VELOCITY_ENVELOPE", "STATE_SIGNALS", "ROAD_SIGNAL", "SENSOR_SIGNALS", "ENVELOPE",
           "config_envelope", "LsbSensitivity", "lsb_force_sensitivity", "gain_limits", "BusOption", "BUS_OPTIONS",
           "INT16_VELOCITY_RANGE", "OptionResult", "compare", "format_table"]

#: The resolution rule: one LSB of any sensor signal may move a force command by at most this fraction of
#: the force LSB (1/20).  With the DBC's 1 nm / 10 nm/s sensor LSBs and the 0.1 N force LSB that is any gain
#: up to 5e6 N/m on a deflection and 5e5 N s/m on a velocity (:func:`gain_limits`); the paper prints gains up
#: to ~1e5 N/m and ~1e4 N s/m, a 2-tonne light truck's Controller I about 3e5 N/m.
RESOLUTION_FRACTION = 0.05

#: every vertical and road velocity is expected below this (m/s): bump peak 0.785 m/s, ISO 8608 class B
#: white-noise road sampled at 1 kHz: sigma about 0.56 m/s
VELOCITY_ENVELOPE = 3.0

#: the eight plant states in model order x = [zsf-zuf, zsr-zur, dzsf, dzsr, zuf-zrf, zur-zrr, dzuf, dzur]
STATE_SIGNALS = ("SuspDeflF", "SuspDeflR", "BodyVelF", "BodyVelR",
                 "TyreDeflF", "TyreDeflR", "WheelVelF", "WheelVelR")
#: the preview input dzrf
ROAD_SIGNAL = "RoadVelF"
#: every signal a gain acts on: the states, then the road velocity
SENSOR_SIGNALS = STATE_SIGNALS + (ROAD_SIGNAL,)

#: Reference envelope of each sensor signal (|value| expected to stay below): the firmware's plausibility
#: ranges are ``PLAUSIBILITY_MARGIN`` (5) times it (:mod:`codegen.loop_rules`, the same C for every design).
#: It is the paper car's (:func:`config_envelope` of configs/pang2019.toml at its nominal mass): zmax = 0.1 m;
#: static tyre load / tyre stiffness = 4014.5 / 200 000 m and 3580.5 / 200 000 m; :data:`VELOCITY_ENVELOPE`
#: for every vertical and road velocity; umax = 1500 N for the forces.  Any other configuration's own
#: envelope must fit the plausibility ranges with a margin (:func:`codegen.envelope.check_vehicle_envelope`).
ENVELOPE: Mapping[str, float] = types.MappingProxyType({
    "SuspDeflF": 0.1, "SuspDeflR": 0.1,
    "BodyVelF": VELOCITY_ENVELOPE, "BodyVelR": VELOCITY_ENVELOPE,
    "TyreDeflF": 4014.5 / 200_000.0, "TyreDeflR": 3580.5 / 200_000.0,
    "WheelVelF": VELOCITY_ENVELOPE, "WheelVelR": VELOCITY_ENVELOPE,
    "RoadVelF": VELOCITY_ENVELOPE,
    "ForceF": 1500.0, "ForceR": 1500.0,
})


def config_envelope(vehicle: Any, design: Any, ms: float | None = None) -> Mapping[str, float]:
    """A configuration's own envelope of each signal of :data:`ENVELOPE` (SI units).

    ``zmax`` on the suspension deflections, the static tyre deflection ``Ft / kt`` at body mass ``ms``
    (default: the heaviest of the design's range, ``design.ms_max``; beyond it the tyre lifts off) on the tyre
    deflections, :data:`VELOCITY_ENVELOPE` on the velocities, ``umax`` on the forces.

    Parameters
    ----------
    vehicle : suspension_core.params.VehicleParams
    design : suspension_core.params.DesignSpec
    ms : float, optional

    Examples
    --------
    >>> from suspension_core.config import load_config
    >>> cfg = load_config()
    >>> env = config_envelope(cfg.vehicle, cfg.design, ms=cfg.vehicle.ms)
    >>> import math
    >>> all(math.isclose(env[k], ENVELOPE[k], rel_tol=1e-12) for k in ENVELOPE)
    True
    """
    ftf, ftr = vehicle.static_tyre_loads(design.ms_max if ms is None else ms)
    z, v = float(design.zmax), VELOCITY_ENVELOPE
    return types.MappingProxyType({
        "SuspDeflF": z, "SuspDeflR": z, "BodyVelF": v, "BodyVelR": v,
        "TyreDeflF": float(ftf) / float(vehicle.ktf), "TyreDeflR": float(ftr) / float(vehicle.ktr),
        "WheelVelF": v, "WheelVelR": v, "RoadVelF": v,
        "ForceF": float(design.umax), "ForceR": float(design.umax),
    })


@dataclass(frozen=True)
class LsbSensitivity:
    """Worst force change caused by one LSB of each sensor signal, for a given gain: the resolution proof.

    Attributes
    ----------
    signals : tuple of str
        DBC signal names (columns of the gain).
    lsb : tuple of float
        resolution of each signal (SI).
    units : tuple of str
        unit of each signal (the DBC's).
    force_per_lsb : tuple of float
        ``max_j |K[j, i]| * lsb[i]`` in N.
    gain_per_signal : tuple of float
        ``max_j |K[j, i]|`` (N per SI unit of the signal).
    worst, worst_signal
        the largest of ``force_per_lsb`` and its signal.
    total : float
        worst force change if every signal moved by one LSB at once, ``max_j sum_i |K[j, i]| lsb[i]`` (N).
    force_lsb : float
        resolution of the force command (N).
    gain_max : float
        ``max |K|``.
    fraction : float
        the rule's fraction of a force LSB (:data:`RESOLUTION_FRACTION`).
    """

    signals: tuple[str, ...]
    lsb: tuple[float, ...]
    units: tuple[str, ...]
    force_per_lsb: tuple[float, ...]
    gain_per_signal: tuple[float, ...]
    worst: float
    worst_signal: str
    total: float
    force_lsb: float
    gain_max: float
    fraction: float = RESOLUTION_FRACTION

    @property
    def ratio(self) -> float:
        """``worst / force_lsb``: below 1 means no single sensor LSB moves the force by a force LSB."""
        return self.worst / self.force_lsb

    @property
    def ok(self) -> bool:
        """Whether every signal meets the rule: ``force_per_lsb[i] <= fraction * force_lsb``."""
        return self.worst <= self.fraction * self.force_lsb

    def failure(self) -> str | None:
        """One line naming the signal that breaks the rule, its gain and the limit; None when :attr:`ok`."""
        if self.ok:
            return None
        i = self.signals.index(self.worst_signal)
        unit = self.units[i]
        limit = self.fraction * self.force_lsb / self.lsb[i]
        return (f"sensor resolution: one LSB of PlantSensors.{self.worst_signal} ({self.lsb[i]:g} {unit}) moves the "
                f"force by {self.worst:.3g} N = {self.ratio:.3g} force LSB (gain {self.gain_per_signal[i]:.6g} "
                f"N/{unit}): expected <= {self.fraction:g} force LSB, i.e. a gain <= {limit:.6g} N/{unit} "
                f"(can_bus/CAN.md)")


def lsb_force_sensitivity(K: Any, road_gain: Any = None, db: cantools.database.can.Database | None = None,
                          fraction: float = RESOLUTION_FRACTION) -> LsbSensitivity:
    """Worst force change caused by one LSB of each sensor signal (the resolution proof of a gain).

    Parameters
    ----------
    K : array_like, shape (2, 8) or (2, 9)
        force gain on the states in model order (:data:`STATE_SIGNALS`), SI units (N/m, N s/m);
        a ninth column is the gain of the road-velocity path (N per m/s of dzrf).
    road_gain : array_like, shape (2,), optional
        the road-velocity path gain, if not given as the ninth column (e.g. the preview filter's
        steady-state gain K_eta (-A_eta^-1 B_eta), computed by the caller).
    db : cantools Database, optional
    fraction : float
        the rule's fraction of a force LSB (default :data:`RESOLUTION_FRACTION`).

    Examples
    --------
    >>> import numpy as np
    >>> s = lsb_force_sensitivity(np.full((2, 9), 2e5))
    >>> s.worst_signal, round(s.worst, 6), round(s.ratio, 6), s.ok
    ('BodyVelF', 0.002, 0.02, True)
    >>> lsb_force_sensitivity(np.full((2, 9), 6e5)).failure()[:60]
    'sensor resolution: one LSB of PlantSensors.BodyVelF (1e-08 m'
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
    if not fraction > 0:
        raise ValueError(f"fraction = {fraction!r}: expected > 0")
    names = SENSOR_SIGNALS[: k.shape[1]]
    sensors = db.get_message_by_name("PlantSensors")
    sigs = [sensors.get_signal_by_name(n) for n in names]
    lsb = tuple(float(s.scale) for s in sigs)
    contrib = np.abs(k) * np.asarray(lsb)
    per = tuple(float(v) for v in contrib.max(axis=0))
    i_worst = int(np.argmax(per))
    force_lsb = float(db.get_message_by_name("ActuatorCmd").get_signal_by_name("ForceF").scale)
    return LsbSensitivity(names, lsb, tuple(s.unit or "" for s in sigs), per,
                          tuple(float(v) for v in np.abs(k).max(axis=0)), per[i_worst], names[i_worst],
                          float(contrib.sum(axis=1).max()), force_lsb, float(np.max(np.abs(k))), float(fraction))


def gain_limits(db: cantools.database.can.Database | None = None,
                fraction: float = RESOLUTION_FRACTION) -> Mapping[str, float]:
    """The largest gain coefficient (N per SI unit) each sensor signal serves under the resolution rule:
    ``fraction * force_lsb / lsb_i``.  This is the gain class the DBC's scalings cover.

    Examples
    --------
    >>> lim = gain_limits()
    >>> round(lim["SuspDeflF"]), round(lim["BodyVelF"])
    (5000000, 500000)
    """
    db = db or load_database()
    sensors = db.get_message_by_name("PlantSensors")
    force_lsb = float(db.get_message_by_name("ActuatorCmd").get_signal_by_name("ForceF").scale)
    return types.MappingProxyType({n: fraction * force_lsb / float(sensors.get_signal_by_name(n).scale)
                                   for n in SENSOR_SIGNALS})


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
    #: largest velocity gain (N s/m) the layout's velocity resolution serves under the resolution rule
    #: (one sensor LSB moves the force by at most RESOLUTION_FRACTION of the 0.1 N force LSB)
    velocity_gain_limit: float

    @property
    def ok(self) -> bool:
        """Whether the load stays at or below :data:`LOAD_LIMIT`."""
        return self.load <= LOAD_LIMIT


def compare(db: cantools.database.can.Database | None = None, rate_hz: float = 1000.0,
            options: Sequence[BusOption] = BUS_OPTIONS) -> tuple[OptionResult, ...]:
    """Worst-case load of each option at ``rate_hz``."""
    db = db or load_database()
    dbc_limit = min(gain_limits(db).values())
    force_lsb = float(db.get_message_by_name("ActuatorCmd").get_signal_by_name("ForceF").scale)
    int16_limit = RESOLUTION_FRACTION * force_lsb / (INT16_VELOCITY_RANGE / 2 ** 15)
    out = []
    for opt in options:
        if opt.layout == "dbc":
            bl = bus_load(db, rate_hz=rate_hz, bitrate_bps=opt.bitrate_bps,
                          data_bitrate_bps=opt.data_bitrate_bps, fd=opt.fd)
            n = sum(f.rate_hz for f in bl.frames) / rate_hz
            out.append(OptionResult(opt, n, bl.total, dbc_limit))
            continue
        packed = classic_repack(db, _INT16_SIZES if opt.layout == "int16" else None)
        load = n = 0.0
        for _, dlcs, periods in packed:
            for d in dlcs:
                load += rate_hz / periods * classic_frame_bits(d) / opt.bitrate_bps
                n += 1.0 / periods
        out.append(OptionResult(opt, n, load, int16_limit if opt.layout == "int16" else dbc_limit))
    return tuple(out)


def format_table(results: Sequence[OptionResult]) -> str:
    """A Markdown table of :func:`compare` results."""
    lines = ["| bus | frames / period | worst-case load | <= 60 % | largest velocity gain at 1/20 force LSB |",
             "|---|---:|---:|:---:|---:|"]
    for r in results:
        lines.append(f"| {r.option.label} | {r.frames_per_period:.1f} | {100 * r.load:.1f} % | "
                     f"{'yes' if r.ok else 'no'} | {r.velocity_gain_limit:.3g} N s/m |")
    return "\n".join(lines)
