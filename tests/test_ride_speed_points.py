"""The shipped ``ride`` design at the grid speeds of the speed schedule (``suspension synth --speeds 20:130``).

At 31.9 km/h the tuning (frequency-domain terms, blind to a slow unstable pole) returns a gain whose delayed loop
is unstable (measured: a real pole at +0.32 rad/s); the channel LMI's solver still called its point "optimal"
at gamma 8.9, the numpy re-check refused it, and the design used to halve the gain (certified 13.2358).  The
design now checks the delayed loop's stability first and pulls back from the largest stable scale of the tuned
gain (measured: 0.984, started at 0.935, certified 8.5841).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from synthesis.certificate import certify, delay_stability
from synthesis.polytope import vertex_models
from synthesis.ride import design_ride


@pytest.mark.slow
def test_an_unstable_tuned_gain_is_pulled_back_to_a_stable_scale(cfg):
    """Two descent steps instead of the default budget (CI time): the tuning and its pull-back are the design's,
    the descent only lowers gamma further (8.9034 after 2 steps, 8.5841 after the default budget)."""
    from synthesis.ride import RideOptions

    veh = replace(cfg.vehicle, speed_kmh=31.9)
    d = design_ride(veh, cfg.design, options=RideOptions(steps=2))
    first = d.extra["trace"][0]
    assert first["stage"] == "tune" and first["stable"] is False and 0.5 < first["scale"] < 1.0
    assert first["verified"] and math.isfinite(first["gamma"])
    assert d.verified and d.gamma < 9.0            # measured 8.9034 (13.2358 with the halving pull-back)
    for mo in vertex_models(veh, cfg.design, True):
        assert all(delay_stability(mo, d.K, t).stable for t in (cfg.design.tau_min, cfg.design.tau_max))
    c = certify(veh, cfg.design, d.K, d.gamma, controller="I", preview=True)
    assert c.passed, c.failure()
    rz, rp = d.extra["predicted_rms_ratio_mean"]["d2zc"], d.extra["predicted_rms_ratio_mean"]["d2phi"]
    assert rz < 0.7 and rp < 0.7                   # measured 0.565 / 0.631


def test_a_warm_start_that_is_the_passive_car_changes_nothing_but_the_record(cfg):
    """``K_warm`` is a second tuning start; the passive car as that start ties with the first start and the
    first is kept, so the design is the one without a warm start (short budgets: CI time)."""
    from synthesis.ride import RideOptions

    o = RideOptions(tune_iter=40, steps=2)
    a = design_ride(cfg.vehicle, cfg.design, options=o)
    b = design_ride(cfg.vehicle, cfg.design, options=o, K_warm=np.zeros((2, 10)))
    assert np.array_equal(a.K, b.K) and a.gamma == b.gamma
    assert "start" not in a.extra["trace"][0] and b.extra["trace"][0]["start"] == "start"
