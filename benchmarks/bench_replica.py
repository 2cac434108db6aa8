"""Speed of the firmware replica and instruction count of the C step (issue 5, part 4).

    python benchmarks/bench_replica.py [--gain tests/data/gain_pang2019_I.json] [--quick]

Rows:

* ``replica_step``: :meth:`firmware_model.replica.Replica.step` in plain Python, one call timed with
  ``time.perf_counter_ns`` (timer overhead included; also reported alone), median / p10 / p90 over
  many calls on physical-range inputs (target <= 20 us median).
* ``batch_replica``: :class:`firmware_model.replica.BatchReplica` (numpy int64), many scenarios per
  step: controller steps per second = scenarios x steps / wall time (target >= 1e6 /s).
* ``loop_tick``: one :meth:`firmware_model.loop.FirmwareLoop.tick` with one PlantSensors frame in
  (E2E check, DBC decode, step, ActuatorCmd encode): informative.
* ``c_step_ctypes``: the compiled C step called through ctypes: informative (ctypes dominates).
* ``c_step_callgrind``: instructions per ``suspension_ctrl_step`` on x86-64 (gcc -O2, the project's
  host flags), from ``valgrind --tool=callgrind`` on a driver calling the step N1 and N2 times:
  ``(Ir(N2) - Ir(N1)) / (N2 - N1)`` (the driver loop and input-table indexing included, about 10
  instructions), and the step's own inclusive cost from the call graph.

Everything is built under a temporary directory; results go to ``benchmarks/results/replica.json``.
Run on an otherwise idle machine: the timings are wall-clock.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from can_bus.codec import Codec  # noqa: E402
from codegen.build import HOST_FLAGS, host_cflags, host_compiler  # noqa: E402
from codegen.export import load_design  # noqa: E402
from codegen.sizing import SENSOR_SIGNALS  # noqa: E402
from firmware_model.c_core import CCore, render_and_build  # noqa: E402
from firmware_model.loop import FirmwareLoop  # noqa: E402
from firmware_model.replica import BatchReplica, Replica  # noqa: E402
from suspension_core.config import load_config  # noqa: E402

log = logging.getLogger("bench_replica")

RESULTS = ROOT / "benchmarks" / "results" / "replica.json"
DEFAULT_GAIN = ROOT / "tests" / "data" / "gain_pang2019_I.json"

DRIVER = r"""
#include <stdint.h>
#include <stdlib.h>
#include "suspension_ctrl.h"

#define N_TABLE 64

static int32_t table[N_TABLE][SUSPENSION_CTRL_N_IN];
volatile int64_t bench_sink;

