"""Sweep and campaign specifications (issue 17): strict TOML parsing, one-line errors naming the key and the value;
the example specifications ship with the package and parse; the axes expand in order; the task digest changes with
every input.  No cluster here (tests/test_dask_campaign.py runs them)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from codegen.export_schedule import load_scheduled_design
from studies.batch_spec import example_spec, example_specs
from studies.campaign_dask import campaign_tasks, load_campaign_spec, parse_campaign_spec
from studies.dask_batch import ResultStore, task_digest
from studies.sweep import load_sweep_spec, parse_sweep_spec, sweep_points
from suspension.cli import main
from suspension_core.config import load_config
from suspension_core.errors import ArtifactError, ConfigError

ROOT = Path(__file__).resolve().parent.parent
GAIN = ROOT / "tests" / "data" / "gain_pang2019_I-ride.json"


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "spec.toml"
    p.write_text(text, encoding="utf-8")
    return p


@pytest.mark.parametrize("text, message", [
    ("[axes]\nseeds = 0\n", "axes.seeds = 0: expected a count >= 1 or a list of seeds >= 0"),
    ("[axes]\nseeds = [1, 1]\n", "axes.seeds[1] = 1: listed twice"),
    ("[axes]\nseeds = [-1]\n", "axes.seeds[0] = -1: expected a seed >= 0"),
    ("[axes]\nseeds = 'many'\n", "axes.seeds = 'many': expected an integer or a list of an integer"),
    ("[axes]\nroad_classes = ['B', 'Z']\n", "axes.road_classes[1] = 'Z': expected an ISO 8608 class A-H"),
    ("[axes]\nspeeds_kmh = [45, -3]\n", "axes.speeds_kmh[1] = -3: expected a number in (0, 300] km/h"),
    ("[axes]\nmass_factors = []\n", "axes.mass_factors = []: expected at least one value"),
    ("[axes]\ndelays = ['sine', 'wobbly']\n", "axes.delays[1] = 'wobbly': delay 'wobbly': expected sine, zero"),
    ("[axes]\nfaults = ['loss:2']\n", "axes.faults[0] = 'loss:2': fault loss = 2.0: expected a probability in [0, 1]"),
    ("[campaign]\nduration_s = 2.0\n[axes]\nfaults = ['burst:3:0.1']\n",
     "axes.faults[0] = 'burst:3:0.1': its last window ends at 3.1 s, expected before campaign.duration_s = 2 s"),
    ("[campaign]\nduration_s = 0\n", "campaign.duration_s = 0: expected > 0 s"),
    ("[campaign]\ngain = 'nowhere.json'\n",
     "campaign.gain = 'nowhere.json': expected 'shipped', a gain.json or a schedule.json file"),
    ("[campaign]\nconfig = 'no_such_car.toml'\n", "campaign.config = 'no_such_car.toml': not a packaged configuration"),
    ("[campaign]\nspeed = 3\n", "campaign.speed = 3: unknown key (expected one of config, duration_s, gain, passive)"),
    ("[axis]\nseeds = 3\n", "axis = {'seeds': 3}: unknown key (expected one of axes, campaign)"),
    ("[axes\n", "not valid TOML"),
])
def test_a_bad_campaign_spec_is_refused_in_one_line(tmp_path, text, message):
    with pytest.raises(ConfigError) as ei:
        load_campaign_spec(_write(tmp_path, text))
    msg = str(ei.value)
    assert message in msg and "\n" not in msg


@pytest.mark.parametrize("text, message", [
    ("[axes]\ndelay_bounds_ms = [[10, 5]]\n",
     "axes.delay_bounds_ms[0] = [10, 5]: expected [tau_min, tau_max], tau_min <= tau_max"),
    ("[axes]\ndelay_bounds_ms = [[5]]\n", "axes.delay_bounds_ms[0] = [5]: expected a list of 2 numbers (ms)"),
    ("[axes]\nmass_factors = [[1.1, 1.2]]\n",
     "axes.mass_factors[0] = [1.1, 1.2]: expected [lo, hi] with lo <= 1 <= hi (the range must contain the nominal"),
    ("[axes]\nspeeds_kmh = [45, 45]\n", "axes.speeds_kmh[1] = 45.0: listed twice"),
    ("[axes]\nspeeds_kmh = [400]\n", "axes.speeds_kmh[0] = 400: expected a number in (0, 300] km/h"),
    ("[axes]\nvariants = []\n", "axes.variants = []: expected at least one value"),
    ("[axes]\nvariants = ['pang2019.toml', 'mine.toml']\n",
     "axes.variants[1] = 'mine.toml': not a packaged configuration"),
    ("[sweep]\ncontroller = 'IV'\n", "sweep.controller = 'IV': expected one of 'I', 'II', 'III'"),
    ("[sweep]\ncontroller = 'II'\nmethod = 'ride'\n",
     "sweep.method = 'ride' with sweep.controller = 'II': expected controller 'I'"),
    ("[sweep]\nsolver = 3\n", "sweep.solver = 3: expected a string"),
])
def test_a_bad_sweep_spec_is_refused_in_one_line(tmp_path, text, message):
    with pytest.raises(ConfigError) as ei:
        load_sweep_spec(_write(tmp_path, text))
    msg = str(ei.value)
    assert message in msg and "\n" not in msg


def test_a_bad_spec_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys):
    spec = _write(tmp_path, "[axes]\nroad_classes = ['Q']\n")
    out = tmp_path / "out"
    assert main(["campaign", str(spec), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["suspension campaign: error: ConfigError: axes.road_classes[0] = 'Q': expected an ISO 8608 "
                   "class A-H"]
    assert not out.exists()
    assert main(["sweep", str(tmp_path / "missing.toml"), "--out", str(out)]) == 2
    assert "cannot read" in capsys.readouterr().err and not out.exists()
    assert main(["campaign", str(_write(tmp_path, "")), "--workers", "0", "--out", str(out)]) == 2
    assert "workers = 0: expected an integer in 1..256" in capsys.readouterr().err


def test_the_example_specs_ship_and_parse():
    assert example_specs() == ("campaign.toml", "sweep.toml")
    sweep = load_sweep_spec(example_spec("sweep.toml"))
    points = sweep_points(sweep)
    assert [p.speed_kmh for p in points] == [30.0, 45.0, 60.0, 90.0, 120.0]     # at least 5 speeds
    # the 45 km/h point is the packaged configuration itself (mass factors 0.9, 1.1 of 690 kg: 621, 759 kg)
    assert points[1].config.spec_hash() == load_config().spec_hash()
    assert {(p.config.design.tau_min_ms, p.config.design.tau_max_ms) for p in points} == {(5.0, 10.0)}
    camp = load_campaign_spec(example_spec("campaign.toml"))
    assert camp.gain == "shipped" and camp.duration_s == 20.0
    assert camp.n_cases == 6 * 2 * 3 * 3 * 2 * 3
    assert dict(camp.faults)["mixed"].startswith("loss:0.02,crc:0.01")     # a `suspension faults` case by name


def test_the_sweep_grid_replaces_the_configuration(tmp_path):
    shutil.copy(ROOT / "suspension_core" / "configs" / "van_light.toml", tmp_path / "my_van.toml")
    spec = parse_sweep_spec({"sweep": {"controller": "II"},
                             "axes": {"variants": ["pang2019.toml", "my_van.toml"], "speeds_kmh": [30, 90],
                                      "delay_bounds_ms": [[0, 10], [5, 20]], "mass_factors": [[0.8, 1.25]]}}, tmp_path)
    points = sweep_points(spec)
    assert len(points) == 2 * 2 * 2
    assert spec.method == "paper"       # Controller II's default
    p = points[-1]
    assert p.variant == "my_van.toml" and p.speed_kmh == 90.0
    assert (p.config.design.tau_min_ms, p.config.design.tau_max_ms) == (5.0, 20.0)
    assert p.config.design.ms_min == pytest.approx(0.8 * p.config.vehicle.ms)
    assert p.config.design.ms_max == pytest.approx(1.25 * p.config.vehicle.ms)
    assert len({task_digest("sweep-design", q.describe()) for q in points}) == len(points)


def test_campaign_tasks_expand_the_axes_and_name_what_is_certified(tmp_path):
    shutil.copy(GAIN, tmp_path / "gain.json")
    spec = parse_campaign_spec({"campaign": {"gain": "gain.json", "duration_s": 2.0},
                                "axes": {"seeds": [3, 4], "speeds_kmh": [45, 60], "mass_factors": [1.0, 1.2],
                                         "delays": ["sine", "constant:15"], "faults": ["none", "crc:0.01"]}},
                               tmp_path)
    runs = campaign_tasks(spec, Path(spec.gain))
    controlled = [r for r in runs if r.controlled]
    passive = [r for r in runs if not r.controlled]
    assert len(controlled) == spec.n_cases == 2 * 2 * 2 * 2 * 2
    assert len(passive) == 2 * 2 * 2              # one per road, speed and mass, whatever the delay and faults
    # the design requirements are expected inside the certified ranges only (tau [5, 10] ms, mass +-10 %,
    # the design speed)
    expected = {(r.speed_kmh, r.mass_factor, r.delay) for r in controlled if r.design_expected}
    assert expected == {(45.0, 1.0, "sine")}
    digests = {task_digest("campaign-run", r.describe()) for r in runs}
    assert len(digests) == len(runs)
    other = tmp_path / "other.json"
    other.write_text(GAIN.read_text(encoding="utf-8") + "\n", encoding="utf-8")
    again = campaign_tasks(spec, other)            # another gain file: every controlled task is another task
    assert not digests & {task_digest("campaign-run", r.describe()) for r in again if r.controlled}


def test_the_result_store_ignores_a_damaged_record(tmp_path):
    store = ResultStore(tmp_path)
    d = "0" * 64
    store.put(d, "x", {"a": 1})
    assert store.get(d) == {"a": 1}
    store.path(d).write_text("{not json", encoding="utf-8")
    assert store.get(d) is None
    store.path(d).write_text('{"digest": "other", "row": {}}', encoding="utf-8")
    assert store.get(d) is None
    assert [p.name for p in tmp_path.iterdir()] == [f"{d}.json"]      # no temporary file left


def test_the_shipped_gain_is_designed_once_into_the_output_folder(tmp_path):
    from studies.campaign_dask import resolve_gain

    spec = parse_campaign_spec({}, tmp_path)
    assert spec.gain == "shipped"
    built = tmp_path / "out" / "build" / "pang2019_I-ride" / "gain.json"
    built.parent.mkdir(parents=True)
    shutil.copy(GAIN, built)          # the shipped design, as `suspension synth` writes it: reused, not solved again
    assert resolve_gain(spec, tmp_path / "out") == built
    assert built.read_bytes() == GAIN.read_bytes()
    other = parse_campaign_spec({"campaign": {"config": "sedan_heavy.toml", "gain": str(GAIN)}}, tmp_path)
    with pytest.raises(ArtifactError) as ei:    # the spec's gain file is checked against its configuration
        resolve_gain(other, tmp_path / "out")
    assert "\n" not in str(ei.value) and GAIN.name in str(ei.value)


def test_sweep_points_above_a_variant_speed_keep_the_bump_at_it():
    """A ride point above its variant's own speed is designed with the bump rows at that speed, as the speed
    schedule's grid points are (synthesis.schedule_design.ride_options_at); at or below it, the plain design."""
    from pathlib import Path

    from synthesis.schedule_design import ride_options_at

    spec = parse_sweep_spec({"axes": {"speeds_kmh": [30.0, 45.0, 90.0]}}, Path("."))
    points = sweep_points(spec)
    assert [(p.speed_kmh, p.nominal_speed_kmh) for p in points] == [(30.0, 45.0), (45.0, 45.0), (90.0, 45.0)]
    assert [ride_options_at(p.method, p.speed_kmh, p.nominal_speed_kmh) for p in points[:2]] == [None, None]
    assert ride_options_at(points[2].method, 90.0, 45.0).bump_speed_kmh == 45.0
    assert len({p.describe()["nominal_speed_kmh"] for p in points}) == 1


