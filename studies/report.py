"""The comparison with the seed paper (``suspension report``) and the one-run summary (``runs/<id>/report.md``).

:func:`make_report` runs the scenario matrix through the lockstep HIL (:func:`hil.runner.run_scenario`):
the uncontrolled car and every controller present (I, II, III), under the paper's bump (eq. 63) and
an ISO 8608 class B random road (eq. 64), with ``tau = 0`` and ``tau(t) = 7.5 + 2.5 sin(t/25) ms``; it
reads the certificates of the synthesis from each ``gain.json``, evaluates the paper's printed gains
K1-K3 in this model (:mod:`studies.paper_gains`), and writes ``report.md``, ``report.json`` and the
figures (:mod:`studies.figures`) into ``reports/<config name>/``:

* RMS tables in the form of the paper's Tables 2 (random road, tau = 0) and 3 (random road, tau(t)),
  with the paper's own numbers beside, and the same for the bump (the paper prints no bump table);
* the four design requirements checked on every run;
* the certificates, the printed gains, Fig. 2-3-like and Fig. 4-7-like figures.

The folder is built in a temporary sibling and renamed into place at the end, so it is never seen
half-written (an error or Ctrl-C leaves the previous report as it was).  Everything above the section
"This invocation" is deterministic: the same code, configuration and gains give the same text and
figures; the run ids and wall-clock times of the HIL runs are listed in that last section only.

This module is the entry point and owns the report folder; the stages are modules of their own:
:mod:`studies.report_designs` (the labels, finding and checking each ``gain.json``),
:mod:`studies.report_runs` (the HIL runs), :mod:`studies.report_data` (the rows of ``report.json``),
:mod:`studies.report_markdown` (the text of ``report.md``), :mod:`studies.run_report` (each run's own
``report.md``) and :mod:`studies.markdown` (the table and number cells they share).

Examples
--------
>>> from suspension_core.config import load_config                       # doctest: +SKIP
>>> make_report(load_config(), bump_duration=3.0, random_duration=10.0)  # doctest: +SKIP
PosixPath('reports/pang2019/report.md')
"""

from __future__ import annotations

import json
import logging
import math
import os
import shutil
import time
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from hil.outputs import write_json
from studies.report_data import REPORT_FORMAT, beyond_rows, report_data
from studies.report_designs import CONTROLLERS, UNC, find_designs, gain_paths
from studies.report_markdown import comparison_markdown
from studies.report_runs import DELAYS, paper_runs_to_make, run_hil
from suspension_core.errors import ConfigError
from suspension_core.paths import write_text_atomic

__all__ = ["REPORT_FILE", "REPORT_JSON", "make_report"]

log = logging.getLogger(__name__)

REPORT_FILE = "report.md"
REPORT_JSON = "report.json"

Progress = Callable[[int, int, str], None]

#: spec hash -> evaluations of the printed gains (pure functions of the vehicle and the design spec)
_PAPER_CACHE: dict[str, list] = {}


# ---------------------------------------------------------------------------------------------- inputs
def _check_duration(name: str, v: Any) -> float:
    from hil.scenario import MAX_DURATION_S

    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not 0 < v <= MAX_DURATION_S:
        raise ConfigError(f"{name} = {v!r}: expected a duration in (0, {MAX_DURATION_S:g}] s")
    return float(v)


# ---------------------------------------------------------------------------------------------- the report folder
def _check_out_dir(out_dir: Path) -> None:
    if not out_dir.exists():
        return
    if not out_dir.is_dir():
        raise ConfigError(f"report folder {str(out_dir)!r} exists and is not a folder: choose another --out")
    if not any(out_dir.iterdir()):
        return
    marker = out_dir / REPORT_JSON
    try:
        fmt = json.loads(marker.read_text(encoding="utf-8")).get("format")
    except (OSError, ValueError, AttributeError):
        fmt = None
    if fmt != REPORT_FORMAT:
        raise ConfigError(f"report folder {str(out_dir)!r} exists and is not a report (no {REPORT_JSON} of format "
                          f"{REPORT_FORMAT!r}): refusing to replace it; choose another --out or remove it")


def _publish(staging: Path, out_dir: Path) -> None:
    """Move ``staging`` to ``out_dir``, replacing an earlier report (never a half-written one)."""
    old = None
    if out_dir.exists():
        old = out_dir.with_name(f".{out_dir.name}.old-{uuid.uuid4().hex[:8]}")
        os.replace(out_dir, old)
    try:
        os.replace(staging, out_dir)
    except BaseException:
        if old is not None:
            os.replace(old, out_dir)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


