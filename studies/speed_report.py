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

For the two controllers a second prediction, ``source="sampled"``, is the sampled-data one
(:func:`synthesis.sampled_ride.sampled_ride`): the ECU's sample and hold and the fractional delay ``tau_c``
exactly, the interpolated *discrete* filter (:meth:`synthesis.schedule.GainSchedule.filter_at`) or the single
design's ZOH filter, outputs at the sample instants, and the HIL road's spectrum with its content above the
ECU's Nyquist frequency, which the samples of the front road velocity fold into the preview path.  It is what
the HIL measures at every speed; the continuous prediction misses the pitch above about 80 km/h (docs/hil.md).
Its ratios are over the passive car's continuous prediction (sampling the passive car changes nothing).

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
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from studies.markdown import fmt, md_table
from synthesis.artifact import GainArtifact
from synthesis.comfort import predicted_ride
from synthesis.sampled_ride import sampled_ride
from synthesis.schedule import GainSchedule
from synthesis.schedule_design import ecu_filter

__all__ = ["SpeedRow", "DEFAULT_SPEEDS_KMH", "speed_rows", "speed_table", "plot_speed_rows", "write_speed_report",
           "DriveRow", "DEFAULT_DRIVES", "measured_speed_rows", "measured_drive_rows", "drive_table"]

log = logging.getLogger(__name__)

#: the report's default speed grid (km/h)
DEFAULT_SPEEDS_KMH = tuple(float(v) for v in range(20, 131, 10))


@dataclass(frozen=True)
class SpeedRow:
    """One controller at one speed on one road class: predicted (``source="predicted"``) or measured."""

    controller: str          # "scheduled", "single <v> km/h", "passive" (or any label for measured rows)
    #                          source: "predicted" (continuous), "sampled" (sampled-data prediction) or a measurement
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
    passive car, at every speed and road class, then the controllers' sampled-data rows, then ``measured``.

    Raises
    ------
    ValueError
        a speed not in ``(0, 300]`` km/h, or the single gain is not a preview controller of shape (2, 10).
    """
    if single is not None and np.asarray(single.K).shape != (2, 10):
        raise ValueError(f"single gain {single.name}: K of shape {np.asarray(single.K).shape}, expected (2, 10)")
    spec, Ts = cfg.design, cfg.controller.Ts
    ms = cfg.vehicle.ms
    tau_c = 0.5 * (spec.tau_min + spec.tau_max)
    tau = tau_c + Ts
    single_label = f"single {cfg.vehicle.speed_kmh:g} km/h"
    rows: list[SpeedRow] = []
    sampled: list[SpeedRow] = []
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
                s = sampled_ride(veh, spec, schedule.gain_at(v), tau_c, ms, Ts=Ts, road_class=cls,
                                 preview_filter=schedule.filter_at(v, Ts))
                sampled.append(replace(_row("scheduled", v, cls, s, p.rms, spec), source="sampled"))
            if single is not None:
                # the single design's ECU filter is the one of its own speed: the configured vehicle, driven at v
                r = predicted_ride(cfg.vehicle, spec, single.K, tau, ms, road_class=cls, speed=veh.speed)
                rows.append(_row(single_label, v, cls, r, p.rms, spec))
                s = sampled_ride(cfg.vehicle, spec, single.K, tau_c, ms, Ts=Ts, road_class=cls, speed=veh.speed)
                sampled.append(replace(_row(single_label, v, cls, s, p.rms, spec), source="sampled"))
            rows.append(_row("passive", v, cls, p, p.rms, spec))
    return rows + sampled + list(measured)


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
    styles = {("predicted", "B"): "-", ("predicted", "C"): "--", ("sampled", "B"): ":", ("sampled", "C"): "-."}
    lines = ("predicted", "sampled")
    for ax, (key, name) in zip(axes.flat, panels):
        for c in labels:
            for cls in sorted({r.road_class for r in rows}):
                for src in lines:
                    pts = sorted((r.speed_kmh, getattr(r, key)) for r in rows
                                 if r.controller == c and r.road_class == cls and r.source == src)
                    if pts:
                        x, y = zip(*pts)
                        ax.plot(x, y, styles.get((src, cls), ":"), color=colours[c],
                                label=f"{c}, class {cls}" + (" (sampled)" if src == "sampled" else ""))
        for r in rows:
            if r.source not in lines:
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
                       measured: Sequence[SpeedRow] = (),
                       drives: Sequence[DriveRow] = ()) -> tuple[Path, list[SpeedRow]]:
    """:func:`speed_rows`, written as ``out_dir/speed.md`` (the table and how it was computed) and
    ``out_dir/speed.png``; returns ``(markdown path, rows)``.  ``measured`` (:func:`measured_speed_rows`) join the
    table, ``drives`` (:func:`measured_drive_rows`) get a section of their own."""
    rows = speed_rows(cfg, schedule, single, speeds_kmh=speeds_kmh, road_classes=road_classes, measured=measured)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    png = plot_speed_rows(out_dir / "speed.png", rows,
                          title=f"{cfg.name}: predicted ride and constraints against speed")
    tau_c = 0.5 * (cfg.design.tau_min + cfg.design.tau_max)
    tau = tau_c + cfg.controller.Ts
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
        "3σ of the stationary response over the limit, the worse of front and rear. Rows with source `sampled` are "
        "the sampled-data prediction (synthesis.sampled_ride.sampled_ride: the ECU's sample and hold, the "
        f"{tau_c * 1e3:g} ms delay and its discrete preview filter exactly, on the HIL's road, whose content above "
        "the ECU's Nyquist frequency the samples of the road velocity fold into the preview path); other sources "
        "are measured.", "",
        *[f"* {w}" for w in what], "",
        speed_table(rows), "",
        f"![ride and constraints against speed]({png.name})", "",
    ])
    if drives:
        text += "\n".join([
            "## Drives with a varying speed (HIL)", "",
            "Lockstep HIL over the virtual bus, the road as a function of position (the rear wheel where the front "
            "was), the default sine delay 5-10 ms; each controller on the same road and speed profile. Peak ratios "
            "are the worse of front and rear; violations count the samples over a limit (travel, tyre load, "
            "force), both axles.", "",
            drive_table(drives), "",
        ])
    md = out_dir / "speed.md"
    tmp = md.with_name(".speed.md.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(md)
    log.info("wrote %s and %s", md, png)
    return md, rows


# ---------------------------------------------------------------------------------------------- measured in the HIL


def _controllers(schedule_path: Path | None, single_path: Path | None, cfg) -> list[tuple[str, str | Path]]:
    from hil.scenario import UNCONTROLLED

    out: list[tuple[str, str | Path]] = []
    if schedule_path is not None:
        out.append(("scheduled", Path(schedule_path)))
    if single_path is not None:
        out.append((f"single {cfg.vehicle.speed_kmh:g} km/h", Path(single_path)))
    out.append(("passive", UNCONTROLLED))
    return out


def _three_sigma(res, cfg) -> tuple[float, float, float]:
    """3 x RMS of the measured travel / zmax, dynamic tyre load / static load and applied force / umax (the worse
    of front and rear), from the run's signals: the measured counterpart of the predicted 3-sigma ratios."""
    from hil.outputs import SIGNAL_COLUMNS

    s = np.asarray(res.signals)
    col = {n: i for i, n in enumerate(SIGNAL_COLUMNS)}

    def rms(name: str) -> float:
        return float(np.sqrt(np.mean(s[:, col[name]] ** 2)))

    loads = [s[:, col[f"tyre_load_{w}"]] for w in ("f", "r")]
    tyre = max(float(np.sqrt(np.mean((x / x[0] - 1.0) ** 2))) if x[0] else float("inf") for x in loads)
    return (3.0 * max(rms("defl_f"), rms("defl_r")) / cfg.design.zmax, 3.0 * tyre,
            3.0 * max(rms("u_applied_f"), rms("u_applied_r")) / cfg.design.umax)


