"""Ride comfort in the frequency domain: RMS on an ISO 8608 road and the H2 norm, with exact delays.

Two independent checks that use neither the LMIs nor a Pade approximant of the *actuator* delay:

* :func:`predicted_ride` - the RMS of body heave / pitch acceleration (optionally ISO 2631 Wk / We
  weighted), suspension deflection, tyre load and actuator force that a gain ``K`` produces on an
  ISO 8608 random road, for a **constant** actuator delay ``tau`` and body mass ``ms``.  The rear
  wheel sees the front road **exactly** delayed by the wheelbase time ``d`` (``e^{-j omega d}``), as in
  the HIL plant emulator; the controller's preview filter (the Pade model ``eta``) is driven by the
  front road velocity, as on the ECU.  So this is the stationary RMS the HIL run estimates from a
  finite record (up to the 1 ms sample-and-hold, which ``extra_delay`` can add as ``Ts/2``).  The ECU's
  sampling of the road is not in it.  The HIL road has content above the ECU's Nyquist frequency, and the
  samples fold it into the preview path: at 130 km/h that doubles the pitch.
  :func:`synthesis.sampled_ride.sampled_ride` is the sampled-data prediction that carries it.
* :func:`h2_norm` - the H2 norm from the design model's input ``w`` to ``z1`` (the quantity the mixed
  design bounds), ``||H||_2^2 = (1/pi) int_0^inf ||H(j omega)||_F^2 d omega`` with the exact
  ``e^{-j omega tau}``.  Meaningful only for a stable loop (see :func:`synthesis.certificate.delay_stability`).

Road model (see :mod:`vehicle.road`): the one-sided PSD of the front road **velocity** at temporal
frequency ``f`` is ``(2 pi f)^2 G0 n0^2 v / (f^2 + (n00 v)^2)``, i.e. white at
``(2 pi n0)^2 G0 v`` above ``f0 = n00 v`` (0.14 Hz at 45 km/h).  The design's H2 objective takes ``w``
white; that is this road to within the sub-0.14 Hz roll-off.

Examples
--------
>>> from suspension_core.config import load_config
>>> cfg = load_config()
>>> r = predicted_ride(cfg.vehicle, cfg.design, None, 0.0, cfg.vehicle.ms)   # uncontrolled
>>> 0.2 < r.rms["d2zc"] < 0.5
True
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from suspension_core.params import DesignSpec, VehicleParams
from synthesis.polytope import model_at
from vehicle.halfcar import PreviewModel, half_car, pade_filter
from vehicle.road import N0, N00_DEFAULT, iso8608_g0

__all__ = ["RIDE_KEYS", "RideResponse", "road_velocity_psd", "ride_output_maps", "ride_frequency_response",
           "predicted_ride", "h2_norm", "ride_grid"]

log = logging.getLogger(__name__)

#: outputs of :func:`ride_frequency_response`, in order
RIDE_KEYS = ("d2zc", "d2phi", "defl_f", "defl_r", "tyre_f", "tyre_r", "u_f", "u_r")


def ride_grid(f_min: float = 0.01, f_max: float = 500.0, n: int = 6000) -> np.ndarray:
    """The default frequency grid (Hz) for the RMS integrals (log-spaced)."""
    return np.logspace(math.log10(f_min), math.log10(f_max), n)


def road_velocity_psd(f: np.ndarray, road_class: str = "B", speed: float = 12.5,
                      n00: float = N00_DEFAULT) -> np.ndarray:
    """One-sided PSD of the front road vertical velocity (m^2/s^2 per Hz) at ``f`` Hz (module notes)."""
    f = np.asarray(f, dtype=float)
    g0 = iso8608_g0(road_class)
    return (2 * math.pi * f) ** 2 * g0 * N0**2 * speed / (f**2 + (n00 * speed) ** 2)


def ride_output_maps(vehicle: VehicleParams, car) -> tuple[np.ndarray, np.ndarray]:
    """``(Cy, Dy)``: :data:`RIDE_KEYS` as ``Cy x + Dy u`` of the half-car ``car``'s state ``x`` and applied force
    ``u`` (body heave / pitch acceleration, the two deflections, the tyre-load ratios ``kt (zu - zr)/Ft`` at the
    static loads of ``vehicle.ms``, the two forces): the one output map of the continuous and the sampled-data
    ride predictions (:mod:`synthesis.sampled_ride`)."""
    Ft = vehicle.static_tyre_loads(vehicle.ms)
    Cy = np.zeros((8, 8))
    Dy = np.zeros((8, 2))
    Cy[0:2], Dy[0:2] = car.Cacc, car.Dacc
    Cy[2, 0] = Cy[3, 1] = 1.0
    Cy[4, 4], Cy[5, 5] = vehicle.ktf / Ft[0], vehicle.ktr / Ft[1]
    Dy[6:8] = np.eye(2)
    return Cy, Dy


def ride_frequency_response(vehicle: VehicleParams, spec: DesignSpec, K: np.ndarray | None, tau: float,
                            ms: float, f: np.ndarray, *, preview: bool | None = None,
                            speed: float | None = None, wheelbase: str = "exact",
                            preview_filter: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Response of :data:`RIDE_KEYS` to the front road velocity on the true half-car, with the exact actuator
    delay: the one closed-loop ride kernel (the ride prediction here, the report's Fig. 2-3 in
    :mod:`studies.figures`).

    With ``x`` the car's state, ``e = e^{-s tau}`` and the ECU's preview filter ``Heta = (s I - Aeta)^-1 Beta``
    driven by the front road velocity ``w``::

        (s I - A - e B2 Kx) x = B1 [1; r(s)] w + e B2 Keta Heta w,   u = e (Kx x + Keta Heta w)

    where the rear input ``r(s)`` is the exact wheelbase delay ``e^{-s d}``, ``d = (a + b)/v``
    (``wheelbase="exact"``, as the HIL plant), or its Pade model (``wheelbase="pade"``: then
    ``sqrt(q1^2 |H_zc|^2 + q2^2 |H_phi|^2)`` is the design model's
    :func:`synthesis.certificate.sigma_max_response`).

    Returns an array of shape ``(len(f), 8)``: body heave / pitch acceleration (SI, unweighted),
    deflections (m), tyre-load ratios ``kt (zu - zr)/Ft`` and forces (N), per unit front road velocity.
    ``K`` of 10 columns acts on ``[x, eta]`` (the ECU's Pade filter driven by the front road velocity),
    8 columns on ``x``; ``None`` (or zeros) is the passive car.  ``preview_filter = (A_eta, B_eta)`` replaces the
    ECU's filter (default: the Pade filter of ``vehicle.preview_delay``), e.g. the continuous equivalent of a
    speed schedule's interpolated filter (:func:`synthesis.schedule_design.ecu_filter`).

    Raises
    ------
    ValueError
        ``K`` not of shape (2, 8) or (2, 10); ``wheelbase`` not ``"exact"`` or ``"pade"``.
    """
    if K is not None:
        K = np.asarray(K, dtype=float)
        if K.ndim != 2 or K.shape[0] != 2 or K.shape[1] not in (8, 10):
            raise ValueError(f"gain of shape {K.shape}: expected (2, 8) or (2, 10)")
    if wheelbase not in ("exact", "pade"):
        raise ValueError(f"wheelbase = {wheelbase!r}: expected 'exact' or 'pade'")
    v = vehicle.speed if speed is None else speed
    d = vehicle.wheelbase / v
    car = half_car(vehicle, ms, q1=1.0, q2=1.0, zmax=1.0, umax=1.0, static_mass=vehicle.ms)
    s = 2j * math.pi * np.asarray(f, dtype=float)
    N = len(s)
    n = 8
    if wheelbase == "exact":
        rear = np.exp(-s * d)
    else:
        Ad, Bd, Cd, Dd = pade_filter(d)
        Hd = np.linalg.solve(s[:, None, None] * np.eye(2) - Ad[None], np.broadcast_to(Bd.astype(complex), (N, 2, 1)))
        rear = (Cd @ Hd)[:, 0, 0] + Dd
    r = np.stack([np.ones(N, complex), rear], axis=-1)            # (N, 2) [dzrf, dzrr] per unit dzrf
    bw = (car.B1[None] @ r[..., None])[..., 0]                    # (N, 8)
    R = s[:, None, None] * np.eye(n) - car.A[None]
    if K is None or not np.any(K):
        X = np.linalg.solve(R, bw[..., None])[..., 0]
        U = np.zeros((N, 2), complex)
    else:
        K = np.asarray(K, dtype=float)
        pv = K.shape[1] == 10 if preview is None else preview
        Kx = K[:, :8]
        e = np.exp(-s * tau)[:, None, None]
        if pv:
            if preview_filter is None:
                Ae, Be, _, _ = pade_filter(vehicle.preview_delay)   # the ECU's filter (nominal speed)
            else:
                Ae, Be = (np.asarray(x, dtype=float) for x in preview_filter)
            eta = np.linalg.solve(s[:, None, None] * np.eye(2) - Ae[None], np.broadcast_to(Be, (N, 2, 1)))
            ue = (K[:, 8:][None] @ eta)[..., 0]                     # (N, 2) feed-forward part
        else:
            ue = np.zeros((N, 2), complex)
        M = R - e * (car.B2 @ Kx)[None]
        rhs = bw + (e * car.B2[None] @ ue[..., None])[..., 0]
        X = np.linalg.solve(M, rhs[..., None])[..., 0]
        U = (e[..., 0] * ((Kx[None] @ X[..., None])[..., 0] + ue))
    Cy, Dy = ride_output_maps(vehicle, car)
    return (Cy[None] @ X[..., None])[..., 0] + (Dy[None] @ U[..., None])[..., 0]


