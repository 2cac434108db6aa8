"""Lockstep hardware-in-the-loop: the plant emulator and the firmware replica, talking only over CAN.

Two nodes, each with its own endpoint of the same bus (:func:`can_bus.factory.open_bus`; by default
a private python-can virtual channel), exchange nothing but frames:

* the **plant node** (:class:`hil.plant.PlantEmulator` and its own :class:`~can_bus.codec.Codec`)
  sends ``PlantSensors`` at every step ``k`` (the DBC quantisation is the codec's), plus
  ``PlantStatus`` every 10 steps; it then *waits* for the ``ActuatorCmd`` of step ``k`` (lockstep),
  checks its E2E protection, decodes it, registers it with ``plant.command(k, u)`` (the plant applies
  it one delay later) and integrates to ``(k + 1) Ts``;
* the **firmware node** (:class:`firmware_model.loop.FirmwareLoop`, its own codec) waits for the
  sensor frame of step ``k``, ticks at virtual time ``k Ts`` and sends what the tick returns
  (``ActuatorCmd``, and ``CtrlStatus`` every 10 ticks).

Time is virtual (``k Ts``), so a run is deterministic: the same :class:`~hil.scenario.Scenario` gives the same
signals, metrics and CAN frames.  The two nodes are run alternately in one thread (a cooperative
lockstep schedule); neither reads the other's objects.  An *uncontrolled* run has no firmware node
(zero force) and is the reference for comparisons.

With ``faults`` (a :class:`hil.faults.FaultPlan`; lockstep, in-process firmware) the plant node's
transmitted frames pass through a :class:`hil.injector.FaultInjector` (lost, corrupted, repeated,
out-of-range sensor frames; firmware restarts); a step whose sensor frame was lost is still ticked
by the firmware, on what did arrive, and ``metrics.json`` records ``faults_injected``.

The parts, one module each: what to run (:mod:`hil.scenario`), the two nodes (:mod:`hil.nodes`), the
loops that drive them (:mod:`hil.drive`) and the run's files (:mod:`hil.outputs`).  This module puts
them together: :func:`run_scenario` checks the request, builds the plant, the road and the firmware
(:func:`build_world`), opens the bus (:func:`resolve_bus`) and the run folder (:func:`open_run_dir`),
drives the run and writes what it recorded.

Examples
--------
>>> sc = Scenario(controller="uncontrolled", road="bump", duration=0.05)   # doctest: +SKIP
>>> res = run_scenario(sc, runs_dir=tmp)                                      # doctest: +SKIP
>>> res.run_dir.name, res.steps, res.partial                                 # doctest: +SKIP
('none-bump-...', 50, False)
"""

from __future__ import annotations

import hashlib
import logging
import re
import shutil
import tempfile
import time
import uuid
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from can_bus.codec import Codec
from can_bus.factory import open_bus, resolve_spec
from firmware_model.firmware import FIRMWARE_IMPLS, firmware_loop
from hil.drive import Rows, RunState, lockstep, realtime
from hil.faults import FaultPlan
from hil.firmware_node import status_dict
from hil.injector import FaultInjector
from hil.nodes import LOCKSTEP_TIMEOUT_S, FirmwareNode, PlantNode
from hil.outputs import (
    DEFAULT_CAN_LOG,
    INT_COLUMNS,
    METRICS_FILE,
    SIGNALS_FILE,
    CanLog,
    can_log_file,
    make_run_dir,
    write_outputs,
)
from hil.plant import PlantEmulator
from hil.scenario import RunResult, Scenario
from suspension_core.errors import ConfigError
from vehicle.metrics import ConstraintLimits

__all__ = ["FIRMWARE_PLACES", "MODES", "PLANT_IMPLS", "build_world", "can_log_channel", "open_run_dir", "resolve_bus",
           "run_scenario"]

log = logging.getLogger(__name__)

#: driving modes of :func:`run_scenario`
MODES = ("lockstep", "realtime")
#: where the firmware node may run
FIRMWARE_PLACES = ("inprocess", "process", "external")
#: the plant emulators: Python (:class:`hil.plant.PlantEmulator`) or compiled (:class:`hil.cplant.CPlantEmulator`)
PLANT_IMPLS = ("python", "c")


