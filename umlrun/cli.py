"""The command line of ``scripts/uml-run``: ``uml-run [--mem 1G] [--timeout S] [--fd] [--iface NAME]
[--kernel PATH] [--keep] [-v | -q] -- CMD ARGS...`` runs CMD through :func:`umlrun.runner.run` and exits
with its status.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from collections.abc import Sequence

from umlrun.guest import EXIT_RUNNER_FAILED
from umlrun.host import INSTALL_HINT, UmlNotInstalled
from umlrun.runner import EXIT_TIMEOUT, run

__all__ = ["main"]

log = logging.getLogger(__name__)


def _set_child_subreaper() -> None:
    """Become a child subreaper so orphaned UML helpers are reparented to (and reaped by) us."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(36, 1, 0, 0, 0)  # PR_SET_CHILD_SUBREAPER
    except (OSError, AttributeError):
        pass


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point of ``scripts/uml-run``.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name (default ``sys.argv[1:]``).

    Returns
    -------
    int
        The command's exit status, or the runner's own failure status.
    """
    parser = argparse.ArgumentParser(
        prog="uml-run",
        description="Run CMD inside a user-mode Linux kernel with a SocketCAN vcan0 (host fs, same venv).",
        epilog=f"Exit status: CMD's; {EXIT_TIMEOUT} on timeout; {EXIT_RUNNER_FAILED} when UML failed. "
               f"Needs Debian's user-mode-linux, kmod, iproute2 and gcc ({INSTALL_HINT}).",
    )
    parser.add_argument("--mem", default="1G", help="guest memory (default %(default)s)")
    parser.add_argument("--timeout", type=float, default=None, metavar="S", help="seconds for the whole run")
    parser.add_argument("--fd", action="store_true", help="CAN FD: create vcan0 with MTU 72")
    parser.add_argument("--iface", default="vcan0", help="vcan interface name (default %(default)s)")
    parser.add_argument("--kernel", default=None, help="UML kernel (default: linux.uml on PATH)")
    parser.add_argument("--keep", action="store_true", help="keep the temp dir (init script, console log)")
    verbosity = parser.add_mutually_exclusive_group()
    verbosity.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    verbosity.add_argument("-q", "--quiet", action="store_true", help="only errors from the runner")
    parser.add_argument("command", nargs=argparse.REMAINDER, metavar="-- CMD ARGS...")
    args = parser.parse_args(argv)
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        parser.error("no command given: expected 'uml-run [options] -- CMD ARGS...'")
    level = logging.DEBUG if args.verbose else logging.ERROR if args.quiet else logging.INFO
    logging.basicConfig(level=level, format="uml-run: %(message)s", stream=sys.stderr)
    _set_child_subreaper()

    def _terminate(signum: int, _frame: object) -> None:
        # Unwind through run()'s cleanup (kill the UML process group, remove the temp dir).
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, _terminate)
    signal.signal(signal.SIGHUP, _terminate)
    try:
        result = run(command, mem=args.mem, timeout=args.timeout, fd=args.fd, iface=args.iface,
                     kernel=args.kernel, keep_dir=args.keep)
    except UmlNotInstalled as exc:
        log.error("%s", exc)
        return EXIT_RUNNER_FAILED
    except ValueError as exc:
        parser.error(str(exc))
    except KeyboardInterrupt:
        log.error("interrupted; UML process group killed")
        return 130
    return result.returncode


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
