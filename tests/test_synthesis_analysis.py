"""The fixed-K analysis LMI (synthesis/analysis.py) and the direct tuning (synthesis/tune.py)."""

from __future__ import annotations

import numpy as np
import pytest

from synthesis import analysis as A
from synthesis.certificate import hinf_norm
from synthesis.design import _np_block
from vehicle.halfcar import PreviewModel


def _scalar(a: float = -2.0, b: float = 1.0) -> PreviewModel:
    return PreviewModel(1.0, np.array([[a]]), np.array([[1.0]]), np.array([[b]]), np.array([[1.0]]),
                        np.array([[0.0]]), np.zeros((6, 1)), np.zeros((6, 1)), False)


def _solve(models, K, h1, h2):
    import cvxpy as cp

    n = models[0].n
    sym = lambda k: cp.Variable((k, k), symmetric=True)  # noqa: E731
    v = dict(P=[sym(3 * n)], Q1=[sym(n)], Q2=[sym(n)], R1=[sym(n)], R2=[sym(n)], S=[cp.Variable((2 * n, 2 * n))],
             Z1=cp.Variable((n, n)), Z2=cp.Variable((n, n)), g=cp.Variable(nonneg=True))
    cons = []
    for b in A.analysis_blocks(models, K, v, h1, h2, cp.bmat):
        M = (b.matrix + b.matrix.T) / 2
        I = np.eye(M.shape[0])
        cons.append(M << -1e-9 * I if b.sign < 0 else M >> 1e-9 * I)
    prob = cp.Problem(cp.Minimize(v["g"]), cons)
    try:
        prob.solve(solver="CLARABEL")
    except cp.error.SolverError:
        return "solver_error", np.inf
    return prob.status, float(np.sqrt(v["g"].value)) if v["g"].value is not None else np.inf


def test_analysis_blocks_shapes_and_symmetry():
    m = _scalar()
    n = 1
    I = np.eye(n)
    v = dict(P=[np.eye(3)], Q1=[I], Q2=[I], R1=[I], R2=[I], S=[np.zeros((2, 2))], Z1=I, Z2=I, g=4.0)
    blocks = A.analysis_blocks([m], np.array([[-0.5]]), v, 0.005, 0.01, _np_block)
    hinf = [b for b in blocks if b.name.startswith("analysis-hinf")]
    assert len(hinf) == 2                                   # tau = h1 and tau = h2
    for b in hinf:
        assert b.matrix.shape == (8 * n + 1 + 1,) * 2
        assert np.allclose(b.matrix, b.matrix.T)


def test_analysis_bounds_the_constant_delay_norm_from_above():
    """dx = -x + w - 4 x(t - tau), tau(t) in [0.05, 0.1]: gamma >= every constant-delay norm, and close to it."""
    m = _scalar(a=-1.0, b=1.0)
    K = np.array([[-4.0]])
    status, g = _solve([m], K, 0.05, 0.1)
    assert status == "optimal"
    worst = max(hinf_norm(m, K, t).norm for t in np.linspace(0.05, 0.1, 6))
    assert worst <= g * (1 + 1e-6)
    assert g < 1.25 * worst


def test_analysis_rejects_a_gain_unstable_at_the_delay():
    """dx = -x - 40 x(t - tau) is unstable for tau near 0.04 s and above: no certificate on [0.05, 0.1]."""
    status, g = _solve([_scalar(a=-1.0)], np.array([[-40.0]]), 0.05, 0.1)
    assert status in ("infeasible", "infeasible_inaccurate") or not np.isfinite(g) or g > 1e3


def test_tune_problem_matches_the_certificate_and_the_ride_prediction(cfg):
    from synthesis.certificate import certify
    from synthesis.comfort import predicted_ride
    from synthesis.tune import TuneProblem

    rng = np.random.default_rng(3)
    K = np.zeros((2, 10))
    K[:, 1] = [-1500.0, -800.0]          # body-velocity feedback (skyhook-like)
    K[:, 3] = [300.0, 150.0]
    K += rng.normal(scale=10.0, size=K.shape)
    pb = TuneProblem(cfg.vehicle, cfg.design)
    h = pb.hinf_values(K).max()
    c = certify(cfg.vehicle, cfg.design, K, 1e6, taus=pb.s.taus_hinf, masses=pb.masses)
    assert h == pytest.approx(c.worst_norm, rel=2e-2)     # grid (tune) vs refined peak (certificate)
    r = predicted_ride(cfg.vehicle, cfg.design, K, pb.s.taus_rms[0], cfg.vehicle.ms)
    o = pb.ride[1]                                         # nominal mass
    rms = pb._ride_rms(K, o, pb.s.taus_rms[0])
    assert rms[0] == pytest.approx(r.rms["d2zc"], rel=2e-2)
    assert rms[1] == pytest.approx(r.rms["d2phi"], rel=2e-2)