SCHEDULE_DIR = ROOT / "tests" / "data" / "schedule_pang2019_I-ride"


def test_campaign_tasks_of_a_speed_schedule_expect_the_design_over_its_speed_range(tmp_path):
    """A schedule.json as the campaign's controller: its files travel in the task (no shared disk needed), the design
    check is expected at every speed of the schedule's checked range (and certified delay and mass), not beyond."""
    shutil.copytree(SCHEDULE_DIR, tmp_path / "sched")
    spec = parse_campaign_spec({"campaign": {"gain": "sched/schedule.json", "duration_s": 2.0},
                                "axes": {"speeds_kmh": [30, 100, 150], "mass_factors": [1.0, 1.2]}}, tmp_path)
    runs = campaign_tasks(spec, Path(spec.gain))
    controlled = [r for r in runs if r.controlled]
    assert {n for n, _ in controlled[0].controller_files} == {"schedule.json", "schedule_fixedpoint.json"} | {
        f"{p.name}/gain.json" for p in SCHEDULE_DIR.iterdir() if p.is_dir()}
    assert controlled[0].controller_files[0][0] == "schedule.json"
    # a worker loads the fixed-point table that travels with the schedule (checked against it), not a derived one
    for name, text in controlled[0].controller_files:
        (tmp_path / "worker" / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / "worker" / name).write_text(text, encoding="utf-8")
    loaded = load_scheduled_design(tmp_path / "worker" / "schedule.json", spec.config)
    assert loaded.export is not None and loaded.export.path.name == "schedule_fixedpoint.json"
    assert {(r.speed_kmh, r.mass_factor) for r in controlled if r.design_expected} == {(30.0, 1.0), (100.0, 1.0)}
    digests = {task_digest("campaign-run", r.describe()) for r in controlled}
    grid = tmp_path / "sched" / "pang2019-v081.4_I-ride" / "gain.json"
    grid.write_text(grid.read_text(encoding="utf-8") + "\n", encoding="utf-8")     # one grid gain changed
    again = campaign_tasks(spec, Path(spec.gain))
    assert not digests & {task_digest("campaign-run", r.describe()) for r in again if r.controlled}
