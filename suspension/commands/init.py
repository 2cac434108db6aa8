"""suspension init [DIR]: write an editable copy of a packaged configuration, to start your own car.

The copy is DIR/<name>.toml (DIR defaults to the current folder): the seed paper's car unless --from names
another packaged configuration.  --name gives the copy a name of its own (its file name and its "name"
key, which names the build folders).  An existing file is never replaced.  Then edit it and pass it to
every command with --config DIR/<name>.toml.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from suspension_core.config import DEFAULT_CONFIG, PackagedConfig, packaged_configs

__all__ = ["register", "run"]


def register(sub) -> None:
    p = sub.add_parser("init", help="write an editable copy of a packaged configuration (start your own car)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dir", nargs="?", type=Path, default=Path("."), metavar="DIR",
                   help="where the copy goes (default: the current folder)")
    p.add_argument("--from", dest="source", default=DEFAULT_CONFIG.name, choices=packaged_configs(), metavar="NAME",
                   help=f"the packaged configuration to copy: {', '.join(packaged_configs())} "
                        "(default: %(default)s)")
    p.add_argument("--name", default=None,
                   help="the copy's name (file <name>.toml and its name key; letters, digits, '-', '_', '.'; "
                        "default: the packaged one's)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from suspension_core.config import load_config, write_config_copy

    source = PackagedConfig(args.source)
    path = write_config_copy(args.dir, source, name=args.name)
    cfg = load_config(path)
    print(f"wrote {path} (a copy of the {source}, name {cfg.name!r})")
    print(f"  edit it, then: suspension synth --config {path}  (or suspension demo --config {path})")
    return 0
