"""Analytic gradients of the direct tuning (synthesis/tune.py) against central finite differences."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from suspension_core.config import load_config
from synthesis import lmi
from synthesis.polytope import vertex_models
from synthesis.tune import TuneProblem, TuneSettings, scaled_objective

# every constraint of the penalised objective active at the test gain: the H-infinity grid above the cap at
# some frequencies, the small-gain cap (off by default) and the three bump rows (margin 0.2)
ACTIVE = TuneSettings(w_phi=1.5, hinf_cap=8.45, sg_cap=0.05, bump_margin=0.2)


@pytest.fixture(scope="module")
def setup():
    cfg = load_config()
    v, spec = cfg.vehicle, cfg.design
    sc = lmi.default_scaling(vertex_models(v, spec, True), spec.umax)
    rng = np.random.default_rng(0)
    K = np.zeros((2, 10))
    K[:, :8] = rng.normal(scale=300.0, size=(2, 8))
    pb = TuneProblem(v, spec, ACTIVE)
    # the passive car is stable and ||e^{-j w tau} Kx Gu(j w)|| < 1 on the grids: stable for every delay
    loop = [np.linalg.norm(K[:, :8][None] @ o["Gu"], ord=2, axis=(1, 2)).max() for o in pb.ride + pb.bump]
    loop += [np.linalg.norm(K @ c[3], ord=2, axis=(1, 2)).max() for c in pb.hinf]
    assert max(loop) < 0.9
    # per-entry steps: 1e-5 of the typical gain of each state (umax / its RMS, the tuning's scaling)
    step = np.broadcast_to(1e-5 * spec.umax / np.diag(sc.T), K.shape)
    return pb, sc, K, step


def _fd(fun, K: np.ndarray, step: np.ndarray) -> np.ndarray:
    """Central differences of ``fun`` (vector or scalar) w.r.t. ``K`` flattened in C order: (n_out, K.size)."""
    cols = []
    for j in range(K.size):
        dK = np.zeros(K.size)
        dK[j] = step.flat[j]
        dK = dK.reshape(K.shape)
        cols.append((np.atleast_1d(fun(K + dK)) - np.atleast_1d(fun(K - dK))) / (2 * step.flat[j]))
    return np.array(cols).T


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def test_ride_terms_grad_matches_finite_differences(setup):
    pb, _, K, step = setup
    f, G = pb.ride_terms_grad(K)
    assert np.array_equal(f, pb.ride_terms(K))
    assert G.shape == (5, K.size)
    assert np.all(f[2:] > 0)                     # every bump peak non-zero: a gradient, not a subgradient at 0
    Gfd = _fd(pb.ride_terms, K, step)
    for row in range(5):
        assert np.linalg.norm(G[row]) > 0
        assert _rel(G[row], Gfd[row]) < 1e-4, row


def _bump_argmax(pb: TuneProblem, K: np.ndarray) -> dict:
    """Per bump row: (sorted top two |samples| over masses, delays, channels and times, maximiser)."""
    n = len(pb.t)
    out = {}
    for key, (c0, on_y) in dict(u=(0, False), defl=(2, True), tyre=(4, True)).items():
        vals = []
        for o in pb.bump:
            for tau in (pb.s.taus_hinf[0], pb.s.taus_hinf[-1]):
                Y, U = pb.loop_response(K, o, tau)
                sig = np.fft.irfft((Y if on_y else U) * pb.w_bump[:, None], n=n, axis=0)[:, c0:c0 + 2]
                vals.append(np.abs(sig).ravel())
        a = np.concatenate(vals)
        i = int(np.argmax(a))
        out[key] = (np.sort(a)[-2:][::-1], i)
    return out


def test_bump_rows_at_a_unique_maximiser(setup):
    """The bump peaks are maxima over samples: where the maximiser is unique and stays the same over the
    difference stencil, the peak is smooth there and its difference quotient is the derivative."""
    pb, _, K, step = setup
    _, G = pb.ride_terms_grad(K)
    h = 0.1 * step
    ref = _bump_argmax(pb, K)
    for top, _ in ref.values():
        assert top[0] > top[1]                   # unique maximiser
    for j in range(K.size):
        dK = np.zeros(K.size)
        dK[j] = h.flat[j]
        for sgn in (1, -1):
            am = _bump_argmax(pb, K + sgn * dK.reshape(K.shape))
            assert all(am[k][1] == ref[k][1] for k in ref)
    rows = _fd(pb.ride_terms, K, h)[2:]
    for r in range(3):
        assert _rel(G[2 + r], rows[r]) < 1e-4, r


def test_comfort_terms_grad_is_the_ride_rows_combined(setup):
    pb, _, K, step = setup
    f, G = pb.comfort_terms_grad(K)
    fr, Gr = pb.ride_terms_grad(K)
    assert np.array_equal(f, pb.comfort_terms(K))
    np.testing.assert_allclose(G[0], Gr[0] + pb.s.w_phi * Gr[1], rtol=1e-12, atol=0)
    np.testing.assert_array_equal(G[1:], Gr[2:])
    assert _rel(G[0], _fd(lambda k: pb.comfort_terms(k)[0], K, step)[0]) < 1e-4


def test_hinf_grid_grad_matches_finite_differences(setup):
    pb, _, K, step = setup
    h = pb.hinf_values(K)
    v, g = pb.hinf_grid_grad(K)
    assert v == h.max() and g.shape == K.shape
    top = np.sort(h.ravel())[::-1]
    assert top[0] > top[1]                      # unique maximiser on the grid
    gfd = _fd(lambda k: pb.hinf_values(k).max(), K, step)[0]
    assert _rel(g.ravel(), gfd) < 1e-4


def test_penalised_objective_gradient_matches_finite_differences(setup):
    """The function ``tune_gain`` minimises: value identical to ``evaluate``, gradient (in the scaled
    coordinates, every penalty term active) against central differences."""
    pb, sc, K, step = setup
    h, sg, bp = pb.hinf_values(K), pb.small_gain(K), pb.bump_peaks(K)
    s = pb.s
    assert 0 < np.mean(h > s.hinf_cap) < 1 and np.any(sg > s.sg_cap)
    assert min(bp["u"] / (s.bump_margin * pb.spec.umax), bp["defl"] / s.bump_margin, bp["tyre"] / s.bump_margin) > 1
    F, G = pb.evaluate_grad(K)
    assert F == pb.evaluate(K)[0]
    assert _rel(G.ravel(), _fd(lambda k: pb.evaluate(k)[0], K, step)[0]) < 1e-4
    fg = scaled_objective(pb, sc)
    x = sc.gain_to_scaled(K).ravel()
    Fx, gx = fg(x)
    assert Fx == pytest.approx(F, rel=1e-12)
    hx = 1e-5
    gfd = np.array([(fg(x + hx * e)[0] - fg(x - hx * e)[0]) / (2 * hx) for e in np.eye(x.size)])
    assert _rel(gx, gfd) < 1e-4


def test_small_gain_term_gradient(setup):
    """The small-gain penalty alone (the only term with an SVD): its share of ``evaluate`` and of
    ``evaluate_grad`` (the same problem with the cap and without it) against differences."""
    pb, _, K, step = setup
    s = pb.s
    off = TuneProblem(pb.v, pb.spec, dataclasses.replace(s, sg_cap=math.inf))

    def pen(k):
        return float(np.sum(np.maximum(pb.small_gain(k) / s.sg_cap - 1.0, 0.0) ** 2))

    assert pb.evaluate(K)[0] - off.evaluate(K)[0] == pytest.approx(s.penalty * pen(K), rel=1e-9)
    g = (pb.evaluate_grad(K)[1] - off.evaluate_grad(K)[1]) / s.penalty
    assert np.linalg.norm(g) > 0
    assert _rel(g.ravel(), _fd(pen, K, step)[0]) < 1e-4
