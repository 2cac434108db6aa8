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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hil.outputs import METRICS_FILE, atomic_write_text, write_json
from suspension_core.errors import ArtifactError, ConfigError, SuspensionError

__all__ = [
    "CONTROLLERS",
    "DELAYS",
    "PAPER_TABLE2",
    "PAPER_TABLE3",
    "REPORT_FILE",
    "REPORT_FORMAT",
    "REPORT_JSON",
    "RUN_REPORT_FILE",
    "make_report",
    "write_run_report",
]

log = logging.getLogger(__name__)

REPORT_FILE = "report.md"
REPORT_JSON = "report.json"
RUN_REPORT_FILE = "report.md"
REPORT_FORMAT = "suspension-report/1"
CONTROLLERS = ("I", "II", "III")
UNC = "uncontrolled"

#: the paper's Table 2 (random road, no input delay): scheme -> (RMS d2zc m/s^2, RMS d2phi rad/s^2,
#: printed reduction of d2zc %, printed reduction of d2phi %)
PAPER_TABLE2: dict[str, tuple[float, float, float | None, float | None]] = {
    UNC: (0.3872, 0.0945, None, None),
    "I": (0.1368, 0.0318, 64.66, 66.36),
    "II": (0.2823, 0.0655, 27.09, 30.75),
}
#: the paper's Table 3 (random road, tau(t) = 7.5 + 2.5 sin(t/25) ms), same layout
PAPER_TABLE3: dict[str, tuple[float, float, float | None, float | None]] = {
    UNC: (0.3872, 0.0945, None, None),
    "I": (0.2685, 0.0469, 30.66, 50.37),
    "III": (0.3521, 0.0754, 9.06, 20.21),
}
#: delay kind (:func:`hil.scenario.parse_delay`) -> how the report names it
DELAYS = {"zero": "τ = 0", "sine": "τ(t) = 7.5 + 2.5 sin(t/25) ms"}
_DELAY_SHORT = {"zero": "τ = 0", "sine": "τ(t)"}
#: a bump run's accelerations have "converged" when their largest magnitude over the last
#: _TAIL_S seconds is at most _TAIL_RATIO of the run's peak
_TAIL_S = 0.5
_TAIL_RATIO = 0.05

Progress = Callable[[int, int, str], None]

#: spec hash -> evaluations of the printed gains (pure functions of the vehicle and the design spec)
_PAPER_CACHE: dict[str, list] = {}


# ---------------------------------------------------------------------------------------------- helpers
def _fmt(x: float | None, nd: int = 4) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    if isinstance(x, float) and math.isinf(x):
        return "∞"
    return f"{x:.{nd}f}"


def _pct(x: float | None, ref: float | None) -> float | None:
    """Relative change of ``x`` against ``ref`` in %, None when undefined."""
    if x is None or ref is None or not ref > 0 or not math.isfinite(x):
        return None
    return 100.0 * (x - ref) / ref


def _arrow(p: float | None) -> str:
    if p is None:
        return ""
    return f" (↓{-p:.2f} %)" if p < 0 else f" (↑{p:.2f} %)"


def _md_table(head: Sequence[str], rows: Sequence[Sequence[str]], right: Sequence[int] = ()) -> str:
    """A padded markdown table (``|`` inside a cell is escaped)."""
    head = [str(h).replace("|", "\\|") for h in head]
    rows = [[str(c).replace("|", "\\|") for c in r] for r in rows]
    cols = len(head)
    widths = [max(len(str(head[k])), *(len(str(r[k])) for r in rows)) if rows else len(head[k])
              for k in range(cols)]
    def line(cells):
        return "| " + " | ".join(str(c).rjust(w) if k in right else str(c).ljust(w)
                                 for k, (c, w) in enumerate(zip(cells, widths))) + " |"
    sep = "|" + "|".join(("-" * (w + 1) + ":") if k in right else ("-" * (w + 2)) for k, w in enumerate(widths)) + "|"
    return "\n".join([line(head), sep] + [line(r) for r in rows])


def split_label(label: str) -> tuple[str, str]:
    """A report label -> ``(controller, method)``: ``"I"`` -> ``("I", "paper")``, ``"I-hinf"`` -> ``("I", "hinf")``."""
    c, _, m = label.partition("-")
    return c, (m or "paper")


def _name(label: str) -> str:
    if label == UNC:
        return "Uncontrolled"
    c, m = split_label(label)
    if c not in CONTROLLERS:
        return label
    return f"Controller {c}" if m == "paper" else f"Controller {c} ({m})"


def _methods() -> dict[str, str]:
    from synthesis.robust import METHODS

    return METHODS


def _check_duration(name: str, v: Any) -> float:
    from hil.scenario import MAX_DURATION_S

    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not 0 < v <= MAX_DURATION_S:
        raise ConfigError(f"{name} = {v!r}: expected a duration in (0, {MAX_DURATION_S:g}] s")
    return float(v)


# ---------------------------------------------------------------------------------------------- runs
@dataclass
class _Run:
    label: str
    road: str
    delay: str
    run_dir: Path
    metrics: dict
    extra: dict = field(default_factory=dict)

    @property
    def ride(self) -> dict | None:
        return self.metrics.get("ride")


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
        tail = t >= t[-1] - _TAIL_S + 1e-9
        for k in ("d2zc", "d2phi"):
            pk = float(np.max(np.abs(s[k])))
            tl = float(np.max(np.abs(s[k][tail])))
            out[f"tail_{k}"] = tl
            out[f"tail_ratio_{k}"] = tl / pk if pk > 0 else None
    return out


def _gain_paths(cfg, build_dir: Path, controllers: Sequence[str]) -> dict[str, Path]:
    """``label -> gain.json`` for the labels asked for; each must exist and match ``cfg`` (one-line errors)."""
    from synthesis.artifact import gain_path

    methods = _methods()
    bad = [c for c in controllers if split_label(c)[0] not in CONTROLLERS or split_label(c)[1] not in methods]
    if bad:
        raise ConfigError(f"controller {bad[0]!r}: expected some of {', '.join(CONTROLLERS)}, or <controller>-<method> "
                          f"with a method of {', '.join(m for m in methods if m != 'paper')} (e.g. I-hinf)")
    if len(set(controllers)) != len(controllers):
        raise ConfigError(f"controllers {list(controllers)!r}: each at most once")
    paths = {c: gain_path(Path(build_dir), cfg.name, *split_label(c)) for c in controllers}
    missing = [c for c, p in paths.items() if not p.is_file()]
    if missing:
        plain = [c for c in missing if split_label(c)[1] == "paper"]
        cmds = ([f"suspension synth --controller {' '.join(plain)}"] if plain else []) + \
            [_synth_command(c) for c in missing if c not in plain]
        raise ConfigError(f"{paths[missing[0]]} not found: run " + " and ".join(f"`{x}`" for x in cmds) + " first"
                          + (f" (also missing: {', '.join(str(paths[c]) for c in missing[1:])})"
                             if len(missing) > 1 else ""))
    for c, p in paths.items():
        _check_design(cfg, c, p)
    return paths


