"""Checks of the paths a user gives a command, made before anything is written; the atomic text write and the
one reader of a JSON artifact that the later stages load."""

from __future__ import annotations

import json
import os
import secrets
from pathlib import Path
from typing import Any

from suspension_core.errors import ArtifactError, ConfigError

__all__ = ["check_output_dir", "check_replaceable_dir", "read_json_object", "write_text_atomic"]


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


def write_text_atomic(path: str | Path, text: str, *, prefix: str | None = None, fsync: bool = False) -> Path:
    """Write ``text`` (UTF-8) to ``path`` through a temporary file in the same folder and :func:`os.replace`, so
    that a reader never sees half a file; the temporary file is removed if anything fails.  The folder is made
    if missing.  ``prefix``: the temporary file's name prefix (default ``.<name>.``; the suffix is ``.tmp``).
    ``fsync``: flush the file to the disk before the rename (the HIL's run outputs, which must survive a crash).

    Examples
    --------
    >>> import tempfile
    >>> d = Path(tempfile.mkdtemp())
    >>> write_text_atomic(d / "a" / "x.json", "{}").read_text(), sorted(p.name for p in (d / "a").iterdir())
    ('{}', ['x.json'])
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # a new name opened exclusively (not mkstemp, whose 0600 the rename would keep): the file gets the umask's mode
    tmp = path.parent / f"{prefix or f'.{path.name}.'}{os.getpid()}-{secrets.token_hex(4)}.tmp"
    try:
        with open(tmp, "x", encoding="utf-8", newline="\n") as f:
            f.write(text)
            if fsync:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_json_object(path: str | Path, *, missing_hint: str = "") -> dict[str, Any]:
    """The JSON object in the artifact file ``path``, or a one-line :class:`ArtifactError` naming the file.

    ``missing_hint`` is appended to the message for a file that cannot be read (e.g. ``": run `suspension
    export` first"``).  The caller checks the object's ``format`` and fields.

    Raises
    ------
    ArtifactError
        ``path`` missing, a directory or unreadable; not UTF-8 or not valid JSON; valid JSON but not an object.

    Examples
    --------
    >>> import tempfile
    >>> d = Path(tempfile.mkdtemp())
    >>> _ = (d / "m.json").write_text('{"format": "x/1"}')
    >>> read_json_object(d / "m.json")
    {'format': 'x/1'}
    >>> _ = (d / "m.json").write_text("[1]")
    >>> read_json_object(d / "m.json")
    Traceback (most recent call last):
    ...
    suspension_core.errors.ArtifactError: ...m.json: expected a JSON object, found list
    """
    p = Path(path)
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ArtifactError(f"{p}: cannot read ({exc.strerror or exc}){missing_hint}") from None
    except UnicodeDecodeError as exc:
        raise ArtifactError(f"{p}: not valid JSON (not UTF-8: {exc.reason} at byte {exc.start})") from None
    except (ValueError, RecursionError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ArtifactError(f"{p}: not valid JSON ({first})") from None
    if not isinstance(doc, dict):
        raise ArtifactError(f"{p}: expected a JSON object, found {type(doc).__name__}")
    return doc
