"""Speed of the plant emulator: the Python one (hil.plant.PlantEmulator) against its compiled core
(hil.cplant.CPlantEmulator).

    python benchmarks/bench_plant.py [--duration 20] [--repeat 3] [--quick]

Rows (microseconds per simulated 1 kHz step):

* ``python`` and ``c``: ``sample()`` + ``command(k, u)`` + ``advance()`` of a ``--duration`` s ISO 8608
  class B random road (seed 1, the runner's road: ``RandomRoad.generate`` over ``duration + 1`` s),
  the default sine delay (7.5 + 2.5 sin(t/25) ms), umax 1500 N, the commands a fixed sequence
  (a sum of sines reaching +-2100 N, so a part of them saturate); ``best_us_per_step`` is the best of
  ``--repeat`` whole loops timed as one, ``median_us_per_step`` their median.  ``split_us_per_step``:
  one more loop with each call timed by ``time.perf_counter`` (~0.05 us per reading included) --
  where the time goes.
* ``c_fused``: the same with ``sample()`` + ``command_advance(k, u)`` (one call into the core per step
  less).
* ``speedup``: ``python`` best over ``c`` best (and over ``c_fused`` best).
* ``max_relative_state_difference``: the largest ``|x_c - x_py|`` over the run, relative to each
  state's largest ``|x_py|`` (the two emulators agree to rounding).
* ``calibration_us``: ``sum(range(1000))`` on this interpreter, to compare runs made under
  different machine loads (the machine is shared: the timings are wall-clock).

The Python emulator's set-up (the eigen-decomposition, the road's knot table) and the core's (the
same, plus loading the shared library, built once into the user's cache) are not timed.  Results go
to ``benchmarks/results/plant.json``.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import platform
import statistics
import sys
import time
import timeit
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hil.cplant import CPlantEmulator  # noqa: E402
from hil.plant import DelaySchedule, PlantEmulator  # noqa: E402
from suspension_core.config import load_config  # noqa: E402
from vehicle.road import RandomRoad  # noqa: E402

log = logging.getLogger("bench_plant")

RESULTS = ROOT / "benchmarks" / "results" / "plant.json"
TS = 1e-3
UMAX = 1500.0


def calibration_us() -> float:
    """``sum(range(1000))`` in microseconds (best of 5): the machine's speed right now."""
    return min(timeit.repeat("sum(range(1000))", number=5000, repeat=5)) / 5000 * 1e6


def commands(n: int) -> list[tuple[float, float]]:
    """The fixed command sequence (N): sums of sines, about a tenth of them beyond +-1500 N."""
    return [(900.0 * math.sin(0.05 * k) + 500.0 * math.sin(0.7 * k) + 700.0 * math.sin(0.013 * k),
             -700.0 * math.cos(0.031 * k) + 900.0 * math.sin(0.9 * k) + 400.0 * math.cos(0.0021 * k))
            for k in range(n)]


def _loop(plant, cmds: list[tuple[float, float]], fused: bool) -> float:
    """Seconds for ``len(cmds)`` steps."""
    sample, command, advance = plant.sample, plant.command, plant.advance
    t0 = time.perf_counter()
    if fused:
        command_advance = plant.command_advance
        for k, u in enumerate(cmds):
            sample()
            command_advance(k, u)
    else:
        for k, u in enumerate(cmds):
            sample()
            command(k, u)
            advance()
    return time.perf_counter() - t0


def _split(plant, cmds: list[tuple[float, float]]) -> dict[str, float]:
    pc = time.perf_counter
    acc = [0.0, 0.0, 0.0]
    for k, u in enumerate(cmds):
        a = pc()
        plant.sample()
        b = pc()
        plant.command(k, u)
        c = pc()
        plant.advance()
        d = pc()
        acc[0] += b - a
        acc[1] += c - b
        acc[2] += d - c
    n = len(cmds)
    return dict(sample=1e6 * acc[0] / n, command=1e6 * acc[1] / n, advance=1e6 * acc[2] / n)