def _synth_command(label: str, force: bool = False) -> str:
    c, m = split_label(label)
    return (f"suspension synth --controller {c}" + ("" if m == "paper" else f" --method {m}")
            + (" --force" if force else ""))


def _check_design(cfg, label: str, path: Path) -> None:
    """Refuse ``path`` unless it holds ``label``'s design for ``cfg`` (spec hash, controller, method, DBC)."""
    from can_bus.fingerprint import dbc_record
    from synthesis.artifact import check_gain_matches, read_gain

    c, m = split_label(label)
    art = read_gain(path)
    if art.spec_hash != cfg.spec_hash():
        raise ArtifactError(f"{path}: spec_hash {art.spec_hash[:12]} does not match config {cfg.name!r} "
                            f"({cfg.spec_hash()[:12]}): run `{_synth_command(label, force=True)}`")
    if art.controller != c:
        raise ArtifactError(f"{path}: holds controller {art.controller!r}, expected {c!r}")
    if art.method != m:
        raise ArtifactError(f"{path}: holds a design of method {art.method!r}, expected {m!r}")
    check_gain_matches(art, path, spec_hash=cfg.spec_hash(), config=cfg.name, dbc=dbc_record())   # and the DBC


def find_designs(cfg, build_dir: Path, controllers: Sequence[str] = CONTROLLERS) -> tuple[list[str], dict[str, str]]:
    """The designs beyond the paper's found in ``build_dir`` for ``controllers``: ``(labels, skipped)``.

    A label ``<C>-<method>`` is found when ``suspension synth --controller C --method <method>`` wrote its
    ``gain.json``; one that does not match ``cfg`` (another spec, DBC or format, or corrupt) is skipped,
    ``skipped`` giving the reason, so that a stale optional design never stops the report.
    """
    from synthesis.artifact import gain_path

    labels: list[str] = []
    skipped: dict[str, str] = {}
    for c in controllers:
        for m in _methods():
            if m == "paper" or split_label(c)[1] != "paper":
                continue
            label = f"{c}-{m}"
            p = gain_path(Path(build_dir), cfg.name, c, m)
            if not p.is_file():
                continue
            try:
                _check_design(cfg, label, p)
            except SuspensionError as exc:
                log.warning("report: leaving out %s: %s", label, exc)
                skipped[label] = str(exc)
                continue
            labels.append(label)
    return labels, skipped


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
                on_progress: Progress | None = None, fault_duration: float | None = 2.0) -> Path:
    """Run the comparison with the seed paper and write ``<out_dir>/report.md``.

    Parameters
    ----------
    config : ProjectConfig or path
        the configuration (a path is loaded with :func:`suspension_core.config.load_config`).
    build_dir : path
        where ``suspension synth`` wrote ``<config name>_<C>/gain.json``.
    runs_dir : path
        parent of the HIL run folders (each gets its ``report.md``, :func:`write_run_report`).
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
        configuration (:func:`find_designs`; one that does not is left out, with its reason in
        ``report.json``).
    on_progress : callable, optional
        ``on_progress(i, n, what)`` before each of the ``n`` steps (``i`` from 1).
    fault_duration : float or None
        simulated time of each case of the fault campaign (:mod:`studies.campaign`, Controller I or the
        first controller given; its table is section 8, ``faults.md`` / ``faults.json`` beside the
        report); None leaves the campaign out.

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
    build_dir, runs_dir = Path(build_dir), Path(runs_dir)
    skipped: dict[str, str] = {}
    if controllers is None:
        found, skipped = find_designs(cfg, build_dir)
        controllers = (*CONTROLLERS, *found)
    controllers = tuple(controllers)
    out_dir = Path("reports") / cfg.name if out_dir is None else Path(out_dir)
    gains = _gain_paths(cfg, build_dir, controllers)
    _check_out_dir(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = out_dir.parent / f".{out_dir.name}.tmp-{uuid.uuid4().hex[:8]}"
    staging.mkdir()
    try:
        path = _build(cfg, staging, out_dir, gains, runs_dir, bus, bump_duration, random_duration, on_progress,
                      fault_duration, skipped)
        _publish(staging, out_dir)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    log.info("wrote %s", out_dir / path.name)
    return out_dir / path.name


def _build(cfg, staging: Path, out_dir: Path, gains: dict[str, Path], runs_dir: Path, bus, bump_duration: float,
           random_duration: float, on_progress: Progress | None, fault_duration: float | None = None,
           skipped: dict[str, str] | None = None) -> Path:
    from studies import figures
    from studies.paper_gains import PAPER_GAMMA_I, evaluate_paper_gains, paper_gain_artifact
    from hil.runner import run_scenario
    from hil.scenario import UNCONTROLLED, Scenario, parse_delay
    from synthesis.artifact import read_gain, write_gain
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
    paper_runs: list[tuple[str, str, Any]] = []
    for ev in paper:
        if ev.sign != 1:
            continue
        for delay in DELAYS:
            ok = ev.stable_tau0_nominal if delay == "zero" else ev.stable_delay_nominal
            if ok:
                for road in ("bump", "random"):
                    paper_runs.append((road, delay, ev))
    total = pre_steps + len(matrix) + len(paper_runs) + 2 + (fault_duration is not None)
    paper_gain_dir = runs_dir / ".paper-gains"

    runs: dict[tuple[str, str, str], _Run] = {}
    paper_hil: dict[tuple[str, str, str], _Run | str] = {}
    wall: dict[tuple[str, str, str], float] = {}

    def one(label: str, road: str, delay: str, controller, scenario_label: str | None) -> _Run:
        duration = bump_duration if road == "bump" else random_duration
        sc = Scenario(controller=controller, road=road, duration=duration, delay=parse_delay(delay),
                      label=scenario_label)
        t1 = time.perf_counter()
        res = run_scenario(sc, config=cfg, bus=bus, runs_dir=runs_dir)
        wall[(label, road, delay)] = time.perf_counter() - t1
        if res.partial:
            raise KeyboardInterrupt(f"HIL run {res.run_dir} interrupted")
        write_run_report(res.run_dir)
        return _Run(label, road, delay, res.run_dir, res.metrics,
                    _signal_extras(res.run_dir, road, float(cfg.design.umax)))

    t0 = time.perf_counter()
    for road, delay, lab in matrix:
        progress(f"HIL {_name(lab)}, {road}, {_DELAY_SHORT[delay]}")
        ctrl = UNCONTROLLED if lab == UNC else gains[lab]
        runs[(lab, road, delay)] = one(lab, road, delay, ctrl, None if lab == UNC else lab)
    for road, delay, ev in paper_runs:
        progress(f"HIL paper {ev.key}, {road}, {_DELAY_SHORT[delay]}")
        gp = paper_gain_dir / f"{cfg.name}_paper_{ev.key}" / "gain.json"
        write_gain(gp, paper_gain_artifact(cfg, ev))
        try:
            paper_hil[(ev.key, road, delay)] = one(ev.key, road, delay, gp, f"paper-{ev.key}")
        except SuspensionError as exc:
            log.warning("paper gain %s on %s, %s: %s", ev.key, road, delay, exc)
            paper_hil[(ev.key, road, delay)] = f"{type(exc).__name__}: {exc}"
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
        campaign = run_campaign(cfg, gains[lab], label=lab, duration=fault_duration, runs_dir=runs_dir / ".faults")
        write_campaign(campaign, staging)
        timings["fault campaign"] = time.perf_counter() - t0

    progress("report.md")
    data = _report_data(cfg, arts, gains, runs, recheck, iii_delay, paper, paper_hil, ss, bump_duration,
                        random_duration, bus, PAPER_GAMMA_I)
    data["beyond_paper"] = _beyond_rows(cfg, arts, runs, data, PAPER_GAMMA_I)
    data["skipped_designs"] = dict(skipped or {})
    if campaign is not None:
        data["faults"] = {"ok": campaign.ok, "controller": campaign.controller, "cases": {
            c.case.key: {"ok": c.ok, **{x.name: x.ok for x in c.checks}} for c in campaign.cases}}
    write_json(staging / REPORT_JSON, data)
    text = _markdown(cfg, data, labels, runs, paper, paper_hil, ss, fig3_label, out_dir, wall, timings,
                     time.perf_counter() - t_start, runs_dir, campaign)
    path = staging / REPORT_FILE
    atomic_write_text(path, text)
    return path


# ---------------------------------------------------------------------------------------------- data
def _ride_row(r: _Run) -> dict[str, Any]:
    ride = r.ride or {}
    return {"controller": r.label, "road": r.road, "delay": r.delay, "steps": r.metrics.get("steps"),
            **{k: ride.get(k) for k in ("rms_d2zc", "rms_d2phi", "wk_rms_d2zc", "we_rms_d2phi", "peak_d2zc",
                                        "peak_d2phi", "peak_deflection_ratio", "peak_tyre_load_ratio",
                                        "peak_force", "deflection_violations", "tyre_load_violations",
                                        "force_violations")},
            **r.extra}


def _requirements(r: _Run, ref: _Run | None, zmax: float, umax: float) -> dict[str, Any]:
    ride = r.ride or {}
    d = {"controller": r.label, "road": r.road, "delay": r.delay}
    if ref is not None and r.label != UNC:
        d["d2zc_change_pct"] = _pct(ride.get("rms_d2zc"), (ref.ride or {}).get("rms_d2zc"))
        d["d2phi_change_pct"] = _pct(ride.get("rms_d2phi"), (ref.ride or {}).get("rms_d2phi"))
        d["accel_smaller"] = (d["d2zc_change_pct"] is not None and d["d2phi_change_pct"] is not None
                              and d["d2zc_change_pct"] < 0 and d["d2phi_change_pct"] < 0)
    if r.road == "bump":
        rz, rp = r.extra.get("tail_ratio_d2zc"), r.extra.get("tail_ratio_d2phi")
        d["accel_converged"] = rz is not None and rp is not None and rz <= _TAIL_RATIO and rp <= _TAIL_RATIO
    defl = [x * zmax for x in ride.get("peak_deflection_ratio", [math.nan, math.nan])]
    d["peak_deflection_m"] = defl
    d["deflection_ok"] = all(x < zmax for x in defl) and not any(ride.get("deflection_violations", [1]))
    d["peak_tyre_load_ratio"] = ride.get("peak_tyre_load_ratio")
    d["tyre_ok"] = all(x < 1.0 for x in ride.get("peak_tyre_load_ratio", [math.inf])) and \
        not any(ride.get("tyre_load_violations", [1]))
    d["peak_force_N"] = ride.get("peak_force")
    d["force_at_limit"] = r.extra.get("force_at_limit")
    d["force_ok"] = all(x <= umax for x in ride.get("peak_force", [math.inf])) and \
        not any(ride.get("force_violations", [1]))
    d["constraints_met"] = bool(d["deflection_ok"] and d["tyre_ok"] and d["force_ok"])
    return d


#: the shipped design's targets (issue 14): RMS reductions on the random road under tau(t), design time
TARGET_REDUCTION_PCT = 50.0
TARGET_DESIGN_S = 30.0

#: the label of the shipped design (``suspension synth --controller I``, method ``ride``)
SHIPPED = "I-ride"


def _beyond_rows(cfg, arts, runs, data, gamma_ref: float) -> list[dict[str, Any]]:
    """One row per design beyond the paper's: its figures against issue 7's targets, all from this report's runs."""
    zmax, umax = float(cfg.design.zmax), float(cfg.design.umax)
    out = []
    for lab, art in arts.items():
        c, m = split_label(lab)
        if m == "paper":
            continue
        rnd = _requirements(runs[(lab, "random", "sine")], runs.get((UNC, "random", "sine")), zmax, umax)
        bump = _requirements(runs[(lab, "bump", "sine")], runs.get((UNC, "bump", "sine")), zmax, umax)
        pz, pp = rnd.get("d2zc_change_pct"), rnd.get("d2phi_change_pct")
        at_limit = bump.get("force_at_limit")
        wall = (art.solver or {}).get("wall_time_s")
        row = {"label": lab, "controller": c, "method": m, "gamma": art.gamma,
               "gamma_below_paper": (art.gamma < gamma_ref) if c == "I" else None,
               "certificate_passed": bool(art.certificate.get("passed")),
               "certificate_worst": art.certificate.get("worst_norm"),
               "random_d2zc_change_pct": pz, "random_d2phi_change_pct": pp,
               "random_reductions_met": (pz is not None and pp is not None and pz <= -TARGET_REDUCTION_PCT
                                         and pp <= -TARGET_REDUCTION_PCT),
               "bump_requirements_met": bool(bump.get("accel_smaller") and bump.get("accel_converged")
                                             and bump["constraints_met"]),
               "bump_peak_force_N": bump.get("peak_force_N"), "bump_force_at_limit": at_limit,
               "bump_force_within_limit": at_limit is not None and not any(at_limit),
               "design_time_s": wall, "design_time_met": wall is not None and wall <= TARGET_DESIGN_S,
               "solver": (art.solver or {}).get("solver")}
        row["all_targets_met"] = bool(row["gamma_below_paper"] is not False and row["certificate_passed"]
                                      and row["random_reductions_met"] and row["bump_requirements_met"]
                                      and row["bump_force_within_limit"] and row["design_time_met"])
        out.append(row)
    return out


