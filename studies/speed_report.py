"""The report against speed: predicted stationary ride and constraint ratios of a speed schedule, the single
design of the configured speed and the passive car, on ISO 8608 roads over a speed grid (issue 17), with room
for HIL-measured rows.

At each speed ``v`` (nominal body mass, constant actuator delay ``tau_c + Ts``: the mean delay plus the ECU's
sample-and-hold, as in the ride design's RMS grid) :func:`synthesis.comfort.predicted_ride` gives the stationary
RMS on the road class at ``v``, with the exact wheelbase delay ``d(v)`` at the rear wheel:

* **scheduled**: ``K(v)`` and the ECU's filter interpolated by the schedule's rule
  (:meth:`synthesis.schedule.GainSchedule.gain_at`, :func:`synthesis.schedule_design.ecu_filter`), held beyond
  the grid;
* **single**: the one gain of the configured speed with *its* preview filter (the Pade filter of ``d`` at the
  configured speed: the firmware of that design does not know the speed), so above or below that speed its
  preview is mistimed;
* **passive**: ``K = 0``.

The constraint ratios are **3-sigma** values of the stationary Gaussian responses over their limits, the worse of
front and rear: suspension travel ``3 sigma / zmax``, dynamic tyre load ``3 sigma / static load``, actuator force
``3 sigma / umax`` (a ratio below 1: the limit is exceeded about 0.3 % of the time).

Examples
--------
>>> from suspension_core.config import load_config
>>> cfg = load_config()
>>> rows = speed_rows(cfg, None, None, speeds_kmh=(45.0,), road_classes=("B",))
>>> [(r.controller, r.speed_kmh, r.road_class) for r in rows]
[('passive', 45.0, 'B')]
>>> 0.2 < rows[0].rms_d2zc < 0.5 and rows[0].heave_ratio == 1.0
True
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from studies.markdown import fmt, md_table
from synthesis.artifact import GainArtifact
from synthesis.comfort import predicted_ride
from synthesis.schedule import GainSchedule
from synthesis.schedule_design import ecu_filter

__all__ = ["SpeedRow", "DEFAULT_SPEEDS_KMH", "speed_rows", "speed_table", "plot_speed_rows", "write_speed_report"]

log = logging.getLogger(__name__)

#: the report's default speed grid (km/h)
DEFAULT_SPEEDS_KMH = tuple(float(v) for v in range(20, 131, 10))


@dataclass(frozen=True)
class SpeedRow:
    """One controller at one speed on one road class: predicted (``source="predicted"``) or measured."""

    controller: str          # "scheduled", "single <v> km/h", "passive" (or any label for measured rows)
    speed_kmh: float
    road_class: str
    rms_d2zc: float          # RMS body heave acceleration (m/s^2)
    rms_d2phi: float         # RMS pitch acceleration (rad/s^2)
    heave_ratio: float       # ... relative to the passive car at the same speed and road
    pitch_ratio: float
    travel_ratio: float      # 3 sigma suspension travel / zmax (worse of front, rear)
    tyre_ratio: float        # 3 sigma dynamic tyre load / static load
    force_ratio: float       # 3 sigma actuator force / umax
    source: str = "predicted"


def _row(label: str, v: float, cls: str, r, base, spec) -> SpeedRow:
    q = r.rms
    return SpeedRow(label, float(v), cls, q["d2zc"], q["d2phi"], q["d2zc"] / base["d2zc"], q["d2phi"] / base["d2phi"],
                    3.0 * max(q["defl_f"], q["defl_r"]) / spec.zmax, 3.0 * max(q["tyre_f"], q["tyre_r"]),
                    3.0 * max(q["u_f"], q["u_r"]) / spec.umax)


def speed_rows(cfg, schedule: GainSchedule | None, single: GainArtifact | None, *,
               speeds_kmh: Sequence[float] = DEFAULT_SPEEDS_KMH, road_classes: Sequence[str] = ("B", "C"),
               measured: Sequence[SpeedRow] = ()) -> list[SpeedRow]:
    """The predicted rows (module notes) for the schedule and the single design (either may be None) and the
    passive car, at every speed and road class, followed by ``measured``.

    Raises
    ------
    ValueError
        a speed not in ``(0, 300]`` km/h, or the single gain is not a preview controller of shape (2, 10).
    """
    if single is not None and np.asarray(single.K).shape != (2, 10):
        raise ValueError(f"single gain {single.name}: K of shape {np.asarray(single.K).shape}, expected (2, 10)")
    spec, Ts = cfg.design, cfg.controller.Ts
    ms = cfg.vehicle.ms
    tau = 0.5 * (spec.tau_min + spec.tau_max) + Ts
    single_label = f"single {cfg.vehicle.speed_kmh:g} km/h"
    rows: list[SpeedRow] = []
    for v in speeds_kmh:
        if not (0 < float(v) <= 300):
            raise ValueError(f"speed {v!r} km/h: expected in (0, 300]")
        veh = replace(cfg.vehicle, speed_kmh=float(v))
        for cls in road_classes:
            p = predicted_ride(veh, spec, None, 0.0, ms, road_class=cls)
            if schedule is not None:
                r = predicted_ride(veh, spec, schedule.gain_at(v), tau, ms, road_class=cls,
                                   preview_filter=ecu_filter(schedule, v, Ts))
                rows.append(_row("scheduled", v, cls, r, p.rms, spec))
            if single is not None:
                # the single design's ECU filter is the one of its own speed: the configured vehicle, driven at v
                r = predicted_ride(cfg.vehicle, spec, single.K, tau, ms, road_class=cls, speed=veh.speed)
                rows.append(_row(single_label, v, cls, r, p.rms, spec))
            rows.append(_row("passive", v, cls, p, p.rms, spec))
    return rows + list(measured)


def speed_table(rows: Sequence[SpeedRow]) -> str:
    """The rows as one Markdown table (speed, road, controller, source, RMS, ratios to passive, 3-sigma ratios).

    Examples
    --------
    >>> print(speed_table([SpeedRow("passive", 45.0, "B", 0.3, 0.4, 1.0, 1.0, 0.2, 0.3, 0.0)]))
    | v [km/h] | road | controller | source    | RMS heave [m/s²] | RMS pitch [rad/s²] | heave / passive | pitch / passive | travel 3σ / zmax | tyre 3σ / static | force 3σ / umax |
    |---------:|------|------------|-----------|-----------------:|-------------------:|----------------:|----------------:|-----------------:|-----------------:|----------------:|
    |       45 | B    | passive    | predicted |           0.3000 |             0.4000 |           1.000 |           1.000 |            0.200 |            0.300 |           0.000 |
    """  # noqa: E501 - the printed table
    head = ["v [km/h]", "road", "controller", "source", "RMS heave [m/s²]", "RMS pitch [rad/s²]", "heave / passive",
            "pitch / passive", "travel 3σ / zmax", "tyre 3σ / static", "force 3σ / umax"]
    order = sorted(rows, key=lambda r: (r.road_class, r.speed_kmh, r.source != "predicted"))
    body = [[f"{r.speed_kmh:g}", r.road_class, r.controller, r.source, fmt(r.rms_d2zc), fmt(r.rms_d2phi),
             fmt(r.heave_ratio, 3), fmt(r.pitch_ratio, 3), fmt(r.travel_ratio, 3), fmt(r.tyre_ratio, 3),
             fmt(r.force_ratio, 3)] for r in order]
    return md_table(head, body, right=(0, 4, 5, 6, 7, 8, 9, 10))


def plot_speed_rows(path: Path, rows: Sequence[SpeedRow], title: str = "") -> Path:
    """RMS heave and pitch acceleration and the three 3-sigma ratios against speed, one line per controller and
    road class (B solid, C dashed, others dotted); measured rows as markers.  Deterministic PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(14, 7.5), sharex=True)
    panels = [("rms_d2zc", "RMS heave acceleration [m/s²]"), ("rms_d2phi", "RMS pitch acceleration [rad/s²]"),
              ("heave_ratio", "heave / passive"), ("travel_ratio", "travel 3σ / zmax"),
              ("tyre_ratio", "dynamic tyre load 3σ / static"), ("force_ratio", "force 3σ / umax")]
    labels = sorted({r.controller for r in rows if r.source == "predicted"})
    colours = {c: f"C{k}" for k, c in enumerate(labels)}
    styles = {"B": "-", "C": "--"}
    for ax, (key, name) in zip(axes.flat, panels):
        for c in labels:
            for cls in sorted({r.road_class for r in rows}):
                pts = sorted((r.speed_kmh, getattr(r, key)) for r in rows
                             if r.controller == c and r.road_class == cls and r.source == "predicted")
                if pts:
                    x, y = zip(*pts)
                    ax.plot(x, y, styles.get(cls, ":"), color=colours[c], label=f"{c}, class {cls}")
        for r in rows:
            if r.source != "predicted":
                ax.plot(r.speed_kmh, getattr(r, key), "o", color=colours.get(r.controller, "k"),
                        label=f"{r.controller}, class {r.road_class} ({r.source})")
        if key.endswith("_ratio") and key != "heave_ratio":
            ax.axhline(1.0, color="0.5", lw=0.8)
        ax.set_ylabel(name)
        ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("speed [km/h]")
    handles, names = axes.flat[0].get_legend_handles_labels()
    uniq = dict(zip(names, handles))
    fig.legend(uniq.values(), uniq.keys(), loc="lower center", ncol=min(4, len(uniq)), fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.08, 1, 0.96))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=100, metadata={"Software": None})
    plt.close(fig)
    tmp.replace(path)
    return path


