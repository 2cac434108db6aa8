"""Is a change slower? The quick benchmarks of two revisions, alternated in one session, as ratios.

    python benchmarks/bench_compare.py --base c9d9fe7 [--rounds 3] [--bench hil replica plant synth-II synth-I]

Checks out ``--base`` in a temporary git worktree and runs each benchmark's ``--quick`` form (every
script writes its JSON to a temporary file, not to ``benchmarks/results/``) ``--rounds`` times for the
base and for this checkout, alternating (base, head, base, head, ...), so that the machine's load falls
on both sides alike.  Every timing leaf the two sides share (keys ending in ``us_per_step``, ``_us``,
``_s`` -- times, lower is better -- and ``per_s`` / ``real_time_factor`` -- rates, higher is better) is
taken as its median over the rounds; the ratio is ``head / base`` for times and ``base / head`` for rates,
so a ratio above 1 is always *slower*.  The table prints each benchmark's headline timings and the
geometric mean of all its ratios; the JSON (default ``benchmarks/results/compare.json``) holds every
leaf.  On a shared machine expect +-10 % of noise per leaf: read the geometric means.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: name -> (script, extra arguments, headline leaves)
BENCHES = {
    "hil": ("bench_hil.py", ["--quick", "--gain", "tests/data/gain_pang2019_I.json"],
            ["run/best/total_us_per_step", "run/best/loop_us_per_step",
                                          "components/sum_us_per_step"]),
    "replica": ("bench_replica.py", ["--quick", "--gain", "tests/data/gain_pang2019_I.json"], []),
    "plant": ("bench_plant.py", ["--quick"], []),
    "synthesis": ("bench_synthesis.py", ["--quick"], []),
    # a command line, timed whole (a fresh process: imports, design, certificate, gain.json)
    "synth-II": ("-m suspension.cli", ["-q", "synth", "--controller", "II", "--force", "--build-dir", "{tmp}"],
                 ["wall_s"]),
    "synth-I": ("-m suspension.cli", ["-q", "synth", "--controller", "I", "--force", "--build-dir", "{tmp}"],
                ["wall_s"]),
}
TIME = re.compile(r"(us_per_step|_us|_s)$")
RATE = re.compile(r"(per_s|real_time_factor)$")
SKIP = re.compile(r"(^|/)(meta|before|runs|scenario|target[^/]*|repeat|duration_s|steps|frames)(/|$)")


def leaves(x, path: str = "") -> dict[str, float]:
    """The numeric leaves of a benchmark's JSON that are timings or rates, by path."""
    out: dict[str, float] = {}
    if isinstance(x, dict):
        for k, v in x.items():
            out.update(leaves(v, f"{path}/{k}" if path else str(k)))
    elif isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0:
        if not SKIP.search(path) and (TIME.search(path) or RATE.search(path)):
            out[path] = float(x)
    return out


def run_one(tree: Path, script: str, args: list[str], out: Path) -> dict[str, float]:
    """Run ``tree``'s benchmark with ``tree`` first on the import path; its timing leaves (a command line,
    ``-m module``: its wall time, ``wall_s``)."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    if script.startswith("-m "):
        with tempfile.TemporaryDirectory(prefix="bench-compare-cmd-") as tmp:
            argv = [sys.executable, "-m", script[3:], *(x.replace("{tmp}", tmp) for x in args)]
            t0 = time.perf_counter()
            r = subprocess.run(argv, cwd=tree, env=env, capture_output=True, text=True)
            wall = time.perf_counter() - t0
        if r.returncode:
            raise SystemExit(f"bench_compare: {tree.name}'s {script} failed ({r.returncode}): "
                             f"{(r.stderr.strip().splitlines() or ['no message'])[-1]}")
        return {"wall_s": wall}
    r = subprocess.run([sys.executable, str(tree / "benchmarks" / script), *args, "--out", str(out)], cwd=tree,
                       env=env, capture_output=True, text=True)
    if r.returncode:
        raise SystemExit(f"bench_compare: {tree.name}'s {script} failed ({r.returncode}): "
                         f"{(r.stderr.strip().splitlines() or ['no message'])[-1]}")
    return leaves(json.loads(out.read_text(encoding="utf-8")))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="the revision to compare with (a commit, tag or branch)")
    ap.add_argument("--rounds", type=int, default=3, help="runs of each side (default: %(default)s)")
    ap.add_argument("--bench", nargs="+", choices=sorted(BENCHES), default=sorted(BENCHES))
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "compare.json")
    a = ap.parse_args(argv)
    if a.rounds < 1:
        ap.error(f"--rounds {a.rounds}: expected >= 1")
    base_rev = subprocess.run(["git", "rev-parse", "--short", a.base], cwd=ROOT, capture_output=True, text=True)
    if base_rev.returncode:
        print(f"bench_compare: error: --base {a.base!r}: not a revision of this repository", file=sys.stderr)
        return 2
    head_rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                              text=True).stdout.strip()
    result: dict = {"base": base_rev.stdout.strip(), "head": head_rev, "rounds": a.rounds,
                    "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                                "load_average_start": list(os.getloadavg())},
                    "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "benches": {}}
    with tempfile.TemporaryDirectory(prefix="bench-compare-") as tmp:
        base_tree = Path(tmp) / "base"
        subprocess.run(["git", "worktree", "add", "--detach", str(base_tree), a.base], cwd=ROOT, check=True,
                       capture_output=True)
        try:
            for name in a.bench:
                script, args, headline = BENCHES[name]
                runs: dict[str, list[dict[str, float]]] = {"base": [], "head": []}
                for r in range(a.rounds):
                    for side, tree in (("base", base_tree), ("head", ROOT)):
                        runs[side].append(run_one(tree, script, args, Path(tmp) / f"{name}-{side}-{r}.json"))
                common = sorted(set.intersection(*(set(d) for d in runs["base"] + runs["head"])))
                rows = {}
                for k in common:
                    b = statistics.median(d[k] for d in runs["base"])
                    h = statistics.median(d[k] for d in runs["head"])
                    rows[k] = {"base": b, "head": h, "ratio": (b / h) if RATE.search(k) else (h / b)}
                gm = math.exp(statistics.fmean(math.log(v["ratio"]) for v in rows.values())) if rows else None
                result["benches"][name] = {"leaves": rows, "geometric_mean_ratio": gm, "n_leaves": len(rows),
                                           "headline": headline}
                print(f"{name}: {len(rows)} timings, geometric mean ratio (head/base, >1 slower) "
                      f"{gm:.3f}" if gm else f"{name}: no common timings")
                for k in headline or list(rows)[:3]:
                    if k in rows:
                        v = rows[k]
                        print(f"  {k}: base {v['base']:.4g}, head {v['head']:.4g}, ratio {v['ratio']:.3f}")
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(base_tree)], cwd=ROOT, capture_output=True)
    result["machine"]["load_average_end"] = list(os.getloadavg())
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(result, indent=1) + "\n", encoding="utf-8")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
