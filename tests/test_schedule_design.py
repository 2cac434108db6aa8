"""The speed schedule's synthesis (synthesis.schedule_design), `suspension synth --speeds` and the report against
speed (studies.speed_report).

The designs are the fastest honest ones: Controller I by the ``rcc`` LMI (~7 s a speed against ~17-60 s for
``ride``) on a short grid, solved once for the session.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from can_bus.fingerprint import dbc_record
from studies.speed_report import SpeedRow, speed_rows, speed_table, write_speed_report
from suspension.cli import main
from suspension_core.errors import ConfigError
from synthesis.artifact import read_gain
from synthesis.comfort import predicted_ride
from synthesis.sampled_ride import sampled_ride
from synthesis.schedule import read_schedule
from synthesis.schedule_design import ScheduleOptions, design_schedule, grid_speeds

DATA = Path(__file__).parent / "data"

#: 20..130 km/h on two grid speeds: the interpolated rcc gain fails its fine-grid check between them (measured: at
#: 56.7 km/h the worst norm as run, 11.79, exceeds 1.01 x the ends' larger gamma, 11.11), the midpoint in log v
#: (51 km/h) is inserted and both halves pass
RANGE = (20.0, 130.0)
OPTS = ScheduleOptions(n_initial=2, fine_per_interval=2, max_points=4)


@pytest.fixture(scope="session")
def refined(tmp_path_factory, cfg):
    root = tmp_path_factory.mktemp("sched")
    steps = []
    sched, path = design_schedule(cfg, RANGE, method="rcc", dbc=dbc_record(), build_dir=root, options=OPTS,
                                  on_progress=lambda i, n, what: steps.append((i, n, what)))
    return sched, path, steps


def test_the_coarse_grid_is_uniform_in_log_speed():
    g = grid_speeds(20.0, 130.0, 5)
    assert len(g) == 5 and g[0] == 20.0 and g[-1] == 130.0
    ratios = np.diff(np.log(g))
    np.testing.assert_allclose(ratios, ratios.mean(), rtol=0.01)     # 0.1 km/h rounding only


@pytest.mark.parametrize("rng, needle", [((50.0, 20.0), "0 < low < high"), ((0.0, 50.0), "0 < low < high"),
                                         ((20.0, 400.0), "<= 300"), ((20.05, 40.0), "0.1 km/h grid")])
def test_bad_ranges_are_refused_before_any_design(tmp_path, cfg, rng, needle):
    with pytest.raises(ConfigError, match=needle):
        design_schedule(cfg, rng, method="rcc", dbc=dbc_record(), build_dir=tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_a_failed_interval_gets_its_midpoint(refined):
    sched, _, _ = refined
    c = sched.check
    assert [r["interval_kmh"] for r in c["refinements"]] == [list(RANGE)]
    mid = c["refinements"][0]["inserted_kmh"]
    assert mid == pytest.approx(np.sqrt(RANGE[0] * RANGE[1]), abs=0.05)
    assert sched.speeds_kmh == (RANGE[0], mid, RANGE[1])
    assert c["refinements"][0]["failure"]


def test_every_point_is_certified_and_the_fine_grid_passes(refined, cfg):
    sched, _, _ = refined
    c = sched.check
    assert c["passed"] is True
    for p, g in zip(sched.points, c["grid"]):
        assert p.gain.certificate["passed"] and g["certificate_passed"]
        assert p.gain.spec["vehicle"]["speed_kmh"] == p.speed_kmh       # designed at its own speed
        assert g["worst_norm"] <= p.gain.gamma * (1 + 1e-6)
    # the final grid's two intervals, 2 interior speeds each, all recorded and passed
    assert len(c["fine"]) == 4 and c["fine_speeds_kmh"] == [r["speed_kmh"] for r in c["fine"]]
    sp = sched.speeds_kmh
    for k, r in enumerate(c["fine"]):
        a, b = sp[k // 2], sp[k // 2 + 1]
        assert a < r["speed_kmh"] < b
        bound = max(sched.points[k // 2].gain.gamma, sched.points[k // 2 + 1].gain.gamma) * (1 + OPTS.gamma_tol)
        assert r["gamma_bound"] == pytest.approx(bound)
        assert r["passed"] and r["stable"] and r["as_run_stable"]
        assert r["worst_norm"] <= bound and r["as_run_worst_norm"] <= bound
        assert r["ride_ratio_d2zc"] < 1 and r["ride_ratio_d2phi"] < 1
        fm = r["filter_mismatch"]
        assert fm["Ad_max_rel_error"] > 0 and fm["norm_effect"] == pytest.approx(
            r["as_run_worst_norm"] - r["worst_norm"])
    assert c["worst_norm"] == max(max(r["worst_norm"], r["as_run_worst_norm"]) for r in c["fine"])


def test_schedule_json_reads_back(refined):
    sched, path, _ = refined
    assert path.name == "schedule.json" and path.parent.name == "pang2019_I-rcc-sched"
    back = read_schedule(path)
    assert back.speeds_kmh == sched.speeds_kmh and back.check == json.loads(json.dumps(sched.check))
    for p in back.points:
        assert (path.parent / p.gain_file).is_file()
        np.testing.assert_array_equal(p.gain.K, read_gain(path.parent / p.gain_file).K)
    np.testing.assert_allclose(back.gain_at(back.speeds_kmh[1]), back.points[1].gain.K)


def test_progress_counts_up_to_its_total(refined):
    _, _, steps = refined
    assert [i for i, _, _ in steps] == list(range(1, len(steps) + 1))
    assert steps[-1][0] == steps[-1][1]
    assert sum("design at" in w for _, _, w in steps) == 3


def test_refused_when_refinement_needs_too_many_points(refined, cfg):
    # the same gains (reused), but no room for the midpoint: one line naming the speed and the quantity
    _, path, _ = refined
    with pytest.raises(Exception) as ei:
        design_schedule(cfg, RANGE, method="rcc", dbc=dbc_record(), build_dir=path.parent.parent,
                        options=ScheduleOptions(n_initial=2, fine_per_interval=2, max_points=2))
    msg = str(ei.value)
    assert type(ei.value).__name__ == "CertificateError" and "\n" not in msg
    assert "fails at" in msg and "km/h" in msg and "max_points = 2" in msg


@pytest.mark.parametrize("value", ["130:20", "0:50", "abc", "20:x", "20:130:5", "nan:50"])
def test_cli_speeds_bad_input_is_one_line_exit_2(tmp_path, capsys, monkeypatch, value):
    monkeypatch.chdir(tmp_path)
    assert main(["synth", "--speeds", value, "--build-dir", "build"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"suspension synth: error: ConfigError: --speeds {value!r}: expected LOW:HIGH in km/h with "
                   f"0 < LOW < HIGH <= 300 (e.g. 20:130)"]
    assert list(tmp_path.iterdir()) == []


def test_cli_speeds_is_for_controller_i(tmp_path, capsys):
    assert main(["synth", "--speeds", "20:130", "--controller", "II", "--build-dir", str(tmp_path / "b")]) == 2
    assert "expected --controller I" in capsys.readouterr().err


def test_cli_rerun_reuses_the_gains_and_writes_the_same_file(refined, capsys):
    # the session's gains are reused: the command redoes only the fine-grid check, and writes the same bytes
    _, path, _ = refined
    before = path.read_bytes()
    assert main(["-q", "synth", "--speeds", "20:130", "--method", "rcc", "--grid-points", "2", "--max-points", "4",
                 "--fine-per-interval", "2", "--build-dir", str(path.parent.parent)]) == 0
    out = capsys.readouterr().out
    assert "speed schedule 20..130 km/h, Controller I (rcc): 3 grid speeds" in out
    assert "refined 20..130 km/h: inserted 51" in out and "passed: True" in out
    assert f"wrote {path}" in out
    assert path.read_bytes() == before


def test_the_report_against_speed(refined, cfg, tmp_path):
    sched, _, _ = refined
    single = read_gain(DATA / "gain_pang2019_I-ride.json")
    hil = SpeedRow("scheduled", 50.0, "B", 0.2, 0.3, 0.5, 0.6, 0.4, 0.3, 0.2, source="HIL")
    md, rows = write_speed_report(cfg, tmp_path, sched, single, speeds_kmh=(20.0, 50.0), road_classes=("B", "C"),
                                  measured=[hil])
    # 2 speeds x 2 classes: 3 continuous predictions, 2 sampled-data ones (the controllers), then the measured row
    assert len(rows) == 2 * 2 * 3 + 2 * 2 * 2 + 1 and rows[-1] is hil
    sampled = {(r.controller, r.speed_kmh, r.road_class): r for r in rows if r.source == "sampled"}
    assert {c for c, _, _ in sampled} == {"scheduled", "single 45 km/h"}
    veh20 = dataclasses.replace(cfg.vehicle, speed_kmh=20.0)
    tau_c = 0.5 * (cfg.design.tau_min + cfg.design.tau_max)
    ref_s = sampled_ride(veh20, cfg.design, sched.points[0].gain.K, tau_c, cfg.vehicle.ms, Ts=cfg.controller.Ts,
                         road_class="C", preview_filter=sched.filter_at(20.0, cfg.controller.Ts))
    assert sampled[("scheduled", 20.0, "C")].rms_d2phi == pytest.approx(ref_s.rms["d2phi"], rel=1e-9)
    by = {(r.controller, r.speed_kmh, r.road_class): r for r in rows if r.source == "predicted"}
    ms = cfg.vehicle.ms
    tau = 0.5 * (cfg.design.tau_min + cfg.design.tau_max) + cfg.controller.Ts
    for cls in ("B", "C"):
        p = by[("passive", 20.0, cls)]
        assert p.heave_ratio == 1.0 and p.pitch_ratio == 1.0 and p.force_ratio == 0.0
        # at a grid speed the scheduled controller is that point's gain with its own filter
        veh = dataclasses.replace(cfg.vehicle, speed_kmh=20.0)
        ref = predicted_ride(veh, cfg.design, sched.points[0].gain.K, tau, ms, road_class=cls)
        s = by[("scheduled", 20.0, cls)]
        assert s.rms_d2zc == pytest.approx(ref.rms["d2zc"], rel=1e-6)
        assert s.travel_ratio == pytest.approx(3 * max(ref.rms["defl_f"], ref.rms["defl_r"]) / cfg.design.zmax,
                                               rel=1e-6)
    # class C is 4x the PSD of class B: twice the RMS, the same ratios
    b, c = by[("single 45 km/h", 50.0, "B")], by[("single 45 km/h", 50.0, "C")]
    assert c.rms_d2zc == pytest.approx(2 * b.rms_d2zc, rel=1e-9) and c.heave_ratio == pytest.approx(b.heave_ratio)
    text = md.read_text()
    cells = [[c.strip() for c in line.split("|")[1:-1]] for line in text.splitlines() if line.startswith("| ")]
    assert ["50", "B", "scheduled", "HIL", "0.2000", "0.3000", "0.500", "0.600", "0.400", "0.300", "0.200"] in cells
    assert sum(c[2:4] == ["single 45 km/h", "predicted"] for c in cells) == 4 and len(cells) == 1 + len(rows)
    assert (tmp_path / "speed.png").stat().st_size > 10_000
    table = speed_table(rows)
    assert [c.strip() for c in table.splitlines()[0].split("|")[1:5]] == ["v [km/h]", "road", "controller", "source"]
    assert speed_rows(cfg, None, None, speeds_kmh=(30.0,), road_classes=("B",))[0].controller == "passive"


def test_ride_options_decide_the_reuse_of_a_stored_gain(tmp_path, cfg):
    """A stored ride gain is reused for the options it was made with (the shipped defaults), and designed again
    for others (here: the bump rows at another speed, as the schedule asks above the configured speed)."""
    import shutil

    from synthesis.artifact import gain_path
    from synthesis.pipeline import synthesize
    from synthesis.ride import RideOptions

    path = gain_path(tmp_path, cfg.name, "I", "ride")
    path.parent.mkdir(parents=True)
    shutil.copyfile(DATA / "gain_pang2019_I-ride.json", path)
    art, _, reused = synthesize(cfg, "I", tmp_path, method="ride", dbc=dbc_record(), ride_options=RideOptions())
    assert reused and art.gamma == read_gain(DATA / "gain_pang2019_I-ride.json").gamma

    class Designing(Exception):
        pass

    def stop(i, n, what):
        raise Designing(what)

    with pytest.raises(Designing):
        synthesize(cfg, "I", tmp_path, method="ride", dbc=dbc_record(), on_progress=stop,
                   ride_options=RideOptions(bump_speed_kmh=30.0))
    with pytest.raises(Designing):        # a warm start (a schedule's neighbour) is part of what decides reuse
        synthesize(cfg, "I", tmp_path, method="ride", dbc=dbc_record(), on_progress=stop,
                   ride_options=RideOptions(warm_start_kmh=31.9), ride_warm_start=np.zeros((2, 10)))
    with pytest.raises(ConfigError, match="ride options are for method 'ride'"):
        synthesize(cfg, "I", tmp_path, method="rcc", dbc=dbc_record(), ride_options=RideOptions())


def test_the_as_run_model_with_the_exact_filter_is_the_design_model(cfg):
    """With the ECU's filter equal to the Pade filter of d(v), the as-run model (the road's filter and the ECU's
    side by side) has the design model's closed-loop response; and the continuous equivalent of a grid point's
    ZOH filter is that point's Pade filter."""
    from synthesis.certificate import hinf_norm
    from synthesis.polytope import model_at
    from synthesis.schedule import GainSchedule, SchedulePoint
    from synthesis.schedule_design import as_run_gain, as_run_model, ecu_filter
    from vehicle.halfcar import pade_filter

    g = read_gain(DATA / "gain_pang2019_I-ride.json")
    L = cfg.vehicle.wheelbase
    pts = tuple(SchedulePoint(v, L / (v / 3.6), g, "g.json") for v in (45.0, 60.0))
    sched = GainSchedule("s", "I", "ride", "0" * 64, L, (45.0, 60.0), pts)
    Ae, Be, _, _ = pade_filter(cfg.vehicle.preview_delay)
    Ac, Bc = ecu_filter(sched, 45.0, cfg.controller.Ts)
    np.testing.assert_allclose(Ac, Ae, rtol=1e-8, atol=1e-6)
    np.testing.assert_allclose(Bc, Be, rtol=1e-8)
    for ms in (cfg.design.ms_min, cfg.design.ms_max):
        run = hinf_norm(as_run_model(cfg.vehicle, cfg.design, ms, (Ae, Be)), as_run_gain(g.K), 0.01).norm
        ref = hinf_norm(model_at(cfg.vehicle, cfg.design, ms, True), g.K, 0.01).norm
        assert run == pytest.approx(ref, rel=1e-7)
