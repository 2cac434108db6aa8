"""The compiled lockstep engine: :func:`run_compiled`, :func:`hil.runner.run_scenario`'s lockstep run with the
step loop in C.

:func:`hil.runner.run_scenario` drives two Python nodes over python-can's in-process virtual bus;
that costs about 40 us per 1 kHz step (the bus, the Python codec), so a soak reaches only a few
times real time.  Here the same run -- the plant core of :class:`hil.cplant.CPlantEmulator`, the
generated C firmware loop of :class:`firmware_model.c_loop.CFirmwareLoop`, the same CAN frames byte
for byte, the same fault injection -- is stepped by ``hil/csrc/lockstep.c``:

* the plant and the firmware are the objects :func:`~hil.runner.run_scenario` would make
  (``plant_impl="c"``, ``firmware_impl="c"``); the loop calls their C functions through function
  pointers, on their own handles;
* the frames are packed and unpacked, and their raw and DBC ranges checked, by cantools' C for the DBC
  (node ``Plant``, compiled into the engine: :func:`hil.engine.build_library`); what cantools does not
  do the codec's way -- the physical <-> raw rule (scale, offset, the rounding) -- and E2E (data IDs, the
  CRC polynomial) are taken from :mod:`can_bus.layout` / :mod:`can_bus.e2e` (the DBC) and handed to C;
* the fault decisions are precomputed for all steps (:func:`hil.fates.precompute_fates`, the
  :class:`~hil.injector.FaultInjector`'s random streams and rules), the command path's rule is
  applied in C to what the firmware sends;
* the delay schedule's arrival times and ``tau(t)`` are computed with numpy (checked against the
  scalar :meth:`~hil.plant.DelaySchedule.arrival` on a sample of steps; the scalar loop is used
  if they ever differ);
* ``can.asc`` lines are formatted in C exactly as :class:`hil.outputs.CanLog` does (the file header
  and the first frame go through python-can's ASCWriter); for ``can.blf`` and ``can.log`` the C
  hands the frames over in blocks of fixed-size records (time, kind, data), which Python gives,
  frame by frame, to python-can's BLF or candump-log writer through the same
  :class:`~hil.outputs.CanLog` as the runner's, about 10 us a frame (converting the ASC after the
  run with ``can.LogReader`` instead costs about 40 us a frame: the whole run 3x slower,
  ``benchmarks/bench_can_log.py``); ``signals.csv`` is
  written in C with :func:`hil.outputs.write_signals_csv`'s format, ``metrics.json`` as the runner's.

Over SocketCAN (``bus="socketcan:vcan0"``) the run is split as the runner's is: the firmware runs in
its own process (:mod:`hil.fastnode`: the same C firmware, served by C on its raw CAN socket) and
the engine, in this process, writes the plant's frames to its own socket and blocks for the
``ActuatorCmd`` of each step -- real frames through the kernel's CAN layer, nothing else shared, the
same results byte for byte as in-process (a test runs both inside user-mode Linux).  No fault
injection there (as :func:`~hil.runner.run_scenario`: faults need the in-process firmware).

What is not the runner's lockstep with the C plant and the C firmware is refused with a one-line
:class:`~suspension_core.errors.ConfigError` (real time, the firmware in a process over the virtual bus
or in this process over SocketCAN, the Python replica or the Python plant, faults over SocketCAN, a
road the C plant does not integrate).

Examples
--------
>>> sc = Scenario(controller="build/pang2019_I/gain.json", road="random", duration=60.0)   # doctest: +SKIP
>>> res = run_compiled(sc, runs_dir=tmp)                                                   # doctest: +SKIP
>>> res.metrics["timing"]["engine"], res.steps                                             # doctest: +SKIP
('compiled', 60000)
"""

from __future__ import annotations

import ctypes
import errno
import logging
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import can
import numpy as np

from can_bus.codec import Codec
from can_bus.e2e import COUNTER_MODULO, CRC8_INIT, CRC8_POLY, CRC8_XOR_OUT, E2ECounters
from can_bus.frames import CodecMessage
from hil.engine import (
    LS_ERR_BUS,
    MAXDATA,
    NLAYOUT,
    CConfig,
    CMsg,
    CResult,
    engine_fields,
    load_library,
    write_signals_csv_c,
)
from hil.fates import FateTable, pack_fates, precompute_fates
from hil.faults import BABBLE_ID, BABBLE_LENGTH, FAULT_KINDS, OOR_RAW, OOR_SIGNAL, FaultPlan
from hil.nodes import PLANT_STATUS_PERIOD
from hil.outputs import DEFAULT_CAN_LOG, INT_COLUMNS, CanLog, can_log_file, write_outputs
from hil.plant import DelaySchedule
from hil.runner import MODES, can_log_channel, open_run_dir, resolve_bus
from hil.scenario import RunResult, Scenario
from suspension_core.errors import (
    BusError,
    BusTimeoutError,
    ConfigError,
    SignalRangeError,
    SuspensionError,
)