def _beyond_markdown(data: dict[str, Any], gamma_ref: float) -> list[str]:
    rows = data.get("beyond_paper") or []
    skipped = data.get("skipped_designs") or {}
    if not rows and not skipped:
        return []
    L = ["### Designs beyond the paper, against the shipped design's targets", ""]
    L.append(f"`suspension synth --method <m>` designs (README, *Designs beyond the paper*), judged by this report's "
             f"own runs: certified γ below the paper's {gamma_ref} (Controller I); RMS z̈c and φ̈ each at least "
             f"{TARGET_REDUCTION_PCT:g} % below Uncontrolled on the random road with τ(t); on the bump with τ(t) the "
             "four design requirements, with the command never at the ±umax limit (no reliance on saturation); "
             f"designed in at most {TARGET_DESIGN_S:g} s (the time recorded in its gain.json).")
    L.append("")
    if rows:
        head = ["design", "certified γ", f"< {gamma_ref}", "certificate worst", "random τ(t): z̈c", "φ̈",
                f"both ≤ −{TARGET_REDUCTION_PCT:g} %", "bump τ(t): requirements", "peak |u| [N]", "at limit",
                "design time [s]", f"≤ {TARGET_DESIGN_S:g} s", "all targets"]
        body = []
        for r in rows:
            pf = r["bump_peak_force_N"] or [math.nan, math.nan]
            body.append([_name(r["label"]), _fmt(r["gamma"]), _yn(r["gamma_below_paper"]),
                         f"{_fmt(r['certificate_worst'])} ({'passed' if r['certificate_passed'] else 'FAILED'})",
                         _arrow(r["random_d2zc_change_pct"]).strip() or "–",
                         _arrow(r["random_d2phi_change_pct"]).strip() or "–", _yn(r["random_reductions_met"]),
                         _yn(r["bump_requirements_met"]), "/".join(f"{x:.0f}" for x in pf),
                         "/".join(str(x) for x in (r["bump_force_at_limit"] or ["–", "–"])),
                         _fmt(r["design_time_s"], 1) + (f" ({r['solver']})" if r["solver"] else ""),
                         _yn(r["design_time_met"]), _yn(r["all_targets_met"])])
        L.append(_md_table(head, body, right=(1, 3, 4, 5, 8, 10)))
        L.append("")
    for lab, why in skipped.items():
        L.append(f"- {_name(lab)} left out (its gain.json is in the build folder but does not match): {why}")
    if skipped:
        L.append("")
    return L


