"""Ride metrics: ISO 2631-1 weighting, RMS, constraint ratios, RideMetrics."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import signal

from suspension_core.errors import ConfigError
from suspension_core.params import VehicleParams
from vehicle.metrics import (
    ISO2631_TABLE3_WK,
    PAPER_LIMITS,
    SIGNAL_KEYS,
    WE,
    WK,
    ConstraintLimits,
    RideMetrics,
    apply_weighting,
    count_violations,
    deflection_ratio,
    force_ratio,
    get_weighting,
    peak,
    rms,
    tyre_load_ratio,
    weighted_rms,
    weighting_sos,
)

# ------------------------------------------------------------------------- the analogue weighting


def test_wk_constants_are_the_standards():
    assert (WK.f1, WK.f2, WK.f3, WK.f4, WK.Q4) == (0.4, 100.0, 12.5, 12.5, 0.63)
    assert (WK.f5, WK.Q5, WK.f6, WK.Q6, WK.K) == (2.37, 0.91, 3.35, 0.91, 1.0)
    assert WK.Q1 == WK.Q2 == pytest.approx(1 / math.sqrt(2))
    assert (WE.f3, WE.f4, WE.Q4) == (1.0, 1.0, 0.63) and math.isinf(WE.f5)


def test_wk_reproduces_iso2631_table3():
    """All 23 tabulated Wk factors (0.5-80 Hz), at the nominal frequencies, to +-1 in the last digit."""
    f = np.array([r[0] for r in ISO2631_TABLE3_WK])
    ref = np.array([r[1] for r in ISO2631_TABLE3_WK])
    got = WK.magnitude(f)
    assert np.max(np.abs(got - ref)) <= 1e-3
    # the headline values
    for fi, want in [(1.0, 0.482), (5.0, 1.039), (6.3, 1.054), (8.0, 1.036), (12.5, 0.902)]:
        assert float(WK.magnitude(fi)) == pytest.approx(want, abs=1e-3)


def test_we_by_hand_at_1hz():
    """Derived from the definition: at f = f3 = f4, |Ht| = |1 + j| / |j/Q4| = sqrt(2) Q4; the
    Butterworth band limits give 1/sqrt(1 + (f1/f)^4) and 1/sqrt(1 + (f/f2)^4)."""
    want = math.sqrt(2) * 0.63 / math.sqrt(1 + 0.4**4) / math.sqrt(1 + 0.01**4)
    assert float(WE.magnitude(1.0)) == pytest.approx(want, rel=1e-12)
    assert want == pytest.approx(0.87976, abs=1e-5)


def test_wk_by_hand_asymptotes():
    # far above f2 every section is at its asymptote: |W| -> (w4^2/w3) / w * w2^2 / w^2 -> 0
    # between 20 and 50 Hz the slope is about -1 (a-v transition, velocity-proportional)
    r = WK.magnitude(40.0) / WK.magnitude(20.0)
    assert r == pytest.approx(0.5, abs=0.02)
    assert float(WK.magnitude(1e-4)) < 1e-6                  # high-pass: no DC


def test_tf_equals_cascade():
    b, a = WK.tf()
    f = np.geomspace(0.1, 200, 50)
    h = np.polyval(b, 2j * np.pi * f) / np.polyval(a, 2j * np.pi * f)
    np.testing.assert_allclose(h, WK.response(f), rtol=1e-9)


def test_get_weighting_names():
    assert get_weighting("k") is WK and get_weighting("Wk") is WK and get_weighting("WE") is WE
    with pytest.raises(ConfigError, match="'Wz'.*Wk, We"):
        get_weighting("Wz")


# ------------------------------------------------------------------------- discrete implementations


@pytest.mark.parametrize("fs", [1000.0, 2000.0, 5000.0])
@pytest.mark.parametrize("w", [WK, WE])
def test_iir_matches_analogue_within_1pct_to_fs_over_10(fs, w):
    f = np.geomspace(0.1, fs / 10, 400)
    _, h = signal.sosfreqz(weighting_sos(fs, w), worN=f, fs=fs)
    err = np.abs(np.abs(h) / w.magnitude(f) - 1)
    assert np.max(err) < 0.01


@pytest.mark.parametrize("fs", [100.0, 250.0, 500.0])
def test_iir_at_low_rates_within_1pct_to_fs_over_20(fs):
    f = np.geomspace(0.1, fs / 20, 400)
    _, h = signal.sosfreqz(weighting_sos(fs, WK), worN=f, fs=fs)
    assert np.max(np.abs(np.abs(h) / WK.magnitude(f) - 1)) < 0.01


def test_fft_weighting_matches_analogue_at_every_bin_to_fs_over_10():
    fs, n = 1000.0, 20000
    t = np.arange(n) / fs
    for f in [0.5, 1.0, 4.0, 12.5, 40.0, 100.0]:          # bin frequencies (20 s record)
        x = np.sin(2 * np.pi * f * t)
        y = apply_weighting(x, fs)
        expect = np.abs(WK.response(f)) * np.sin(2 * np.pi * f * t + np.angle(WK.response(f)))
        np.testing.assert_allclose(y, expect, atol=1e-9)


@pytest.mark.parametrize("f", [0.5, 1.0, 2.0, 5.0, 8.0, 16.0, 50.0, 100.0])
def test_sine_weighted_rms_is_amplitude_over_sqrt2_times_wk(f):
    fs, amp = 1000.0, 0.7
    t = np.arange(0, 20.0, 1 / fs)
    a = amp * np.sin(2 * np.pi * f * t + 0.3)
    assert weighted_rms(a, fs) == pytest.approx(amp / math.sqrt(2) * float(WK.magnitude(f)), rel=1e-9)


def test_sine_weighted_rms_off_bin_and_streaming_filter():
    fs, amp, f = 1000.0, 1.3, 6.37                       # not an integer number of cycles
    t = np.arange(0, 30.0, 1 / fs)
    a = amp * np.sin(2 * np.pi * f * t)
    want = amp / math.sqrt(2) * float(WK.magnitude(f))
    assert weighted_rms(a, fs) == pytest.approx(want, rel=0.01)
    y = signal.sosfilt(weighting_sos(fs), a)
    assert rms(y[t >= 10.0]) == pytest.approx(want, rel=0.01)    # after the 0.4 Hz transient


def test_weighted_rms_ignores_dc_and_refuses_bad_input():
    fs = 200.0
    t = np.arange(0, 10.0, 1 / fs)
    a = np.sin(2 * np.pi * 5 * t)
    assert weighted_rms(a + 9.81, fs) == pytest.approx(weighted_rms(a, fs), rel=1e-9)
    with pytest.raises(ConfigError):
        weighted_rms(a, 0.0)
    with pytest.raises(ConfigError):
        weighted_rms(np.c_[a, a], fs)
    with pytest.raises(ConfigError):
        weighted_rms([], fs)


# ------------------------------------------------------------------------- small functions


def test_rms_peak():
    assert rms([1.0, -1.0, 1.0, -1.0]) == 1.0
    assert peak([0.1, -3.0, 2.0]) == 3.0
    x = np.c_[np.ones(4), 2 * np.ones(4)]
    np.testing.assert_allclose(rms(x), [1.0, 2.0])
    np.testing.assert_allclose(peak(-x), [1.0, 2.0])


def test_ratios_and_counts():
    np.testing.assert_allclose(deflection_ratio([0.05, -0.1, 0.2], 0.1), [0.5, 1.0, 2.0])
    np.testing.assert_allclose(tyre_load_ratio([[0.02, -0.0179025]], (2e5, 2e5), (4014.5, 3580.5)),
                               [[4000 / 4014.5, 1.0]])
    np.testing.assert_allclose(force_ratio([-3000.0, 1500.0], 1500.0), [2.0, 1.0])
    assert count_violations([0.9, 1.0, 1.0001, 2.0]) == 2          # strictly above the limit
    np.testing.assert_array_equal(count_violations(np.array([[0.5, 1.5], [1.5, 1.5]])), [1, 2])
    with pytest.raises(ConfigError):
        deflection_ratio([0.1], 0.0)
    with pytest.raises(ConfigError):
        tyre_load_ratio([0.1], (2e5, -1.0), (1.0, 1.0))


def test_constraint_limits_from_params():
    p = VehicleParams(ms=690.0, Iy=1222.0, muf=40.0, mur=45.0, a=1.3, b=1.5, kf=18000.0, kr=22000.0,
                      cf=1000.0, cr=1000.0, ktf=200000.0, ktr=200000.0, g=9.8, speed_kmh=45.0)
    lim = ConstraintLimits.from_params(p)
    assert lim.static_tyre_loads == pytest.approx(PAPER_LIMITS.static_tyre_loads)
    assert lim.kt == (200000.0, 200000.0)
    heavy = ConstraintLimits.from_params(p, 759.0)
    assert heavy.static_tyre_loads[0] > lim.static_tyre_loads[0]
    with pytest.raises(ConfigError):
        ConstraintLimits(zmax=-0.1)


# ------------------------------------------------------------------------- RideMetrics


def _signals(n, fs, f=2.0):
    t = np.arange(n) / fs
    s = np.sin(2 * np.pi * f * t)
    return t, {
        "d2zc": 0.5 * s,
        "d2phi": 0.2 * s,
        "deflection": np.c_[0.05 * s, 0.15 * s],                     # rear exceeds zmax
        "tyre_deflection": np.c_[0.01 * s, 0.03 * s],                 # rear exceeds Ft
        "force": np.c_[1000.0 * s, 2000.0 * s],                      # rear exceeds umax
    }


def test_ride_metrics_from_signals():
    fs = 1000.0
    t, sig = _signals(10000, fs)
    m = RideMetrics.from_signals(t, sig)
    assert m.fs == pytest.approx(fs) and m.duration == pytest.approx(10.0) and m.n_samples == 10000
    assert m.rms_d2zc == pytest.approx(0.5 / math.sqrt(2), rel=1e-9)
    assert m.rms_d2phi == pytest.approx(0.2 / math.sqrt(2), rel=1e-9)
    assert m.wk_rms_d2zc == pytest.approx(0.5 / math.sqrt(2) * float(WK.magnitude(2.0)), rel=1e-9)
    assert m.we_rms_d2phi == pytest.approx(0.2 / math.sqrt(2) * float(WE.magnitude(2.0)), rel=1e-9)
    assert m.peak_d2zc == pytest.approx(0.5, rel=1e-6)
    assert m.peak_deflection_ratio == pytest.approx((0.5, 1.5), rel=1e-6)
    assert m.peak_tyre_load_ratio == pytest.approx((2e5 * 0.01 / 4014.5, 2e5 * 0.03 / 3580.5), rel=1e-6)
    assert m.peak_force == pytest.approx((1000.0, 2000.0), rel=1e-6)
    # violations: the fraction of a sine above 1/1.5 etc.
    s = np.abs(np.sin(2 * np.pi * 2.0 * t))
    assert m.deflection_violations == (0, int(np.sum(1.5 * s > 1.0)))
    assert m.tyre_load_violations == (0, int(np.sum(2e5 * 0.03 * s / 3580.5 > 1.0)))
    assert m.force_violations == (0, int(np.sum(2000.0 * s / 1500.0 > 1.0)))
    assert m.deflection_violations[1] > 0 and not m.requirements_met
    d = m.to_dict()
    json.dumps(d)
    assert d["peak_force"] == [m.peak_force[0], m.peak_force[1]] and d["units"]["wk_rms_d2zc"] == "m/s^2"


def test_ride_metrics_within_limits():
    t, sig = _signals(2000, 500.0)
    sig = {k: (v * 0.5 if k in ("deflection", "tyre_deflection", "force") else v) for k, v in sig.items()}
    sig["force"] = sig["force"] * 0.5
    assert RideMetrics.from_signals(t, sig).requirements_met


def test_ride_metrics_refuses_bad_signals():
    t, sig = _signals(1000, 1000.0)
    with pytest.raises(ConfigError, match="lack force"):
        RideMetrics.from_signals(t, {k: v for k, v in sig.items() if k != "force"})
    with pytest.raises(ConfigError, match="shape"):
        RideMetrics.from_signals(t, {**sig, "deflection": sig["deflection"][:, 0]})
    t2 = t.copy()
    t2[500:] += 0.01
    with pytest.raises(ConfigError, match="uniformly"):
        RideMetrics.from_signals(t2, sig)
    assert set(SIGNAL_KEYS) == {"d2zc", "d2phi", "deflection", "tyre_deflection", "force"}
