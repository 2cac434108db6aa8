"""An independent certificate check for a state-feedback gain applied through an input delay.

The LMI designs (:mod:`synthesis.design`) *claim* a bound ``gamma`` on the closed-loop H-infinity norm
from the road input ``w`` to ``z1 = C1 xg + D1 u``.  This module checks the claim in the frequency
domain, with the **exact** actuator delay ``e^{-j omega tau}`` (no Pade approximant of the actuator
delay anywhere), and without touching :mod:`synthesis.lmi`:

* **Stability** of ``dxg/dt = Ag xg(t) + Bg2 K xg(t - tau)`` by the generalised Nyquist criterion on
  the return difference ``F(s) = det(I - e^{-s tau} K (sI - Ag)^-1 Bg2)``.  By Sylvester's identity
  ``det(sI - Ag - Bg2 K e^{-s tau}) = det(sI - Ag) F(s)``, so the number of closed-loop roots in the
  closed right half-plane is ``Z = P - W``, ``P`` the open-loop unstable eigenvalues of ``Ag`` and
  ``W`` the counter-clockwise winding of ``F(j omega)``, ``omega`` from ``-inf`` to ``inf``.  ``F`` is
  real-rational times a delay and ``F(-j omega) = conj F(j omega)``, so ``W = Delta arg F / pi`` over
  ``omega`` in ``[0, inf)``.  The phase is unwrapped on an adaptive grid (every chord
  ``|F_{i+1} - F_i|`` below a quarter of ``min(|F_i|, |F_{i+1}|)``, i.e. phase steps below ~0.25 rad)
  up to a frequency beyond which ``||L(j omega)|| < 0.2`` (``L = e^{-s tau} K (sI - Ag)^-1 Bg2``) is
  guaranteed by the bound ``||(j omega I - Ag)^-1|| <= 1/(omega - ||Ag||)`` (and checked on a log grid
  below that bound); there ``|arg F| < pi/4``, so the tail adds no winding.  The delayed system is of
  retarded type, so it has finitely many roots in any right half-plane and the count is complete.
  When ``Ag`` has eigenvalues on the imaginary axis the contour is shifted to ``Re s = -sigma``
  (``sigma`` tiny, logged): then "stable" means every root has ``Re s < -sigma``.
* **H-infinity norm** ``sup_omega sigma_max(H(j omega))`` with
  ``H = (C1 + D1 K e^{-j omega tau}) (j omega I - Ag - Bg2 K e^{-j omega tau})^-1 Bg1``, evaluated
  batched over ``omega`` through the open-loop resolvent (``u = (I - e K Gu)^-1 e K Gw w``,
  ``z = C1 Gw w + (C1 Gu + D1) u``) on a dense log grid (2000 points, 1e-2 ... 1e4 rad/s, plus DC and
  the open- and closed-loop resonance frequencies), then refined around the largest local maxima by
  bounded scalar minimisation in ``log omega``.  The H-infinity norm of an unstable loop is infinite:
  an unstable grid point counts as ``inf``.

The check runs over a grid of **constant** delays in ``[tau_min, tau_max]`` and body masses across the
polytope.  For the time-varying delay of the paper this is a *necessary* condition only (a constant
delay is one admissible ``tau(t)``), which is what makes it able to refute a certificate.

Tolerance: ``passed`` requires ``worst_norm <= gamma * (1 + rtol)`` with ``rtol = 1e-6`` by default.
A frequency sweep can only miss a peak from below, and the refined peak is accurate to ~1e-9 relative;
the LMI ``gamma`` is a strict bound up to the interior-point solver's tolerance (~1e-8).  ``rtol``
absorbs only that floating-point and solver rounding, not modelling slack.

Examples
--------
>>> import numpy as np
>>> from vehicle.halfcar import PreviewModel
>>> m = PreviewModel(1.0, np.array([[-2.0]]), np.array([[1.0]]), np.array([[1.0]]), np.array([[1.0]]),
...                  np.array([[0.0]]), np.zeros((1, 1)), np.zeros((1, 1)), False)
>>> round(hinf_norm(m, np.zeros((1, 1)), 0.0).norm, 6)   # 1/(s + 2): peak 1/2 at omega -> 0
0.5
>>> delay_stability(m, np.array([[-1.0]]), 1.0).stable    # dx = -2x - x(t-1): |k| < a, stable
True
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from suspension_core.errors import CertificateError
from suspension_core.params import DesignSpec, VehicleParams
from synthesis.polytope import model_at
from vehicle.halfcar import PreviewModel

__all__ = [
    "DEFAULT_RTOL",
    "closed_loop_response",
    "NormPoint",
    "StabilityResult",
    "CertificateResult",
    "norm_grid",
    "sigma_max_response",
    "sigma_response",
    "hinf_norm",
    "delay_stability",
    "certify",
    "check_certificate",
    "format_certificate_table",
]

log = logging.getLogger(__name__)

DEFAULT_RTOL = 1e-6
"""Relative tolerance on ``worst_norm <= gamma``: floating-point and solver rounding only."""

_SMALL_GAIN = 0.2      # ||L|| below min(this, sin(pi/4m)): |arg F| < pi/4, so no winding in the tail
_CHORD = 0.25          # refine a Nyquist segment while |dF| > _CHORD * min(|F_i|, |F_i+1|)
_DELAY_STEP = 0.25     # Nyquist grid step in omega*tau (rad) where the loop gain is not small
_LOG_PER_DECADE = 200  # Nyquist log-grid density


def norm_grid(omega_min: float = 1e-2, omega_max: float = 1e4, n: int = 2000) -> np.ndarray:
    """The default log frequency grid (rad/s) of the H-infinity sweep."""
    return np.logspace(math.log10(omega_min), math.log10(omega_max), n)


# --------------------------------------------------------------------------------------------------
# frequency responses


def _resolvent(Ag: np.ndarray, B: np.ndarray, s: np.ndarray) -> np.ndarray:
    """``(s I - Ag)^-1 B`` for a vector of complex ``s``: shape (len(s), n, B.shape[1])."""
    n = Ag.shape[0]
    R = s[:, None, None] * np.eye(n) - Ag[None, :, :]
    return np.linalg.solve(R, np.broadcast_to(B.astype(complex), (len(s),) + B.shape))


def closed_loop_response(model: PreviewModel, K: np.ndarray, taus: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """``H(j omega)`` for every delay in ``taus``: shape (len(taus), len(omega), nz, nw)."""
    nw = model.Bg1.shape[1]
    X = _resolvent(model.Ag, np.hstack([model.Bg1, model.Bg2]), 1j * omega)
    Gw, Gu = X[..., :nw], X[..., nw:]
    C1Gw = model.C1 @ Gw                                       # (N, nz, nw)
    if not np.any(K):
        return np.broadcast_to(C1Gw, (len(taus),) + C1Gw.shape)
    m = K.shape[0]
    KGu, KGw = K @ Gu, K @ Gw
    e = np.exp(-1j * np.outer(taus, omega))[..., None, None]     # (T, N, 1, 1)
    M = np.eye(m) - e * KGu[None]
    U = np.linalg.solve(M, e * KGw[None])                      # (T, N, m, nw)
    return C1Gw[None] + (model.C1 @ Gu + model.D1)[None] @ U


def _sigma_max(H: np.ndarray) -> np.ndarray:
    if H.shape[-1] == 1 or H.shape[-2] == 1:
        return np.sqrt(np.sum(np.abs(H) ** 2, axis=(-2, -1)))
    return np.linalg.svd(H, compute_uv=False)[..., 0]


def sigma_max_response(model: PreviewModel, K: np.ndarray, tau: float, omega: np.ndarray) -> np.ndarray:
    """Largest singular value of the delayed closed loop ``H(j omega)`` from w to z1.

    Parameters
    ----------
    model : PreviewModel
        design model (``Ag, Bg1, Bg2, C1, D1``).
    K : ndarray, shape (m, n)
        state-feedback gain, applied as ``u(t) = K xg(t - tau)``; zeros give the open-loop plant.
    tau : float
        constant input delay in s (exact ``e^{-j omega tau}``).
    omega : array_like
        frequencies in rad/s.

    Returns
    -------
    ndarray
        ``sigma_max(H(j omega))``, same shape as ``omega``.  Meaningful as a gain only if the loop is
        stable (see :func:`delay_stability`).
    """
    w = np.atleast_1d(np.asarray(omega, dtype=float))
    return _sigma_max(closed_loop_response(model, np.asarray(K, float), np.array([float(tau)]), w))[0]


def _infer_preview(K: np.ndarray, preview: bool | None) -> bool:
    if preview is not None:
        return preview
    if K.shape[1] == 10:
        return True
    if K.shape[1] == 8:
        return False
    raise CertificateError(f"gain has {K.shape[1]} columns: expected 10 (preview) or 8 (no preview)")


def sigma_response(vehicle: VehicleParams, spec: DesignSpec, K: np.ndarray, tau: float, ms: float, *,
                   preview: bool | None = None, omega: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Data for the Fig. 2-3-like plots: ``sigma_max`` of the closed and the open loop vs frequency.

    Parameters
    ----------
    vehicle, spec : VehicleParams, DesignSpec
    K : ndarray, shape (2, 10) or (2, 8)
        the gain; the preview model is used for 10 columns unless ``preview`` says otherwise.
    tau : float
        constant input delay, s.
    ms : float
        body mass, kg.
    omega : ndarray, optional
        frequencies in rad/s (default :func:`norm_grid`).

    Returns
    -------
    omega, sigma_closed, sigma_open : ndarray
    """
    K = np.asarray(K, dtype=float)
    w = norm_grid() if omega is None else np.asarray(omega, dtype=float)
    model = model_at(vehicle, spec, ms, _infer_preview(K, preview))
    return w, sigma_max_response(model, K, tau, w), sigma_max_response(model, np.zeros_like(K), 0.0, w)