def _cert_row(c: str, art, recheck) -> dict[str, Any]:
    cert = art.certificate
    return {"controller": c, "method": art.method, "label": art.label, "gamma": art.gamma, "preview": art.preview,
            "tau_certified_s": list(art.tau_certified_s), "passed": cert.get("passed"),
            "worst_norm": cert.get("worst_norm"), "worst_tau_s": cert.get("worst_tau_s"),
            "worst_ms_kg": cert.get("worst_ms_kg"), "worst_omega_rad_s": cert.get("worst_omega_rad_s"),
            "uncontrolled_norm": cert.get("uncontrolled_norm"), "all_stable": cert.get("all_stable"),
            "n_taus": len(cert.get("taus_s", [])), "n_masses": len(cert.get("masses_kg", [])),
            "solver": art.solver.get("solver"), "status": art.solver.get("status"),
            "iterations": art.solver.get("iterations"),
            "recheck_worst_norm": recheck.worst_norm, "recheck_passed": bool(recheck.passed)}


def _paper_row(ev, gamma_ref: float) -> dict[str, Any]:
    def cert(res):
        if res is None:
            return None
        return {"stable_points": sum(sum(r) for r in res.stable), "points": len(res.taus) * len(res.masses),
                "worst_norm": res.worst_norm if math.isfinite(res.worst_norm) else None,
                "worst_tau_s": res.worst_tau, "worst_ms_kg": res.worst_ms,
                "unstable_points": [list(p) for p in res.unstable_points],
                "uncontrolled_norm": res.uncontrolled_norm, "max_peak_on_axis": max(max(r) for r in res.peaks)}
    return {"gain": ev.gain, "controller": ev.controller, "ordering": ev.ordering, "sign": ev.sign, "key": ev.key,
            "K_project_order": [[float(x) for x in row] for row in ev.K],
            "spectral_abscissa_tau0_nominal": ev.spectral_abscissa, "tau0": cert(ev.tau0), "delay": cert(ev.delay),
            "stable_tau0_nominal": ev.stable_tau0_nominal, "stable_delay_nominal": ev.stable_delay_nominal,
            "below_paper_gamma": (bool(ev.delay.passed) if ev.delay is not None else None) if ev.gain == "K1" else None,
            "paper_gamma": gamma_ref if ev.gain == "K1" else None, "error": ev.error}


def _report_data(cfg, arts, gains, runs, recheck, iii_delay, paper, paper_hil, ss, bump_duration, random_duration,
                 bus, gamma_ref) -> dict[str, Any]:
    from studies import figures
    from studies.paper_gains import ORDERING_DESCRIPTIONS

    zmax, umax = float(cfg.design.zmax), float(cfg.design.umax)
    req = []
    for (lab, road, delay), r in runs.items():
        req.append(_requirements(r, runs.get((UNC, road, delay)), zmax, umax))
    dtaus = [t for t in ss.taus if t > 0]
    freq = {}
    for lab in ss.labels:
        for ms in ss.masses:
            z0, p0 = figures.band_peaks(ss, lab, ms, [0.0])
            zd, pd = figures.band_peaks(ss, lab, ms, dtaus) if dtaus else (None, None)
            freq[f"{lab}@{ms:g}"] = {"controller": lab, "ms": ms, "d2zc_4_8Hz_tau0": z0, "d2phi_1_2Hz_tau0": p0,
                                     "d2zc_4_8Hz_delay": zd, "d2phi_1_2Hz_delay": pd,
                                     "stable_tau0": ss.stable[(lab, ms, 0.0)],
                                     "stable_delay": ss.all_stable(lab, ms, dtaus) if dtaus else None}
    phil = []
    for (key, road, delay), r in paper_hil.items():
        if isinstance(r, str):
            phil.append({"key": key, "road": road, "delay": delay, "error": r})
        else:
            ref = runs.get((UNC, road, delay))
            row = _ride_row(r)
            row["requirements"] = _requirements(r, ref, zmax, umax)
            phil.append({"key": key, **row})
    return {
        "format": REPORT_FORMAT, "config": cfg.name, "spec_hash": cfg.spec_hash(),
        "settings": {"bump_duration_s": bump_duration, "random_duration_s": random_duration,
                     "bus": (bus or "auto").split(":")[0], "road_class": "B", "seed": 1,
                     "delays": dict(DELAYS), "Ts_s": cfg.controller.Ts, "preview_delay_s": cfg.vehicle.preview_delay,
                     "tail_window_s": _TAIL_S, "tail_ratio": _TAIL_RATIO},
        "gains": {c: str(p) for c, p in gains.items()},
        "paper": {"table2": {k: list(v) for k, v in PAPER_TABLE2.items()},
                  "table3": {k: list(v) for k, v in PAPER_TABLE3.items()}, "gamma_min_I": gamma_ref},
        "rms": [_ride_row(r) for r in runs.values()],
        "requirements": req,
        "certificates": [_cert_row(c, a, recheck[c]) for c, a in arts.items()],
        "iii_over_delay_range": None if iii_delay is None else {
            "worst_norm": iii_delay.worst_norm, "all_stable": bool(iii_delay.all_stable),
            "worst_tau_s": iii_delay.worst_tau, "worst_ms_kg": iii_delay.worst_ms, "gamma": iii_delay.gamma},
        "paper_gains": {"orderings": dict(ORDERING_DESCRIPTIONS),
                        "evaluations": [_paper_row(ev, gamma_ref) for ev in paper], "hil": phil},
        "frequency": freq,
    }