def resolve_bus(bus: str | None) -> tuple[str, dict[str, Any]]:
    """Resolve the user's bus choice: ``virtual`` -> a private virtual channel (timestamps preserved);
    a bare SocketCAN interface name such as ``vcan0`` -> ``socketcan:vcan0``."""
    if bus is None or bus == "virtual":
        return f"virtual:hil-{uuid.uuid4().hex[:12]}", {"preserve_timestamps": True}
    if isinstance(bus, str) and re.fullmatch(r"v?can\d{1,3}", bus.strip()):
        bus = f"socketcan:{bus.strip()}"
    spec = resolve_spec(bus)
    if spec.interface == "virtual":
        return f"virtual:{spec.channel}", {"preserve_timestamps": True}
    return bus, {}


def can_log_channel(spec: str) -> str:
    """The interface a candump log names for bus ``spec``: the SocketCAN interface, else ``vcan0``.

    Examples
    --------
    >>> can_log_channel("socketcan:vcan1"), can_log_channel("virtual:hil-1a2b")
    ('vcan1', 'vcan0')
    """
    kind, _, channel = spec.partition(":")
    return channel if kind == "socketcan" and channel else "vcan0"


def open_run_dir(scenario: Scenario, runs_dir: str | Path, name: str | None,
                 faults: FaultPlan | None = None, can_log: str = DEFAULT_CAN_LOG) -> tuple[Path, dict[str, Path]]:
    """Make the run's folder and name its files: ``(run_dir, {"signals", "can_log", "metrics"})``.

    The default id is ``<scenario name>-<scenario digest>`` (with faults ``<scenario name>-faults-<hash of
    the scenario and the plan>``), suffixed if taken; a ``name`` given is refused if taken.  ``can_log``:
    the CAN log's format (:data:`hil.outputs.CAN_LOG_FORMATS`; ``none``: no ``can_log`` entry).
    """
    log_name = can_log_file(can_log)   # a bad format is refused before the folder is made
    default_name = f"{scenario.name}-{scenario.digest()}"
    if faults is not None:
        fh = hashlib.sha256(f"{scenario.digest()}|{faults.spec()}".encode()).hexdigest()[:8]
        default_name = f"{scenario.name}-faults-{fh}"
    run_dir = make_run_dir(runs_dir, name or default_name, user_given=name is not None)
    files = {"signals": run_dir / SIGNALS_FILE, "can_log": run_dir / log_name if log_name else None,
             "metrics": run_dir / METRICS_FILE}
    return run_dir, {k: v for k, v in files.items() if v is not None}


def build_world(scenario: Scenario, cfg: Any) -> tuple[Any, Any, Any, ConstraintLimits]:
    """What a run of ``scenario`` under configuration ``cfg`` is made of: ``(vehicle, road, firmware, limits)``
    -- the vehicle at the scenario's speed, its road, the firmware's design as exported
    (:class:`codegen.export.LoadedDesign` from :func:`codegen.export.load_design`, for a schedule
    :class:`codegen.export_schedule.LoadedScheduledDesign`; None uncontrolled) and the
    constraint limits at the scenario's mass."""
    from vehicle.drive import DrivenRoad
    from vehicle.road import Bump, RandomRoad

    vehicle = cfg.vehicle
    road: Bump | RandomRoad | DrivenRoad
    profile = scenario.speed_profile
    if profile is not None and scenario.varying_speed:
        # the road as a function of position, driven with the profile (the rear wheel at s(t) - (a + b)); the
        # random road is the spatial profile of the same seed as at constant speed
        reference = vehicle.speed
        vehicle = replace(vehicle, speed_kmh=profile.initial_speed * 3.6)
        road = DrivenRoad.for_run(scenario.road, profile, scenario.duration, road_class=scenario.road_class,
                                  seed=scenario.seed, reference_speed=reference)
    else:
        speed = scenario.constant_speed
        if speed is not None:
            vehicle = replace(vehicle, speed_kmh=speed * 3.6)
        v = vehicle.speed
        if scenario.road == "bump":
            road = Bump(speed=v)
        else:
            road = RandomRoad.generate(scenario.road_class, speed=v, duration=scenario.duration + 1.0,
                                       seed=scenario.seed)
    firmware: Any = None
    if scenario.gain_path is not None and scenario.scheduled:
        from codegen.export_schedule import load_scheduled_design

        # the scheduled firmware as exported: its table over the schedule's speeds
        firmware = load_scheduled_design(scenario.gain_path, cfg)
    elif scenario.gain_path is not None:   # controlled
        from codegen.export import load_design

        # the firmware as exported: preview delay of the configuration's (nominal) speed
        firmware = load_design(scenario.gain_path, cfg)
    limits = ConstraintLimits.from_params(vehicle, scenario.mass, zmax=cfg.design.zmax, umax=cfg.design.umax)
    return vehicle, road, firmware, limits