# --------------------------------------------------------------------------------------------------
# H-infinity peak


@dataclass(frozen=True)
class NormPoint:
    """Peak of ``sigma_max(H(j omega))`` for one delay and one model: ``norm`` at ``omega`` rad/s."""

    norm: float
    omega: float


def _resonances(model: PreviewModel, K: np.ndarray, lo: float, hi: float) -> np.ndarray:
    lam = np.linalg.eigvals(model.Ag)
    if np.any(K):
        lam = np.concatenate([lam, np.linalg.eigvals(model.Ag + model.Bg2 @ K)])
    f = np.abs(lam.imag)
    return f[(f > lo) & (f < hi)]


def _peaks(model: PreviewModel, K: np.ndarray, taus: np.ndarray, omega: np.ndarray,
           refine: bool = True, n_refine: int = 3) -> list[NormPoint]:
    """Refined peak for each delay in ``taus`` (one batched sweep, then local refinement)."""
    w = np.unique(np.concatenate([[0.0], omega, _resonances(model, K, omega[0], omega[-1])]))
    S = _sigma_max(closed_loop_response(model, K, taus, w))            # (T, N)
    out = []
    lw = np.log(np.maximum(w, 1e-3 * w[1]))                    # omega = 0 (DC) is evaluated, not refined
    for t, tau in enumerate(taus):
        s = S[t]
        i_best = int(np.argmax(s))
        best = NormPoint(float(s[i_best]), float(w[i_best]))
        if i_best == len(w) - 1:
            log.warning("H-infinity peak at the top of the grid (%.3g rad/s, tau = %.4g s): may lie beyond",
                        w[-1], tau)
        if refine:
            interior = np.flatnonzero((s[1:-1] >= s[:-2]) & (s[1:-1] >= s[2:])) + 1
            cand = interior[np.argsort(s[interior])[::-1][:n_refine]]
            for i in cand:
                f = lambda x, tau=tau: -float(sigma_max_response(model, K, tau, np.array([math.exp(x)]))[0])  # noqa: E731
                r = minimize_scalar(f, bounds=(lw[i - 1], lw[i + 1]), method="bounded",
                                    options={"xatol": 1e-9})
                if -r.fun > best.norm:
                    best = NormPoint(float(-r.fun), float(math.exp(r.x)))
        out.append(best)
    return out


