"""The firmware node of a HIL run: the ECU side, fed only by CAN frames.

The same node runs in three places:

* in the runner's own thread (lockstep over the in-process virtual bus: :class:`LockstepServer`
  is stepped by the runner, one sensor frame at a time);
* in a thread beside the real-time plant loop (real-time mode over the virtual bus:
  :func:`serve_realtime`);
* in a **separate process** over SocketCAN (``python -m hil.firmware_node``; the runner starts it
  for ``--bus socketcan:<if>``), in either mode.

Lockstep: the node waits for the ``PlantSensors`` frame of step ``k`` and ticks at virtual time
``k Ts``.  Real time: the node is *frame-triggered* (it ticks as soon as a sensor frame arrives, at
its own wall-clock time) with a watchdog: without a sensor frame for 1.5 Ts it ticks anyway, every Ts,
so that the firmware's timeout and fail-safe logic runs exactly as on an ECU whose sensor frames stop.

The process protocol: the node opens its bus, prints ``READY`` on stdout, serves ``--steps`` sensor
frames (or until it sees none for ``--idle`` seconds), then writes its :class:`~firmware_model.loop.LoopStatus`
as JSON to ``--status`` and exits 0.  SIGTERM / SIGINT stop it cleanly (status written, exit 130).

Examples
--------
::

    suspension export --gain build/pang2019_II/gain.json --no-arm
    python -m hil.firmware_node --design build/pang2019_II --bus socketcan:vcan0 \\
        --mode lockstep --steps 3000 --status /tmp/fw.json
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import can

from firmware_model.firmware import FIRMWARE_IMPLS
from suspension_core.errors import BusError, BusTimeoutError, SuspensionError

__all__ = ["LockstepServer", "FirmwareProcess", "serve_lockstep", "serve_realtime", "status_dict", "load_firmware",
           "main", "node_parser", "run_node", "READY_LINE", "WATCHDOG_FACTOR"]

log = logging.getLogger(__name__)

#: printed on stdout by the node process once its bus is open
READY_LINE = "READY"
#: real time: tick without a sensor frame after this many periods of silence (then every period)
WATCHDOG_FACTOR = 1.5


def status_dict(fw: Any) -> dict[str, Any]:
    """The firmware loop's counters, JSON-ready (``mode`` by name)."""
    from can_bus.frames import CtrlMode

    st = asdict(fw.status)
    st["mode"] = CtrlMode(st["mode"]).name
    return st


def load_firmware(design: str | Path, impl: str = "replica", build_dir: str | Path | None = None) -> Any:
    """The firmware of an export: ``design`` is the export folder or its design file, a fixed gain's
    ``fixedpoint.json`` (:func:`codegen.export.load_export`) or a speed schedule's ``schedule_fixedpoint.json``
    (:func:`codegen.export_schedule.load_schedule_export`; a folder is the schedule's when it holds that file and
    no ``fixedpoint.json``).  The HIL runner hands its node the one it loaded
    (:meth:`codegen.export.LoadedDesign.design_file`,
    :meth:`codegen.export_schedule.LoadedScheduledDesign.design_file`).

    Parameters
    ----------
    impl : {"replica", "c"}
        ``replica``: :class:`~firmware_model.loop.FirmwareLoop`; ``c``: the generated C loop, rendered
        and compiled into ``build_dir`` (:class:`~firmware_model.c_loop.CFirmwareLoop`).
    build_dir : path, optional
        where the C is rendered and built (``impl="c"`` only); default: the per-user build cache
        (:func:`firmware_model.c_core.cached_library`), so that it is compiled once per design.
    """
    from codegen.export import FIXEDPOINT_FILE, load_fixed_point
    from codegen.export_schedule import SCHEDULE_FIXEDPOINT_FILE, load_schedule_export

    p = Path(design)
    scheduled = p.name == SCHEDULE_FIXEDPOINT_FILE if not p.is_dir() else \
        (p / SCHEDULE_FIXEDPOINT_FILE).is_file() and not (p / FIXEDPOINT_FILE).exists()
    fp = load_schedule_export(p).design if scheduled else load_fixed_point(p)
    from firmware_model.firmware import firmware_loop

    return firmware_loop(fp, impl, build_dir)