# ---------------------------------------------------------------------------------------------- markdown
def _rms_table(runs, labels, road: str, delay: str, paper: dict | None) -> str:
    ref = runs[(UNC, road, delay)].ride or {}
    head = ["Performance index", *(_name(lab) for lab in labels)]
    rows = []
    for key, sym, unit, k in (("rms_d2zc", "z̈c", "m/s²", 0), ("rms_d2phi", "φ̈", "rad/s²", 1)):
        cells = [f"RMS {sym} [{unit}], this model"]
        for lab in labels:
            v = (runs[(lab, road, delay)].ride or {}).get(key)
            cells.append(_fmt(v) + ("" if lab == UNC else _arrow(_pct(v, ref.get(key)))))
        rows.append(cells)
        if paper is not None:
            cells = [f"RMS {sym} [{unit}], paper"]
            for lab in labels:
                p = paper.get(lab)
                if p is None:
                    cells.append("–")
                else:
                    pct = p[2 + k]
                    cells.append(_fmt(p[k]) + ("" if pct is None else f" (↓{pct:.2f} %)"))
            rows.append(cells)
    # ISO 2631-1 frequency weighting (Wk vertical, We rotational): what a passenger feels
    for key, name in (("wk_rms_d2zc", "Wk-weighted RMS z̈c [m/s²], this model"),
                      ("we_rms_d2phi", "We-weighted RMS φ̈ [rad/s²], this model")):
        cells = [name]
        for lab in labels:
            v = (runs[(lab, road, delay)].ride or {}).get(key)
            cells.append(_fmt(v) + ("" if lab == UNC else _arrow(_pct(v, ref.get(key)))))
        rows.append(cells)
    return _md_table(head, rows, right=range(1, len(head)))


def _yn(b: bool | None) -> str:
    return "–" if b is None else ("yes" if b else "**NO**")