def hinf_norm(model: PreviewModel, K: np.ndarray, tau: float, *, omega: np.ndarray | None = None,
              refine: bool = True) -> NormPoint:
    """Peak of ``sigma_max(H(j omega))`` over frequency for one constant delay (no stability check).

    Parameters
    ----------
    model : PreviewModel
    K : ndarray, shape (m, n)
        gain, ``u(t) = K xg(t - tau)``.
    tau : float
        constant delay, s.
    omega : ndarray, optional
        sweep grid (default :func:`norm_grid`); the peak is refined between grid points.
    refine : bool
        refine the three largest local maxima by bounded minimisation in ``log omega``.

    Returns
    -------
    NormPoint
        This is the L-infinity norm on the imaginary axis; it equals the H-infinity norm only when
        :func:`delay_stability` says the loop is stable.
    """
    w = norm_grid() if omega is None else np.asarray(omega, dtype=float)
    return _peaks(model, np.asarray(K, float), np.array([float(tau)]), w, refine)[0]


# --------------------------------------------------------------------------------------------------
# stability of the delayed loop (generalised Nyquist)


@dataclass(frozen=True)
class StabilityResult:
    """Generalised-Nyquist verdict for ``dx = Ag x + Bg2 K x(t - tau)``.

    Attributes
    ----------
    stable : bool
        no closed-loop root with ``Re s >= -decay_margin`` and the count was resolved.
    n_unstable : int
        closed-loop roots with ``Re s > -decay_margin`` (``Z = P - W``).
    n_open_loop_unstable : int
        eigenvalues of ``Ag`` with ``Re > -decay_margin`` (``P``).
    winding : float
        counter-clockwise winding number of ``F`` around 0 over the whole axis (an integer up to
        rounding when ``resolved``).
    min_abs_f : float
        smallest ``|F(j omega)|`` seen (a value near 0 means a root near the axis).
    omega_max : float
        frequency above which the small-gain bound excludes further winding, rad/s.
    n_points : int
        frequencies evaluated.
    decay_margin : float
        shift ``sigma`` of the contour ``Re s = -sigma`` (0 unless ``Ag`` has imaginary-axis poles).
    resolved : bool
        the adaptive grid met the chord criterion everywhere and the winding came out integral.
    """

    stable: bool
    n_unstable: int
    n_open_loop_unstable: int
    winding: float
    min_abs_f: float
    omega_max: float
    n_points: int
    decay_margin: float
    resolved: bool


