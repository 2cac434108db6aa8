"""The files of one HIL run: ``runs/<id>/`` with ``signals.csv``, the CAN log and ``metrics.json``.

Run folders are never overwritten: an automatic id gets a ``-2``, ``-3`` ... suffix when taken, a
user-given name that is taken is refused.  ``signals.csv`` and ``metrics.json`` are written
atomically (temporary file in the same folder, then :func:`os.replace`); the CAN log is written as
the frames pass and closed (flushed) even when the run is interrupted.

The CAN log (:class:`CanLog`) is written by python-can's writers in one of :data:`CAN_LOG_FORMATS`:
``can.asc`` (Vector ASC, the default), ``can.blf`` (Vector BLF) or ``can.log`` (can-utils' candump
log), or not at all (``none``; ``metrics.json`` -> ``can_log`` says which, :func:`can_log_file`).

:func:`write_outputs` makes ``signals.csv`` (:data:`SIGNAL_COLUMNS`) and ``metrics.json`` of a finished (or
interrupted) run from the rows its drive loop recorded (:class:`hil.drive.Rows`); :func:`ride_metrics` is
the ride part of ``metrics.json``.
"""

from __future__ import annotations

import json
import logging
import re
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import can
import numpy as np

from hil.scenario import Scenario
from suspension_core.errors import ConfigError
from suspension_core.paths import write_text_atomic
from vehicle.metrics import ConstraintLimits, RideMetrics
from vehicle.road import rear_profile

__all__ = ["SIGNALS_FILE", "CAN_LOG_FILE", "CAN_LOG_FORMATS", "DEFAULT_CAN_LOG", "CAN_LOG_CHANNEL", "METRICS_FILE",
           "SIGNAL_COLUMNS", "INT_COLUMNS", "SPEED_COLUMN", "make_run_dir", "write_json",
           "write_signals_csv", "can_log_file", "CanLog", "ride_metrics", "write_outputs"]

log = logging.getLogger(__name__)

SIGNALS_FILE = "signals.csv"
#: the CAN log of the default format
CAN_LOG_FILE = "can.asc"
METRICS_FILE = "metrics.json"
#: the CAN log formats: Vector ASC, Vector BLF, can-utils' candump log (``can.<format>``), or no log
CAN_LOG_FORMATS = ("asc", "blf", "log", "none")
DEFAULT_CAN_LOG = "asc"
#: the channel of the run's one bus in an ASC or BLF log (Vector tools count from 1)
CAN_LOG_CHANNEL = 1

#: ``signals.csv`` columns (``mode``: -1 no controller, else the ActuatorCmd mode 0 INIT, 1 ACTIVE, 2 FAIL_SAFE)
SIGNAL_COLUMNS = (
    "t", "zsf_zuf", "zsr_zur", "dzsf", "dzsr", "zuf_zrf", "zur_zrr", "dzuf", "dzur",
    "road_vel_f", "road_vel_r", "u_cmd_f", "u_cmd_r", "u_applied_f", "u_applied_r", "tau",
    "d2zc", "d2phi", "defl_f", "defl_r", "tyre_defl_f", "tyre_defl_r", "tyre_load_f", "tyre_load_r",
    "sat_f", "sat_r", "mode",
)
#: the integer columns of signals.csv
INT_COLUMNS = ("sat_f", "sat_r", "mode")
#: the column appended to ``signals.csv`` of a run whose speed varies (a speed profile): the vehicle speed, km/h, as
#: ``PlantSensors.VehicleSpeed`` carries it (a constant-speed run has no such column: its file is as it always was)
SPEED_COLUMN = "speed_kmh"

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,99}$")


def can_log_file(fmt: str) -> str | None:
    """The file name of a CAN log of format ``fmt`` (``can.asc``, ``can.blf``, ``can.log``); None for ``none``.

    Raises
    ------
    ConfigError
        ``fmt`` is not one of :data:`CAN_LOG_FORMATS`.

    Examples
    --------
    >>> can_log_file("blf"), can_log_file("none")
    ('can.blf', None)
    """
    if not isinstance(fmt, str) or fmt not in CAN_LOG_FORMATS:
        raise ConfigError(f"CAN log format {fmt!r}: expected one of {', '.join(CAN_LOG_FORMATS)}")
    return None if fmt == "none" else f"can.{fmt}"