# ---------------------------------------------------------------------------------------------- report
def make_report(config: Any, *, build_dir: Path = Path("build"), runs_dir: Path = Path("runs"),
                out_dir: Path | None = None, bus: str | None = "virtual", bump_duration: float = 3.0,
                random_duration: float = 10.0, controllers: Sequence[str] | None = None,
                on_progress: Progress | None = None, fault_duration: float | None = 2.0,
                can_log: str = "asc") -> Path:
    """Run the comparison with the seed paper and write ``<out_dir>/report.md``.

    Parameters
    ----------
    config : ProjectConfig or path
        the configuration (a path is loaded with :func:`suspension_core.config.load_config`).
    build_dir : path
        where ``suspension synth`` wrote ``<config name>_<C>/gain.json``.
    runs_dir : path
        parent of the HIL run folders (each gets its ``report.md``,
        :func:`studies.run_report.write_run_report`).
    out_dir : path, optional
        the report folder (default ``reports/<config name>``); replaced as a whole at the end, and
        only if it is empty or an earlier report.
    bus : str
        ``virtual`` (default), ``virtual:<name>`` or ``socketcan:<ifname>`` (:func:`hil.runner.run_scenario`).
    bump_duration, random_duration : float
        simulated time of the bump and random-road runs, s.
    controllers : sequence of str, optional
        which designs to compare, each needing its ``gain.json``: I, II, III (the paper's method) and
        ``<C>-<method>`` for the designs beyond the paper (``suspension synth --method``, e.g. ``I-hinf``).
        Default: I, II, III and every ``<C>-<method>`` design found in ``build_dir`` that matches the
        configuration (:func:`studies.report_designs.find_designs`; one that does not is left out, with
        its reason in ``report.json``).
    on_progress : callable, optional
        ``on_progress(i, n, what)`` before each of the ``n`` steps (``i`` from 1).
    fault_duration : float or None
        simulated time of each case of the fault campaign (:mod:`studies.campaign`, Controller I or the
        first controller given; its table is section 8, ``faults.md`` / ``faults.json`` beside the
        report); None leaves the campaign out.
    can_log : {"asc", "blf", "log", "none"}
        the CAN log of every HIL run (:func:`hil.runner.run_scenario`; default ``can.asc``).

    Returns
    -------
    Path
        ``<out_dir>/report.md``.

    Raises
    ------
    ConfigError
        a missing ``gain.json`` (one line naming it and the ``suspension synth`` command), a bad
        duration or controller, or an ``out_dir`` that is not a report folder.
    ArtifactError
        a ``gain.json`` that is corrupt or made for another specification.
    KeyboardInterrupt
        Ctrl-C (also inside a HIL run): nothing is published.

    Notes
    -----
    The printed gains that give a stable loop are run on the HIL from ``gain.json`` files written to
    ``<runs_dir>/.paper-gains/<config name>_paper_<key>/`` (so that each run's ``metrics.json`` names a
    file that stays); ``build_dir`` is only read.
    """
    from suspension_core.config import ProjectConfig, load_config

    cfg = config if isinstance(config, ProjectConfig) else load_config(config)
    bump_duration = _check_duration("bump duration", bump_duration)
    random_duration = _check_duration("random-road duration", random_duration)
    from hil.outputs import can_log_file

    can_log_file(can_log)     # a bad format is refused before the first run
    build_dir, runs_dir = Path(build_dir), Path(runs_dir)
    skipped: dict[str, str] = {}
    if controllers is None:
        found, skipped = find_designs(cfg, build_dir)
        controllers = (*CONTROLLERS, *found)
    controllers = tuple(controllers)
    out_dir = Path("reports") / cfg.name if out_dir is None else Path(out_dir)
    gains = gain_paths(cfg, build_dir, controllers)
    _check_out_dir(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = out_dir.parent / f".{out_dir.name}.tmp-{uuid.uuid4().hex[:8]}"
    staging.mkdir()
    try:
        path = _build(cfg, staging, out_dir, gains, runs_dir, bus, bump_duration, random_duration, on_progress,
                      fault_duration, skipped, can_log)
        _publish(staging, out_dir)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    log.info("wrote %s", out_dir / path.name)
    return out_dir / path.name



def _build(cfg, staging: Path, out_dir: Path, gains: dict[str, Path], runs_dir: Path, bus, bump_duration: float,
           random_duration: float, on_progress: Progress | None, fault_duration: float | None = None,
           skipped: dict[str, str] | None = None, can_log: str = "asc") -> Path:
    from studies import figures
    from studies.paper_gains import PAPER_GAMMA_I, evaluate_paper_gains
    from synthesis.artifact import read_gain
    from synthesis.certificate import certify

    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    arts = {c: read_gain(p) for c, p in gains.items()}
    labels = [UNC, *gains]
    matrix = [(road, delay, lab) for road in ("bump", "random") for delay in DELAYS for lab in labels]
    # ---- analysis (no HIL): certificates, printed gains, frequency responses
    pre_steps = 3
    total = pre_steps + len(matrix) + 2 + (fault_duration is not None)   # + paper-gain runs, added once known
    step = 0

    def progress(what: str) -> None:
        nonlocal step
        step += 1
        log.debug("[%d/%d] %s", step, total, what)
        if on_progress is not None:
            on_progress(step, total, what)

    progress("certificates")
    t0 = time.perf_counter()
    recheck = {}
    for c, art in arts.items():
        recheck[c] = certify(cfg.vehicle, cfg.design, art.K, art.gamma, controller=art.controller,
                             preview=art.preview, delay_free=(c == "III"))
    iii_delay = None
    if "III" in arts:
        iii_delay = certify(cfg.vehicle, cfg.design, arts["III"].K, arts["III"].gamma, controller="III",
                            preview=arts["III"].preview)
    timings["certificates"] = time.perf_counter() - t0

    progress("the paper's printed gains K1-K3")
    t0 = time.perf_counter()
    key = cfg.spec_hash()
    if key not in _PAPER_CACHE:          # depends on the vehicle and the design spec only
        _PAPER_CACHE.clear()
        _PAPER_CACHE[key] = evaluate_paper_gains(cfg)
    paper = _PAPER_CACHE[key]
    timings["paper gains"] = time.perf_counter() - t0

    progress("frequency responses (Fig. 2-3)")
    t0 = time.perf_counter()
    ss = figures.sigma_set(cfg, {c: a.K for c, a in arts.items()})
    figures.plot_sigma_controllers(staging / figures.FIG2_FILE, ss, float(cfg.vehicle.ms))
    fig3_label = "I" if "I" in arts else (next(iter(arts)) if arts else None)
    if fig3_label is not None:
        figures.plot_sigma_mass(staging / figures.FIG3_FILE, ss, fig3_label)
    timings["frequency responses"] = time.perf_counter() - t0

    # ---- the paper gains worth running: as printed, stable at the nominal mass for that delay
    paper_runs = paper_runs_to_make(paper)
    total = pre_steps + len(matrix) + len(paper_runs) + 2 + (fault_duration is not None)

    t0 = time.perf_counter()
    hil_runs = run_hil(cfg, gains, matrix, paper_runs, runs_dir, bus, bump_duration, random_duration, progress,
                       can_log)
    runs, paper_hil, wall = hil_runs.runs, hil_runs.paper_hil, hil_runs.wall
    timings["HIL runs"] = time.perf_counter() - t0

    progress("time-response figures (Fig. 4-7)")
    t0 = time.perf_counter()
    for (road, delay), fname in figures.TIME_FIGURES.items():
        sel = {lab: runs[(lab, road, delay)].run_dir for lab in labels}
        title = (f"{'Bump (eq. 63)' if road == 'bump' else 'ISO 8608 class B random road'}, "
                 f"{DELAYS[delay]}: time responses (HIL)")
        figures.plot_time_comparison(staging / fname, sel, cfg, title)
    timings["time figures"] = time.perf_counter() - t0

    campaign = None
    if fault_duration is not None:
        from studies.campaign import run_campaign, write_campaign

        progress("fault campaign")
        t0 = time.perf_counter()
        lab = "I" if "I" in gains else next(iter(gains))
        campaign = run_campaign(cfg, gains[lab], label=lab, duration=fault_duration, runs_dir=runs_dir / ".faults",
                                can_log=can_log)
        write_campaign(campaign, staging)
        timings["fault campaign"] = time.perf_counter() - t0

    progress("report.md")
    data = report_data(cfg, arts, gains, runs, recheck, iii_delay, paper, paper_hil, ss, bump_duration,
                       random_duration, bus, PAPER_GAMMA_I)
    data["beyond_paper"] = beyond_rows(cfg, arts, runs, data, PAPER_GAMMA_I)
    data["skipped_designs"] = dict(skipped or {})
    if campaign is not None:
        data["faults"] = {"ok": campaign.ok, "controller": campaign.controller, "cases": {
            c.case.key: {"ok": c.ok, **{x.name: x.ok for x in c.checks}} for c in campaign.cases}}
    write_json(staging / REPORT_JSON, data)
    text = comparison_markdown(cfg, data, labels, runs, paper, paper_hil, ss, fig3_label, out_dir, wall, timings,
                               time.perf_counter() - t_start, runs_dir, campaign)
    path = staging / REPORT_FILE
    write_text_atomic(path, text, fsync=True)
    return path