def measured_speed_rows(cfg, schedule_path: Path | None, single_path: Path | None, *, runs_dir: Path,
                        speeds_kmh: Sequence[float] = DEFAULT_SPEEDS_KMH, road_classes: Sequence[str] = ("B", "C"),
                        duration: float = 10.0, seed: int = 1,
                        on_run: Callable[[int, int, str], None] | None = None) -> list[SpeedRow]:
    """HIL-measured rows (``source="HIL"``) at constant speeds: the schedule (its firmware reads the speed off
    ``PlantSensors.VehicleSpeed``), the single design and the passive car, each over the same ISO 8608 road of
    ``seed`` (lockstep, the Python nodes over the virtual bus, the default sine delay 5-10 ms).

    RMS heave / pitch are the run's ride metrics, their ratios against the passive run at the same speed and road;
    the constraint ratios are 3 x the RMS of the measured signals over their limits (the 3-sigma of a stationary
    Gaussian response: comparable with the predicted rows).  ``on_run(i, n, what)`` before each run.
    """
    from hil.runner import run_scenario
    from hil.scenario import Scenario

    ctrls = _controllers(schedule_path, single_path, cfg)
    n, i = len(speeds_kmh) * len(road_classes) * len(ctrls), 0
    rows: list[SpeedRow] = []
    for v in speeds_kmh:
        for cls in road_classes:
            got = {}
            for label, ctrl in ctrls:
                i += 1
                if on_run is not None:
                    on_run(i, n, f"{label} at {v:g} km/h, class {cls}")
                sc = Scenario(controller=ctrl, road="random", road_class=cls, seed=seed, speed=float(v) / 3.6,
                              duration=duration, label=label.split()[0])
                res = run_scenario(sc, config=cfg, runs_dir=runs_dir, can_log="none")
                got[label] = (res.metrics["ride"], _three_sigma(res, cfg))
            base = got["passive"][0]
            for label, (r, (tr, ty, fo)) in got.items():
                rows.append(SpeedRow(label, float(v), cls, r["rms_d2zc"], r["rms_d2phi"],
                                     r["rms_d2zc"] / base["rms_d2zc"], r["rms_d2phi"] / base["rms_d2phi"], tr, ty, fo,
                                     source="HIL"))
    return rows