def make_run_dir(runs_dir: str | Path, run_id: str, *, user_given: bool) -> Path:
    """Create ``runs_dir/run_id`` (exclusively) and return it.

    Parameters
    ----------
    runs_dir : path
        parent folder (created if missing).
    run_id : str
        folder name: letters, digits, ``_ . -``.
    user_given : bool
        a taken user-given name raises; a taken automatic id is suffixed ``-2``, ``-3``, ...

    Raises
    ------
    ConfigError
        bad name, or a user-given name that already exists.
    """
    if not _NAME.match(run_id):
        raise ConfigError(f"run name {run_id!r}: expected letters, digits, '_', '.', '-' (at most 100)")
    root = Path(runs_dir)
    root.mkdir(parents=True, exist_ok=True)
    for i in range(1, 10000):
        cand = root / (run_id if i == 1 else f"{run_id}-{i}")
        try:
            cand.mkdir()
            return cand
        except FileExistsError:
            if user_given:
                raise ConfigError(f"run folder {str(cand)!r} already exists: choose another --name or remove it") \
                    from None
    raise ConfigError(f"run folder {str(root / run_id)!r}: too many runs of that name")  # pragma: no cover


def write_json(path: Path, obj: Any) -> None:
    """Atomic, deterministic (sorted keys, 2-space indent) JSON."""
    write_text_atomic(path, json.dumps(obj, indent=2, sort_keys=True, allow_nan=True) + "\n", fsync=True)


def write_signals_csv(path: Path, columns: Sequence[str], data: np.ndarray, int_columns: Sequence[str] = ()) -> None:
    """Atomic CSV: one header line, floats as ``repr`` (round-trip exact), integer columns as integers."""
    data = np.asarray(data, dtype=float)
    if data.ndim != 2 or data.shape[1] != len(columns):
        raise ValueError(f"signals of shape {data.shape} for {len(columns)} columns")
    ints = {columns.index(c) for c in int_columns}
    fmt = [("%d" if j in ints else "%.17g") for j in range(len(columns))]
    lines = [",".join(columns)]
    if data.shape[0]:
        row_fmt = ",".join(fmt)
        lines.extend(row_fmt % tuple(r) for r in data.tolist())
    write_text_atomic(path, "\n".join(lines) + "\n", fsync=True)


