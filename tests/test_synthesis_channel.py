"""The channel Krasovskii LMI (synthesis/channel.py), its certified gain step, and the shipped ``ride`` design
(synthesis/ride.py).  All with open-source solvers (Clarabel)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from synthesis import channel as C
from synthesis.certificate import certify, hinf_norm
from synthesis.design import SOLVER_PRESETS
from synthesis.lmi import np_block
from vehicle.halfcar import PreviewModel


def _scalar(a: float = -1.0, b: float = 1.0) -> PreviewModel:
    """dx = a x + w + b u(t - tau), z = x."""
    return PreviewModel(1.0, np.array([[a]]), np.array([[1.0]]), np.array([[b]]), np.array([[1.0]]),
                        np.array([[0.0]]), np.zeros((6, 1)), np.zeros((6, 1)), False)


def _solve(models, K, h1, h2, form="direct"):
    """The module's criterion on a hand-made model (m = 1 channel)."""
    import cvxpy as cp

    n, m = models[0].n, 1
    sym = lambda k: cp.Variable((k, k), symmetric=True)  # noqa: E731
    v = dict(P=[sym(n + 2 * m)], Q1=[sym(m)], Q2=[sym(m)], R1=[sym(m)], R2=[sym(m)], S=[cp.Variable((2 * m, 2 * m))],
             g=cp.Variable(nonneg=True))
    if form == "descriptor":
        v.update(Z1=cp.Variable((n, n)), Z2=cp.Variable((n, n)))
    assemble = C.direct_blocks if form == "direct" else C.channel_blocks
    cons = []
    for b in assemble(models, K, v, h1, h2, cp.bmat):
        M = (b.matrix + b.matrix.T) / 2
        eye = np.eye(M.shape[0])
        cons.append(M << -1e-9 * eye if b.sign < 0 else M >> 1e-9 * eye)
    prob = cp.Problem(cp.Minimize(v["g"]), cons)
    try:
        prob.solve(solver="CLARABEL", **SOLVER_PRESETS["CLARABEL"])
    except cp.error.SolverError:
        return "solver_error", math.inf
    return prob.status, (float(np.sqrt(v["g"].value)) if v["g"].value is not None else math.inf)


@pytest.mark.parametrize("form", ["direct", "descriptor"])
def test_channel_lmi_bounds_every_constant_delay_norm_from_above(form):
    """dx = -x + w - 4 x(t - tau), tau(t) in [0.05, 0.1]: gamma >= every constant-delay norm, and close."""
    m = _scalar()
    K = np.array([[-4.0]])
    status, g = _solve([m], K, 0.05, 0.1, form)
    assert status == "optimal"
    worst = max(hinf_norm(m, K, t).norm for t in np.linspace(0.05, 0.1, 11))
    assert worst <= g * (1 + 1e-6)
    assert g < 1.25 * worst


@pytest.mark.parametrize("form", ["direct", "descriptor"])
def test_channel_lmi_refuses_a_gain_unstable_at_the_delay(form):
    """dx = -x - 40 x(t - tau) is unstable for tau near 0.04 s and above: no certificate on [0.05, 0.1]."""
    status, g = _solve([_scalar()], np.array([[-40.0]]), 0.05, 0.1, form)
    assert status in ("infeasible", "infeasible_inaccurate") or not np.isfinite(g) or g > 1e3


def test_channel_blocks_are_symmetric_and_sized():
    m = _scalar()
    one = np.eye(1)
    v = dict(P=[np.eye(3)], Q1=[one], Q2=[one], R1=[one], R2=[one], S=[np.zeros((2, 2))], g=4.0,
             Z1=one, Z2=one)
    for assemble, size in ((C.channel_blocks, 2 * 1 + 6 + 1 + 1), (C.direct_blocks, 1 + 6 + 1 + 1 + 1)):
        hinf = [b for b in assemble([m], np.array([[-0.5]]), v, 0.005, 0.01, np_block)
                if b.name.startswith("channel-hinf")]
        assert len(hinf) == 2                                # tau = h1 and tau = h2
        for b in hinf:
            assert b.matrix.shape == (size, size) and np.allclose(b.matrix, b.matrix.T)


@pytest.fixture(scope="module")
def rcc_gain(cfg):
    from synthesis.robust import design_method

    return design_method(cfg.vehicle, cfg.design, "I", "rcc")


