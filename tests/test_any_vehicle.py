"""Any plausible vehicle, end to end (issue 17): vehicles drawn from physical ranges, passenger car to light truck,
go synth -> export -> HIL with the certificate passing and the ride better than the passive car; and a vehicle
outside the class the DBC's scalings cover is refused by the CLI in one line naming the limiting quantity.

The design is the shipped ``ride`` design of Controller I (preview + delay) with a short budget
(``RideOptions(tune_iter=40, steps=2)``: about 10 s a vehicle instead of 20-120 s), certified by the same
independent exact-delay certificate as ``suspension synth``.  The paper's Theorem 2 designs are faster but not
honest here: on the heavier vehicles they are certified yet ride worse than the passive car (e.g. the light
truck's Controller I: RMS heave 0.44 vs 0.26 m/s^2 on class B).  The export and the HIL run through the CLI
(``suspension export`` / ``suspension hil --engine compiled``, 3 s of ISO 8608 class B road, sine delay).
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import asdict
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from can_bus.fingerprint import dbc_record
from suspension.cli import main
from suspension.loading import load_project
from suspension_core.config import DEFAULT_CONFIG
from synthesis.artifact import GainArtifact, package_versions, write_gain
from synthesis.certificate import certify
from synthesis.pipeline import certificate_summary
from synthesis.ride import RideOptions, design_ride

#: the short ride budget of these tests (the shipped defaults: benchmarks/bench_ride.py)
SHORT = RideOptions(tune_iter=40, steps=2)
#: simulated time of each HIL run, s
DURATION = 3.0
G = 9.81


def _toml(doc: dict) -> str:
    """A configuration document as TOML (flat tables of numbers and strings: all a configuration has)."""
    def val(v):
        return json.dumps(v) if isinstance(v, str) else repr(float(v)) if isinstance(v, float) else repr(v)

    out = [f"name = {json.dumps(doc['name'])}"]
    for table in ("vehicle", "design", "controller", "can"):
        out.append(f"\n[{table}]")
        out += [f"{k} = {val(v).lower() if isinstance(v, bool) else val(v)}" for k, v in doc[table].items()]
    return "\n".join(out) + "\n"


def vehicle_doc(ms, wheelbase, a_share, f_body, zeta, mu_ratio, tyre_defl, speed_kmh, tau_min, tau_span,
                force_share) -> dict:
    """A consistent half car from a few physical draws (``ms``: half-car body mass, kg).

    Axle loads from the CG position; spring rates from a body natural frequency (rear 10 % higher: flat
    ride); dampers from a damping ratio; unsprung masses a share of the corner's sprung mass; tyre stiffness
    from a static tyre deflection (15-35 mm; the 2-tonne example: 370 kN/m); pitch inertia 0.9 ms a b; force
    limit a share of the body weight, at most 3250 N (the packaged DBC carries 3276.7 N); mass range +-10 %.
    """
    base = tomllib.loads(DEFAULT_CONFIG.read_text(encoding="utf-8"))
    a = a_share * wheelbase
    b = wheelbase - a
    corner_f, corner_r = ms * b / wheelbase, ms * a / wheelbase
    kf = corner_f * (2 * math.pi * f_body) ** 2
    kr = corner_r * (2 * math.pi * f_body * 1.1) ** 2
    muf, mur = mu_ratio * corner_f, mu_ratio * corner_r
    ktf = (corner_f + muf) * G / tyre_defl
    ktr = (corner_r + mur) * G / tyre_defl
    v = dict(base["vehicle"], ms=ms, Iy=0.9 * ms * a * b, muf=muf, mur=mur, a=a, b=b, kf=kf, kr=kr,
             cf=2 * zeta * math.sqrt(kf * corner_f), cr=2 * zeta * math.sqrt(kr * corner_r), ktf=ktf, ktr=ktr,
             g=G, speed_kmh=speed_kmh)
    d = dict(base["design"], tau_min_ms=tau_min, tau_max_ms=tau_min + tau_span, ms_min=0.9 * ms, ms_max=1.1 * ms,
             q2=math.sqrt(a * b), umax=round(min(3250.0, force_share * ms * G), 1))
    return dict(base, name="drawn", vehicle=v, design=d)


def _design(cfg, gain_path: Path) -> GainArtifact:
    d = design_ride(cfg.vehicle, cfg.design, options=SHORT)
    cert = certify(cfg.vehicle, cfg.design, d.K, d.gamma, controller="I", preview=True)
    assert d.verified and cert.passed, cert.failure()
    art = GainArtifact(name=f"{cfg.name}_I-ride", controller="I", label="Controller I (ride, short budget)",
                       spec_hash=cfg.spec_hash(), K=d.K, state_names=tuple(d.state_names),
                       state_units=tuple(d.state_units), input_names=("uf [N]", "ur [N]"), gamma=d.gamma,
                       preview=True, tau_certified_s=tuple(d.delay_certified), masses_kg=tuple(d.masses),
                       w_l2_bound=d.w_l2_bound, solver=asdict(d.solve), lmi_margins=d.lmi_margins,
                       certificate=certificate_summary(cert),
                       spec={"vehicle": asdict(cfg.vehicle), "design": asdict(cfg.design)},
                       versions=package_versions(), method="ride", design_extra=d.extra, dbc=dbc_record())
    write_gain(gain_path, art)
    return art


def _hil(config: Path, runs: Path, name: str, *gain: str) -> dict:
    argv = ["-q", "hil", "--config", str(config), "--road", "random", "--class", "B", "--duration", str(DURATION),
            "--engine", "compiled", "--no-plots", "--can-log", "none", "--runs-dir", str(runs), "--name", name, *gain]
    assert main(argv) == 0
    m = json.loads((runs / name / "metrics.json").read_text(encoding="utf-8"))
    assert m["steps"] == m["steps_planned"] == round(DURATION * 1000)
    return m


@settings(max_examples=2, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(ms=st.floats(450.0, 2000.0), wheelbase=st.floats(2.4, 3.6), a_share=st.floats(0.42, 0.55),
       f_body=st.floats(1.0, 1.5), zeta=st.floats(0.2, 0.4), mu_ratio=st.floats(0.08, 0.15),
       tyre_defl=st.floats(0.015, 0.035), speed_kmh=st.floats(30.0, 90.0), tau_min=st.floats(3.0, 6.0),
       tau_span=st.floats(3.0, 6.0), force_share=st.floats(0.2, 0.3))
# the heavy corner of the class: a 2-tonne light truck at the DBC's force limit
@example(ms=2000.0, wheelbase=3.6, a_share=0.45, f_body=1.3, zeta=0.3, mu_ratio=0.1, tyre_defl=0.032,
         speed_kmh=40.0, tau_min=4.0, tau_span=6.0, force_share=0.3)
def test_drawn_vehicle_goes_synth_export_hil_certified_and_rides_better(tmp_path_factory, ms, wheelbase, a_share,
                                                                        f_body, zeta, mu_ratio, tyre_defl, speed_kmh,
                                                                        tau_min, tau_span, force_share):
    root = tmp_path_factory.mktemp("vehicle")
    config = root / "drawn.toml"
    config.write_text(_toml(vehicle_doc(ms, wheelbase, a_share, f_body, zeta, mu_ratio, tyre_defl, speed_kmh,
                                        tau_min, tau_span, force_share)), encoding="utf-8")
    cfg = load_project(config)            # the CLI's checks: force range, signal envelope, bus load
    gain = root / "build" / "drawn_I-ride" / "gain.json"
    art = _design(cfg, gain)
    assert main(["-q", "export", "--config", str(config), "--gain", str(gain), "--no-arm"]) == 0
    fp = json.loads((gain.parent / "fixedpoint.json").read_text(encoding="utf-8"))
    assert fp["gain"]["checksum"] == art.checksum() and fp["dbc"] == dbc_record()
    ctrl = _hil(config, root / "runs", "active", "--controller", "I", "--gain", str(gain))
    passive = _hil(config, root / "runs", "passive", "--controller", "none")
    fw = ctrl["e2e"]["firmware"]
    assert fw["mode"] == "ACTIVE" and fw["out_of_range"] == 0 and fw["timeouts"] == 0
    r, p = ctrl["ride"], passive["ride"]
    assert r["force_violations"] == [0, 0] and max(r["peak_force"]) <= cfg.design.umax
    assert r["rms_d2zc"] < p["rms_d2zc"], (r["rms_d2zc"], p["rms_d2zc"])     # ride better than the passive car
    print(f"ms {ms:.0f} kg, ktf {cfg.vehicle.ktf:.0f} N/m, umax {cfg.design.umax:g} N: gamma {art.gamma:.3f}, "
          f"max|K| {abs(art.K).max():.4g}, RMS d2zc {r['rms_d2zc']:.4f} vs passive {p['rms_d2zc']:.4f} m/s^2")


def _write(tmp_path: Path, **over) -> Path:
    doc = tomllib.loads(DEFAULT_CONFIG.read_text(encoding="utf-8"))
    for key, value in over.items():
        table, _, field = key.partition("__")
        doc[table][field] = value
    p = tmp_path / "car.toml"
    p.write_text(_toml(doc), encoding="utf-8")
    return p


@pytest.mark.parametrize("over, needle", [
    # static tyre load / tyre stiffness beyond what the plausibility range holds twice over
    ({"vehicle__ktf": 60000.0}, "vehicle.ktf = 60000 N/m gives a static front tyre deflection 0.0729458 m at "
                                "design.ms_max = 759 kg: expected <= 0.0501813 m (the firmware's plausibility range "
                                "of TyreDeflF, +-0.100363 m, with a 2x margin"),
    # ... and far beyond the int32 range of the signal itself
    ({"vehicle__ktr": 1000.0}, "vehicle.ktr = 1000 N/m gives a static rear tyre deflection 3.89445 m at "
                               "design.ms_max = 759 kg: expected <= 1.07374 m (the DBC's range of "
                               "PlantSensors.TyreDeflR, +-2.14748 m"),
    ({"design__zmax": 0.3}, "design.zmax = 0.3 m: expected <= 0.25 m (the firmware's plausibility range of SuspDeflF"),
    ({"design__umax": 4000.0}, "design.umax = 4000.0: expected <= 3276.7 N, the largest force the DBC's "
                               "ActuatorCmd.ForceF can carry"),
    ({"can__rate_hz": 2000.0}, "worst-case bus load 78.7 % at 2000 Hz on CAN FD 1/2 Mbit/s exceeds "
                               "can.max_bus_load = 60 %"),
])
def test_vehicle_outside_the_class_is_refused_in_one_line(tmp_path, capsys, monkeypatch, over, needle):
    monkeypatch.chdir(tmp_path)
    config = _write(tmp_path, **over)
    for cmd in (["synth", "--controller", "II"], ["export", "--gain", str(tmp_path / "gain.json")],
                ["hil", "--controller", "none"]):
        rc = main([cmd[0], "--config", str(config), *cmd[1:]])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and "\n" not in err and "Traceback" not in err, err
        assert needle in err, err
    assert not (tmp_path / "build").exists() and not (tmp_path / "runs").exists()


def test_light_truck_gain_beyond_the_old_fixed_bound_exports(tmp_path, monkeypatch):
    """configs/light_truck.toml's Controller I (the paper's Theorem 2): its tyre-deflection gain is beyond the
    former fixed sizing bound (2e5 per SI unit, which refused it at export) but meets the resolution rule."""
    from codegen.sizing import lsb_force_sensitivity
    from suspension_core.config import PackagedConfig

    monkeypatch.chdir(tmp_path)
    config = PackagedConfig("light_truck.toml")
    assert main(["-q", "synth", "--config", str(Path(config)), "--controller", "I", "--method", "paper"]) == 0
    gain = tmp_path / "build" / "light_truck_I" / "gain.json"
    K = json.loads(gain.read_text(encoding="utf-8"))["K"]
    assert max(abs(v) for row in K for v in row) > 2.5e5
    assert main(["-q", "export", "--config", str(Path(config)), "--gain", str(gain), "--no-arm"]) == 0
    fp = json.loads((gain.parent / "fixedpoint.json").read_text(encoding="utf-8"))
    assert fp["design"]["umax_raw"] == 32000                    # 3200 N in 0.1 N LSB
    import numpy as np

    s = lsb_force_sensitivity(np.asarray(K)[:, :8])
    assert s.ok and s.gain_max > 2.5e5 and s.ratio < 0.01     # well under the rule's 0.05 force LSB per sensor LSB
