"""The sampled-data ride prediction (``synthesis.sampled_ride``) against the HIL, and its road model.

The HIL case is the speed schedule's 130 km/h grid gain, run as a fixed design at 130 km/h. It is where the
continuous prediction (``synthesis.comfort.predicted_ride``) misses the measured pitch. Class B, 20 s, a
constant 8.5 ms delay, compiled engine. Measured on 2026-12-25, seeds 1 / 2 / 3, RMS in m/s^2 and rad/s^2:

========================  ===========================  ===========
quantity                  HIL (seeds 1 / 2 / 3)        sampled
========================  ===========================  ===========
d2zc, controlled          0.3825 / 0.3838 / 0.4060     0.4050
d2phi, controlled         0.2572 / 0.2592 / 0.2587     0.2564
d2zc, passive             0.6809 / 0.6874 / 0.6211     0.6872
d2phi, passive            0.3154 / 0.3438 / 0.3500     0.3403
========================  ===========================  ===========

The continuous prediction gives 0.1391 rad/s^2 for the controlled pitch (at tau + Ts = 9.5 ms).

The tolerances are the statistical error of a finite record, not a fit. For a Gaussian sequence with
one-sided PSD ``P``, a mean square over ``T`` s has variance ``(1/T) int P^2 df``. With the predicted PSD
(:func:`synthesis.sampled_ride.sampled_ride_psd`), one 20 s record has a relative standard error in its RMS of
2.0 % (pitch) and 4.7 % (heave) for the controlled car. The test allows 3 sigma: 6 % and 14 %. The
continuous model's pitch is 46 % below the measurement, so it would fail this test.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from suspension.cli import main
from suspension_core.config import DEFAULT_CONFIG, load_config
from synthesis.comfort import predicted_ride
from synthesis.sampled_ride import (
    ROAD_DX,
    held_road_velocity_psd,
    road_sample_psd,
    road_velocity_autocovariance,
    sampled_ride,
    sampled_ride_psd,
)
from vehicle.road import RandomRoad

DATA = Path(__file__).parent / "data"
GAIN_130 = DATA / "schedule_pang2019_I-ride" / "pang2019-v130.0_I-ride" / "gain.json"
TS = 1e-3
TAU = 8.5e-3
DURATION = 20.0
REL_TOL = {"d2phi": 0.06, "d2zc": 0.14}     # 3 x the standard error of one 20 s record (module notes)


def _config_at(tmp_path: Path, speed_kmh: float) -> Path:
    text = DEFAULT_CONFIG.read_text(encoding="utf-8")
    text, n = re.subn(r"(?m)^speed_kmh = [0-9.]+", f"speed_kmh = {speed_kmh}", text)
    assert n == 1
    path = tmp_path / f"v{speed_kmh:g}.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _gain(path: Path) -> np.ndarray:
    return np.array(json.loads(path.read_text(encoding="utf-8"))["K"], dtype=float)


def test_sampled_prediction_matches_the_hil_at_130_kmh(tmp_path):
    config = _config_at(tmp_path, 130.0)
    argv = ["-q", "hil", "--config", str(config), "--gain", str(GAIN_130), "--road", "random", "--class", "B",
            "--seed", "1", "--duration", str(DURATION), "--delay", f"constant:{TAU * 1e3:g}", "--engine", "compiled",
            "--no-plots", "--can-log", "none", "--runs-dir", str(tmp_path / "runs"), "--name", "v130"]
    assert main(argv) == 0
    m = json.loads((tmp_path / "runs" / "v130" / "metrics.json").read_text(encoding="utf-8"))
    assert m["steps"] == m["steps_planned"] == round(DURATION / TS)
    assert m["ride"]["force_violations"] == [0, 0]       # no saturation: the prediction is linear
    cfg = load_config(config)
    pred = sampled_ride(cfg.vehicle, cfg.design, _gain(GAIN_130), TAU, cfg.vehicle.ms, Ts=cfg.controller.Ts)
    for key, tol in REL_TOL.items():
        hil = m["ride"][f"rms_{key}"]
        assert abs(pred.rms[key] / hil - 1.0) < tol, (key, pred.rms[key], hil)


def test_the_gap_is_the_road_folded_by_the_sampling():
    """With the road's grid interval ``dx/v`` equal to ``Ts``, no road content lies above the ECU's Nyquist
    frequency. The sampled prediction then falls to the continuous one. On the HIL's grid
    (``dx = 0.01 m``, 0.28 ms at 130 km/h) the folded content almost doubles the pitch."""
    cfg = load_config()
    veh = replace(cfg.vehicle, speed_kmh=130.0)
    K = _gain(GAIN_130)
    cont = predicted_ride(veh, cfg.design, K, TAU + TS, veh.ms).rms["d2phi"]
    coarse = sampled_ride(veh, cfg.design, K, TAU, veh.ms, Ts=TS, dx=veh.speed * TS).rms["d2phi"]
    fine = sampled_ride(veh, cfg.design, K, TAU, veh.ms, Ts=TS).rms["d2phi"]
    assert abs(coarse / cont - 1.0) < 0.015
    assert fine / cont > 1.7


@pytest.mark.parametrize("speed_kmh", [20.0, 130.0])
def test_passive_car_sampled_equals_continuous(speed_kmh):
    """Without a controller nothing in the loop is sampled: reading the outputs at ``k Ts`` does not change
    their variance, so both predictions agree.  The tyre deflections differ by up to 0.5 % at 20 km/h. The
    HIL road rolls off as ``sinc^2(f dx/v)`` (first zero at 556 Hz there); the continuous model's road is white
    up to 500 Hz. The tyre deflection carries the road's high frequencies."""
    cfg = load_config()
    veh = replace(cfg.vehicle, speed_kmh=speed_kmh)
    s = sampled_ride(veh, cfg.design, None, 0.0, veh.ms, Ts=TS).rms
    c = predicted_ride(veh, cfg.design, None, 0.0, veh.ms).rms
    for key in ("d2zc", "d2phi", "defl_f", "defl_r"):
        assert s[key] == pytest.approx(c[key], rel=1e-3), key
    for key in ("tyre_f", "tyre_r"):
        assert s[key] == pytest.approx(c[key], rel=1e-2), key


