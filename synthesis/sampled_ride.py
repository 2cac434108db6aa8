"""Sampled-data ride prediction: the stationary RMS that the HIL measures at its sample instants.

:func:`synthesis.comfort.predicted_ride` models the ECU as a continuous controller: the sample and hold enters
only as a delay, and the preview filter is driven by the continuous road velocity.  The HIL and the ECU are
different.  The ECU reads the front road velocity ``RoadVelF`` once per period ``Ts`` and runs the ZOH filter
``eta[k+1] = Ad eta[k] + Bd dzrf(k Ts)``.  The HIL road (:class:`vehicle.road.RandomRoad`) is piecewise linear
on a grid of step ``dx``, so its velocity is piecewise constant over ``h = dx/v`` s and has content up to
about ``1/h`` (3.6 kHz at 130 km/h with ``dx = 0.01 m``).  When ``h < Ts``, the samples fold that content
into the ECU's band, and the preview path feeds it to the actuators as noise.  Each sample has variance
``sigma^2 = v^2 (2 pi n0)^2 G0 / (2 dx)``; a white road held over ``Ts`` would give ``v Ts/dx`` times less
(3.6 at 130 km/h, 1.25 at 45 km/h, 0.56 at 20 km/h).

:func:`sampled_ride` is exact for this loop at a constant delay:

* the true half-car in continuous time;
* the exact wheelbase delay ``e^{-s d}`` of the rear road;
* the HIL's road spectrum (:func:`held_road_velocity_psd`);
* ``u[k] = K [x(k Ts); eta[k]]``;
* the force applied over ``[k Ts + tau, (k + 1) Ts + tau)`` (ZOH, delay ``tau = (m + f) Ts``: the
  fractional-step :func:`synthesis.discretize.delayed_zoh`);
* every output read at the sample instants, as the HIL records them.

Let one frequency ``nu`` of the road be ``w(t) = e^{j 2 pi nu t}``. The samples are then a discrete exponential
at ``z = e^{j 2 pi nu Ts}``, and the sampled output is ``T(nu) z^k`` with::

    T(nu) = Cy Px(nu) + Gy(z) Q(z) [Kx Px(nu) + Keta Hd(z)],    Q = (I - Kx Gx(z))^-1

Here ``Px = (j 2 pi nu I - A)^-1 B1 [1; e^{-j 2 pi nu d}]`` is the car's response to the road,
``Gx(z) = (zI - Phi)^-1 (Gamma0 z^-m + Gamma1 z^-m-1)`` the sampled car's response to the commands, and
``Gy = Cy Gx + Dy z^-j`` the output's (``j`` the command in force at the sample instant).
``Hd = (zI - Ad)^-1 Bd`` is the ECU's filter.  Road components at different ``nu`` are uncorrelated, so
``E y[k]^2 = int |T(nu)|^2 S(nu) d nu`` over all ``nu``.  The integral is folded onto the base band
``|f| < 1/(2 Ts)`` with ``nu = f + i/Ts``.  The periodic part ``b = Gy Q Keta Hd`` multiplies the full alias
sum ``sum_i S(f + i/Ts)``, which :func:`road_sample_psd` gives in closed form (Poisson summation of the road's
autocovariance at ``k Ts``).  The aperiodic part ``a_i = Cy Px + Gy Q Kx Px`` decays at least as fast as
``1/nu``, and ``n_alias`` images on either side carry it.

Not modelled: force saturation, fixed-point and CAN quantisation, a time-varying delay (average the mean
squares over the delays of a run), the start-up transient of a finite record.

Examples
--------
>>> import numpy as np
>>> f = np.array([100.0])
>>> s_cont = held_road_velocity_psd(f, "B", 36.11, dx=1e-6)     # fine grid: the continuous road
>>> bool(abs(s_cont[0] / 4.5619e-4 - 1) < 1e-3)
True
"""

from __future__ import annotations

import logging
import math

import numpy as np

from suspension_core.params import DesignSpec, VehicleParams
from synthesis.comfort import RIDE_KEYS, RideResponse, ride_output_maps
from synthesis.discretize import delayed_zoh, preview_filter_zoh
from vehicle.halfcar import half_car
from vehicle.road import N0, N00_DEFAULT, iso8608_g0