@dataclass(frozen=True)
class DriveRow:
    """One controller on one varying-speed drive (HIL): ride against the passive car on the same drive, the peak
    constraint ratios and the requirement violations (samples over a limit)."""

    controller: str
    drive: str               # the speed profile's label, e.g. "ramp20-120"
    road_class: str
    rms_d2zc: float
    rms_d2phi: float
    heave_ratio: float
    pitch_ratio: float
    peak_travel_ratio: float
    peak_tyre_ratio: float
    peak_force_n: float
    violations: int          # deflection + tyre load + force samples over their limits, both axles

    @property
    def requirements_met(self) -> bool:
        """No sample over a limit."""
        return self.violations == 0


#: the report's drives: accelerating 20 -> 120 km/h over 30 s and braking 100 -> 30 km/h at 6 m/s^2, class B and C
DEFAULT_DRIVES = (("ramp:20:120:30", "B"), ("ramp:20:120:30", "C"), ("brake:100:30:6:2", "B"),
                  ("brake:100:30:6:2", "C"))


def measured_drive_rows(cfg, schedule_path: Path | None, single_path: Path | None, *, runs_dir: Path,
                        drives: Sequence[tuple[str, str]] = DEFAULT_DRIVES, duration: float = 30.0, seed: int = 1,
                        on_run: Callable[[int, int, str], None] | None = None) -> list[DriveRow]:
    """HIL drives with a varying speed (``hil.scenario.parse_speed`` specs, each with an ISO 8608 class): the
    schedule, the single design and the passive car on the same road and speed profile (the road by position)."""
    from hil.runner import run_scenario
    from hil.scenario import Scenario, parse_speed

    ctrls = _controllers(schedule_path, single_path, cfg)
    n, i = len(drives) * len(ctrls), 0
    rows: list[DriveRow] = []
    for spec, cls in drives:
        prof = parse_speed(spec).profile
        got = {}
        for label, ctrl in ctrls:
            i += 1
            if on_run is not None:
                on_run(i, n, f"{label}, {spec}, class {cls}")
            sc = Scenario(controller=ctrl, road="random", road_class=cls, seed=seed, speed_profile=prof,
                          duration=duration, label=label.split()[0])
            got[label] = run_scenario(sc, config=cfg, runs_dir=runs_dir, can_log="none").metrics["ride"]
        base = got["passive"]
        for label, r in got.items():
            viol = sum(int(x) for k in ("deflection_violations", "tyre_load_violations", "force_violations")
                       for x in r[k])
            rows.append(DriveRow(label, prof.label if prof is not None else spec, cls, r["rms_d2zc"], r["rms_d2phi"],
                                 r["rms_d2zc"] / base["rms_d2zc"], r["rms_d2phi"] / base["rms_d2phi"],
                                 max(r["peak_deflection_ratio"]), max(r["peak_tyre_load_ratio"]),
                                 max(abs(x) for x in r["peak_force"]), viol))
    return rows


def drive_table(rows: Sequence[DriveRow]) -> str:
    """The drives as one Markdown table.

    Examples
    --------
    >>> print(drive_table([DriveRow("passive", "ramp20-120", "B", 0.5, 0.4, 1.0, 1.0, 0.3, 0.5, 0.0, 0)]))
    | drive      | road | controller | RMS heave [m/s²] | RMS pitch [rad/s²] | heave / passive | pitch / passive | peak travel / zmax | peak tyre / static | peak force [N] | violations |
    |------------|------|------------|-----------------:|-------------------:|----------------:|----------------:|-------------------:|-------------------:|---------------:|-----------:|
    | ramp20-120 | B    | passive    |           0.5000 |             0.4000 |           1.000 |           1.000 |              0.300 |              0.500 |              0 |          0 |
    """  # noqa: E501 - the printed table
    head = ["drive", "road", "controller", "RMS heave [m/s²]", "RMS pitch [rad/s²]", "heave / passive",
            "pitch / passive", "peak travel / zmax", "peak tyre / static", "peak force [N]", "violations"]
    body = [[r.drive, r.road_class, r.controller, fmt(r.rms_d2zc), fmt(r.rms_d2phi), fmt(r.heave_ratio, 3),
             fmt(r.pitch_ratio, 3), fmt(r.peak_travel_ratio, 3), fmt(r.peak_tyre_ratio, 3), f"{r.peak_force_n:.0f}",
             str(r.violations)] for r in rows]
    return md_table(head, body, right=(3, 4, 5, 6, 7, 8, 9, 10))
