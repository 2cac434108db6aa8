"""The design sweep on Dask: vehicle variants x speeds x delay bounds x mass ranges, each point one
:func:`synthesis.pipeline.synthesize` of a :func:`dataclasses.replace`-d configuration, certified.

A specification (TOML, :func:`load_sweep_spec`)::

    [sweep]
    controller = "I"            # I, II or III
    method = "default"          # default (ride for I, paper for II / III), ride, paper or rcc
    solver = "default"          # default (the method's), or a cvxpy solver name

    [axes]                      # the sweep is the product of the axes
    variants = ["pang2019.toml", "my_van.toml"]   # packaged configurations, or paths relative to this file
    speeds_kmh = [30, 45, 60, 90, 120]            # default: each variant's own speed
    delay_bounds_ms = [[5, 10]]                   # [tau_min, tau_max]; default: each variant's own
    mass_factors = [[0.9, 1.1]]                   # [ms_min, ms_max] / nominal body mass; default: its own

Each task designs into a temporary folder on its worker and returns its row (:data:`SWEEP_COLUMNS`): the
point's values, the certified gamma, the certificate (passed, worst norm, its delay and mass), the predicted
RMS ratios to the passive car where the method predicts them (``ride``), the wall time, and for a point
that could not be designed (infeasible, certificate refused, configuration refused) the reason in
``error``.  The gain itself travels back in the row and is written to ``<out>/gains/<digest>/gain.json``
(a campaign can run it: ``campaign.gain``).

Examples
--------
>>> spec = parse_sweep_spec({"axes": {"speeds_kmh": [30, 60]}}, Path("."))
>>> [(p.variant, p.speed_kmh) for p in sweep_points(spec)]
[('pang2019.toml', 30.0), ('pang2019.toml', 60.0)]
>>> parse_sweep_spec({"axes": {"delay_bounds_ms": [[10, 5]]}}, Path("."))
Traceback (most recent call last):
    ...
suspension_core.errors.ConfigError: axes.delay_bounds_ms[0] = [10, 5]: expected [tau_min, tau_max], tau_min <= tau_max
"""

from __future__ import annotations

import logging
import os
import socket
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from studies.batch_spec import (
    check_distinct,
    check_numbers,
    check_task_count,
    load_spec,
    load_variant,
    revalidate,
    spec_tables,
)
from studies.dask_batch import BatchReport, BatchTask, ResultStore, one_blas_thread, run_batch, task_digest
from suspension_core.config import ProjectConfig
from suspension_core.errors import ConfigError, SuspensionError
from suspension_core.schema import field as sfield

__all__ = ["SWEEP_COLUMNS", "SweepOutcome", "SweepPoint", "SweepSpec", "load_sweep_spec", "parse_sweep_spec",
           "run_sweep", "run_sweep_point", "sweep_markdown", "sweep_points", "write_sweep"]

log = logging.getLogger(__name__)

SWEEP_COLUMNS: tuple[tuple[str, str], ...] = (
    ("case", "str"), ("variant", "str"), ("config_name", "str"), ("controller", "str"), ("method", "str"),
    ("speed_kmh", "float"), ("tau_min_ms", "float"), ("tau_max_ms", "float"), ("ms_min_kg", "float"),
    ("ms_max_kg", "float"), ("gamma", "float"), ("certificate_passed", "bool"), ("certificate_worst", "float"),
    ("certificate_worst_tau_ms", "float"), ("certificate_worst_ms_kg", "float"), ("uncontrolled_norm", "float"),
    ("predicted_ratio_d2zc", "float"), ("predicted_ratio_d2phi", "float"), ("solver_status", "str"),
    ("gain_file", "str"), ("wall_s", "float"), ("worker", "str"), ("digest", "str"), ("reused", "bool"),
    ("error", "str"),
)


@dataclass(frozen=True)
class _SweepTable:
    controller: str = sfield(default="I", choices=("I", "II", "III"))
    method: str = sfield(default="default", choices=("default", "ride", "paper", "rcc"))
    solver: str = sfield(default="default")