def _return_difference(Ag: np.ndarray, Bg2: np.ndarray, K: np.ndarray, tau: float, sigma: float,
                       omega: np.ndarray) -> np.ndarray:
    s = -sigma + 1j * omega
    L = np.exp(-s * tau)[:, None, None] * (K @ _resolvent(Ag, Bg2, s))
    return np.linalg.det(np.eye(K.shape[0]) - L)


def delay_stability(model: PreviewModel, K: np.ndarray, tau: float, *, decay_margin: float = 0.0,
                    max_points: int = 400_000) -> StabilityResult:
    """Stability of the delayed loop ``dxg/dt = Ag xg + Bg2 K xg(t - tau)`` by the Nyquist criterion.

    No Pade approximant: ``F(s) = det(I - e^{-s tau} K (sI - Ag)^-1 Bg2)`` is evaluated along
    ``s = -decay_margin + j omega`` and its phase unwrapped on an adaptive grid (module docstring).

    Parameters
    ----------
    model : PreviewModel
        only ``Ag`` and ``Bg2`` are used.
    K : ndarray, shape (m, n)
    tau : float
        constant delay, s (``>= 0``).
    decay_margin : float
        require every root to satisfy ``Re s < -decay_margin``; 0 checks plain stability (then, if
        ``Ag`` has imaginary-axis eigenvalues, a tiny margin is used and logged).
    max_points : int
        cap on the adaptive grid.

    Returns
    -------
    StabilityResult
    """
    Ag, B = np.asarray(model.Ag, float), np.asarray(model.Bg2, float)
    K = np.asarray(K, float)
    if tau < 0:
        raise ValueError(f"tau = {tau!r}: expected >= 0 s")
    lam = np.linalg.eigvals(Ag)
    scale = max(1.0, float(np.max(np.abs(lam))))
    sigma = float(decay_margin)
    if np.any(np.abs(lam.real + sigma) < 1e-9 * scale):
        sigma += 1e-6 * scale
        log.info("Ag has eigenvalues on the contour: Nyquist contour shifted to Re s = %.3g", -sigma)
    P = int(np.sum(lam.real > -sigma))
    if not np.any(K):
        return StabilityResult(P == 0, P, P, 0.0, 1.0, 0.0, 0, sigma, True)

    # ||L|| <= delta bounds every eigenvalue of L by delta, so |arg det(I - L)| <= m asin(delta) <= pi/4
    delta = min(_SMALL_GAIN, math.sin(math.pi / (4 * K.shape[0])))
    growth = math.exp(sigma * tau)
    normA = float(np.linalg.norm(Ag, 2))
    omega_bound = sigma + normA + growth * float(np.linalg.norm(K, 2) * np.linalg.norm(B, 2)) / delta
    dist = np.abs(lam + sigma)
    lo = 1e-3 * min(float(dist[dist > 0].min()) if np.any(dist > 0) else 1.0,
                    1.0 / tau if tau > 0 else math.inf, omega_bound)
    decades = max(1.0, math.log10(omega_bound / lo))
    wlog = np.logspace(math.log10(lo), math.log10(omega_bound), int(decades * _LOG_PER_DECADE) + 1)
    wlog = np.unique(np.concatenate([wlog, np.abs(lam.imag[(np.abs(lam.imag) > lo)
                                                             & (np.abs(lam.imag) < omega_bound)])]))
    Lnorm = growth * np.linalg.svd(K @ _resolvent(Ag, B, -sigma + 1j * wlog), compute_uv=False)[:, 0]
    big = np.flatnonzero(Lnorm >= delta)
    omega_max = float(wlog[min(big[-1] + 1, len(wlog) - 1)]) if big.size else float(wlog[0])

    grid = [np.array([0.0]), wlog[wlog <= omega_max]]
    if tau > 0:
        grid.append(np.arange(0.0, omega_max, _DELAY_STEP / tau))
    w = np.unique(np.concatenate(grid + [np.array([omega_max])]))
    if len(w) > max_points:
        raise CertificateError(f"Nyquist grid needs {len(w)} points (> {max_points}): loop gain too high "
                               f"(||K|| = {np.linalg.norm(K, 2):.3g}) for tau = {tau:.4g} s")
    F = _return_difference(Ag, B, K, tau, sigma, w)
    resolved = True
    for _ in range(60):
        a = np.abs(F)
        bad = np.abs(np.diff(F)) > _CHORD * np.minimum(a[:-1], a[1:])
        bad &= np.diff(w) > 1e-13 * np.maximum(w[1:], 1.0)
        if not bad.any():
            break
        if len(w) + int(bad.sum()) > max_points:
            resolved = False
            break
        mid = 0.5 * (w[:-1][bad] + w[1:][bad])
        Fm = _return_difference(Ag, B, K, tau, sigma, mid)
        w = np.concatenate([w, mid])
        F = np.concatenate([F, Fm])
        order = np.argsort(w)
        w, F = w[order], F[order]
    else:
        resolved = False
    a = np.abs(F)
    if np.any(np.abs(np.diff(F)) > _CHORD * np.minimum(a[:-1], a[1:])):
        resolved = False
    dphi = float(np.sum(np.angle(F[1:] / F[:-1])))
    tail = -float(np.angle(F[-1]))           # from omega_max to infinity, F stays near 1
    winding = (dphi + tail) / math.pi        # over the whole axis: twice the half-axis, / 2 pi
    Wi = int(round(winding))
    if abs(winding - Wi) > 1e-3 or abs(tail) > math.pi / 2:
        resolved = False
    Z = P - Wi
    if not resolved:
        log.warning("Nyquist count unresolved for tau = %.4g s (winding %.4f, min|F| = %.3g): "
                    "treated as not stable", tau, winding, float(a.min()))
    return StabilityResult(resolved and Z == 0, Z, P, winding, float(a.min()), omega_max, len(w), sigma,
                           resolved)