__all__ = ["ROAD_DX", "held_road_velocity_psd", "road_velocity_autocovariance", "road_sample_psd", "sampled_ride_psd",
           "sampled_ride"]

log = logging.getLogger(__name__)

#: m, the grid step of the HIL's random road (the default ``dx`` of :meth:`vehicle.road.RandomRoad.generate`)
ROAD_DX = 0.01


def _ou(road_class: str, dx: float, n00: float) -> tuple[float, float]:
    """``(sigma_z^2, phi)`` of the road's AR(1) samples on the grid (:meth:`vehicle.road.RandomRoad.generate`)."""
    var = math.pi * N0**2 * iso8608_g0(road_class) / (2.0 * n00)
    return var, math.exp(-2.0 * math.pi * n00 * dx)


def held_road_velocity_psd(f: np.ndarray, road_class: str = "B", speed: float = 12.5, *, dx: float = ROAD_DX,
                           n00: float = N00_DEFAULT) -> np.ndarray:
    """Two-sided PSD (m^2/s^2 per Hz) at ``f`` Hz of the HIL road's front velocity.

    That velocity is ``v (z[i+1] - z[i])/dx`` over the ``i``-th grid interval of ``h = dx/v`` s.  The
    ``z[i]`` are AR(1) samples with ``phi = e^{-2 pi n00 dx}``.  Averaged over the grid's phase::

        S(f) = h sinc^2(f h) (v/dx)^2 |e^{j theta} - 1|^2 sigma_e^2 / |1 - phi e^{-j theta}|^2,  theta = 2 pi f h

    Here ``sigma_e^2 = sigma_z^2 (1 - phi^2)``.  Below ``1/h`` this is half the continuous model's
    one-sided PSD (:func:`synthesis.comfort.road_velocity_psd`).
    """
    f = np.asarray(f, dtype=float)
    var, phi = _ou(road_class, dx, n00)
    h = dx / speed
    th = 2.0 * math.pi * f * h
    e = np.exp(1j * th)
    ratio = np.abs(e - 1.0) ** 2 / np.abs(1.0 - phi / e) ** 2
    return np.asarray(h * np.sinc(f * h) ** 2 * (speed / dx) ** 2 * var * (1.0 - phi**2) * ratio)


def road_velocity_autocovariance(lag: np.ndarray, road_class: str = "B", speed: float = 12.5, *,
                                 dx: float = ROAD_DX, n00: float = N00_DEFAULT) -> np.ndarray:
    """Autocovariance (m^2/s^2) at lag ``lag`` s of the process of :func:`held_road_velocity_psd`.

    This is the grid sequence's covariance ``R_c[n]``, interpolated linearly between the knots ``n h``:
    ``R_c[0] = 2 (v/dx)^2 sigma_z^2 (1 - phi)``, and for ``n != 0``
    ``R_c[n] = -(v/dx)^2 sigma_z^2 (1 - phi)^2 phi^(|n| - 1)``.
    """
    var, phi = _ou(road_class, dx, n00)
    x = np.abs(np.asarray(lag, dtype=float)) * speed / dx
    n0 = np.floor(x)
    r = x - n0

    def rc(n: np.ndarray) -> np.ndarray:
        tail = -var * (1.0 - phi) ** 2 * phi ** np.maximum(n - 1.0, 0.0)
        return np.where(n == 0, 2.0 * var * (1.0 - phi), tail)

    return np.asarray((speed / dx) ** 2 * ((1.0 - r) * rc(n0) + r * rc(n0 + 1.0)))


