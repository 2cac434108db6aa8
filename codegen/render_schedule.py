"""Render the C of the speed-scheduled controller (``suspension_sched.h`` / ``suspension_sched.c``) from a
:class:`~codegen.schedule.ScheduledDesign`, beside the cantools pack/unpack code of the DBC.

The templates (``templates/suspension_sched.*.j2``) sit beside the fixed-speed controller's, which this module
does not touch (its generated C stays byte-identical).  The constants shared with the fixed-speed controller
(timing, CAN frames, modes, input indices, force limits) are taken from
:func:`codegen.render.header_context` of the first grid point's design, renamed ``SUSPENSION_SCHED_*``, so both
controllers describe them alike.  Output is deterministic.
"""

from __future__ import annotations

import logging
from typing import Any

from codegen.fixedpoint import INT64_MAX
from codegen.render import (
    CAN_DATABASE_NAME,
    CAN_HEADER_NAME,
    SCHED_HEADER_NAME,
    SCHED_SOURCE_NAME,
    Constant,
    cantools_sources,
    environment,
    header_context,
    render_firmware,
)
from codegen.schedule import RECIP_SHIFT, W_BITS, W_ONE, ScheduledDesign, point_design

__all__ = ["sched_header_context", "sched_source_context",
           "render_schedule"]

log = logging.getLogger(__name__)

_P = "SUSPENSION_SCHED_"
_CTRL = "SUSPENSION_CTRL_"


def _g(x: float) -> str:
    return f"{x:.10g}"


def _rename(cs: list[Constant]) -> list[Constant]:
    return [Constant(c.name.replace(_CTRL, _P, 1), c.literal, c.comment) for c in cs]


def _generator_version() -> str:
    import importlib.metadata

    try:
        return importlib.metadata.version("suspension-ecu")
    except importlib.metadata.PackageNotFoundError:  # pragma: no cover
        return "unknown"


def sched_header_context(design: ScheduledDesign, db: Any = None, dbc_name: str = "suspension.dbc") -> dict[str, Any]:
    """Context of ``suspension_sched.h.j2``: every constant with its real value, in groups."""
    d = design
    base = header_context(point_design(d, 0), db, dbc_name)
    timing = [c for c in _rename(base["timing"]) if "PREVIEW_DELAY" not in c.name]
    inputs = _rename(base["inputs"])
    inputs.insert(1, Constant(f"{_P}N_POINTS", f"{d.n_points}u", "grid speeds"))
    inputs.insert(2, Constant(f"{_P}N_SEG", f"{d.n_points - 1}u", "segments between them"))
    sched = [
        Constant(f"{_P}W_BITS", f"{W_BITS}u", "the interpolation weight W is Q16: 0 .. W_ONE"),
        Constant(f"{_P}W_ONE", f"{W_ONE}u", "weight 1 (the upper grid point)"),
        Constant(f"{_P}RECIP_SHIFT", f"{RECIP_SHIFT}u",
                 "W = (dv * RECIP_i) >> RECIP_SHIFT, RECIP_i = round(2^32 / dV_i)"),
        Constant(f"{_P}SPEED_RAW_MAX", f"{d.speed_raw_max}u",
                 f"VehicleSpeed uint16 maximum = {_g(d.speed_raw_max * d.speed_lsb)} km/h"),
    ]
    for i, (raw, v, dl, gname) in enumerate(zip(d.speed_raw, d.speeds_kmh, d.preview_delays, d.gain_names)):
        sched.append(Constant(f"{_P}SPEED_RAW_{i}", f"{raw}u",
                              f"grid point {i}: {_g(v)} km/h, preview d = {_g(dl)} s, gain {gname}"))
    for i, (r, e) in enumerate(zip(d.recip, d.weight_error)):
        dv = d.speed_raw[i + 1] - d.speed_raw[i]
        sched.append(Constant(f"{_P}RECIP_{i}", f"{r}u",
                              f"round(2^32 / {dv}): segment {i}, |W / 2^16 - w| <= {e:.3g}"))
    gains = []
    for r, (s, acc) in enumerate(zip(d.gain_shift, d.gain_acc_bound)):
        gains.append(Constant(f"{_P}K_SHIFT_{r}", str(s),
                              f"{d.force_signals[r]} row: Q{31 - s}.{s} at every speed; accumulator bound {acc} "
                              f"= {acc / INT64_MAX:.4f} of 2^63 - 1"))
    eta = []
    for i, (f, lsb, unit, b) in enumerate(zip(d.eta_frac_bits, d.eta_lsb, d.eta_units, d.eta_bound)):
        eta.append(Constant(f"{_P}ETA_FRAC_{i}", str(f), f"eta{i + 1} LSB = {_g(d.input_lsb[-1])} x 2^{-f} = "
                                                         f"{_g(lsb)} {unit}"))
        eta.append(Constant(f"{_P}ETA_BOUND_{i}", f"INT64_C({b})",
                            f"|eta{i + 1}| <= {_g(b * lsb)} {unit} = {_g(b / 2.0 ** 31)} of 2^31 (proven: "
                            f"{d.proof_cells} cells per segment, small gain <= {d.proof_gain:.3g}); the clamp"))
    for i, (s, acc) in enumerate(zip(d.filter_shift, d.filter_acc_bound)):
        eta.append(Constant(f"{_P}ETA_SHIFT_{i}", str(s),
                            f"eta{i + 1} row: Q{31 - s}.{s} at every speed; accumulator bound {acc} = "
                            f"{acc / INT64_MAX:.4f} of 2^63 - 1"))
    groups = [
        {"title": "Timing", "constants": timing},
        {"title": "CAN frames (from the DBC)", "constants": _rename(base["can"])},
        {"title": "Modes (DBC value table of ActuatorCmd.Mode)", "constants": _rename(base["modes"])},
        {"title": "Inputs: index into in[] (raw int32 PlantSensors signals) and the table's size",
         "constants": inputs},
        {"title": "Forces and limits (ForceF / ForceR raw units)", "constants": _rename(base["limits"])},
        {"title": "Speed grid and interpolation (raw VehicleSpeed)", "constants": sched},
        {"title": "Gain rows: force LSB = K_r_j(v) * 2^-K_SHIFT_r * in_j LSB", "constants": gains},
        {"title": "Preview filter formats, proven bounds, row shifts", "constants": eta},
    ]
    return {
        "header_name": SCHED_HEADER_NAME, "source_name": SCHED_SOURCE_NAME, "generator_version": _generator_version(),
        "name": d.name, "controller": d.controller, "n_points": d.n_points,
        "speeds": ", ".join(_g(v) for v in d.speeds_kmh), "spec_hash": d.spec_hash or "(none)", "dbc_name": dbc_name,
        "speed_lsb": _g(d.speed_lsb), "proof_cells": d.proof_cells, "ramp_comment": base["ramp_comment"],
        "groups": groups,
    }


