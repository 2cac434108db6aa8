"""Campaigns on Dask (issue 17): on a loopback scheduler with two worker processes started here, reached by its
address exactly as ``--scheduler`` does; memoised by spec hash (a re-run runs nothing, a new axis value runs only
its own tasks); a worker process killed mid-run loses no result (the rows equal a clean run's); the embedded
cluster binds 127.0.0.1 with one BLAS thread per worker; ``suspension campaign`` end to end with a tiny spec.
Runs of 2 s of simulated time."""

from __future__ import annotations

import os
import shutil
import signal
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from studies.campaign_dask import CAMPAIGN_COLUMNS, parse_campaign_spec, run_mc_campaign
from studies.dask_batch import BLAS_ENV, ResultStore, open_client
from suspension.cli import main

ROOT = Path(__file__).resolve().parent.parent
GAIN = ROOT / "tests" / "data" / "gain_pang2019_I-ride.json"
#: what differs between two runs of the same task: where and how fast it ran, and whether it was stored already
RUN_FIELDS = ("wall_s", "worker", "reused")


@pytest.fixture(scope="module")
def scheduler():
    """A scheduler and two worker processes (nannies) on 127.0.0.1; its address is what ``--scheduler`` takes."""
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None,
                      scheduler_kwargs={"dashboard_address": "127.0.0.1:0"}, env=dict(BLAS_ENV)) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        yield cluster.scheduler_address


@pytest.fixture()
def gain(tmp_path) -> Path:
    p = tmp_path / "gain.json"
    shutil.copy(GAIN, p)
    return p


def _spec(tmp_path: Path, **axes):
    return parse_campaign_spec({"campaign": {"gain": "gain.json", "duration_s": 2.0}, "axes": axes}, tmp_path)


def _comparable(rows):
    return [{k: v for k, v in r.items() if k not in RUN_FIELDS} for r in rows]


def test_a_rerun_runs_only_what_changed(scheduler, tmp_path, gain):
    out = tmp_path / "out"
    spec = _spec(tmp_path, seeds=2, faults=["none"])
    first = run_mc_campaign(spec, gain, out, scheduler=scheduler)
    assert (first.batch.ran, first.batch.reused) == (4, 0)          # 2 controlled runs + their 2 passive runs
    assert first.batch.scheduler == scheduler and first.batch.workers == 2
    assert len(list((out / "results").glob("*.json"))) == 4
    assert all(r["ok"] and not r["error"] for r in first.rows)
    assert all(0 < r["ratio_d2zc"] < 1 for r in first.rows)         # the controller beats the passive car

    again = run_mc_campaign(spec, gain, out, scheduler=scheduler)
    assert (again.batch.ran, again.batch.reused, again.batch.scheduler) == (0, 4, "")   # no cluster even reached
    assert _comparable(again.rows) == _comparable(first.rows)

    more_seeds = run_mc_campaign(_spec(tmp_path, seeds=3, faults=["none"]), gain, out, scheduler=scheduler)
    assert (more_seeds.batch.ran, more_seeds.batch.reused) == (2, 4)   # seed 3: its run and its passive run
    new_delay = run_mc_campaign(_spec(tmp_path, seeds=2, faults=["none"], delays=["sine", "constant:7.5"]), gain,
                                out, scheduler=scheduler)
    assert (new_delay.batch.ran, new_delay.batch.reused) == (2, 4)     # the passive runs do not depend on the delay
    assert [r["delay"] for r in new_delay.rows] == ["sine", "constant:7.5"] * 2

    forced = run_mc_campaign(spec, gain, out, scheduler=scheduler, force=True)
    assert (forced.batch.ran, forced.batch.reused) == (4, 0)
    assert _comparable(forced.rows) == _comparable(first.rows)        # deterministic: the same rows again


def test_a_worker_killed_mid_run_loses_no_result(scheduler, tmp_path, gain):
    from dask.distributed import Client

    spec = _spec(tmp_path, seeds=8, faults=["none", "loss-1"])        # 16 runs + 8 passive runs
    clean = run_mc_campaign(spec, gain, tmp_path / "clean", scheduler=scheduler)
    assert clean.batch.ran == 24 and not clean.batch.failed

    killed: dict[str, object] = {}
    with Client(scheduler) as monitor:
        def executing(dask_worker):
            return [str(ts.key) for ts in dask_worker.state.executing]

        def kill_when_busy(done: int, total: int, what: str) -> None:
            if killed or done < 3:
                return
            deadline = time.monotonic() + 20.0
            while time.monotonic() < deadline:
                busy = {a: keys for a, keys in monitor.run(executing).items() if keys}
                if busy:
                    addr, keys = sorted(busy.items())[0]
                    pid = monitor.run(os.getpid, workers=[addr])[addr]
                    os.kill(pid, signal.SIGKILL)
                    killed.update(addr=addr, pid=pid, keys=keys, done=done)
                    return
                time.sleep(0.002)

        res = run_mc_campaign(spec, gain, tmp_path / "killed", scheduler=scheduler, on_progress=kill_when_busy)
    assert killed, "no worker was seen executing a task"
    assert 3 <= killed["done"] < 24                                  # killed mid-run, with tasks left
    assert res.batch.ran == 24 and not res.batch.failed
    assert len(res.rows) == 16 and len(list((tmp_path / "killed" / "results").glob("*.json"))) == 24
    assert _comparable(res.rows) == _comparable(clean.rows)
    # the task the killed process was running was run again by another process, and its result stored
    store = ResultStore(tmp_path / "killed" / "results")
    for key in killed["keys"]:
        (path,) = (tmp_path / "killed" / "results").glob(f"{key.rsplit('-', 1)[-1]}*.json")
        row = store.get(path.stem)
        assert row is not None and not row["error"]
        assert not row["worker"].endswith(f":{killed['pid']}")