def run_scenario(scenario: Scenario, *, config: Any = None, bus: str | None = "virtual",
                 runs_dir: str | Path = "runs", name: str | None = None,
                 on_step: Callable[[int, int], None] | None = None, codec_factory: Callable[[], Codec] = Codec,
                 mode: str = "lockstep", firmware: str | None = None, faults: FaultPlan | None = None,
                 firmware_impl: str = "replica", plant_impl: str = "python",
                 can_log: str = DEFAULT_CAN_LOG) -> RunResult:
    """Run ``scenario`` and write ``runs/<id>/``.

    Parameters
    ----------
    scenario : Scenario
    config : ProjectConfig, optional
        default :func:`suspension_core.config.load_config` (the embedded default).
    bus : str, optional
        ``"virtual"`` (a private in-process channel, default), ``virtual:<name>``,
        ``socketcan:<ifname>``, or None/``"auto"`` (see :func:`can_bus.factory.open_bus`).
    runs_dir : path
        parent of the run folder.
    name : str, optional
        run id (refused if taken); default ``<scenario.name>-<hash>`` (suffixed if taken).
    on_step : callable, optional
        ``on_step(k, n)`` after every step (progress; raising KeyboardInterrupt stops the run).
    codec_factory : callable
        makes each node's codec (default :class:`can_bus.codec.Codec`).
    mode : {"lockstep", "realtime"}
        lockstep: virtual time, deterministic, as fast as the nodes go (the plant waits for the
        actuator frame of step ``k``); realtime: the plant samples on the wall clock every Ts and
        applies whatever arrived (commands are issued at their reception time, so the loop's own
        latency adds to tau); cycle jitter, deadline misses and command latency are recorded.
    firmware : {"inprocess", "process"}, optional
        where the firmware node runs: in this process (the virtual bus: cooperatively in lockstep,
        in a thread in real time) or as a separate process (``python -m hil.firmware_node``; needs
        SocketCAN).  Default: ``process`` on SocketCAN, ``inprocess`` on the virtual bus.
    faults : FaultPlan, optional
        faults injected into the frames the plant sends, and firmware restarts
        (:mod:`hil.faults`); lockstep with an in-process firmware only.  ``metrics.json`` records
        them under ``faults_injected``.
    firmware_impl : {"replica", "c"}
        the firmware the node runs: the Python replica (:class:`firmware_model.loop.FirmwareLoop`,
        default) or the generated C loop (``suspension_fw.c`` rendered from the gain and compiled for
        this host, called through ctypes: :class:`firmware_model.c_loop.CFirmwareLoop`).  Both take
        and send the same frames; ``metrics.json`` records which ran (``timing.firmware_impl``).
    plant_impl : {"python", "c"}
        the plant emulator: :class:`hil.plant.PlantEmulator` (default) or its compiled twin
        :class:`hil.cplant.CPlantEmulator` (the same integrator in C, states equal to ~1e-16 relative;
        random and bump roads), recorded as ``timing.plant_impl``.
    can_log : {"asc", "blf", "log", "none"}
        the CAN log, written by python-can's writers: ``can.asc`` (Vector ASC, default), ``can.blf``
        (Vector BLF), ``can.log`` (candump log), or none (``metrics.json`` -> ``can_log``;
        :class:`hil.outputs.CanLog`).

    Returns
    -------
    RunResult
        ``partial`` is True when the run was interrupted (Ctrl-C): what was logged is kept.

    Raises
    ------
    ConfigError, ArtifactError, BusError
    """
    if config is None:
        from suspension_core.config import load_config

        config = load_config()
    if mode not in MODES:
        raise ConfigError(f"HIL mode {mode!r}: expected one of {', '.join(MODES)}")
    can_log_file(can_log)
    if scenario.gain_path is not None and not scenario.gain_path.is_file():
        raise ConfigError(f"gain file {str(scenario.gain_path)!r} not found")
    spec, bus_kw = resolve_bus(bus)
    virtual = spec.startswith("virtual:")
    if firmware is None:   # on a real adapter the firmware is the ECU on the bus: nothing here may command it
        firmware = "inprocess" if virtual else ("external" if _hardware(spec) else "process")
    if firmware not in FIRMWARE_PLACES:
        raise ConfigError(f"firmware placement {firmware!r}: expected one of {', '.join(FIRMWARE_PLACES)}")
    if firmware_impl not in FIRMWARE_IMPLS:
        raise ConfigError(f"firmware implementation {firmware_impl!r}: expected one of {', '.join(FIRMWARE_IMPLS)}")
    if plant_impl not in PLANT_IMPLS:
        raise ConfigError(f"plant implementation {plant_impl!r}: expected one of {', '.join(PLANT_IMPLS)}")
    if firmware in ("process", "external") and virtual:
        raise ConfigError(f"firmware = {firmware!r} over {bus or 'virtual'!r}: the virtual bus is in-process; "
                          "a firmware outside this process needs SocketCAN (--bus socketcan:vcan0) or an adapter")
    if firmware != "external" and _hardware(spec) and scenario.controlled:
        raise ConfigError(f"firmware = {firmware!r} over the adapter {spec!r}: on a real bus the firmware is the ECU "
                          "connected to it (firmware = 'external'); an emulated one would command the same actuators")
    if faults is not None:
        if not isinstance(faults, FaultPlan):
            raise ConfigError(f"faults = {faults!r}: expected a FaultPlan (hil.faults.parse_faults)")
        if not scenario.controlled:
            raise ConfigError("faults with controller 'uncontrolled': fault injection needs a firmware node")
        if mode != "lockstep" or firmware != "inprocess":
            raise ConfigError(f"faults with mode {mode!r} and firmware {firmware!r}: fault injection is "
                              "available in lockstep with an in-process firmware only (the virtual bus)")
    Ts = float(config.controller.Ts)
    n = round(scenario.duration / Ts)
    injector = None
    if faults is not None:
        injector = FaultInjector(faults, codec_factory(), Ts, n, config.can)   # validates the plan against the run
    vehicle, road, firmware_design, limits = build_world(scenario, config)
    plant: Any   # PlantEmulator, or its compiled twin hil.cplant.CPlantEmulator (the same interface)
    if plant_impl == "c":
        from hil.cplant import CPlantEmulator

        plant = CPlantEmulator(vehicle, road, scenario.delay, Ts, float(config.design.umax), ms=scenario.mass)
    else:
        plant = PlantEmulator(vehicle, road, scenario.delay, Ts, float(config.design.umax), ms=scenario.mass)
    run_dir, files = open_run_dir(scenario, runs_dir, name, faults, can_log)
    rows = Rows(n)
    state = RunState()
    fw_status: dict[str, Any] | None = None
    fw = None
    try:
        pcodec = injector.codec if injector is not None else codec_factory()
        if scenario.controlled and firmware == "inprocess":
            # set-up, as the plant's above, before the timed run: the C firmware is rendered and loaded from
            # the build cache (tens of ms), the replica built
            fw = firmware_loop(firmware_design.design, firmware_impl, codec=codec_factory())
    except Exception:
        shutil.rmtree(run_dir, ignore_errors=True)   # leave no empty run folder behind
        raise
    wall0 = time.perf_counter()

    try:
        with CanLog(files.get("can_log"), channel_name=can_log_channel(spec)) as canlog, \
                open_bus(spec, **bus_kw) as bus_p, tempfile.TemporaryDirectory(prefix="hil-node-") as node_dir:
            pnode = PlantNode(plant, bus_p, pcodec, canlog, scenario.controlled, injector)
            proc = fw_bus = None
            try:
                if fw is not None:
                    fw_bus = open_bus(spec, **bus_kw)
                elif scenario.controlled and firmware == "process":
                    from hil.firmware_node import FirmwareProcess

                    proc = FirmwareProcess(firmware_design.design_file(node_dir), spec, mode, n, node_dir,
                                           lockstep_timeout_s=LOCKSTEP_TIMEOUT_S, impl=firmware_impl)
                    proc.start()
                try:
                    if mode == "lockstep":
                        fnode = FirmwareNode(fw, fw_bus, fw.codec) if fw is not None and fw_bus is not None else None
                        if injector is not None and fnode is not None:
                            fnode.tx_filter = injector.filter_commands
                            if faults is not None and faults.babble:
                                pnode.babbler = open_bus(spec, **bus_kw)
                        lockstep(pnode, fnode, plant, n, Ts, rows, on_step, state,
                                 external=proc is not None or firmware == "external")
                    else:
                        realtime(pnode, plant, n, Ts, rows, on_step, state, fw, fw_bus)
                except KeyboardInterrupt:
                    state.interrupted = True
                    log.warning("interrupted at step %d of %d: keeping the partial run", len(rows), n)
                if fw is not None:
                    fw_status = status_dict(fw)
                elif proc is not None:
                    out = proc.stop() if state.interrupted else proc.finish()
                    fw_status = out["status"] if out else None
                    proc = None
            finally:
                if proc is not None:
                    proc.kill()
                if fw_bus is not None:
                    fw_bus.shutdown()
                if pnode.babbler is not None:
                    pnode.babbler.shutdown()
    except Exception:
        if not rows:   # failed while setting up: leave no empty run folder behind
            shutil.rmtree(run_dir, ignore_errors=True)
        raise
    wall = time.perf_counter() - wall0
    timing = dict(mode=mode, firmware=(firmware if scenario.controlled else None),
                  firmware_impl=(firmware_impl if scenario.controlled else None), plant_impl=plant_impl,
                  wall_time_s=wall, wall_clock_start=canlog.start,   # s since the epoch: the CAN log's dates
                  plant_node_s=state.t_plant, firmware_node_s=state.t_fw, **state.realtime_stats(Ts))
    steps = len(rows)
    write_csv = None
    if plant_impl == "c":   # compiled code was chosen: its CSV writer too (the same bytes)
        from hil.engine import write_signals_csv_c

        def write_csv(path, d, columns):
            write_signals_csv_c(path, d, columns, INT_COLUMNS)
    metrics, data = _finish(scenario, rows, plant, road, limits, files, steps, n, state.interrupted, fw_status, pnode,
                            canlog, timing, spec, Ts, injector, write_csv)
    return RunResult(run_dir=run_dir, steps=steps, partial=state.interrupted, metrics=metrics, files=files,
                     signals=data)


def _hardware(spec: str) -> bool:
    """Is bus ``spec`` a real adapter (:attr:`can_bus.factory.BusSpec.hardware`)?"""
    from can_bus.factory import resolve_spec

    return bool(resolve_spec(spec).hardware) if not spec.startswith(("virtual:", "socketcan:vcan")) else False


def _finish(scenario, rows, plant, road, limits, files, steps, n, interrupted, fw_status, pnode, canlog, timing, spec,
            Ts, injector=None, write_csv=None) -> tuple[dict[str, Any], np.ndarray]:
    """The run's E2E counters, gathered from its nodes, and :func:`hil.outputs.write_outputs`."""
    e2e: dict[str, Any] = {"plant": {"actuator_bad_frames": pnode.bad_cmd, "foreign_frames": pnode.foreign,
                                     **{f"actuator_{k}": v for k, v in asdict(pnode.monitor.counters).items()}}}
    if fw_status is not None:
        e2e["firmware"] = fw_status
    if scenario.controlled:
        e2e["ctrl_status_frame"] = pnode.ctrl_status
    return write_outputs(scenario, rows.array(), plant, road, limits, files, n, interrupted, e2e, canlog.frames, timing,
                         spec, Ts, injector.summary() if injector is not None else None, write_csv)