@pytest.mark.slow
def test_channel_lmi_certifies_the_rcc_gain_tightly_with_clarabel(cfg, rcc_gain):
    """On the paper's car the channel criterion certifies the rcc gain within 0.1 % of the independent
    certificate's constant-delay worst case (which it must bound from above), every LMI re-checked."""
    a = C.certify_channel(cfg.vehicle, cfg.design, rcc_gain.K)
    assert a.verified and a.status == "optimal" and a.lmi_size == 27
    c = certify(cfg.vehicle, cfg.design, rcc_gain.K, a.gamma, controller="I", preview=True)
    assert c.passed and c.worst_norm <= a.gamma * (1 + 1e-6)
    assert a.gamma < 1.001 * c.worst_norm
    # the descriptor form is a restriction of the direct one (Finsler): never below it
    b = C.certify_channel(cfg.vehicle, cfg.design, rcc_gain.K, form="descriptor")
    assert b.verified and b.gamma >= a.gamma * (1 - 1e-4)
    # a narrower delay range can only be certified lower
    n = C.certify_channel(cfg.vehicle, cfg.design, rcc_gain.K, tau_range=(0.0075, 0.01))
    assert n.verified and n.gamma <= a.gamma * (1 + 1e-4)


@pytest.mark.slow
def test_k_step_returns_a_certified_gain_no_worse_than_its_start(cfg, rcc_gain):
    """With P, Q1, R fixed the step's LMI is convex in K and exact at the start: the returned gain is certified
    (every block of the true criterion recomputed in numpy) with gamma at most the start's."""
    a = C.certify_channel(cfg.vehicle, cfg.design, rcc_gain.K)
    K1, r = C.k_step(cfg.vehicle, cfg.design, rcc_gain.K, a, radius=0.3)
    assert K1 is not None and r.verified
    assert r.gamma <= a.gamma * (1 + 1e-6)
    again = C.certify_channel(cfg.vehicle, cfg.design, K1)
    assert again.verified and again.gamma <= r.gamma * (1 + 1e-6)


def test_tune_problem_matches_the_certificate_and_the_ride_prediction(cfg):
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
    rz, rp = pb.ride_ratios(K)
    # the nominal mass is the second of the three, the first delay of the two: entry 2 of the ratio vector
    assert rz[2] * pb.passive[0] == pytest.approx(r.rms["d2zc"], rel=2e-2)
    assert rp[2] * pb.passive[1] == pytest.approx(r.rms["d2phi"], rel=2e-2)


def test_ride_design_short_run_is_certified_and_says_so(cfg):
    """``design_ride`` with a small budget: the gain it returns is the one its channel LMI certified (every LMI
    re-checked in numpy), and the independent certificate passes on it."""
    from synthesis.ride import RideOptions, design_ride

    d = design_ride(cfg.vehicle, cfg.design, options=RideOptions(tune_iter=20, steps=2))
    assert d.method == "ride" and d.verified and math.isfinite(d.gamma)
    a = C.certify_channel(cfg.vehicle, cfg.design, d.K)
    assert a.verified and a.gamma == pytest.approx(d.gamma, rel=1e-3)
    assert d.extra["gamma_target"] == pytest.approx(1.2 * d.extra["floor_gamma_delay_free"])
    assert certify(cfg.vehicle, cfg.design, d.K, d.gamma, controller="I", preview=True).passed
    stages = [t["stage"] for t in d.extra["trace"]]
    assert stages[0] == "tune" and len(stages) <= 3


def test_gain_json_says_what_each_method_proves():
    """design_extra.covers names, for every method, what an LMI proves and what is only checked."""
    from types import SimpleNamespace

    from synthesis.pipeline import design_extra
    from synthesis.robust import METHODS

    d = SimpleNamespace(extra={"gamma_rcc": 9.37})
    for m in METHODS:
        cov = design_extra(d, m)["covers"]
        assert {"gamma", "constraint_rows", "comfort", "certificate"} <= set(cov)
        assert cov["gamma"].startswith("LMI")
    assert design_extra(d, "ride")["covers"]["constraint_rows"].startswith("not an LMI")
    assert design_extra(d, "ride")["covers"]["comfort"].startswith("not an LMI")
    assert "channel" in design_extra(d, "ride")["covers"]["gamma"]
    assert design_extra(d, "rcc")["covers"]["constraint_rows"].startswith("LMI:")
    assert design_extra(d, "paper")["covers"]["constraint_rows"].startswith("LMI:")
    assert design_extra(d, "rcc")["gamma_rcc"] == 9.37