__all__ = ["ENGINE", "ENGINES", "delay_arrays", "run_compiled"]

log = logging.getLogger(__name__)

c_i32, c_i64, c_u8, c_u32, c_d, c_vp = (ctypes.c_int32, ctypes.c_int64, ctypes.c_uint8, ctypes.c_uint32,
                                        ctypes.c_double, ctypes.c_void_p)

#: ``metrics.json`` ``timing.engine``
ENGINE = "compiled"
#: the lockstep engines: the Python nodes over python-can (:func:`hil.runner.run_scenario`) or this one
ENGINES = ("nodes", "compiled")
#: default steps between two ``on_sample`` calls (10 s at 1 kHz)
SAMPLE_EVERY = 10_000

_NCOL, _MAXBABBLE = 18, 256
_K_PSTATUS, _K_SENSORS, _K_BABBLE, _K_CSTATUS, _K_CMD = range(5)
_ERR_PLANT, _ERR_ENCODE, _ERR_DECODE, _ERR_FRAME = -1, -2, -3, -4
_STATUS_FIELDS = ("ticks", "mode", "crc_errors", "counter_jumps", "repeated_counters", "wrong_sequence",
                  "lost_frames", "timeouts", "out_of_range", "bad_frames", "foreign_frames", "fail_safe_entries",
                  "recoveries", "good_run", "last_fault")
_FLAG_EXTENDED, _FLAG_FD, _FLAG_BRS = 0x01, 0x08, 0x10
#: ls_config_t.log_on: no log, ASC lines, frame records (lockstep.c LS_LOG_*)
_LOG_OFF, _LOG_ASC, _LOG_FRAMES = 0, 1, 2
#: lockstep.c ls_logrec_t: one frame of the log in LS_LOG_FRAMES mode
_LOG_RECORD = np.dtype([("t", "<f8"), ("kind", "u1"), ("len", "u1"), ("pad", "u1", 6), ("data", "u1", MAXDATA)])

# ------------------------------------------------------------------------------------------ delay
def delay_arrays(delay: DelaySchedule, Ts: float, n: int, check_every: int = 97) -> tuple[np.ndarray, np.ndarray, bool]:
    """``tau(k Ts)`` for every step, and the arrival data of the commands.

    Returns
    -------
    tau : ndarray (n,)
        :meth:`DelaySchedule.tau` at ``k Ts``.
    arrival : ndarray (n,)
        deterministic kinds: the arrival of the command issued at step ``j``
        (:meth:`DelaySchedule.arrival` of ``j Ts``); ``random``: the delay of the ``m``-th command
        registered (the plant's generator, ``default_rng(delay.seed)``, one uniform draw per command).
    random : bool
        whether ``arrival`` holds per-command delays.

    The vectorised values are compared with the scalar functions on every ``check_every``-th step;
    on any difference (a numpy ``sin`` that is not the C library's) the scalar loop is used.
    """
    t = np.arange(n, dtype=float) * Ts
    kind = delay.kind
    if kind == "sine":
        mean, amp, period = delay.mean, delay.amplitude, delay.period_s
        tau = mean + amp * np.sin(t / period)
        a = t + (mean + amp * np.sin(t / period))
        for _ in range(4):
            a = t + (mean + amp * np.sin(a / period))
    elif kind == "random":
        tau = np.full(n, 0.5 * (delay.lo + delay.hi))
        a = np.random.default_rng(delay.seed).uniform(delay.lo, delay.hi, size=n)
        return tau, a, True
    else:
        c = delay.tau(0.0)
        tau = np.full(n, c)
        a = t + c
        for _ in range(4):
            a = t + c
    idx = range(0, n, max(1, check_every))
    ok = all(delay.tau(k * Ts) == tau[k] and delay.arrival(k * Ts) == a[k] for k in idx)
    if not ok:   # pragma: no cover - numpy's sin differs from math.sin on this machine
        log.warning("numpy's delay schedule differs from the scalar one: computing it step by step")
        tau = np.array([delay.tau(k * Ts) for k in range(n)])
        a = np.array([delay.arrival(k * Ts) for k in range(n)])
    return tau, a, False