@dataclass(frozen=True)
class _AxesTable:
    variants: tuple[str, ...] = sfield(default=("pang2019.toml",))
    speeds_kmh: tuple[float, ...] = sfield(unit="km/h", default=())
    delay_bounds_ms: tuple[tuple[float, ...], ...] = sfield(unit="ms", default=())
    mass_factors: tuple[tuple[float, ...], ...] = sfield(default=())


@dataclass(frozen=True)
class SweepSpec:
    """A sweep, as :func:`parse_sweep_spec` read it.  An empty axis means "each variant's own value"."""

    controller: str
    method: str
    solver: str | None
    variants: tuple[tuple[str, ProjectConfig], ...]
    speeds_kmh: tuple[float, ...]
    delay_bounds_ms: tuple[tuple[float, float], ...]
    mass_factors: tuple[tuple[float, float], ...]


def parse_sweep_spec(data: dict[str, Any], base: Path) -> SweepSpec:
    """Check a parsed sweep TOML (see the module docstring); paths are relative to ``base``.

    Raises
    ------
    ConfigError
        one line naming the key and the offending value (a point whose configuration is refused, e.g. a
        speed outside the configuration's bounds, is refused here too).
    """
    from synthesis.pipeline import DEFAULT_METHOD

    s, a = spec_tables(data, "sweep", _SweepTable, _AxesTable)
    method = DEFAULT_METHOD[s.controller] if s.method == "default" else s.method
    if method != "paper" and s.controller == "III":
        raise ConfigError(f"sweep.method = {s.method!r} with sweep.controller = 'III': expected 'paper' (the "
                          "delay-free controller)")
    if method == "ride" and s.controller != "I":
        raise ConfigError(f"sweep.method = 'ride' with sweep.controller = {s.controller!r}: expected controller 'I'")
    check_distinct("axes.variants", a.variants)
    variants = tuple((ref, load_variant(ref, base, f"axes.variants[{i}]")[0]) for i, ref in enumerate(a.variants))
    speeds = check_numbers("axes.speeds_kmh", a.speeds_kmh, 0.0, 300.0, "km/h")
    check_distinct("axes.speeds_kmh", speeds, empty_ok=True)
    delays = check_numbers("axes.delay_bounds_ms", a.delay_bounds_ms, 0.0, 1000.0, "ms", lo_open=False, size=2)
    for i, (lo, hi) in enumerate(delays):
        if lo > hi or hi <= 0:
            raise ConfigError(f"axes.delay_bounds_ms[{i}] = {list(a.delay_bounds_ms[i])!r}: expected [tau_min, "
                              "tau_max], tau_min <= tau_max")
    check_distinct("axes.delay_bounds_ms", delays, empty_ok=True)
    masses = check_numbers("axes.mass_factors", a.mass_factors, 0.0, 10.0, "(of the nominal body mass)", size=2)
    for i, (lo, hi) in enumerate(masses):
        if not lo <= 1.0 <= hi:
            raise ConfigError(f"axes.mass_factors[{i}] = {list(a.mass_factors[i])!r}: expected [lo, hi] with "
                              "lo <= 1 <= hi (the range must contain the nominal mass)")
    check_distinct("axes.mass_factors", masses, empty_ok=True)
    check_task_count(len(variants) * max(1, len(speeds)) * max(1, len(delays)) * max(1, len(masses)), "designs")
    return SweepSpec(controller=s.controller, method=method, solver=None if s.solver == "default" else s.solver,
                     variants=variants, speeds_kmh=speeds, delay_bounds_ms=delays, mass_factors=masses)


def load_sweep_spec(path: str | Path) -> SweepSpec:
    """:func:`parse_sweep_spec` of the TOML file at ``path`` (:func:`studies.batch_spec.load_spec`)."""
    return load_spec(path, parse_sweep_spec)


