"""Checks of the paths a user gives a command, made before anything is written."""

from __future__ import annotations

import os
from pathlib import Path

from suspension_core.errors import ConfigError

__all__ = ["check_output_dir", "check_replaceable_dir"]


def check_output_dir(path: str | Path, what: str) -> Path:
    """Refuse an output directory that is a file, sits under a file, or cannot be created or written.

    Nothing is created; ``what`` names the option in the message (e.g. ``"--runs-dir"``).

    Raises
    ------
    ConfigError
        one line naming the path and the reason.
    """
    p = Path(path)
    if p.exists():
        if not p.is_dir():
            raise ConfigError(f"{what} {str(p)!r}: exists and is not a directory")
        if not os.access(p, os.W_OK | os.X_OK):
            raise ConfigError(f"{what} {str(p)!r}: not writable")
        return p
    anc = p.absolute().parent
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir():
        raise ConfigError(f"{what} {str(p)!r}: cannot be created ({str(anc)!r} is not a directory)")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise ConfigError(f"{what} {str(p)!r}: cannot be created ({str(anc)!r} is not writable)")
    return p


def check_replaceable_dir(path: str | Path, what: str, *, files: tuple[str, ...] = (),
                          suffixes: tuple[str, ...] = (), subdirs: tuple[str, ...] = ()) -> Path:
    """Refuse to replace ``path`` unless it is missing, empty, or holds only what a previous run wrote.

    An existing directory may hold only regular files named in ``files`` or ending in ``suffixes``, and
    directories named in ``subdirs``; anything else (a file, someone's folder) is refused, so that a
    mistyped ``--out`` never deletes a user's data.
    """
    p = check_output_dir(path, what)
    if not p.exists():
        return p
    for e in sorted(p.iterdir()):
        ok = (e.is_dir() and not e.is_symlink() and e.name in subdirs) or \
             (e.is_file() and not e.is_symlink() and (e.name in files or e.suffix in suffixes))
        if not ok:
            raise ConfigError(f"{what} {str(p)!r}: holds {e.name!r}, which this command did not write: "
                              "choose a new or empty directory")
    return p
