"""The export of a speed schedule: ``schedule.json`` -> the scheduled fixed-point design, its C and its builds;
and :func:`load_scheduled_design`, the loader of the scheduled firmware's design for later stages (HIL).

:func:`export_schedule` reads the schedule (every gain it names, checksums checked:
:func:`synthesis.schedule.read_schedule`), checks it against the configuration (the schedule's spec hash, the
wheelbase) and the DBC (each gain's record and the schedule's), chooses the table's formats and proves them
(:func:`codegen.schedule.design_scheduled`), renders ``suspension_sched.{h,c}`` and the cantools code
(:func:`codegen.render_schedule.render_schedule`) and compiles them with the host compiler (objects + ctypes
library) and arm-none-eabi-gcc for Cortex-M4 -- staged in a temporary folder and renamed into place only when
everything passed, as :func:`codegen.export.export_gain` does.

The folder (default: the schedule's own)::

    c/                          suspension_sched.h, suspension_sched.c, suspension_can.h, suspension_can.c
    obj/host, obj/arm           the built objects
    schedule_fixedpoint.json    the design (format ``suspension-schedule-fixedpoint/1``): every field of
                                :class:`~codegen.schedule.ScheduledDesign`, integers exactly, floats as their
                                shortest round-trip decimal; the schedule's checksum and the DBC record

Loading for the HIL (the lead wires it in)::

    loaded = load_scheduled_design("build/sched/schedule.json", cfg)
    loaded.design      # ScheduledDesign: what the C was rendered from (from the export when there is one)
    loaded.schedule    # GainSchedule: the float law (gain_at / filter_at)
    ScheduledReplica(loaded.design).step(inputs, speed_raw)         # firmware_model.sched_replica
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from codegen.build import ArmBuild, HostBuild
from codegen.export import (
    DBC_KEYS,
    DesignFile,
    check_export_current,
    design_from_json,
    design_to_json,
    export_slots,
    install_export,
    progress,
)
from codegen.schedule import ScheduledDesign
from suspension_core.config import ProjectConfig
from suspension_core.errors import ArtifactError

__all__ = ["SCHEDULE_FIXEDPOINT_FORMAT", "SCHEDULE_FIXEDPOINT_FILE", "SCHEDULE_FIXEDPOINT", "ScheduleExportResult",
           "ScheduleExportRecord", "LoadedScheduledDesign", "scheduled_to_json", "scheduled_from_json",
           "write_schedule_export", "load_schedule_export", "check_schedule_matches", "load_scheduled_design",
           "export_schedule"]

log = logging.getLogger(__name__)

SCHEDULE_FIXEDPOINT_FORMAT = "suspension-schedule-fixedpoint/1"
SCHEDULE_FIXEDPOINT_FILE = "schedule_fixedpoint.json"
#: the scheduled export's design file (the envelope of :mod:`codegen.export`'s, with the schedule's record)
SCHEDULE_FIXEDPOINT = DesignFile(SCHEDULE_FIXEDPOINT_FORMAT, SCHEDULE_FIXEDPOINT_FILE,
                                 (("schedule", ("file", "name", "checksum")), ("dbc", DBC_KEYS)),
                                 "suspension export --schedule")
_ARRAYS = ("K", "Ad", "Bd", "gain_ideal", "filter_ideal")


@dataclass(frozen=True)
class ScheduleExportResult:
    """What :func:`export_schedule` wrote (``arm`` is None without the Cortex-M4 build)."""

    c_dir: Path
    files: tuple[str, ...]
    design: ScheduledDesign
    fixedpoint: Path
    host: HostBuild
    arm: ArmBuild | None


@dataclass(frozen=True)
class ScheduleExportRecord:
    """A ``schedule_fixedpoint.json``: the design, the schedule's ``{"file", "name", "checksum"}``, the DBC record."""

    design: ScheduledDesign
    schedule: dict
    dbc: dict
    path: Path


@dataclass(frozen=True)
class LoadedScheduledDesign:
    """What :func:`load_scheduled_design` gives.

    Attributes
    ----------
    design : ScheduledDesign
        the scheduled firmware's integers (run it with :class:`firmware_model.sched_replica.ScheduledReplica`).
    schedule : GainSchedule
        the float law it implements.
    export : ScheduleExportRecord or None
        the export it was loaded from; None: derived in memory (no export beside the schedule).
    path : Path
        the ``schedule.json``.
    """

    design: ScheduledDesign
    schedule: Any
    export: ScheduleExportRecord | None
    path: Path

    def design_file(self, folder: str | Path) -> Path:
        """A ``schedule_fixedpoint.json`` of this design for another process to load (:func:`load_schedule_export`,
        :func:`hil.firmware_node.load_firmware`): the export's own file, or (derived in memory) one written into
        ``folder`` with the schedule's and the DBC's record, as :func:`export_schedule` writes it."""
        if self.export is not None:
            return self.export.path
        from can_bus.fingerprint import dbc_record

        return write_schedule_export(Path(folder) / SCHEDULE_FIXEDPOINT_FILE, self.design, _schedule_record(self.path),
                                     dbc_record())