@pytest.mark.slow
def test_analysis_certifies_the_rcc_gain_tightly(cfg, tmp_path):
    """The fixed-K analysis of the rcc gain is within 1 % of the certificate's constant-delay worst case."""
    from synthesis.certificate import certify
    from synthesis.robust import design_method

    if not _has_copt():
        pytest.skip("COPT not installed: with Clarabel this 83 x 83 analysis SDP takes > 2 min and its point fails "
                    "the numpy re-check; SUSPENSION_IPM fails on it (measured, see synthesis/METHODS.md)")
    d = design_method(cfg.vehicle, cfg.design, "I", "rcc")
    a = A.certify_gain_lmi(cfg.vehicle, cfg.design, d.K, solver="COPT", common=True)
    c = certify(cfg.vehicle, cfg.design, d.K, a.gamma)
    assert a.verified
    assert c.passed
    assert a.gamma <= d.gamma * (1 + 1e-4)                 # never worse than the synthesis criterion
    assert a.gamma < c.worst_norm * 1.01


def _has_copt() -> bool:
    import cvxpy as cp

    return "COPT" in cp.installed_solvers()


def test_gamma_step_with_fixed_slacks_never_increases_gamma(cfg):
    """The slack iteration (Z fixed: convex in K) keeps the previous gain feasible: gamma does not grow."""
    import cvxpy as cp

    if "COPT" not in cp.installed_solvers():
        pytest.skip("COPT not installed (the 83 x 83 analysis SDPs take minutes with Clarabel)")
    from synthesis.certificate import certify

    K0 = np.zeros((2, 10))
    K0[:, 1] = [-1500.0, -800.0]
    a = A.certify_gain_lmi(cfg.vehicle, cfg.design, K0, solver="COPT", common=True)
    assert a.verified
    K1, g1, status = A.gamma_step(cfg.vehicle, cfg.design, a.Z, solver="COPT")
    assert status in ("optimal", "optimal_inaccurate")
    assert g1 <= a.gamma * (1 + 1e-4)
    a1 = A.certify_gain_lmi(cfg.vehicle, cfg.design, K1, solver="COPT", common=True)
    assert a1.verified and a1.gamma <= g1 * (1 + 1e-3)
    assert certify(cfg.vehicle, cfg.design, K1, a1.gamma).passed


@pytest.mark.slow
def test_hinf_method_certifies_below_the_paper(cfg, tmp_path):
    """Issue 7 (a): the certified gamma (time-varying tau(t), both masses) is below the paper's 8.5394."""
    import cvxpy as cp

    if "COPT" not in cp.installed_solvers():
        pytest.skip("COPT not installed (minutes per analysis SDP otherwise)")
    from synthesis.pipeline import synthesize

    art, path, _ = synthesize(cfg, "I", tmp_path, method="hinf")
    assert path.parent.name == "pang2019_I-hinf"
    assert art.gamma < 8.5394
    assert art.certificate["passed"]
    assert all(v < 0 for v in art.lmi_margins.values())
    assert art.design_extra["covers"]["gamma"].startswith("LMI")


def test_vertex_dependent_p_never_certifies_worse_and_fits_copt(cfg):
    """``vertex=("P",)`` only adds freedom: its gamma is at most the common functional's (and COPT's
    size-limited licence still solves it)."""
    import cvxpy as cp

    if "COPT" not in cp.installed_solvers():
        pytest.skip("COPT not installed (the 83 x 83 analysis SDPs take minutes with Clarabel)")
    K0 = np.zeros((2, 10))
    K0[:, 1] = [-1500.0, -800.0]
    a = A.certify_gain_lmi(cfg.vehicle, cfg.design, K0, solver="COPT", common=True)
    b = A.certify_gain_lmi(cfg.vehicle, cfg.design, K0, solver="COPT", common=True, vertex=A.VERTEX_P)
    assert a.verified and b.verified
    assert b.gamma <= a.gamma * (1 + 1e-3)
    assert any("vertex 2" in k for k in b.margins)


