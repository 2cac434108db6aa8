"""The typed tables of a configuration file: ``[vehicle]`` (:class:`VehicleParams`, the paper's Table 1),
``[design]`` (:class:`DesignSpec`), ``[controller]`` (:class:`ControllerSpec`) and ``[can]``
(:class:`CanConfig`), each a frozen dataclass whose fields carry their unit and bounds
(:func:`suspension_core.schema.field`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from suspension_core.schema import field

__all__ = ["VehicleParams", "DesignSpec", "ControllerSpec", "CanConfig"]


@dataclass(frozen=True)
class VehicleParams:
    """Half-car parameters, SI units (Pang et al. 2019, Table 1).

    Examples
    --------
    >>> p = VehicleParams(ms=690.0, Iy=1222.0, muf=40.0, mur=45.0, a=1.3, b=1.5, kf=18000.0,
    ...                   kr=22000.0, cf=1000.0, cr=1000.0, ktf=200000.0, ktr=200000.0, g=9.8,
    ...                   speed_kmh=45.0)
    >>> round(p.static_tyre_loads(p.ms)[0], 1)
    4014.5
    """

    ms: float = field(unit="kg", gt=0, doc="nominal body (sprung) mass")
    Iy: float = field(unit="kg m^2", gt=0, doc="body pitch inertia")
    muf: float = field(unit="kg", gt=0, doc="front unsprung mass")
    mur: float = field(unit="kg", gt=0, doc="rear unsprung mass")
    a: float = field(unit="m", gt=0, doc="CG to front axle")
    b: float = field(unit="m", gt=0, doc="CG to rear axle")
    kf: float = field(unit="N/m", gt=0, doc="front suspension stiffness")
    kr: float = field(unit="N/m", gt=0, doc="rear suspension stiffness")
    cf: float = field(unit="N s/m", ge=0, doc="front suspension damping")
    cr: float = field(unit="N s/m", ge=0, doc="rear suspension damping")
    ktf: float = field(unit="N/m", gt=0, doc="front tyre stiffness")
    ktr: float = field(unit="N/m", gt=0, doc="rear tyre stiffness")
    g: float = field(unit="m/s^2", gt=0, doc="gravitational acceleration")
    speed_kmh: float = field(unit="km/h", gt=0, le=300, doc="forward speed")

    @property
    def speed(self) -> float:
        """Forward speed in m/s."""
        return self.speed_kmh / 3.6

    @property
    def wheelbase(self) -> float:
        """a + b in m."""
        return self.a + self.b

    @property
    def preview_delay(self) -> float:
        """Wheelbase preview time d = (a + b)/v in s."""
        return self.wheelbase / self.speed

    def static_tyre_loads(self, ms: float | None = None) -> tuple[float, float]:
        """Static tyre loads (Ftf, Ftr) in N for body mass ``ms`` (default: nominal), paper eq. 4."""
        m = self.ms if ms is None else ms
        L = self.wheelbase
        return ((self.b * m * self.g + L * self.muf * self.g) / L,
                (self.a * m * self.g + L * self.mur * self.g) / L)

    def with_mass(self, ms: float) -> VehicleParams:
        """A copy with another body mass (same inertia, as in the paper's polytope)."""
        from dataclasses import replace

        return replace(self, ms=ms)

    @property
    def q2_default(self) -> float:
        """The paper's pitch weight q2/q1 = sqrt(a b)."""
        return math.sqrt(self.a * self.b)


@dataclass(frozen=True)
class DesignSpec:
    """What the robust H-infinity / generalised-H2 design must meet (paper Section 4).

    ``w_l2_bound`` is the largest road-velocity energy ||w||_2 (m/s * sqrt(s)) for which the
    constraint outputs z2 (deflection/zmax, tyre-load ratio, u/umax) must stay below 1; ``"none"``
    drops the generalised-H2 rows (then |u| <= umax is not certified either).
    """

    tau_min_ms: float = field(unit="ms", ge=0, doc="smallest actuator delay")
    tau_max_ms: float = field(unit="ms", gt=0, le=1000, doc="largest actuator delay")
    ms_min: float = field(unit="kg", gt=0, doc="lightest body mass of the polytope")
    ms_max: float = field(unit="kg", gt=0, doc="heaviest body mass of the polytope")
    q1: float = field(gt=0, doc="weight on body heave acceleration")
    q2: float = field(gt=0, doc="weight on pitch acceleration (paper: q1 sqrt(ab))")
    zmax: float = field(unit="m", gt=0, doc="suspension travel limit")
    umax: float = field(unit="N", gt=0, doc="actuator force limit")
    w_l2_bound: float | str = field(unit="m/s sqrt(s)", doc="road-velocity energy bound for the GH2 rows, or 'none'")

    @property
    def tau_min(self) -> float:
        return self.tau_min_ms * 1e-3

    @property
    def tau_max(self) -> float:
        return self.tau_max_ms * 1e-3

    @property
    def gh2(self) -> bool:
        return self.w_l2_bound != "none"


@dataclass(frozen=True)
class ControllerSpec:
    """How the controller runs on the ECU."""

    Ts_ms: float = field(unit="ms", gt=0, le=100, doc="controller sample period")

    @property
    def Ts(self) -> float:
        return self.Ts_ms * 1e-3


@dataclass(frozen=True)
class CanConfig:
    """Bus timing: bitrates, frame rate and the load limit, and the hardware opt-in (the ``[can]`` table).

    The load limit is checked against the DBC's frames by :func:`can_bus.busload.check_bus_load`, which
    the CLI runs on every configuration it loads and the bus factory on every bus it opens.
    """

    bitrate_bps: int = field(unit="bit/s", gt=0, le=1_000_000, doc="nominal (arbitration) bitrate")
    rate_hz: float = field(unit="Hz", gt=0, le=10_000, doc="controller frame rate")
    max_bus_load: float = field(gt=0, le=0.6, doc="refuse configurations above this worst-case load (<= 60 %)")
    fd: bool = field(default=True, doc="CAN FD bus (the DBC's 48-byte sensor frame needs it)")
    data_bitrate_bps: int = field(unit="bit/s", gt=0, le=8_000_000, default=2_000_000,
                                  doc="CAN FD data-phase bitrate (bit-rate switch)")
    allow_hardware: bool = field(default=False,
                                 doc="a real CAN adapter (pcan, kvaser, can0, ...) may carry the firmware's actuator "
                                     "commands (the CLI's --allow-hardware); network transports are refused anyway")
