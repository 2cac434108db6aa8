"""Road inputs: the paper's bump (eq. 63) and ISO 8608 random roads (eq. 64)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from suspension_core.errors import ConfigError, SuspensionError
from vehicle.road import (
    ISO8608_CLASSES,
    ISO8608_G0,
    N00_DEFAULT,
    Bump,
    RandomRoad,
    RoadProfile,
    iso8608_g0,
    iso8608_psd,
    preview_delay,
    rear_input,
    wheel_inputs,
)

V = 12.5          # m/s, the paper's 45 km/h
L = 2.8           # m, a + b
D = L / V         # 0.224 s


# ---------------------------------------------------------------------------------- ISO 8608


def test_class_table_is_geometric_x4():
    assert ISO8608_CLASSES == tuple("ABCDEFGH")
    assert ISO8608_G0["A"] == pytest.approx(16e-6)
    assert ISO8608_G0["B"] == pytest.approx(64e-6)
    assert ISO8608_G0["H"] == pytest.approx(262144e-6)
    g = [ISO8608_G0[c] for c in ISO8608_CLASSES]
    assert np.allclose(np.array(g[1:]) / np.array(g[:-1]), 4.0, rtol=0, atol=1e-12)


def test_bad_class_letter_is_a_config_error_naming_value_and_letters():
    with pytest.raises(ConfigError) as ei:
        RandomRoad.generate("J", duration=1.0)
    msg = str(ei.value)
    assert "'J'" in msg and "A, B, C, D, E, F, G, H" in msg
    assert isinstance(ei.value, (SuspensionError, ValueError))
    assert iso8608_g0(" c ") == ISO8608_G0["C"]          # case and blanks forgiven


@pytest.mark.parametrize("cls, seed", [("A", 11), ("B", 12), ("H", 13)])
def test_spatial_psd_matches_iso8608(cls, seed):
    """Welch PSD of the knots against Gd(n) = G0 (n/n0)^-2 where the n00 roll-off is < 1 %."""
    road = RandomRoad.generate(cls, speed=V, duration=2500.0 / V, seed=seed)
    f, p = signal.welch(road.z, fs=1.0 / road.dx, nperseg=2**14)
    lo, hi = 10 * N00_DEFAULT, 2.83                          # ISO 8608's band above the roll-off
    band = (f >= lo) & (f <= hi)
    ratio = p[band] / iso8608_psd(f[band], ISO8608_G0[cls])
    assert np.mean(ratio) == pytest.approx(1.0, abs=0.05)
    # octave by octave (each still averages many Welch bins)
    edges = lo * 2.0 ** np.arange(0, 5)
    for a, b in zip(edges[:-1], edges[1:]):
        sel = (f >= a) & (f < b)
        r = np.mean(p[sel] / iso8608_psd(f[sel], ISO8608_G0[cls]))
        assert r == pytest.approx(1.0, abs=0.15), (a, b, r)
    # and the model's own PSD (with the roll-off) fits down to 2 n00
    band2 = (f >= 2 * N00_DEFAULT) & (f <= hi)
    assert np.mean(p[band2] / road.psd(f[band2])) == pytest.approx(1.0, abs=0.05)


def test_psd_holds_when_evaluated_off_grid_in_time():
    """What the plant sees: zr(t) sampled at 1 kHz (0.0125 m, not the 0.01 m knot grid)."""
    road = RandomRoad.generate("B", speed=V, duration=200.0, seed=5)
    t = np.arange(0.0, 200.0, 1e-3)
    z = road.displacement(t)
    f, p = signal.welch(z, fs=1e3, nperseg=2**15)              # temporal PSD, m^2/Hz
    band = (f >= 10 * road.f0) & (f <= 2.83 * V)
    # Gq(f) = Gd(f/v)/v
    ratio = p[band] / (iso8608_psd(f[band] / V, road.g0) / V)
    assert np.mean(ratio) == pytest.approx(1.0, abs=0.05)


def test_rms_doubles_per_class():
    base = RandomRoad.generate("A", duration=100.0, seed=3)
    for k, cls in enumerate(ISO8608_CLASSES[1:], start=1):
        r = RandomRoad.generate(cls, duration=100.0, seed=3)
        # same seed: the same shape, scaled by exactly 2 per class
        np.testing.assert_allclose(r.z, base.z * 2.0**k, rtol=1e-12, atol=0)
        assert r.stationary_rms == pytest.approx(base.stationary_rms * 2.0**k, rel=1e-12)
    # independent seeds, long roads: the sample RMS still doubles (statistically)
    rms = [np.std(RandomRoad.generate(c, duration=10000.0 / V, seed=100 + i).z)
           for i, c in enumerate("ABCD")]
    assert np.allclose(np.array(rms[1:]) / np.array(rms[:-1]), 2.0, rtol=0.2)


def test_stationary_rms_theory():
    road = RandomRoad.generate("B", duration=20000.0 / V, seed=21)
    # sigma^2 = pi n0^2 G0 / (2 n00): 9.56 mm for class B
    assert road.stationary_rms == pytest.approx(math.sqrt(math.pi * 0.01 * 64e-6 / 0.022), rel=1e-12)
    assert road.stationary_rms == pytest.approx(9.56e-3, abs=0.01e-3)
    assert np.std(road.z) == pytest.approx(road.stationary_rms, rel=0.15)


def test_seed_reproduces_exactly_and_differs_otherwise():
    a = RandomRoad.generate("B", duration=10.0, seed=42)
    b = RandomRoad.generate("B", duration=10.0, seed=42)
    c = RandomRoad.generate("B", duration=10.0, seed=43)
    g = RandomRoad.generate("B", duration=10.0, seed=np.random.default_rng(42))
    assert np.array_equal(a.z, b.z) and np.array_equal(a.z, g.z)
    assert not np.array_equal(a.z, c.z)
    t = np.linspace(0, 10, 777)
    assert np.array_equal(a.displacement(t), b.displacement(t))
    assert a.seed == 42 and g.seed is None


def test_profile_is_read_only():
    road = RandomRoad.generate("B", duration=1.0, seed=0)
    with pytest.raises(ValueError):
        road.z[0] = 1.0


def test_f0_and_speed():
    road = RandomRoad.generate("B", speed=20.0, duration=1.0, seed=0)
    assert road.f0 == pytest.approx(0.011 * 20.0)
    assert road.speed == 20.0
    # the grid covers the front wheel's run and the rear wheel's history
    t0, t1 = road.t_range
    assert t0 <= -L / 20.0 and t1 >= 1.0


def test_arbitrary_time_evaluation_is_piecewise_linear():
    road = RandomRoad.generate("B", speed=V, duration=2.0, seed=8)
    x = road.x
    k = np.arange(1000, 1010)
    # at the knots: the knot values
    np.testing.assert_allclose(road.height(x[k]), road.z[k], rtol=0, atol=1e-15)
    # in between: linear interpolation, slope = velocity / v, right-continuous
    xm = x[k] + 0.3 * road.dx
    np.testing.assert_allclose(road.height(xm), road.z[k] + 0.3 * (road.z[k + 1] - road.z[k]), atol=1e-15)
    np.testing.assert_allclose(road.slope(x[k]), (road.z[k + 1] - road.z[k]) / road.dx, rtol=1e-12)
    # velocity = d/dt displacement (central difference inside one segment)
    t = (x[k] + 0.5 * road.dx) / V
    h = 0.1 * road.dx / V
    fd = (road.displacement(t + h) - road.displacement(t - h)) / (2 * h)
    np.testing.assert_allclose(road.velocity(t), fd, rtol=1e-6, atol=1e-12)
    # scalars in, floats out
    assert isinstance(road.displacement(0.5), float) and isinstance(road.velocity(0.5), float)


def test_out_of_range_time_is_refused():
    road = RandomRoad.generate("B", duration=1.0, seed=0)
    with pytest.raises(ConfigError, match="generate a longer road"):
        road.displacement(5.0)


def test_breakpoints_are_the_knots():
    road = RandomRoad.generate("B", speed=V, duration=1.0, seed=0)
    bp = road.breakpoints(0.1, 0.2)
    assert np.all(np.diff(bp) == pytest.approx(road.dx / V))
    assert bp[0] >= 0.1 and bp[-1] <= 0.2
    assert bp.size == pytest.approx(0.1 * V / road.dx, abs=1)


@pytest.mark.parametrize("make", [lambda: RandomRoad.generate("B", speed=V, duration=5.0, seed=9),
                                  lambda: Bump(speed=V)])
def test_rear_is_front_delayed_exactly(make):
    road = make()
    assert isinstance(road, RoadProfile)
    t = np.random.default_rng(0).uniform(0.0, 5.0, 2000)
    w = wheel_inputs(road, t, wheelbase=L)
    d = preview_delay(L, V)
    assert d == pytest.approx(0.224)
    # bit-exact: the rear input *is* the front input evaluated at t - d
    assert np.array_equal(w.zrr, road.displacement(t - d))
    assert np.array_equal(w.dzrr, road.velocity(t - d))
    assert np.array_equal(w.zrf, road.displacement(t))
    zr, dzr = rear_input(road, t, d)
    assert np.array_equal(zr, w.zrr) and np.array_equal(dzr, w.dzrr)
    # and physically the same road, L metres behind the front wheel
    if isinstance(road, RandomRoad):
        np.testing.assert_allclose(w.zrr, road.height(V * t - L), rtol=0, atol=1e-15)
    assert w.W.shape == (t.size, 2)


# ---------------------------------------------------------------------------------- bump


def test_bump_defaults_are_the_papers():
    b = Bump()
    assert (b.height, b.start_time, b.speed) == (0.1, 1.0, 12.5)
    assert b.length == pytest.approx(5.0)                    # 0.4 s x 12.5 m/s
    assert b.duration == pytest.approx(0.4)
    assert Bump.from_duration(0.1, 1.0, 0.4, 12.5) == b


def test_bump_shape_peak_and_support():
    b = Bump()
    assert b.displacement(1.2) == pytest.approx(0.1, abs=1e-15)
    t = np.linspace(0.0, 3.0, 30001)
    z = b.displacement(t)
    assert t[np.argmax(z)] == pytest.approx(1.2, abs=1e-4)
    assert np.max(z) == pytest.approx(0.1, abs=1e-12)
    assert np.all(z[(t < 1.0) | (t > 1.4)] == 0.0)
    # eq. 63 verbatim
    on = (t >= 1.0) & (t <= 1.4)
    np.testing.assert_allclose(z[on], 0.05 * (1 - np.cos(5 * np.pi * (t[on] - 1))), atol=1e-15)


def test_bump_velocity_is_the_analytic_derivative():
    b = Bump()
    t = np.linspace(0.9, 1.5, 6001)
    on = (t >= 1.0) & (t <= 1.4)
    analytic = np.where(on, 0.05 * 5 * np.pi * np.sin(5 * np.pi * (t - 1)), 0.0)
    np.testing.assert_allclose(b.velocity(t), analytic, rtol=0, atol=1e-14)
    h = 1e-6
    fd = (b.displacement(t + h) - b.displacement(t - h)) / (2 * h)
    np.testing.assert_allclose(b.velocity(t), fd, atol=1e-5)    # O(h) at the two kinks


def test_bump_velocity_l2_norm():
    b = Bump()
    analytic = math.sqrt((0.1 * 5 * math.pi / 2) ** 2 * 0.2)
    assert analytic == pytest.approx(0.35124, abs=5e-6)
    assert b.velocity_l2_norm == pytest.approx(analytic, rel=1e-12)
    t = np.linspace(0.0, 3.0, 300001)
    numeric = math.sqrt(np.trapezoid(b.velocity(t) ** 2, t))
    assert numeric == pytest.approx(0.35124, abs=1e-5)


def test_bump_by_length_changes_duration_with_speed():
    fast = Bump(speed=25.0)                                 # the same 5 m bump at 90 km/h
    assert fast.duration == pytest.approx(0.2)
    assert fast.displacement(1.1) == pytest.approx(0.1)
    assert fast.displacement(1.25) == 0.0
    assert fast.breakpoints(0.0, 10.0).tolist() == pytest.approx([1.0, 1.2])
    with pytest.raises(ConfigError):
        Bump(length=-1.0)
    with pytest.raises(ConfigError):
        Bump(speed=0.0)
