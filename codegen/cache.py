"""A per-user cache of host builds, keyed by what went into them.

Building the generated C (or any C this project compiles for the host) takes about half a second; a HIL
run with the C firmware, repeated over a fault campaign or a report, would pay it every time.
:func:`cached_build` keys a build by the SHA-256 of its inputs (the source texts, the compiler
flags, the compiler's version), builds it once into ``<cache>/<kind>-<key>/`` and hands back the
same folder afterwards.

* ``<cache>`` is ``$SUSPENSION_CACHE`` if set, else ``$XDG_CACHE_HOME/suspension``, else
  ``~/.cache/suspension``.
* A build goes into a temporary sibling folder first and is renamed into place (``os.replace``), so
  concurrent processes (parallel tests, two HIL runs) never see a half-written build; if two race,
  the second rename loses and its copy is removed.

Examples
--------
>>> import tempfile, os
>>> from pathlib import Path
>>> os.environ["SUSPENSION_CACHE"] = tempfile.mkdtemp()
>>> calls = []
>>> def build(d: Path) -> None:
...     calls.append(d); (d / "out.txt").write_text("built")
>>> a = cached_build("demo", ["int x;"], build)
>>> b = cached_build("demo", ["int x;"], build)
>>> a == b, len(calls), (a / "out.txt").read_text()
(True, 1, 'built')
>>> _ = os.environ.pop("SUSPENSION_CACHE")
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import uuid
from collections.abc import Callable, Iterable, Sequence
from functools import lru_cache
from pathlib import Path

__all__ = ["cache_root", "cached_build", "compiler_version"]

log = logging.getLogger(__name__)


def cache_root() -> Path:
    """The cache folder (not created here): ``$SUSPENSION_CACHE``, ``$XDG_CACHE_HOME/suspension`` or
    ``~/.cache/suspension``."""
    env = os.environ.get("SUSPENSION_CACHE")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "suspension"


def compiler_version(cc: str | Sequence[str]) -> str:
    """``<cc> --version``'s first line ('' when it cannot be run: the build itself then reports why); ``cc`` is
    a program or an argument list (:func:`codegen.build.host_compiler`).  Asked once per compiler."""
    return _version((cc,) if isinstance(cc, str) else tuple(cc))


@lru_cache(maxsize=8)
def _version(argv: tuple[str, ...]) -> str:
    try:
        out = subprocess.run([*argv, "--version"], capture_output=True, text=True, timeout=30, check=False).stdout
    except (OSError, subprocess.SubprocessError):
        return ""
    return out.splitlines()[0] if out else ""


def cached_build(kind: str, inputs: Iterable[str], build: Callable[[Path], None]) -> Path:
    """The folder of a build of ``inputs``, made by ``build(folder)`` the first time.

    Parameters
    ----------
    kind : str
        a name for the folder (``<kind>-<16 hex digits of the key>``).
    inputs : iterable of str
        everything the build depends on (source texts, flags, compiler version), in a fixed order.
    build : callable
        ``build(folder)`` writes the build into the empty folder it is given; an exception leaves
        nothing in the cache.

    Returns
    -------
    Path
        the cached build's folder.
    """
    h = hashlib.sha256()
    for part in inputs:
        b = part.encode("utf-8")
        h.update(len(b).to_bytes(8, "little"))
        h.update(b)
    final = cache_root() / f"{kind}-{h.hexdigest()[:16]}"
    if final.is_dir():
        return final
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.with_name(f".{final.name}.tmp-{uuid.uuid4().hex[:8]}")
    tmp.mkdir()
    try:
        build(tmp)
        try:
            os.replace(tmp, final)
            log.debug("built %s", final)
        except OSError:
            if not final.is_dir():   # not a lost race: a real failure
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return final