@dataclass(frozen=True)
class RideResponse:
    """Stationary RMS values predicted by :func:`predicted_ride` (keys :data:`RIDE_KEYS`)."""

    tau: float
    ms: float
    road_class: str
    speed: float
    rms: dict = field(default_factory=dict)
    weighted: dict = field(default_factory=dict)


def predicted_ride(vehicle: VehicleParams, spec: DesignSpec, K: np.ndarray | None, tau: float, ms: float, *,
                   road_class: str = "B", speed: float | None = None, extra_delay: float = 0.0,
                   f: np.ndarray | None = None,
                   preview_filter: tuple[np.ndarray, np.ndarray] | None = None) -> RideResponse:
    """Stationary RMS on an ISO 8608 road for the delayed loop (module notes).

    ``weighted`` holds the ISO 2631-1 Wk-weighted heave and We-weighted pitch RMS; ``preview_filter`` as in
    :func:`ride_frequency_response`.
    """
    from vehicle.metrics import WE, WK

    v = vehicle.speed if speed is None else speed
    ff = ride_grid() if f is None else np.asarray(f, dtype=float)
    H = ride_frequency_response(vehicle, spec, K, tau + extra_delay, ms, ff, speed=v, preview_filter=preview_filter)
    S = road_velocity_psd(ff, road_class, v)
    P = np.abs(H) ** 2 * S[:, None]
    ms2 = np.trapezoid(P, ff, axis=0)
    rms = {k: float(math.sqrt(x)) for k, x in zip(RIDE_KEYS, ms2)}
    wk = np.abs(WK.response(ff)) ** 2
    we = np.abs(WE.response(ff)) ** 2
    weighted = {"d2zc_Wk": float(math.sqrt(np.trapezoid(P[:, 0] * wk, ff))),
                "d2phi_We": float(math.sqrt(np.trapezoid(P[:, 1] * we, ff)))}
    return RideResponse(tau=float(tau), ms=float(ms), road_class=road_class, speed=float(v), rms=rms,
                        weighted=weighted)


