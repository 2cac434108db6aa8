"""Speed of the lockstep HIL run: wall time per simulated step (issue: >= 20x real time at 1 kHz).

    python benchmarks/bench_hil.py [--gain build/pang2019_I/gain.json] [--duration 20] [--repeat 3] [--quick]

Rows:

* ``run``: :func:`hil.runner.run_scenario` of a ``--duration`` s ISO 8608 class B random road
  (seed 1), Controller I, the default sine delay, over a private python-can virtual bus, into a
  temporary runs folder; best and median of ``--repeat`` runs.  ``loop_us_per_step`` is the
  runner's own figure (``metrics.json`` timing: both nodes, every encode/decode/E2E check, the bus
  and the CAN log, up to its close; the emulator and the in-process firmware are built before it),
  with its plant/firmware node split; ``total_us_per_step`` is the whole call (the set-up: road,
  design, plant, firmware, buses, and the end: ``signals.csv``, metrics) per step.
  The target is ``<= 50 us`` per step (20x real time at Ts = 1 ms).
* ``components``: the same lockstep sequence driven here (the runner's frame order: status frames
  first, each node reading up to the frame it waits for), stage by stage, each stage timed with
  ``time.perf_counter`` (~0.05 us per reading included): where the time goes, with the runner's
  calls (the plant's ``sample_row``, the codec's ``encode_values`` for the sensor frame and
  ``decode_values`` for the command).  Their sum is close to the runner's loop;
  ``signals_csv_us_per_step`` is the CSV writer on as many rows.
* ``variants``: the same run with each plant (``python``, ``c``: :class:`hil.cplant.CPlantEmulator`) and
  each firmware (``replica``, ``c``: the generated C loop through ctypes), interleaved run by run so
  that they share the machine's load, best of ``--repeat`` each, and each one's speed-up over
  python/replica in the same invocation (the compiled pieces are built into the cache first).
* ``calibration_us``: ``sum(range(1000))`` on this interpreter, to compare runs made under
  different machine loads (the machine is shared: the timings are wall-clock).

Results go to ``benchmarks/results/hil_lockstep.json``.  ``--as-before`` stores the figures under
``before`` instead (run it from a checkout of the code before the change, with ``--out`` pointing
here); other keys of an existing file are kept.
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
import tempfile
import time
import timeit
import uuid
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from can_bus.codec import Codec  # noqa: E402
from can_bus.e2e import E2EMonitor  # noqa: E402
from can_bus.factory import open_bus  # noqa: E402
from can_bus.frames import PlantSensors, PlantStatus  # noqa: E402
from codegen.export import load_design  # noqa: E402
from firmware_model.loop import FirmwareLoop  # noqa: E402
from hil.outputs import SIGNAL_COLUMNS, CanLog, write_signals_csv  # noqa: E402
from hil.plant import DelaySchedule, PlantEmulator  # noqa: E402
from hil.runner import run_scenario  # noqa: E402
from hil.scenario import Scenario  # noqa: E402
from suspension_core.config import load_config  # noqa: E402
from vehicle.road import RandomRoad  # noqa: E402

log = logging.getLogger("bench_hil")

RESULTS = ROOT / "benchmarks" / "results" / "hil_lockstep.json"
DEFAULT_GAIN = ROOT / "build" / "pang2019_I" / "gain.json"
FALLBACK_GAIN = ROOT / "tests" / "data" / "gain_pang2019_I.json"
TARGET_US = 50.0
STAGES = ("plant_sample", "sensors_encode", "plant_send", "canlog_tx", "fw_recv", "fw_tick", "fw_send",
          "plant_recv", "canlog_rx", "cmd_decode", "plant_command", "plant_advance", "row")


def calibration_us() -> float:
    """``sum(range(1000))`` in microseconds (best of 5): the machine's speed right now."""
    return min(timeit.repeat("sum(range(1000))", number=5000, repeat=5)) / 5000 * 1e6