def road_sample_psd(f: np.ndarray, road_class: str, speed: float, Ts: float, *, dx: float = ROAD_DX,
                    n00: float = N00_DEFAULT) -> np.ndarray:
    """The alias sum ``sum_i S(f + i/Ts)`` of :func:`held_road_velocity_psd`, in closed form.

    By Poisson summation it equals ``Ts sum_k R(k Ts) e^{-j 2 pi f k Ts}``, with ``R`` from
    :func:`road_velocity_autocovariance`.  The lags up to two grid intervals are summed term by term.
    Beyond them ``R`` is the linear interpolation of ``phi^(lag/h - 1)`` between the knots; the sum takes
    it as that exponential, a geometric series (relative error ``(2 pi n00 dx)^2/8``, 6e-8 for the
    defaults).  Its integral over ``|f| < 1/(2 Ts)`` is the variance of the samples ``dzrf(k Ts)``.
    """
    f = np.asarray(f, dtype=float)
    var, phi = _ou(road_class, dx, n00)
    h = dx / speed
    k1 = int(math.floor(2.0 * h / Ts)) + 1            # first lag summed as the geometric tail (lag > 2 h)
    k = np.arange(0, k1, dtype=float)
    R = road_velocity_autocovariance(k * Ts, road_class, speed, dx=dx, n00=n00)
    om = 2.0 * math.pi * f * Ts
    out = R[0] + 2.0 * np.cos(np.multiply.outer(om, k[1:])) @ R[1:]
    c = -(speed / dx) ** 2 * var * (1.0 - phi) ** 2 / phi
    rho = phi ** (Ts / h)
    e = np.exp(1j * om)
    out = out + 2.0 * np.real(c * rho**k1 * e**k1 / (1.0 - rho * e))
    return np.asarray(Ts * out)