int main(int argc, char **argv)
{
    suspension_ctrl_state_t st;
    int16_t force[SUSPENSION_CTRL_N_FORCE];
    long n = argc > 1 ? strtol(argv[1], NULL, 10) : 1000;
    long k;
    uint32_t lcg = 12345u;
    int i;
    int j;
    int64_t sink = 0;
    /* physical-range inputs: |x| < 2^23 raw (8 mm, 8 cm/s): no saturation */
    for (i = 0; i < N_TABLE; i++) {
        for (j = 0; j < SUSPENSION_CTRL_N_IN; j++) {
            lcg = lcg * 1664525u + 1013904223u;
            table[i][j] = (int32_t)(lcg >> 8) - (int32_t)(1 << 23);
        }
    }
    suspension_ctrl_init(&st);
    for (k = 0; k < n; k++) {
        (void)suspension_ctrl_step(&st, table[k & (N_TABLE - 1)], force);
        sink += force[0];
    }
    bench_sink = sink;
    return 0;
}
"""


def _design(gain: Path):
    cfg = load_config()
    return load_design(gain, cfg).design


def _physical_inputs(d, n: int, seed: int = 0) -> list[list[int]]:
    rng = np.random.default_rng(seed)
    env = np.array([0.05, 0.05, 0.5, 0.5, 0.01, 0.01, 0.5, 0.5, 0.5]) / np.asarray(d.input_lsb)
    return np.rint(rng.uniform(-1, 1, (n, d.n_in)) * env).astype(np.int64).tolist()


def bench_scalar(d, calls: int) -> dict:
    rep = Replica(d)
    vecs = _physical_inputs(d, 4096)
    step = rep.step
    clock = time.perf_counter_ns
    for v in vecs:  # warm-up
        step(v)
    ts = []
    append = ts.append
    nv = len(vecs)
    for k in range(calls):
        v = vecs[k % nv]
        t0 = clock()
        step(v)
        append(clock() - t0)
    empty = []
    for _ in range(min(calls, 100_000)):
        t0 = clock()
        empty.append(clock() - t0)
    ts.sort()
    q = statistics.quantiles(ts, n=10)
    t0 = time.perf_counter()
    for k in range(calls):
        step(vecs[k % nv])
    loop_us = (time.perf_counter() - t0) / calls * 1e6
    return dict(calls=calls, median_us=ts[len(ts) // 2] / 1e3, p10_us=q[0] / 1e3, p90_us=q[-1] / 1e3,
                timer_overhead_median_us=statistics.median(empty) / 1e3, mean_us_in_loop=loop_us, target_us=20.0)


def bench_batch(d, scenarios: int, steps: int) -> dict:
    b = BatchReplica(d, scenarios)
    rng = np.random.default_rng(1)
    env = np.array([0.05, 0.05, 0.5, 0.5, 0.01, 0.01, 0.5, 0.5, 0.5]) / np.asarray(d.input_lsb)
    x = np.rint(rng.uniform(-1, 1, (8, scenarios, d.n_in)) * env).astype(np.int64)
    b.step(x[0])
    t0 = time.perf_counter()
    for k in range(steps):
        b.step(x[k & 7])
    dt = time.perf_counter() - t0
    return dict(scenarios=scenarios, steps=steps, seconds=dt, steps_per_s=scenarios * steps / dt,
                target_steps_per_s=1e6)


def bench_loop_tick(d, ticks: int) -> dict:
    fw, plant = FirmwareLoop(d), Codec()
    frames = []
    for k, v in enumerate(_physical_inputs(d, ticks)):
        raw = dict(zip(SENSOR_SIGNALS, v))
        raw["SampleStep"] = k
        raw["VehicleSpeed"] = 4500   # 45.00 km/h
        frames.append(plant.encode_raw("PlantSensors", raw))
    ts = []
    for k, f in enumerate(frames):
        t0 = time.perf_counter_ns()
        fw.tick(k * 1e-3, [f])
        ts.append(time.perf_counter_ns() - t0)
    return dict(ticks=ticks, median_us=statistics.median(ts) / 1e3)


def bench_ctypes(d, tmp: Path, calls: int) -> dict:
    core = CCore.build(d, tmp / "ctypes")
    vecs = _physical_inputs(d, 1024)
    ts = []
    for k in range(calls):
        v = vecs[k % 1024]
        t0 = time.perf_counter_ns()
        core.step(v)
        ts.append(time.perf_counter_ns() - t0)
    return dict(calls=calls, median_us=statistics.median(ts) / 1e3)


def _callgrind_total(valgrind: str, exe: Path, n: int, out: Path) -> tuple[int, int | None]:
    subprocess.run([valgrind, "--tool=callgrind", f"--callgrind-out-file={out}", str(exe), str(n)], check=True,
                   capture_output=True, text=True)
    text = out.read_text()
    m = re.search(r"^(?:summary|totals):\s+(\d+)", text, re.M)
    if m is None:
        raise RuntimeError(f"no totals in {out}")
    total = int(m.group(1))
    step_incl = None
    ann = shutil.which("callgrind_annotate")
    if ann:
        res = subprocess.run([ann, "--inclusive=yes", str(out)], check=True, capture_output=True, text=True)
        for line in res.stdout.splitlines():
            if "suspension_ctrl_step" in line and "step_frame" not in line:
                mm = re.match(r"^\s*([\d,]+)", line)
                if mm:
                    step_incl = int(mm.group(1).replace(",", ""))
                    break
    return total, step_incl


def bench_callgrind(d, tmp: Path, n1: int, n2: int) -> dict:
    valgrind = shutil.which("valgrind")
    if valgrind is None:
        return dict(skipped="valgrind not found on PATH (apt-get install -y valgrind)")
    lib = render_and_build(d, tmp / "cg")
    c_dir = lib.parent.parent / "c"
    (tmp / "cg" / "driver").mkdir(exist_ok=True)
    drv = tmp / "cg" / "driver" / "driver.c"
    drv.write_text(DRIVER)
    exe = tmp / "cg" / "driver" / "bench_step"
    cc = host_compiler()
    subprocess.run([*cc, *HOST_FLAGS, *host_cflags(), "-I", str(c_dir), str(drv), str(c_dir / "suspension_ctrl.c"),
                    "-o", str(exe)],
                   check=True, capture_output=True, text=True)
    t1, s1 = _callgrind_total(valgrind, exe, n1, tmp / "cg" / "cg1.out")
    t2, s2 = _callgrind_total(valgrind, exe, n2, tmp / "cg" / "cg2.out")
    per = (t2 - t1) / (n2 - n1)
    own = (s2 - s1) / (n2 - n1) if (s1 is not None and s2 is not None) else None
    return dict(compiler=" ".join(cc), flags=[*HOST_FLAGS, *host_cflags()], n1=n1, n2=n2, total_ir_n1=t1,
                total_ir_n2=t2,
                instructions_per_step=per, step_inclusive_ir_per_call=own,
                inputs="physical range, no saturation", arch=platform.machine())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gain", type=Path, default=DEFAULT_GAIN, help="gain artifact (default: %(default)s)")
    ap.add_argument("--quick", action="store_true", help="fewer calls (a smoke run)")
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")

    d = _design(a.gain)
    q = a.quick
    res: dict = {}
    with tempfile.TemporaryDirectory(prefix="bench_replica_") as tmpd:
        tmp = Path(tmpd)
        res["replica_step"] = bench_scalar(d, 20_000 if q else 300_000)
        res["batch_replica"] = [bench_batch(d, n, 20 if q else 200)
                                for n in ((10_000,) if q else (1_000, 10_000, 100_000))]
        res["loop_tick"] = bench_loop_tick(d, 500 if q else 5_000)
        res["c_step_ctypes"] = bench_ctypes(d, tmp, 20_000 if q else 200_000)
        res["c_step_callgrind"] = bench_callgrind(d, tmp, 1_000, 11_000 if q else 101_000)

    s = res["replica_step"]
    log.info("design %s (Controller %s, %d filter states)", d.gain_name, d.controller, d.n_eta)
    log.info("replica step (Python): median %.2f us (p10 %.2f, p90 %.2f; timer alone %.3f us; mean in a "
             "bare loop %.2f us), target <= 20 us", s["median_us"], s["p10_us"], s["p90_us"],
             s["timer_overhead_median_us"], s["mean_us_in_loop"])
    for b in res["batch_replica"]:
        log.info("batch replica (numpy int64): %7d scenarios x %d steps: %.3g controller steps/s (target >= 1e6)",
                 b["scenarios"], b["steps"], b["steps_per_s"])
    log.info("firmware loop tick (E2E + decode + step + encode): median %.1f us", res["loop_tick"]["median_us"])
    log.info("C step through ctypes: median %.2f us", res["c_step_ctypes"]["median_us"])
    cg = res["c_step_callgrind"]
    if "skipped" in cg:
        log.info("callgrind: skipped (%s)", cg["skipped"])
    else:
        own = cg["step_inclusive_ir_per_call"]
        log.info("C step on %s (gcc -O2): %.1f instructions/step from (Ir(%d) - Ir(%d))/%d; the step's own "
                 "inclusive cost %s Ir/call", cg["arch"], cg["instructions_per_step"], cg["n2"], cg["n1"],
                 cg["n2"] - cg["n1"], "-" if own is None else f"{own:.1f}")
    meta = dict(python=platform.python_version(), numpy=np.__version__, machine=platform.machine(),
                cpus=os.cpu_count(), gain=str(a.gain.relative_to(ROOT) if a.gain.is_relative_to(ROOT) else a.gain),
                design=d.gain_name, controller=d.controller, quick=q)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(dict(meta=meta, **res), indent=2) + "\n")
    log.info("written %s", a.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