def h2_norm(model: PreviewModel, K: np.ndarray, tau: float, *, omega_max: float = 1e5,
            n: int = 20000) -> float:
    """H2 norm from ``w`` to ``z1`` of the delayed design model (exact ``e^{-j omega tau}``).

    ``||H||_2^2 = (1/pi) int_0^inf ||H(j omega)||_F^2 d omega`` on a log grid up to ``omega_max``, plus the
    analytic ``1/omega^2`` tail.  The loop must be stable for this to be a norm.
    """
    from synthesis.certificate import closed_loop_response

    w = np.logspace(-3, math.log10(omega_max), n)
    H = closed_loop_response(model, np.asarray(K, float), np.array([float(tau)]), w)[0]
    F2 = np.sum(np.abs(H) ** 2, axis=(-2, -1))
    total = np.trapezoid(F2, w) + F2[-1] * w[-1]          # tail ~ c/omega^2: int = c/omega_max
    return float(math.sqrt(total / math.pi))


def worst_h2(vehicle: VehicleParams, spec: DesignSpec, K: np.ndarray, taus: Sequence[float],
             masses: Sequence[float], preview: bool = True) -> tuple[float, float, float]:
    """Largest :func:`h2_norm` over a grid of constant delays and masses: ``(norm, tau, ms)``."""
    best = (-1.0, math.nan, math.nan)
    for m in masses:
        model = model_at(vehicle, spec, m, preview)
        for t in taus:
            h = h2_norm(model, K, t)
            if h > best[0]:
                best = (h, float(t), float(m))
    return best