def write_speed_report(cfg, out_dir: Path, schedule: GainSchedule | None, single: GainArtifact | None, *,
                       speeds_kmh: Sequence[float] = DEFAULT_SPEEDS_KMH, road_classes: Sequence[str] = ("B", "C"),
                       measured: Sequence[SpeedRow] = ()) -> tuple[Path, list[SpeedRow]]:
    """:func:`speed_rows`, written as ``out_dir/speed.md`` (the table and how it was computed) and
    ``out_dir/speed.png``; returns ``(markdown path, rows)``."""
    rows = speed_rows(cfg, schedule, single, speeds_kmh=speeds_kmh, road_classes=road_classes, measured=measured)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    png = plot_speed_rows(out_dir / "speed.png", rows,
                          title=f"{cfg.name}: predicted ride and constraints against speed")
    tau = 0.5 * (cfg.design.tau_min + cfg.design.tau_max) + cfg.controller.Ts
    what = []
    if schedule is not None:
        what.append(f"**scheduled**: {schedule.name}, grid {', '.join(f'{v:g}' for v in schedule.speeds_kmh)} km/h "
                    f"(certified γ {', '.join(f'{p.gain.gamma:.4f}' for p in schedule.points)}; fine-grid check "
                    f"passed: {schedule.check.get('passed')})")
    if single is not None:
        what.append(f"**single {cfg.vehicle.speed_kmh:g} km/h**: {single.name} (γ {single.gamma:.4f}), its preview "
                    f"filter of d = {cfg.vehicle.preview_delay:.3f} s at every speed")
    what.append("**passive**: K = 0")
    text = "\n".join([
        f"# {cfg.name}: ride and constraints against speed", "",
        "Predicted stationary responses (synthesis.comfort.predicted_ride: exact wheelbase and actuator delays) on "
        f"ISO 8608 class {' and '.join(road_classes)} roads, nominal body mass {cfg.vehicle.ms:g} kg, constant "
        f"actuator delay {tau * 1e3:g} ms (mean delay plus the ECU's sample-and-hold). Constraint ratios are "
        "3σ of the stationary response over the limit, the worse of front and rear. Rows with source other than "
        "`predicted` are measured.", "",
        *[f"* {w}" for w in what], "",
        speed_table(rows), "",
        f"![ride and constraints against speed]({png.name})", "",
    ])
    md = out_dir / "speed.md"
    tmp = md.with_name(".speed.md.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(md)
    log.info("wrote %s and %s", md, png)
    return md, rows
