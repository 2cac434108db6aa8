"""Timing of the designs beyond the paper (synthesis/robust.py; the shipped ride design end to end, HIL included:
benchmarks/bench_ride.py).

    python benchmarks/bench_method.py [--method rcc|ride] [--repeat N] [--solver NAME]
    python benchmarks/bench_method.py --analysis build/pang2019_I-ride/gain.json   # certification step only

Reports wall time (LMI assembly + cvxpy canonicalisation + solve + numpy re-check), gamma and the
certificate's achieved worst-case norm; for ``comfort`` / ``ride`` also the split rcc start / tuning /
descent / analysis LMI.  ``--analysis`` times the fixed-K analysis SDP of a stored gain with the functional
the gain's method certifies with (``ride``: vertex-dependent P).
Results go to benchmarks/results/method.json (rcc) or benchmarks/results/method-comfort.json.
Run on an otherwise idle machine: the numbers are wall-clock.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from suspension_core.config import load_config  # noqa: E402
from synthesis.certificate import certify  # noqa: E402
from synthesis.robust import design_method  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "method.json"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--solver", default=None, help="default: CLARABEL")
    ap.add_argument("--method", default="rcc", choices=["rcc", "ride"])
    ap.add_argument("--analysis", type=Path, default=None, metavar="GAIN_JSON",
                    help="time only the fixed-K channel LMI (synthesis/channel.py) of a stored gain")
    a = ap.parse_args()
    cfg = load_config()
    rows = []
    if a.analysis is not None:
        return _bench_analysis(cfg, a)
    for k in range(a.repeat):
        t0 = time.perf_counter()
        d = design_method(cfg.vehicle, cfg.design, "I", a.method, solver=a.solver or "CLARABEL")
        wall = time.perf_counter() - t0
        rows.append(dict(run=k, wall_s=wall, solve_s=d.solve.solve_time_s, gamma=d.gamma, status=d.solve.status,
                         solver=d.solve.solver,
                         **{x: d.extra[x] for x in ("rcc_time_s", "tune_time_s", "descent_time_s", "search_time_s",
                                                    "analysis_time_s")
                            if x in d.extra}))
        print(f"run {k}: {wall:.2f} s wall ({d.solve.solve_time_s:.2f} s in the solver), gamma = {d.gamma:.5f}")
    c = certify(cfg.vehicle, cfg.design, d.K, d.gamma, controller=f"I-{a.method}", preview=True)
    out = dict(method=a.method, solver=d.solve.solver, machine=platform.platform(), python=platform.python_version(),
               runs=rows, best_wall_s=min(r["wall_s"] for r in rows), certificate_worst=c.worst_norm,
               certificate_passed=c.passed)
    res = RESULTS if a.method == "rcc" else RESULTS.with_name(f"method-{a.method}.json")
    res.parent.mkdir(parents=True, exist_ok=True)
    res.write_text(json.dumps(out, indent=2) + "\n")
    print(f"best {out['best_wall_s']:.2f} s; certificate worst {c.worst_norm:.4f} "
          f"({'passed' if c.passed else 'FAILED'})")
    return 0


def _bench_analysis(cfg, a) -> int:
    """Time the certification step alone: the channel LMI (synthesis/channel.py) of a stored gain."""
    from synthesis.artifact import read_gain
    from synthesis.channel import certify_channel

    art = read_gain(a.analysis)
    rows = []
    for k in range(a.repeat):
        t0 = time.perf_counter()
        r = certify_channel(cfg.vehicle, cfg.design, art.K, solver=a.solver or "CLARABEL")
        rows.append(dict(run=k, wall_s=time.perf_counter() - t0, solve_s=r.solve_time_s, gamma=r.gamma,
                         verified=r.verified, status=r.status))
        print(f"run {k}: {rows[-1]['wall_s']:.2f} s wall, gamma = {r.gamma:.5f} ({r.status})")
    out = dict(what="fixed-K channel LMI (certification step)", gain=str(a.analysis), method=art.method,
               solver=a.solver or "CLARABEL", lmi_size=r.lmi_size, n_variables=r.n_variables, runs=rows,
               machine=platform.platform())
    res = RESULTS.with_name(f"method-{art.method}-analysis.json")
    res.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {res}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