def bench_run(gain: Path, duration: float, repeat: int) -> dict:
    sc = Scenario(controller=gain, road="random", road_class="B", seed=1, duration=duration, label="I")
    runs = []
    with tempfile.TemporaryDirectory(prefix="bench_hil_") as tmp:
        for i in range(repeat):
            t0 = time.perf_counter()
            res = run_scenario(sc, runs_dir=tmp, bus="virtual", name=f"run{i}")
            total = time.perf_counter() - t0
            t = res.metrics["timing"]
            runs.append(dict(steps=res.steps, total_us_per_step=1e6 * total / res.steps,
                             loop_us_per_step=t["us_per_step"], plant_node_us_per_step=t["plant_node_us_per_step"],
                             firmware_node_us_per_step=t["firmware_node_us_per_step"],
                             real_time_factor=t["real_time_factor"], frames=res.metrics["can_frames"]))
            log.info("  run %d: %.1f us/step loop (%.2fx real time), %.1f us/step whole call", i + 1,
                     t["us_per_step"], t["real_time_factor"], 1e6 * total / res.steps)
    best = min(runs, key=lambda r: r["loop_us_per_step"])
    med = {k: statistics.median(r[k] for r in runs) for k in runs[0] if k not in ("steps", "frames")}
    return dict(scenario=dict(controller="I", road="random", road_class="B", seed=1, delay="sine",
                              duration_s=duration, bus="virtual"),
                repeat=repeat, best=best, median=med, runs=runs, target_us_per_step=TARGET_US,
                meets_target=best["total_us_per_step"] <= TARGET_US)


VARIANTS = (("python", "replica"), ("python", "c"), ("c", "replica"), ("c", "c"))


def bench_variants(gain: Path, duration: float, repeat: int) -> dict:
    """The run of :func:`bench_run` for every (plant, firmware) implementation, interleaved."""
    sc = Scenario(controller=gain, road="random", road_class="B", seed=1, duration=duration, label="I")
    runs: dict[str, list[dict]] = {f"{p}/{f}": [] for p, f in VARIANTS}
    with tempfile.TemporaryDirectory(prefix="bench_hil_") as tmp:
        warm = Scenario(controller=gain, road="random", road_class="B", seed=1, duration=0.05, label="I")
        run_scenario(warm, runs_dir=tmp, name="warm", plant_impl="c", firmware_impl="c")   # builds, imports
        for i in range(repeat):
            for p, f in VARIANTS:
                t0 = time.perf_counter()
                res = run_scenario(sc, runs_dir=tmp, bus="virtual", name=f"{p}-{f}-{i}", plant_impl=p, firmware_impl=f)
                total = time.perf_counter() - t0
                t = res.metrics["timing"]
                runs[f"{p}/{f}"].append(dict(loop_us_per_step=t["us_per_step"],
                                             total_us_per_step=1e6 * total / res.steps,
                                             plant_node_us_per_step=t["plant_node_us_per_step"],
                                             firmware_node_us_per_step=t["firmware_node_us_per_step"],
                                             real_time_factor=t["real_time_factor"],
                                             total_real_time_factor=duration / total))
                log.info("  %s/%s run %d: %.1f us/step loop (%.2fx), %.1f us/step whole call", p, f, i + 1,
                         t["us_per_step"], t["real_time_factor"], 1e6 * total / res.steps)
    best = {k: min(v, key=lambda r: r["loop_us_per_step"]) for k, v in runs.items()}
    ref = best["python/replica"]
    return dict(duration_s=duration, repeat=repeat, best=best, runs=runs,
                speedup_loop={k: ref["loop_us_per_step"] / b["loop_us_per_step"] for k, b in best.items()},
                speedup_total={k: ref["total_us_per_step"] / b["total_us_per_step"] for k, b in best.items()},
                meets_target={k: b["total_us_per_step"] <= TARGET_US for k, b in best.items()},
                meets_target_loop={k: b["loop_us_per_step"] <= TARGET_US for k, b in best.items()})