def test_the_embedded_cluster_is_loopback_with_one_blas_thread_per_worker():
    with open_client(n_workers=1) as client:
        workers = client.scheduler_info(n_workers=-1)["workers"]
        assert client.scheduler.address.startswith("tcp://127.0.0.1:")
        assert len(workers) == 1 and all(a.startswith("tcp://127.0.0.1:") for a in workers)
        env = client.run(lambda: {k: os.environ.get(k) for k in BLAS_ENV})
        assert list(env.values()) == [BLAS_ENV]


def test_suspension_campaign_end_to_end(tmp_path, gain, capsys):
    spec = tmp_path / "tiny.toml"
    spec.write_text('[campaign]\ngain = "gain.json"\nduration_s = 2.0\n\n'
                    '[axes]\nseeds = [5]\nroad_classes = ["B", "E", "H"]\nfaults = ["none", "crc:0.05"]\n',
                    encoding="utf-8")
    out = tmp_path / "out"
    assert main(["campaign", str(spec), "--workers", "2", "--out", str(out)]) == 4     # class E and H fail
    printed = capsys.readouterr().out
    assert "campaign: 6 runs (9 tasks run now, 0 reused" in printed
    table = pq.read_table(out / "campaign.parquet")
    assert table.column_names == [c for c, _ in CAMPAIGN_COLUMNS] and table.num_rows == 6
    rows = {r["case"]: r for r in table.to_pylist()}
    b = rows["B-s5-45kmh-m1-sine-crc:0.05"]
    assert b["ok"] and b["check_counted"] == "pass" and b["ratio_d2zc"] < 1 and b["error"] == ""
    e = rows["E-s5-45kmh-m1-sine-none"]                # too rough a road for the design requirements
    assert not e["ok"] and e["failed_checks"] == "design" and "tyre-load ratio" in e["why"]
    h = rows["H-s5-45kmh-m1-sine-none"]                # a road velocity the sensor frame cannot carry
    assert not h["ok"] and h["error"].startswith("SignalRangeError: PlantSensors.RoadVelF")
    csv_lines = (out / "campaign.csv").read_text(encoding="utf-8").splitlines()
    assert len(csv_lines) == 7 and csv_lines[0].startswith('"case","road_class","seed"')
    summary = (out / "summary.md").read_text(encoding="utf-8")
    assert "Failures: 4:" in summary and "SignalRangeError" in summary
    for f in ("distributions.png", "worst.png", "failures.png"):
        assert (out / "plots" / f).read_bytes()[:4] == b"\x89PNG"
    assert main(["campaign", str(spec), "--out", str(out)]) == 4
    assert "(0 tasks run now, 9 reused" in capsys.readouterr().out


def test_a_campaign_over_speeds_runs_the_speed_schedule(scheduler, tmp_path):
    """The shipped speed schedule as the campaign's controller, on the loopback cluster: each case is the compiled
    engine's run of the schedule at its speed (the same RMS as a run of that scenario here), every requirement met
    on class B at 30 and 110 km/h, the design check expected there."""
    from hil.fastlock import run_compiled
    from hil.scenario import Scenario, parse_delay

    shutil.copytree(ROOT / "tests" / "data" / "schedule_pang2019_I-ride", tmp_path / "sched")
    spec = parse_campaign_spec({"campaign": {"gain": "sched/schedule.json", "duration_s": 2.0},
                                "axes": {"seeds": [2], "speeds_kmh": [30.0, 110.0]}}, tmp_path)
    out = run_mc_campaign(spec, Path(spec.gain), tmp_path / "out", scheduler=scheduler)
    assert [r["speed_kmh"] for r in out.rows] == [30.0, 110.0]
    for r in out.rows:
        assert r["error"] == "" and r["ok"] and r["design_expected"] and r["check_design"] == "pass", r
        assert 0 < r["ratio_d2zc"] < 1
        sc = Scenario(controller=tmp_path / "sched" / "schedule.json", road="random", road_class="B", seed=2,
                      speed=r["speed_kmh"] / 3.6, delay=parse_delay("sine", seed=2), duration=2.0, label="I")
        here = run_compiled(sc, config=spec.config, runs_dir=tmp_path / "here", can_log="none")
        assert here.metrics["ride"]["rms_d2zc"] == r["rms_d2zc"]