def test_ride_step_keeps_a_certified_point_and_lowers_the_merit(cfg):
    """One ``ride_step`` (Z fixed): the returned gain is certified by the analysis LMI and lowers
    ``g/g_scale + lam * J/J0`` against the start (the start is feasible for the step's SDP)."""
    import cvxpy as cp

    if "COPT" not in cp.installed_solvers():
        pytest.skip("COPT not installed (the 83 x 83 analysis SDPs take minutes with Clarabel)")
    from synthesis.tune import TuneProblem

    K0 = np.zeros((2, 10))
    K0[:, 1] = [-1500.0, -800.0]
    pb = TuneProblem(cfg.vehicle, cfg.design)
    a = A.certify_gain_lmi(cfg.vehicle, cfg.design, K0, solver="COPT", common=True, vertex=A.VERTEX_P)
    assert a.verified
    lam, gs = 0.3, 70.0
    K1, status = A.ride_step(cfg.vehicle, cfg.design, K0, a.Z, pb.comfort_terms, lam=lam, g_scale=gs, radius=0.3)
    assert status in ("optimal", "optimal_inaccurate") and K1 is not None
    a1 = A.certify_gain_lmi(cfg.vehicle, cfg.design, K1, solver="COPT", common=True, vertex=A.VERTEX_P)
    assert a1.verified
    J0, J1 = pb.comfort_terms(K0)[0], pb.comfort_terms(K1)[0]
    assert a1.gamma**2 / gs + lam * J1 / J0 < a.gamma**2 / gs + lam + 1e-3


def test_ride_terms_split_the_comfort_objective(cfg):
    from synthesis.tune import TuneProblem, TuneSettings

    K = np.zeros((2, 10))
    K[:, 1] = [-1500.0, -800.0]
    pb = TuneProblem(cfg.vehicle, cfg.design, TuneSettings(w_phi=2.0))
    r, c = pb.ride_terms(K), pb.comfort_terms(K)
    assert r[0] + 2.0 * r[1] == pytest.approx(c[0], rel=1e-12)
    assert np.allclose(r[2:], c[1:])


def test_design_ride_wiring_short_run(cfg):
    """``design_ride`` with a tiny budget (3 tuning iterations, 1 descent step, skyhook start): the gain it
    returns is the one its analysis LMI certified (vertex-dependent P, every LMI re-checked) and the
    artifact fields say so.  The delivered settings (RideOptions()) are measured in synthesis/METHODS.md."""
    import cvxpy as cp

    if "COPT" not in cp.installed_solvers():
        pytest.skip("COPT not installed (the 83 x 83 analysis SDPs take minutes with Clarabel)")
    from synthesis.robust import RideOptions, design_ride

    K0 = np.zeros((2, 10))
    K0[:, 1] = [-1500.0, -800.0]
    d = design_ride(cfg.vehicle, cfg.design, K0=K0, ride=RideOptions(tune_iter=3, steps=1, gamma_target=1.0))
    assert d.method == "ride" and d.K.shape == (2, 10)
    assert all(v < 0 for v in d.lmi_margins.values())
    assert any("vertex 2" in k for k in d.lmi_margins)
    a = A.certify_gain_lmi(cfg.vehicle, cfg.design, d.K, solver="COPT", common=True, vertex=A.VERTEX_P)
    assert a.verified and a.gamma == pytest.approx(d.gamma, rel=1e-2)
    steps = [t for t in d.extra["trace"] if t["stage"] == "descent"]
    assert len(steps) == 1 and d.extra["analysis_vertex"] == ["P"]
    last = [t for t in d.extra["trace"] if t.get("verified")][-1]       # the accepted iterate is the delivered one
    assert d.gamma == pytest.approx(last["gamma"], rel=1e-12)


def test_gain_json_says_what_each_method_proves():
    """design_extra.covers: the analysis-LMI methods (comfort, hinf, ride) check their bump rows by FFT and
    must not claim them as LMI rows; rcc's rows are LMI rows; ride names its vertex-dependent P."""
    from types import SimpleNamespace

    from synthesis.pipeline import ANALYSIS_METHODS, _extra

    d = SimpleNamespace(extra={"gamma_rcc_start": 9.37})
    assert set(ANALYSIS_METHODS) == {"comfort", "hinf", "ride"}
    for m in ANALYSIS_METHODS:
        cov = _extra(d, m)["covers"]
        assert cov["constraint_rows"].startswith("not an LMI") and "comfort" in cov
        assert ("vertex-dependent P" in cov["gamma"]) == (m == "ride")
    assert _extra(d, "rcc")["covers"]["constraint_rows"].startswith("LMI:")
    assert _extra(d, "paper") == {} and _extra(d, "ride")["gamma_rcc_start"] == 9.37