def _markdown(cfg, data, labels, runs, paper, paper_hil, ss, fig3_label, out_dir: Path, wall, timings,
              total_wall: float, runs_dir: Path, campaign: Any = None) -> str:
    from studies import figures
    from studies.paper_gains import ORDERING_DESCRIPTIONS, PAPER_GAINS

    st = data["settings"]
    zmax, umax = float(cfg.design.zmax), float(cfg.design.umax)
    L: list[str] = []
    add = L.append
    add(f"# Comparison with the seed paper: {cfg.name}")
    add("")
    add("Pang, Wang, Zhang, Xu (2019), *Robust state-feedback control design for active suspension system with "
        "time-varying input delay and wheelbase preview information*, J. Franklin Inst. 356:1899–1923 — "
        "against this project's synthesis, certificate and lockstep HIL (firmware replica ↔ plant emulator over CAN).")
    add("")
    add(f"Configuration `{cfg.name}` (spec hash `{cfg.spec_hash()[:12]}`), v = {cfg.vehicle.speed:g} m/s, "
        f"wheelbase preview d = {cfg.vehicle.preview_delay:.4g} s, ECU period Ts = {cfg.controller.Ts * 1e3:g} ms, "
        f"bus `{st['bus']}`. Bump (eq. 63): {st['bump_duration_s']:g} s simulated; random road (eq. 64, ISO 8608 "
        f"class B, f0 = 0.011 v Hz, seed 1, the same road for every controller): {st['random_duration_s']:g} s. "
        f"Delays: {DELAYS['zero']}; {DELAYS['sine']} (over a run of {st['random_duration_s']:g} s it spans "
        f"7.5–{7.5 + 2.5 * math.sin(st['random_duration_s'] / 25.0):.2f} ms; the certificates below cover "
        f"{cfg.design.tau_min_ms:g}–{cfg.design.tau_max_ms:g} ms). Every number below is measured on the HIL "
        "(exact wheelbase delay at the rear wheel, exact actuator delay, ±1500 N saturation, 1 kHz ECU in fixed point).")
    add("")
    # ---- summary
    add("## Summary")
    add("")
    for line in _summary(data, runs, labels, paper):
        add(f"- {line}")
    add("")
    # ---- tables 2-3
    add("## 1. RMS accelerations under the random road (the paper's Tables 2 and 3)")
    add("")
    add("The paper's own numbers are in the *paper* rows (its printed reductions in brackets); a dash: "
        "not in that table of the paper. Changes are against Uncontrolled on the same road.")
    add("")
    add(f"**Table 2** — random road, {DELAYS['zero']}.")
    add("")
    add(_rms_table(runs, labels, "random", "zero", PAPER_TABLE2))
    add("")
    add(f"**Table 3** — random road, {DELAYS['sine']}.")
    add("")
    add(_rms_table(runs, labels, "random", "sine", PAPER_TABLE3))
    add("")
    ref = runs[(UNC, "random", "zero")].ride or {}
    rz, rp = ref.get("rms_d2zc"), ref.get("rms_d2phi")
    add("The paper gives neither the duration nor f0 nor the noise convention of its random road, so the relative "
        f"changes are what compares. The uncontrolled car of this model (the paper's Table 1 parameters) gives "
        f"RMS z̈c = {_fmt(rz)} and φ̈ = {_fmt(rp)} over {st['random_duration_s']:g} s, i.e. "
        f"{_fmt(rz / PAPER_TABLE2[UNC][0] if rz else None, 2)} and {_fmt(rp / PAPER_TABLE2[UNC][1] if rp else None, 2)} "
        "times the paper's 0.3872 and 0.0945.")
    add("")
    add("## 2. RMS accelerations under the bump (no table in the paper)")
    add("")
    for delay in DELAYS:
        add(f"**Bump, {DELAYS[delay]}.**")
        add("")
        add(_rms_table(runs, labels, "bump", delay, None))
        add("")
    # ---- requirements
    add("## 3. The four design requirements")
    add("")
    add("(1) z̈c, φ̈ → small: RMS below Uncontrolled on the same road and delay; on the bump also *converged*: "
        f"the largest |z̈c| and |φ̈| over the last {_TAIL_S:g} s at most {_TAIL_RATIO * 100:g} % of the run's peak. "
        f"(2) |zsi − zui| < {zmax:g} m; (3) dynamic/static tyre-load ratio < 1; (4) |ui| ≤ {umax:g} N "
        "(the ECU saturates its command at the limit, so (4) holds by construction; *at limit* counts the samples "
        "where the controller asked for the full force). Front/rear values.")
    add("")
    head = ["Controller", "road", "delay", "RMS z̈c", "RMS φ̈", "smaller", "tail z̈c/φ̈ (bump)", "converged",
            "max |zs−zu| [m]", "< 0.1 m", "max tyre-load ratio", "< 1", "max |u| [N]", "at limit [samples]",
            "≤ 1500 N"]
    rows = []
    for q in data["requirements"]:
        r = runs[(q["controller"], q["road"], q["delay"])]
        ride = r.ride or {}
        tail = (f"{q_ratio(r.extra, 'd2zc')}/{q_ratio(r.extra, 'd2phi')}" if q["road"] == "bump" else "–")
        rows.append([_name(q["controller"]), q["road"], _DELAY_SHORT[q["delay"]], _fmt(ride.get("rms_d2zc")),
                     _fmt(ride.get("rms_d2phi")), "ref." if q["controller"] == UNC else _yn(q.get("accel_smaller")),
                     tail, _yn(q.get("accel_converged")) if q["road"] == "bump" else "–",
                     "/".join(_fmt(x, 4) for x in q["peak_deflection_m"]), _yn(q["deflection_ok"]),
                     "/".join(_fmt(x, 3) for x in (q["peak_tyre_load_ratio"] or [math.nan] * 2)), _yn(q["tyre_ok"]),
                     "/".join(f"{x:.0f}" for x in (q["peak_force_N"] or [math.nan] * 2)),
                     "/".join(str(x) for x in (q["force_at_limit"] or ["–", "–"])), _yn(q["force_ok"])])
    add(_md_table(head, rows, right=(3, 4)))
    add("")
    # ---- certificates
    add("## 4. Certificates of the synthesis")
    add("")
    add("From each `gain.json` (certified γ of the LMI design, and the project's independent certificate: the "
        "closed-loop H∞ norm żrf → z1 over constant delays × body masses with the exact delay e^(−jωτ), stability "
        "by the generalised Nyquist criterion); *re-checked* is the same certificate run again now on the stored K.")
    add("")
    head = ["Controller", "certified γ", "paper γ", "certificate", "worst ‖Tz1w‖∞", "at (τ, ms, ω)",
            "uncontrolled ‖Tz1w‖∞", "grid", "re-checked", "solver"]
    rows = []
    for c in data["certificates"]:
        tau_c = c["tau_certified_s"]
        where = (f"{c['worst_tau_s'] * 1e3:g} ms, {c['worst_ms_kg']:g} kg, {c['worst_omega_rad_s']:.4g} rad/s"
                 if c["worst_omega_rad_s"] is not None else "–")
        grid = (f"τ = 0 × {c['n_masses']} masses" if tau_c[1] == 0 else
                f"{c['n_taus']} τ in {tau_c[0] * 1e3:g}–{tau_c[1] * 1e3:g} ms × {c['n_masses']} masses")
        rows.append([_name(c["controller"]), _fmt(c["gamma"]), _fmt(data["paper"]["gamma_min_I"])
                     if split_label(c["controller"])[0] == "I" else "–", "passed" if c["passed"] else "**FAILED**",
                     _fmt(c["worst_norm"]), where, _fmt(c["uncontrolled_norm"]), grid,
                     f"{_fmt(c['recheck_worst_norm'])} ({'passed' if c['recheck_passed'] else 'FAILED'})",
                     f"{c['solver']} {c['status']}, {c['iterations']} it."])
    add(_md_table(head, rows, right=(1, 4, 6)))
    add("")
    iii = data["iii_over_delay_range"]
    if iii is not None:
        add(f"Controller III is certified for its own, delay-free claim only. Over the real delays "
            f"{cfg.design.tau_min_ms:g}–{cfg.design.tau_max_ms:g} ms its worst-case norm is "
            f"{_fmt(iii['worst_norm'])} (at τ = {iii['worst_tau_s'] * 1e3:g} ms, {iii['worst_ms_kg']:g} kg; "
            f"{'stable at every grid point' if iii['all_stable'] else 'UNSTABLE at some grid point'}) against its "
            f"γ = {_fmt(iii['gamma'])}: the certificate refuses it there.")
        add("")
    add(f"The paper reports γmin = {data['paper']['gamma_min_I']} for Controller I; this model certifies "
        + (f"{_fmt(arts_gamma(data, 'I'))}" if arts_gamma(data, "I") is not None else "–")
        + " with the published LMIs (README, Synthesis) — the paper's γ2 is not stated, so the generalised-H2 "
          "rows (`design.w_l2_bound`) are this project's choice.")
    add("")
    for line in _beyond_markdown(data, data["paper"]["gamma_min_I"]):
        add(line)
    # ---- paper gains
    add("## 5. The paper's printed gains K1–K3 in this model")
    add("")
    add("The gains are copied as literal constants from the seed (`studies/paper_gains.py`, Section 4 of the paper): "
        + "; ".join(f"{g.name} (Controller {g.controller}) = {g.scale:.0e} × (2 × {len(g.printed[0])})" for g in PAPER_GAINS)
        + ". The paper does not say in which state order they are printed. State orderings evaluated:")
    add("")
    for k, desc in ORDERING_DESCRIPTIONS.items():
        add(f"- **{k}**: {desc}")
    add("")
    add("Each with the printed sign, and (diagnostic only) with u → −u. Units taken as SI. The certificate is "
        "the project's (same grids as for the designs: 11 delays over 5–10 ms × 5 masses; and τ = 0 × 5 masses); "
        "a norm is only a gain when every grid point is stable (∞ otherwise).")
    add("")
    head = ["gain", "order", "sign", "max Re λ, τ = 0, 690 kg [1/s]", "τ = 0: stable", "τ = 0: worst ‖Tz1w‖∞",
            "5–10 ms: stable", "5–10 ms: worst ‖Tz1w‖∞", "≤ paper γ 8.5394"]
    rows = []
    for ev in data["paper_gains"]["evaluations"]:
        t0, td = ev["tau0"], ev["delay"]
        rows.append([f"{ev['gain']} ({ev['controller']})", ev["ordering"], "printed" if ev["sign"] == 1 else "u → −u",
                     f"{ev['spectral_abscissa_tau0_nominal']:.4g}",
                     f"{t0['stable_points']}/{t0['points']}" if t0 else "–",
                     _fmt(t0["worst_norm"]) if t0 and t0["worst_norm"] is not None else "∞ (unstable)",
                     f"{td['stable_points']}/{td['points']}" if td else ("not evaluable" if ev["error"] else "–"),
                     _fmt(td["worst_norm"]) if td and td["worst_norm"] is not None else "∞ (unstable)",
                     "–" if ev["below_paper_gamma"] is None else _yn(ev["below_paper_gamma"])])
    add(_md_table(head, rows, right=(3, 5, 7)))
    add("")
    errs = [ev for ev in data["paper_gains"]["evaluations"] if ev["error"]]
    for ev in errs:
        add(f"- {ev['key']}: certificate not evaluable: {ev['error']}")
    if errs:
        add("")
    for line in _paper_findings(data, runs):
        add(f"- {line}")
    add("")
    add("**HIL with the printed gains** (printed sign, run where the loop is stable at the nominal mass for that "
        "delay; RMS change against Uncontrolled on the same road and delay):")
    add("")
    phil = data["paper_gains"]["hil"]
    if phil:
        head = ["gain", "road", "delay", "RMS z̈c", "RMS φ̈", "max |zs−zu| [m]", "max tyre-load ratio", "max |u| [N]",
                "at limit", "constraints met"]
        rows = []
        for p in phil:
            if "error" in p:
                rows.append([p["key"], p["road"], _DELAY_SHORT[p["delay"]], f"not run: {p['error']}", "", "", "", "",
                             "", ""])
                continue
            q = p["requirements"]
            rows.append([p["key"], p["road"], _DELAY_SHORT[p["delay"]],
                         _fmt(p["rms_d2zc"]) + _arrow(q.get("d2zc_change_pct")),
                         _fmt(p["rms_d2phi"]) + _arrow(q.get("d2phi_change_pct")),
                         "/".join(_fmt(x, 4) for x in q["peak_deflection_m"]),
                         "/".join(_fmt(x, 3) for x in q["peak_tyre_load_ratio"]),
                         "/".join(f"{x:.0f}" for x in q["peak_force_N"]),
                         "/".join(str(x) for x in q["force_at_limit"]), _yn(q["constraints_met"])])
        add(_md_table(head, rows))
    else:
        add("None: no printed gain gives a stable loop at the nominal mass in this model.")
    add("")
    # ---- frequency responses
    add("## 6. Frequency responses (the paper's Fig. 2 and 3)")
    add("")
    add("Maximum singular value from the front road velocity żrf to the body heave and pitch accelerations on the "
        "true plant (the rear wheel sees the exact wheelbase delay; preview controllers run their Padé filter, as "
        "the ECU does). Top row τ = 0; bottom row constant delays over "
        f"{cfg.design.tau_min_ms:g}–{cfg.design.tau_max_ms:g} ms (upper envelope; band = range). Grey: the ISO 2631 "
        "sensitive bands the paper quotes (4–8 Hz vertical, 1–2 Hz pitch).")
    add("")
    add(f"![Fig. 2: controllers]({figures.FIG2_FILE})")
    add("")
    if fig3_label is not None:
        add(f"![Fig. 3: ±10 % body mass]({figures.FIG3_FILE})")
        add("")
    add("Largest σmax in the sensitive bands (z̈c/żrf in 1/s over 4–8 Hz, φ̈/żrf in rad/(m s) over 1–2 Hz), "
        "worst over the delays of the row:")
    add("")
    head = ["Controller", "ms [kg]", "z̈c 4–8 Hz, τ = 0", "z̈c 4–8 Hz, 5–10 ms", "φ̈ 1–2 Hz, τ = 0",
            "φ̈ 1–2 Hz, 5–10 ms", "stable τ = 0 / 5–10 ms"]
    rows = []
    nominal = float(cfg.vehicle.ms)
    for lab in ss.labels:
        for ms in ss.masses:
            if ms != nominal and lab not in (UNC, fig3_label):
                continue
            f = data["frequency"][f"{lab}@{ms:g}"]
            rows.append([_name(lab), f"{ms:g}", _fmt(f["d2zc_4_8Hz_tau0"], 3), _fmt(f["d2zc_4_8Hz_delay"], 3),
                         _fmt(f["d2phi_1_2Hz_tau0"], 3), _fmt(f["d2phi_1_2Hz_delay"], 3),
                         f"{_yn(f['stable_tau0'])} / {_yn(f['stable_delay'])}"])
    add(_md_table(head, rows, right=(1, 2, 3, 4, 5)))
    add("")
    # ---- time responses
    add("## 7. Time responses (the paper's Fig. 4–7)")
    add("")
    for (road, delay), fname in figures.TIME_FIGURES.items():
        add(f"![{road}, {_DELAY_SHORT[delay]}]({fname})")
        add("")
    # ---- faults
    if campaign is not None:
        from studies.campaign import campaign_markdown

        add("## 8. Faults: what the firmware does when things go wrong")
        add("")
        add("Each fault injected into the lockstep HIL (`suspension faults`; `faults.md` and `faults.json` beside "
            "this report). The checks: the command stays within ±umax; a sensor loss of 3 ticks, an "
            "out-of-range frame or more than 3 E2E errors in 20 ticks puts the firmware in FAIL_SAFE, where the "
            "force ramps to 0 N within 0.1 s; it returns to ACTIVE after 100 good samples; every counter equals "
            "what an independent oracle predicts from the injected faults, and the CtrlStatus frame carries it; "
            "the four design requirements.")
        add("")
        add(campaign_markdown(campaign, run_ids=False))
    # ---- this invocation
    add("## This invocation (not deterministic: run ids and wall-clock times)")
    add("")
    head = ["run", "controller", "road", "delay", "wall [s]", "real-time factor"]
    rows = []
    all_runs = list(runs.values()) + [r for r in paper_hil.values() if not isinstance(r, str)]
    for r in all_runs:
        rel = os.path.relpath(r.run_dir, out_dir)
        tm = r.metrics.get("timing") or {}
        rtf = tm.get("real_time_factor")
        rows.append([f"[{r.run_dir.name}]({rel}/{RUN_REPORT_FILE})", _name(r.label), r.road, _DELAY_SHORT[r.delay],
                     f"{wall.get((r.label, r.road, r.delay), math.nan):.1f}", f"{rtf:.2f}×" if rtf else "–"])
    add(_md_table(head, rows, right=(4, 5)))
    add("")
    add("Phases: " + ", ".join(f"{k} {v:.1f} s" for k, v in timings.items()) + f"; total {total_wall:.1f} s.")
    add("")
    return "\n".join(L)


