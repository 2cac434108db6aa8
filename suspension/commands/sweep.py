"""``suspension sweep SPEC.toml``: a grid of designs (vehicle variants x speeds x delay bounds x mass ranges) on
Dask, each point designed and certified; one table (sweep.parquet, sweep.csv), plots and summary.md."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from suspension.progress import TaskProgress

__all__ = ["DESCRIPTION", "add_batch_options", "register", "run"]

DESCRIPTION = """suspension sweep: the design sweep. Every point of the specification's grid (vehicle variants x
speeds x delay bounds x mass ranges) is designed and certified as `suspension synth` does, each a Dask task:
on an embedded local cluster (127.0.0.1, one process per worker) or, with --scheduler, on an existing one.
Each finished point is stored in OUT/results/ under the hash of its specification, so a re-run designs only
what changed. The table goes to OUT/sweep.parquet and OUT/sweep.csv (gamma, certificate, predicted ride
ratios, wall time, the reason of each failure), the gains to OUT/gains/, plots and summary.md beside them.
Exit status 4 when a point could not be designed or certified. Example specification: the packaged
studies/specs/sweep.toml (docs/campaigns.md)."""


def add_batch_options(p: argparse.ArgumentParser, kind: str) -> None:
    """SPEC, --scheduler, --workers, --out, --retries, --force: the options of ``sweep`` and ``campaign``."""
    p.add_argument("spec", type=Path, metavar="SPEC.toml", help=f"the {kind} specification (TOML)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="a running Dask scheduler (e.g. tcp://127.0.0.1:8786) instead of the embedded local cluster")
    p.add_argument("--workers", type=int, help="worker processes of the embedded cluster (default: the CPU count)")
    p.add_argument("--out", type=Path, help=f"output folder (default: {kind}s/<spec name>)")
    p.add_argument("--retries", type=int, default=2,
                   help="times a task whose code raised is run again (a worker that dies is always replaced) "
                        "(default: %(default)s)")
    p.add_argument("--force", action="store_true", help="run every task again, even those stored in OUT/results/")


def quiet_dask(args: argparse.Namespace) -> None:
    """Dask's INFO lines (cluster start and stop) hidden unless --debug."""
    if not getattr(args, "debug", False):
        import dask.distributed  # noqa: F401  (distributed sets its loggers' levels when imported: set them after)

        for name in ("distributed", "dask", "tornado"):
            logging.getLogger(name).setLevel(logging.WARNING)


def check_batch_args(args: argparse.Namespace, kind: str) -> Path:
    """The output folder, checked; --retries, --workers and --scheduler checked (before any work)."""
    from studies.dask_batch import check_cluster_args
    from suspension_core.errors import ConfigError
    from suspension_core.paths import check_output_dir

    check_cluster_args(args.scheduler, args.workers)
    if not 0 <= args.retries <= 20:
        raise ConfigError(f"--retries {args.retries}: expected 0..20")
    return check_output_dir(args.out or Path(f"{kind}s") / args.spec.stem, "--out")


def register(sub) -> None:
    p = sub.add_parser("sweep", help="design sweep on Dask: variants x speeds x delay bounds x mass ranges",
                       description=DESCRIPTION)
    add_batch_options(p, "sweep")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from studies.sweep import load_sweep_spec, run_sweep, write_sweep

    quiet_dask(args)
    spec = load_sweep_spec(args.spec)
    out = check_batch_args(args, "sweep")
    with TaskProgress("sweep") as progress:
        res = run_sweep(spec, out, scheduler=args.scheduler, n_workers=args.workers, retries=args.retries,
                        force=args.force, on_progress=progress)
    files = write_sweep(res, spec, out)
    b = res.batch
    for r in res.rows:
        verdict = "passed" if r.get("certificate_passed") else "FAILED"
        state = r["error"] or f"gamma {r['gamma']:.4f}, certificate {verdict} (worst {r['certificate_worst']:.4f})"
        print(f"  {r['case']:<44} {state}")
    print(f"sweep: {len(res.rows)} designs ({b.ran} designed now, {b.reused} reused), {len(res.failures)} failed; "
          f"{b.wall_s:.1f} s on {b.scheduler or 'no cluster (all stored)'}; table {files['parquet']} and "
          f"{files['csv']}, summary {files['summary']}")
    return 4 if res.failures else 0
