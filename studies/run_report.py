"""The one-run summary ``runs/<id>/report.md`` of a HIL run folder (``suspension hil``, ``suspension demo``,
and every run of the comparison report, :mod:`studies.report`).

Written from the run's ``metrics.json`` alone (linking ``response.png`` when present): the scenario, ride
and constraints, CAN and E2E counters, the files, and last the wall-clock timing (the one part that is not
deterministic).

Examples
--------
>>> write_run_report("runs/I-1a2b3c4d")       # doctest: +SKIP
PosixPath('runs/I-1a2b3c4d/report.md')
"""

from __future__ import annotations

import logging
from pathlib import Path

from hil.outputs import METRICS_FILE
from studies.markdown import fmt, md_table
from suspension_core.errors import ArtifactError
from suspension_core.paths import read_json_object, write_text_atomic

__all__ = ["RUN_REPORT_FILE", "write_run_report"]

log = logging.getLogger(__name__)

#: the one-run report's file name in the run folder
RUN_REPORT_FILE = "report.md"


def write_run_report(run_dir: Path) -> Path:
    """Write ``<run_dir>/report.md``, a one-run summary of its ``metrics.json`` (linking ``response.png``
    when present).

    Parameters
    ----------
    run_dir : path
        a HIL run folder (:func:`hil.runner.run_scenario`).

    Returns
    -------
    Path
        ``<run_dir>/report.md``.

    Raises
    ------
    ArtifactError
        ``metrics.json`` missing, unreadable or not a HIL metrics file.
    """
    run_dir = Path(run_dir)
    mpath = run_dir / METRICS_FILE
    m = read_json_object(mpath)
    if not str(m.get("format", "")).startswith("suspension-hil-metrics/"):
        raise ArtifactError(f"{mpath}: not a HIL metrics file (format {m.get('format')!r})")
    sc = m.get("scenario") or {}
    L: list[str] = []
    add = L.append
    rid = m.get("run_id", run_dir.name)
    add(f"# HIL run {rid}")
    add("")
    state = "**PARTIAL** (interrupted)" if m.get("partial") else "complete"
    add(f"{m.get('steps')} of {m.get('steps_planned')} steps, {state}; bus `{m.get('bus')}`.")
    add("")
    d = sc.get("delay") or {}
    kind = d.get("kind")
    if kind == "sine":
        dtxt = f"τ(t) = {d['mean'] * 1e3:g} + {d['amplitude'] * 1e3:g} sin(t/{d['period_s']:g}) ms"
    elif kind == "constant":
        dtxt = f"constant {d['mean'] * 1e3:g} ms"
    elif kind == "random":
        dtxt = f"random in [{d['lo'] * 1e3:g}, {d['hi'] * 1e3:g}] ms (seed {d.get('seed')})"
    else:
        dtxt = "zero" if kind == "zero" else str(kind)
    road = sc.get("road")
    rtxt = ("bump (eq. 63)" if road == "bump"
            else f"ISO 8608 class {sc.get('road_class')} random road, seed {sc.get('seed')}")
    add(md_table(["scenario", "value"], [
        ["controller", f"{sc.get('controller')}" + (f" (label {sc['label']})" if sc.get("label") else "")],
        ["road", rtxt], ["actuator delay", dtxt], ["duration", f"{sc.get('duration')} s"],
        ["body mass", "nominal" if sc.get("mass") is None else f"{sc['mass']} kg"],
        ["speed", "configuration's" if sc.get("speed") is None else f"{sc['speed']} m/s"]]))
    add("")
    ride = m.get("ride")
    add("## Ride and constraints")
    add("")
    if ride is None:
        add("No ride metrics (fewer than two steps).")
    else:
        def fr(k: str, nd: int = 4) -> str:
            return "/".join(fmt(float(x), nd) for x in ride[k])

        add(md_table(["quantity", "value"], [
            ["RMS z̈c [m/s²] (ISO 2631 Wk-weighted)", f"{fmt(ride['rms_d2zc'])} ({fmt(ride['wk_rms_d2zc'])})"],
            ["RMS φ̈ [rad/s²] (We-weighted)", f"{fmt(ride['rms_d2phi'])} ({fmt(ride['we_rms_d2phi'])})"],
            ["peak |z̈c| [m/s²], peak |φ̈| [rad/s²]", f"{fmt(ride['peak_d2zc'], 3)}, {fmt(ride['peak_d2phi'], 3)}"],
            ["peak deflection ratio |zs−zu|/zmax, front/rear", fr("peak_deflection_ratio", 3)],
            ["peak dynamic/static tyre-load ratio, front/rear", fr("peak_tyre_load_ratio", 3)],
            ["peak |u| [N], front/rear", "/".join(f"{x:.1f}" for x in ride["peak_force"])],
            ["samples over the limits: deflection, tyre load, force",
             (f"{'/'.join(map(str, ride['deflection_violations']))}, "
              f"{'/'.join(map(str, ride['tyre_load_violations']))}, {'/'.join(map(str, ride['force_violations']))}")]]))
        add("")
        ok = not any(ride["deflection_violations"] + ride["tyre_load_violations"] + ride["force_violations"])
        add("Requirements (2)-(4) (travel, tyre load, force): " + ("met in every sample." if ok else "**violated**."))
    add("")
    e2e = m.get("e2e") or {}
    fw = e2e.get("firmware")
    pl = e2e.get("plant") or {}
    add("## CAN and E2E")
    add("")
    rows = [["CAN frames logged", str(m.get("can_frames"))],
            ["actuator frames refused by the plant", str(pl.get("actuator_bad_frames"))],
            ["foreign frames", str(pl.get("foreign_frames"))]]
    if fw:
        rows += [["firmware mode at the end", str(fw.get("mode"))],
                 ["firmware CRC errors / counter jumps / timeouts / out of range",
                  f"{fw.get('crc_errors')} / {fw.get('counter_jumps')} / {fw.get('timeouts')} / "
                  f"{fw.get('out_of_range')}"]]
    add(md_table(["item", "value"], rows))
    add("")
    add("## Files")
    add("")
    for name in ("signals.csv", "can.asc", "can.blf", "can.log", "metrics.json"):
        if (run_dir / name).exists():
            add(f"- [{name}]({name})")
    from hil.plots import PLOT_FILE

    if (run_dir / PLOT_FILE).is_file():
        add("")
        add(f"![time response]({PLOT_FILE})")
    add("")
    tm = m.get("timing") or {}
    if tm.get("wall_time_s") is not None:
        add("## Timing (wall clock, not deterministic)")
        add("")
        rtf = tm.get("real_time_factor")
        add(f"{tm['wall_time_s']:.2f} s for {tm.get('simulated_s', 0):g} s simulated"
            + (f" ({rtf:.2f}× real time, {tm.get('us_per_step', 0):.0f} µs/step)" if rtf else "") + ".")
        add("")
    out = run_dir / RUN_REPORT_FILE
    write_text_atomic(out, "\n".join(L), fsync=True)
    log.info("wrote %s", out)
    return out