class LockstepServer:
    """Lockstep firmware: wait for the sensor frame of step ``k``, tick at ``k Ts``, send.

    Parameters
    ----------
    fw : FirmwareLoop
    bus : can.BusABC
    timeout_s : float
        wall-clock wait for a sensor frame before :class:`~suspension_core.errors.BusTimeoutError`.
    """

    def __init__(self, fw: Any, bus: can.BusABC, timeout_s: float = 2.0) -> None:
        self.fw, self.bus, self.timeout_s = fw, bus, timeout_s
        self.id_sensors = fw.codec.db.get_message_by_name("PlantSensors").frame_id
        #: ``tx_filter(k, frames) -> frames``: what of a tick's output reaches the bus (fault injection)
        self.tx_filter: Callable[[int, list[can.Message]], list[can.Message]] | None = None

    def step(self, k: int, t: float) -> None:
        """Serve step ``k`` (virtual time ``t``).

        Everything up to the sensor frame, which the plant sends last in a step, is this step's
        input.  The tick's frames are sent ``CtrlStatus`` first, ``ActuatorCmd`` last, so that the
        plant, too, has all of a tick's frames once it has the one it waits for (no polling for
        stragglers: each poll is a system call, and system calls are what a SocketCAN round trip
        inside user-mode Linux costs).  In virtual time the order within a tick changes nothing else.
        """
        bus = self.bus
        ids = self.id_sensors
        timeout = self.timeout_s
        frames: list[can.Message] = []
        while True:
            msg = bus.recv(timeout=timeout)   # any frame resets the wait: a live but silent plant still times out
            if msg is None:
                raise BusTimeoutError(f"step {k}: the firmware got no PlantSensors within {timeout} s")
            frames.append(msg)
            if msg.arbitration_id == ids:
                break
        out = self.fw.tick(t, frames)
        if self.tx_filter is not None:
            out = self.tx_filter(k, out)
        for m in reversed(out):
            bus.send(m)


def serve_lockstep(fw: Any, bus: can.BusABC, steps: int, Ts: float, *, timeout_s: float = 2.0,
                   should_stop: Callable[[], bool] = lambda: False) -> int:
    """Serve ``steps`` lockstep steps; returns the number served."""
    srv = LockstepServer(fw, bus, timeout_s)
    k = 0
    while k < steps and not should_stop():
        srv.step(k, k * Ts)
        k += 1
    return k


def serve_realtime(fw: Any, bus: can.BusABC, *, steps: int | None = None, idle_s: float = 1.0,
                   should_stop: Callable[[], bool] = lambda: False,
                   clock: Callable[[], float] = time.perf_counter) -> int:
    """Frame-triggered real-time firmware with a watchdog tick; returns the number of sensor frames served.

    Parameters
    ----------
    fw : FirmwareLoop
    bus : can.BusABC
    steps : int, optional
        stop after this many sensor-triggered ticks.
    idle_s : float
        stop after this long without any frame once the first one was seen (the plant has gone).
    should_stop : callable
        polled at least every period.
    clock : callable
        the node's own clock (s); tick times are ``clock() - clock at start``.
    """
    Ts = fw.Ts
    ids = fw.codec.db.get_message_by_name("PlantSensors").frame_id
    t0 = clock()
    frames: list[can.Message] = []
    served = 0
    seen = False
    last_frame = t0
    watchdog: float | None = None     # next watchdog tick (only once the first sensor frame came)
    while not should_stop() and (steps is None or served < steps):
        now = clock()
        wait = Ts if watchdog is None else max(0.0, watchdog - now)
        msg = bus.recv(timeout=wait)
        now = clock()
        if msg is None:
            if seen and now - last_frame > idle_s:
                break
            if watchdog is not None and now >= watchdog:
                for m in fw.tick(now - t0, frames):
                    bus.send(m)
                frames = []
                watchdog += Ts
            continue
        seen = True
        last_frame = now
        frames.append(msg)
        if msg.arbitration_id != ids:
            continue
        while True:
            more = bus.recv(timeout=0.0)
            if more is None:
                break
            frames.append(more)
        for m in fw.tick(now - t0, frames):
            try:
                bus.send(m)
            except can.CanError as exc:
                log.warning("send of 0x%X failed: %s", m.arbitration_id, exc)
        frames = []
        served += 1
        watchdog = now + WATCHDOG_FACTOR * Ts
    return served