def _simulated_tv_gain(model: PreviewModel, K: np.ndarray, omega: float, periods, duty: float = 0.5,
                       dt: float = 5e-5, t_end: float = 3.0, h1: float = 0.005, h2: float = 0.01) -> np.ndarray:
    """``||z1||_2 / ||w||_2`` over [1 s, t_end] of the loop ``dx = Ag x + Bg1 w + Bg2 K x(t - tau(t))`` under
    ``w = sin(omega t)``, with ``tau(t)`` switching between ``h1`` and ``h2`` periodically (one run per period;
    period 0: constant ``h2``).  Explicit Euler at ``dt`` with an exact sample buffer (delays are multiples of
    ``dt``): an independent time-domain lower estimate of the time-varying-delay gain."""
    S = len(periods)
    n = model.n
    d1, d2 = int(round(h1 / dt)), int(round(h2 / dt))
    steps = int(round(t_end / dt))
    buf = np.zeros((d2 + 1, S, K.shape[0]))            # past commands v = K x, ring buffer
    x = np.zeros((S, n))
    zz = np.zeros(S)
    ww = 0.0
    A, B1, B2, C1, D1 = model.Ag, model.Bg1[:, 0], model.Bg2, model.C1, model.D1
    per = np.asarray(periods, float)
    for k in range(steps):
        t = k * dt
        buf[k % (d2 + 1)] = x @ K.T
        phase = np.where(per > 0, (t % np.where(per > 0, per, 1.0)) / np.where(per > 0, per, 1.0), 1.0)
        d = np.where(phase < duty, d1, d2)
        ua = buf[(k - d) % (d2 + 1), np.arange(S)] if k >= d2 else np.zeros((S, K.shape[0]))
        w = math.sin(omega * t)
        z = x @ C1.T + ua @ D1.T
        if t >= 1.0:
            zz += np.sum(z * z, axis=1) * dt
            ww += w * w * dt
        x = x + dt * (x @ A.T + ua @ B2.T + w * B1[None, :])
    return np.sqrt(zz / ww)


@pytest.mark.slow
def test_certified_gamma_bounds_simulated_time_varying_delays(cfg):
    """Soundness, independently of the LMI code: the shipped gain (tests/data) under delays that switch between
    5 and 10 ms (periods 2-60 ms) and a sine at the certificate's worst frequency, at the lightest mass; every
    simulated gain stays below the channel LMI's certified gamma, which also bounds the constant-delay norm."""
    import json
    from pathlib import Path

    from synthesis.polytope import model_at

    g = json.loads((Path(__file__).parent / "data" / "gain_pang2019_I-ride.json").read_text())
    K = np.asarray(g["K"], float)
    model = model_at(cfg.vehicle, cfg.design, cfg.design.ms_min, True)
    om = g["certificate"]["worst_omega_rad_s"]
    sims = _simulated_tv_gain(model, K, om, periods=(0.0, 0.002, 0.005, 0.01, 0.02, 0.06))
    const = hinf_norm(model, K, 0.01).norm
    assert sims[0] == pytest.approx(const, rel=0.05)          # the simulation reproduces the frequency domain
    assert np.all(sims < g["gamma"]), (sims, g["gamma"])


@pytest.mark.slow
def test_synth_pareto_writes_the_frontier(tmp_path, monkeypatch, capsys):
    """``suspension synth --pareto`` (two frontier points here, with a short budget): frontier.json with the
    certified gamma, the worst constant-delay norm and the predicted ratios of each point, and its plot; refused with
    another controller."""
    import json

    from suspension.cli import main
    from synthesis import ride

    monkeypatch.setattr(ride, "FRONTIER_POINTS", ((1.5, None), (2.5, 8.2)))
    orig = ride.trace_frontier
    monkeypatch.setattr(ride, "trace_frontier",
                        lambda p, s, points=None, options=None: orig(p, s, points,
                                                                     options=ride.RideOptions(tune_iter=30, steps=1)))
    assert main(["synth", "--pareto", "--build-dir", str(tmp_path)]) == 0
    d = json.loads((tmp_path / "pang2019_I-ride" / "frontier.json").read_text())
    assert [(p["w_phi"]) for p in d["points"]] == [1.5, 2.5] and d["points"][1]["hinf_cap"] == 8.2
    for p in d["points"]:
        assert math.isfinite(p["gamma"]) and 0 < p["predicted_rms_ratio_d2zc"] < 1.5
        assert 0 < p["constant_delay_norm"] <= p["gamma"]       # the certificate bounds every constant delay
    assert (tmp_path / "pang2019_I-ride" / "frontier.png").stat().st_size > 1000
    assert "wrote" in capsys.readouterr().out
    assert main(["synth", "--pareto", "--controller", "II", "--build-dir", str(tmp_path / "x")]) == 2
    assert "--pareto" in capsys.readouterr().err and not (tmp_path / "x").exists()
