"""The shipped ``ride`` design at the grid speeds of the speed schedule (``suspension synth --speeds 20:130``).

At 31.9 km/h the tuning (frequency-domain terms, blind to a slow unstable pole) returned, on the machine where it
was found, a gain whose delayed loop is unstable (measured: a real pole at +0.32 rad/s); the channel LMI's solver
still called its point "optimal" at gamma 8.9, the numpy re-check refused it, and the design used to halve the
gain (certified 13.2358).  The design now checks the delayed loop's stability first and pulls back from the
largest stable scale of the tuned gain (measured there: 0.984, started at 0.935, certified 8.5841).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from synthesis.certificate import certify, delay_stability
from synthesis.polytope import vertex_models
from synthesis.ride import design_ride


@pytest.mark.slow
def test_an_unstable_tuned_gain_is_pulled_back_to_a_stable_scale(cfg):
    """An unstable gain out of the tuning is pulled back from its largest stable scale, then certified.

    Whether the tuning from the passive car returns an unstable gain at 31.9 km/h depends on the machine (the
    L-BFGS path differs by CPU: unstable on one, stable and certified 9.2295 after 2 steps on an AMD EPYC), so the
    unstable gain is given here: three times a short ride design, as the start of a tuning with no iterations
    (the tuning returns its start).  Measured (AMD EPYC): stable scale 0.609, not certified there, pulled back to
    0.304 (gamma 8.7883), 8.6704 after two descent steps; predicted ratios 0.532 / 0.801."""
    from synthesis.ride import RideOptions

    models = vertex_models(cfg.vehicle, cfg.design, True)

    def stable(K):
        return all(delay_stability(mo, K, t).stable for mo in models for t in (cfg.design.tau_min, cfg.design.tau_max))

    base = design_ride(cfg.vehicle, cfg.design, options=RideOptions(tune_iter=40, steps=0))
    K0 = 3.0 * base.K
    assert stable(base.K) and not stable(K0)
    d = design_ride(cfg.vehicle, cfg.design, options=RideOptions(tune_iter=0, steps=2), K0=K0)
    first = d.extra["trace"][0]
    assert first["stage"] == "tune" and first["stable"] is False and 0.0 < first["scale"] < 1.0
    assert stable(first["scale"] * K0)             # the pull-back starts inside the stable range
    scales = [first["scale"]] + [t["scale"] for t in d.extra["trace"][1:] if t["stage"] == "pull-back"]
    assert all(b == 0.5 * a for a, b in zip(scales, scales[1:]))
    assert d.verified and math.isfinite(d.gamma) and stable(d.K)
    c = certify(cfg.vehicle, cfg.design, d.K, d.gamma, controller="I", preview=True)
    assert c.passed, c.failure()
    rz, rp = d.extra["predicted_rms_ratio_mean"]["d2zc"], d.extra["predicted_rms_ratio_mean"]["d2phi"]
    assert rz < 1.0 and rp < 1.0                   # measured 0.532 / 0.801


def test_a_warm_start_that_is_the_passive_car_changes_nothing_but_the_record(cfg):
    """``K_warm`` is a second tuning start; the passive car as that start ties with the first start and the
    first is kept, so the design is the one without a warm start (short budgets: CI time)."""
    from synthesis.ride import RideOptions

    o = RideOptions(tune_iter=40, steps=2)
    a = design_ride(cfg.vehicle, cfg.design, options=o)
    b = design_ride(cfg.vehicle, cfg.design, options=o, K_warm=np.zeros((2, 10)))
    assert np.array_equal(a.K, b.K) and a.gamma == b.gamma
    assert "start" not in a.extra["trace"][0] and b.extra["trace"][0]["start"] == "start"