# ------------------------------------------------------------------------------------------ frames
def _msg_struct(codec: Codec, name: str, kind: int) -> CMsg:
    """Frame ``name`` for the engine's set-up: its identifier, length and flags, its E2E data IDs and the
    codec's conversion of each data signal (the frame dataclass's order, :func:`can_bus.layout.frame_layout`).
    The C checks the frame against the cantools code it was built with; this checks that the C takes the
    signals in that order (:func:`hil.engine.engine_fields`, cantools' names)."""
    from cantools.database.can.c_source import camel_to_snake_case

    from can_bus.layout import frame_layout

    lay = frame_layout(codec.db.get_message_by_name(name))
    signals = tuple(camel_to_snake_case(s.signal) for s in lay.signals)
    if signals != engine_fields(kind):
        raise ConfigError(f"DBC frame {name}: signals {signals}, the compiled engine's C takes {engine_fields(kind)}")
    m = CMsg()
    m.id, m.len = lay.frame_id, lay.length
    m.flags = (_FLAG_EXTENDED if lay.extended else 0) | (_FLAG_FD if lay.fd else 0) | (_FLAG_BRS if lay.brs else 0)
    m.nsig = len(lay.signals)
    m.data_ids[:] = list(codec.profiles[name].data_ids)
    for i, s in enumerate(lay.signals):
        g = m.conv[i]
        g.identity, g.div, g.scale, g.offset = int(s.identity), (s.div or 0), float(s.scale), float(s.offset)
    return m


def _message(kind: int, data: bytes, ids: dict[int, tuple[int, bool, bool, bool]], fd: bool) -> can.Message:
    """The :class:`can.Message` the runner would log for a frame of ``kind``."""
    if kind == _K_BABBLE:
        return can.Message(arbitration_id=BABBLE_ID, is_extended_id=False, data=data, is_fd=fd, bitrate_switch=fd)
    aid, ext, is_fd, brs = ids[kind]
    return CodecMessage.frame(data, aid, ext, is_fd, brs)


def _status_dict(words: Any) -> dict[str, Any]:
    """A ``suspension_fw_status_t`` (15 words) as :func:`hil.firmware_node.status_dict` gives it."""
    from can_bus.frames import CtrlMode
    from firmware_model.c_loop import FAULT_CODES
    from firmware_model.loop import LoopStatus

    kw: dict[str, Any] = {name: int(words[i]) for i, name in enumerate(_STATUS_FIELDS)}
    kw["mode"] = CtrlMode(kw["mode"])
    kw["last_fault"] = FAULT_CODES[kw["last_fault"]]
    st = asdict(LoopStatus(**kw))
    st["mode"] = CtrlMode(st["mode"]).name
    return st


def _fn(lib: ctypes.CDLL, name: str) -> int:
    return ctypes.cast(getattr(lib, name), c_vp).value or 0