# ------------------------------------------------------------------------------------------- process
class FirmwareProcess:
    """The firmware node as a separate process (``python -m hil.firmware_node``), for SocketCAN runs.

    Parameters
    ----------
    design : path
        the firmware's ``fixedpoint.json`` (or its export folder): :func:`load_firmware`.
    bus : str
        the bus specification the node opens (``socketcan:<if>``).
    mode : {"lockstep", "realtime"}
    steps : int
        sensor frames to serve.
    workdir : path
        where the node writes its status (``firmware_status.json``) and its stderr.
    lockstep_timeout_s : float
        lockstep: the node's wait for a sensor frame.
    impl : {"replica", "c"}
        the firmware the node runs (:data:`FIRMWARE_IMPLS`).
    """

    def __init__(self, design: str | Path, bus: str, mode: str, steps: int, workdir: str | Path,
                 lockstep_timeout_s: float = 2.0, impl: str = "replica") -> None:
        self.workdir = Path(workdir)
        self.status_path = self.workdir / "firmware_status.json"
        self.stderr_path = self.workdir / "firmware_stderr.txt"
        self.argv = [sys.executable, "-m", "hil.firmware_node", "--design", str(Path(design).resolve()), "--bus", bus,
                     "--mode", mode, "--steps", str(int(steps)), "--timeout", repr(float(lockstep_timeout_s)),
                     "--status", str(self.status_path), "--impl", impl]
        self.proc: subprocess.Popen[str] | None = None
        self._err: Any = None

    def start(self, timeout_s: float = 60.0) -> None:
        """Start the node and wait until it has opened its bus (its ``READY`` line)."""
        import os
        import select

        root = Path(__file__).resolve().parent.parent
        env = dict(os.environ)
        env["PYTHONPATH"] = str(root) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self._err = open(self.stderr_path, "w", encoding="utf-8")
        self.proc = subprocess.Popen(self.argv, stdout=subprocess.PIPE, stderr=self._err, stdin=subprocess.DEVNULL,
                                     text=True, env=env, cwd=root)
        deadline = time.monotonic() + timeout_s
        assert self.proc.stdout is not None
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self.kill()
                raise BusError(f"firmware node did not open {self.argv[6]} within {timeout_s:g} s")
            ready, _, _ = select.select([self.proc.stdout], [], [], remaining)
            if not ready:
                continue
            line = self.proc.stdout.readline()
            if line.strip() == READY_LINE:
                log.info("firmware node pid %d ready", self.proc.pid)
                return
            if line == "":   # exited before READY
                rc = self.proc.wait()
                self._close_err()
                raise BusError(f"firmware node exited with status {rc} before opening the bus: {self._last_error()}")

    def _close_err(self) -> None:
        if self._err is not None:
            self._err.close()
            self._err = None

    def _last_error(self) -> str:
        try:
            lines = [ln for ln in self.stderr_path.read_text(encoding="utf-8").splitlines() if ln.strip()]
        except OSError:
            return "(no stderr)"
        return lines[-1] if lines else "(no stderr)"

    def finish(self, timeout_s: float = 10.0) -> dict[str, Any]:
        """Wait for the node to finish; returns its status (``status``, ``exit``)."""
        assert self.proc is not None
        try:
            rc = self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()
            raise BusError(f"firmware node did not finish within {timeout_s:g} s of the last step") from None
        finally:
            self._close_err()
        try:
            out = json.loads(self.status_path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            raise BusError(f"firmware node exited with status {rc} and no status: {self._last_error()}") from None
        if rc not in (0, 130):
            raise BusError(f"firmware node exited with status {rc}: {self._last_error()}")
        return out

    def stop(self, timeout_s: float = 5.0) -> dict[str, Any] | None:
        """Ask the node to stop (SIGTERM) and collect its status if it wrote one."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.kill()
        self._close_err()
        try:
            return json.loads(self.status_path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None

    def kill(self) -> None:
        """Kill the node (if running) and reap it."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._close_err()


# ------------------------------------------------------------------------------------------- main
def node_parser(prog: str, description: str, bus_help: str, timeout_help: str) -> argparse.ArgumentParser:
    """The arguments every node process takes (:class:`FirmwareProcess`'s command line)."""
    p = argparse.ArgumentParser(prog=prog, description=description)
    p.add_argument("--design", type=Path, required=True,
                   help="the firmware's export: its folder, fixedpoint.json or schedule_fixedpoint.json "
                        "(`suspension export`)")
    p.add_argument("--bus", required=True, help=bus_help)
    p.add_argument("--steps", type=int, required=True, help="sensor frames to serve")
    p.add_argument("--timeout", type=float, default=2.0, help=timeout_help)
    p.add_argument("--status", type=Path, required=True, help="where to write the final status (JSON)")
    return p


def _parser() -> argparse.ArgumentParser:
    p = node_parser("python -m hil.firmware_node", __doc__.splitlines()[0], "socketcan:<if> or virtual:<name>",
                    "lockstep: wait for a sensor frame, s")
    p.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep")
    p.add_argument("--idle", type=float, default=1.0, help="real time: stop after this long without frames, s")
    p.add_argument("--impl", choices=FIRMWARE_IMPLS, default="replica",
                   help="the firmware: the Python replica or the generated C loop (built beside --status)")
    return p


def run_node(prog: str, status: Path, serve: Callable[[threading.Event, dict[str, Any]], int]) -> int:
    """The frame of a node process: stop on SIGTERM / SIGINT, errors to exit statuses, the status file.

    Parameters
    ----------
    prog : str
        the node's name in its error lines (``<prog>: error: ...``, one line on stderr).
    status : path
        where the final status goes (JSON: ``status``, the firmware's :func:`status_dict`; ``exit``;
        and what ``serve`` put under ``held["extra"]``), written once the firmware was loaded.
    serve : callable
        ``serve(stop, held)``: loads the firmware into ``held["fw"]``, opens the bus, prints
        :data:`READY_LINE`, serves until done or ``stop`` is set; returns the steps served.

    Returns
    -------
    int
        0 done, 130 stopped by a signal (also when the wait for a frame timed out after it),
        1 bus timeout, 2 bad input or another project error.
    """
    from hil.outputs import write_json

    stop = threading.Event()

    def _on_signal(signum, frame):   # the signal handler's signature
        stop.set()

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    held: dict[str, Any] = {}
    rc = 0
    try:
        served = serve(stop, held)
        if stop.is_set():
            rc = 130
        log.info("served %d steps", served)
    except BusTimeoutError as exc:
        if stop.is_set():     # stopped while waiting for a plant that had stopped sending
            rc = 130
        else:
            print(f"{prog}: error: {exc}", file=sys.stderr)
            rc = 1
    except SuspensionError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        rc = 2
    if held.get("fw") is not None:
        write_json(status, {"status": status_dict(held["fw"]), "exit": rc, **held.get("extra", {})})
    return rc


def main(argv: list[str] | None = None) -> int:
    """Entry point of the node process (exit 0 done, 130 stopped by a signal, 1 bus timeout, 2 bad input)."""
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="firmware_node: %(levelname)s: %(message)s")
    if args.steps < 0:
        print(f"firmware_node: error: --steps {args.steps}: expected >= 0", file=sys.stderr)
        return 2

    def serve(stop: threading.Event, held: dict[str, Any]) -> int:
        from can_bus.factory import open_bus

        fw = held["fw"] = load_firmware(args.design, args.impl)
        with open_bus(args.bus) as bus:
            print(READY_LINE, flush=True)
            if args.mode == "lockstep":
                return serve_lockstep(fw, bus, args.steps, fw.Ts, timeout_s=args.timeout, should_stop=stop.is_set)
            return serve_realtime(fw, bus, steps=args.steps, idle_s=args.idle, should_stop=stop.is_set)

    return run_node("firmware_node", args.status, serve)


if __name__ == "__main__":   # pragma: no cover - exercised through the runner's subprocess
    sys.exit(main())