def scheduled_to_json(d: ScheduledDesign) -> dict[str, Any]:
    """The JSON object of ``d``'s fields (declaration order, exact integers)."""
    return design_to_json(d, _ARRAYS)


def scheduled_from_json(doc: Any, source: str = "<schedule fixedpoint>") -> ScheduledDesign:
    """The :class:`ScheduledDesign` of a :func:`scheduled_to_json` object.

    Raises
    ------
    ArtifactError
        not an object, a missing or unknown field, a value of the wrong shape.
    """
    d = design_from_json(doc, ScheduledDesign, source, _ARRAYS)
    n = len(d.speed_raw)
    shapes = {"K": (n, 2, 10), "Ad": (n, 2, 2), "Bd": (n, 2, 1), "gain_ideal": (n, 2, 10), "filter_ideal": (n, 2, 3)}
    for name, shape in shapes.items():
        if getattr(d, name).shape != shape:
            raise ArtifactError(f"{source}: field {name} of shape {getattr(d, name).shape}: expected {shape}")
    if np.asarray(d.gain_coeffs).shape != (n, 2, 10) or np.asarray(d.filter_coeffs).shape != (n, 2, 3) \
            or len(d.recip) != n - 1:
        raise ArtifactError(f"{source}: the coefficient tables do not match the {n} grid speeds")
    return d


def write_schedule_export(path: Path, d: ScheduledDesign, schedule: dict, dbc: dict) -> Path:
    """Write ``schedule_fixedpoint.json`` atomically."""
    return SCHEDULE_FIXEDPOINT.write(path, {"schedule": schedule, "dbc": dbc}, scheduled_to_json(d))


def load_schedule_export(path: str | Path) -> ScheduleExportRecord:
    """A ``schedule_fixedpoint.json`` (``path`` the export folder or the file).

    Raises
    ------
    ArtifactError
        missing, unreadable, not JSON, another format, a field missing or of the wrong shape.
    """
    doc, p = SCHEDULE_FIXEDPOINT.read(path)
    return ScheduleExportRecord(scheduled_from_json(doc.get("design"), str(p)), doc["schedule"], doc["dbc"], p)


def _schedule_record(path: Path) -> dict[str, str]:
    """The ``schedule`` provenance record of an export of the schedule at ``path``."""
    doc = json.loads(Path(path).read_text(encoding="utf-8"))
    return {"file": Path(path).name, "name": str(doc.get("name")), "checksum": str(doc.get("checksum"))}


def check_schedule_matches(sched: Any, path: str | Path, cfg: ProjectConfig, dbc: dict,
                           config_label: str | os.PathLike[str] = "the configuration") -> None:
    """Refuse a schedule made for another configuration (spec hash, wheelbase) or another DBC (the schedule's
    record and every grid gain's).

    Raises
    ------
    ArtifactError
        one line naming the file, both values and what to run.
    """
    again = "run `suspension synth --speeds ...` again"
    if sched.spec_hash != cfg.spec_hash():
        raise ArtifactError(f"{path}: spec_hash {sched.spec_hash[:12]}... differs from {config_label} "
                            f"({cfg.spec_hash()[:12]}...): the schedule was made for another vehicle/design; {again}")
    if not math.isclose(sched.wheelbase_m, cfg.vehicle.wheelbase, rel_tol=1e-12):
        raise ArtifactError(f"{path}: wheelbase_m = {sched.wheelbase_m!r}, but {config_label} has a + b = "
                            f"{cfg.vehicle.wheelbase!r} m; {again}")
    for what, rec in [("the schedule", sched.dbc)] + [(p.gain_file, p.gain.dbc) for p in sched.points]:
        if (rec or {}).get("sha256") != dbc["sha256"]:
            raise ArtifactError(f"{path}: {what} was made for DBC sha256 {str((rec or {}).get('sha256'))[:12]}..., "
                                f"but {dbc['file']!r} is sha256 {dbc['sha256'][:12]}...; {again}")