# --------------------------------------------------------------------------------------------------
# the certificate


@dataclass(frozen=True)
class CertificateResult:
    """Outcome of :func:`certify` for one controller.

    Attributes
    ----------
    controller : str
        label ("I", "II", "III", ...).
    gamma : float
        the certified H-infinity bound under test.
    worst_norm : float
        largest closed-loop H-infinity norm over the grid (``inf`` if any grid point is unstable).
    worst_tau, worst_ms, worst_omega : float
        where it occurs (s, kg, rad/s; ``worst_omega`` is nan for an unstable point).
    taus, masses : tuple of float
        the delay (s) and mass (kg) grids.
    peaks : tuple of tuple of float
        ``peaks[i][j]`` = peak of ``sigma_max(H(j omega))`` on the imaginary axis at ``taus[i]``,
        ``masses[j]`` (finite even when unstable; only a norm when stable).
    stable : tuple of tuple of bool
        Nyquist verdict per grid point.
    uncontrolled_norm : float
        H-infinity norm of the open-loop plant (K = 0), worst over ``masses``.
    uncontrolled_ms, uncontrolled_omega : float
        where it occurs.
    rtol : float
        relative tolerance of the comparison with ``gamma`` (:data:`DEFAULT_RTOL`).
    elapsed_s : float
        wall time of the check.
    """

    controller: str
    gamma: float
    worst_norm: float
    worst_tau: float
    worst_ms: float
    worst_omega: float
    taus: tuple[float, ...]
    masses: tuple[float, ...]
    peaks: tuple[tuple[float, ...], ...]
    stable: tuple[tuple[bool, ...], ...]
    uncontrolled_norm: float
    uncontrolled_ms: float
    uncontrolled_omega: float
    rtol: float = DEFAULT_RTOL
    elapsed_s: float = 0.0

    @property
    def all_stable(self) -> bool:
        """Every grid point is stable."""
        return all(all(r) for r in self.stable)

    @property
    def unstable_points(self) -> tuple[tuple[float, float], ...]:
        """(tau, ms) of every unstable grid point."""
        return tuple((t, m) for t, row in zip(self.taus, self.stable) for m, ok in zip(self.masses, row)
                     if not ok)

    @property
    def passed(self) -> bool:
        """All grid points stable and ``worst_norm <= gamma * (1 + rtol)``."""
        return self.all_stable and self.worst_norm <= self.gamma * (1.0 + self.rtol)

    def failure(self) -> str | None:
        """One-line reason the certificate fails, or None if it passed."""
        if not self.all_stable:
            pts = self.unstable_points
            t, m = pts[0]
            return (f"controller {self.controller}: closed loop unstable at tau = {t * 1e3:.4g} ms, "
                    f"ms = {m:.6g} kg ({len(pts)} of {len(self.taus) * len(self.masses)} grid points "
                    f"unstable); certified gamma = {self.gamma:.6g}")
        if not self.passed:
            return (f"controller {self.controller}: H-infinity norm {self.worst_norm:.6g} > certified "
                    f"gamma = {self.gamma:.6g} (rtol {self.rtol:g}) at tau = {self.worst_tau * 1e3:.4g} ms, "
                    f"ms = {self.worst_ms:.6g} kg, omega = {self.worst_omega:.5g} rad/s")
        return None

    def raise_if_failed(self) -> CertificateResult:
        """Return ``self`` if passed, else raise :class:`~suspension_core.errors.CertificateError`."""
        msg = self.failure()
        if msg is not None:
            raise CertificateError(msg)
        return self


