"""The HIL runs of the comparison report: the scenario matrix and the printed gains, run through
:func:`hil.runner.run_scenario`, each run folder given its ``report.md`` (:func:`studies.run_report.write_run_report`).

Every label (the uncontrolled car first) runs the paper's bump (eq. 63) and the ISO 8608 class B random road
(eq. 64) under each delay of :data:`DELAYS`; the printed gains K1-K3 (:mod:`studies.paper_gains`) run where
their loop is stable at the nominal mass (:func:`paper_runs_to_make`), from ``gain.json`` files written under
``<runs_dir>/.paper-gains/``.  What a run's ``metrics.json`` does not hold (the bump's tail, the samples at the
force limit) is read from its signals into :attr:`ReportRun.extra`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from studies.report_designs import UNC, display_name
from studies.run_report import write_run_report
from suspension_core.errors import SuspensionError

__all__ = ["DELAYS", "DELAY_SHORT", "TAIL_RATIO", "TAIL_S", "HilRuns", "ReportRun", "paper_runs_to_make", "run_hil"]

log = logging.getLogger(__name__)

#: delay kind (:func:`hil.scenario.parse_delay`) -> how the report names it
DELAYS = {"zero": "τ = 0", "sine": "τ(t) = 7.5 + 2.5 sin(t/25) ms"}
#: delay kind -> its short name in table cells and progress lines
DELAY_SHORT = {"zero": "τ = 0", "sine": "τ(t)"}
#: a bump run's accelerations have "converged" when their largest magnitude over the last
#: TAIL_S seconds is at most TAIL_RATIO of the run's peak
TAIL_S = 0.5
TAIL_RATIO = 0.05

#: (label, road, delay kind): the key of a run
RunKey = tuple[str, str, str]


@dataclass
class ReportRun:
    """One HIL run of the report.

    Attributes
    ----------
    label : str
        the design's label (:mod:`studies.report_designs`) or a printed gain's key.
    road, delay : str
        ``bump`` or ``random``; a key of :data:`DELAYS`.
    run_dir : Path
        the run's folder.
    metrics : dict
        its ``metrics.json``.
    extra : dict
        from its signals: ``force_at_limit``, ``plant_saturated``, ``peak_force_cmd`` and, on the bump,
        ``tail_<signal>`` and ``tail_ratio_<signal>`` for ``d2zc`` and ``d2phi``.
    """

    label: str
    road: str
    delay: str
    run_dir: Path
    metrics: dict
    extra: dict = field(default_factory=dict)

    @property
    def ride(self) -> dict | None:
        """The run's ride metrics (None when it has fewer than two steps)."""
        return self.metrics.get("ride")


@dataclass
class HilRuns:
    """The report's HIL runs, in the order they were run.

    Attributes
    ----------
    runs : dict
        ``(label, road, delay) -> ReportRun`` of the matrix (the uncontrolled car and every design).
    paper_hil : dict
        ``(key, road, delay) -> ReportRun``, or the one-line error of a printed gain's run that failed.
    wall : dict
        ``(label or key, road, delay) ->`` wall-clock time of the run, s.
    """

    runs: dict[RunKey, ReportRun] = field(default_factory=dict)
    paper_hil: dict[RunKey, ReportRun | str] = field(default_factory=dict)
    wall: dict[RunKey, float] = field(default_factory=dict)


def _signal_extras(run_dir: Path, road: str, umax: float) -> dict[str, Any]:
    """What metrics.json does not hold: the bump tail and the samples at the force limit."""
    from hil.plots import load_signals

    s = load_signals(run_dir)
    t = s["t"]
    out: dict[str, Any] = {}
    at = [int(np.sum(np.abs(s[k]) >= umax - 0.05)) for k in ("u_cmd_f", "u_cmd_r")]   # force LSB 0.1 N
    out["force_at_limit"] = at
    out["plant_saturated"] = [int(np.sum(s["sat_f"])), int(np.sum(s["sat_r"]))]
    out["peak_force_cmd"] = [float(np.max(np.abs(s["u_cmd_f"]))), float(np.max(np.abs(s["u_cmd_r"])))]
    if road == "bump" and len(t) >= 2:
        tail = t >= t[-1] - TAIL_S + 1e-9
        for k in ("d2zc", "d2phi"):
            pk = float(np.max(np.abs(s[k])))
            tl = float(np.max(np.abs(s[k][tail])))
            out[f"tail_{k}"] = tl
            out[f"tail_ratio_{k}"] = tl / pk if pk > 0 else None
    return out


