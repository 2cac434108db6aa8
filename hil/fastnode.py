"""The compiled firmware node: the generated C firmware loop served over SocketCAN by C, in its own process.

``python -m hil.firmware_node --impl c`` already runs the generated C loop, but its frames go
through python-can and the Python codec at every step; inside user-mode Linux, where every system
call and every clock read traps into the guest kernel, that costs about 2 ms a step.  This node is
the same firmware (:class:`firmware_model.c_loop.CFirmwareLoop`, the design's generated
``suspension_fw.c``) with the step loop in C (``ls_serve`` in ``hil/csrc/lockstep.c``): it reads
raw frames from its SocketCAN socket up to the ``PlantSensors`` frame of a step, calls
``suspension_fw_tick`` on them and writes the tick's frames (``CtrlStatus`` first, ``ActuatorCmd``
last), two system calls a frame and no clock reads.  python-can opens the bus (its SocketCAN
interface: CAN FD, no own messages) and hands over the socket.

It is the firmware end of :func:`hil.fastlock.run_compiled` over ``socketcan:<if>``, whose plant
end is the compiled engine writing and reading the same socket kind; the two processes exchange
nothing but CAN frames.  The process protocol is :mod:`hil.firmware_node`'s (``READY`` on stdout,
``--steps`` sensor frames, the final :class:`~firmware_model.loop.LoopStatus` as JSON in
``--status``, exit 0 / 130 on SIGTERM / 1 on a bus timeout / 2 on bad input).

Examples
--------
::

    suspension export --gain build/pang2019_I/gain.json --no-arm
    python -m hil.fastnode --design build/pang2019_I --bus socketcan:vcan0 --steps 3000 --status /tmp/fw.json
"""

from __future__ import annotations

import argparse
import ctypes
import errno
import logging
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hil.firmware_node import (
    READY_LINE,
    FirmwareProcess,
    load_firmware,
    node_parser,
    run_node,
)
from suspension_core.errors import BusError, BusTimeoutError, ConfigError, SuspensionError

__all__ = ["CHUNK", "CompiledFirmwareProcess", "main", "serve_compiled", "socket_fd"]

log = logging.getLogger(__name__)

#: steps served per call into C (the stop flag is looked at between two calls)
CHUNK = 1000



def socket_fd(bus: Any, timeout_s: float) -> int:
    """The raw CAN socket of a python-can SocketCAN bus, made blocking with a receive timeout for the C loop.

    Raises
    ------
    ConfigError
        the bus is not a SocketCAN bus (the virtual bus has no socket).
    BusError
        the socket could not be set up (the OS error).
    """
    from hil.engine import load_library

    sock = getattr(bus, "socket", None)
    if sock is None or not hasattr(sock, "fileno"):
        raise ConfigError(f"bus {getattr(bus, 'channel_info', bus)!r}: not a SocketCAN bus (the compiled nodes "
                          "exchange frames over a raw CAN socket)")
    fd = int(sock.fileno())
    ms = max(1, round(1000 * float(timeout_s)))
    rc = load_library().ls_can_prepare(fd, ms)
    if rc < 0:
        import os

        raise BusError(f"SocketCAN socket {fd}: cannot set the receive timeout: {os.strerror(-rc)}")
    return fd


