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

Gradients are analytic (:meth:`TuneProblem.ride_terms_grad`, :meth:`TuneProblem.comfort_terms_grad`,
:meth:`TuneProblem.hinf_grid_grad`, :meth:`TuneProblem.evaluate_grad`).  Every closed-loop input solves
``M U = e K z0`` per frequency (``M = I - e Kx Gu``, ``z0`` the open-loop response seen by the gain), so with
``z`` the closed-loop one (``[x; eta]`` for the ride and bump, the design state for the H-infinity grid) a
change of the gain moves it by ``dU = e M^{-1} dK z`` and the outputs by ``P dU``; a real functional
``Re sum_n c_n^T dU_n`` of the responses has gradient ``Re sum_n (e M_n^{-T} c_n) z_n^T`` (one batched product
over the grid, no per-parameter solve).  The
trapezoid RMS integrals are such functionals of ``|Y|^2``, a time sample of the bump response is one (the
inverse real FFT is linear), and ``|H|`` on the grid too.  The peaks (bump rows, the maximum of the grid)
are differentiated at their maximiser: a subgradient where the maximiser is not unique.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from suspension_core.params import DesignSpec, VehicleParams
from synthesis.comfort import road_velocity_psd
from synthesis.polytope import model_at
from vehicle.halfcar import half_car, pade_filter