def _default_masses(spec: DesignSpec, vehicle: VehicleParams, n_mass: int) -> tuple[float, ...]:
    m = np.concatenate([np.linspace(spec.ms_min, spec.ms_max, max(n_mass, 2)), [vehicle.ms]])
    return tuple(float(x) for x in np.unique(np.round(m, 9)))


def certify(vehicle: VehicleParams, spec: DesignSpec, K: np.ndarray, gamma: float, *,
            controller: str = "?", preview: bool | None = None, delay_free: bool = False,
            taus: Sequence[float] | None = None, masses: Sequence[float] | None = None,
            n_tau: int = 11, n_mass: int = 5, omega: np.ndarray | None = None,
            rtol: float = DEFAULT_RTOL) -> CertificateResult:
    """Check a claimed H-infinity bound ``gamma`` for ``u(t) = K xg(t - tau)`` over delays and masses.

    Parameters
    ----------
    vehicle, spec : VehicleParams, DesignSpec
    K : ndarray, shape (2, 10) or (2, 8)
        gain in physical units (10 columns: preview model, 8: plain model, unless ``preview`` given).
    gamma : float
        the certified bound.
    controller : str
        label for messages and tables.
    delay_free : bool
        check the delay-free claim (``taus = (0,)``), as for Controller III's own certificate.
    taus : sequence of float, optional
        constant delays in s (default ``n_tau`` points over ``[spec.tau_min, spec.tau_max]``).
    masses : sequence of float, optional
        body masses in kg (default ``n_mass`` points over ``[ms_min, ms_max]`` plus the nominal).
    omega : ndarray, optional
        sweep grid (default :func:`norm_grid`).
    rtol : float
        relative tolerance of ``worst_norm <= gamma`` (module docstring).

    Returns
    -------
    CertificateResult
        never raises on a failed check (see :func:`check_certificate`).
    """
    import time

    t0 = time.perf_counter()
    K = np.asarray(K, dtype=float)
    if K.ndim != 2:
        raise CertificateError(f"controller {controller}: gain must be 2-D, got shape {K.shape}")
    if not (gamma > 0 and math.isfinite(gamma)):
        raise CertificateError(f"controller {controller}: certified gamma = {gamma!r} is not a positive number")
    pv = _infer_preview(K, preview)
    if taus is None:
        taus = (0.0,) if delay_free else tuple(np.linspace(spec.tau_min, spec.tau_max, n_tau))
    taus_a = np.array([float(t) for t in taus])
    ms_list = tuple(float(m) for m in masses) if masses is not None else _default_masses(spec, vehicle, n_mass)
    w = norm_grid() if omega is None else np.asarray(omega, dtype=float)

    peaks = np.zeros((len(taus_a), len(ms_list)))
    where = np.zeros((len(taus_a), len(ms_list)))
    stable = np.zeros((len(taus_a), len(ms_list)), dtype=bool)
    unc = NormPoint(-1.0, math.nan)
    unc_ms = math.nan
    for j, ms in enumerate(ms_list):
        model = model_at(vehicle, spec, ms, pv)
        if model.n != K.shape[1]:
            raise CertificateError(f"controller {controller}: gain has {K.shape[1]} columns, model has "
                                   f"{model.n} states")
        ol = _peaks(model, np.zeros_like(K), np.array([0.0]), w)[0]
        if ol.norm > unc.norm:
            unc, unc_ms = ol, ms
        for i, p in enumerate(_peaks(model, K, taus_a, w)):
            peaks[i, j], where[i, j] = p.norm, p.omega
            stable[i, j] = delay_stability(model, K, float(taus_a[i])).stable
    norms = np.where(stable, peaks, np.inf)
    i, j = (int(x) for x in np.unravel_index(int(np.argmax(norms)), norms.shape))
    res = CertificateResult(
        controller=controller, gamma=float(gamma), worst_norm=float(norms[i, j]),
        worst_tau=float(taus_a[i]), worst_ms=ms_list[j],
        worst_omega=float(where[i, j]) if stable[i, j] else math.nan,
        taus=tuple(float(t) for t in taus_a), masses=ms_list,
        peaks=tuple(tuple(float(x) for x in r) for r in peaks),
        stable=tuple(tuple(bool(x) for x in r) for r in stable),
        uncontrolled_norm=unc.norm, uncontrolled_ms=unc_ms, uncontrolled_omega=unc.omega,
        rtol=float(rtol), elapsed_s=time.perf_counter() - t0)
    log.info("certificate %s: gamma %.6g, worst %.6g at tau %.4g s, ms %.6g kg; uncontrolled %.6g; %s "
             "(%.2f s)", controller, res.gamma, res.worst_norm, res.worst_tau, res.worst_ms,
             res.uncontrolled_norm, "passed" if res.passed else "FAILED", res.elapsed_s)
    return res