# ------------------------------------------------------------------------------------------ run
def run_compiled(scenario: Scenario, *, config: Any = None, runs_dir: str | Path = "runs", name: str | None = None,
                 faults: FaultPlan | None = None, on_sample: Callable[[int, int], None] | None = None,
                 sample_every: int = SAMPLE_EVERY, can_log: str = DEFAULT_CAN_LOG, mode: str = "lockstep",
                 bus: str | None = "virtual", firmware: str | None = None, firmware_impl: str = "c",
                 plant_impl: str = "c") -> RunResult:
    """Run ``scenario`` in lockstep with the compiled engine and write ``runs/<id>/`` as
    :func:`~hil.runner.run_scenario` does.

    The results are :func:`~hil.runner.run_scenario`'s with ``firmware_impl="c"`` and
    ``plant_impl="c"`` (the same plant and firmware code, the same frames): ``signals.csv``
    byte for byte, ``metrics.json`` with the same values except ``timing`` (``engine:
    "compiled"``), ``can.asc`` line for line (but the header's dates), ``can.blf`` / ``can.log``
    frame for frame.

    Parameters
    ----------
    scenario : Scenario
    config : ProjectConfig, optional
        default :func:`suspension_core.config.load_config`.
    runs_dir, name :
        as :func:`~hil.runner.run_scenario`'s.
    faults : FaultPlan, optional
        as :func:`~hil.runner.run_scenario`'s (a controlled scenario only).
    on_sample : callable, optional
        ``on_sample(k, n)`` once before the first step (``k = 0``), after every ``sample_every``
        steps and at the end (``k`` steps done); raising KeyboardInterrupt stops the run there (a
        partial run, as Ctrl-C does).
    sample_every : int
        steps the C loop runs between two ``on_sample`` calls (>= 1).
    can_log : {"asc", "blf", "log", "none"}
        the CAN log, as :func:`~hil.runner.run_scenario`'s (``none``: no file; ``can_frames`` still
        counts every frame).
    mode, bus, firmware, firmware_impl, plant_impl :
        only what the engine is: ``"lockstep"``; the virtual bus with the firmware ``"inprocess"``
        or ``socketcan:<if>`` with the firmware in a ``"process"`` (the default for each bus);
        ``"c"``, ``"c"``; anything else is refused.

    Returns
    -------
    RunResult

    Raises
    ------
    ConfigError
        an unsupported setting, a bad scenario or fault plan (one line naming the value).
    ArtifactError, ToolchainError, SignalRangeError
        as :func:`~hil.runner.run_scenario` (a value a frame cannot carry raises the codec's error).
    """
    if config is None:
        from suspension_core.config import load_config

        config = load_config()
    if mode != "lockstep":
        raise ConfigError(f"compiled engine: mode {mode!r} is not supported (lockstep only; "
                          f"{' and '.join(repr(m) for m in MODES if m != 'lockstep')} runs with run_scenario)")
    spec, _bus_kw = resolve_bus(bus)
    split = spec.startswith("socketcan:")
    if not split and not spec.startswith("virtual:"):   # pragma: no cover - resolve_bus gives one of the two
        raise ConfigError(f"compiled engine: bus {bus!r} is not supported (virtual or socketcan:<if>)")
    place = "process" if split else "inprocess"
    if firmware not in (None, place):
        raise ConfigError(f"compiled engine: firmware placement {firmware!r} over {spec!r} is not supported "
                          f"({place!r} only)")
    if firmware_impl != "c":
        raise ConfigError(f"compiled engine: firmware implementation {firmware_impl!r} is not supported "
                          "(the generated C loop, 'c', only)")
    if plant_impl != "c":
        raise ConfigError(f"compiled engine: plant implementation {plant_impl!r} is not supported "
                          "(the compiled plant core, 'c', only)")
    can_log_file(can_log)
    if isinstance(sample_every, bool) or not isinstance(sample_every, int) or sample_every < 1:
        raise ConfigError(f"compiled engine: sample_every = {sample_every!r}: expected an integer >= 1")
    if not isinstance(scenario, Scenario):
        raise ConfigError(f"scenario = {scenario!r}: expected a hil.scenario.Scenario")
    if scenario.gain_path is not None and not scenario.gain_path.is_file():
        raise ConfigError(f"gain file {str(scenario.gain_path)!r} not found")
    if faults is not None:
        if not isinstance(faults, FaultPlan):
            raise ConfigError(f"faults = {faults!r}: expected a FaultPlan (hil.faults.parse_faults)")
        if not scenario.controlled:
            raise ConfigError("faults with controller 'uncontrolled': fault injection needs a firmware node")
        if split:
            raise ConfigError(f"faults over {spec!r}: fault injection is available in lockstep with an in-process "
                              "firmware only (the virtual bus)")
    from hil.cplant import CPlantEmulator
    from hil.runner import build_world

    Ts = float(config.controller.Ts)
    n = round(scenario.duration / Ts)
    codec = Codec()
    db = codec.db
    fd = bool(getattr(config.can, "fd", True))
    if not all(m.is_fd for m in db.messages):
        raise ConfigError("compiled engine: the DBC has classic CAN frames (the engine logs CAN FD frames only)")
    if faults is not None and faults.babble and not fd:
        raise ConfigError("compiled engine: babble faults on a classic CAN bus (can.fd = false) are not supported")
    table: FateTable | None = None
    if faults is not None:
        sensors_len = db.get_message_by_name("PlantSensors").length
        status_len = db.get_message_by_name("PlantStatus").length
        table = precompute_fates(faults, Ts, n, config.can, sensor_length=sensors_len, status_length=status_len,
                                 status_period=PLANT_STATUS_PERIOD)
    vehicle, road, firmware_design, limits = build_world(scenario, config)
    plant = CPlantEmulator(vehicle, road, scenario.delay, Ts, float(config.design.umax), ms=scenario.mass)
    lib = load_library()
    fw = None
    if scenario.controlled and not split:
        from firmware_model.firmware import firmware_loop

        fw = firmware_loop(firmware_design.design, "c", codec=Codec())
    elif scenario.controlled:
        from firmware_model.c_core import cached_library

        cached_library(firmware_design.design)      # built here, once: the node process finds it in the cache
    run_dir, files = open_run_dir(scenario, runs_dir, name, faults, can_log)
    progress = [0]     # steps run so far (as run_scenario: a run that failed before its first step leaves nothing)
    try:
        if not split:
            return _run(scenario, config, codec, plant, fw, road, limits, table, faults, files, n, Ts, lib, on_sample,
                        sample_every, can_log, spec, fd, progress, None)
        return _run_split(scenario, config, codec, plant, firmware_design, road, limits, files, n, Ts, lib, on_sample,
                          sample_every, can_log, spec, fd, progress)
    except Exception:
        if not progress[0]:
            shutil.rmtree(run_dir, ignore_errors=True)
        raise


