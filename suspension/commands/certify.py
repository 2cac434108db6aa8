"""``suspension certify``: re-run the independent frequency-domain certificate on a stored gain."""

from __future__ import annotations

import argparse
from pathlib import Path

from suspension.loading import DEFAULT_CONFIG, load_project
from suspension_core.config import config_argument
from suspension_core.errors import ArtifactError, CertificateError


def register(sub) -> None:
    p = sub.add_parser("certify", help="check a gain.json against its claimed gamma (exact delay)",
                       description=__doc__)
    p.add_argument("--gain", type=Path, nargs="+", required=True, help="gain.json file(s)")
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="configuration TOML (default: %(default)s)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from synthesis.artifact import read_gain
    from synthesis.certificate import format_certificate_table
    from synthesis.pipeline import certify_artifact

    cfg = load_project(args.config)
    results = []
    for g in args.gain:
        art = read_gain(g)
        if art.spec_hash != cfg.spec_hash():
            raise ArtifactError(f"{g}: spec_hash {art.spec_hash[:12]}... does not match config {args.config} "
                                f"({cfg.spec_hash()[:12]}...): made for another spec; run `suspension "
                                f"synth{config_argument(args.config)}` again")
        results.append(certify_artifact(cfg, art))
    print(format_certificate_table(results))
    failed = [r for r in results if not r.passed]
    if failed:
        raise CertificateError(failed[0].failure())
    return 0
