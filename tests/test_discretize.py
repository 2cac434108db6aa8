"""Discretisation: ZOH against scipy, the fractional-delay augmentation against a fine-step
simulation, and the sampled-data check (passes at 1 ms, refuses a Ts that is too long)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import cont2discrete

from suspension_core.errors import ConfigError
from synthesis.discretize import (
    check_gain_sampled,
    closed_loop_matrix,
    delayed_zoh,
    preview_filter_zoh,
    rms_sampled,
    zoh,
)
from synthesis.polytope import model_at
from vehicle.halfcar import pade_filter


def test_preview_filter_zoh_matches_scipy(cfg):
    d, Ts = cfg.vehicle.preview_delay, cfg.controller.Ts
    Ad, Bd = preview_filter_zoh(d, Ts)
    Ae, Be, Ce, De = pade_filter(d)
    ref = cont2discrete((Ae, Be, Ce, np.array([[De]])), Ts, method="zoh")
    np.testing.assert_allclose(Ad, ref[0], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(Bd, ref[1], rtol=1e-12, atol=1e-14)
    # DC gain of the sampled filter equals the continuous one: eta_ss = -Ae^-1 Be
    np.testing.assert_allclose(np.linalg.solve(np.eye(2) - Ad, Bd), -np.linalg.solve(Ae, Be), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("tau_over_Ts", [0.0, 0.3, 1.0, 5.0, 7.5, 9.99])
def test_delay_split_conserves_the_input_integral(cfg, tau_over_Ts):
    m = model_at(cfg.vehicle, cfg.design, cfg.vehicle.ms, True)
    Ts = 1e-3
    Phi, k, G0, G1 = delayed_zoh(m.Ag, m.Bg2, Ts, tau_over_Ts * Ts)
    _, G = zoh(m.Ag, m.Bg2, Ts)
    assert k == int(np.floor(tau_over_Ts + 1e-12))
    np.testing.assert_allclose(G0 + G1, G, rtol=1e-10, atol=1e-16)
    if tau_over_Ts == int(tau_over_Ts):
        np.testing.assert_allclose(G1, 0, atol=1e-18)


def test_closed_loop_matrix_matches_fine_step_simulation(cfg):
    """x[k] from the augmented recursion equals a simulation on 100 sub-steps per sample in which
    the held force switches exactly tau after each sample instant."""
    m = model_at(cfg.vehicle, cfg.design, cfg.vehicle.ms, True)
    rng = np.random.default_rng(3)
    K = rng.normal(scale=200.0, size=(2, m.n))
    Ts, sub, tau = 1e-3, 100, 7.37e-3  # tau = 7.37 Ts: fractional part on the sub-step grid
    F = closed_loop_matrix(m, K, Ts, tau)
    x0 = rng.normal(scale=1e-2, size=m.n)
    z = np.zeros(F.shape[0])
    z[:m.n] = x0
    steps = 40
    xs_disc = [x0]
    for _ in range(steps):
        z = F @ z
        xs_disc.append(z[:m.n].copy())
    # fine simulation: u applied at time t is K x[j] for t in [j Ts + tau, (j+1) Ts + tau), 0 before
    h = Ts / sub
    Ph, Gh = zoh(m.Ag, m.Bg2, h)
    x = x0.copy()
    samples = {0: x0.copy()}
    xs_fine = [x0.copy()]
    for i in range(steps * sub):
        t = i * h
        j = int(np.floor((t - tau) / Ts + 1e-9))
        u = K @ samples[j] if j >= 0 else np.zeros(2)
        x = Ph @ x + Gh @ u
        if (i + 1) % sub == 0:
            samples[(i + 1) // sub] = x.copy()
            xs_fine.append(x.copy())
    np.testing.assert_allclose(np.array(xs_disc), np.array(xs_fine), rtol=1e-7, atol=1e-12)


def test_sampled_check_passes_at_1ms_and_refuses_a_long_period(built, cfg):
    art, _ = built[1]["II"]
    rep = check_gain_sampled(cfg.vehicle, cfg.design, art.K, art.preview, 1e-3)
    assert rep.passed and rep.worst_radius < 1
    assert len(rep.taus) == 101 and len(rep.masses) == 3
    # the sampled loop approximates the continuous one at 1 ms (within a few per cent)
    assert rep.hinf_sampled == pytest.approx(rep.hinf_continuous, rel=0.03)
    assert rep.rms_sampled == pytest.approx(rep.rms_continuous, rel=0.03)
    with pytest.raises(ConfigError,
                       match=r"controller.Ts_ms = 40: .*unstable at tau = [\d.]+ ms.*spectral radius [\d.]+ >= 1"):
        check_gain_sampled(cfg.vehicle, cfg.design, art.K, art.preview, 40e-3)


def test_sampled_check_controller_I(built, cfg):
    art, _ = built[1]["I"]
    rep = check_gain_sampled(cfg.vehicle, cfg.design, art.K, art.preview, cfg.controller.Ts)
    assert rep.passed
    assert rep.hinf_sampled == pytest.approx(rep.hinf_continuous, rel=0.03)
    assert rep.rms_sampled == pytest.approx(rep.rms_continuous, rel=0.03)


def test_rms_sampled_converges_to_continuous(built, cfg):
    art, _ = built[1]["II"]
    m = model_at(cfg.vehicle, cfg.design, cfg.vehicle.ms, False)
    from synthesis.discretize import rms_continuous

    rc = rms_continuous(m, art.K, 7.5e-3)
    errs = [abs(rms_sampled(m, art.K, Ts, 7.5e-3) - rc) / rc for Ts in (2e-3, 1e-3, 0.5e-3)]
    assert errs[2] < errs[0] and errs[2] < 0.01


def test_long_period_that_aliases_to_a_stable_loop_is_still_refused(built, cfg):
    """Stability is not monotonic in Ts (60 ms aliases the fast modes into a stable loop); the
    certified-gamma gate on the sampled loop refuses it."""
    art, _ = built[1]["II"]
    from synthesis.discretize import sampled_data_check

    models = {m: model_at(cfg.vehicle, cfg.design, m, False)
              for m in (cfg.design.ms_min, cfg.vehicle.ms, cfg.design.ms_max)}
    assert sampled_data_check(models, art.K, 60e-3, cfg.design.tau_min, cfg.design.tau_max).passed
    with pytest.raises(ConfigError, match=r"controller.Ts_ms = 60: the sampled loop's H-infinity norm [\d.]+ "
                                          r".*exceeds the certified gamma"):
        check_gain_sampled(cfg.vehicle, cfg.design, art.K, art.preview, 60e-3, gamma=art.gamma)
    rep = check_gain_sampled(cfg.vehicle, cfg.design, art.K, art.preview, 1e-3, gamma=art.gamma)
    assert rep.passed and rep.hinf_sampled_worst <= art.gamma