def check_certificate(vehicle: VehicleParams, spec: DesignSpec, K: np.ndarray, gamma: float,
                      **kwargs) -> CertificateResult:
    """:func:`certify`, raising on failure.

    Raises
    ------
    CertificateError
        one line naming the controller, the norm, gamma and the (tau, ms) where it failed, or the
        instability.
    """
    return certify(vehicle, spec, K, gamma, **kwargs).raise_if_failed()


def format_certificate_table(results: Sequence[CertificateResult]) -> str:
    """Side-by-side table: certified gamma | achieved worst-case norm | uncontrolled norm | stable.

    Examples
    --------
    >>> r = CertificateResult("I", 8.5, 8.1, 0.01, 759.0, 40.0, (0.01,), (759.0,), ((8.1,),), ((True,),),
    ...                       30.0, 621.0, 8.0)
    >>> print(format_certificate_table([r]))  # doctest: +NORMALIZE_WHITESPACE
    controller | certified gamma | achieved worst-case norm | uncontrolled norm | stable | passed | worst at
    -----------+-----------------+--------------------------+-------------------+--------+--------+-------------------------------------
    I          |          8.5000 |                   8.1000 |           30.0000 | 1/1    | yes    | tau 10 ms, ms 759 kg, omega 40 rad/s
    """  # noqa: E501 - the doctest's printed table (its rule line is one word)
    head = ["controller", "certified gamma", "achieved worst-case norm", "uncontrolled norm", "stable",
            "passed", "worst at"]
    rows = []
    for r in results:
        n_ok = sum(sum(row) for row in r.stable)
        n = len(r.taus) * len(r.masses)
        where = (f"tau {r.worst_tau * 1e3:.4g} ms, ms {r.worst_ms:.6g} kg, omega {r.worst_omega:.4g} rad/s"
                 if math.isfinite(r.worst_norm) else
                 "unstable at " + ", ".join(f"({t * 1e3:.4g} ms, {m:.6g} kg)" for t, m in r.unstable_points[:3])
                 + (" ..." if len(r.unstable_points) > 3 else ""))
        rows.append([r.controller, f"{r.gamma:.4f}", f"{r.worst_norm:.4f}", f"{r.uncontrolled_norm:.4f}",
                     f"{n_ok}/{n}", "yes" if r.passed else "NO", where])
    widths = [max(len(h), *(len(row[k]) for row in rows)) if rows else len(h) for k, h in enumerate(head)]
    right = {1, 2, 3}

    def line(cells: list[str]) -> str:
        return " | ".join(c.rjust(wd) if k in right else c.ljust(wd)
                          for k, (c, wd) in enumerate(zip(cells, widths))).rstrip()

    sep = "-+-".join("-" * wd for wd in widths)
    return "\n".join([line(head), sep] + [line(r) for r in rows])
