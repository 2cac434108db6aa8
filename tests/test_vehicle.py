"""vehicle/: the half-car against facts derived by hand, never against the code's own output.

Conventions (seed-decoded.md): q = [zc, phi], G = [[1, 1], [-a, b]], zs = G^T q, so
zsf = zc - a*phi and zsr = zc + b*phi: a POSITIVE pitch phi lowers the front and lifts the rear
(nose-down).  State x = [zsf-zuf, zsr-zur, dzsf, dzsr, zuf-zrf, zur-zrr, dzuf, dzur] (0-based indices
0..7 below), road input W = [dzrf, dzrr], force u = [uf, ur] (positive pushes the body up, the wheel down).

Table 1: ms 690 kg, Iy 1222 kg m^2, muf 40 kg, mur 45 kg, a 1.3 m, b 1.5 m, kf 18 000 N/m, kr 22 000 N/m,
cf = cr = 1000 N s/m, ktf = ktr = 200 000 N/m, g 9.8 m/s^2, v 45 km/h = 12.5 m/s.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.linalg import expm

from suspension_core.config import load_config
from suspension_core.params import VehicleParams
from synthesis.polytope import lambda1, model_at, vertex_models
from vehicle.halfcar import half_car, pade_filter, preview_model

# Table 1, typed in from the paper (not read from the config), so the tests do not depend on it.
TABLE1 = dict(ms=690.0, Iy=1222.0, muf=40.0, mur=45.0, a=1.3, b=1.5, kf=18000.0, kr=22000.0, cf=1000.0,
              cr=1000.0, ktf=200000.0, ktr=200000.0, g=9.8, speed_kmh=45.0)


@pytest.fixture(scope="module")
def p() -> VehicleParams:
    return VehicleParams(**TABLE1)


@pytest.fixture(scope="module")
def spec():
    return load_config().design


def undamped_frequencies(A: np.ndarray) -> np.ndarray:
    """The 4 natural frequencies (rad/s, ascending) of an undamped model: eigenvalues +-j w."""
    ev = np.linalg.eigvals(A)
    assert np.abs(ev.real).max() < 1e-9 * np.abs(ev).max(), "undamped model must have imaginary eigenvalues"
    w = np.sort(ev.imag[ev.imag > 0])
    assert w.size == 4
    return w


def chain_frequencies(m_body: float, k_body: float, m_wheel: float, k_tyre: float) -> np.ndarray:
    """Exact frequencies of the 2-DOF chain  ground -k_tyre- wheel -k_body- body  (no damping).

    det([[k_body - w^2 m_body, -k_body], [-k_body, k_body + k_tyre - w^2 m_wheel]]) = 0
    <=>  m_body m_wheel W^2 - (m_body (k_body + k_tyre) + k_body m_wheel) W + k_body k_tyre = 0,  W = w^2,
    solved with the quadratic formula.
    """
    qa = m_body * m_wheel
    qb = -(m_body * (k_body + k_tyre) + k_body * m_wheel)
    qc = k_body * k_tyre
    disc = math.sqrt(qb * qb - 4 * qa * qc)
    return np.sqrt(np.array([(-qb - disc) / (2 * qa), (-qb + disc) / (2 * qa)]))


# ---------------------------------------------------------------------------------------------------------
# static loads, speed, preview delay


def test_static_tyre_loads_table1(p):
    # Ftf = (b ms g + (a+b) muf g)/(a+b) = (1.5*690*9.8 + 2.8*40*9.8)/2.8 = (10143.0 + 1097.6)/2.8
    #     = 11240.6/2.8 = 4014.5 N
    # Ftr = (a ms g + (a+b) mur g)/(a+b) = (1.3*690*9.8 + 2.8*45*9.8)/2.8 = (8790.6 + 1234.8)/2.8
    #     = 10025.4/2.8 = 3580.5 N
    Ftf, Ftr = p.static_tyre_loads()
    assert abs(Ftf - 4014.5) <= 0.05
    assert abs(Ftr - 3580.5) <= 0.05
    # together they carry the whole car: (690 + 40 + 45) * 9.8 = 7595.0 N
    assert Ftf + Ftr == pytest.approx(7595.0, abs=1e-9)
    # another mass: ms = 621 kg -> Ftf = 1.5*621*3.5 + 40*9.8 = 3260.25 + 392 = 3652.25 N
    #                               Ftr = 1.3*621*3.5 + 45*9.8 = 2825.55 + 441 = 3266.55 N
    assert p.static_tyre_loads(621.0) == pytest.approx((3652.25, 3266.55), abs=1e-9)


def test_speed_and_preview_delay(p):
    # 45 km/h = 45/3.6 = 12.5 m/s;  d = (a + b)/v = 2.8/12.5 = 0.224 s
    assert p.speed == pytest.approx(12.5, rel=1e-15)
    assert p.wheelbase == pytest.approx(2.8, rel=1e-15)
    assert p.preview_delay == pytest.approx(0.224, rel=1e-14)
    # q2/q1 = sqrt(a b) = sqrt(1.95) = 1.3964240043768941
    assert p.q2_default == pytest.approx(1.3964240043768941, rel=1e-15)


# ---------------------------------------------------------------------------------------------------------
# natural frequencies


def test_body_modes_match_quasi_static_two_dof_reduction(p):
    """Undamped Table-1 car: the low pair of the model against the body on the series springs.

    The wheels' modes (~11 Hz) lie far above the body's (~1.2 Hz), so for the body modes each
    corner acts like the suspension spring in series with the tyre:
      kef = kf ktf/(kf + ktf) = 18000*200000/218000 = 16513.76 N/m
      ker = kr ktr/(kr + ktr) = 22000*200000/222000 = 19819.82 N/m
    Potential energy 1/2 zs^T Keff zs with zs = G^T q gives K = G Keff G^T:
      K11 = kef + ker = 36333.6,  K12 = -a kef + b ker = 8261.8,  K22 = a^2 kef + b^2 ker = 72502.8
    and det(K - w^2 diag(ms, Iy)) = 0:
      ms Iy W^2 - (K11 Iy + K22 ms) W + (K11 K22 - K12^2) = 0,  W = w^2
    -> w = 6.81 and 8.10 rad/s (coupled heave/pitch; uncoupled estimates sqrt(K11/ms) = 7.26, sqrt(K22/Iy) = 7.70).
    """
    pu = dataclasses.replace(p, cf=0.0, cr=0.0)
    w = undamped_frequencies(half_car(pu).A)
    kef = p.kf * p.ktf / (p.kf + p.ktf)
    ker = p.kr * p.ktr / (p.kr + p.ktr)
    assert kef == pytest.approx(16513.76, abs=0.01) and ker == pytest.approx(19819.82, abs=0.01)
    K11, K12, K22 = kef + ker, -p.a * kef + p.b * ker, p.a**2 * kef + p.b**2 * ker
    qa, qb, qc = p.ms * p.Iy, -(K11 * p.Iy + K22 * p.ms), K11 * K22 - K12**2
    disc = math.sqrt(qb * qb - 4 * qa * qc)
    w_body = np.sqrt([(-qb - disc) / (2 * qa), (-qb + disc) / (2 * qa)])
    assert w_body == pytest.approx([6.81, 8.10], abs=0.01)
    np.testing.assert_allclose(w[:2], w_body, rtol=0.01)
    # body modes roughly 1.08 Hz and 1.29 Hz
    assert 1.0 < w[0] / (2 * math.pi) < 1.2 and 1.2 < w[1] / (2 * math.pi) < 1.4


def test_wheel_hop_frequencies(p):
    # the body barely moves at wheel hop: each wheel sees its suspension spring and its tyre in parallel
    #   front  sqrt((kf + ktf)/muf) = sqrt(218000/40) = sqrt(5450)   = 73.82 rad/s (11.75 Hz)
    #   rear   sqrt((kr + ktr)/mur) = sqrt(222000/45) = sqrt(4933.3) = 70.24 rad/s (11.18 Hz)
    # so the rear wheel hops lower than the front one
    w = undamped_frequencies(half_car(dataclasses.replace(p, cf=0.0, cr=0.0)).A)
    assert math.sqrt(5450.0) == pytest.approx(73.82, abs=0.01)
    np.testing.assert_allclose(w[2:], [math.sqrt(222000 / 45), math.sqrt(218000 / 40)], rtol=0.01)


def test_symmetric_car_heave_and_pitch_decouple_exactly():
    """a = b, kf = kr, ktf = ktr, muf = mur, no damping: heave and pitch decouple.

    Heave (zsf = zsr = zc, zuf = zur = zw): body ms on 2k, wheels 2mu on 2kt
      -> chain(ms, 2k, 2mu, 2kt); the common factor 2 cancels from the wheel row:
         ms mu W^2 - (ms (k + kt) + 2 k mu) W + 2 k kt = 0.
    Pitch (zsf = -a phi, zsr = +a phi, zuf = -a psi, zur = +a psi): kinetic energy
      1/2 Iy phi'^2 + 2 * 1/2 mu a^2 psi'^2, potential 2 * 1/2 k a^2 (phi - psi)^2 + 2 * 1/2 kt a^2 psi^2
      -> chain(Iy, 2a^2 k, 2a^2 mu, 2a^2 kt).
    These are exact for the 4-DOF model; the quasi-static reduction of the same car gives
    w_heave^2 = 2 keff/ms and w_pitch^2 = 2 a^2 keff/Iy, keff = k kt/(k + kt).
    """
    a, k, kt, mu, ms, Iy = 1.4, 20000.0, 200000.0, 42.5, 690.0, 1222.0
    ps = VehicleParams(ms=ms, Iy=Iy, muf=mu, mur=mu, a=a, b=a, kf=k, kr=k, cf=0.0, cr=0.0, ktf=kt, ktr=kt,
                       g=9.8, speed_kmh=45.0)
    car = half_car(ps)
    w = undamped_frequencies(car.A)
    heave = chain_frequencies(ms, 2 * k, 2 * mu, 2 * kt)
    pitch = chain_frequencies(Iy, 2 * a * a * k, 2 * a * a * mu, 2 * a * a * kt)
    np.testing.assert_allclose(w, np.sort(np.concatenate([heave, pitch])), rtol=1e-9)
    keff = k * kt / (k + kt)
    assert heave[0] == pytest.approx(math.sqrt(2 * keff / ms), rel=0.01)
    assert pitch[0] == pytest.approx(math.sqrt(2 * a * a * keff / Iy), rel=0.01)
    # the heave modes' shapes are symmetric: zsf-zuf = zsr-zur, dzsf = dzsr, zuf-zrf = zur-zrr, dzuf = dzur
    ev, V = np.linalg.eig(car.A)
    for wh in heave:
        v = V[:, np.argmin(np.abs(ev - 1j * wh))]
        np.testing.assert_allclose(v[0::2], v[1::2], atol=1e-9 * np.abs(v).max())
    # ... and the pitch modes' antisymmetric
    for wp in pitch:
        v = V[:, np.argmin(np.abs(ev - 1j * wp))]
        np.testing.assert_allclose(v[0::2], -v[1::2], atol=1e-9 * np.abs(v).max())


# ---------------------------------------------------------------------------------------------------------
# the Pade preview filter


def _pade_response(d: float, w: np.ndarray) -> np.ndarray:
    Ae, Be, Ce, De = pade_filter(d)
    return np.array([(Ce @ np.linalg.solve(1j * wk * np.eye(2) - Ae, Be)).item() + De for wk in w])


@pytest.mark.parametrize("d", [0.224, 0.05, 1.0])
def test_pade_frequency_response_is_the_second_order_approximant(d):
    # H(s) = (s^2 - b1 s + b0)/(s^2 + b1 s + b0), b1 = 6/d, b0 = 12/d^2 (the [2/2] Pade of e^{-sd}).
    # By hand from the realisation: (sI - A)^-1 = [[s + b1, 1], [-b0, s]]/(s^2 + b1 s + b0), so
    # C (sI - A)^-1 B = ((s + b1)(-2 b1) + 6 b0)/den = (-2 b1 s - 2*36/d^2 + 72/d^2)/den = -2 b1 s/den,
    # and 1 - 2 b1 s/den = (s^2 - b1 s + b0)/den.
    w = np.logspace(-3, 3, 61) / d
    b1, b0 = 6.0 / d, 12.0 / d**2
    s = 1j * w
    H_hand = (s * s - b1 * s + b0) / (s * s + b1 * s + b0)
    H = _pade_response(d, w)
    np.testing.assert_allclose(H, H_hand, rtol=1e-12, atol=0)
    # all-pass: numerator and denominator are conjugate on the imaginary axis
    np.testing.assert_allclose(np.abs(H), 1.0, rtol=0, atol=1e-12)
    # the filter is stable: poles at s = (-b1 +- sqrt(b1^2 - 4 b0))/2 = (-3 +- j sqrt(3))/d
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(pade_filter(d)[0])),
                               np.sort_complex(np.array([-3 - 1j * math.sqrt(3), -3 + 1j * math.sqrt(3)]) / d),
                               rtol=1e-12)


def test_pade_approaches_the_delay_at_low_frequency():
    # [m/n] Pade of e^{-x}: e^{-x} - R(x) ~ (-1)^{n+1} m! n!/((m+n)! (m+n+1)!) x^{m+n+1};
    # m = n = 2: 2! 2!/(4! 5!) = 4/2880 = 1/720.  On x = j w d the all-pass phase is
    # -2 atan(b1 w/(b0 - w^2)) = -2 atan(6x/(12 - x^2)) = -x + x^5/720 + O(x^7): the filter lags
    # slightly LESS than the delay, by (w d)^5/720 rad.
    d = 0.224
    x = np.linspace(0.005, 0.2, 40)                 # x = w d
    H = _pade_response(d, x / d)
    err = np.angle(H * np.exp(1j * x))             # phase(H) - phase(e^{-j w d})
    assert np.all(np.abs(err) < 1e-3)
    assert np.all(np.abs(H - np.exp(-1j * x)) < 1e-3)
    small = x <= 0.1
    np.testing.assert_allclose(err[small], x[small] ** 5 / 720, rtol=1e-2)
    assert np.all(err > 0)
    # at w d = 1 still within 1.5e-3 rad (1/720 = 1.4e-3), but at w d = pi it is a poor model
    assert abs(np.angle(_pade_response(d, np.array([1 / d]))[0] * np.exp(1j))) < 1.5e-3
    assert abs(np.angle(_pade_response(d, np.array([math.pi / d]))[0] * np.exp(1j * math.pi))) > 0.1


def test_pade_rejects_nonpositive_delay():
    for d in (0.0, -0.1, float("nan")):
        with pytest.raises(ValueError):
            pade_filter(d)


def test_preview_model_reproduces_the_rear_input_delayed(p):
    """Constant front road velocity w = 1 m/s from rest, through the augmented model's filter block.

    Steady state of the filter: A_eta eta + B_eta = 0 with A_eta^-1 = [[-b1, -1], [b0, 0]]/b0:
      eta = -A_eta^-1 B_eta = -[[-b1, -1], [b0, 0]] [-2 b1, 6 b0]^T / b0 = -[2 b1^2 - 6 b0, -2 b0 b1]/b0
          = [0, 2 b1]   (b1^2 = 36/d^2 = 3 b0),
    so dzrr = eta1 + w -> w: the rear velocity approaches the front one.  And the rear road
    displacement zrr = int dzrr lags the front ramp by exactly d: H(s)/s^2 = 1/s^2 + H'(0)/s + ...,
    H'(0) = -2 b1/b0 = -d, so zrr(T) -> T - d (a delay of d, as the true e^{-sd}).
    """
    d = p.preview_delay
    pm = preview_model(half_car(p), d)
    Ag, Bg1 = pm.Ag, pm.Bg1
    assert pm.n == 10 and pm.preview
    # the filter is driven by w only (block-triangular), and eta1 enters the rear tyre-deflection row only
    np.testing.assert_array_equal(Ag[8:, :8], 0.0)
    np.testing.assert_array_equal(Ag[:8, 8], np.eye(8)[5] * -1.0)   # d(zur - zrr)/dt = dzur - (eta1 + w)
    np.testing.assert_array_equal(Ag[:8, 9], 0.0)
    # w enters both tyre deflections with -1 (the rear through the Pade feedthrough D_eta = 1)
    np.testing.assert_array_equal(Bg1[:8, 0], -np.eye(8)[4] - np.eye(8)[5])
    Ae, Be = Ag[8:, 8:], Bg1[8:]
    b1 = 6.0 / d
    np.testing.assert_allclose(np.linalg.solve(Ae, -Be).ravel(), [0.0, 2 * b1], atol=1e-9 * b1)
    # states [eta1, eta2, w, zrr]: d eta = Ae eta + Be w, dw = 0, dzrr = eta1 + w
    M = np.zeros((4, 4))
    M[:2, :2], M[:2, 2:3], M[3, 0], M[3, 2] = Ae, Be, 1.0, 1.0
    x0 = np.array([0.0, 0.0, 1.0, 0.0])
    for T in (10 * d, 3.0):                        # transients decay like e^{-3t/d}
        xT = expm(M * T) @ x0
        dzrr = xT[0] + xT[2]
        assert dzrr == pytest.approx(1.0, abs=1e-9)
        assert xT[3] == pytest.approx(T - d, abs=1e-9)


# ---------------------------------------------------------------------------------------------------------
# signs and exact accelerations


def test_positive_front_force_lifts_front_body_corner_and_pushes_front_wheel_down(p):
    # from rest (x = 0), u = [uf, 0]: corner accelerations = G^T Ms^-1 G u, with
    # G^T Ms^-1 G = [[1/ms + a^2/Iy, 1/ms - ab/Iy], [1/ms - ab/Iy, 1/ms + b^2/Iy]];
    #   d2zsf = uf (1/690 + 1.69/1222) = uf * 2.8323e-3  (> 0, up)
    #   d2zsr = uf (1/690 - 1.95/1222) = uf * -1.4647e-4 (the pitch outweighs the heave at the rear)
    #   d2zuf = -uf/muf = -uf/40,  d2zur = 0
    car = half_car(p)
    uf = 1000.0
    dx = car.A @ np.zeros(8) + car.B2 @ np.array([uf, 0.0])
    assert dx[2] == pytest.approx(uf * (1 / 690 + 1.3**2 / 1222), rel=1e-12)
    assert dx[2] == pytest.approx(2.8323, abs=1e-4) and dx[2] > 0
    assert dx[3] == pytest.approx(uf * (1 / 690 - 1.3 * 1.5 / 1222), rel=1e-12)
    assert dx[6] == pytest.approx(-uf / 40, rel=1e-12) and dx[6] < 0
    assert dx[7] == 0.0
    np.testing.assert_array_equal(dx[[0, 1, 4, 5]], 0.0)  # no velocities yet: deflections do not move
    # body heave and pitch: d2zc = uf/ms > 0, d2phi = -a uf/Iy < 0 (nose UP: the front rises)
    acc = car.Dacc @ np.array([uf, 0.0])
    assert acc == pytest.approx([uf / 690, -1.3 * uf / 1222], rel=1e-12)


def test_positive_rear_force_pitches_the_body_nose_down(p):
    # zsr = zc + b phi: ur > 0 gives d2phi = +b ur/Iy > 0, i.e. the rear rises and the nose goes DOWN
    #   d2zsr = ur (1/ms + b^2/Iy) > 0, d2zsf = ur (1/ms - ab/Iy) < 0, d2zur = -ur/mur, d2zuf = 0
    car = half_car(p)
    ur = 1000.0
    acc = car.Dacc @ np.array([0.0, ur])
    assert acc == pytest.approx([ur / 690, 1.5 * ur / 1222], rel=1e-12)
    assert acc[1] > 0
    dx = car.B2 @ np.array([0.0, ur])
    assert dx[3] == pytest.approx(ur * (1 / 690 + 1.5**2 / 1222), rel=1e-12) and dx[3] > 0
    assert dx[2] == pytest.approx(ur * (1 / 690 - 1.3 * 1.5 / 1222), rel=1e-12) and dx[2] < 0
    assert dx[7] == pytest.approx(-ur / 45, rel=1e-12)
    assert dx[6] == 0.0


def test_spring_and_tyre_forces_have_restoring_signs(p):
    car = half_car(p)
    # front suspension compressed by 1 cm (zsf - zuf = -0.01): the spring pushes the body corner up and
    # the wheel down: d2zc = kf*0.01/ms = 180/690, d2zuf = -kf*0.01/muf = -180/40 = -4.5
    x = np.zeros(8)
    x[0] = -0.01
    dx = car.A @ x
    assert (car.Cacc @ x)[0] == pytest.approx(180 / 690, rel=1e-12)
    assert dx[6] == pytest.approx(-4.5, rel=1e-12)
    # front tyre compressed by 1 mm (zuf - zrf = -0.001): the road pushes the wheel up, ktf*0.001/muf = 5
    x = np.zeros(8)
    x[4] = -0.001
    assert (car.A @ x)[6] == pytest.approx(5.0, rel=1e-12)
    # body corner moving up relative to its wheel (dzsf = 1 m/s): the deflection grows at 1 m/s and the
    # front damper force cf*1 = 1000 N pulls the body down (d2zc = -1000/690) and the wheel up (+1000/40)
    x = np.zeros(8)
    x[2] = 1.0
    dx = car.A @ x
    assert dx[0] == 1.0 and dx[6] == pytest.approx(1000 / 40, rel=1e-12)
    assert (car.Cacc @ x)[0] == pytest.approx(-1000 / 690, rel=1e-12)


def test_road_velocity_compresses_the_tyre(p):
    # d(zuf - zrf)/dt = dzuf - dzrf: a rising road (dzrf > 0) under a wheel at rest compresses the tyre
    car = half_car(p)
    dx = car.B1 @ np.array([1.0, 0.0])
    np.testing.assert_array_equal(dx, -np.eye(8)[4])
    dx = car.B1 @ np.array([0.0, 1.0])
    np.testing.assert_array_equal(dx, -np.eye(8)[5])
    # plain model (no preview): w = [dzrf, dzrr], same B1
    pm = preview_model(car, None)
    assert not pm.preview and pm.n == 8
    np.testing.assert_array_equal(pm.Bg1, car.B1)


# ---------------------------------------------------------------------------------------------------------
# outputs


def test_z1_is_weighted_body_acceleration_from_the_corner_forces(p):
    # corner forces on the body: F_i = -k_i (zs_i - zu_i) - c_i (dzs_i - dzu_i) + u_i
    # d2zc = (Ff + Fr)/ms, d2phi = (-a Ff + b Fr)/Iy, z1 = [q1 d2zc, q2 d2phi], q1 = 1, q2 = sqrt(ab)
    rng = np.random.default_rng(20190301)
    car = half_car(p)
    pm = preview_model(car, p.preview_delay)
    q2 = math.sqrt(1.3 * 1.5)
    for _ in range(5):
        x = rng.normal(scale=[0.02, 0.02, 0.3, 0.3, 0.005, 0.005, 0.5, 0.5])
        u = rng.normal(scale=800.0, size=2)
        Ff = -18000 * x[0] - 1000 * (x[2] - x[6]) + u[0]
        Fr = -22000 * x[1] - 1000 * (x[3] - x[7]) + u[1]
        zc2, phi2 = (Ff + Fr) / 690, (-1.3 * Ff + 1.5 * Fr) / 1222
        np.testing.assert_allclose(car.C1 @ x + car.D1 @ u, [zc2, q2 * phi2], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(car.Cacc @ x + car.Dacc @ u, [zc2, phi2], rtol=1e-12, atol=1e-12)
        # the body-corner rows of the state equation are G^T [d2zc, d2phi]
        dx = car.A @ x + car.B2 @ u
        np.testing.assert_allclose(dx[2:4], [zc2 - 1.3 * phi2, zc2 + 1.5 * phi2], rtol=1e-12, atol=1e-12)
        # the preview model's z1 ignores the filter states
        xg = np.concatenate([x, rng.normal(size=2)])
        np.testing.assert_allclose(pm.C1 @ xg + pm.D1 @ u, [zc2, q2 * phi2], rtol=1e-12, atol=1e-12)
    # explicit weights
    car2 = half_car(p, q1=2.0, q2=0.5)
    x = np.zeros(8)
    np.testing.assert_allclose(car2.D1 @ np.array([690.0, 0.0]), [2.0, 0.5 * -1.3 * 690 / 1222], rtol=1e-12)
    assert (car2.C1 @ x == 0).all()


def test_z2_rows_normalise_by_travel_static_load_and_force_limit(p):
    # z2 = [(zsf-zuf)/zmax, (zsr-zur)/zmax, ktf (zuf-zrf)/Ftf, ktr (zur-zrr)/Ftr, uf/umax, ur/umax]
    #    zmax = 0.1 m, Ftf = 4014.5 N, Ftr = 3580.5 N, umax = 1500 N
    C2 = np.zeros((6, 8))
    C2[0, 0] = C2[1, 1] = 10.0
    C2[2, 4] = 200000 / 4014.5
    C2[3, 5] = 200000 / 3580.5
    D2 = np.zeros((6, 2))
    D2[4, 0] = D2[5, 1] = 1 / 1500
    for ms in (690.0, 621.0, 759.0):     # C2 uses the nominal static loads at every mass (paper)
        car = half_car(p, ms)
        np.testing.assert_allclose(car.C2, C2, rtol=1e-4, atol=0)   # 4014.5 is exact to 0.05 N
        np.testing.assert_allclose(car.D2, D2, rtol=1e-15, atol=0)
    # a 1 mm front tyre deflection is 200 N, 4.98 % of the front static load
    x = np.zeros(8)
    x[4] = 0.001
    assert (half_car(p).C2 @ x)[2] == pytest.approx(200 / 4014.5, rel=1e-4)
    # other limits; static_mass = 621 kg -> Ftf = 3652.25 N, Ftr = 3266.55 N (see the static-load test)
    car = half_car(p, 621.0, zmax=0.05, umax=3000.0, static_mass=621.0)
    assert car.C2[0, 0] == pytest.approx(20.0) and car.D2[4, 0] == pytest.approx(1 / 3000)
    assert car.C2[2, 4] == pytest.approx(200000 / 3652.25, rel=1e-12)
    assert car.C2[3, 5] == pytest.approx(200000 / 3266.55, rel=1e-12)


# ---------------------------------------------------------------------------------------------------------
# the body-mass polytope


def test_lambda1_is_045_at_the_nominal_mass(spec):
    # lambda1 = (1/690 - 1/759)/(1/621 - 1/759) = [69/(690*759)]/[138/(621*759)]
    #         = (69/138)(621/690) = 0.5 * 0.9 = 0.45
    assert (spec.ms_min, spec.ms_max) == (621.0, 759.0)
    assert lambda1(690.0, spec) == pytest.approx(0.45, rel=1e-12)
    assert lambda1(621.0, spec) == pytest.approx(1.0, rel=1e-12)
    assert lambda1(759.0, spec) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("preview", [True, False])
def test_model_is_affine_in_inverse_mass(p, spec, preview):
    # every matrix depends on ms only through 1/ms (T = G^T diag(1/ms, 1/Iy) G), and
    # 1/690 = 0.45/621 + 0.55/759, so M(690) = 0.45 M(621) + 0.55 M(759) exactly
    assert 0.45 / 621 + 0.55 / 759 == pytest.approx(1 / 690, rel=1e-14)
    lo, hi = vertex_models(p, spec, preview)
    assert (lo.ms, hi.ms) == (621.0, 759.0)
    mid = model_at(p, spec, 690.0, preview)
    l1 = 0.45
    for name in ("Ag", "Bg1", "Bg2", "C1", "D1", "C2", "D2"):
        M_lo, M_hi, M_mid = getattr(lo, name), getattr(hi, name), getattr(mid, name)
        scale = max(1.0, np.abs(M_mid).max())
        np.testing.assert_allclose(l1 * M_lo + (1 - l1) * M_hi, M_mid, rtol=0, atol=1e-12 * scale, err_msg=name)
    # it is NOT affine in ms itself: interpolating with (759 - 690)/(759 - 621) = 0.5 misses
    assert np.abs(0.5 * lo.Bg2 + 0.5 * hi.Bg2 - mid.Bg2).max() > 1e-6
