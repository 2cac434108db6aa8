"""Direct (frequency-domain) tuning of ``K`` for ride comfort under an H-infinity cap and the bump rows.

The objective and the constraints are evaluated with the **exact** actuator delay ``e^{-j omega tau}``
(constant delays on a grid) and, for ride comfort and the bump, the exact wheelbase delay of the rear
road input (as in the HIL plant), the Pade preview filter living in the controller only:

* comfort: the stationary RMS of ``d2zc`` and ``d2phi`` on the ISO 8608 road of the spec speed
  (:func:`synthesis.comfort.road_velocity_psd`), relative to the passive car, averaged over the grid;
* H-infinity cap: ``sigma_max`` of the design model's ``w -> z1`` (the certificate's quantity) on a
  frequency grid, every constant delay and mass of the grid, below ``hinf_cap``;
* bump: the response to the paper's bump (eq. 63) by FFT: peak ``|u_i|``, ``|zs - zu|/zmax`` and the
  tyre-load ratio below their limits times ``bump_margin``;
* time-varying delay: with ``tau(t) = tau_c + delta(t)``, ``|delta| <= h12/2`` (no rate bound), the
  error ``u(t - tau(t)) - u(t - tau_c)`` is ``int u'`` over at most ``h12/2`` seconds and has L2 gain at
  most ``h12/2`` from ``u'`` (Fridman and Shaked 2006), so the small-gain quantity
  ``(h12/2) omega sigma_max(T_u(j omega))`` (``T_u`` the input complementary sensitivity at ``tau_c``)
  measures how much the loop relies on the exact delay.  Capping it (``sg_cap``, off by default) was
  tried to keep the gain one that the analysis LMI can certify for a *time-varying* ``tau(t)``: it costs
  comfort and does not help the LMI (cap 0.25: analysis gamma 9.62, cap 0.15: 10.43, for constant-delay
  worst cases 8.31 / 8.33), so the quantity is only reported.

The result is *not* a guarantee by itself: :mod:`synthesis.analysis` certifies the tuned ``K`` for the
time-varying delay (that LMI is the design's guarantee), and :func:`synthesis.certificate.certify` checks
it independently.  Every closed-loop response is an open-loop resolvent computed once, times a 2 x 2
solve per frequency, so an evaluation over the whole grid costs a few milliseconds.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from synthesis.comfort import road_velocity_psd
from synthesis.polytope import model_at
from synthesis.spec import DesignSpec
from vehicle.halfcar import half_car, pade_filter
from vehicle.params import VehicleParams

__all__ = ["TuneSettings", "TuneProblem", "TuneResult", "tune_gain"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TuneSettings:
    """Grids, caps and weights of the tuning (defaults: the delivered ``tuned`` design)."""

    hinf_cap: float = 8.2                     # sigma_max(w -> z1) cap on the grid (certified value is checked after)
    taus_hinf: tuple = (0.005, 0.0075, 0.01)  # s, constant delays of the H-infinity grid (the design range)
    taus_rms: tuple = (0.0085, 0.0105)        # s, delays of the comfort objective (HIL: tau(t) + ECU sampling)
    n_mass: int = 3                           # masses: ms_min, nominal, ms_max
    bump_margin: float = 0.85                 # bump rows: peak <= margin * limit
    w_phi: float = 1.0                        # weight of the pitch ratio in the comfort objective
    sg_cap: float = math.inf                  # cap on delta * omega * sigma_max(T_u(j omega)) (see below; off)
    penalty: float = 1e3                      # weight of the squared constraint violations
    maxiter: int = 300


@dataclass
class TuneResult:
    K: np.ndarray
    objective: float
    rms_ratio: dict = field(default_factory=dict)
    hinf_grid: float = math.nan
    small_gain: float = math.nan
    bump: dict = field(default_factory=dict)
    n_eval: int = 0
    time_s: float = 0.0


class TuneProblem:
    """Precomputed open-loop responses; :meth:`evaluate` maps a physical ``K`` (2 x 10) to the terms."""

    def __init__(self, vehicle: VehicleParams, spec: DesignSpec, s: TuneSettings = TuneSettings()):
        self.v, self.spec, self.s = vehicle, spec, s
        self.masses = tuple(np.linspace(spec.ms_min, spec.ms_max, s.n_mass)) if s.n_mass > 2 else (spec.ms_min, spec.ms_max)
        if s.n_mass == 3:
            self.masses = (spec.ms_min, vehicle.ms, spec.ms_max)
        # H-infinity grid on the design model (rad/s)
        w = np.logspace(-1, 3, 500)
        self.hinf = []
        for m in self.masses:
            mod = model_at(vehicle, spec, m, True)
            R = 1j * w[:, None, None] * np.eye(mod.n) - mod.Ag[None]
            X = np.linalg.solve(R, np.broadcast_to(np.hstack([mod.Bg1, mod.Bg2]).astype(complex),
                                                   (len(w), mod.n, 3)))
            Gw, Gu = X[..., :1], X[..., 1:]
            self.hinf.append((mod.C1 @ Gw, mod.C1 @ Gu + mod.D1, Gw, Gu, w))
        self.tau_c = 0.5 * (spec.tau_min + spec.tau_max)
        self.delta = 0.5 * (spec.tau_max - spec.tau_min)
        # ride (RMS) and bump: plain car, exact rear delay, Pade filter in the controller
        self.f_rms = np.logspace(math.log10(0.05), math.log10(80.0), 700)
        self.S_rms = road_velocity_psd(self.f_rms, "B", vehicle.speed)
        self.passive = None
        self.ride = [self._open(m, self.f_rms) for m in self.masses]
        # bump by FFT: 6 s at 500 Hz
        fs, T = 500.0, 6.0
        self.t = np.arange(int(fs * T)) / fs
        from vehicle.road import Bump

        bump = Bump(speed=vehicle.speed)
        self.w_bump = np.fft.rfft(np.asarray(bump.velocity(self.t), float))
        self.f_bump = np.fft.rfftfreq(len(self.t), 1 / fs)
        self.bump = [self._open(m, self.f_bump) for m in self.masses]
        r0 = [self._ride_rms(None, o, 0.0) for o in self.ride]
        self.passive = (float(np.mean([r[0] for r in r0])), float(np.mean([r[1] for r in r0])))
        self.n_eval = 0

    def _open(self, ms: float, f: np.ndarray):
        v = self.v
        car = half_car(v, ms, q1=1.0, q2=1.0, zmax=1.0, umax=1.0, static_mass=v.ms)
        s = 2j * math.pi * f
        N = len(s)
        rear = np.exp(-s * v.wheelbase / v.speed)
        bw = car.B1[None] @ np.stack([np.ones(N, complex), rear], axis=-1)[..., None]      # (N, 8, 1)
        R = s[:, None, None] * np.eye(8) - car.A[None]
        X = np.linalg.solve(R, np.concatenate([bw, np.broadcast_to(car.B2.astype(complex), (N, 8, 2))], axis=-1))
        Gb, Gu = X[..., :1], X[..., 1:]
        Ae, Be, _, _ = pade_filter(v.preview_delay)
        eta = np.linalg.solve(s[:, None, None] * np.eye(2) - Ae[None], np.broadcast_to(Be.astype(complex), (N, 2, 1)))
        Ft = v.static_tyre_loads(v.ms)
        Cout = np.zeros((6, 8))
        Cout[0:2] = car.Cacc
        Cout[2, 0] = Cout[3, 1] = 1.0
        Cout[4, 4] = v.ktf / Ft[0]
        Cout[5, 5] = v.ktr / Ft[1]
        Dout = np.zeros((6, 2))
        Dout[0:2] = car.Dacc
        return dict(s=s, Gb=Gb, Gu=Gu, eta=eta, Cout=Cout, Dout=Dout)

    @staticmethod
    def _loop(K: np.ndarray, o: dict, tau: float):
        """Outputs [d2zc, d2phi, defl_f, defl_r, tyre_f, tyre_r] and u per unit front road velocity."""
        e = np.exp(-o["s"] * tau)[:, None, None]
        Kx, Ke = K[:, :8], K[:, 8:]
        M = np.eye(2)[None] - e * (Kx[None] @ o["Gu"])
        rhs = e * (Kx[None] @ o["Gb"] + Ke[None] @ o["eta"])
        U = np.linalg.solve(M, rhs)                                  # (N, 2, 1)
        X = o["Gb"] + o["Gu"] @ U
        Y = o["Cout"][None] @ X + o["Dout"][None] @ U
        return Y[..., 0], U[..., 0]

    def _ride_rms(self, K, o, tau):
        if K is None:
            Y = (o["Cout"][None] @ o["Gb"])[..., 0]
        else:
            Y, _ = self._loop(K, o, tau)
        P = np.abs(Y[:, :2]) ** 2 * self.S_rms[:, None]
        return np.sqrt(np.trapezoid(P, self.f_rms, axis=0))

    def hinf_values(self, K: np.ndarray) -> np.ndarray:
        """sigma_max on the grid: shape (n_mass * n_tau, n_omega)."""
        out = []
        for C1Gw, CGuD, Gw, Gu, w in self.hinf:
            KGu, KGw = K @ Gu, K @ Gw
            for tau in self.s.taus_hinf:
                e = np.exp(-1j * w * tau)[:, None, None]
                U = np.linalg.solve(np.eye(2)[None] - e * KGu, e * KGw)
                H = C1Gw + CGuD @ U
                out.append(np.sqrt(np.sum(np.abs(H) ** 2, axis=(-2, -1))))
        return np.array(out)

    def small_gain(self, K: np.ndarray) -> np.ndarray:
        """``delta omega sigma_max(T_u)`` on the grid, every mass (module notes): shape (n_mass, n_omega)."""
        out = []
        for _, _, _, Gu, w in self.hinf:
            L = np.exp(-1j * w * self.tau_c)[:, None, None] * (K @ Gu)
            T = np.linalg.solve(np.eye(2)[None] - L, L)
            # sigma_max of a 2x2 by the closed form (faster than an SVD)
            a = np.sum(np.abs(T) ** 2, axis=(-2, -1))
            d = np.abs(np.linalg.det(T)) ** 2
            smax = np.sqrt(0.5 * (a + np.sqrt(np.maximum(a * a - 4 * d, 0.0))))
            out.append(self.delta * w * smax)
        return np.array(out)

    def bump_peaks(self, K: np.ndarray) -> dict:
        """Worst peaks over masses and the H-infinity delays: |u| (N), |defl|/zmax, tyre ratio."""
        pk = dict(u=0.0, defl=0.0, tyre=0.0)
        n = len(self.t)
        for o in self.bump:
            for tau in (self.s.taus_hinf[0], self.s.taus_hinf[-1]):
                Y, U = self._loop(K, o, tau)
                y = np.fft.irfft(Y * self.w_bump[:, None], n=n, axis=0)
                u = np.fft.irfft(U * self.w_bump[:, None], n=n, axis=0)
                pk["u"] = max(pk["u"], float(np.abs(u).max()))
                pk["defl"] = max(pk["defl"], float(np.abs(y[:, 2:4]).max()) / self.spec.zmax)
                pk["tyre"] = max(pk["tyre"], float(np.abs(y[:, 4:6]).max()))
        return pk

    def _ride_ratios(self, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """RMS d2zc and d2phi over every ride case and RMS delay, relative to the passive car."""
        rz, rp = [], []
        for o in self.ride:
            for tau in self.s.taus_rms:
                r = self._ride_rms(K, o, tau)
                rz.append(r[0] / self.passive[0])
                rp.append(r[1] / self.passive[1])
        return np.array(rz), np.array(rp)

    def comfort_terms(self, K: np.ndarray) -> np.ndarray:
        """``[J, bump |u| / (margin umax), bump defl / margin, bump tyre / margin]`` (smooth except at peaks)."""
        self.n_eval += 1
        s = self.s
        rz, rp = self._ride_ratios(K)
        J = float(np.mean(rz**2) + s.w_phi * np.mean(rp**2))
        bp = self.bump_peaks(K)
        return np.array([J, bp["u"] / (s.bump_margin * self.spec.umax), bp["defl"] / s.bump_margin,
                         bp["tyre"] / s.bump_margin])

    def ride_terms(self, K: np.ndarray) -> np.ndarray:
        """``[mean rz^2, mean rp^2, bump |u| / (margin umax), bump defl / margin, bump tyre / margin]``: the
        heave and pitch objectives separately (the ``ride`` design minimises their maximum), ``rz, rp`` the
        RMS ratios to the passive car over the ride grid (:meth:`_ride_ratios`)."""
        self.n_eval += 1
        s = self.s
        rz, rp = self._ride_ratios(K)
        bp = self.bump_peaks(K)
        return np.array([float(np.mean(rz**2)), float(np.mean(rp**2)), bp["u"] / (s.bump_margin * self.spec.umax),
                         bp["defl"] / s.bump_margin, bp["tyre"] / s.bump_margin])

    def evaluate(self, K: np.ndarray) -> tuple[float, dict]:
        self.n_eval += 1
        s = self.s
        rz, rp = self._ride_ratios(K)
        J = float(np.mean(rz**2) + s.w_phi * np.mean(rp**2))
        h = self.hinf_values(K)
        bp = self.bump_peaks(K)
        sg = self.small_gain(K)
        viol = (float(np.sum(np.maximum(h / s.hinf_cap - 1.0, 0.0) ** 2))
                + float(np.sum(np.maximum(sg / s.sg_cap - 1.0, 0.0) ** 2))
                + max(0.0, bp["u"] / (s.bump_margin * self.spec.umax) - 1.0) ** 2
                + max(0.0, bp["defl"] / s.bump_margin - 1.0) ** 2
                + max(0.0, bp["tyre"] / s.bump_margin - 1.0) ** 2)
        info = dict(rz=float(rz.max()), rp=float(rp.max()), hinf=float(h.max()), small_gain=float(sg.max()), **{f"bump_{k}": x for k, x in bp.items()})
        return J + s.penalty * viol, info


def tune_gain(vehicle: VehicleParams, spec: DesignSpec, K0: np.ndarray, settings: TuneSettings = TuneSettings(),
              *, problem: TuneProblem | None = None) -> TuneResult:
    """Local minimisation of :meth:`TuneProblem.evaluate` from ``K0`` (physical units), in the scaled
    coordinates of :func:`synthesis.lmi.default_scaling` (so that the 20 parameters are of one size)."""
    from scipy.optimize import minimize

    from synthesis import lmi
    from synthesis.polytope import vertex_models

    t0 = time.perf_counter()
    pb = problem or TuneProblem(vehicle, spec, settings)
    sc = lmi.default_scaling(vertex_models(vehicle, spec, True), spec.umax)
    x0 = sc.gain_to_scaled(np.asarray(K0, float)).ravel()

    def f(x):
        return pb.evaluate(sc.gain_from_scaled(x.reshape(2, -1)))[0]

    r = minimize(f, x0, method="L-BFGS-B", options=dict(maxiter=settings.maxiter, eps=1e-6))
    K = sc.gain_from_scaled(r.x.reshape(2, -1))
    J, info = pb.evaluate(K)
    return TuneResult(K=K, objective=J, rms_ratio=dict(d2zc=info["rz"], d2phi=info["rp"]), hinf_grid=info["hinf"], small_gain=info["small_gain"],
                      bump=dict(u=info["bump_u"], defl=info["bump_defl"], tyre=info["bump_tyre"]),
                      n_eval=pb.n_eval, time_s=time.perf_counter() - t0)