def bench_components(gain: Path, steps: int) -> dict:
    """The runner's lockstep sequence, one stage at a time (see the module docstring)."""
    cfg = load_config()
    v = cfg.vehicle
    Ts = float(cfg.controller.Ts)
    road = RandomRoad.generate("B", speed=v.speed, duration=steps * Ts + 1.0, seed=1)
    design = load_design(gain, cfg).design
    plant = PlantEmulator(v, road, DelaySchedule(), Ts, float(cfg.design.umax))
    pc, fw = Codec(), FirmwareLoop(design, codec=Codec())
    monitor = E2EMonitor(pc.profiles["ActuatorCmd"], timeout_s=math.inf)
    spec = f"virtual:bench-{uuid.uuid4().hex[:12]}"
    acc = dict.fromkeys(STAGES, 0.0)
    rows = []
    clock = time.perf_counter
    with tempfile.TemporaryDirectory(prefix="bench_hil_") as tmp, CanLog(Path(tmp) / "can.asc") as canlog, \
            open_bus(spec, preserve_timestamps=True) as bp, open_bus(spec, preserve_timestamps=True) as bf:
        for k in range(steps):
            t = k * Ts
            c0 = clock()
            x, vel, f0, f1, tau, sat_f, sat_r = plant.sample_row()   # the runner's: the sample as plain values
            c1 = clock()
            msgs = []   # the runner's order: PlantStatus (every 10th step), then PlantSensors
            if k % 10 == 0:
                msgs.append(pc.encode(PlantStatus(step=k, delay_us=min(65535, round(tau * 1e6)),
                                                  sat_front=sat_f, sat_rear=sat_r)))
            msgs.append(pc.encode_values("PlantSensors", PlantSensors.values_from_states(x, vel, k)))
            c2 = clock()
            for m in msgs:
                m.timestamp = t
                bp.send(m)
            c3 = clock()
            for m in msgs:
                canlog.write(m, t, tx=True)
            c4 = clock()
            frames = []   # up to the sensor frame, the last of the step
            while (m := bf.recv(timeout=1.0)) is not None:
                frames.append(m)
                if m.arbitration_id == 0x110:
                    break
            c5 = clock()
            out = fw.tick(t, frames)
            c6 = clock()
            for m in reversed(out):   # CtrlStatus first, ActuatorCmd last
                bf.send(m)
            c7 = clock()
            got = []
            while (m := bp.recv(timeout=1.0)) is not None:
                got.append(m)
                if m.arbitration_id == 0x100:
                    break
            c8 = clock()
            for m in got:
                canlog.write(m, t, tx=False)
            c9 = clock()
            u = (0.0, 0.0)
            for m in got:
                if m.arbitration_id == 0x100:
                    uf, ur, _mode = pc.decode_values(m, monitor, now=t)   # the runner's lean decode
                    u = (float(uf), float(ur))
                else:
                    pc.decode(m)
            c10 = clock()
            plant.command(k, u)
            c11 = clock()
            plant.advance()
            c12 = clock()
            rows.append((t, *x, vel, u[0], u[1], f0, f1, tau, int(sat_f), int(sat_r), 1))
            c13 = clock()
            for key, a, b in zip(STAGES, (c0, c1, c2, c3, c4, c5, c6, c7, c8, c9, c10, c11, c12),
                                 (c1, c2, c3, c4, c5, c6, c7, c8, c9, c10, c11, c12, c13)):
                acc[key] += b - a
        # signals.csv: as many rows, 27 columns (the runner adds road_r, accelerations, loads to its 18)
        data = np.zeros((steps, len(SIGNAL_COLUMNS)))
        arr = np.asarray(rows, dtype=float)
        data[:, :arr.shape[1]] = arr
        data[:, arr.shape[1]:] = arr[:, 1:1 + len(SIGNAL_COLUMNS) - arr.shape[1]] * 1.37
        c0 = clock()
        write_signals_csv(Path(tmp) / "signals.csv", SIGNAL_COLUMNS, data, ("sat_f", "sat_r", "mode"))
        csv_s = clock() - c0
    per = {k: 1e6 * v_ / steps for k, v_ in acc.items()}
    return dict(steps=steps, us_per_step=per, sum_us_per_step=sum(per.values()),
                signals_csv_us_per_step=1e6 * csv_s / steps)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gain", type=Path, default=DEFAULT_GAIN if DEFAULT_GAIN.is_file() else FALLBACK_GAIN,
                    help="Controller I gain artifact (default: %(default)s)")
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds per run (default: %(default)s)")
    ap.add_argument("--repeat", type=int, default=3, help="runs; the best is reported (default: %(default)s)")
    ap.add_argument("--quick", action="store_true", help="a 2 s run, once, and a short breakdown (a smoke run)")
    ap.add_argument("--as-before", action="store_true", help="store the figures under 'before'")
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    logging.getLogger("can_bus").setLevel(logging.WARNING)   # one line per bus opened
    duration, repeat = (2.0, 1) if a.quick else (a.duration, a.repeat)

    cal0 = calibration_us()
    log.info("lockstep HIL: %g s random road, Controller I, virtual bus, %d run(s)", duration, repeat)
    run = bench_run(a.gain, duration, repeat)
    comp = bench_components(a.gain, 2000 if a.quick else 10000)
    log.info("variants (plant/firmware implementations), interleaved:")
    variants = bench_variants(a.gain, duration, repeat)
    cal = min(cal0, calibration_us())
    b = run["best"]
    log.info("loop: %.1f us/step = %.2fx real time (plant node %.1f, firmware node %.1f us/step); whole call "
             "%.1f us/step; target <= %.0f us/step: %s", b["loop_us_per_step"], b["real_time_factor"],
             b["plant_node_us_per_step"], b["firmware_node_us_per_step"], b["total_us_per_step"], TARGET_US,
             "met" if run["meets_target"] else "NOT met")
    log.info("components (us/step, sum %.1f): %s", comp["sum_us_per_step"],
             ", ".join(f"{k} {v:.1f}" for k, v in comp["us_per_step"].items()))
    log.info("signals.csv: %.1f us/step; calibration sum(range(1000)) = %.2f us; load average %s",
             comp["signals_csv_us_per_step"], cal, ", ".join(f"{x:.2f}" for x in os.getloadavg()))
    meta = dict(python=platform.python_version(), numpy=np.__version__, machine=platform.machine(),
                cpus=os.cpu_count(), load_average=os.getloadavg(), calibration_us=cal,
                gain=str(a.gain.relative_to(ROOT) if a.gain.is_relative_to(ROOT) else a.gain), quick=a.quick)
    for k, v in variants["best"].items():
        log.info("  %-15s loop %.1f us/step (%.2fx real time), whole call %.1f us/step (%.2fx); %.2fx python/replica",
                 k, v["loop_us_per_step"], v["real_time_factor"], v["total_us_per_step"], v["total_real_time_factor"],
                 variants["speedup_loop"][k])
    entry = dict(meta=meta, run=run, components=comp, variants=variants)
    out = {}
    if a.out.is_file():
        try:
            out = json.loads(a.out.read_text())
        except (OSError, ValueError):
            out = {}
    out.update({"before": entry} if a.as_before else entry)
    if "before" in out and not a.as_before:
        bb = out["before"]["run"]["best"]
        out["speedup"] = dict(loop=bb["loop_us_per_step"] / b["loop_us_per_step"],
                              total=bb["total_us_per_step"] / b["total_us_per_step"])
        log.info("before: %.1f us/step loop (%.2fx real time): %.2fx faster now", bb["loop_us_per_step"],
                 bb["real_time_factor"], out["speedup"]["loop"])
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(out, indent=2) + "\n")
    log.info("written %s", a.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
