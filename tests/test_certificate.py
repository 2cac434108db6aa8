"""Tests of the independent frequency-domain certificate check (synthesis/certificate.py)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from suspension_core.config import load_config
from suspension_core.errors import CertificateError
from synthesis.certificate import (
    CertificateResult,
    certify,
    check_certificate,
    delay_stability,
    format_certificate_table,
    hinf_norm,
    norm_grid,
    sigma_max_response,
    sigma_response,
)
from synthesis.polytope import model_at, vertex_models
from vehicle.halfcar import PreviewModel


def _ss(A, B1, B2, C1, D1) -> PreviewModel:
    A, B1, B2, C1, D1 = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (A, B1, B2, C1, D1))
    n = A.shape[0]
    return PreviewModel(1.0, A, B1, B2, C1, D1, np.zeros((1, n)), np.zeros((1, B2.shape[1])), False)


def _pade_closed_loop_abscissa(model: PreviewModel, K: np.ndarray, tau: float, N: int = 8) -> tuple[float, int]:
    """Rightmost root and RHP count of the loop with each actuator delay replaced by an [N/N] Pade
    approximant (closed-form coefficients) - an independent cross-check for the Nyquist count."""
    # exp(-x) ~ p(-x)/p(x), p(x) = sum c_k x^k, c_k = (2N-k)! N! / ((2N)! k! (N-k)!), x = s tau
    c = np.array([math.factorial(2 * N - k) * math.factorial(N)
                  / (math.factorial(2 * N) * math.factorial(k) * math.factorial(N - k)) for k in range(N + 1)])
    num = c * (-1.0) ** np.arange(N + 1)
    # controllable canonical form in x, then s = x / tau
    den = c / c[N]
    nn = num / c[N]
    A = np.zeros((N, N))
    A[:-1, 1:] = np.eye(N - 1)
    A[-1, :] = -den[:N]
    B = np.zeros((N, 1))
    B[-1, 0] = 1.0
    D = nn[N]
    C = (nn[:N] - D * den[:N])[None, :]
    A = A / tau
    C = C / tau
    m, n = K.shape
    Ab, Bb, Cb, Db = np.kron(np.eye(m), A), np.kron(np.eye(m), B), np.kron(np.eye(m), C), D * np.eye(m)
    Acl = np.block([[model.Ag + model.Bg2 @ Db @ K, model.Bg2 @ Cb], [Bb @ K, Ab]])
    lam = np.linalg.eigvals(Acl)
    return float(lam.real.max()), int(np.sum(lam.real > 0))


# ------------------------------------------------------------------------------------------------
# (a) H-infinity norm against closed forms


def test_first_order_norm_closed_form():
    a, b, c, k = 2.0, 3.0, 5.0, 4.0
    m = _ss(-a, b, 1.0, c, 0.0)
    # open loop c b/(s + a): peak |cb|/a at DC
    assert hinf_norm(m, np.zeros((1, 1)), 0.0).norm == pytest.approx(c * b / a, rel=1e-12)
    # u = -k x, no delay: c b/(s + a + k)
    assert hinf_norm(m, np.array([[-k]]), 0.0).norm == pytest.approx(c * b / (a + k), rel=1e-12)


@pytest.mark.parametrize("tau", [0.0, 0.01, 0.5, 3.0])
def test_delay_only_in_series_leaves_gain_unchanged(tau):
    # Bg2 = 0 (no feedback), C1 = 0: H = D1 K e^{-j w tau} b/(j w + a); |H| does not depend on tau
    a, b, d, k = 2.0, 3.0, 0.7, 4.0
    m = _ss(-a, b, 0.0, 0.0, d)
    p = hinf_norm(m, np.array([[k]]), tau)
    assert p.norm == pytest.approx(d * k * b / a, rel=1e-12)
    w = np.logspace(-2, 3, 50)
    assert np.allclose(sigma_max_response(m, np.array([[k]]), tau, w), d * k * b / np.abs(1j * w + a))


def test_lightly_damped_peak_is_refined():
    # wn^2/(s^2 + 2 zeta wn s + wn^2): peak 1/(2 zeta sqrt(1 - zeta^2)) at wn sqrt(1 - 2 zeta^2)
    wn, zeta = 37.3, 0.002
    m = _ss([[0, 1], [-wn**2, -2 * zeta * wn]], [[0], [wn**2]], [[0], [1]], [[1, 0]], [[0]])
    p = hinf_norm(m, np.zeros((1, 2)), 0.0, omega=norm_grid(n=200))   # coarse grid on purpose
    assert p.norm == pytest.approx(1 / (2 * zeta * math.sqrt(1 - zeta**2)), rel=1e-8)
    assert p.omega == pytest.approx(wn * math.sqrt(1 - 2 * zeta**2), rel=1e-6)


def test_delayed_scalar_peak_matches_brute_force():
    # dx = -a x - k x(t - tau) + w, z = x: H = 1/(j w + a + k e^{-j w tau})
    a, k, tau = 1.0, 3.0, 0.4
    m = _ss(-a, 1.0, 1.0, 1.0, 0.0)
    p = hinf_norm(m, np.array([[-k]]), tau)
    w = np.linspace(0.0, 50.0, 2_000_001)
    brute = np.max(1.0 / np.abs(1j * w + a + k * np.exp(-1j * w * tau)))
    assert p.norm >= brute * (1 - 1e-12)
    assert p.norm == pytest.approx(brute, rel=1e-8)


# ------------------------------------------------------------------------------------------------
# (b) Nyquist stability against the analytic delay margins


@pytest.mark.parametrize("factor, stable", [(0.98, True), (1.02, False)])
def test_pure_delay_integrator_margin(factor, stable):
    # dx = -k x(t - tau): stable iff k tau < pi/2 (Ag = 0 is on the axis: the contour is shifted)
    k = 2.0
    tau = factor * (math.pi / 2) / k
    r = delay_stability(_ss(0.0, 1.0, 1.0, 1.0, 0.0), np.array([[-k]]), tau)
    assert r.resolved
    assert r.stable is stable
    assert r.n_open_loop_unstable == 1            # the integrator, inside the shifted contour
    assert r.n_unstable == (0 if stable else 2)   # a complex pair crosses


@pytest.mark.parametrize("a", [0.5, 1.0, 4.0])
@pytest.mark.parametrize("factor, stable", [(0.98, True), (1.02, False)])
def test_scalar_delay_margin(a, factor, stable):
    # dx = -a x - k x(t - tau), k > a > 0: stable iff tau < arccos(-a/k)/sqrt(k^2 - a^2)
    k = 5.0
    tau_star = math.acos(-a / k) / math.sqrt(k * k - a * a)
    r = delay_stability(_ss(-a, 1.0, 1.0, 1.0, 0.0), np.array([[-k]]), factor * tau_star)
    assert r.resolved and r.n_open_loop_unstable == 0
    assert r.stable is stable


def test_unstable_open_loop_counts_its_poles():
    # dx = a x - k x(t - tau), k > a > 0: stable iff tau < arccos(a/k)/sqrt(k^2 - a^2)
    a, k = 1.0, 3.0
    tau_star = math.acos(a / k) / math.sqrt(k * k - a * a)
    m = _ss(a, 1.0, 1.0, 1.0, 0.0)
    below = delay_stability(m, np.array([[-k]]), 0.98 * tau_star)
    above = delay_stability(m, np.array([[-k]]), 1.02 * tau_star)
    assert below.n_open_loop_unstable == 1 and below.stable
    assert not above.stable and above.n_unstable == 2
    assert not delay_stability(m, np.array([[-0.5]]), 0.0).stable       # k < a: real root stays right


def test_delay_free_count_matches_eigenvalues():
    rng = np.random.default_rng(12345)
    for _ in range(20):
        n, m = 6, 2
        A = rng.normal(size=(n, n))
        A -= (np.linalg.eigvals(A).real.max() + 0.5) * np.eye(n)           # Hurwitz open loop
        B, K = rng.normal(size=(n, m)), 3.0 * rng.normal(size=(m, n))
        r = delay_stability(_ss(A, np.zeros((n, 1)), B, np.zeros((1, n)), np.zeros((1, m))), K, 0.0)
        assert r.resolved
        assert r.n_unstable == int(np.sum(np.linalg.eigvals(A + B @ K).real > 0))


def test_no_gain_is_open_loop_stability():
    assert delay_stability(_ss(-1.0, 1.0, 1.0, 1.0, 0.0), np.zeros((1, 1)), 0.01).stable
    assert not delay_stability(_ss(1.0, 1.0, 1.0, 1.0, 0.0), np.zeros((1, 1)), 0.01).stable


# ------------------------------------------------------------------------------------------------
# (c) a real design: the delay-free bounded-real-lemma gain


def _brl_gain(cfg, preview: bool) -> tuple[np.ndarray, float]:
    cp = pytest.importorskip("cvxpy")
    from synthesis.lmi import brl_lmis, default_scaling, scale_model

    spec = cfg.design
    models = vertex_models(cfg.vehicle, spec, preview)
    sc = default_scaling(models, spec.umax)
    scaled = [scale_model(m, sc) for m in models]
    n = scaled[0].n
    P = cp.Variable((n, n), symmetric=True)
    K = cp.Variable((2, n))
    g = cp.Variable()
    cons = []
    for blk in brl_lmis(scaled, P, K, g, cp.bmat, np.zeros, np.eye):
        M = (blk.matrix + blk.matrix.T) / 2
        cons.append(M << -1e-8 * np.eye(M.shape[0]))
    cons.append(P >> 1e-8 * np.eye(n))
    prob = cp.Problem(cp.Minimize(g), cons)
    prob.solve(solver="CLARABEL")
    assert prob.status == "optimal"
    return sc.gain_from_scaled(K.value @ np.linalg.inv(P.value)), float(np.sqrt(g.value))


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture(scope="module", params=[True, False], ids=["preview", "no-preview"])
def brl(request, cfg):
    K, gamma = _brl_gain(cfg, request.param)
    return request.param, K, gamma


def test_brl_gain_passes_delay_free(cfg, brl):
    preview, K, gamma = brl
    assert K.shape == (2, 10 if preview else 8)
    r = check_certificate(cfg.vehicle, cfg.design, K, gamma, controller="III", delay_free=True)
    assert r.passed and r.all_stable
    assert r.taus == (0.0,) and len(r.masses) == 5
    assert r.worst_norm <= gamma * (1 + r.rtol)
    assert r.worst_norm >= 0.5 * gamma          # the check is tight enough to mean something
    assert r.worst_norm == pytest.approx(gamma, rel=1e-4)   # the BRL optimum is (nearly) attained
    assert r.uncontrolled_norm > 2 * r.worst_norm


@pytest.mark.parametrize("scale", [3.0, -1.0], ids=["3K", "-K"])
def test_scaled_gain_fails(cfg, brl, scale):
    preview, K, gamma = brl
    r = certify(cfg.vehicle, cfg.design, scale * K, gamma, controller=f"{scale:g}K", delay_free=True)
    assert not r.passed
    # what fails is instability, and the eigenvalues of the delay-free loop agree
    ms_unstable = {m for _, m in r.unstable_points}
    for ms in r.masses:
        mod = model_at(cfg.vehicle, cfg.design, ms, preview)
        assert (ms in ms_unstable) == bool(np.linalg.eigvals(mod.Ag + mod.Bg2 @ (scale * K)).real.max() > 0)
    assert not r.all_stable and math.isinf(r.worst_norm)
    with pytest.raises(CertificateError, match=rf"controller {scale:g}K: closed loop unstable at tau = 0 ms"):
        r.raise_if_failed()


def test_brl_gain_over_the_delay_range(cfg, brl):
    """The delay-free gain stays stable for 5-10 ms (its delay margin is ~0.1 s, found below and checked
    against a Pade [8/8] eigenvalue test) but its norm exceeds the delay-free gamma: the check refuses."""
    preview, K, gamma = brl
    r = certify(cfg.vehicle, cfg.design, K, gamma, controller="III")
    assert len(r.taus) == 11 and r.taus[0] == pytest.approx(0.005) and r.taus[-1] == pytest.approx(0.010)
    assert r.all_stable
    assert not r.passed and r.worst_norm > 1.1 * gamma
    assert r.worst_norm < r.uncontrolled_norm
    msg = r.failure()
    assert msg is not None and "controller III: H-infinity norm" in msg and f"{gamma:.6g}" in msg
    assert f"ms = {r.worst_ms:.6g} kg" in msg and f"tau = {r.worst_tau * 1e3:.4g} ms" in msg
    with pytest.raises(CertificateError, match="H-infinity norm"):
        check_certificate(cfg.vehicle, cfg.design, K, gamma, controller="III", taus=[r.worst_tau],
                          masses=[r.worst_ms])
    # ... but it does pass against the norm it actually achieves
    assert certify(cfg.vehicle, cfg.design, K, r.worst_norm * (1 + 1e-9), taus=r.taus[-3:]).passed


def test_delay_margin_agrees_with_pade(cfg, brl):
    preview, K, _ = brl
    mod = model_at(cfg.vehicle, cfg.design, cfg.design.ms_min, preview)
    lo, hi = 0.0, 1.0
    assert delay_stability(mod, K, lo).stable and not delay_stability(mod, K, hi).stable
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if delay_stability(mod, K, mid).stable else (lo, mid)
    assert lo > cfg.design.tau_max
    assert _pade_closed_loop_abscissa(mod, K, 0.97 * lo)[1] == 0
    assert _pade_closed_loop_abscissa(mod, K, 1.03 * lo)[1] == 2


def test_factored_response_matches_direct_solve(cfg, brl):
    preview, K, _ = brl
    mod = model_at(cfg.vehicle, cfg.design, 700.0, preview)
    tau = 0.0075
    w = np.logspace(-2, 4, 300)
    direct = []
    for wi in w:
        e = np.exp(-1j * wi * tau)
        H = (mod.C1 + e * mod.D1 @ K) @ np.linalg.solve(1j * wi * np.eye(mod.n) - mod.Ag - e * mod.Bg2 @ K, mod.Bg1)
        direct.append(np.linalg.svd(H, compute_uv=False)[0])
    assert np.allclose(sigma_max_response(mod, K, tau, w), direct, rtol=1e-9, atol=0)


def test_runtime_and_table(cfg, brl):
    preview, K, gamma = brl
    t0 = time.perf_counter()
    r = certify(cfg.vehicle, cfg.design, K, gamma, controller="I" if preview else "II")
    elapsed = time.perf_counter() - t0
    assert elapsed < 5.0                               # ~0.6 s measured; generous for CI machines
    r0 = certify(cfg.vehicle, cfg.design, K, gamma, controller="III", delay_free=True)
    table = format_certificate_table([r, r0])
    lines = table.splitlines()
    assert len(lines) == 4
    assert "certified gamma" in lines[0] and "uncontrolled norm" in lines[0] and "stable" in lines[0]
    assert f"{gamma:.4f}" in lines[2] and "55/55" in lines[2] and "NO" in lines[2]
    assert "5/5" in lines[3] and "yes" in lines[3]


def test_sigma_response_for_plots(cfg, brl):
    preview, K, gamma = brl
    w, s_cl, s_ol = sigma_response(cfg.vehicle, cfg.design, K, 0.0, cfg.vehicle.ms)
    assert w.shape == s_cl.shape == s_ol.shape == (2000,)
    assert s_cl.max() <= gamma * (1 + 1e-6) and s_ol.max() > s_cl.max()


def test_bad_inputs(cfg):
    with pytest.raises(CertificateError, match="columns"):
        certify(cfg.vehicle, cfg.design, np.zeros((2, 9)), 1.0)
    with pytest.raises(CertificateError, match="gamma"):
        certify(cfg.vehicle, cfg.design, np.zeros((2, 10)), float("nan"))


def test_result_is_frozen(cfg):
    r = certify(cfg.vehicle, cfg.design, np.zeros((2, 8)), 100.0, delay_free=True, masses=[690.0])
    assert isinstance(r, CertificateResult) and r.passed
    assert r.worst_norm == pytest.approx(r.uncontrolled_norm)
    with pytest.raises(AttributeError):
        r.gamma = 1.0  # type: ignore[misc]