@dataclass(frozen=True)
class SweepPoint:
    """One design of the sweep: ``config`` is the variant's configuration with the point's values."""

    variant: str
    config: ProjectConfig
    controller: str
    method: str
    solver: str | None
    dbc: dict[str, Any]
    #: the variant's own speed (km/h): a ``ride`` point above it keeps the bump rows at it, as the speed schedule
    #: does (:func:`synthesis.schedule_design.ride_options_at`)
    nominal_speed_kmh: float | None = None

    @property
    def speed_kmh(self) -> float:
        return float(self.config.vehicle.speed_kmh)

    @property
    def case(self) -> str:
        d, v = self.config.design, self.config.vehicle
        return (f"{self.config.name}-{v.speed_kmh:g}kmh-tau{d.tau_min_ms:g}-{d.tau_max_ms:g}ms-"
                f"m{d.ms_min / v.ms:.3g}-{d.ms_max / v.ms:.3g}")

    def describe(self) -> dict[str, Any]:
        """What the digest hashes: the whole configuration, the design settings and the DBC record."""
        return {"config": asdict(self.config), "controller": self.controller, "method": self.method,
                "solver": self.solver, "dbc": self.dbc, "nominal_speed_kmh": self.nominal_speed_kmh}


def _dbc_record(cfg: ProjectConfig) -> dict[str, Any]:
    """The DBC record a gain of ``cfg`` is made for (:func:`can_bus.fingerprint.dbc_record`)."""
    from can_bus.fingerprint import dbc_record

    return dbc_record()


def sweep_points(spec: SweepSpec) -> list[SweepPoint]:
    """The designs of the sweep in the axes' order (variant, speed, delay bounds, mass range).

    Raises
    ------
    ConfigError
        a point's configuration is refused by the configuration's own checks (one line naming the point).
    """
    out = []
    for ref, cfg in spec.variants:
        dbc = _dbc_record(cfg)
        for v in spec.speeds_kmh or (cfg.vehicle.speed_kmh,):
            for lo, hi in spec.delay_bounds_ms or ((cfg.design.tau_min_ms, cfg.design.tau_max_ms),):
                for mlo, mhi in spec.mass_factors or ((cfg.design.ms_min / cfg.vehicle.ms,
                                                       cfg.design.ms_max / cfg.vehicle.ms),):
                    ms = cfg.vehicle.ms
                    # to the microgram: 1.1 x 690 kg is 759 kg, not 759.0000000000001 (another spec hash)
                    design = replace(cfg.design, tau_min_ms=lo, tau_max_ms=hi,
                                     ms_min=cfg.design.ms_min if spec.mass_factors == () else round(mlo * ms, 9),
                                     ms_max=cfg.design.ms_max if spec.mass_factors == () else round(mhi * ms, 9))
                    point = replace(cfg, vehicle=replace(cfg.vehicle, speed_kmh=v), design=design)
                    point = revalidate(point, f"sweep point {ref} at {v:g} km/h, tau [{lo:g}, {hi:g}] ms, "
                                              f"mass [{mlo:g}, {mhi:g}]")
                    out.append(SweepPoint(ref, point, spec.controller, spec.method, spec.solver, dbc,
                                          float(cfg.vehicle.speed_kmh)))
    return out


