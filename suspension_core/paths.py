"""Checks of the paths a user gives a command, made before anything is written."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from suspension_core.errors import ConfigError

__all__ = ["check_output_dir", "check_replaceable_dir", "write_text_atomic"]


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


def write_text_atomic(path: str | Path, text: str, *, prefix: str | None = None) -> Path:
    """Write ``text`` (UTF-8) to ``path`` through a temporary file in the same folder and :func:`os.replace`, so
    that a reader never sees half a file; the temporary file is removed if anything fails.  The folder is made
    if missing.  ``prefix``: the temporary file's name prefix (default ``.<name>.``).

    Examples
    --------
    >>> import tempfile
    >>> d = Path(tempfile.mkdtemp())
    >>> write_text_atomic(d / "a" / "x.json", "{}").read_text(), sorted(p.name for p in (d / "a").iterdir())
    ('{}', ['x.json'])
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=prefix or f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