class CanLog:
    """Every frame of the run, written as it passes by python-can's writers: Vector ASC, Vector BLF or
    can-utils' candump log, chosen by the file's suffix (``.asc``, ``.blf``, ``.log``); or no file
    (``path`` None: the frames are only counted).

    Times: the frames are stamped with the run's virtual time ``t``; the writers are given
    ``start + t``, ``start`` being the run's wall-clock start (the creation of the log, unless
    given), so the ASC header (``date`` and ``Begin Triggerblock``), the BLF header and the candump
    log's absolute times are dates of the run.  An ASC file's frame times are relative to its first
    frame, and computed from the virtual time (``t - t0``), so two identical runs have the same
    lines (only the two header dates differ) and the compiled engine writes them byte for byte.
    Channel: the run's one bus is channel :data:`CAN_LOG_CHANNEL` (1) in ASC and BLF, and
    ``channel_name`` in a candump log.

    For ``*.asc`` the CAN FD data frames (every frame of the DBC) are formatted here, with the format
    strings of python-can's :class:`can.ASCWriter` and the same numbers, and written in blocks of
    ``buffer_lines`` lines; the file header, the first frame and any other kind of frame (classic,
    remote, error) go through the ASCWriter itself, after the block so far, so the file is the one
    the ASCWriter would write, line for line.  :meth:`close` (also on Ctrl-C, through the context
    manager) writes what is buffered before the writer's footer.

    Parameters
    ----------
    path : path or None
        ``*.asc``, ``*.blf`` or ``*.log``; None: no log.
    buffer_lines : int
        ASC lines kept in memory before they are written (>= 1).
    start : float, optional
        the run's wall-clock start, s since the epoch (default: now).
    channel_name : str
        the interface named in a candump log (default python-can's ``vcan0``).

    Examples
    --------
    >>> import can, tempfile
    >>> with tempfile.TemporaryDirectory() as d:
    ...     with CanLog(Path(d) / "can.blf", start=1.8e9) as canlog:
    ...         canlog.write(can.Message(arbitration_id=0x100, data=b"AB", is_fd=True), 0.25, tx=False)
    ...     [(round(m.timestamp - 1.8e9, 6), m.channel, bytes(m.data)) for m in can.BLFReader(f"{d}/can.blf")]
    [(0.25, 0, b'AB')]
    """

    def __init__(self, path: Path | None, buffer_lines: int = 2048, *, start: float | None = None,
                 channel_name: str = "vcan0") -> None:
        if buffer_lines < 1:
            raise ValueError(f"CanLog buffer_lines = {buffer_lines!r}: expected >= 1")
        self.path = None if path is None else Path(path)
        #: the run's wall-clock start, s since the epoch (the writers get ``start + t``)
        self.start = time.time() if start is None else float(start)
        self.frames = 0
        self._writer: Any = None
        self.format = "none"
        if self.path is not None:
            self.format = self.path.suffix.lstrip(".").lower()
            if self.format == "asc":
                self._writer = can.ASCWriter(str(self.path), channel=CAN_LOG_CHANNEL)
            elif self.format == "blf":
                self._writer = can.BLFWriter(str(self.path), channel=CAN_LOG_CHANNEL)
            elif self.format == "log":
                self._writer = can.CanutilsLogWriter(str(self.path), channel=channel_name)
            else:
                raise ConfigError(f"CAN log {str(self.path)!r}: expected a .asc, .blf or .log file")
        self._asc = self.format == "asc"
        self._buffer_lines = int(buffer_lines)
        self._lines: list[str] = []
        self._started: float | None = None      # ASC: the virtual time of the first frame, once written
        self._layout: dict[tuple, tuple[str, str]] = {}
        self._stamp: tuple[float, str] = (float("nan"), "")   # (time, its ASC text) of the last frame

    def write(self, msg: can.Message, t: float, tx: bool) -> None:
        """Log ``msg`` at virtual time ``t``; ``tx``: sent by the plant (else received from the ECU).

        ``msg`` is left stamped ``t``, marked received or sent, on the default channel (None)."""
        msg.timestamp = t
        msg.is_rx = not tx
        msg.channel = None
        self.frames += 1
        started = self._started
        if started is not None and msg.is_fd and not (msg.is_error_frame or msg.is_remote_frame):
            data = msg.data
            key = (msg.arbitration_id, msg.is_extended_id, tx, msg.bitrate_switch, msg.error_state_indicator,
                   msg.dlc, len(data))
            layout = self._layout.get(key)
            if layout is None:
                layout = self._layout[key] = self._fd_layout(msg)
            stamp = self._stamp
            if stamp[0] != t:   # the frames of one step share their time
                rel = t - started if t >= started else t   # ASCWriter.log_event: relative to the first frame
                stamp = self._stamp = (t, "% 9.6f " % rel)   # noqa: UP031 - = f"{rel: 9.6f} ", a little cheaper
            lines = self._lines
            lines.append(f"{stamp[1]}{layout[0]}{data.hex(' ').upper()}{layout[1]}\n")
            if len(lines) >= self._buffer_lines:
                self.flush()
            return
        w = self._writer
        if w is None:
            return
        if self._asc:
            self.flush()
            if started is None:
                # the first frame dates the header (Begin Triggerblock) by the wall clock; then the writer's time
                # origin is the virtual time of that frame, so the next lines' times are t - t0 exactly
                msg.timestamp = self.start + t
                w.on_message_received(msg)
                msg.timestamp = w.started = w.last_timestamp = self._started = t
                return
            w.on_message_received(msg)
            return
        msg.timestamp = self.start + t
        w.on_message_received(msg)
        msg.timestamp = t

    @property
    def started(self) -> float | None:
        """ASC: the virtual time of the first frame (the file's times are relative to it), once it is written."""
        return self._started

    @property
    def text_file(self) -> Any:
        """The open text file of an ASC log (for a writer that formats its own lines; :meth:`flush` first)."""
        return self._writer.file

    def fd_layout(self, msg: can.Message) -> tuple[str, str]:
        """The text before and after the data bytes of an ASC CAN FD line of ``msg``'s kind (as
        ``ASCWriter.on_message_received`` writes it; ``msg.channel`` None is channel :data:`CAN_LOG_CHANNEL`)."""
        if not self._asc:
            raise ValueError(f"CanLog.fd_layout: the log {self.format!r} is not ASC")
        return self._fd_layout(msg)

    def _fd_layout(self, msg: can.Message) -> tuple[str, str]:
        """The text before and after the data bytes of an ASC CAN FD line (``ASCWriter.on_message_received``)."""
        w = self._writer
        channel = can.util.channel2int(msg.channel)
        channel = w.channel if channel is None else channel + 1
        arb_id = f"{msg.arbitration_id:X}" + ("x" if msg.is_extended_id else "")
        flags = (1 << 12) | ((1 << 13) if msg.bitrate_switch else 0) | ((1 << 14) if msg.error_state_indicator else 0)
        mark = "\x00"
        line = w.FORMAT_MESSAGE_FD.format(
            channel=channel, id=arb_id, dir="Rx" if msg.is_rx else "Tx", symbolic_name="",
            brs=1 if msg.bitrate_switch else 0, esi=1 if msg.error_state_indicator else 0,
            dlc=can.util.len2dlc(msg.dlc), data_length=len(msg.data), data=mark, message_duration=0,
            message_length=0, flags=flags, crc=0, bit_timing_conf_arb=0, bit_timing_conf_data=0,
            bit_timing_conf_ext_arb=0, bit_timing_conf_ext_data=0)
        before, after = line.split(mark)
        return before, after

    def flush(self) -> None:
        """Write the buffered lines to the file."""
        if self._lines:
            self._writer.file.write("".join(self._lines))
            self._lines.clear()

    def close(self) -> None:
        """Flush and close (idempotent)."""
        if self._writer is not None:
            try:
                self.flush()
            finally:
                self._writer.stop()
                self._writer = None

    def __enter__(self) -> CanLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def ride_metrics(t: np.ndarray, X: np.ndarray, u_applied: np.ndarray, acc: np.ndarray,
                 limits: ConstraintLimits) -> dict[str, Any]:
    """:class:`~vehicle.metrics.RideMetrics` of sampled signals, as a dict (what ``metrics.json`` holds)."""
    return RideMetrics.from_signals(t, {"d2zc": acc[:, 0], "d2phi": acc[:, 1], "deflection": X[:, 0:2],
                                        "tyre_deflection": X[:, 4:6], "force": u_applied}, limits).to_dict()