def run_sweep_point(point: SweepPoint) -> dict[str, Any]:
    """Design and certify one point in a temporary build folder and return its row (with ``gain_json``, the
    file's text, when it was designed).  A :class:`~suspension_core.errors.SuspensionError` (infeasible,
    certificate refused, solver failure) is the row's ``error``."""
    from synthesis.pipeline import synthesize

    t0 = time.perf_counter()
    cfg = point.config
    d = cfg.design
    row: dict[str, Any] = {"case": point.case, "variant": point.variant, "config_name": cfg.name,
                           "controller": point.controller, "method": point.method, "speed_kmh": point.speed_kmh,
                           "tau_min_ms": d.tau_min_ms, "tau_max_ms": d.tau_max_ms, "ms_min_kg": d.ms_min,
                           "ms_max_kg": d.ms_max, "worker": f"{socket.gethostname()}:{os.getpid()}", "error": ""}
    with one_blas_thread(), tempfile.TemporaryDirectory(prefix="suspension-sweep-") as tmp:
        try:
            from synthesis.schedule_design import ride_options_at

            nominal = point.nominal_speed_kmh if point.nominal_speed_kmh is not None else point.speed_kmh
            art, path, _ = synthesize(cfg, point.controller, Path(tmp), solver=point.solver, method=point.method,
                                      dbc=point.dbc,
                                      ride_options=ride_options_at(point.method, point.speed_kmh, nominal))
        except SuspensionError as exc:
            row["error"] = f"{type(exc).__name__}: {' '.join(str(exc).split())}"
        else:
            cert = art.certificate
            pred = (art.design_extra or {}).get("predicted_rms_ratio_mean") or {}
            row.update(gamma=art.gamma, certificate_passed=bool(cert.get("passed")),
                       certificate_worst=cert.get("worst_norm"),
                       certificate_worst_tau_ms=(1e3 * cert["worst_tau_s"] if cert.get("worst_tau_s") is not None
                                                 else None),
                       certificate_worst_ms_kg=cert.get("worst_ms_kg"), uncontrolled_norm=cert.get("uncontrolled_norm"),
                       predicted_ratio_d2zc=pred.get("d2zc"), predicted_ratio_d2phi=pred.get("d2phi"),
                       solver_status=str(art.solver.get("status", "")), gain_json=path.read_text(encoding="utf-8"))
    row["wall_s"] = time.perf_counter() - t0
    return row


@dataclass(frozen=True)
class SweepOutcome:
    """The sweep's table (one row per point, in the axes' order) and how it ran."""

    rows: tuple[dict[str, Any], ...]
    batch: BatchReport

    @property
    def failures(self) -> tuple[dict[str, Any], ...]:
        return tuple(r for r in self.rows if r.get("error") or not r.get("certificate_passed"))


def run_sweep(spec: SweepSpec, out_dir: str | Path, *, scheduler: str | None = None, n_workers: int | None = None,
              retries: int = 2, force: bool = False,
              on_progress: Callable[[int, int, str], None] | None = None) -> SweepOutcome:
    """Run the sweep on Dask, memoised in ``<out_dir>/results/``; each designed gain is written to
    ``<out_dir>/gains/<digest>/gain.json`` (the row's ``gain_file``, relative to ``out_dir``).

    Parameters are those of :func:`studies.campaign_dask.run_mc_campaign`.
    """
    out = Path(out_dir)
    points = sweep_points(spec)
    tasks = [BatchTask(task_digest("sweep-design", p.describe()), p.case, run_sweep_point, p) for p in points]
    rep = run_batch(tasks, ResultStore(out / "results"), scheduler=scheduler, n_workers=n_workers, retries=retries,
                    force=force, on_progress=on_progress)
    rows = []
    for t in tasks:
        row = dict(rep.rows[t.digest])
        text = row.pop("gain_json", None)
        if text:
            from studies.batch_outputs import write_text

            rel = Path("gains") / t.digest / "gain.json"
            p = out / rel
            if not p.is_file() or p.read_text(encoding="utf-8") != text:
                write_text(p, text)
            row["gain_file"] = str(rel)
        rows.append(row)
    return SweepOutcome(tuple(rows), rep)


def _series(rows: Any) -> dict[str, list[dict[str, Any]]]:
    out: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        name = (f"{r['config_name']} tau [{r['tau_min_ms']:g}, {r['tau_max_ms']:g}] ms, "
                f"m [{r['ms_min_kg']:.0f}, {r['ms_max_kg']:.0f}] kg")
        out.setdefault(name, []).append({**r, "x": r["speed_kmh"]})
    return out


