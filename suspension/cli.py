"""The ``suspension`` console script: one thin subcommand per pipeline stage.

Each subcommand lives in ``suspension/commands/<name>.py`` and exposes ``register(subparsers)``,
which adds its parser and sets ``func(args) -> int``.  Errors of the project's own tree are printed
as one line on stderr with their exit code (:data:`EXIT_CODES`); a file-system error on a path the
user gave (``OSError``) is bad input too; ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import re
import sys

from suspension import __version__
from suspension.busargs import bus_session
from suspension_core.errors import SuspensionError

__all__ = ["main", "COMMANDS", "EXIT_CODES", "plain_text"]

#: subcommand modules, in the order of the pipeline
COMMANDS = ["init", "synth", "certify", "export", "hil", "faults", "sweep", "campaign", "report", "demo", "bus"]

#: exit status -> meaning (the table of :mod:`suspension_core.errors`, shown by ``suspension --help``)
EXIT_CODES = {
    0: "success",
    1: "internal error (a bug: please report the traceback shown by --debug)",
    2: "bad input: a configuration, an argument, a path or an artifact (gain.json) was refused; "
       "an infeasible design specification",
    4: "a certificate check or a verification failed",
    5: "a bus / transport problem (CAN interface missing, timeout)",
    130: "interrupted (Ctrl-C)",
}


#: reST roles of the docstrings the help is made from: ``:func:`~a.b``` -> ``b``, ``:mod:`a.b``` -> ``a.b``
_ROLE = re.compile(r":[a-z]+:`(~?)([^`<]*?)(?:\s*<[^`>]*>)?`")
_LITERAL = re.compile(r"``([^`]+)``")


def plain_text(text: str | None) -> str | None:
    """``text`` (a docstring or a help string, reST) as a terminal shows it: roles and literals unmarked.

    Examples
    --------
    >>> plain_text("``suspension synth``: see :func:`~synthesis.pipeline.synthesize` and :mod:`codegen.export`")
    'suspension synth: see synthesize and codegen.export'
    """
    if not text:
        return text
    text = _ROLE.sub(lambda m: m.group(2).rsplit(".", 1)[-1] if m.group(1) else m.group(2), text)
    return _LITERAL.sub(r"\1", text)


def _plain_help(p: argparse.ArgumentParser) -> None:
    """Every description, epilog and option help of ``p`` and its subcommands as plain text."""
    p.description, p.epilog = plain_text(p.description), plain_text(p.epilog)
    for a in p._actions:
        if a.help not in (None, argparse.SUPPRESS):
            a.help = plain_text(a.help)
        if isinstance(a, argparse._SubParsersAction):
            for choice in a._choices_actions:
                choice.help = plain_text(choice.help)
            for sp in a.choices.values():
                _plain_help(sp)


def _parser() -> argparse.ArgumentParser:
    epilog = "exit codes:\n" + "\n".join(f"  {k:<4} {v}" for k, v in EXIT_CODES.items())
    p = argparse.ArgumentParser(prog="suspension", description=__doc__.splitlines()[0], epilog=epilog,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    p.add_argument("--debug", action="store_true", help="show tracebacks and debug logging")
    p.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            mod = importlib.import_module(f"suspension.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"suspension.commands.{name}":
                continue  # not built yet
            raise
        mod.register(sub)
    _plain_help(p)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the process exit status."""
    parser = _parser()
    args = parser.parse_args(argv)
    level = logging.DEBUG if args.debug else (logging.WARNING if args.quiet else logging.INFO)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    if not args.debug:
        for noisy in ("matplotlib", "PIL", "can", "cvxpy"):
            logging.getLogger(noisy).setLevel(max(level, logging.WARNING))
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        with bus_session(args):     # the bus options (-i/-c/-b, --allow-hardware) of the commands that have them
            return int(args.func(args) or 0)
    except SuspensionError as exc:
        if args.debug:
            raise
        one_line = " ".join(str(exc).split())   # never more than one line, whatever a message holds
        print(f"suspension {args.command}: error: {type(exc).__name__}: {one_line}", file=sys.stderr)
        return exc.exit_code
    except OSError as exc:   # a path the user gave: unwritable, a directory for a file, a full disk, ...
        if args.debug or getattr(exc, "filename", None) is None:
            raise                # no path: not the user's input, a bug (exit 1 with the traceback)
        print(f"suspension {args.command}: error: {type(exc).__name__}: {str(exc.filename)!r}: "
              f"{exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"suspension {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