def q_ratio(extra: dict, key: str) -> str:
    v = extra.get(f"tail_ratio_{key}")
    return "–" if v is None else f"{100 * v:.1f} %"


def arts_gamma(data: dict, c: str) -> float | None:
    for row in data["certificates"]:
        if row["controller"] == c:
            return row["gamma"]
    return None


def _shipped_line(data, runs, labels) -> list[str]:
    """The summary's first line: the shipped design beside the passive car, Controllers I-III and the paper."""
    if SHIPPED not in labels:
        return []
    row = next((r for r in data.get("beyond_paper") or [] if r["label"] == SHIPPED), None)
    parts = []
    for delay in DELAYS:
        key = (SHIPPED, "random", delay)
        if key not in runs or (UNC, "random", delay) not in runs:
            continue
        ref, r = runs[(UNC, "random", delay)].ride or {}, runs[key].ride or {}
        pz, pp = _pct(r.get("rms_d2zc"), ref.get("rms_d2zc")), _pct(r.get("rms_d2phi"), ref.get("rms_d2phi"))
        others = []
        for lab in ("I", "II", "III"):
            o = (runs.get((lab, "random", delay)).ride or {}) if (lab, "random", delay) in runs else {}
            if o:
                others.append(f"{lab} {_arrow(_pct(o.get('rms_d2zc'), ref.get('rms_d2zc'))).strip() or '–'}")
        paper = PAPER_TABLE2 if delay == "zero" else PAPER_TABLE3
        pap = (f"; the paper's I: ↓{paper['I'][2]:.2f} % / ↓{paper['I'][3]:.2f} %"
               if "I" in paper and paper["I"][2] is not None and paper["I"][3] is not None else "")
        parts.append(f"{_DELAY_SHORT[delay]}: z̈c {_arrow(pz).strip() or '–'}, φ̈ {_arrow(pp).strip() or '–'} "
                     f"(z̈c of {', '.join(others) or 'no other design'}{pap})")
    g = row["gamma"] if row else None
    head = (f"**Shipped controller ({_name(SHIPPED)}, `suspension synth --controller I`)**: certified γ = {_fmt(g)} "
            f"for every τ(t) in the delay range at any rate and every mass of the polytope "
            f"(paper's γmin {data['paper']['gamma_min_I']}); random road vs the passive car, " + "; ".join(parts))
    if row:
        pf = row["bump_peak_force_N"] or [math.nan, math.nan]
        head += (f"; bump τ(t): requirements {'met' if row['bump_requirements_met'] else 'NOT met'}, peak |u| "
                 + "/".join(f"{x:.0f}" for x in pf) + " N"
                 + (", never at the limit" if row["bump_force_within_limit"] else ", AT THE LIMIT")
                 + f"; designed in {_fmt(row['design_time_s'], 1)} s.")
    return [head]


