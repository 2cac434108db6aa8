"""The shipped ``ride`` design on vehicles other than the paper's: two configurations of the project's own
(configs/sedan_heavy.toml, configs/van_light.toml) and property-based draws over physical parameter ranges
(passenger car to light van).  Each design must come back certified — every channel LMI re-checked in
numpy, the independent exact-delay certificate passing — and ride better than the passive car in the
frequency-domain prediction, or be refused with a one-line reason."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from suspension_core.config import DEFAULT_CONFIG, load_config, parse_config
from suspension_core.errors import SuspensionError
from synthesis.certificate import certify
from synthesis.ride import RideOptions, design_ride

CONFIGS = Path(DEFAULT_CONFIG).parent

#: short budgets (the shipped defaults are measured in benchmarks/bench_ride.py): CI time
QUICK = RideOptions(tune_iter=80, steps=4)
MID = RideOptions(tune_iter=150, steps=8)


def _check(cfg, d) -> None:
    assert d.method == "ride" and d.verified and math.isfinite(d.gamma)
    assert d.gamma >= d.extra["floor_gamma_delay_free"] * (1 - 1e-6)     # nothing beats the delay-free floor
    c = certify(cfg.vehicle, cfg.design, d.K, d.gamma, controller="I", preview=True)
    assert c.passed, c.failure()
    rz, rp = d.extra["predicted_rms_ratio_mean"]["d2zc"], d.extra["predicted_rms_ratio_mean"]["d2phi"]
    assert rz < 1.0 and rp < 1.0                                          # better than the passive car


@pytest.mark.slow
@pytest.mark.parametrize("name", ["sedan_heavy", "van_light"])
def test_ride_design_on_the_projects_other_vehicles(name):
    cfg = load_config(CONFIGS / f"{name}.toml")
    d = design_ride(cfg.vehicle, cfg.design, options=MID)
    _check(cfg, d)
    assert d.extra["predicted_rms_ratio_mean"]["d2zc"] < 0.8


def _vehicle_config(ms, f_body, zeta, a, wheelbase, mu_ratio, kt, speed_kmh, tau_min, tau_span, umax):
    base = tomllib.loads(DEFAULT_CONFIG.read_text(encoding="utf-8"))
    b = wheelbase - a
    corner_f, corner_r = ms * b / wheelbase, ms * a / wheelbase          # static sprung mass per axle
    kf = corner_f * (2 * math.pi * f_body) ** 2
    kr = corner_r * (2 * math.pi * f_body * 1.1) ** 2                    # rear a little stiffer (flat ride)
    v = dict(base["vehicle"], ms=ms, Iy=0.9 * ms * a * b, muf=mu_ratio * corner_f, mur=mu_ratio * corner_r, a=a, b=b,
             kf=kf, kr=kr, cf=2 * zeta * math.sqrt(kf * corner_f), cr=2 * zeta * math.sqrt(kr * corner_r),
             ktf=kt, ktr=kt, speed_kmh=speed_kmh)
    dsg = dict(base["design"], tau_min_ms=tau_min, tau_max_ms=tau_min + tau_span, ms_min=0.9 * ms, ms_max=1.1 * ms,
               q2=math.sqrt(a * b), umax=umax)
    return parse_config(dict(base, name="drawn", vehicle=v, design=dsg), "<drawn>")


@pytest.mark.slow
@settings(max_examples=2, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(ms=st.floats(500.0, 1500.0), f_body=st.floats(1.0, 1.5), zeta=st.floats(0.2, 0.4),
       a=st.floats(1.0, 1.5), wheelbase=st.floats(2.5, 3.2), mu_ratio=st.floats(0.08, 0.15),
       kt=st.floats(180e3, 320e3), speed_kmh=st.floats(30.0, 110.0), tau_min=st.floats(2.0, 6.0),
       tau_span=st.floats(2.0, 6.0), umax=st.floats(1200.0, 3200.0))
def test_ride_design_on_drawn_vehicles_is_certified_or_refused(ms, f_body, zeta, a, wheelbase, mu_ratio, kt,
                                                                speed_kmh, tau_min, tau_span, umax):
    try:
        cfg = _vehicle_config(ms, f_body, zeta, a, wheelbase, mu_ratio, kt, speed_kmh, tau_min, tau_span, umax)
        d = design_ride(cfg.vehicle, cfg.design, options=QUICK)
    except SuspensionError as exc:                 # a refusal is one line naming the offending quantity
        msg = str(exc)
        assert "\n" not in msg and ("=" in msg or "tau" in msg)
        return
    _check(cfg, d)
