"""Discretisation for the ECU: the preview filter by zero-order hold, and the sampled-data check of
the loop ``u[k] = K xg[k]`` with the actuator delay handled exactly for fractional delays.

With ``tau = (m + f) Ts``, ``0 <= f < 1``, the ZOH-sampled plant sees
``x[k+1] = Phi x[k] + Gamma0 u[k-m] + Gamma1 u[k-m-1]`` with
``Gamma0 = int_0^{(1-f)Ts} e^{A s} ds B`` and ``Gamma1 = e^{A (1-f) Ts} int_0^{f Ts} e^{A s} ds B``
(the standard augmentation, e.g. Astrom & Wittenmark, Computer-Controlled Systems, sec. 2.3).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

from suspension_core.errors import ConfigError
from vehicle.halfcar import PreviewModel, pade_filter

__all__ = ["zoh", "preview_filter_zoh", "delayed_zoh", "closed_loop_matrix", "SampledDataReport",
           "sampled_data_check", "response_continuous", "response_sampled", "rms_continuous", "rms_sampled",
           "compare_continuous_sampled", "check_gain_sampled"]

log = logging.getLogger(__name__)


def zoh(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation ``(e^{Ah}, int_0^h e^{As} ds B)`` via one matrix exponential."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = sla.expm(M * h)
    return E[:n, :n], E[:n, n:]


def preview_filter_zoh(d: float, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """The Pade preview filter ``deta = A_eta eta + B_eta dzrf`` sampled with ZOH at ``Ts``:
    ``eta[k+1] = Ad eta[k] + Bd dzrf[k]``."""
    Ae, Be, _, _ = pade_filter(d)
    return zoh(Ae, Be, Ts)


def delayed_zoh(A: np.ndarray, B: np.ndarray, Ts: float, tau: float) -> tuple[np.ndarray, int, np.ndarray, np.ndarray]:
    """``(Phi, m, Gamma0, Gamma1)`` of the ZOH-sampled plant with input delay ``tau = (m + f) Ts``."""
    m = int(math.floor(tau / Ts + 1e-12))
    f = tau / Ts - m
    if f < 1e-12:
        f = 0.0
    Phi, _ = zoh(A, B, Ts)
    _, G0 = zoh(A, B, (1.0 - f) * Ts)
    E1, _ = zoh(A, B, (1.0 - f) * Ts)
    _, Gf = zoh(A, B, f * Ts) if f > 0 else (None, np.zeros_like(B))
    return Phi, m, G0, E1 @ Gf


def closed_loop_matrix(model: PreviewModel, K: np.ndarray, Ts: float, tau: float) -> np.ndarray:
    """Closed-loop transition matrix of ``u[k] = K xg[k]`` on the ZOH-sampled design model with input
    delay ``tau``; the augmented state is ``[xg[k], u[k-1], ..., u[k-m-1]]``."""
    n, nu = model.Bg2.shape
    Phi, m, G0, G1 = delayed_zoh(model.Ag, model.Bg2, Ts, tau)
    L = m + 1  # stored past inputs u[k-1] ... u[k-m-1]
    N = n + L * nu
    F = np.zeros((N, N))
    F[:n, :n] = Phi
    # x[k+1] = Phi x + G0 u[k-m] + G1 u[k-m-1], with u[k] = K x[k]
    def u_block(j: int) -> slice:  # slot of u[k-j], j = 1..L
        return slice(n + (j - 1) * nu, n + j * nu)
    if m == 0:
        F[:n, :n] += G0 @ K
    else:
        F[:n, u_block(m)] += G0
    F[:n, u_block(m + 1)] += G1
    # shift register: u[k] -> slot 1, slot j -> slot j+1
    F[u_block(1), :n] = K
    for j in range(1, L):
        F[u_block(j + 1), u_block(j)] = np.eye(nu)
    return F


@dataclass(frozen=True)
class SampledDataReport:
    """Outcome of the sampled-data check."""

    Ts: float
    taus: tuple[float, ...] = field(repr=False)
    masses: tuple[float, ...]
    worst_radius: float
    worst_tau: float
    worst_ms: float
    hinf_continuous: float
    hinf_sampled: float
    rms_continuous: float
    rms_sampled: float
    hinf_sampled_worst: float = math.nan
    gamma: float = math.nan

    @property
    def passed(self) -> bool:
        ok = self.worst_radius < 1.0
        if math.isfinite(self.gamma):
            ok = ok and self.hinf_sampled_worst <= self.gamma
        return ok


def sampled_data_check(models_by_mass: dict[float, PreviewModel], K: np.ndarray, Ts: float,
                       tau_min: float, tau_max: float, n_tau: int = 101) -> SampledDataReport:
    """Spectral radius of the sampled closed loop for every constant delay on a fine grid over
    ``[tau_min, tau_max]`` at every given mass; refuses (``ConfigError``) a ``Ts`` for which it is >= 1.

    The H-infinity and RMS comparisons between the continuous and sampled loops are filled in by
    :func:`compare_continuous_sampled` (reported, not gated).
    """
    taus = np.linspace(tau_min, tau_max, n_tau)
    worst = (-1.0, 0.0, 0.0)
    for ms, model in models_by_mass.items():
        for tau in taus:
            F = closed_loop_matrix(model, K, Ts, float(tau))
            r = float(np.max(np.abs(np.linalg.eigvals(F))))
            if r > worst[0]:
                worst = (r, float(tau), float(ms))
    rep = SampledDataReport(Ts=Ts, taus=tuple(map(float, taus)), masses=tuple(models_by_mass), worst_radius=worst[0],
                            worst_tau=worst[1], worst_ms=worst[2], hinf_continuous=math.nan, hinf_sampled=math.nan,
                            rms_continuous=math.nan, rms_sampled=math.nan)
    if not rep.passed:
        raise ConfigError(f"controller.Ts_ms = {Ts * 1e3:g}: the sampled loop is unstable at tau = "
                          f"{rep.worst_tau * 1e3:.3g} ms, ms = {rep.worst_ms:g} kg (spectral radius "
                          f"{rep.worst_radius:.4f} >= 1); expected a shorter sample period")
    return rep


def response_continuous(model: PreviewModel, K: np.ndarray, tau: float, omega: np.ndarray) -> np.ndarray:
    """``H(jw) = (C1 + D1 K e^{-jw tau}) (jwI - Ag - Bg2 K e^{-jw tau})^-1 Bg1``, shape (len(w), nz, nw): the
    certificate's kernel (:func:`synthesis.certificate.closed_loop_response`) at one delay."""
    from synthesis.certificate import closed_loop_response

    return closed_loop_response(model, np.asarray(K, float), np.array([float(tau)]), np.asarray(omega, float))[0]


