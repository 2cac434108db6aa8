"""The ``vcan-up`` command: create and bring up a SocketCAN vcan interface on a kernel that has vcan.

``vcan-up [--fd] [IFACE]`` (default ``vcan0``; ``--fd``: MTU 72) runs the packaged POSIX shell script
``umlrun/vcan_up.sh`` (``ip link``, as root; idempotent) and exits with its status.  Where the kernel has no
CAN, ``uml-run`` (:mod:`umlrun.cli`) gives a real vcan0 inside user-mode Linux instead.  A checkout runs
the same script as ``scripts/vcan-up``.
"""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
from collections.abc import Sequence
from importlib import resources

__all__ = ["main", "SCRIPT"]

#: the packaged script (package data of :mod:`umlrun`)
SCRIPT = "vcan_up.sh"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the packaged ``vcan_up.sh`` with ``argv`` (default ``sys.argv[1:]``); returns its exit status.

    Examples
    --------
    >>> main(["bad name!"])   # refused before anything is touched (its message goes to stderr)
    2
    """
    args = list(sys.argv[1:] if argv is None else argv)
    sh = shutil.which("sh")
    if sh is None:
        print("vcan-up: no POSIX shell (sh) found: vcan-up needs Linux with iproute2", file=sys.stderr)
        return 1
    with resources.as_file(resources.files("umlrun").joinpath(SCRIPT)) as script:
        try:
            status = subprocess.run([sh, str(script), *args], stdin=subprocess.DEVNULL, check=False).returncode
        except KeyboardInterrupt:
            return 128 + signal.SIGINT
    return 128 - status if status < 0 else status


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
