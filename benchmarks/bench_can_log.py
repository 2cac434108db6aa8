"""What each CAN log format costs the compiled engine and the Python nodes, and the design choice for the
engine's BLF / candump logs.

    python benchmarks/bench_can_log.py [--seconds 60] [--node-seconds 5] [--repeat 3]

What is measured (Controller I, ISO 8608 class B random road, tau(t), seed 1, no faults):

* ``compiled``: :func:`hil.fastlock.run_compiled` of ``--seconds`` s with ``can_log`` ``none``,
  ``asc``, ``blf`` and ``log`` (best wall of ``--repeat``; the file size).  ASC lines are formatted in
  C; for BLF and the candump log the C hands over frame records that are written frame by frame by
  python-can's writer (``hil.fastlock``);
* ``convert``: the alternative design for BLF / candump -- the engine writes its ASC, then
  ``can.LogReader`` -> ``can.BLFWriter`` / ``can.CanutilsLogWriter`` after the run: the conversion
  time of that ``--seconds`` s ASC, added to the ASC run;
* ``nodes``: :func:`hil.runner.run_scenario` (Python plant and replica over python-can's virtual
  bus) of ``--node-seconds`` s in each format, us per step.

Wall-clock timings on a shared machine: ``meta.load_average`` says how busy it was.  Results go to
``benchmarks/results/can_log.json``.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import can

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hil.fastlock import run_compiled  # noqa: E402
from hil.runner import run_scenario  # noqa: E402
from hil.scenario import Scenario, parse_delay  # noqa: E402
from suspension_core.config import load_config  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "can_log.json"
GAIN = ROOT / "tests" / "data" / "gain_pang2019_I.json"
FORMATS = ("none", "asc", "blf", "log")


def _scenario(duration: float) -> Scenario:
    return Scenario(controller=GAIN, road="random", duration=duration, delay=parse_delay("sine"), label="I", seed=1)


def _best(fn, repeat: int) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60.0, help="simulated time of the compiled runs (default: 60)")
    ap.add_argument("--node-seconds", type=float, default=5.0, help="simulated time of the nodes runs (default: 5)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per figure, the best kept (default: 3)")
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    cfg = load_config()
    out: dict = {"meta": {"python": platform.python_version(), "python_can": can.__version__,
                          "load_average": os.getloadavg(), "cpus": os.cpu_count(), "seconds": a.seconds,
                          "node_seconds": a.node_seconds, "repeat": a.repeat}}
    with tempfile.TemporaryDirectory(prefix="bench_can_log_") as tmp:
        root = Path(tmp)
        run_compiled(_scenario(0.2), config=cfg, runs_dir=root / "warm")          # builds, imports
        comp: dict = {}
        asc_path = None
        for fmt in FORMATS:
            i = [0]

            def one(fmt=fmt, i=i):
                i[0] += 1
                return run_compiled(_scenario(a.seconds), config=cfg, runs_dir=root / "c", name=f"{fmt}{i[0]}",
                                    can_log=fmt)
            wall, res = _best(one, a.repeat)
            f = res.files.get("can_log")
            comp[fmt] = {"wall_s": wall, "real_time_factor": a.seconds / wall, "frames": res.metrics["can_frames"],
                         "us_per_frame_over_none": None, "file_mb": f.stat().st_size / 2**20 if f else 0.0}
            if fmt == "asc":
                asc_path = f
        for fmt in FORMATS[1:]:
            comp[fmt]["us_per_frame_over_none"] = 1e6 * (comp[fmt]["wall_s"] - comp["none"]["wall_s"]) / \
                comp[fmt]["frames"]
        out["compiled"] = comp
        conv: dict = {}
        for fmt, writer in (("blf", can.BLFWriter), ("log", can.CanutilsLogWriter)):
            def convert(fmt=fmt, writer=writer):
                w = writer(str(root / f"converted.{fmt}"))
                n = 0
                for m in can.LogReader(str(asc_path)):
                    w.on_message_received(m)
                    n += 1
                w.stop()
                return n
            wall, n = _best(convert, a.repeat)
            conv[fmt] = {"convert_s": wall, "us_per_frame": 1e6 * wall / n,
                         "asc_run_plus_convert_s": comp["asc"]["wall_s"] + wall,
                         "records_design_s": comp[fmt]["wall_s"],
                         "convert_over_records": (comp["asc"]["wall_s"] + wall) / comp[fmt]["wall_s"]}
        out["convert"] = conv
        nodes: dict = {}
        steps = round(a.node_seconds / float(cfg.controller.Ts))
        for fmt in FORMATS:
            i = [0]

            def one(fmt=fmt, i=i):
                i[0] += 1
                return run_scenario(_scenario(a.node_seconds), config=cfg, runs_dir=root / "n", name=f"{fmt}{i[0]}",
                                    can_log=fmt)
            wall, res = _best(one, a.repeat)
            nodes[fmt] = {"wall_s": wall, "us_per_step": 1e6 * wall / steps}
        out["nodes"] = nodes
    out["meta"]["load_average_after"] = os.getloadavg()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
