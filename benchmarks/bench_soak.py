"""The soak's speed and memory: the compiled lockstep engine (hil.fastlock) over the full soak, and the Python
engine's figure for its first minute.

    python benchmarks/bench_soak.py [--minutes 10] [--python-seconds 60] [--quick] [--keep-runs]

What is measured (``studies.campaign.run_soak``: Controller I, ISO 8608 class B random road, seed 1, the
soak's fault plan :func:`studies.campaign.soak_plan` -- loss, CRC, repeats, command loss, and every
20 s a burst, a silence, a saturating babble, every 40 s a restart):

* ``compiled``: the ``--minutes`` soak with ``engine="compiled"``:

  - ``loop_wall_s`` / ``loop_real_time_factor``: the C step loop alone (``timing.loop_s``: every
    step's plant, frames, faults, firmware tick, CAN-log lines into the buffer);
  - ``run_wall_s`` / ``run_real_time_factor``: the whole :func:`hil.fastlock.run_compiled` call --
    set-up (world, fault fates, delay arrays, library load), the loop in chunks of 10 s with the
    CAN log written out after each, and the outputs (``signals.csv``, ``can.asc``,
    ``metrics.json``);
  - ``evaluate_s``: the soak's checks afterwards (:func:`studies.campaign.evaluate`, which reads
    ``signals.csv`` back with ``numpy.loadtxt``);
  - ``rss_mb`` and ``us_per_step``: the samples every 10 s of simulated time (RSS from
    ``/proc/self/statm``; us/step the wall time of the chunk, CAN-log writing included, over its
    steps), with ``rss_growth_mb`` (last sample minus the second, as ``SoakResult``), min/max/mean
    and the last/first ratio of the us/step samples;
  - every check of the soak (``checks``) and the injected fault counts;
* ``python_first``: the first ``--python-seconds`` of the same soak (the same plan restricted to
  them: :func:`~studies.campaign.soak_plan` of the shorter duration places the same windows) with
  ``engine="nodes"`` (:func:`hil.runner.run_scenario`, Python plant and replica over python-can's
  virtual bus), and the compiled engine over the same span in the same process; ``ratio``: Python
  us/step over compiled (loop and whole run).

Wall-clock timings on a shared machine: ``meta.load_average`` says how busy it was.  The run folders
go to a temporary directory (removed unless ``--keep-runs``).  Results go under the key
``"compiled"`` of ``benchmarks/results/soak.json`` (the other keys -- the Python engine's full soak
of an earlier session -- are kept).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from studies.campaign import SoakResult, run_soak  # noqa: E402
from suspension_core.config import load_config  # noqa: E402

log = logging.getLogger("bench_soak")

RESULTS = ROOT / "benchmarks" / "results" / "soak.json"
GAIN = ROOT / "tests" / "data" / "gain_pang2019_I.json"


def _stats(s: SoakResult) -> dict:
    us = [v for _t, v in s.us_per_step]
    return dict(min=min(us), max=max(us), mean=statistics.fmean(us), median=statistics.median(us),
                max_over_min=max(us) / min(us), last_over_first=s.speed_ratio_last_first) if us else {}


def soak(cfg, engine: str, duration: float, runs: Path, timings: dict) -> tuple[SoakResult, dict]:
    """One soak; ``timings`` gets the run's own wall split (run vs evaluate)."""
    from studies import campaign

    spent: dict[str, float] = {}
    real_evaluate = campaign.evaluate

    def timed_evaluate(*a, **k):
        t0 = time.perf_counter()
        try:
            return real_evaluate(*a, **k)
        finally:
            spent["evaluate_s"] = time.perf_counter() - t0

    campaign.evaluate = timed_evaluate
    try:
        t0 = time.perf_counter()
        s = run_soak(cfg, GAIN, duration=duration, runs_dir=runs, engine=engine,
                     on_sample=lambda t, r, us: log.info("  %s %6.0f s: RSS %.1f MiB, %.2f us/step", engine, t, r, us))
        total = time.perf_counter() - t0
    finally:
        campaign.evaluate = real_evaluate
    metrics = json.loads((runs / s.run_id / "metrics.json").read_text())
    run_wall = total - spent["evaluate_s"]
    info = dict(engine=engine, simulated_s=s.simulated_s, run_wall_s=run_wall,
                run_real_time_factor=s.simulated_s / run_wall, evaluate_s=spent["evaluate_s"],
                soak_wall_s=total, soak_real_time_factor=s.simulated_s / total)
    if s.loop_wall_s:
        info.update(loop_wall_s=s.loop_wall_s, loop_real_time_factor=s.simulated_s / s.loop_wall_s,
                    loop_us_per_step=1e6 * s.loop_wall_s / (s.simulated_s * 1000.0),
                    firmware_tick_us_per_step=metrics["timing"]["firmware_node_us_per_step"],
                    plant_side_us_per_step=metrics["timing"]["plant_node_us_per_step"])
    info.update(us_per_step_run=1e6 * run_wall / (s.simulated_s * 1000.0), rss_mb=s.rss_mb, us_per_step=s.us_per_step,
                rss_growth_mb=s.rss_growth_mb, us_per_step_stats=_stats(s),
                checks=[dict(name=c.name, ok=c.ok, detail=c.detail) for c in s.case.checks], ok=s.case.ok,
                injected=s.case.figures.get("injected"), run_id=s.run_id,
                files_mb={p.name: p.stat().st_size / 2**20 for p in (runs / s.run_id).iterdir()})
    timings.update(info)
    return s, info


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="the compiled soak, minutes (default: %(default)s)")
    ap.add_argument("--python-seconds", type=float, default=60.0,
                    help="the Python engine's span, s (default: %(default)s)")
    ap.add_argument("--quick", action="store_true", help="1 minute compiled, 10 s Python (a smoke run)")
    ap.add_argument("--keep-runs", action="store_true", help="keep the run folders (printed)")
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    minutes, py_s = (1.0, 10.0) if a.quick else (a.minutes, a.python_seconds)
    cfg = load_config()
    runs = Path(tempfile.mkdtemp(prefix="bench-soak-"))
    try:
        load0 = os.getloadavg()
        # warm the build cache (firmware and engine libraries) outside the timings
        run_soak(cfg, GAIN, duration=10.0, runs_dir=runs / "warm", engine="compiled")
        log.info("compiled soak: %g min", minutes)
        full, info = soak(cfg, "compiled", 60.0 * minutes, runs / "compiled", {})
        log.info("  loop %.2f s (%.0fx real time), run %.2f s (%.0fx), evaluate %.2f s; RSS growth %+.2f MiB; "
                 "us/step %.2f .. %.2f; checks %s", info["loop_wall_s"], info["loop_real_time_factor"],
                 info["run_wall_s"], info["run_real_time_factor"], info["evaluate_s"], info["rss_growth_mb"],
                 info["us_per_step_stats"]["min"], info["us_per_step_stats"]["max"], "ok" if info["ok"] else "FAILED")
        log.info("python engine: the first %g s, and the compiled engine over the same span", py_s)
        _py, py = soak(cfg, "nodes", py_s, runs / "python", {})
        _c, c60 = soak(cfg, "compiled", py_s, runs / "compiled-short", {})
        ratio = dict(loop=py["us_per_step_run"] / c60["loop_us_per_step"],
                     run=py["us_per_step_run"] / c60["us_per_step_run"],
                     soak_with_checks=py["soak_wall_s"] / c60["soak_wall_s"])
        log.info("  python %.1f us/step (%.1fx real time); compiled %.2f us/step loop, %.2f us/step run; "
                 "ratio %.0fx (loop), %.0fx (run)", py["us_per_step_run"], py["run_real_time_factor"],
                 c60["loop_us_per_step"], c60["us_per_step_run"], ratio["loop"], ratio["run"])
        meta = dict(python=platform.python_version(), numpy=np.__version__, machine=platform.machine(),
                    cpus=os.cpu_count(), load_average_start=load0, load_average_end=os.getloadavg(),
                    quick=a.quick, date=time.strftime("%Y-%m-%d %H:%M:%S %Z"),
                    command="python benchmarks/bench_soak.py" + (" --quick" if a.quick else ""))
        rec = dict(meta=meta, soak=info, python_first=dict(python=py, compiled=c60, ratio=ratio))
        old = json.loads(a.out.read_text()) if a.out.is_file() else {}
        old["compiled"] = rec
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(old, indent=2, sort_keys=True) + "\n")
        log.info("written %s (key 'compiled')", a.out)
        return 0 if full.case.ok else 4
    finally:
        if a.keep_runs:
            log.info("run folders kept in %s", runs)
        else:
            shutil.rmtree(runs, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main())
