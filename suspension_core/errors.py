"""The project's exception tree.

Every error a user can act on derives from :class:`SuspensionError` and, where one fits, from the
matching builtin (as python-can does with ``CanTimeoutError(CanError, TimeoutError)``), so callers
can catch either.  The CLI prints ``str(err)`` as one line and exits with ``err.exit_code``.

Exit codes
----------
0  success
1  internal error (a bug: please report the traceback shown by ``--debug``)
2  bad input: a configuration, an argument, a path or an artifact that was refused (a gain.json that is
   corrupt, edited, of another format, or made for another spec or DBC; an output directory that
   cannot be written); an infeasible design specification is bad input too: exit 2, no gain written
4  a certificate check or a verification failed
5  a bus / transport problem (CAN interface missing, timeout)
130 interrupted (Ctrl-C)
"""

from __future__ import annotations

__all__ = [
    "SuspensionError",
    "ConfigError",
    "ArtifactError",
    "InfeasibleSpecError",
    "SolverError",
    "CertificateError",
    "BusError",
    "BusTimeoutError",
    "SignalRangeError",
    "FixedPointError",
    "GainOverflowError",
    "ToolchainError",
]


class SuspensionError(Exception):
    """Base of every error raised on purpose by this project."""

    exit_code = 1


class ConfigError(SuspensionError, ValueError):
    """A configuration file or a command-line value was refused."""

    exit_code = 2


class ArtifactError(SuspensionError, ValueError):
    """A file written by an earlier stage (gain.json, a DBC, generated C) is missing, corrupt or mismatched."""

    exit_code = 2


class InfeasibleSpecError(SuspensionError):
    """The design specification admits no controller; names the constraint set that made it so."""

    exit_code = 2


class SolverError(SuspensionError, RuntimeError):
    """The numerical solver failed for a reason other than a proven infeasibility."""

    exit_code = 4


class CertificateError(SuspensionError):
    """An independent check refused a controller (norm above its certificate, instability, ...)."""

    exit_code = 4


class BusError(SuspensionError, OSError):
    """A CAN bus could not be opened or used."""

    exit_code = 5


class BusTimeoutError(BusError, TimeoutError):
    """No frame arrived in time."""


class SignalRangeError(SuspensionError, ValueError):
    """A physical value lies outside the range its CAN signal can carry."""

    exit_code = 2


class FixedPointError(SuspensionError, ValueError):
    """A fixed-point format cannot represent a value or would overflow."""

    exit_code = 2


class GainOverflowError(FixedPointError):
    """A gain coefficient does not fit its fixed-point format."""


class ToolchainError(SuspensionError, RuntimeError):
    """A compiler is missing or refused the generated code (one line: the tool and its first error)."""

    exit_code = 2
