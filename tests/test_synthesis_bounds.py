"""The lower side of the ride frontier: the adversarial time-varying-delay lower bound
(synthesis/worstdelay.py) and the constant-delay relaxation (synthesis/bounds.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from synthesis.bounds import best_balanced, relaxed_point
from synthesis.certificate import certify
from synthesis.polytope import model_at
from synthesis.worstdelay import DelayLoop, worst_delay_gain
from vehicle.halfcar import PreviewModel

GAIN = Path(__file__).parent / "data" / "gain_pang2019_I-ride.json"


def _scalar(a: float, b: float = 1.0) -> PreviewModel:
    """dx = a x + w + b u(t - tau), z = x."""
    return PreviewModel(1.0, np.array([[a]]), np.array([[1.0]]), np.array([[b]]), np.array([[1.0]]),
                        np.array([[0.0]]), np.zeros((6, 1)), np.zeros((6, 1)), False)


def test_delay_loop_integrates_the_output_energy_exactly():
    """Against a fine explicit simulation of the continuous loop (independent of the Van Loan integral): a held
    input, a command taken ``d`` steps back and held, ``int z'z dt`` agrees to the fine simulation's error."""
    model = _scalar(-2.0, -1.0)
    K = np.array([[3.0]])
    dt, N, d = 0.01, 200, np.full(200, 3)
    w = np.sin(np.arange(N) * dt * 7.0)
    Z, _ = DelayLoop(model, K, dt).forward(w, d)
    sub = 2000                                         # fine steps per held step
    h = dt / sub
    x, xs, e = 0.0, np.zeros(N), 0.0
    for k in range(N):
        xs[k] = x
        u = K[0, 0] * xs[k - 3] if k >= 3 else 0.0
        for _ in range(sub):                           # midpoint rule on z = x
            x1 = x + h * (-2.0 * x + w[k] - u)
            e += h * (0.5 * (x + x1)) ** 2
            x = x1
    assert float(np.sum(Z ** 2)) == pytest.approx(e, rel=1e-4)


def test_delay_loop_adjoint_is_the_adjoint():
    """<forward(w), Zb> = <w, adjoint(Zb)> for a random switching sequence (the power iteration relies on it)."""
    rng = np.random.default_rng(3)
    model = _scalar(-1.0, 1.0)
    loop = DelayLoop(model, np.array([[-0.8]]), 0.01)
    N = 300
    d = rng.integers(2, 6, N)
    w, Zb = rng.standard_normal(N), rng.standard_normal((N, loop.Lx.shape[0]))
    Z, _ = loop.forward(w, d)
    wb, _ = loop.adjoint(Zb, d)
    assert float(np.sum(Z * Zb)) == pytest.approx(float(w @ wb), rel=1e-10)


def test_worst_delay_refuses_a_bad_range():
    with pytest.raises(ValueError, match="tau_range"):
        worst_delay_gain(_scalar(-1.0), np.array([[-0.5]]), (0.01, 0.005))
    with pytest.raises(ValueError, match="too coarse"):
        worst_delay_gain(_scalar(-1.0), np.array([[-0.5]]), (0.0051, 0.0059), dt=0.001)


@pytest.mark.slow
def test_shipped_gain_worst_delay_stays_below_its_certified_gamma(cfg):
    """Soundness of the channel LMI against the strongest admissible delay signal the search finds (the shipped
    gain, lightest mass, 1 s horizon): the lower bound stays below the certified gamma, and the search does
    better than holding the delay."""
    g = json.loads(GAIN.read_text())
    K = np.asarray(g["K"], float)
    r = worst_delay_gain(model_at(cfg.vehicle, cfg.design, cfg.design.ms_min, True), K,
                         (cfg.design.tau_min, cfg.design.tau_max), horizon_s=1.0, iterations=12)
    assert r.constant_gain < r.gain < g["gamma"], (r.constant_gain, r.gain, g["gamma"])
    assert np.all((r.delays_s >= cfg.design.tau_min - 1e-12) & (r.delays_s < cfg.design.tau_max))


@pytest.mark.slow
def test_relaxed_point_holds_its_cap_and_says_so(cfg):
    """A short relaxed tuning: ``constant_norm`` is the independent certificate's worst constant-delay norm of
    the returned gain, ``cap_met`` compares it with the cap, and the gain rides better than the passive car."""
    q = relaxed_point(cfg.vehicle, cfg.design, 9.0, w_phi=1.5, maxiter=40, rounds=2)
    assert q.constant_norm == pytest.approx(certify(cfg.vehicle, cfg.design, q.K, 1.0, controller="I",
                                                    preview=True).worst_norm, rel=1e-12)
    assert q.cap_met == (q.constant_norm <= 9.0)
    assert q.predicted_rz < 1.0 and q.predicted_rp < 1.0
    assert best_balanced([q]) == (q if q.cap_met else None)