def sampled_ride_psd(vehicle: VehicleParams, K: np.ndarray | None, tau: float, ms: float, *, Ts: float,
                     road_class: str = "B", speed: float | None = None, dx: float = ROAD_DX,
                     n00: float = N00_DEFAULT, preview_filter: tuple[np.ndarray, np.ndarray] | None = None,
                     n_alias: int = 40, n_freq: int = 1500, f_min: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """``(f, P)``: the one-sided PSD ``P`` (shape ``(len(f), 8)``, per Hz) of the sample sequences of
    :data:`synthesis.comfort.RIDE_KEYS` on the log grid ``f`` from ``f_min`` to ``1/(2 Ts)``; its integral is
    the mean square of :func:`sampled_ride`, whose arguments these are.

    Raises
    ------
    ValueError
        ``K`` not of shape (2, 8) or (2, 10).
    """
    v = vehicle.speed if speed is None else float(speed)
    d = vehicle.wheelbase / v
    car = half_car(vehicle, ms, q1=1.0, q2=1.0, zmax=1.0, umax=1.0, static_mass=vehicle.ms)
    A, B1, B2 = car.A, car.B1, car.B2
    Cy, Dy = ride_output_maps(vehicle, car)
    fb = np.logspace(math.log10(f_min), math.log10(0.5 / Ts), n_freq)
    nus = fb[:, None] + np.arange(-n_alias, n_alias + 1)[None] / Ts            # (F, I)
    S = held_road_velocity_psd(nus, road_class, v, dx=dx, n00=n00)
    # the car's response to the road, by its modes (A has distinct eigenvalues)
    lam, V = np.linalg.eig(A)
    s = 2j * math.pi * nus
    W = np.linalg.solve(V, B1)                                                  # (8, 2) modal road inputs
    modal = (W[None, None, :, 0] + W[None, None, :, 1] * np.exp(-s * d)[..., None]) / (s[..., None] - lam)
    Px = modal @ V.T                                                            # (F, I, 8)
    a = Px @ Cy.T                                                               # (F, I, 8 outputs)
    b = np.zeros((fb.size, 8), complex)
    if K is not None and np.any(K):
        K = np.asarray(K, dtype=float)
        if K.ndim != 2 or K.shape[0] != 2 or K.shape[1] not in (8, 10):
            raise ValueError(f"gain of shape {K.shape}: expected (2, 8) or (2, 10)")
        Phi, m, G0, G1 = delayed_zoh(A, B2, Ts, tau)
        frac = tau / Ts - m
        # the command in force at a sample instant: one issued before it (u[k] itself is not yet computed)
        j = m + 1 if (frac > 1e-12 or m == 0) else m
        z = np.exp(2j * math.pi * fb * Ts)[:, None, None]
        Gx = np.linalg.solve(z * np.eye(8) - Phi, G0 * z ** (-m) + G1 * z ** (-m - 1))   # (F, 8, 2)
        Gy = Cy @ Gx + Dy * z ** (-j)
        Kx = K[:, :8]
        GQ = Gy @ np.linalg.inv(np.eye(2) - Kx @ Gx)                            # (F, 8, 2)
        a = a + np.einsum("fok,fik->fio", GQ, Px @ Kx.T)
        if K.shape[1] == 10:
            Ad, Bd = preview_filter_zoh(vehicle.preview_delay, Ts) if preview_filter is None else \
                (np.asarray(x, dtype=float) for x in preview_filter)
            Hd = np.linalg.solve(z[..., :1] * np.eye(2) - Ad, np.broadcast_to(Bd, (fb.size, 2, 1)))
            b = (GQ @ (K[:, 8:] @ Hd))[..., 0]
    Sall = road_sample_psd(fb, road_class, v, Ts, dx=dx, n00=n00)
    two_sided = (np.sum(np.abs(a) ** 2 * S[..., None], axis=1)
                 + 2.0 * np.real(np.conj(b) * np.sum(a * S[..., None], axis=1)) + np.abs(b) ** 2 * Sall[:, None])
    return fb, 2.0 * two_sided                                                  # both halves of the base band


def sampled_ride(vehicle: VehicleParams, spec: DesignSpec, K: np.ndarray | None, tau: float, ms: float, *,
                 Ts: float, road_class: str = "B", speed: float | None = None, dx: float = ROAD_DX,
                 n00: float = N00_DEFAULT, preview_filter: tuple[np.ndarray, np.ndarray] | None = None,
                 n_alias: int = 40, n_freq: int = 1500, f_min: float = 0.01) -> RideResponse:
    """Stationary RMS of :data:`synthesis.comfort.RIDE_KEYS` at the sample instants ``k Ts``, for the sampled
    loop on the HIL's road (module notes).

    Parameters
    ----------
    vehicle, spec, ms
        as :func:`synthesis.comfort.predicted_ride` (``spec`` is not used; it keeps the signature); ``ms`` is
        the true body mass.
    K : ndarray (2, 8) or (2, 10), or None
        SI gain on ``[x, eta]`` (10 columns, the ECU's filter) or ``x``; None (or zeros): the passive car.
    tau : float
        constant actuator delay, s, from the sample to the force.  The ECU's sample and hold is modelled
        exactly, so this is the HIL's ``tau``, not ``tau + Ts``.
    Ts : float
        ECU sample period, s.
    road_class, speed
        ISO 8608 class; road speed in m/s (default ``vehicle.speed``; the wheelbase delay follows it).
    dx, n00
        the road's grid step (m) and spatial cut-off (1/m), as :meth:`vehicle.road.RandomRoad.generate`.
    preview_filter : (Ad, Bd), optional
        the ECU's *discrete* filter.  Default: the ZOH Pade filter of ``vehicle.preview_delay``, as
        :func:`codegen.export.load_design` exports it.
    n_alias, n_freq, f_min
        images of the base band on either side, and the log grid of the base band, ``f_min`` to ``1/(2 Ts)``.

    Returns
    -------
    RideResponse
        ``rms`` per key; ``weighted`` is empty (the ISO 2631 weightings are analogue filters).

    Raises
    ------
    ValueError
        ``K`` not of shape (2, 8) or (2, 10).
    """
    f, P = sampled_ride_psd(vehicle, K, tau, ms, Ts=Ts, road_class=road_class, speed=speed, dx=dx, n00=n00,
                            preview_filter=preview_filter, n_alias=n_alias, n_freq=n_freq, f_min=f_min)
    ms2 = np.trapezoid(P, f, axis=0)
    rms = {k: float(math.sqrt(max(x, 0.0))) for k, x in zip(RIDE_KEYS, ms2)}
    v = vehicle.speed if speed is None else float(speed)
    log.debug("sampled ride at %.4g m/s, tau %.4g ms: %s", v, tau * 1e3, rms)
    return RideResponse(tau=float(tau), ms=float(ms), road_class=road_class, speed=float(v), rms=rms)