def _sampled_loop(model: PreviewModel, K: np.ndarray, Ts: float, tau: float):
    """Discrete closed loop (F, Gw, Cz) with the road input held over each sample (ZOH)."""
    n, nu = model.Bg2.shape
    F = closed_loop_matrix(model, K, Ts, tau)
    _, m, _, _ = delayed_zoh(model.Ag, model.Bg2, Ts, tau)
    f = tau / Ts - m
    _, Bw = zoh(model.Ag, model.Bg1, Ts)
    Gw = np.zeros((F.shape[0], Bw.shape[1]))
    Gw[:n] = Bw
    # force acting at the sampling instant k Ts: u[k-m-1] if the switch is still ahead (f > 0), else u[k-m]
    Cz = np.zeros((model.C1.shape[0], F.shape[0]))
    Cz[:, :n] = model.C1
    j = m + 1 if f > 1e-12 else m
    if j == 0:
        Cz[:, :n] += model.D1 @ K
    else:
        Cz[:, n + (j - 1) * nu:n + j * nu] = model.D1
    return F, Gw, Cz


def response_sampled(model: PreviewModel, K: np.ndarray, Ts: float, tau: float, omega: np.ndarray) -> np.ndarray:
    """Frequency response of the sampled loop at ``z = e^{jw Ts}`` (w below the Nyquist frequency)."""
    F, Gw, Cz = _sampled_loop(model, K, Ts, tau)
    z = np.exp(1j * omega * Ts)[:, None, None]
    X = np.linalg.solve(z * np.eye(F.shape[0]) - F, np.broadcast_to(Gw, (len(omega),) + Gw.shape))
    return Cz @ X


def rms_continuous(model: PreviewModel, K: np.ndarray, tau: float, w_max: float = 1e5) -> float:
    """RMS of z1 (norm of the vector) under unit-intensity white road velocity: the H2 norm with the
    exact delay, ``sqrt(1/pi int_0^inf ||H(jw)||_F^2 dw)``, by quadrature on a log grid."""
    om = np.concatenate([[0.0], np.logspace(-3, np.log10(w_max), 20000)])
    H = response_continuous(model, K, tau, om)
    f = np.sum(np.abs(H) ** 2, axis=(1, 2))
    return float(np.sqrt(np.trapezoid(f, om) / np.pi))


