"""Run a command inside a user-mode Linux (UML) kernel that has a SocketCAN ``vcan0``.

The host kernel of the development machines and of CI has no CAN support, so
real SocketCAN is exercised inside Debian's ``user-mode-linux`` kernel.  The
UML kernel boots with the host's root filesystem mounted through ``hostfs``
(so the project's virtual environment works unchanged inside), a generated
init script loads the CAN modules, creates ``vcan0``, runs the command and
powers the kernel off.

How results come back
---------------------
UML's console is the only channel the kernel itself offers, and it carries
kernel boot messages.  The runner therefore never uses it for the command:

* the command's stdout and stderr are redirected by the init script to files
  in a private temporary directory on ``hostfs``; ``hostfs`` writes through to
  the host file immediately, so the host tails those files while the kernel
  runs and copies new bytes to the caller's stdout/stderr (live output, no
  boot noise);
* the exit status is written by the init script to ``status`` in the same
  directory (atomically, via a rename) before the kernel is halted;
* the console (kernel messages) goes to ``console.log`` and is only shown
  when something went wrong.

The UML kernel runs in its own process group; when it exits, times out or
the caller is interrupted, the whole group is killed and reaped, and the
temporary directory is removed.

The runner's parts by job: :mod:`umlrun.host` (locating the kernel, modules and tools),
:mod:`umlrun.xstate` (the XSAVE shim for AVX-512/AMX hosts), :mod:`umlrun.guest` (the init script and the
guest's environment), this module (booting, live output, the result, cleanup) and :mod:`umlrun.cli`
(``scripts/uml-run``).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import BinaryIO

from umlrun.guest import EXIT_RUNNER_FAILED, guest_env, render_init
from umlrun.host import UmlError, discover
from umlrun.xstate import build_xstate_shim

__all__ = ["EXIT_TIMEOUT", "UmlResult", "group_alive", "run"]

log = logging.getLogger(__name__)

#: Exit status reported when the command did not finish within the timeout
#: (the same as coreutils ``timeout``).
EXIT_TIMEOUT = 124

_SIZE = re.compile(r"^(\d+)([KMG]?)$", re.IGNORECASE)


@dataclasses.dataclass(frozen=True)
class UmlResult:
    """Outcome of :func:`run`.

    Attributes
    ----------
    returncode : int
        The command's exit status (``128 + N`` when killed by signal N),
        :data:`EXIT_TIMEOUT` on timeout, :data:`umlrun.guest.EXIT_RUNNER_FAILED` when the
        kernel or init failed before reporting a status.
    stdout, stderr : bytes or None
        The command's output when captured, else ``None`` (it was streamed).
    boot_s : float or None
        Host wall time from starting ``linux.uml`` until the guest was ready
        to run the command (modules loaded, ``vcan0`` up).
    guest_boot_s : float or None
        Guest uptime at that point (kernel's own view of boot time).
    total_s : float
        Host wall time for the whole run, halt included.
    timed_out : bool
        Whether the timeout expired.
    console : str
        The kernel console log (boot messages), for diagnostics.
    pgid : int
        Process group the UML kernel ran in (killed and reaped on return).
    workdir : pathlib.Path
        The temporary directory used (removed unless ``keep_dir``).
    """

    returncode: int
    stdout: bytes | None
    stderr: bytes | None
    boot_s: float | None
    guest_boot_s: float | None
    total_s: float
    timed_out: bool
    console: str
    pgid: int
    workdir: Path


def _parse_size(mem: str) -> int:
    """Return ``mem`` (``"1G"``, ``"512M"``, ``"65536K"``) in bytes."""
    m = _SIZE.match(mem.strip())
    if not m:
        raise ValueError(f"mem={mem!r}: expected a size such as '512M' or '1G'")
    scale = {"": 1, "K": 1 << 10, "M": 1 << 20, "G": 1 << 30}[m.group(2).upper()]
    size = int(m.group(1)) * scale
    if size < 64 << 20:
        raise ValueError(f"mem={mem!r}: expected at least 64M for a UML guest")
    return size


class _Tail(threading.Thread):
    """Copy bytes appended to ``path`` to ``sink`` until stopped, then drain."""

    def __init__(self, path: Path, sink: BinaryIO) -> None:
        super().__init__(daemon=True, name=f"uml-tail-{path.name}")
        self.path, self.sink = path, sink
        self.stop = threading.Event()

    def run(self) -> None:
        fh = None
        try:
            while True:
                stopping = self.stop.is_set()
                if fh is None and self.path.exists():
                    fh = self.path.open("rb")
                if fh is not None:
                    while chunk := fh.read(65536):
                        self.sink.write(chunk)
                        self.sink.flush()
                if stopping:
                    return
                self.stop.wait(0.05)
        finally:
            if fh is not None:
                fh.close()


def _kill_group(pgid: int) -> None:
    """SIGKILL every process of group ``pgid`` and reap those that are our children."""
    try:
        os.killpg(pgid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        try:
            pid, _ = os.waitpid(-pgid, os.WNOHANG)
        except ChildProcessError:
            break
        if pid == 0:
            time.sleep(0.01)
    # UML's helper threads are not our children: after their parent dies they are re-parented and
    # may take a moment to die under load.  Wait (and re-signal) until none is left.
    while time.monotonic() < deadline and group_alive(pgid):
        try:
            os.killpg(pgid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            break
        time.sleep(0.02)


def group_alive(pgid: int) -> list[int]:
    """Return the PIDs of live (non-zombie) processes in process group ``pgid``.

    Parameters
    ----------
    pgid : int
        Process group id, e.g. :attr:`UmlResult.pgid`.

    Returns
    -------
    list of int
    """
    alive = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        if int(fields[2]) == pgid and fields[0] != "Z":
            alive.append(int(entry.name))
    return alive


def run(
    command: Sequence[str],
    *,
    mem: str = "1G",
    timeout: float | None = None,
    fd: bool = False,
    iface: str = "vcan0",
    cwd: str | os.PathLike[str] | None = None,
    env: Mapping[str, str] | None = None,
    capture: bool = False,
    stdout: BinaryIO | None = None,
    stderr: BinaryIO | None = None,
    kernel: str | os.PathLike[str] | None = None,
    xstate_shim: bool | None = None,
    keep_dir: bool = False,
) -> UmlResult:
    """Boot a UML kernel with ``vcan0``, run ``command`` inside and return its result.

    Parameters
    ----------
    command : sequence of str
        Command and arguments, resolved with the guest's PATH (the caller's,
        with the running virtual environment's ``bin`` added).
    mem : str
        Guest memory, e.g. ``"1G"``.
    timeout : float, optional
        Seconds for the whole run (boot included); on expiry the UML process
        group is killed and ``returncode`` is :data:`EXIT_TIMEOUT`.
    fd : bool
        Create ``vcan0`` with MTU 72 (CAN FD capable); otherwise MTU 16
        (classic CAN only).
    iface : str
        Name of the vcan interface.
    cwd : path-like, optional
        Working directory inside the guest (default: the current one).
    env : mapping, optional
        Environment for the command (default: ``os.environ``).
    capture : bool
        Return stdout/stderr as bytes instead of streaming them.
    stdout, stderr : binary file, optional
        Where streamed output goes (default: ``sys.stdout.buffer`` /
        ``sys.stderr.buffer``); ignored with ``capture=True``.
    kernel : path-like, optional
        UML kernel executable (default ``linux.uml``).
    xstate_shim : bool, optional
        Preload the XSAVE-size shim (default: on x86-64 when a C compiler is
        available).
    keep_dir : bool
        Keep the temporary directory (init script, console log) for debugging.

    Returns
    -------
    UmlResult

    Raises
    ------
    UmlNotInstalled
        When ``linux.uml``, the CAN modules or ``ip`` are missing.
    ValueError
        For an empty command, a bad ``mem`` or a non-positive ``timeout``.
    """
    command = [os.fspath(c) for c in command]
    if not command:
        raise ValueError("command is empty: expected a program and its arguments")
    mem_bytes = _parse_size(mem)
    if timeout is not None and timeout <= 0:
        raise ValueError(f"timeout={timeout!r}: expected a positive number of seconds")
    if not re.fullmatch(r"[A-Za-z0-9_.-]{1,15}", iface):
        raise ValueError(f"iface={iface!r}: expected an interface name of 1-15 characters [A-Za-z0-9_.-]")
    setup = discover(kernel)
    shim = build_xstate_shim() if xstate_shim in (None, True) else None
    if xstate_shim is True and shim is None:
        raise UmlError("xstate_shim=True but the shim could not be built (x86-64 host with cc needed)")
    workdir_cwd = os.path.abspath(os.fspath(cwd) if cwd is not None else os.getcwd())
    if not os.path.isdir(workdir_cwd):
        raise ValueError(f"cwd={workdir_cwd!r}: expected an existing directory")

    out_sink = None if capture else (stdout or sys.stdout.buffer)
    err_sink = None if capture else (stderr or sys.stderr.buffer)
    workdir = Path(tempfile.mkdtemp(prefix="uml-run-"))
    try:
        (workdir / "env.sh").write_text(
            "".join(f"{k}={shlex.quote(v)}\n" for k, v in sorted(guest_env(env).items()))
        )
        init = workdir / "init"
        init.write_text(render_init(setup, workdir, command, cwd=workdir_cwd, iface=iface, fd=fd))
        init.chmod(0o755)
        (workdir / "uml").mkdir()
        host_env = dict(os.environ)
        if shim is not None:
            host_env["LD_PRELOAD"] = " ".join(filter(None, [str(shim), host_env.get("LD_PRELOAD", "")]))
        try:
            shm = os.statvfs("/dev/shm")
            shm_ok = shm.f_bavail * shm.f_frsize >= mem_bytes
        except OSError:
            shm_ok = False
        host_env["TMPDIR"] = "/dev/shm" if shm_ok else str(workdir)  # backing file of guest memory
        argv = [
            str(setup.kernel), f"mem={mem}", "root=/dev/root", "rootfstype=hostfs", "rootflags=/", "rw",
            f"init={init}", f"uml_dir={workdir / 'uml'}", "umid=uml-run", "con=null", "con0=null,fd:1",
            "quiet",
        ]
        log.debug("booting: %s", shlex.join(argv))
        console_path = workdir / "console.log"
        tails: list[_Tail] = []
        t0 = time.monotonic()
        boot_s = None
        timed_out = False
        with console_path.open("wb") as console:
            proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=console, stderr=subprocess.STDOUT,
                                    env=host_env, start_new_session=True)
        try:
            if not capture:
                assert out_sink is not None and err_sink is not None   # not capture
                tails = [_Tail(workdir / "stdout", out_sink), _Tail(workdir / "stderr", err_sink)]
                for t in tails:
                    t.start()
            deadline = None if timeout is None else t0 + timeout
            while proc.poll() is None:
                if boot_s is None and (workdir / "ready").exists():
                    boot_s = time.monotonic() - t0
                if deadline is not None and time.monotonic() > deadline:
                    timed_out = True
                    log.error("timeout: %s did not finish within %.1f s; killing the UML process group",
                              shlex.join(command), timeout)
                    break
                time.sleep(0.01)
        finally:
            _kill_group(proc.pid)
            proc.wait()
            for t in tails:
                t.stop.set()
            for t in tails:
                t.join()
        total_s = time.monotonic() - t0
        console_text = console_path.read_text(errors="replace")
        if boot_s is None and (workdir / "ready").exists():
            boot_s = total_s
        guest_boot_s = None
        if (workdir / "ready").exists():
            guest_boot_s = float((workdir / "ready").read_text().split()[0])
        status_path = workdir / "status"
        init_log = (workdir / "init.log").read_text(errors="replace") if (workdir / "init.log").exists() else ""
        if timed_out:
            returncode = EXIT_TIMEOUT
        elif status_path.exists():
            returncode = int(status_path.read_text().strip())
            if returncode == EXIT_RUNNER_FAILED and not (workdir / "ready").exists():
                log.error("UML init failed before running the command:\n%s", init_log.strip())
        else:
            returncode = EXIT_RUNNER_FAILED
            hint = ""
            if "ptrace set fp regs failed" in console_text:
                hint = " (host XSAVE area larger than UML's: the XSAVE shim is needed; install gcc: .ci/install-uml)"
            tail = "\n".join(console_text.splitlines()[-25:])
            log.error("UML kernel exited with %s without reporting the command's status%s; "
                      "init log:\n%s\nlast console lines:\n%s", proc.returncode, hint, init_log.strip(), tail)
        leftovers = group_alive(proc.pid)
        if leftovers:
            log.warning("UML processes still alive after cleanup: %s", leftovers)
        if init_log.strip() and returncode != EXIT_RUNNER_FAILED:
            log.debug("init log:\n%s", init_log.strip())
        out_b = (workdir / "stdout").read_bytes() if capture and (workdir / "stdout").exists() else None
        err_b = (workdir / "stderr").read_bytes() if capture and (workdir / "stderr").exists() else None
        if capture:
            out_b = out_b or b""
            err_b = err_b or b""
        log.info("UML %s: boot %s (guest uptime %s), total %.2f s, exit %d",
                 setup.version, f"{boot_s:.2f} s" if boot_s is not None else "n/a",
                 f"{guest_boot_s:.2f} s" if guest_boot_s is not None else "n/a", total_s, returncode)
        return UmlResult(returncode=returncode, stdout=out_b, stderr=err_b, boot_s=boot_s,
                         guest_boot_s=guest_boot_s, total_s=total_s, timed_out=timed_out, console=console_text,
                         pgid=proc.pid, workdir=workdir)
    finally:
        if keep_dir:
            log.info("kept %s", workdir)
        else:
            shutil.rmtree(workdir, ignore_errors=True)