def load_scheduled_design(schedule_path: str | Path, cfg: ProjectConfig, *, export: str | Path | None = None,
                          config_label: str | os.PathLike[str] = "the configuration") -> LoadedScheduledDesign:
    """The scheduled firmware's design for ``schedule_path`` under ``cfg`` (as :func:`codegen.export.load_design`
    for one gain).

    The schedule is read and checked (:func:`check_schedule_matches`).  When the export folder (``export``,
    default the schedule's folder) holds a ``schedule_fixedpoint.json``, the design is loaded from it -- after
    checking that it was exported from this very schedule (checksum), for the current DBC and at the
    configuration's Ts and force limit; otherwise the design is derived in memory by
    :func:`codegen.schedule.design_scheduled`, as the export would.

    Raises
    ------
    ArtifactError
        a corrupt schedule or gain, a spec-hash / wheelbase / DBC mismatch, an unreadable or stale export.
    """
    from can_bus.fingerprint import dbc_record
    from codegen.schedule import design_scheduled
    from synthesis.schedule import read_schedule

    schedule_path = Path(schedule_path)
    sched = read_schedule(schedule_path)
    dbc = dbc_record()
    check_schedule_matches(sched, schedule_path, cfg, dbc, config_label)
    folder = Path(export) if export is not None else schedule_path.parent
    if export is None and not (folder / SCHEDULE_FIXEDPOINT_FILE).exists():
        log.info("%s: no export beside it: scheduled fixed-point design derived in memory", schedule_path)
        return LoadedScheduledDesign(design_scheduled(sched, Ts=cfg.controller.Ts, umax=cfg.design.umax), sched, None,
                                     schedule_path)
    rec = load_schedule_export(folder)
    again = f": run `suspension export --schedule {schedule_path}` again"
    if rec.schedule["checksum"] != _schedule_record(schedule_path)["checksum"]:
        raise ArtifactError(f"{rec.path}: exported from schedule {rec.schedule['name']!r} checksum "
                            f"{str(rec.schedule['checksum'])[:12]}..., not from {schedule_path}" + again)
    check_export_current(rec.path, rec.dbc, dbc, (("Ts", rec.design.Ts, cfg.controller.Ts),
                                                  ("umax", rec.design.umax, cfg.design.umax)), config_label, again)
    return LoadedScheduledDesign(rec.design, sched, rec, schedule_path)


def export_schedule(schedule_path: str | Path, cfg: ProjectConfig, out: str | Path | None = None, *, arm: bool = True,
                    config_label: str | os.PathLike[str] = "the configuration",
                    on_progress: Callable[[int, int, str], None] | None = None) -> ScheduleExportResult:
    """Run the export of a schedule (module docstring).

    Parameters
    ----------
    schedule_path
        the ``schedule.json``.
    cfg
        the configuration it must match; ``config_label`` names it in messages.
    out
        the C folder (default ``c/`` beside the schedule); ``obj/`` and ``schedule_fixedpoint.json`` go beside it.
    arm
        also build for Cortex-M4.
    on_progress
        ``on_progress(i, n, what)`` before each stage.

    Raises
    ------
    ArtifactError
        corrupt schedule or gain, a configuration or DBC mismatch.
    ConfigError
        an output that cannot be written or holds files the export did not write.
    GainOverflowError, FixedPointError
        the table does not fit (names the grid point and the element).
    ToolchainError
        a compiler is missing or refused the code.
    """
    from can_bus.fingerprint import dbc_record
    from codegen.render_schedule import render_schedule
    from codegen.schedule import design_scheduled
    from synthesis.schedule import read_schedule

    schedule_path = Path(schedule_path)
    sched = read_schedule(schedule_path)
    dbc = dbc_record()
    check_schedule_matches(sched, schedule_path, cfg, dbc, config_label)
    c_dir = Path(out) if out is not None else schedule_path.resolve().parent / "c"
    _, fp_path = export_slots(c_dir, SCHEDULE_FIXEDPOINT)
    announce = progress(on_progress, 4 if arm else 3)
    announce(1, f"the fixed-point table ({len(sched.points)} grid speeds) and its proofs")
    design = design_scheduled(sched, Ts=cfg.controller.Ts, umax=cfg.design.umax)
    announce(2, "the C (templates, cantools)")
    files = render_schedule(design)
    host, arm_build = install_export(
        c_dir, fp_path, files, lambda p: write_schedule_export(p, design, _schedule_record(schedule_path), dbc),
        arm, announce)
    log.info("export: %s -> %s (%d files, %s)", schedule_path, c_dir, len(files), fp_path.name)
    return ScheduleExportResult(c_dir=c_dir, files=tuple(sorted(files)), design=design, fixedpoint=fp_path,
                                host=host, arm=arm_build)