def test_road_samples_have_the_modelled_variance():
    """The variance of ``dzrf(k Ts)`` of a generated road agrees with the model. The model's variance is
    ``R(0)``, and the integral of ``road_sample_psd`` over the base band gives it back (Poisson). The road's
    value is ``v^2 (2 pi n0)^2 G0/(2 dx)`` to first order in ``n00 dx``."""
    v = 130.0 / 3.6
    R0 = float(road_velocity_autocovariance(np.array(0.0), "B", v))
    assert R0 == pytest.approx(v**2 * (2 * math.pi * 0.1) ** 2 * 64e-6 / (2 * ROAD_DX), rel=1e-3)
    f = np.linspace(0.0, 0.5 / TS, 2001)
    assert 2 * np.trapezoid(road_sample_psd(f, "B", v, TS), f) == pytest.approx(R0, rel=1e-3)
    road = RandomRoad.generate("B", speed=v, duration=200.0, seed=3)
    w = np.asarray(road.velocity(np.arange(0, 200_000) * TS))
    # 200 000 samples of a nearly white sequence: standard error of the variance ~ sqrt(2/N) = 0.3 %
    assert float(np.var(w)) == pytest.approx(R0, rel=0.015)
    # below 1/h the held road is the continuous model (two-sided: half the one-sided PSD)
    low = held_road_velocity_psd(np.array([5.0]), "B", v)[0]
    assert 2 * low == pytest.approx((2 * math.pi * 0.1) ** 2 * 64e-6 * v * 25 / (25 + (0.011 * v) ** 2), rel=1e-3)


def test_psd_integrates_to_the_rms():
    cfg = load_config()
    K = _gain(DATA / "gain_pang2019_I-ride.json")
    f, P = sampled_ride_psd(cfg.vehicle, K, TAU, cfg.vehicle.ms, Ts=TS)
    r = sampled_ride(cfg.vehicle, cfg.design, K, TAU, cfg.vehicle.ms, Ts=TS)
    assert math.sqrt(np.trapezoid(P[:, 1], f)) == pytest.approx(r.rms["d2phi"], rel=1e-12)
    assert np.all(P[:, :2] >= 0)
    with pytest.raises(ValueError, match="expected"):
        sampled_ride(cfg.vehicle, cfg.design, K[:, :9], TAU, cfg.vehicle.ms, Ts=TS)