def rms_sampled(model: PreviewModel, K: np.ndarray, Ts: float, tau: float) -> float:
    """RMS of z1 at the sampling instants under the same white road (sample variance 1/Ts).

    This is the sampled H2 norm of the *design model*.  The rear road is its Pade filter, and the road is a
    white noise held over each period for the car and the ECU alike.  So it is near :func:`rms_continuous` and
    is not the HIL's ride.  The ride the HIL measures (exact wheelbase delay, the HIL road's spectrum, the ECU
    reading the road at the sample instants) is :func:`synthesis.sampled_ride.sampled_ride`.
    """
    F, Gw, Cz = _sampled_loop(model, K, Ts, tau)
    X = sla.solve_discrete_lyapunov(F, Gw @ Gw.T / Ts)
    return float(np.sqrt(np.trace(Cz @ X @ Cz.T)))


def compare_continuous_sampled(rep: SampledDataReport, model: PreviewModel, K: np.ndarray,
                               tau: float) -> SampledDataReport:
    """Fill the H-infinity and RMS comparison of the continuous and the sampled loop at delay ``tau``."""
    from dataclasses import replace

    wN = math.pi / rep.Ts
    om = np.logspace(-2, np.log10(0.999 * wN), 4000)
    hc = float(np.max(np.linalg.svd(response_continuous(model, K, tau, om), compute_uv=False)))
    hs = float(np.max(np.linalg.svd(response_sampled(model, K, rep.Ts, tau, om), compute_uv=False)))
    return replace(rep, hinf_continuous=hc, hinf_sampled=hs, rms_continuous=rms_continuous(model, K, tau),
                   rms_sampled=rms_sampled(model, K, rep.Ts, tau))


def check_gain_sampled(vehicle, spec, K: np.ndarray, preview: bool, Ts: float, n_tau: int = 101,
                       gamma: float | None = None,
                       gamma_delays: tuple[float, float] | None = None) -> SampledDataReport:
    """The sampled-data check for a designed gain.

    1. spectral radius over ``n_tau`` constant delays in [tau_min, tau_max] at ms_min, nominal and
       ms_max (refused with ``ConfigError`` if >= 1);
    2. the continuous-vs-sampled comparison (H-infinity and RMS) at the nominal mass and mid delay;
    3. if ``gamma`` (the certified bound) is given: the worst H-infinity norm of the *sampled* loop
       over 11 delays in ``gamma_delays`` (the range the certificate covers; default
       [tau_min, tau_max], ``(0, 0)`` for a delay-free design) x the 3 masses must not exceed it -
       stability alone is not monotonic in Ts (a long period can alias the fast modes into a stable
       but useless loop), the certificate is.
    """
    from dataclasses import replace

    from synthesis.polytope import model_at

    masses = (spec.ms_min, vehicle.ms, spec.ms_max)
    models = {m: model_at(vehicle, spec, m, preview) for m in masses}
    rep = sampled_data_check(models, K, Ts, spec.tau_min, spec.tau_max, n_tau=n_tau)
    rep = compare_continuous_sampled(rep, models[vehicle.ms], K, 0.5 * (spec.tau_min + spec.tau_max))
    if gamma is not None:
        om = np.logspace(-2, np.log10(0.999 * math.pi / Ts), 1500)
        worst = (-1.0, 0.0, 0.0)
        for ms, model in models.items():
            lo, hi = gamma_delays if gamma_delays is not None else (spec.tau_min, spec.tau_max)
            for tau in np.linspace(lo, hi, 11 if hi > lo else 1):
                h = float(np.max(np.linalg.svd(response_sampled(model, K, Ts, float(tau), om), compute_uv=False)))
                if h > worst[0]:
                    worst = (h, float(tau), float(ms))
        rep = replace(rep, hinf_sampled_worst=worst[0], gamma=float(gamma))
        if worst[0] > gamma:
            raise ConfigError(f"controller.Ts_ms = {Ts * 1e3:g}: the sampled loop's H-infinity norm "
                              f"{worst[0]:.4g} at tau = {worst[1] * 1e3:.3g} ms, ms = {worst[2]:g} kg exceeds "
                              f"the certified gamma = {gamma:.4g}; expected a shorter sample period")
    log.info("sampled-data check at Ts = %g ms: worst spectral radius %.6f (tau %.3g ms, ms %g kg); "
             "Hinf continuous %.4f vs sampled %.4f; RMS %.4f vs %.4f", Ts * 1e3, rep.worst_radius,
             rep.worst_tau * 1e3, rep.worst_ms, rep.hinf_continuous, rep.hinf_sampled, rep.rms_continuous,
             rep.rms_sampled)
    return rep