def _snake(name: str) -> str:
    import re

    return re.sub(r"(?<=[a-z0-9])(?=[A-Z])", "_", name).lower()


def sched_source_context(design: ScheduledDesign, db: Any = None) -> dict[str, Any]:
    """Context of ``suspension_sched.c.j2``: the tables, the frame checks, the input map."""
    from can_bus.layout import load_database
    from codegen.schedule import SPEED_SIGNAL

    db = db if db is not None else load_database()
    d = design
    can_checks = []
    for m in sorted(db.messages, key=lambda m: m.frame_id):
        up = _snake(m.name).upper()
        can_checks.append({"ours": f"{_P}CAN_{up}_ID", "theirs": f"{CAN_DATABASE_NAME.upper()}_{up}_FRAME_ID"})
        can_checks.append({"ours": f"{_P}CAN_{up}_LENGTH", "theirs": f"{CAN_DATABASE_NAME.upper()}_{up}_LENGTH"})
    points = []
    for i in range(d.n_points):
        points.append({
            "comment": f"{_g(d.speeds_kmh[i])} km/h ({d.gain_names[i] if d.gain_names else ''})",
            "gain": [[f"INT32_C({c})" for c in row] for row in d.gain_coeffs[i]],
            "filter": [[f"INT32_C({c})" for c in row] for row in d.filter_coeffs[i]],
        })
    return {
        "source_name": SCHED_SOURCE_NAME, "header_name": SCHED_HEADER_NAME, "can_header_name": CAN_HEADER_NAME,
        "generator_version": _generator_version(), "name": d.name, "controller": d.controller,
        "can_checks": can_checks,
        "speed_names": [f"{_P}SPEED_RAW_{i}" for i in range(d.n_points)],
        "recip_names": [f"{_P}RECIP_{i}" for i in range(d.n_points - 1)],
        "points": points,
        "input_fields": [{"index_name": f"{_P}IN_{_snake(s).upper()}", "field": _snake(s)} for s in d.input_signals],
        "speed_field": _snake(SPEED_SIGNAL),
    }


def render_schedule(design: ScheduledDesign, db: Any = None, dbc_name: str = "suspension.dbc",
                    rules: Any = None) -> dict[str, str]:
    """The scheduled controller's files: ``suspension_sched.h``, ``suspension_sched.c``, the firmware loop around
    it (``suspension_fw.h`` / ``suspension_fw.c``, :func:`codegen.render.render_firmware`, the same loop as the
    fixed-gain controller's with the speed held with the sample; ``rules`` its thresholds) and the cantools
    ``suspension_can.h`` / ``suspension_can.c`` (file name -> text)."""
    env = environment()
    out = {
        SCHED_HEADER_NAME: env.get_template(SCHED_HEADER_NAME + ".j2").render(
            **sched_header_context(design, db, dbc_name)),
        SCHED_SOURCE_NAME: env.get_template(SCHED_SOURCE_NAME + ".j2").render(**sched_source_context(design, db)),
    }
    out.update(render_firmware(design, db, rules))
    out.update(cantools_sources(db))
    return out
