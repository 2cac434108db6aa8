"""``suspension campaign SPEC.toml``: a Monte-Carlo HIL campaign (seeds x road classes x speeds x masses x delay
schedules x fault plans) of compiled-engine runs on Dask; one table (campaign.parquet, campaign.csv), plots and
summary.md."""

from __future__ import annotations

import argparse

from suspension.commands.sweep import add_batch_options, check_batch_args, quiet_dask
from suspension.progress import StageProgress, TaskProgress

__all__ = ["DESCRIPTION", "register", "run"]

DESCRIPTION = """suspension campaign: the Monte-Carlo HIL campaign. Every case of the specification (seeds x ISO
8608 road classes x speeds x body masses x actuator-delay schedules x fault plans) is one lockstep run of the
compiled engine (the C plant and the generated C firmware over the same CAN frames), its requirements checked
as `suspension faults` checks them, each run a Dask task: on an embedded local cluster (127.0.0.1, one process
per worker) or, with --scheduler, on an existing one. The gain is the specification's, by default the
configuration's shipped Controller I (designed once into OUT/build/); a speed schedule's schedule.json runs the
scheduled firmware at each case's speed. Each finished run is stored in
OUT/results/ under the hash of its specification, so a re-run runs only what changed. The table goes to
OUT/campaign.parquet and OUT/campaign.csv (RMS heave and pitch and their ratios to the passive car, peak force,
travel and tyre-load ratios, violations, each check and why it failed), plots and summary.md beside them.
Exit status 4 when a case failed. Example specification: the packaged studies/specs/campaign.toml
(docs/campaigns.md)."""


def register(sub) -> None:
    p = sub.add_parser("campaign", help="Monte-Carlo HIL campaign on Dask: seeds x roads x speeds x masses x delays "
                                        "x faults, compiled engine", description=DESCRIPTION)
    add_batch_options(p, "campaign")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from studies.campaign_dask import load_campaign_spec, resolve_gain, run_mc_campaign, write_mc_campaign

    quiet_dask(args)
    spec = load_campaign_spec(args.spec)
    out = check_batch_args(args, "campaign")
    with StageProgress("campaign: the gain", log_stages=False) as stage:
        gain = resolve_gain(spec, out, on_progress=stage)
    with TaskProgress("campaign") as progress:
        res = run_mc_campaign(spec, gain, out, scheduler=args.scheduler, n_workers=args.workers,
                              retries=args.retries, force=args.force, on_progress=progress)
    files = write_mc_campaign(res, spec, out)
    b = res.batch
    for r in res.failures[:20]:
        print(f"  FAILED {r['case']}: {r.get('error') or r.get('why') or r.get('failed_checks')}")
    if len(res.failures) > 20:
        print(f"  ... {len(res.failures) - 20} more in {files['summary']}")
    rate = f", {b.ran / b.wall_s:.1f} runs/s" if b.ran and b.wall_s > 0 else ""
    print(f"campaign: {len(res.rows)} runs ({b.ran} tasks run now, {b.reused} reused, with the passive references), "
          f"{len(res.rows) - len(res.failures)} met every applicable requirement; {b.wall_s:.1f} s on "
          f"{b.scheduler or 'no cluster (all stored)'}{rate}; table {files['parquet']} and {files['csv']}, "
          f"summary {files['summary']}")
    return 4 if res.failures else 0