def _run_split(scenario, config, codec, plant, firmware, road, limits, files, n, Ts, lib, on_sample, sample_every,
               can_log, spec, fd, progress) -> RunResult:
    """:func:`_run` with the firmware in its own process (:mod:`hil.fastnode`) over SocketCAN ``spec``."""
    import tempfile

    from can_bus.factory import open_bus
    from hil.fastnode import CompiledFirmwareProcess, socket_fd
    from hil.nodes import LOCKSTEP_TIMEOUT_S

    with tempfile.TemporaryDirectory(prefix="hil-node-") as node_dir:
        proc = None
        if scenario.controlled:
            proc = CompiledFirmwareProcess(firmware.design_file(node_dir), spec, n, node_dir,
                                           lockstep_timeout_s=LOCKSTEP_TIMEOUT_S)
            proc.start()
        try:
            with open_bus(spec) as bus:
                split = {"fd": socket_fd(bus, LOCKSTEP_TIMEOUT_S), "proc": proc, "timeout_s": LOCKSTEP_TIMEOUT_S}
                res = _run(scenario, config, codec, plant, None, road, limits, None, None, files, n, Ts, lib,
                           on_sample, sample_every, can_log, spec, fd, progress, split)
                proc = None     # _run collected the node's status
                return res
        finally:
            if proc is not None:
                proc.kill()