def _summary(data, runs, labels, paper) -> list[str]:
    out = _shipped_line(data, runs, labels)
    for table, delay, pt in (("Table 2", "zero", PAPER_TABLE2), ("Table 3", "sine", PAPER_TABLE3)):
        ref = runs[(UNC, "random", delay)].ride or {}
        parts = []
        for lab in labels[1:]:
            r = runs[(lab, "random", delay)].ride or {}
            pz, pp = _pct(r.get("rms_d2zc"), ref.get("rms_d2zc")), _pct(r.get("rms_d2phi"), ref.get("rms_d2phi"))
            paper_s = ""
            if lab in pt:
                paper_s = f"; paper ↓{pt[lab][2]:.2f} % / ↓{pt[lab][3]:.2f} %"
            parts.append(f"{lab}: z̈c {_arrow(pz).strip() or '–'}, φ̈ {_arrow(pp).strip() or '–'}{paper_s}")
        out.append(f"Random road, {_DELAY_SHORT[delay]} ({table} form): " + ("; ".join(parts) if parts else "no controllers")
                   + ".")
    for delay in DELAYS:
        ref = runs[(UNC, "bump", delay)].ride or {}
        worse = []
        for lab in labels[1:]:
            r = runs[(lab, "bump", delay)].ride or {}
            p = _pct(r.get("rms_d2zc"), ref.get("rms_d2zc"))
            if p is not None and p > 0:
                worse.append(f"Controller {lab} raises RMS z̈c on the bump ({_DELAY_SHORT[delay]}): "
                             f"{_fmt(r.get('rms_d2zc'))} against {_fmt(ref.get('rms_d2zc'))} m/s² uncontrolled"
                             f"{_arrow(p)}.")
        out.extend(worse)
    bad = [q for q in data["requirements"] if not q["constraints_met"]]
    if bad:
        out.append("Constraints (2)-(4) violated in: " + ", ".join(f"{_name(q['controller'])} {q['road']} "
                                                                  f"{_DELAY_SHORT[q['delay']]}" for q in bad) + ".")
    else:
        out.append("Constraints (2)-(4) — travel < 0.1 m, tyre-load ratio < 1, |u| ≤ 1500 N — hold in every run.")
    g = arts_gamma(data, "I")
    if g is not None:
        out.append(f"Controller I certified γ = {_fmt(g)} here against the paper's γmin = {data['paper']['gamma_min_I']}.")
    for r in data.get("beyond_paper") or []:
        missed = [what for what, ok in (("γ below the paper's", r["gamma_below_paper"] is not False),
                                        ("−50 % on both accelerations", r["random_reductions_met"]),
                                        ("the bump requirements", r["bump_requirements_met"]),
                                        ("force below the limit", r["bump_force_within_limit"]),
                                        (f"≤ {TARGET_DESIGN_S:g} s design time", r["design_time_met"])) if not ok]
        out.append(f"{_name(r['label'])}: certified γ = {_fmt(r['gamma'])}; random road τ(t): z̈c "
                   f"{_arrow(r['random_d2zc_change_pct']).strip() or '–'}, φ̈ {_arrow(r['random_d2phi_change_pct']).strip() or '–'}; "
                   + ("every target met." if not missed else "misses " + ", ".join(missed) + "."))
    out.extend(_paper_findings(data, runs)[:1])
    return out


def _paper_findings(data, runs) -> list[str]:
    evs = [e for e in data["paper_gains"]["evaluations"] if e["sign"] == 1]
    lines = []
    def verdict(e):
        td = e["delay"]
        s0 = "stable at τ = 0" if e["stable_tau0_nominal"] else "unstable at τ = 0"
        if td is None:
            sd = "delay range not evaluable"
        elif td["worst_norm"] is not None:
            sd = f"stable over 5–10 ms with worst ‖Tz1w‖∞ = {td['worst_norm']:.4g} (uncontrolled {td['uncontrolled_norm']:.4g})"
        else:
            sd = f"unstable at {td['points'] - td['stable_points']} of {td['points']} delay/mass points"
        return f"{s0} (max Re λ = {e['spectral_abscissa_tau0_nominal']:.3g} 1/s), {sd}"
    a = [e for e in evs if e["ordering"] == "A"]
    if a:
        lines.append("Printed gains, assumed state order A, as printed: " +
                     "; ".join(f"{e['gain']} {verdict(e)}" for e in a) + ".")
    b = [e for e in evs if e["ordering"] == "B"]
    if b:
        lines.append("Alternative order B, as printed: " + "; ".join(f"{e['gain']} {verdict(e)}" for e in b) + ".")
    return lines


# ---------------------------------------------------------------------------------------------- one run
def write_run_report(run_dir: Path) -> Path:
    """Write ``<run_dir>/report.md``, a one-run summary of its ``metrics.json`` (linking ``response.png``
    when present).

    Raises
    ------
    ArtifactError
        ``metrics.json`` missing, unreadable or not a HIL metrics file.
    """
    run_dir = Path(run_dir)
    mpath = run_dir / METRICS_FILE
    try:
        m = json.loads(mpath.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ArtifactError(f"{mpath}: cannot read ({exc.strerror or exc})") from None
    except ValueError as exc:
        raise ArtifactError(f"{mpath}: not valid JSON ({exc})") from None
    if not isinstance(m, dict) or not str(m.get("format", "")).startswith("suspension-hil-metrics/"):
        raise ArtifactError(f"{mpath}: not a HIL metrics file (format {m.get('format') if isinstance(m, dict) else None!r})")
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
    rtxt = "bump (eq. 63)" if road == "bump" else f"ISO 8608 class {sc.get('road_class')} random road, seed {sc.get('seed')}"
    add(_md_table(["scenario", "value"], [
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
        fr = lambda k, nd=4: "/".join(_fmt(float(x), nd) for x in ride[k])
        add(_md_table(["quantity", "value"], [
            ["RMS z̈c [m/s²] (ISO 2631 Wk-weighted)", f"{_fmt(ride['rms_d2zc'])} ({_fmt(ride['wk_rms_d2zc'])})"],
            ["RMS φ̈ [rad/s²] (We-weighted)", f"{_fmt(ride['rms_d2phi'])} ({_fmt(ride['we_rms_d2phi'])})"],
            ["peak |z̈c| [m/s²], peak |φ̈| [rad/s²]", f"{_fmt(ride['peak_d2zc'], 3)}, {_fmt(ride['peak_d2phi'], 3)}"],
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
                  f"{fw.get('crc_errors')} / {fw.get('counter_jumps')} / {fw.get('timeouts')} / {fw.get('out_of_range')}"]]
    add(_md_table(["item", "value"], rows))
    add("")
    add("## Files")
    add("")
    for name in ("signals.csv", "can.asc", "metrics.json"):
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
    atomic_write_text(out, "\n".join(L))
    log.info("wrote %s", out)
    return out