def paper_runs_to_make(paper: Sequence[Any]) -> list[tuple[str, str, Any]]:
    """The printed gains worth running: as printed, stable at the nominal mass for that delay.

    Parameters
    ----------
    paper : sequence of PaperGainEvaluation
        :func:`studies.paper_gains.evaluate_paper_gains`.

    Returns
    -------
    list of (road, delay, evaluation)
    """
    out: list[tuple[str, str, Any]] = []
    for ev in paper:
        if ev.sign != 1:
            continue
        for delay in DELAYS:
            ok = ev.stable_tau0_nominal if delay == "zero" else ev.stable_delay_nominal
            if ok:
                for road in ("bump", "random"):
                    out.append((road, delay, ev))
    return out


def run_hil(cfg, gains: Mapping[str, Path], matrix: Sequence[tuple[str, str, str]],
            paper_runs: Sequence[tuple[str, str, Any]], runs_dir: Path, bus, bump_duration: float,
            random_duration: float, progress: Callable[[str], None], can_log: str = "asc") -> HilRuns:
    """Run the matrix, then the printed gains, each through the lockstep HIL.

    Parameters
    ----------
    cfg : ProjectConfig
        the configuration.
    gains : mapping of str to Path
        ``label -> gain.json`` of the designs in ``matrix``.
    matrix : sequence of (road, delay, label)
        the runs of the designs (label :data:`~studies.report_designs.UNC`: the uncontrolled car).
    paper_runs : sequence of (road, delay, evaluation)
        :func:`paper_runs_to_make`.
    runs_dir : path
        parent of the run folders; the printed gains' ``gain.json`` go to ``<runs_dir>/.paper-gains/``.
    bus : str or None
        :func:`hil.runner.run_scenario`'s bus.
    bump_duration, random_duration : float
        simulated time of the bump and random-road runs, s.
    progress : callable
        ``progress(what)`` before each run.
    can_log : {"asc", "blf", "log", "none"}
        each run's CAN log (:func:`hil.runner.run_scenario`).

    Returns
    -------
    HilRuns

    Raises
    ------
    KeyboardInterrupt
        a run that stopped early (Ctrl-C inside the HIL); a printed gain's run that fails with the project's
        error is recorded in :attr:`HilRuns.paper_hil` instead.
    """
    from hil.runner import run_scenario
    from hil.scenario import UNCONTROLLED, Scenario, parse_delay
    from studies.paper_gains import paper_gain_artifact
    from synthesis.artifact import write_gain

    out = HilRuns()
    paper_gain_dir = runs_dir / ".paper-gains"

    def one(label: str, road: str, delay: str, controller, scenario_label: str | None) -> ReportRun:
        duration = bump_duration if road == "bump" else random_duration
        sc = Scenario(controller=controller, road=road, duration=duration, delay=parse_delay(delay),
                      label=scenario_label)
        t1 = time.perf_counter()
        res = run_scenario(sc, config=cfg, bus=bus, runs_dir=runs_dir, can_log=can_log)
        out.wall[(label, road, delay)] = time.perf_counter() - t1
        if res.partial:
            raise KeyboardInterrupt(f"HIL run {res.run_dir} interrupted")
        write_run_report(res.run_dir)
        return ReportRun(label, road, delay, res.run_dir, res.metrics,
                         _signal_extras(res.run_dir, road, float(cfg.design.umax)))

    for road, delay, lab in matrix:
        progress(f"HIL {display_name(lab)}, {road}, {DELAY_SHORT[delay]}")
        ctrl = UNCONTROLLED if lab == UNC else gains[lab]
        out.runs[(lab, road, delay)] = one(lab, road, delay, ctrl, None if lab == UNC else lab)
    for road, delay, ev in paper_runs:
        progress(f"HIL paper {ev.key}, {road}, {DELAY_SHORT[delay]}")
        gp = paper_gain_dir / f"{cfg.name}_paper_{ev.key}" / "gain.json"
        write_gain(gp, paper_gain_artifact(cfg, ev))
        try:
            out.paper_hil[(ev.key, road, delay)] = one(ev.key, road, delay, gp, f"paper-{ev.key}")
        except SuspensionError as exc:
            log.warning("paper gain %s on %s, %s: %s", ev.key, road, delay, exc)
            out.paper_hil[(ev.key, road, delay)] = f"{type(exc).__name__}: {exc}"
    return out