def _run(scenario, config, codec, plant, fw, road, limits, table, faults, files, n, Ts, lib, on_sample, sample_every,
         can_log, spec, fd, progress, split) -> RunResult:
    db = codec.db
    controlled = fw is not None or (split is not None and split["proc"] is not None)
    cfg = CConfig()
    keep: list[Any] = []      # what the C holds pointers into

    def ptr(a: np.ndarray) -> int:
        keep.append(a)
        return a.ctypes.data

    cfg.n, cfg.Ts, cfg.controlled, cfg.status_period = n, Ts, int(controlled), PLANT_STATUS_PERIOD
    cfg.max_delta_counter = 3      # the plant's E2EMonitor default (hil.nodes.PlantNode)
    if COUNTER_MODULO != 16:       # pragma: no cover
        raise ConfigError(f"E2E counter modulo {COUNTER_MODULO}: the compiled engine implements 16")
    cfg.crc_poly, cfg.crc_init, cfg.crc_xor = CRC8_POLY, CRC8_INIT, CRC8_XOR_OUT
    # plant: the CPlantEmulator's own handle and functions
    plib, cfg.plant, cfg.io = plant.core
    cfg.sample, cfg.command, cfg.advance = (_fn(plib, f) for f in ("plant_core_sample", "plant_core_command",
                                                                   "plant_core_advance"))
    tau, arrival, random_delay = delay_arrays(plant.delay, Ts, n)
    cfg.tau, cfg.arrival, cfg.delay_random = ptr(np.ascontiguousarray(tau)), ptr(np.ascontiguousarray(arrival)), \
        int(random_delay)
    # PlantSensors.VehicleSpeed of every step (the plant's speed profile, km/h)
    cfg.speed_kmh = ptr(np.ascontiguousarray(plant.speed_kmh_steps(n), dtype=float))
    # firmware: the CFirmwareLoop's state and functions
    n_restarts = int(table.restart.sum()) if table is not None else 0
    restart_status = np.zeros((max(1, n_restarts), len(_STATUS_FIELDS)), dtype=np.uint32)
    cfg.can_fd = -1 if split is None else split["fd"]
    if fw is not None:
        flib = fw.lib
        cfg.fw = fw.state_address
        cfg.tick, cfg.reset, cfg.status = (_fn(flib, f) for f in ("suspension_fw_tick", "suspension_fw_reset",
                                                                  "suspension_fw_status"))
    cfg.restart_status, cfg.status_words, cfg.restart_cap = ptr(restart_status), len(_STATUS_FIELDS), n_restarts
    cfg.sensors = _msg_struct(codec, "PlantSensors", _K_SENSORS)
    cfg.pstatus = _msg_struct(codec, "PlantStatus", _K_PSTATUS)
    cfg.cmd = _msg_struct(codec, "ActuatorCmd", _K_CMD)
    cfg.cstatus = _msg_struct(codec, "CtrlStatus", _K_CSTATUS)
    cfg.babble_id, cfg.babble_len = BABBLE_ID, BABBLE_LENGTH
    cfg.babble_flags = (_FLAG_FD | _FLAG_BRS) if fd else 0
    cfg.oor_sig, oor_spec = next((i, s) for i, s in enumerate(_sensor_fields(codec)) if s.signal == OOR_SIGNAL)
    if not oor_spec.lo <= OOR_RAW <= oor_spec.hi:
        raise SignalRangeError(f"PlantSensors.{OOR_SIGNAL} = raw {OOR_RAW}: outside the signal range "
                               f"[{oor_spec.lo}, {oor_spec.hi}] raw")
    cfg.oor_raw = OOR_RAW
    cmd_fate = np.zeros(n, dtype=np.uint8)
    cfg.cmd_fate = ptr(cmd_fate)
    if table is not None:
        from can_bus.busload import frame_time_s

        if int(table.babble_frames.max(initial=0)) > _MAXBABBLE:
            raise ConfigError(f"compiled engine: {int(table.babble_frames.max())} babbling frames in one step "
                              f"(at most {_MAXBABBLE})")
        cfg.faults = 1
        cfg.sensor_fate, cfg.crc_byte, cfg.crc_mask = ptr(table.sensor_fate), ptr(table.crc_byte), ptr(table.crc_mask)
        cfg.status_sent = ptr(table.status_sent.astype(np.uint8))
        cfg.cmd_lost, cfg.restart = ptr(table.cmd_lost.astype(np.uint8)), ptr(table.restart.astype(np.uint8))
        cfg.babble_n, cfg.cmd_budget = ptr(table.babble_frames), ptr(table.cmd_budget)
        can_cfg = config.can
        br = float(getattr(can_cfg, "bitrate_bps", 500_000))
        dbr = float(getattr(can_cfg, "data_bitrate_bps", 2_000_000))
        cfg.ft_cmd = frame_time_s(db.get_message_by_name("ActuatorCmd").length, fd=fd, bitrate_bps=br,
                                  data_bitrate_bps=dbr)
        cfg.ft_cstatus = frame_time_s(db.get_message_by_name("CtrlStatus").length, fd=fd, bitrate_bps=br,
                                      data_bitrate_bps=dbr)
    rows = np.full((max(0, n), _NCOL), np.nan)    # allocated and touched once: the soak's memory stays flat
    cfg.rows = ptr(rows)
    ids = {}
    for kind, fname, ms in ((_K_PSTATUS, "PlantStatus", cfg.pstatus), (_K_SENSORS, "PlantSensors", cfg.sensors),
                            (_K_CSTATUS, "CtrlStatus", cfg.cstatus), (_K_CMD, "ActuatorCmd", cfg.cmd)):
        m = db.get_message_by_name(fname)
        ids[kind] = (m.frame_id, bool(m.is_extended_frame), bool(ms.flags & _FLAG_FD), bool(ms.flags & _FLAG_BRS))
    lengths = {_K_PSTATUS: cfg.pstatus.len, _K_SENSORS: cfg.sensors.len, _K_BABBLE: BABBLE_LENGTH,
               _K_CSTATUS: cfg.cstatus.len, _K_CMD: cfg.cmd.len}
    res = CResult()
    wall0 = time.perf_counter()
    interrupted = False
    with CanLog(files.get("can_log"), channel_name=can_log_channel(spec)) as canlog:
        log_buf = None
        log_mode = {"asc": _LOG_ASC, "none": _LOG_OFF}.get(canlog.format, _LOG_FRAMES)
        babble_max = int(table.babble_frames.max(initial=0)) if table is not None else 0
        if log_mode == _LOG_ASC:
            pre, suf = [], []
            for kind in range(NLAYOUT):
                msg = _message(kind, bytes(lengths[kind]), ids, fd)
                msg.is_rx = kind in (_K_BABBLE, _K_CSTATUS, _K_CMD)
                a, b = canlog.fd_layout(msg)      # msg.channel None: the log's channel 1, as CanLog.write
                pre.append(a.encode("ascii"))
                suf.append(b.encode("ascii"))
            step_max = (4 + babble_max) * (32 + max(map(len, pre)) + max(map(len, suf)) + 3 * MAXDATA)
            cfg.lay_pre[:] = pre
            cfg.lay_suf[:] = suf
        elif log_mode == _LOG_FRAMES:
            step_max = (4 + babble_max) * _LOG_RECORD.itemsize
        if log_mode != _LOG_OFF:
            cap = max(8 << 20, 4 * step_max)
            log_buf = ctypes.create_string_buffer(cap)
            cfg.log_on, cfg.log_buf, cfg.log_cap, cfg.log_step_max = log_mode, ctypes.addressof(log_buf), cap, \
                step_max
        h = lib.ls_new(ctypes.byref(cfg))
        if not h:
            raise ConfigError("compiled engine: the C loop refused its set-up (frame layouts, buffers or handles)")
        try:
            def take_log() -> None:
                lib.ls_result(h, ctypes.byref(res))
                if log_mode == _LOG_FRAMES:
                    if res.log_len:
                        assert log_buf is not None
                        _write_records(canlog, memoryview(log_buf)[:res.log_len], ids, fd)
                    lib.ls_log_taken(h)
                    return
                if res.first_pending:
                    data = bytes(res.first_data[:res.first_len])
                    msg = _message(int(res.first_kind), data, ids, fd)
                    canlog.write(msg, float(res.first_t), tx=res.first_kind in (_K_PSTATUS, _K_SENSORS))
                    canlog.flush()
                    if canlog.started != res.started:   # pragma: no cover - python-can changed its start time
                        raise SuspensionError(f"CAN log start time {canlog.started!r}, the engine's {res.started!r}")
                if res.log_len:
                    canlog.flush()
                    f = canlog.text_file           # ASCII lines: straight to the text file's byte buffer
                    f.flush()
                    assert log_buf is not None
                    f.buffer.write(memoryview(log_buf)[:res.log_len])
                lib.ls_log_taken(h)

            k = 0
            try:
                if on_sample is not None:
                    on_sample(0, n)
                while k < n:
                    target = min(n, k + sample_every)
                    while True:
                        r = lib.ls_run(h, target)
                        lib.ls_result(h, ctypes.byref(res))
                        progress[0] = int(res.k)
                        if r < 0:
                            take_log()          # the frames up to the failing step, as the runner's log has them
                            _raise(int(r), res, codec, plant, cfg, split)
                        take_log()
                        if r >= target:
                            break
                    k = target
                    if on_sample is not None:
                        on_sample(k, n)
            except KeyboardInterrupt:
                interrupted = True
                take_log()
            lib.ls_result(h, ctypes.byref(res))
            canlog.frames = int(res.frames_logged)
            if interrupted:
                log.warning("interrupted at step %d of %d: keeping the partial run", int(res.k), n)
        finally:
            lib.ls_free(h)
    steps = int(res.k)
    plant.driven(steps)        # the emulator's own step counter (the C advanced its core)
    wall = time.perf_counter() - wall0
    fw_status = None
    if fw is not None:
        from hil.firmware_node import status_dict

        fw_status = status_dict(fw)
    elif controlled:
        proc = split["proc"]
        out = proc.stop() if interrupted else proc.finish()
        fw_status = out["status"] if out else None
    ctrl_status = None
    if res.have_ctrl_status:
        m = db.get_message_by_name("CtrlStatus")
        ctrl_status = codec.decode_raw(_message(_K_CSTATUS, bytes(res.ctrl_status[:m.length]), ids, fd)).as_dict()
    place = "inprocess" if split is None else "process"
    timing = dict(mode="lockstep", firmware=(place if controlled else None),
                  firmware_impl=("c" if controlled else None), plant_impl="c", engine=ENGINE, wall_time_s=wall,
                  wall_clock_start=canlog.start,     # s since the epoch: the CAN log's dates
                  # split: the firmware's time is inside the plant's wait for each ActuatorCmd (as the runner's
                  # with a firmware process, which does not time the other process either)
                  plant_node_s=float(res.total_s - res.fw_s), firmware_node_s=float(res.fw_s),
                  loop_s=float(res.total_s))
    counters = E2ECounters(received=int(res.mon_received), valid=int(res.mon_valid),
                           crc_errors=int(res.mon_crc_errors), counter_jumps=int(res.mon_counter_jumps),
                           lost_frames=int(res.mon_lost_frames), repeated_counters=int(res.mon_repeated), timeouts=0)
    e2e: dict[str, Any] = {"plant": {"actuator_bad_frames": int(res.bad_cmd), "foreign_frames": int(res.foreign),
                                     **{f"actuator_{k}": v for k, v in asdict(counters).items()}}}
    if fw_status is not None:
        e2e["firmware"] = fw_status
    if scenario.controlled:
        e2e["ctrl_status_frame"] = ctrl_status
    summary = None
    if table is not None:
        counts, runs, longest = table.counts_upto(steps)
        counts.update(cmd_lost=int(res.cmd_lost), starved_cmd=int(res.starved_cmd),
                      starved_ctrl_status=int(res.starved_ctrl_status))
        counts = {k: counts[k] for k in FAULT_KINDS}
        sf = table.sensor_fate.copy()
        sf[steps:] = 0
        summary = {"plan": faults.to_dict(), "counts": counts,
                   "sensor_frames_missing": counts["lost"] + counts["burst_lost"] + counts["silenced"] +
                   counts["starved_sensors"],
                   "commands_missing": counts["cmd_lost"] + counts["starved_cmd"],
                   "loss_runs": runs, "longest_loss_run": longest,
                   "firmware_before_restart": [_status_dict(restart_status[i]) for i in range(int(res.restarts))],
                   "sensor_fates": pack_fates(sf.tobytes()), "cmd_fates": pack_fates(cmd_fate.tobytes())}
    metrics, data = write_outputs(scenario, rows[:steps], plant, road, limits, files, n, interrupted, e2e,
                                  canlog.frames, timing, spec, Ts, summary,
                                  write_csv=lambda path, d, cols: write_signals_csv_c(path, d, cols, INT_COLUMNS))
    return RunResult(run_dir=files["metrics"].parent, steps=steps, partial=interrupted, metrics=metrics, files=files,
                     signals=data)