def _can_log_record(path: Path | None) -> dict[str, Any]:
    """``metrics.json`` -> ``can_log``: the format and the file name (None: no log written)."""
    if path is None:
        return {"format": "none", "file": None}
    return {"format": Path(path).suffix.lstrip("."), "file": Path(path).name}


def write_outputs(scenario: Scenario, rows: np.ndarray, plant: Any, road: Any, limits: ConstraintLimits,
                  files: dict[str, Path], n: int, interrupted: bool, e2e: dict[str, Any], can_frames: int,
                  timing: dict[str, Any], spec: str, Ts: float, faults_summary: dict[str, Any] | None = None,
                  write_csv: Callable[[Path, np.ndarray, Sequence[str]], None] | None = None
                  ) -> tuple[dict[str, Any], np.ndarray]:
    """``signals.csv`` and ``metrics.json`` of a finished (or interrupted) run; returns the metrics and the
    signal array as written (:data:`SIGNAL_COLUMNS`, and :data:`SPEED_COLUMN` last where the speed varies).

    Parameters
    ----------
    rows : ndarray
        the recorded rows (one per step: t, the 8 states, front road velocity, commanded and applied
        forces, tau, saturation flags, mode).
    plant : PlantEmulator or CPlantEmulator
        for the wheelbase delay and the body accelerations.
    files : dict
        the run's files (:func:`hil.runner.open_run_dir`); no ``can_log`` entry: no CAN log was written
        (``metrics.json`` -> ``can_log`` records the format and the file, ``can_frames`` counts the frames).
    e2e : dict
        the run's E2E counters (``metrics.json`` -> ``e2e``).
    timing : dict
        ``wall_time_s``, ``plant_node_s``, ``firmware_node_s`` and what else the driver recorded; the
        per-step figures are added.
    faults_summary : dict, optional
        ``metrics.json`` -> ``faults_injected``.
    write_csv : callable, optional
        ``write_csv(path, data, columns)``, byte for byte :func:`hil.outputs.write_signals_csv` (default: that);
        the compiled engine passes its C formatter.
    """
    arr = rows
    steps = len(arr)
    t = arr[:, 0]
    X = arr[:, 1:9]
    road_f = arr[:, 9]
    rear = rear_profile(road, plant.vehicle.wheelbase)   # a varying speed: the rear wheel's own road
    if not steps:
        road_r = np.zeros(0)
    elif rear is None:
        road_r = np.asarray(road.velocity(t - plant.d), dtype=float).reshape(-1)
    else:
        road_r = np.asarray(rear.velocity(t), dtype=float).reshape(-1)
    ucmd, uapp, tau = arr[:, 10:12], arr[:, 12:14], arr[:, 14]
    sat, mode = arr[:, 15:17], arr[:, 17]
    acc = plant.body_accelerations(X, uapp)
    defl, tyre = X[:, 0:2], X[:, 4:6]
    kt = np.asarray(limits.kt)
    load = np.asarray(limits.static_tyre_loads) - kt * tyre
    data = np.column_stack([t, X, road_f, road_r, ucmd, uapp, tau, acc, defl, tyre, load, sat, mode]) if steps \
        else np.zeros((0, len(SIGNAL_COLUMNS)))
    columns: tuple[str, ...] = SIGNAL_COLUMNS
    if scenario.varying_speed:
        columns = (*SIGNAL_COLUMNS, SPEED_COLUMN)
        data = np.column_stack([data, plant.speed_kmh_steps(steps)]) if steps else np.zeros((0, len(columns)))
    if write_csv is None:
        write_signals_csv(files["signals"], columns, data, INT_COLUMNS)
    else:
        write_csv(files["signals"], data, columns)
    ride = ride_metrics(t, X, uapp, acc, limits) if steps >= 2 else None
    wall = timing["wall_time_s"]
    sim = steps * Ts
    timing.update(steps=steps, simulated_s=sim, steps_per_s=steps / wall if wall > 0 else None,
                  real_time_factor=sim / wall if wall > 0 else None,
                  us_per_step=1e6 * wall / steps if steps else None,
                  # plant node: emulator + its encodes/decodes + bus + CAN log; firmware node: tick + its bus I/O
                  plant_node_us_per_step=1e6 * timing["plant_node_s"] / steps if steps else None,
                  firmware_node_us_per_step=1e6 * timing["firmware_node_s"] / steps if steps else None)
    metrics = {"format": "suspension-hil-metrics/1", "run_id": files["metrics"].parent.name,
               "partial": interrupted, "steps": steps, "steps_planned": n, "bus": spec.split(":")[0],
               "scenario": scenario.to_dict(), "ride": ride, "e2e": e2e, "can_frames": can_frames,
               "can_log": _can_log_record(files.get("can_log")), "timing": timing}
    if faults_summary is not None:
        metrics["faults_injected"] = faults_summary
    write_json(files["metrics"], metrics)
    return metrics, data
