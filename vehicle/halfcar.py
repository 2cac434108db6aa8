"""The 4-DOF half-car of Pang et al. (2019), eq. 1-3 and 12, and its wheelbase-preview augmentation.

State ``x = [zsf-zuf, zsr-zur, dzsf, dzsr, zuf-zrf, zur-zrr, dzuf, dzur]`` (suspension deflections,
body-corner velocities, tyre deflections, wheel velocities), road input ``W = [dzrf, dzrr]`` (road
vertical *velocities*), actuator forces ``u = [uf, ur]`` (positive pushes the body up and the wheel
down).  The preview-augmented model adds the 2-state Pade filter that predicts ``dzrr`` from ``dzrf``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from suspension_core.params import VehicleParams

__all__ = [
    "STATE_NAMES", "STATE_UNITS", "AUG_STATE_NAMES", "AUG_STATE_UNITS",
    "HalfCar", "PreviewModel", "half_car", "pade_filter", "preview_model",
]

STATE_NAMES = ("zsf-zuf", "zsr-zur", "dzsf", "dzsr", "zuf-zrf", "zur-zrr", "dzuf", "dzur")
STATE_UNITS = ("m", "m", "m/s", "m/s", "m", "m", "m/s", "m/s")
AUG_STATE_NAMES = STATE_NAMES + ("eta1", "eta2")
AUG_STATE_UNITS = STATE_UNITS + ("m/s", "m/s^2")


@dataclass(frozen=True)
class HalfCar:
    """Continuous-time half-car for one body mass.

    ``dx = A x + B1 W + B2 u``; ``z1 = C1 x + D1 u`` = [q1 d2zc, q2 d2phi];
    ``z2 = C2 x + D2 u`` = normalised [deflections/zmax, tyre-load ratios, u/umax] (6 rows);
    ``Cacc x + Dacc u`` = [d2zc, d2phi] (unweighted, SI).
    """

    ms: float
    A: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    C1: np.ndarray
    D1: np.ndarray
    C2: np.ndarray
    D2: np.ndarray
    Cacc: np.ndarray
    Dacc: np.ndarray


def half_car(p: VehicleParams, ms: float | None = None, *, q1: float = 1.0, q2: float | None = None,
             zmax: float = 0.1, umax: float = 1500.0, static_mass: float | None = None) -> HalfCar:
    """Build the half-car matrices (paper eq. 3 and 12) for body mass ``ms``.

    Parameters
    ----------
    p : VehicleParams
    ms : float, optional
        body mass (default: the nominal ``p.ms``).
    q1, q2 : float
        output weights on heave and pitch acceleration (``q2`` defaults to ``q1*sqrt(a b)``).
    zmax, umax : float
        normalisation of the constraint outputs.
    static_mass : float, optional
        mass used for the static tyre loads in the tyre-load ratio (default: nominal; the paper's
        C2 is mass-independent).
    """
    m = p.ms if ms is None else ms
    q2 = q1 * p.q2_default if q2 is None else q2
    G = np.array([[1.0, 1.0], [-p.a, p.b]])
    Ms = np.diag([m, p.Iy])
    Mu = np.diag([p.muf, p.mur])
    Ks = np.diag([p.kf, p.kr])
    Cs = np.diag([p.cf, p.cr])
    Ku = np.diag([p.ktf, p.ktr])
    Msi = np.linalg.inv(Ms)
    Mui = np.linalg.inv(Mu)
    T = G.T @ Msi @ G
    Z, Id = np.zeros((2, 2)), np.eye(2)
    A = np.block([
        [Z, Id, Z, -Id],
        [-T @ Ks, -T @ Cs, Z, T @ Cs],
        [Z, Z, Z, Id],
        [Mui @ Ks, Mui @ Cs, -Mui @ Ku, -Mui @ Cs],
    ])
    B1 = np.vstack([Z, Z, -Id, Z])
    B2 = np.vstack([Z, T, Z, -Mui])
    # body accelerations [d2zc, d2phi] = Ms^-1 G (Ks(zu-zs) + Cs(dzu-dzs) + u)
    Cacc = Msi @ G @ np.hstack([-Ks, -Cs, Z, Cs])
    Dacc = Msi @ G
    Wq = np.diag([q1, q2])
    Ft = p.static_tyre_loads(p.ms if static_mass is None else static_mass)
    C2 = np.zeros((6, 8))
    C2[0, 0] = C2[1, 1] = 1.0 / zmax
    C2[2, 4] = p.ktf / Ft[0]
    C2[3, 5] = p.ktr / Ft[1]
    D2 = np.zeros((6, 2))
    D2[4, 0] = D2[5, 1] = 1.0 / umax
    return HalfCar(ms=m, A=A, B1=B1, B2=B2, C1=Wq @ Cacc, D1=Wq @ Dacc, C2=C2, D2=D2, Cacc=Cacc, Dacc=Dacc)


def pade_filter(d: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Second-order Pade model of the wheelbase delay ``e^{-sd}`` (paper eq. 10-11).

    Returns ``(A_eta, B_eta, C_eta, D_eta)`` with ``dzrr ~= C_eta eta + D_eta dzrf``, whose transfer
    function is ``(s^2 - b1 s + b0)/(s^2 + b1 s + b0)``, ``b1 = 6/d``, ``b0 = 12/d^2``.
    """
    if not d > 0:
        raise ValueError(f"preview delay d = {d!r}: expected > 0 s")
    b1, b0 = 6.0 / d, 12.0 / d**2
    A_eta = np.array([[0.0, 1.0], [-b0, -b1]])
    B_eta = np.array([[-2.0 * b1], [6.0 * b0]])
    C_eta = np.array([[1.0, 0.0]])
    return A_eta, B_eta, C_eta, 1.0


@dataclass(frozen=True)
class PreviewModel:
    """Generic design model ``dxg = Ag xg + Bg1 w + Bg2 u(t-tau)``, ``z1 = C1 xg + D1 u``,
    ``z2 = C2 xg + D2 u`` for one polytope vertex (``w`` scalar front road velocity when previewed,
    else the 2-vector ``[dzrf, dzrr]``)."""

    ms: float
    Ag: np.ndarray
    Bg1: np.ndarray
    Bg2: np.ndarray
    C1: np.ndarray
    D1: np.ndarray
    C2: np.ndarray
    D2: np.ndarray
    preview: bool

    @property
    def n(self) -> int:
        return self.Ag.shape[0]


def preview_model(car: HalfCar, d: float | None) -> PreviewModel:
    """Augment ``car`` with the Pade preview filter (paper eq. 13); ``d=None`` gives the plain model
    (Controller II: state x only, disturbance W = [dzrf, dzrr])."""
    if d is None:
        return PreviewModel(car.ms, car.A, car.B1, car.B2, car.C1, car.D1, car.C2, car.D2, False)
    Ae, Be, Ce, De = pade_filter(d)
    D_eta = np.array([[0.0, 0.0], [1.0, 0.0]])  # dzrr = eta1 + dzrf enters the rear row of B1
    E_eta = np.array([[1.0], [1.0]])
    Ag = np.block([[car.A, car.B1 @ D_eta], [np.zeros((2, 8)), Ae]])
    Bg1 = np.vstack([car.B1 @ E_eta, Be])
    Bg2 = np.vstack([car.B2, np.zeros((2, 2))])
    pad = np.zeros((car.C1.shape[0], 2))
    C1 = np.hstack([car.C1, pad])
    C2 = np.hstack([car.C2, np.zeros((car.C2.shape[0], 2))])
    return PreviewModel(car.ms, Ag, Bg1, Bg2, C1, car.D1, C2, car.D2, True)
