"""Locate what the UML runner needs on the host: the user-mode Linux kernel (``linux.uml``), the CAN modules for
its version and the tools the guest's init script uses (iproute2's ``ip``, kmod's ``insmod``), with the
runner's error tree.

Debian's ``user-mode-linux`` package provides the kernel and the modules; ``.ci/install-uml`` installs it
and the tools (:data:`INSTALL_HINT` names it in every "not installed" error).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import shutil
import subprocess
from pathlib import Path

__all__ = [
    "CAN_MODULES",
    "DEFAULT_KERNEL",
    "INSTALL_HINT",
    "MODULES_ROOT",
    "UmlError",
    "UmlNotInstalled",
    "UmlSetup",
    "discover",
]

log = logging.getLogger(__name__)

INSTALL_HINT = "install user-mode-linux: .ci/install-uml"
DEFAULT_KERNEL = "linux.uml"
MODULES_ROOT = Path("/usr/lib/uml/modules")

#: CAN modules in load order, relative to ``<modules>/<version>/kernel``.
CAN_MODULES: tuple[str, ...] = (
    "net/can/can.ko",
    "net/can/can-raw.ko",
    "net/can/can-bcm.ko",
    "drivers/net/can/dev/can-dev.ko",
    "drivers/net/can/vcan.ko",
)


class UmlError(RuntimeError):
    """The UML runner could not boot the kernel or read the command's result back."""


class UmlNotInstalled(UmlError):
    """``linux.uml``, its CAN modules or a helper tool is missing on the host."""


@dataclasses.dataclass(frozen=True)
class UmlSetup:
    """Host-side paths the runner needs, as found by :func:`discover`.

    Attributes
    ----------
    kernel : pathlib.Path
        The UML kernel executable (``linux.uml``).
    version : str
        Kernel release reported by ``linux.uml --version``.
    modules : tuple of pathlib.Path
        The CAN module files, in load order.
    ip : pathlib.Path
        iproute2's ``ip``.
    insmod : pathlib.Path or None
        kmod's ``insmod``; ``None`` means modules are loaded with
        ``finit_module(2)`` through Python.
    """

    kernel: Path
    version: str
    modules: tuple[Path, ...]
    ip: Path
    insmod: Path | None


def _which(name: str) -> Path | None:
    """Find ``name`` on PATH or in the sbin directories (root tools live there)."""
    path = os.environ.get("PATH", "") + os.pathsep + "/usr/local/sbin:/usr/sbin:/sbin"
    found = shutil.which(name, path=path)
    return Path(os.path.abspath(found)) if found else None  # no resolve(): kmod dispatches on argv[0]


def discover(kernel: str | os.PathLike[str] | None = None) -> UmlSetup:
    """Locate the UML kernel, its CAN modules and the tools the init script uses.

    Parameters
    ----------
    kernel : path-like, optional
        UML kernel executable; default ``$UML_KERNEL`` or ``linux.uml`` on PATH.

    Returns
    -------
    UmlSetup

    Raises
    ------
    UmlNotInstalled
        When the kernel, the modules for its version or ``ip`` are missing.
    """
    name = os.fspath(kernel) if kernel is not None else os.environ.get("UML_KERNEL", DEFAULT_KERNEL)
    kpath = Path(name) if os.sep in name else _which(name)
    if kpath is None or not kpath.is_file() or not os.access(kpath, os.X_OK):
        raise UmlNotInstalled(f"UML kernel {name!r} not found or not executable: {INSTALL_HINT}")
    proc = subprocess.run(
        [str(kpath), "--version"], stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=30
    )
    version = proc.stdout.strip().splitlines()[-1].strip() if proc.stdout.strip() else ""
    candidates = [MODULES_ROOT / version] if version else []
    if not (candidates and candidates[0].is_dir()):
        # Fall back to the only (or newest) installed module tree.
        trees = sorted(p for p in MODULES_ROOT.glob("*") if (p / "kernel").is_dir()) if MODULES_ROOT.is_dir() else []
        if not trees:
            raise UmlNotInstalled(
                f"no UML module tree under {MODULES_ROOT} (kernel {kpath} reports version {version!r}): {INSTALL_HINT}"
            )
        log.warning("no modules for UML version %r; using %s", version, trees[-1])
        candidates = [trees[-1]]
    kdir = candidates[0] / "kernel"
    modules = tuple(kdir / m for m in CAN_MODULES)
    missing = [str(m) for m in modules if not m.is_file()]
    if missing:
        raise UmlNotInstalled(f"CAN modules missing: {', '.join(missing)}: {INSTALL_HINT}")
    ip = _which("ip")
    if ip is None:
        raise UmlNotInstalled(f"'ip' (iproute2) not found on PATH or in /usr/sbin: {INSTALL_HINT}")
    insmod = _which("insmod")
    if insmod is None:
        log.info("insmod (kmod) not found; loading modules with finit_module(2) via Python")
    return UmlSetup(kernel=kpath, version=version or candidates[0].name, modules=modules, ip=ip, insmod=insmod)