def bench(make, cmds: list[tuple[float, float]], repeat: int, fused: bool = False, split: bool = True) -> dict:
    n = len(cmds)
    runs = [1e6 * _loop(make(), cmds, fused) / n for _ in range(repeat)]
    out = dict(steps=n, repeat=repeat, best_us_per_step=min(runs), median_us_per_step=statistics.median(runs),
               runs_us_per_step=runs)
    if split:
        out["split_us_per_step"] = _split(make(), cmds)
    return out


def max_difference(road, delay, cmds: list[tuple[float, float]]) -> float:
    v = load_config().vehicle
    py, c = PlantEmulator(v, road, delay, TS, UMAX), CPlantEmulator(v, road, delay, TS, UMAX)
    xp, xc = [], []
    for k, u in enumerate(cmds):
        py.sample(), c.sample()
        py.command(k, u), c.command(k, u)
        py.advance(), c.advance()
        xp.append(py.x), xc.append(c.x)
    xp, xc = np.array(xp), np.array(xc)
    return float(np.max(np.abs(xc - xp) / np.abs(xp).max(axis=0)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds per run (default: %(default)s)")
    ap.add_argument("--repeat", type=int, default=3, help="runs; the best is reported (default: %(default)s)")
    ap.add_argument("--quick", action="store_true", help="a 2 s run, once (a smoke run)")
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    duration, repeat = (2.0, 1) if a.quick else (a.duration, a.repeat)

    cfg = load_config()
    v = cfg.vehicle
    road = RandomRoad.generate("B", speed=v.speed, duration=duration + 1.0, seed=1)
    delay = DelaySchedule()
    n = round(duration / TS)
    cmds = commands(n)
    saturated = float(np.mean(np.abs(np.array(cmds)) > UMAX))
    CPlantEmulator(v, road, delay, TS, UMAX)    # build/load the library outside the timings

    cal0 = calibration_us()
    log.info("plant emulator: %g s class B random road, sine delay, %d steps, best of %d", duration, n, repeat)
    py = bench(lambda: PlantEmulator(v, road, delay, TS, UMAX), cmds, repeat)
    log.info("  python: %.2f us/step (split %s)", py["best_us_per_step"],
             ", ".join(f"{k} {x:.2f}" for k, x in py["split_us_per_step"].items()))
    c = bench(lambda: CPlantEmulator(v, road, delay, TS, UMAX), cmds, repeat)
    log.info("  c:      %.2f us/step (split %s)", c["best_us_per_step"],
             ", ".join(f"{k} {x:.2f}" for k, x in c["split_us_per_step"].items()))
    cf = bench(lambda: CPlantEmulator(v, road, delay, TS, UMAX), cmds, repeat, fused=True, split=False)
    log.info("  c, sample + command_advance: %.2f us/step", cf["best_us_per_step"])
    diff = max_difference(road, delay, cmds)
    cal = min(cal0, calibration_us())
    speedup = dict(c=py["best_us_per_step"] / c["best_us_per_step"],
                   c_fused=py["best_us_per_step"] / cf["best_us_per_step"])
    log.info("speed-up %.1fx (fused %.1fx); max relative state difference %.2g; calibration %.2f us; load %s",
             speedup["c"], speedup["c_fused"], diff, cal, ", ".join(f"{x:.2f}" for x in os.getloadavg()))
    meta = dict(python=platform.python_version(), numpy=np.__version__, machine=platform.machine(),
                cpus=os.cpu_count(), load_average=os.getloadavg(), calibration_us=cal, quick=a.quick)
    scenario = dict(road="random", road_class="B", seed=1, delay="sine", duration_s=duration, Ts=TS, umax=UMAX,
                    commands="fixed sum of sines", commands_saturated_fraction=saturated)
    out = dict(meta=meta, scenario=scenario, python=py, c=c, c_fused=cf, speedup=speedup,
               max_relative_state_difference=diff)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(out, indent=2) + "\n")
    log.info("written %s", a.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
