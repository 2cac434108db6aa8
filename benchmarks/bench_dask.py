"""Campaign throughput on Dask: compiled HIL runs per second with 1 and 2 workers, and a campaign of >= 1000 runs.

    python benchmarks/bench_dask.py [--batch 120] [--duration 20] [--repeat 1]   # the scaling: 1 worker, then 2
    python benchmarks/bench_dask.py --runs 1000 --duration 20 [--workers 2]  # the large campaign

What is measured (:func:`studies.campaign_dask.run_mc_campaign` on an embedded
:class:`distributed.LocalCluster` bound to 127.0.0.1, one thread per worker process; Controller I, the shipped
ride design ``tests/data/gain_pang2019_I-ride.json``; every task one :func:`hil.fastlock.run_compiled` lockstep
run with no CAN log, its checks (:func:`studies.campaign.evaluate`) and its row; the results stored under a
temporary folder with ``force=True``, so that nothing is reused):

* ``scaling``: the same batch of ``--batch`` runs (ISO 8608 class B, seeds 1..N, tau(t) = the paper's sine, no
  fault, no passive runs) on a cluster of 1 worker and on one of 2, in this one process; each cluster is warmed
  first (one run per worker outside the timing: the imports and the C libraries' load).  ``runs_per_s`` =
  runs / the batch's wall time (submission to the last row gathered); ``ratio`` = 2 workers over 1 (target
  >= 1.7 on this 2-core machine); with ``--repeat R`` the two are alternated R times and ``ratio`` is the
  median of the rounds' ratios (each round is in ``rounds``).
* ``campaign``: ``--runs`` controlled runs (seeds x classes B, C x delays sine, random:5:10 x faults none,
  loss-1; rounded up to a multiple of 8) plus their passive reference runs, on ``--workers`` workers (default 2),
  warmed first: tasks, wall time, runs/s, how many cases met every requirement, the failures counted by reason
  (:func:`studies.campaign_dask.failure_counts`) and by road class, and three of them in words.

The machine is shared with other sessions: ``load_average`` (1, 5, 15 min, before and after each part) says how
busy it was; the figures vary run to run.  Results go under the keys ``scaling`` and ``campaign`` of
``benchmarks/results/dask.json`` (the other key is kept).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from studies.campaign_dask import failure_counts, parse_campaign_spec, run_mc_campaign  # noqa: E402
from studies.dask_batch import open_client  # noqa: E402

log = logging.getLogger("bench_dask")
RESULTS = ROOT / "benchmarks" / "results" / "dask.json"
GAIN = ROOT / "tests" / "data" / "gain_pang2019_I-ride.json"


def _spec(folder: Path, duration: float, **axes):
    return parse_campaign_spec({"campaign": {"gain": str(GAIN), "duration_s": duration, "passive": axes.pop(
        "passive", False)}, "axes": axes}, folder)


def _timed(spec, scheduler: str, out: Path) -> dict:
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    res = run_mc_campaign(spec, GAIN, out, scheduler=scheduler, force=True)
    wall = time.perf_counter() - t0
    b = res.batch
    return {"tasks": b.ran, "controlled_runs": len(res.rows), "wall_s": round(b.wall_s, 3),
            "call_wall_s": round(wall, 3), "runs_per_s": round(b.ran / b.wall_s, 3), "workers": b.workers,
            "failed_tasks": b.failed, "cases_ok": sum(1 for r in res.rows if r.get("ok") and not r.get("error")),
            "mean_task_wall_s": round(sum(r["wall_s"] for r in b.rows.values()) / max(1, b.ran), 4),
            "failures_by_reason": failure_counts(res.rows),
            "failed_cases_by_road_class": {c: sum(1 for r in res.failures if r["road_class"] == c)
                                           for c in sorted({r["road_class"] for r in res.rows})},
            "failure_examples": [f"{r['case']}: {r.get('error') or r.get('why')}" for r in res.failures[:3]],
            "load_average_before": [round(x, 2) for x in load0],
            "load_average_after": [round(x, 2) for x in os.getloadavg()]}


def _on_cluster(n: int, spec, tmp: Path, duration: float) -> dict:
    with open_client(n_workers=n) as client:
        address = str(client.scheduler.address)
        warm = _spec(tmp, duration, seeds=list(range(10_001, 10_001 + 2 * n)))
        run_mc_campaign(warm, GAIN, tmp / f"warm-{n}", scheduler=address, force=True)
        log.info("  %d worker(s): warmed; timing %d runs", n, spec.n_cases)
        return _timed(spec, address, tmp / f"batch-{n}")


def scaling(batch: int, duration: float, tmp: Path, repeat: int = 1) -> dict:
    spec = _spec(tmp, duration, seeds=batch)
    rounds = []
    for i in range(repeat):      # 1 worker, then 2, alternated: a change of the machine's load hits both
        one = _on_cluster(1, spec, tmp / f"r{i}", duration)
        log.info("  1 worker: %.2f runs/s (%.1f s)", one["runs_per_s"], one["wall_s"])
        two = _on_cluster(2, spec, tmp / f"r{i}", duration)
        log.info("  2 workers: %.2f runs/s (%.1f s)", two["runs_per_s"], two["wall_s"])
        rounds.append({"workers_1": one, "workers_2": two, "ratio": round(two["runs_per_s"] / one["runs_per_s"], 3)})
        log.info("  ratio %.2f (target >= 1.7)", rounds[-1]["ratio"])
    ratios = sorted(r["ratio"] for r in rounds)
    ratio = ratios[len(ratios) // 2] if len(ratios) % 2 else 0.5 * (ratios[len(ratios) // 2 - 1] +
                                                                     ratios[len(ratios) // 2])
    return {"runs": batch, "duration_s": duration, "rounds": rounds, "ratio": round(ratio, 3),
            "ratio_is": "median over the rounds", "target_ratio": 1.7, "target_met": ratio >= 1.7}


def campaign(runs: int, duration: float, workers: int, tmp: Path) -> dict:
    seeds = math.ceil(runs / 8)
    spec = _spec(tmp, duration, seeds=seeds, road_classes=["B", "C"], delays=["sine", "random:5:10"],
                 faults=["none", "loss-1"], passive=True)
    log.info("campaign: %d controlled runs of %g s (+ %d passive) on %d workers", spec.n_cases, duration, 2 * seeds,
             workers)
    out = _on_cluster(workers, spec, tmp, duration)
    log.info("  %d tasks in %.1f s: %.2f runs/s; %d of %d cases met every requirement", out["tasks"], out["wall_s"],
             out["runs_per_s"], out["cases_ok"], out["controlled_runs"])
    return {"requested_runs": runs, "duration_s": duration, "axes": {"seeds": seeds, "road_classes": ["B", "C"],
            "delays": ["sine", "random:5:10"], "faults": ["none", "loss-1"], "passive": True}, **out}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=120, help="runs of the 1-vs-2-worker batch (default: %(default)s)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="rounds of 1 worker then 2, alternated; the ratio is their median (default: %(default)s)")
    ap.add_argument("--runs", type=int, help="run the large campaign of at least this many runs instead")
    ap.add_argument("--duration", type=float, default=20.0, help="simulated time per run, s (default: %(default)s)")
    ap.add_argument("--workers", type=int, default=2, help="workers of the large campaign (default: %(default)s)")
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    import dask.distributed  # noqa: F401  (distributed sets its loggers' levels when imported: quieten them after)

    for name in ("distributed", "tornado"):
        logging.getLogger(name).setLevel(logging.WARNING)
    tmp = Path(tempfile.mkdtemp(prefix="bench-dask-"))
    try:
        shutil.copy(GAIN, tmp / "gain.json")
        old = json.loads(a.out.read_text(encoding="utf-8")) if a.out.is_file() else {}
        old["machine"] = {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version()}
        if a.runs:
            old["campaign"] = campaign(a.runs, a.duration, a.workers, tmp)
        else:
            log.info("scaling: %d runs of %g s with 1 worker, then 2", a.batch, a.duration)
            old["scaling"] = scaling(a.batch, a.duration, tmp, max(1, a.repeat))
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(old, indent=2, sort_keys=True) + "\n", encoding="utf-8")
        log.info("wrote %s", a.out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