__all__ = ["TuneSettings", "TuneProblem", "TuneResult", "tune_gain", "scaled_objective"]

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
    bump_speed: float | None = None           # m/s, speed over the bump rows' bump; None: the vehicle's speed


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
        self.masses = (tuple(np.linspace(spec.ms_min, spec.ms_max, s.n_mass)) if s.n_mass > 2
                       else (spec.ms_min, spec.ms_max))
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
        df = np.diff(self.f_rms)                      # trapezoid weights: trapezoid(P, f) = sum(c P)
        c_trap = np.zeros_like(self.f_rms)
        c_trap[:-1] += 0.5 * df
        c_trap[1:] += 0.5 * df
        self._w_rms = c_trap * self.S_rms
        self.passive: tuple[float, float]   # the passive car's RMS d2zc, d2phi (set below)
        self.ride = [self._open(m, self.f_rms) for m in self.masses]
        # bump by FFT: 6 s at 500 Hz
        fs, T = 500.0, 6.0
        self.t = np.arange(int(fs * T)) / fs
        from vehicle.road import Bump

        bump = Bump(speed=vehicle.speed if s.bump_speed is None else s.bump_speed)
        self.w_bump = np.fft.rfft(np.asarray(bump.velocity(self.t), float))
        self.f_bump = np.fft.rfftfreq(len(self.t), 1 / fs)
        # y[t] = irfft(X)[t] = Re sum_m c_m X_m exp(2 pi i m t / n): c = 1/n at DC (and Nyquist, n even), 2/n else
        n = len(self.t)
        c_ifft = np.full(len(self.f_bump), 2.0 / n)
        c_ifft[0] = 1.0 / n
        if n % 2 == 0:
            c_ifft[-1] = 1.0 / n
        self._c_bump = c_ifft * self.w_bump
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
        P = Cout[None] @ Gu + Dout[None]                                                   # (N, 6, 2): dY = P dU
        return dict(s=s, Gb=Gb, Gu=Gu, eta=eta, Cout=Cout, Dout=Dout, P=P)

    @staticmethod
    def loop_response(K: np.ndarray, o: dict, tau: float) -> tuple[np.ndarray, np.ndarray]:
        """The closed loop's frequency response to the front road velocity, on one open-loop case.

        Parameters
        ----------
        K : ndarray, shape (2, 10)
            Physical gain.
        o : dict
            One open-loop case: an entry of :attr:`ride` or :attr:`bump` (one mass, on the frequencies
            ``f_rms`` or ``f_bump``).
        tau : float
            Constant actuator delay (s).

        Returns
        -------
        Y : ndarray of complex, shape (n_freq, 6)
            Outputs ``[d2zc, d2phi, defl_f, defl_r, tyre_f, tyre_r]`` per unit front road velocity (the
            deflections in m, the tyre rows as load ratios).
        U : ndarray of complex, shape (n_freq, 2)
            The actuator forces per unit front road velocity (N).
        """
        Y, U, _ = TuneProblem._loop_lin(K, o, tau, False)
        return Y, U

    @staticmethod
    def _loop_lin(K: np.ndarray, o: dict, tau: float, lin: bool = True) -> tuple[np.ndarray, np.ndarray, dict | None]:
        """:meth:`loop_response` and (``lin``) its linearisation ``dU = eMi dK z``:
        ``dict(eMi=(N, 2, 2), z=(N, 10))``."""
        e = np.exp(-o["s"] * tau)[:, None, None]
        Kx, Ke = K[:, :8], K[:, 8:]
        M = np.eye(2)[None] - e * (Kx[None] @ o["Gu"])
        rhs = e * (Kx[None] @ o["Gb"] + Ke[None] @ o["eta"])
        U = np.linalg.solve(M, rhs)                                  # (N, 2, 1)
        X = o["Gb"] + o["Gu"] @ U
        Y = o["Cout"][None] @ X + o["Dout"][None] @ U
        d = None
        if lin:
            d = dict(eMi=e * _inv2(M), z=np.concatenate([X[..., 0], o["eta"][..., 0]], axis=-1))
        return Y[..., 0], U[..., 0], d

    def _ride_rms(self, K, o, tau):
        if K is None:
            Y = (o["Cout"][None] @ o["Gb"])[..., 0]
        else:
            Y, _ = self.loop_response(K, o, tau)
        P = np.abs(Y[:, :2]) ** 2 * self.S_rms[:, None]
        return np.sqrt(np.trapezoid(P, self.f_rms, axis=0))

    def _ride_rms_grad(self, K: np.ndarray, o: dict, tau: float) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`_ride_rms` and the gradient of its square (``trapezoid(|Y_k|^2 S)``, k = d2zc, d2phi):
        shape (2, 2, 10), ``d r_k^2 = 2 Re sum_n c_n S_n conj(Y_kn) P_kn dU_n``."""
        Y, _, d = self._loop_lin(K, o, tau)
        assert d is not None   # lin=True
        P = np.abs(Y[:, :2]) ** 2 * self.S_rms[:, None]
        r = np.sqrt(np.trapezoid(P, self.f_rms, axis=0))
        A = o["P"][:, :2] @ d["eMi"]                                  # (N, 2, 2): dY_k = A_k dK z
        W = (2.0 * self._w_rms)[:, None, None] * np.conj(Y[:, :2])[:, :, None] * A
        G = (W.reshape(len(W), -1).T @ d["z"]).real.reshape(2, *K.shape)
        return r, G

    def _hinf_cases(self, K: np.ndarray):
        """Per mass and delay of the H-infinity grid: ``sigma_max`` (n_omega,) and what its gradient needs."""
        for C1Gw, CGuD, Gw, Gu, w in self.hinf:
            KGu, KGw = K @ Gu, K @ Gw
            for tau in self.s.taus_hinf:
                e = np.exp(-1j * w * tau)[:, None, None]
                M = np.eye(2)[None] - e * KGu
                U = np.linalg.solve(M, e * KGw)
                H = C1Gw + CGuD @ U
                yield np.sqrt(np.sum(np.abs(H) ** 2, axis=(-2, -1))), (e, M, U, H, CGuD, Gw, Gu)

    @staticmethod
    def _hinf_grad(h: np.ndarray, parts: tuple, wts: np.ndarray) -> np.ndarray:
        """``sum_n wts_n grad h_n`` (physical ``K``): ``dh = Re(H^H C1Gu dU) / h``, ``dU = e M^-1 dK x``."""
        idx = np.nonzero(wts)[0]
        e, M, U, H, CGuD, Gw, Gu = parts
        if len(idx) == 0:
            return np.zeros((Gu.shape[-1], Gu.shape[-2]))
        e, M, U, H, CGuD, Gw, Gu = (a[idx] for a in parts)
        c = np.einsum("nk,nkl->nl", np.conj(H[..., 0]), CGuD)          # (n, 2)
        row = np.einsum("nl,nlm->nm", c, e * _inv2(M))
        x = (Gw + Gu @ U)[..., 0]                                      # closed-loop design state (n, 10)
        return (((wts[idx] / h[idx])[:, None] * row).T @ x).real

    def hinf_values(self, K: np.ndarray) -> np.ndarray:
        """sigma_max on the grid: shape (n_mass * n_tau, n_omega)."""
        return np.array([h for h, _ in self._hinf_cases(K)])

    def hinf_grid_grad(self, K: np.ndarray) -> tuple[float, np.ndarray]:
        """The maximum of :meth:`hinf_values` over the grid and its gradient at the maximiser.

        Parameters
        ----------
        K : ndarray, shape (2, 10)
            Physical gain.

        Returns
        -------
        value : float
            ``hinf_values(K).max()``.
        grad : ndarray, shape (2, 10)
            Its gradient with respect to ``K`` at the (first) maximising mass, delay and frequency: the
            gradient of ``sigma_max = ||H||`` (``H`` is 2 x 1) there, a subgradient of the maximum on ties.
        """
        K = np.asarray(K, float)
        best, arg = -math.inf, None
        for h, parts in self._hinf_cases(K):
            i = int(np.argmax(h))
            if h[i] > best:
                best, arg = float(h[i]), (h, parts, i)
        if arg is None:                     # every value NaN
            return math.nan, np.full(K.shape, math.nan)
        h, parts, i = arg
        wts = np.zeros_like(h)
        wts[i] = 1.0
        return best, self._hinf_grad(h, parts, wts)

    def _sg_cases(self, K: np.ndarray):
        """Per mass: the small-gain quantity (n_omega,) and what its gradient needs."""
        for _, _, _, Gu, w in self.hinf:
            e = np.exp(-1j * w * self.tau_c)[:, None, None]
            L = e * (K @ Gu)
            T = np.linalg.solve(np.eye(2)[None] - L, L)
            # sigma_max of a 2x2 by the closed form (faster than an SVD)
            a = np.sum(np.abs(T) ** 2, axis=(-2, -1))
            d = np.abs(np.linalg.det(T)) ** 2
            smax = np.sqrt(0.5 * (a + np.sqrt(np.maximum(a * a - 4 * d, 0.0))))
            yield self.delta * w * smax, (e, L, T, Gu, w)

    def _sg_grad(self, parts: tuple, wts: np.ndarray) -> np.ndarray:
        """``sum_n wts_n grad sg_n``: ``d sigma = Re(u^H dT v)``, ``dT = S dL S``, ``S = (I - L)^-1``,
        ``dL = e dK Gu`` (``u, v`` the top singular vectors; a subgradient where sigma_max is repeated)."""
        idx = np.nonzero(wts)[0]
        Gu = parts[3]
        if len(idx) == 0:
            return np.zeros((Gu.shape[-1], Gu.shape[-2]))
        e, L, T, Gu, w = (a[idx] for a in parts)
        Us, _, Vh = np.linalg.svd(T)
        u, v = Us[:, :, 0], np.conj(Vh[:, 0, :])
        Si = _inv2(np.eye(2)[None] - L)
        a = e[:, 0] * np.einsum("nk,nkl->nl", np.conj(u), Si)          # (n, 2)
        b = np.einsum("nkl,nl->nk", Gu, np.einsum("nkl,nl->nk", Si, v))  # (n, 10)
        return (((wts[idx] * self.delta * w)[:, None] * a).T @ b).real

    def small_gain(self, K: np.ndarray) -> np.ndarray:
        """``delta omega sigma_max(T_u)`` on the grid, every mass (module notes): shape (n_mass, n_omega)."""
        return np.array([sg for sg, _ in self._sg_cases(K)])

    def _bump(self, K: np.ndarray, grad: bool = False) -> tuple[dict, dict | None]:
        """:meth:`bump_peaks` and (``grad``) the gradient of each peak at its maximiser (mass, delay,
        channel, time sample): ``d|s(t*)| = sign(s(t*)) Re sum_m c_m w_m exp(2 pi i m t*/n) dS_m``."""
        pk = dict(u=0.0, defl=0.0, tyre=0.0)
        arg: dict = {}
        n = len(self.t)
        rows = (("u", False, 0, 1.0), ("defl", True, 2, self.spec.zmax), ("tyre", True, 4, 1.0))
        for o in self.bump:
            for tau in (self.s.taus_hinf[0], self.s.taus_hinf[-1]):
                Y, U, d = self._loop_lin(K, o, tau, grad)
                y = np.fft.irfft(Y * self.w_bump[:, None], n=n, axis=0)
                u = np.fft.irfft(U * self.w_bump[:, None], n=n, axis=0)
                for key, on_y, c0, scale in rows:
                    sig = (y if on_y else u)[:, c0:c0 + 2]
                    a = np.abs(sig)
                    i = int(np.argmax(a))
                    v = float(a.flat[i]) / scale
                    if v > pk[key]:
                        pk[key] = v
                        if grad:
                            ti, ch = divmod(i, a.shape[1])
                            arg[key] = (o, d, on_y, c0 + ch, ti, float(np.sign(sig[ti, ch])) / scale)
        if not grad:
            return pk, None
        G = {key: np.zeros(K.shape) for key in pk}
        m = np.arange(len(self.f_bump))
        for key, (o, d, on_y, ch, ti, sgn) in arg.items():
            c = sgn * self._c_bump * np.exp(2j * math.pi * m * ti / n)
            row = np.einsum("nl,nlm->nm", o["P"][:, ch], d["eMi"]) if on_y else d["eMi"][:, ch]
            G[key] = ((c[:, None] * row).T @ d["z"]).real
        return pk, G

    def bump_peaks(self, K: np.ndarray) -> dict:
        """Worst peaks over masses and the H-infinity delays: |u| (N), |defl|/zmax, tyre ratio."""
        return self._bump(K)[0]

    def ride_ratios(self, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """RMS d2zc and d2phi over every ride case and RMS delay, relative to the passive car."""
        rz, rp = [], []
        for o in self.ride:
            for tau in self.s.taus_rms:
                r = self._ride_rms(K, o, tau)
                rz.append(r[0] / self.passive[0])
                rp.append(r[1] / self.passive[1])
        return np.array(rz), np.array(rp)

    def _ride_ratios_grad(self, K: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`ride_ratios` and the gradients (shape of ``K``) of ``mean rz^2`` and ``mean rp^2``."""
        rz, rp = [], []
        G = np.zeros((2, *K.shape))
        for o in self.ride:
            for tau in self.s.taus_rms:
                r, g = self._ride_rms_grad(K, o, tau)
                rz.append(r[0] / self.passive[0])
                rp.append(r[1] / self.passive[1])
                G += g
        nc = len(rz)
        return np.array(rz), np.array(rp), G[0] / (nc * self.passive[0] ** 2), G[1] / (nc * self.passive[1] ** 2)

    def comfort_terms(self, K: np.ndarray) -> np.ndarray:
        """``[J, bump |u| / (margin umax), bump defl / margin, bump tyre / margin]`` (smooth except at peaks)."""
        self.n_eval += 1
        s = self.s
        rz, rp = self.ride_ratios(K)
        J = float(np.mean(rz**2) + s.w_phi * np.mean(rp**2))
        bp = self.bump_peaks(K)
        return np.array([J, bp["u"] / (s.bump_margin * self.spec.umax), bp["defl"] / s.bump_margin,
                         bp["tyre"] / s.bump_margin])

    def ride_terms(self, K: np.ndarray) -> np.ndarray:
        """``[mean rz^2, mean rp^2, bump |u| / (margin umax), bump defl / margin, bump tyre / margin]``: the
        heave and pitch objectives separately (the ``ride`` design minimises their maximum), ``rz, rp`` the
        RMS ratios to the passive car over the ride grid (:meth:`ride_ratios`)."""
        self.n_eval += 1
        s = self.s
        rz, rp = self.ride_ratios(K)
        bp = self.bump_peaks(K)
        return np.array([float(np.mean(rz**2)), float(np.mean(rp**2)), bp["u"] / (s.bump_margin * self.spec.umax),
                         bp["defl"] / s.bump_margin, bp["tyre"] / s.bump_margin])

    def _terms_grad(self, K: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict, dict]:
        """Ride ratios, the gradients of their mean squares, bump peaks and their gradients (row scales)."""
        s = self.s
        rz, rp, gz, gp = self._ride_ratios_grad(K)
        bp, bg = self._bump(K, grad=True)
        assert bg is not None   # grad=True
        lim = dict(u=s.bump_margin * self.spec.umax, defl=s.bump_margin, tyre=s.bump_margin)
        bg = {k: g / lim[k] for k, g in bg.items()}
        return rz, rp, gz, gp, bp, bg

    def ride_terms_grad(self, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`ride_terms` and its Jacobian, analytically (module notes).

        Parameters
        ----------
        K : ndarray, shape (2, 10)
            Physical gain.

        Returns
        -------
        f : ndarray, shape (5,)
            ``ride_terms(K)`` (the same floating-point values).
        G : ndarray, shape (5, K.size)
            ``df / dK`` with ``K`` flattened in C order.  The ride rows are exact derivatives of the
            trapezoid integrals; the bump rows are the derivative of the time sample at the maximiser of
            the peak (over masses, delays, channels and samples): the gradient where that maximiser is
            unique, a subgradient otherwise (zero for a row whose signal is identically zero, e.g. ``u`` at
            ``K = 0``).
        """
        self.n_eval += 1
        s = self.s
        K = np.asarray(K, float)
        rz, rp, gz, gp, bp, bg = self._terms_grad(K)
        f = np.array([float(np.mean(rz**2)), float(np.mean(rp**2)), bp["u"] / (s.bump_margin * self.spec.umax),
                      bp["defl"] / s.bump_margin, bp["tyre"] / s.bump_margin])
        G = np.stack([gz, gp, bg["u"], bg["defl"], bg["tyre"]]).reshape(5, K.size)
        return f, G

    def comfort_terms_grad(self, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`comfort_terms` and its Jacobian (``J = mean rz^2 + w_phi mean rp^2``; see
        :meth:`ride_terms_grad` for the bump rows).

        Parameters
        ----------
        K : ndarray, shape (2, 10)
            Physical gain.

        Returns
        -------
        f : ndarray, shape (4,)
            ``comfort_terms(K)``.
        G : ndarray, shape (4, K.size)
            ``df / dK``, ``K`` flattened in C order.
        """
        self.n_eval += 1
        s = self.s
        K = np.asarray(K, float)
        rz, rp, gz, gp, bp, bg = self._terms_grad(K)
        J = float(np.mean(rz**2) + s.w_phi * np.mean(rp**2))
        f = np.array([J, bp["u"] / (s.bump_margin * self.spec.umax), bp["defl"] / s.bump_margin,
                      bp["tyre"] / s.bump_margin])
        G = np.stack([gz + s.w_phi * gp, bg["u"], bg["defl"], bg["tyre"]]).reshape(4, K.size)
        return f, G

    def evaluate(self, K: np.ndarray) -> tuple[float, dict]:
        self.n_eval += 1
        s = self.s
        rz, rp = self.ride_ratios(K)
        J = float(np.mean(rz**2) + s.w_phi * np.mean(rp**2))
        h = self.hinf_values(K)
        bp = self.bump_peaks(K)
        sg = self.small_gain(K)
        viol = self._violation(h, sg, bp)
        info = dict(rz=float(rz.max()), rp=float(rp.max()), hinf=float(h.max()), small_gain=float(sg.max()),
                    **{f"bump_{k}": x for k, x in bp.items()})
        return J + s.penalty * viol, info

    def _violation(self, h: np.ndarray, sg: np.ndarray, bp: dict) -> float:
        """Sum of the squared relative violations of the H-infinity grid, small-gain and bump caps."""
        s = self.s
        return (float(np.sum(np.maximum(h / s.hinf_cap - 1.0, 0.0) ** 2))
                + float(np.sum(np.maximum(sg / s.sg_cap - 1.0, 0.0) ** 2))
                + max(0.0, bp["u"] / (s.bump_margin * self.spec.umax) - 1.0) ** 2
                + max(0.0, bp["defl"] / s.bump_margin - 1.0) ** 2
                + max(0.0, bp["tyre"] / s.bump_margin - 1.0) ** 2)

    def evaluate_grad(self, K: np.ndarray) -> tuple[float, np.ndarray]:
        """The penalised objective of :meth:`evaluate` and its gradient, analytically.

        Parameters
        ----------
        K : ndarray, shape (2, 10)
            Physical gain.

        Returns
        -------
        value : float
            ``evaluate(K)[0]`` (the same floating-point value): ``J + penalty * viol``.
        grad : ndarray, shape (2, 10)
            Its gradient with respect to ``K``: every violating point of the H-infinity and small-gain grids
            contributes ``2 (h / cap - 1) / cap grad h``; the bump rows contribute at their maximisers (see
            :meth:`ride_terms_grad`).
        """
        self.n_eval += 1
        s = self.s
        K = np.asarray(K, float)
        rz, rp, gz, gp, bp, bg = self._terms_grad(K)
        J = float(np.mean(rz**2) + s.w_phi * np.mean(rp**2))
        hc = list(self._hinf_cases(K))
        sgc = list(self._sg_cases(K))
        h = np.array([c[0] for c in hc])
        sg = np.array([c[0] for c in sgc])
        viol = self._violation(h, sg, bp)
        gv = np.zeros(K.shape)
        for hi, parts in hc:
            gv += self._hinf_grad(hi, parts, 2.0 * np.maximum(hi / s.hinf_cap - 1.0, 0.0) / s.hinf_cap)
        if math.isfinite(s.sg_cap):
            for sgi, parts in sgc:
                gv += self._sg_grad(parts, 2.0 * np.maximum(sgi / s.sg_cap - 1.0, 0.0) / s.sg_cap)
        lim = dict(u=s.bump_margin * self.spec.umax, defl=s.bump_margin, tyre=s.bump_margin)
        for key, g in bg.items():
            gv += 2.0 * max(0.0, bp[key] / lim[key] - 1.0) * g
        return J + s.penalty * viol, gz + s.w_phi * gp + s.penalty * gv


def _inv2(M: np.ndarray) -> np.ndarray:
    """Inverse of a stack of 2 x 2 matrices (closed form)."""
    a, b, c, d = M[..., 0, 0], M[..., 0, 1], M[..., 1, 0], M[..., 1, 1]
    det = a * d - b * c
    out = np.empty_like(M)
    out[..., 0, 0] = d / det
    out[..., 0, 1] = -b / det
    out[..., 1, 0] = -c / det
    out[..., 1, 1] = a / det
    return out


def scaled_objective(pb: TuneProblem, sc) -> Callable[[np.ndarray], tuple[float, np.ndarray]]:
    """``x -> (evaluate(K)[0], dF/dx)`` in the scaled coordinates ``K = sc.gain_from_scaled(x)``, i.e.
    ``K = (Du Kt) T^-1``, so ``dF/dKt = Du (dF/dK) T^-T`` (the function :func:`tune_gain` minimises)."""
    Du, Tinv = np.asarray(sc.Du, float), np.asarray(sc.Tinv, float)

    def fg(x: np.ndarray) -> tuple[float, np.ndarray]:
        Kt = np.asarray(x, float).reshape(len(Du), -1)
        F, G = pb.evaluate_grad((Du[:, None] * Kt) @ Tinv)
        return F, (Du[:, None] * (G @ Tinv.T)).ravel()

    return fg


def tune_gain(vehicle: VehicleParams, spec: DesignSpec, K0: np.ndarray, settings: TuneSettings = TuneSettings(),
              *, problem: TuneProblem | None = None, analytic_gradient: bool = True) -> TuneResult:
    """Local minimisation of :meth:`TuneProblem.evaluate` from ``K0`` (physical units), in the scaled
    coordinates of :func:`synthesis.lmi.default_scaling` (so that the 20 parameters are of one size).

    The gradient is the analytic one (:meth:`TuneProblem.evaluate_grad`); ``analytic_gradient=False``
    restores scipy's forward differences (21 evaluations per gradient, for comparison).
    """
    from scipy.optimize import minimize

    from synthesis import lmi
    from synthesis.polytope import vertex_models

    t0 = time.perf_counter()
    pb = problem or TuneProblem(vehicle, spec, settings)
    sc = lmi.default_scaling(vertex_models(vehicle, spec, True), spec.umax)
    x0 = sc.gain_to_scaled(np.asarray(K0, float)).ravel()

    def f(x):
        return pb.evaluate(sc.gain_from_scaled(x.reshape(2, -1)))[0]

    if analytic_gradient:
        r = minimize(scaled_objective(pb, sc), x0, jac=True, method="L-BFGS-B",
                     options=dict(maxiter=settings.maxiter))
    else:
        r = minimize(f, x0, method="L-BFGS-B", options=dict(maxiter=settings.maxiter, eps=1e-6))
    log.debug("tune_gain: %s after %d iterations, %d evaluations (F = %.6g)", r.message, r.nit, r.nfev, r.fun)
    K = sc.gain_from_scaled(r.x.reshape(2, -1))
    J, info = pb.evaluate(K)
    return TuneResult(K=K, objective=J, rms_ratio=dict(d2zc=info["rz"], d2phi=info["rp"]), hinf_grid=info["hinf"],
                      small_gain=info["small_gain"],
                      bump=dict(u=info["bump_u"], defl=info["bump_defl"], tyre=info["bump_tyre"]),
                      n_eval=pb.n_eval, time_s=time.perf_counter() - t0)
