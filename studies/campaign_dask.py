"""The Monte-Carlo HIL campaign on Dask: seeds x road classes x speeds x masses x delay schedules x fault plans,
each case one compiled-engine lockstep run (:func:`hil.fastlock.run_compiled`: the C plant, the generated C
firmware, the same CAN frames), its requirements checked as the fault campaign checks them
(:func:`studies.campaign.evaluate`).

A specification (TOML, :func:`load_campaign_spec`)::

    [campaign]
    config = "pang2019.toml"   # a packaged configuration, or a path relative to this file
    gain = "shipped"           # the configuration's shipped Controller I (ride), designed once into
                               # <out>/build/; or a gain.json path (e.g. one a sweep wrote: <sweep out>/gains/...);
                               # or a speed schedule's schedule.json (suspension synth --speeds)
    duration_s = 20.0          # simulated time per run
    passive = true             # also run the passive car on each road (RMS ratios against it)

    [axes]                     # the campaign is the product of the axes
    seeds = 10                 # 1..10, or a list [1, 7, 12]; the road's, the random delay's and the faults' seed
    road_classes = ["B", "C"]  # ISO 8608 classes A-H
    speeds_kmh = [45.0]        # default: the configuration's speed
    mass_factors = [1.0]       # actual body mass / nominal
    delays = ["sine"]          # sine | zero | constant:<ms> | random[:<lo>:<hi>] (hil.scenario.parse_delay)
    faults = ["none"]          # none | a fault spec (hil.faults.parse_faults) | a fault-campaign case (loss-10, ...)

Each task's row (:data:`CAMPAIGN_COLUMNS`): the case's axes, RMS heave / pitch acceleration (plain and ISO 2631
weighted) and their ratios to the passive car on the same road, speed and mass, the peak force, the peak
suspension-travel and tyre-load ratios (to their limits), the violation counts, each requirement check
(``pass`` / ``FAIL`` / ``n/a``: completed, force limit, fail-safe, recovery, E2E counters, design
requirements), ``ok`` and, for a case that failed, which checks and why.  The design check is *expected*
(``design_expected``) where the delay range and the mass lie inside what the gain is certified for and the
speed is the one it was designed at -- the configuration's for a gain, anywhere in the schedule's speed range for a
speed schedule that passed its check between the grid points (its firmware interpolates at each sample's
``VehicleSpeed``); elsewhere it is reported but does not fail the case.

Examples
--------
>>> spec = parse_campaign_spec({"campaign": {"duration_s": 2.0}, "axes": {"seeds": 2, "faults": ["none", "loss-1"]}},
...                            Path("."))
>>> spec.seeds, spec.faults, spec.duration_s
((1, 2), (('none', ''), ('loss-1', 'loss:0.01')), 2.0)
>>> parse_campaign_spec({"axes": {"seeds": 0}}, Path("."))
Traceback (most recent call last):
    ...
suspension_core.errors.ConfigError: axes.seeds = 0: expected a count >= 1 or a list of seeds >= 0
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import socket
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from studies.batch_spec import (
    MAX_TASKS,
    check_distinct,
    check_numbers,
    check_task_count,
    load_spec,
    load_variant,
    spec_tables,
)
from studies.dask_batch import BatchReport, BatchTask, ResultStore, one_blas_thread, run_batch, task_digest
from suspension_core.config import ProjectConfig
from suspension_core.errors import ConfigError, SuspensionError
from suspension_core.schema import field as sfield

__all__ = ["CAMPAIGN_COLUMNS", "CHECKS", "CampaignOutcome", "CampaignRun", "CampaignSpec", "DISTRIBUTION_METRICS",
           "WORST_METRICS", "campaign_markdown", "campaign_tasks", "failure_counts", "load_campaign_spec",
           "parse_campaign_spec", "resolve_gain", "run_campaign_case", "run_mc_campaign", "write_mc_campaign",
           "controller_files"]

log = logging.getLogger(__name__)

#: the requirement checks of a controlled run (:func:`studies.campaign.evaluate`)
CHECKS = ("completed", "force_limit", "fail_safe", "recovery", "counted", "design")
#: the table's columns and their types, in order
CAMPAIGN_COLUMNS: tuple[tuple[str, str], ...] = (
    ("case", "str"), ("road_class", "str"), ("seed", "int"), ("speed_kmh", "float"), ("mass_factor", "float"),
    ("mass_kg", "float"), ("delay", "str"), ("faults", "str"), ("fault_spec", "str"), ("duration_s", "float"),
    ("design_expected", "bool"), ("steps", "int"),
    ("rms_d2zc", "float"), ("rms_d2phi", "float"), ("wk_rms_d2zc", "float"), ("we_rms_d2phi", "float"),
    ("passive_rms_d2zc", "float"), ("passive_rms_d2phi", "float"), ("ratio_d2zc", "float"), ("ratio_d2phi", "float"),
    ("peak_force_N", "float"), ("peak_deflection_ratio", "float"), ("peak_tyre_load_ratio", "float"),
    ("deflection_violations", "int"), ("tyre_load_violations", "int"), ("force_violations", "int"),
    *((f"check_{c}", "str") for c in CHECKS),
    ("ok", "bool"), ("failed_checks", "str"), ("why", "str"), ("behaviour", "str"),
    ("wall_s", "float"), ("worker", "str"), ("digest", "str"), ("reused", "bool"), ("error", "str"),
)
#: what a row's metrics are, for a run of the passive car
_PASSIVE_KEYS = ("rms_d2zc", "rms_d2phi")
_NONE = "none"


# ------------------------------------------------------------------------------------------ the specification
@dataclass(frozen=True)
class _CampaignTable:
    config: str = sfield(default="pang2019.toml", doc="packaged configuration or path")
    gain: str = sfield(default="shipped", doc="'shipped', a gain.json or a schedule.json path")
    duration_s: float = sfield(unit="s", gt=0, le=3600, default=20.0, doc="simulated time per run")
    passive: bool = sfield(default=True, doc="run the passive car too (the ratios)")


@dataclass(frozen=True)
class _AxesTable:
    seeds: int | tuple[int, ...] = sfield(default=1, doc="count (1..N) or list")
    road_classes: tuple[str, ...] = sfield(default=("B",))
    speeds_kmh: tuple[float, ...] = sfield(unit="km/h", default=())
    mass_factors: tuple[float, ...] = sfield(default=(1.0,))
    delays: tuple[str, ...] = sfield(default=("sine",))
    faults: tuple[str, ...] = sfield(default=(_NONE,))


@dataclass(frozen=True)
class CampaignSpec:
    """A campaign, as :func:`parse_campaign_spec` read it (every value checked).

    Attributes
    ----------
    config : ProjectConfig
    config_ref : str
        the configuration as the specification names it.
    gain : str
        ``"shipped"``, or the gain.json or schedule.json path (resolved against the specification's folder).
    duration_s : float
    passive : bool
    seeds, road_classes, speeds_kmh, mass_factors, delays :
        the axes (``speeds_kmh`` filled with the configuration's speed when not given).
    faults : tuple of (label, spec)
        ``("none", "")`` for no fault.
    """

    config: ProjectConfig
    config_ref: str
    gain: str
    duration_s: float
    passive: bool
    seeds: tuple[int, ...]
    road_classes: tuple[str, ...]
    speeds_kmh: tuple[float, ...]
    mass_factors: tuple[float, ...]
    delays: tuple[str, ...]
    faults: tuple[tuple[str, str], ...]

    @property
    def n_cases(self) -> int:
        """Controlled runs in the campaign (the product of the axes)."""
        return (len(self.seeds) * len(self.road_classes) * len(self.speeds_kmh) * len(self.mass_factors) *
                len(self.delays) * len(self.faults))


def _fault_windows_end(plan: Any) -> float:
    ends = [t + d for t, d in (*plan.bursts, *plan.silences, *plan.out_of_range)]
    ends += [t + d for t, d, _ in plan.babble] + list(plan.restarts)
    return max(ends, default=0.0)


def parse_campaign_spec(data: dict[str, Any], base: Path) -> CampaignSpec:
    """Check a parsed campaign TOML (see the module docstring); paths are relative to ``base``.

    Raises
    ------
    ConfigError
        one line naming the key (``axes.delays[1]``) and the offending value.
    """
    from hil.faults import parse_faults
    from hil.scenario import ROAD_CLASSES, parse_delay
    from studies.campaign import CASES

    c, a = spec_tables(data, "campaign", _CampaignTable, _AxesTable)
    cfg, ref = load_variant(c.config, base, "campaign.config")
    gain = c.gain
    if gain != "shipped":
        p = Path(gain) if Path(gain).is_absolute() else base / gain
        if not p.is_file():
            raise ConfigError(f"campaign.gain = {gain!r}: expected 'shipped', a gain.json or a schedule.json file "
                              f"(looked for {str(p)!r})")
        gain = str(p)
    if isinstance(a.seeds, int):
        if a.seeds < 1 or a.seeds > MAX_TASKS:
            raise ConfigError(f"axes.seeds = {a.seeds!r}: expected a count >= 1 or a list of seeds >= 0")
        seeds = tuple(range(1, a.seeds + 1))
    else:
        seeds = tuple(a.seeds)
        for i, s in enumerate(seeds):
            if s < 0:
                raise ConfigError(f"axes.seeds[{i}] = {s!r}: expected a seed >= 0")
        check_distinct("axes.seeds", seeds)
    classes = []
    for i, r in enumerate(a.road_classes):
        if r.upper() not in ROAD_CLASSES:
            raise ConfigError(f"axes.road_classes[{i}] = {r!r}: expected an ISO 8608 class A-H")
        classes.append(r.upper())
    check_distinct("axes.road_classes", classes)
    speeds = check_numbers("axes.speeds_kmh", a.speeds_kmh, 0.0, 300.0, "km/h") or (cfg.vehicle.speed_kmh,)
    check_distinct("axes.speeds_kmh", speeds)
    masses = check_numbers("axes.mass_factors", a.mass_factors, 0.0, 10.0, "(actual / nominal body mass)")
    check_distinct("axes.mass_factors", masses)
    delays = []
    for i, d in enumerate(a.delays):
        try:
            parse_delay(d)
        except ConfigError as exc:
            raise ConfigError(f"axes.delays[{i}] = {d!r}: {exc}") from None
        delays.append(d.strip().lower())
    check_distinct("axes.delays", delays)
    cases = {k.key: k.faults for k in CASES if k.faults}
    faults: list[tuple[str, str]] = []
    for i, name in enumerate(a.faults):
        key = f"axes.faults[{i}]"
        label = name.strip()
        spec = "" if label.lower() == _NONE else cases.get(label, label)
        if spec:
            try:
                plan = parse_faults(spec)
            except ConfigError as exc:
                raise ConfigError(f"{key} = {name!r}: {exc} (or one of: none, {', '.join(cases)})") from None
            end = _fault_windows_end(plan)
            if end >= c.duration_s:
                raise ConfigError(f"{key} = {name!r}: its last window ends at {end:g} s, expected before "
                                  f"campaign.duration_s = {c.duration_s:g} s")
        faults.append((_NONE if not spec else label, spec))
    check_distinct("axes.faults", faults)
    spec_ = CampaignSpec(config=cfg, config_ref=ref, gain=gain, duration_s=float(c.duration_s), passive=c.passive,
                         seeds=seeds, road_classes=tuple(classes), speeds_kmh=speeds, mass_factors=masses,
                         delays=tuple(delays), faults=tuple(faults))
    check_task_count(spec_.n_cases, "runs", " (split the campaign)")
    return spec_


def load_campaign_spec(path: str | Path) -> CampaignSpec:
    """:func:`parse_campaign_spec` of the TOML file at ``path`` (relative paths in it: from its folder;
    :func:`studies.batch_spec.load_spec`)."""
    return load_spec(path, parse_campaign_spec)


# ------------------------------------------------------------------------------------------ the tasks
@dataclass(frozen=True)
class CampaignRun:
    """One run of the campaign (a controlled case, or the passive car's reference run: ``controller_files`` empty).

    ``controller_files`` are the controller's files as ``(name, text)``, the one to run first: a ``gain.json``, or a
    ``schedule.json`` and its grid points' gains (names relative to it), so that a worker on another machine needs
    nothing but the task; ``controller_sha256`` hashes them (what the task's digest holds of them)."""

    config: ProjectConfig
    controller_files: tuple[tuple[str, str], ...]
    controller_sha256: str
    tau_range_ms: tuple[float, float]
    road_class: str
    seed: int
    speed_kmh: float
    mass_factor: float
    delay: str
    faults: str
    fault_spec: str
    duration_s: float
    design_expected: bool

    @property
    def controlled(self) -> bool:
        return bool(self.controller_files)

    @property
    def case(self) -> str:
        """A readable name of the case, e.g. ``B-s3-45kmh-m1-sine-none``."""
        who = "" if self.controlled else "passive-"
        tail = f"-{self.delay}-{self.faults}" if self.controlled else ""
        return f"{who}{self.road_class}-s{self.seed}-{self.speed_kmh:g}kmh-m{self.mass_factor:g}{tail}"

    def describe(self) -> dict[str, Any]:
        """Every input of the run as JSON values (what the digest hashes; the controller by its SHA-256)."""
        d = asdict(self)
        d.pop("controller_files")
        d["config"] = asdict(self.config)
        d["engine"] = "compiled"
        return d


def _delay_range_ms(delay: str) -> tuple[float, float]:
    from hil.scenario import parse_delay

    s = parse_delay(delay)
    if s.kind == "sine":
        return 1e3 * (s.mean - s.amplitude), 1e3 * (s.mean + s.amplitude)
    if s.kind == "random":
        return 1e3 * s.lo, 1e3 * s.hi
    return 1e3 * s.tau(0.0), 1e3 * s.tau(0.0)


@dataclass(frozen=True)
class _Certified:
    """What a controller is certified for: delays (ms), masses (kg), speeds (km/h; ``exact``: only that one)."""

    tau_ms: tuple[float, float]
    masses_kg: tuple[float, float]
    speeds_kmh: tuple[float, float]
    exact_speed: bool


def controller_files(path: Path, cfg: ProjectConfig) -> tuple[tuple[tuple[str, str], ...], _Certified, str]:
    """The controller of a campaign: its files (``(name, text)``, the entry first), what it is certified for and
    its kind (``"gain"`` or ``"schedule"``).

    A schedule travels with its fixed-point table, ``schedule_fixedpoint.json`` (the export beside it, or derived
    here once under ``cfg``: :meth:`codegen.export_schedule.LoadedScheduledDesign.design_file`), so that each run
    loads the table (checked against the schedule, the DBC and ``cfg``) instead of deriving it and its proofs
    again (seconds per run)."""
    from codegen.export_schedule import load_scheduled_design
    from synthesis.artifact import read_gain
    from synthesis.schedule import is_schedule_file, read_schedule

    if not is_schedule_file(path):
        art = read_gain(path)
        return ((("gain.json", path.read_text(encoding="utf-8")),),
                _Certified((1e3 * art.tau_certified_s[0], 1e3 * art.tau_certified_s[1]),
                           (float(art.masses_kg[0]), float(art.masses_kg[1])),
                           (math.nan, math.nan), True), "gain")
    s = read_schedule(path)
    files = [("schedule.json", path.read_text(encoding="utf-8"))]
    files += [(p.gain_file, (path.parent / p.gain_file).read_text(encoding="utf-8")) for p in s.points]
    with tempfile.TemporaryDirectory(prefix="suspension-campaign-") as tmp:
        table = load_scheduled_design(path, cfg).design_file(tmp)
        files.append((table.name, table.read_text(encoding="utf-8")))
    tau = (max(1e3 * p.gain.tau_certified_s[0] for p in s.points),
           min(1e3 * p.gain.tau_certified_s[1] for p in s.points))
    mass = (max(p.gain.masses_kg[0] for p in s.points), min(p.gain.masses_kg[1] for p in s.points))
    # between the grid points the interpolated controller is certified only when the schedule's check passed
    v = tuple(s.speed_range_kmh) if s.check.get("passed") is True else (math.nan, math.nan)
    return tuple(files), _Certified(tau, mass, (float(v[0]), float(v[1])), False), "schedule"


def campaign_tasks(spec: CampaignSpec, gain: Path) -> list[CampaignRun]:
    """The runs of the campaign, controlled cases first (in the axes' order), then the passive references.
    ``gain`` is a gain.json or a speed schedule's schedule.json (:func:`controller_files`)."""
    files, cert, _kind = controller_files(gain, spec.config)
    sha = hashlib.sha256("\0".join(f"{n}\0{x}" for n, x in files).encode()).hexdigest()
    lo, hi = cert.tau_ms
    mlo, mhi = cert.masses_kg
    cfg = spec.config
    runs: list[CampaignRun] = []
    passive: dict[tuple, CampaignRun] = {}
    for seed in spec.seeds:
        for rc in spec.road_classes:
            for v in spec.speeds_kmh:
                at_speed = (abs(v - cfg.vehicle.speed_kmh) < 1e-9 if cert.exact_speed else
                            cert.speeds_kmh[0] - 1e-9 <= v <= cert.speeds_kmh[1] + 1e-9)
                for mf in spec.mass_factors:
                    mass = mf * cfg.vehicle.ms
                    for delay in spec.delays:
                        dlo, dhi = _delay_range_ms(delay)
                        expected = (lo - 1e-9 <= dlo and dhi <= hi + 1e-9 and mlo - 1e-9 <= mass <= mhi + 1e-9
                                    and at_speed)
                        for label, fspec in spec.faults:
                            runs.append(CampaignRun(cfg, files, sha, (lo, hi), rc, seed, v, mf, delay, label, fspec,
                                                    spec.duration_s, expected))
                    if spec.passive:
                        passive[(seed, rc, v, mf)] = CampaignRun(cfg, (), "", (lo, hi), rc, seed, v, mf, "zero",
                                                                 _NONE, "", spec.duration_s, True)
    return runs + list(passive.values())


def _cell(ok: bool | None) -> str:
    return "n/a" if ok is None else ("pass" if ok else "FAIL")


def _firmware_design(path: Path, cfg: ProjectConfig, scheduled: bool) -> Any:
    """The fixed-point design the run's firmware ran (for the checks' timing: Ts, the fail-safe ramp)."""
    if scheduled:
        from codegen.export_schedule import load_scheduled_design

        return load_scheduled_design(path, cfg).design
    from codegen.export import load_design

    return load_design(path, cfg).design


def run_campaign_case(task: CampaignRun) -> dict[str, Any]:
    """Run one case in the compiled engine (in a temporary folder, on ``/dev/shm`` where it is writable, removed
    after) and return its row.

    A :class:`~suspension_core.errors.SuspensionError` (the run refused, a value a frame cannot carry) is the
    row's ``error``; anything else escapes (Dask retries the task)."""
    from hil.fastlock import run_compiled
    from hil.faults import parse_faults
    from hil.scenario import UNCONTROLLED, Scenario, parse_delay
    from studies.campaign import FaultCase, evaluate

    t0 = time.perf_counter()
    cfg = task.config
    mass = task.mass_factor * cfg.vehicle.ms
    row: dict[str, Any] = {"case": task.case, "road_class": task.road_class, "seed": task.seed,
                           "speed_kmh": task.speed_kmh, "mass_factor": task.mass_factor, "mass_kg": mass,
                           "delay": task.delay, "faults": task.faults, "fault_spec": task.fault_spec,
                           "duration_s": task.duration_s, "design_expected": task.design_expected,
                           "worker": f"{socket.gethostname()}:{os.getpid()}", "error": ""}
    # the run's folder (signals.csv, about 10 MB for 20 s) is only read back here: in memory where there is a tmpfs
    shm = "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK | os.X_OK) else None
    with one_blas_thread(), tempfile.TemporaryDirectory(prefix="suspension-campaign-", dir=shm) as tmp:
        try:
            controller: str | Path = UNCONTROLLED
            for i, (fname, text) in enumerate(task.controller_files):
                p = Path(tmp) / "controller" / fname
                p.parent.mkdir(parents=True, exist_ok=True)
                p.write_text(text, encoding="utf-8")
                controller = p if i == 0 else controller
            sc = Scenario(controller=controller, road="random", road_class=task.road_class, seed=task.seed,
                          speed=task.speed_kmh / 3.6, mass=mass, delay=parse_delay(task.delay, seed=task.seed),
                          duration=task.duration_s, label="I")
            plan = parse_faults(task.fault_spec, seed=task.seed) if task.fault_spec else None
            res = run_compiled(sc, config=cfg, runs_dir=Path(tmp) / "runs", faults=plan, can_log="none")
            r = res.metrics["ride"] or {}
            row.update(steps=res.steps, rms_d2zc=r.get("rms_d2zc"), rms_d2phi=r.get("rms_d2phi"),
                       wk_rms_d2zc=r.get("wk_rms_d2zc"), we_rms_d2phi=r.get("we_rms_d2phi"),
                       peak_force_N=max(r.get("peak_force", (math.nan,))),
                       peak_deflection_ratio=max(r.get("peak_deflection_ratio", (math.nan,))),
                       peak_tyre_load_ratio=max(r.get("peak_tyre_load_ratio", (math.nan,))),
                       deflection_violations=int(sum(r.get("deflection_violations", (0,)))),
                       tyre_load_violations=int(sum(r.get("tyre_load_violations", (0,)))),
                       force_violations=int(sum(r.get("force_violations", (0,)))))
            if task.controlled:
                design = _firmware_design(Path(controller), cfg, sc.scheduled)
                fc = FaultCase(task.case, task.faults, task.fault_spec or None, task.delay, task.design_expected)
                cr = evaluate(res, fc, cfg, design)
                failed = [c for c in cr.checks if c.ok is False and (c.name != "design" or task.design_expected)]
                row.update({f"check_{c.name}": _cell(c.ok) for c in cr.checks})
                row.update(ok=cr.ok, failed_checks="; ".join(c.name for c in failed),
                           why="; ".join(f"{c.name}: {c.detail}" for c in failed), behaviour=cr.behaviour)
            else:
                row.update(ok=not res.partial, behaviour="passive car (no force)")
        except SuspensionError as exc:
            row.update(ok=False, error=f"{type(exc).__name__}: {' '.join(str(exc).split())}")
    row["wall_s"] = time.perf_counter() - t0
    return row


# ------------------------------------------------------------------------------------------ the campaign
def resolve_gain(spec: CampaignSpec, out_dir: str | Path,
                 on_progress: Callable[[int, int, str], None] | None = None) -> Path:
    """The controller the campaign runs: the specification's gain.json or schedule.json (checked against its
    configuration and the DBC, a schedule's grid gains too), or, for ``"shipped"``, the configuration's Controller I
    ride design (:func:`synthesis.pipeline.synthesize` into ``<out_dir>/build/``, reused when it is there already)."""
    from can_bus.fingerprint import dbc_record
    from synthesis.artifact import check_gain_matches, read_gain
    from synthesis.pipeline import synthesize
    from synthesis.schedule import is_schedule_file

    dbc = dbc_record()
    if spec.gain != "shipped":
        p = Path(spec.gain)
        if is_schedule_file(p):
            from codegen.export_schedule import load_scheduled_design

            load_scheduled_design(p, spec.config, config_label=spec.config_ref)
        else:
            check_gain_matches(read_gain(p), p, spec_hash=spec.config.spec_hash(), config=spec.config_ref, dbc=dbc)
        return p
    _art, path, _reused = synthesize(spec.config, "I", Path(out_dir) / "build", method="ride", dbc=dbc,
                                     on_progress=on_progress)
    return path


@dataclass(frozen=True)
class CampaignOutcome:
    """The campaign's table and how it ran."""

    rows: tuple[dict[str, Any], ...]
    batch: BatchReport
    gain: Path

    @property
    def failures(self) -> tuple[dict[str, Any], ...]:
        return tuple(r for r in self.rows if r.get("error") or not r.get("ok"))


def run_mc_campaign(spec: CampaignSpec, gain: str | Path, out_dir: str | Path, *, scheduler: str | None = None,
                    n_workers: int | None = None, retries: int = 2, force: bool = False,
                    on_progress: Callable[[int, int, str], None] | None = None) -> CampaignOutcome:
    """Run the campaign on Dask (memoised in ``<out_dir>/results/``) and return its table, the controlled cases
    in the axes' order, each with the ratios to its passive run.

    Parameters
    ----------
    spec : CampaignSpec
    gain : path
        the gain.json (:func:`resolve_gain`).
    out_dir : path
        where ``results/<digest>.json`` go.
    scheduler : str, optional
        a scheduler's address; default an embedded :class:`distributed.LocalCluster` of ``n_workers``.
    retries, force, on_progress :
        as :func:`studies.dask_batch.run_batch`.
    """
    runs = campaign_tasks(spec, Path(gain))
    tasks = [BatchTask(task_digest("campaign-run", r.describe()), r.case, run_campaign_case, r) for r in runs]
    store = ResultStore(Path(out_dir) / "results")
    rep = run_batch(tasks, store, scheduler=scheduler, n_workers=n_workers, retries=retries, force=force,
                    on_progress=on_progress)
    passive = {(r.seed, r.road_class, r.speed_kmh, r.mass_factor): rep.rows[t.digest]
               for r, t in zip(runs, tasks) if not r.controlled}
    rows = []
    for r, t in zip(runs, tasks):
        if not r.controlled:
            continue
        row = dict(rep.rows[t.digest])
        ref = passive.get((r.seed, r.road_class, r.speed_kmh, r.mass_factor))
        for k in _PASSIVE_KEYS:
            base = ref.get(k) if ref is not None and not ref.get("error") else None
            row[f"passive_{k}"] = base
            mine = row.get(k)
            row[f"ratio_{k[4:]}"] = mine / base if base and mine is not None else None
        rows.append(row)
    return CampaignOutcome(tuple(rows), rep, Path(gain))


#: the metrics whose distributions and worst cases the plots show: (column, label)
DISTRIBUTION_METRICS = (("ratio_d2zc", "RMS heave accel. / passive"), ("ratio_d2phi", "RMS pitch accel. / passive"),
                        ("rms_d2zc", "RMS heave accel. [m/s²]"), ("peak_force_N", "peak force [N]"),
                        ("peak_deflection_ratio", "peak travel / zmax"),
                        ("peak_tyre_load_ratio", "peak tyre load / static"))
WORST_METRICS = (("ratio_d2zc", "RMS heave accel. / passive"), ("peak_deflection_ratio", "peak travel / zmax"),
                 ("peak_tyre_load_ratio", "peak tyre load / static"))


def campaign_markdown(outcome: CampaignOutcome, spec: CampaignSpec, files: dict[str, Path] | None = None) -> str:
    """The summary: what ran, the metrics' spread, the worst cases and the failures (which case, why)."""
    from studies.batch_outputs import column_stats
    from studies.markdown import fmt, md_table

    rows, b = outcome.rows, outcome.batch
    n_ok = sum(1 for r in rows if r.get("ok") and not r.get("error"))
    lines = [
        f"# Campaign: {spec.config.name}, {len(rows)} compiled HIL runs of {spec.duration_s:g} s", "",
        f"Configuration `{spec.config_ref}`, gain `{outcome.gain.name}` "
        f"({outcome.gain.parent.name}); axes: seeds {len(spec.seeds)}, road classes {', '.join(spec.road_classes)}, "
        f"speeds {', '.join(f'{v:g}' for v in spec.speeds_kmh)} km/h, mass factors "
        f"{', '.join(f'{m:g}' for m in spec.mass_factors)}, delays {', '.join(spec.delays)}, faults "
        f"{', '.join(label for label, _ in spec.faults)}; passive reference runs: {'yes' if spec.passive else 'no'}.",
        "",
        f"Tasks: {b.ran + b.reused} ({b.ran} run now on {b.workers} worker(s), {b.reused} reused from results/), "
        f"{b.wall_s:.1f} s wall" + (f", {b.ran / b.wall_s:.2f} tasks/s" if b.ran and b.wall_s > 0 else "") + ".",
        f"Cases that met every applicable requirement: **{n_ok} of {len(rows)}**.", "",
        "| metric | runs | min | median | p95 | max |", "|---|---:|---:|---:|---:|---:|"]
    for k, lab in DISTRIBUTION_METRICS:
        st = column_stats(rows, k)
        if st:
            lines.append(f"| {lab} | {st['n']} | {fmt(st['min'])} | {fmt(st['median'])} | {fmt(st['p95'])} | "
                         f"{fmt(st['max'])} |")
    lines += ["", "Worst cases (largest RMS heave ratio to the passive car, else RMS heave):", ""]
    key = "ratio_d2zc" if column_stats(rows, "ratio_d2zc") else "rms_d2zc"
    worst = sorted((r for r in rows if isinstance(r.get(key), (int, float))), key=lambda r: -float(r[key]))[:10]
    lines.append(md_table(["case", key, "pitch ratio", "peak force N", "travel ratio", "tyre ratio", "ok"],
                          [[str(r["case"]), fmt(r.get(key)), fmt(r.get("ratio_d2phi")), fmt(r.get("peak_force_N"), 0),
                            fmt(r.get("peak_deflection_ratio"), 3), fmt(r.get("peak_tyre_load_ratio"), 3),
                            "yes" if r.get("ok") else "**NO**"] for r in worst], right=(1, 2, 3, 4, 5)))
    fails = outcome.failures
    lines += ["", f"Failures: {len(fails)}" + (":" if fails else "."), ""]
    if fails:
        lines.append(md_table(["case", "failed", "why"],
                              [[str(r["case"]), str(r.get("error") and "error" or r.get("failed_checks") or "?"),
                                str(r.get("error") or r.get("why") or "")[:300].replace("|", "/")]
                               for r in fails[:50]]))
        if len(fails) > 50:
            lines.append(f"\n... and {len(fails) - 50} more (the table's `ok`, `failed_checks`, `why`, `error`).")
    not_expected = [r for r in rows if r.get("check_design") == "FAIL" and not r.get("design_expected")]
    if not_expected:
        lines += ["", f"{len(not_expected)} run(s) missed the design requirements outside the certified delay, mass "
                  "or speed (reported, not failures)."]
    if files:
        lines += ["", "Files: " + ", ".join(f"`{p.name}`" for p in files.values()) + "."]
    lines.append("")
    return "\n".join(lines)


def failure_counts(rows: Any) -> dict[str, int]:
    """How many cases failed for each reason: each failed check, or the error's kind."""
    out: dict[str, int] = {}
    for r in rows:
        if r.get("error"):
            reasons = [f"error: {str(r['error']).split(':', 1)[0]}"]
        elif not r.get("ok"):
            reasons = [x for x in str(r.get("failed_checks") or "?").split("; ") if x]
        else:
            continue
        for x in reasons:
            out[x] = out.get(x, 0) + 1
    return out


def write_mc_campaign(outcome: CampaignOutcome, spec: CampaignSpec, out_dir: str | Path) -> dict[str, Path]:
    """``campaign.parquet``, ``campaign.csv``, ``plots/distributions.png``, ``plots/worst.png``,
    ``plots/failures.png`` (when something failed) and ``summary.md`` in ``out_dir``."""
    from studies.batch_outputs import plot_distributions, plot_failures, plot_worst, write_table, write_text

    out = Path(out_dir)
    files = write_table(outcome.rows, CAMPAIGN_COLUMNS, out, "campaign")
    title = f"{spec.config.name}: {len(outcome.rows)} runs of {spec.duration_s:g} s"
    for name, p in (("distributions", plot_distributions(outcome.rows, DISTRIBUTION_METRICS,
                                                        out / "plots" / "distributions.png", title)),
                    ("worst", plot_worst(outcome.rows, WORST_METRICS, out / "plots" / "worst.png",
                                         f"{title}: worst cases (red: failed)")),
                    ("failures", plot_failures(failure_counts(outcome.rows), out / "plots" / "failures.png",
                                               f"{title}: failures by reason"))):
        if p is not None:
            files[name] = p
    stale = out / "plots" / "failures.png"
    if "failures" not in files and stale.exists():
        stale.unlink()
    files["summary"] = out / "summary.md"
    write_text(files["summary"], campaign_markdown(outcome, spec, files))
    return files