def serve_compiled(fw: Any, bus: Any, steps: int, *, timeout_s: float = 2.0,
                   should_stop: Callable[[], bool] = lambda: False) -> tuple[int, dict[str, int]]:
    """Serve ``steps`` lockstep steps of the C firmware ``fw`` on SocketCAN ``bus``, the loop in C.

    Parameters
    ----------
    fw : CFirmwareLoop
    bus : can.interfaces.socketcan.SocketcanBus
    steps : int
    timeout_s : float
        wait for the next frame before :class:`~suspension_core.errors.BusTimeoutError`.
    should_stop : callable
        looked at every :data:`CHUNK` steps.

    Returns
    -------
    (int, dict)
        the steps served and the node's frame counts (``frames_in``, ``frames_out``, ``dropped``:
        frames beyond the receive buffer of one step, not given to the firmware).

    Raises
    ------
    BusTimeoutError
        no frame within ``timeout_s``.
    BusError
        a read or write on the socket failed.
    """
    import os

    from hil.engine import LS_ERR_BUS, CServe, CServeResult, load_library

    lib = load_library()
    m = fw.codec.db.get_message_by_name("PlantSensors")
    cfg = CServe(fd=socket_fd(bus, timeout_s), sensors_id=m.frame_id, sensors_flags=int(bool(m.is_extended_frame)),
                 fw=fw.state_address, tick=ctypes.cast(fw.lib.suspension_fw_tick, ctypes.c_void_p).value)
    res = CServeResult()
    done = 0
    while done < steps and not should_stop():
        r = lib.ls_serve(ctypes.byref(cfg), ctypes.byref(res), min(steps, done + CHUNK))
        done = int(res.served)
        if r == LS_ERR_BUS:
            err = -int(res.err_rc)
            if err in (errno.EAGAIN, errno.EWOULDBLOCK):   # the socket's receive timeout
                raise BusTimeoutError(f"step {done}: the firmware got no PlantSensors within {timeout_s:g} s")
            raise BusError(f"step {done}: SocketCAN: {os.strerror(err)}")
        if r < 0:   # pragma: no cover - the handle and function were checked above
            raise SuspensionError(f"compiled firmware node: error {r}")
    counts = {"frames_in": int(res.frames_in), "frames_out": int(res.frames_out), "dropped": int(res.dropped)}
    return done, counts


class CompiledFirmwareProcess(FirmwareProcess):
    """:class:`~hil.firmware_node.FirmwareProcess` for this node (``python -m hil.fastnode``, lockstep, the C loop)."""

    def __init__(self, design: str | Path, bus: str, steps: int, workdir: str | Path,
                 lockstep_timeout_s: float = 2.0) -> None:
        super().__init__(design, bus, "lockstep", steps, workdir, lockstep_timeout_s, "c")
        self.argv = [sys.executable, "-m", "hil.fastnode", "--design", str(Path(design).resolve()), "--bus", bus,
                     "--steps", str(int(steps)), "--timeout", repr(float(lockstep_timeout_s)),
                     "--status", str(self.status_path)]


def _parser() -> argparse.ArgumentParser:
    return node_parser("python -m hil.fastnode", __doc__.splitlines()[0], "socketcan:<if>",
                       "wait for the next frame, s")


def main(argv: list[str] | None = None) -> int:
    """Entry point of the node process (exit 0 done, 130 stopped by a signal, 1 bus timeout, 2 bad input)."""
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="fastnode: %(levelname)s: %(message)s")
    if args.steps < 0:
        print(f"fastnode: error: --steps {args.steps}: expected >= 0", file=sys.stderr)
        return 2
    if not args.timeout > 0:
        print(f"fastnode: error: --timeout {args.timeout}: expected > 0 s", file=sys.stderr)
        return 2

    def serve(stop: threading.Event, held: dict[str, Any]) -> int:
        from can_bus.factory import open_bus

        if not args.bus.startswith("socketcan:"):
            raise ConfigError(f"--bus {args.bus!r}: expected socketcan:<if> (the node serves a raw CAN socket)")
        fw = held["fw"] = load_firmware(args.design, "c")
        with open_bus(args.bus) as bus:
            socket_fd(bus, args.timeout)
            print(READY_LINE, flush=True)
            served, frames = serve_compiled(fw, bus, args.steps, timeout_s=args.timeout, should_stop=stop.is_set)
        held["extra"] = {"frames": frames}
        return served

    return run_node("fastnode", args.status, serve)


if __name__ == "__main__":   # pragma: no cover - exercised through the engine's subprocess
    sys.exit(main())