def _write_records(canlog: CanLog, buf: memoryview, ids: dict[int, tuple[int, bool, bool, bool]], fd: bool) -> None:
    """The engine's frame records (:data:`_LOG_RECORD`) into ``canlog``, frame by frame (python-can's writer)."""
    recs = np.frombuffer(buf, dtype=_LOG_RECORD)
    raw = recs["data"]
    write = canlog.write
    for i, (t, kind, n) in enumerate(zip(recs["t"].tolist(), recs["kind"].tolist(), recs["len"].tolist())):
        write(_message(kind, raw[i, :n].tobytes(), ids, fd), t, kind in (_K_PSTATUS, _K_SENSORS))


def _sensor_fields(codec: Codec) -> tuple:
    from can_bus.layout import frame_layout

    return frame_layout(codec.db.get_message_by_name("PlantSensors")).signals


def _raise(rc: int, res: CResult, codec: Codec, plant: Any, cfg: CConfig, split: dict | None = None) -> None:
    """Turn an engine error into the exception the runner would have raised."""
    from can_bus.layout import frame_layout, physical_to_raw

    k = int(res.err_step)
    if rc == LS_ERR_BUS:
        err = -int(res.err_rc)
        if err in (errno.EAGAIN, errno.EWOULDBLOCK):
            wait = split["timeout_s"] if split is not None else float("nan")
            raise BusTimeoutError(f"step {k}: no ActuatorCmd from the firmware within {wait:g} s")
        raise BusError(f"step {k}: SocketCAN: {os.strerror(err)}")
    if rc == _ERR_PLANT:
        if res.err_rc <= -100:   # pragma: no cover - more commands than steps
            raise SuspensionError(f"compiled engine: step {k}: command bookkeeping error {res.err_rc}")
        plant.raise_for(int(res.err_rc))
    if rc == _ERR_ENCODE:
        name = "PlantStatus" if res.err_kind == _K_PSTATUS else "PlantSensors"
        m = codec.db.get_message_by_name(name)
        s = frame_layout(m).signals[int(res.err_sig)]
        physical_to_raw(name, m.get_signal_by_name(s.signal), float(res.err_value))   # raises the codec's error
        raise SignalRangeError(f"{name}.{s.signal} = {float(res.err_value)!r}: outside the signal range "
                               f"{s.range_text}")
    if rc == _ERR_DECODE:
        name = "ActuatorCmd" if res.err_kind == _K_CMD else "CtrlStatus"
        m = codec.db.get_message_by_name(name)
        data = bytes(res.err_data[:int(res.err_len)])
        msg = CodecMessage.frame(data, m.frame_id, bool(m.is_extended_frame), True, True)
        codec.decode(msg)   # raises the codec's SignalRangeError
        raise SignalRangeError(f"step {k}: {name} frame {data.hex()} carries a value outside its range")
    if rc == _ERR_FRAME:
        raise SuspensionError(f"compiled engine: step {k}: the firmware sent frame 0x{int(res.err_kind):X} of "
                              f"{int(res.err_len)} bytes, expected ActuatorCmd (then CtrlStatus)")
    raise SuspensionError(f"compiled engine: error {rc} at step {k}")   # pragma: no cover
