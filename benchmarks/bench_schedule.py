"""The speed-scheduled Controller I (``suspension synth --speeds 20:130``, method ``ride``): wall time from a cold
start, the chosen grid, each point's certified gamma, the fine-grid check, and the report against speed.

    python benchmarks/bench_schedule.py [--speeds 20:130] [--build DIR]

1. ``suspension synth --speeds LOW:HIGH`` in a fresh Python process into ``--build`` (default: a temporary
   folder, so every grid gain is designed; an existing folder reuses its gains): wall time of the whole command.
2. ``suspension report --speeds`` on that schedule and the shipped single design of the configured speed
   (``tests/data/gain_pang2019_I-ride.json``, copied in): the predicted table against speed.

Results: benchmarks/results/schedule.json and benchmarks/results/schedule_speed.png.  Wall-clock numbers: note
the machine's load (the figures in docs/synthesis.md say which).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speeds", default="20:130")
    ap.add_argument("--build", type=Path, help="build folder (default: a fresh temporary one)")
    args = ap.parse_args()
    tmp = None if args.build is not None else tempfile.mkdtemp(prefix="bench-schedule-")
    work = Path(args.build if args.build is not None else tmp).resolve()
    build = work / "build"
    try:
        load0 = os.getloadavg()
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "suspension.cli", "synth", "--speeds", args.speeds,
                            "--build-dir", str(build)], check=True, capture_output=True, text=True, cwd=work)
        wall = time.perf_counter() - t0
        print(r.stdout, flush=True)
        sched = json.loads((build / "pang2019_I-ride-sched" / "schedule.json").read_text())
        single = build / "pang2019_I-ride" / "gain.json"
        single.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(ROOT / "tests" / "data" / "gain_pang2019_I-ride.json", single)
        subprocess.run([sys.executable, "-m", "suspension.cli", "report", "--speeds", "--build-dir", str(build),
                        "--out", str(work / "report")], check=True, capture_output=True, text=True, cwd=work)
        c = sched["check"]
        out = {
            "command": f"suspension synth --speeds {args.speeds}", "command_wall_s": round(wall, 1),
            "load_average_before": [round(x, 2) for x in load0], "load_average_after": list(os.getloadavg()),
            "machine": platform.platform(), "python": platform.python_version(),
            "grid_rule": c["grid_rule"], "refinements": c["refinements"],
            "grid": [{"speed_kmh": p["speed_kmh"], "preview_delay_s": p["preview_delay_s"], **g}
                     for p, g in zip(sched["points"], c["grid"])],
            "fine": [{k: r[k] for k in ("speed_kmh", "gamma_bound", "worst_norm", "as_run_worst_norm", "stable",
                                        "as_run_stable", "ride_ratio_d2zc", "ride_ratio_d2phi", "passed")}
                     | {"filter_mismatch": r["filter_mismatch"]} for r in c["fine"]],
            "worst_norm": c["worst_norm"], "max_filter_rel_error": c["max_filter_rel_error"],
            "max_filter_norm_effect": c["max_filter_norm_effect"], "passed": c["passed"],
            "speed_report": (work / "report" / "speed.md").read_text(encoding="utf-8"),
        }
        RESULTS.mkdir(parents=True, exist_ok=True)
        (RESULTS / "schedule.json").write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
        shutil.copyfile(work / "report" / "speed.png", RESULTS / "schedule_speed.png")
        print(f"{out['command']}: {wall:.1f} s; wrote {RESULTS / 'schedule.json'}")
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