def sweep_markdown(outcome: SweepOutcome, spec: SweepSpec, files: dict[str, Path] | None = None) -> str:
    """The summary: what ran, each point's gamma and certificate, and the failures with their reasons."""
    from studies.markdown import fmt, md_table

    rows, b = outcome.rows, outcome.batch
    designed = [r for r in rows if not r.get("error")]
    n_ok = sum(1 for r in designed if r.get("certificate_passed"))
    lines = [f"# Sweep: {len(rows)} designs of Controller {spec.controller} ({spec.method})", "",
             f"Variants {', '.join(ref for ref, _ in spec.variants)}; speeds "
             f"{', '.join(f'{v:g}' for v in spec.speeds_kmh) or 'each variant’s own'} km/h; delay bounds "
             f"{', '.join(f'[{a:g}, {c:g}]' for a, c in spec.delay_bounds_ms) or 'each variant’s own'} ms; mass "
             f"ranges {', '.join(f'[{a:g}, {c:g}]' for a, c in spec.mass_factors) or 'each variant’s own'} x nominal.",
             "",
             f"Tasks: {b.ran + b.reused} ({b.ran} designed now on {b.workers} worker(s), {b.reused} reused from "
             f"results/), {b.wall_s:.1f} s wall. Designed and certified: **{n_ok} "
             f"of {len(rows)}**.", ""]
    lines.append(md_table(
        ["case", "gamma", "cert. worst", "passed", "pred. heave", "pred. pitch", "time s", "gain"],
        [[str(r["case"]), fmt(r.get("gamma")), fmt(r.get("certificate_worst")),
          "–" if r.get("error") else ("yes" if r.get("certificate_passed") else "**NO**"),
          fmt(r.get("predicted_ratio_d2zc"), 3), fmt(r.get("predicted_ratio_d2phi"), 3), fmt(r.get("wall_s"), 1),
          f"`{r['gain_file']}`" if r.get("gain_file") else "–"] for r in rows], right=(1, 2, 4, 5, 6)))
    fails = outcome.failures
    lines += ["", f"Failures: {len(fails)}" + (":" if fails else "."), ""]
    if fails:
        lines.append(md_table(["case", "why"], [[str(r["case"]), str(r.get("error") or "certificate not passed")
                                                 .replace("|", "/")[:300]] for r in fails]))
    if files:
        lines += ["", "Files: " + ", ".join(f"`{p.name}`" for p in files.values()) + "."]
    lines.append("")
    return "\n".join(lines)


def write_sweep(outcome: SweepOutcome, spec: SweepSpec, out_dir: str | Path) -> dict[str, Path]:
    """``sweep.parquet``, ``sweep.csv``, ``plots/sweep.png`` (gamma, certificate, predicted ratios against
    speed), ``plots/failures.png`` (when a point failed) and ``summary.md`` in ``out_dir``."""
    from studies.batch_outputs import plot_failures, plot_lines, write_table, write_text

    out = Path(out_dir)
    files = write_table(outcome.rows, SWEEP_COLUMNS, out, "sweep")
    ok = [r for r in outcome.rows if not r.get("error")]
    p = plot_lines(_series(ok), (("gamma", "certified γ"), ("certificate_worst", "certificate: worst norm"),
                                 ("predicted_ratio_d2zc", "predicted RMS heave / passive"),
                                 ("predicted_ratio_d2phi", "predicted RMS pitch / passive")),
                   out / "plots" / "sweep.png", f"sweep: Controller {spec.controller} ({spec.method})", "speed [km/h]")
    if p is not None:
        files["plot"] = p
    counts: dict[str, int] = {}
    for r in outcome.failures:
        why = str(r.get("error") or "certificate not passed").split(":", 1)[0]
        counts[why] = counts.get(why, 0) + 1
    fp = plot_failures(counts, out / "plots" / "failures.png", "sweep: failures by reason")
    if fp is not None:
        files["failures"] = fp
    elif (out / "plots" / "failures.png").exists():
        (out / "plots" / "failures.png").unlink()
    files["summary"] = out / "summary.md"
    write_text(files["summary"], sweep_markdown(outcome, spec, files))
    return files
