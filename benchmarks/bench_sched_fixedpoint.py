"""Figures of the speed-scheduled fixed-point controller (issue 17, deliverable 2, firmware side).

    python benchmarks/bench_sched_fixedpoint.py [--quick]

The schedule is the tests' one: ``tests/data/gain_pang2019_I.json`` with K scaled by ``1 + 0.3 sin(k)`` at the
k-th of the grid speeds 20, 35, 50, 65, 80, 100, 130 km/h (preview delay L / v each), Ts = 1 ms, umax = 1500 N.
Rows (``benchmarks/results/sched_fixedpoint.json``):

* ``design``: the formats, the proven bounds, the time of :func:`codegen.schedule.design_scheduled`;
* ``eta_worst_road``: the worst-case sign sequence of RoadVelF = +-2^31 at constant speeds, reached / proven;
* ``float_constant_speed``: replica vs :class:`firmware_model.sched_replica.ScheduledFloatLaw` on 20 s of smooth
  random signals at physical levels (states to 30 % of their ranges, road velocity to 0.6 m/s) at constant
  speeds: max |u_fixed - u_float| next to the proven bound for those signal levels;
* ``ramp``: the same signals while accelerating 20 -> 120 km/h in 10 s (and braking 120 -> 20 km/h in 4 s): max
  |u_fixed - u_float|, the largest force step the speed change causes (the step at v[k] minus the step at
  v[k-1] from the same state and inputs) and, for scale, the largest step-to-step force change at all;
* ``common_quadratic_lyapunov``: the smallest ``max_p ||L Ad_p L^-1||_2`` found over upper-triangular ``L``
  (Nelder-Mead, 30 random starts) for the grid points' exact ZOH filters: >= 1 means no common quadratic
  Lyapunov function was found (arbitrary speed jumps not covered by a quadratic proof);
* ``clamp_stress``: the filter under speed sequences the state proof does not cover, RoadVelF = +-2^31 (about
  +-21 m/s, far outside physics): random raw speeds every step with random road signs, and switching 20 <-> 130
  km/h every 200 ms with the road sign flipping every 100 ms: the peak |eta_i| / ETA_BOUND_i and how many steps
  the clamp acted in;
* ``cortex_m4_instructions_per_step``: ``suspension_sched_step`` under qemu (``-Os``, coefficients interpolated
  every step) at a constant speed inside a segment, on a speed walk and above the grid (skipped without qemu);
* ``host_c_vectors``: steps through the host build vs the replica with speed walks / ramps / jumps (mismatches).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from can_bus.fingerprint import dbc_record  # noqa: E402
from codegen.sched_step import BatchScheduledStep, eta_bound_check  # noqa: E402
from codegen.schedule import design_scheduled, scheduled_output_error_bound  # noqa: E402
from firmware_model.sched_replica import ScheduledCCore, ScheduledFloatLaw, ScheduledReplica  # noqa: E402
from synthesis.artifact import read_gain, write_gain  # noqa: E402
from synthesis.schedule import GainSchedule, SchedulePoint, read_schedule, write_schedule  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "sched_fixedpoint.json"
SPEEDS = (20.0, 35.0, 50.0, 65.0, 80.0, 100.0, 130.0)
X_RANGE = np.array([0.1, 0.1, 1.0, 1.0, 0.03, 0.03, 2.0, 2.0])
L = 2.8


def make_schedule(folder: Path) -> GainSchedule:
    base = dataclasses.replace(read_gain(ROOT / "tests" / "data" / "gain_pang2019_I.json"), dbc=dbc_record())
    points = []
    for k, v in enumerate(SPEEDS):
        rel = f"v{v:g}/gain.json"
        write_gain(folder / rel, dataclasses.replace(base, K=base.K * (1.0 + 0.3 * np.sin(k)), name=f"v{v:g}"))
        points.append(SchedulePoint(v, L / (v / 3.6), read_gain(folder / rel), rel))
    sched = GainSchedule("pang2019_I-sched", "I", "ride", "0" * 64, L, (SPEEDS[0], SPEEDS[-1]), tuple(points),
                         check={}, dbc=dbc_record(), versions={})
    return read_schedule(write_schedule(folder / "schedule.json", sched))


def smooth(rng, n, scale, fc):
    a = np.exp(-2 * np.pi * fc * 1e-3)
    w = rng.standard_normal(n)
    y = np.zeros(n)
    for k in range(1, n):
        y[k] = a * y[k - 1] + (1 - a) * w[k]
    return y / np.abs(y).max() * scale


def signals(rng, n, design):
    sig = np.stack([smooth(rng, n, s * 0.3, 2.0) for s in X_RANGE] + [smooth(rng, n, 0.6, 20.0)], axis=1)
    return sig, np.round(sig / np.asarray(design.input_lsb)).astype(np.int64)


def run(design, sched, raw, speeds, speed_steps=False):
    rep, law = ScheduledReplica(design), ScheduledFloatLaw(sched, design)
    err = np.zeros(2)
    worst_speed_step = worst_step = 0.0
    prev = None
    for k in range(len(raw)):
        x = raw[k].tolist()
        if speed_steps and k:
            twin = ScheduledReplica(design)
            twin.load_state(rep.state)
            _, u_held = twin.step(x, speeds[k - 1])
        _, u = rep.step(x, speeds[k])
        err = np.maximum(err, np.abs(np.asarray(u) * design.force_lsb - law.step_raw(x, speeds[k])))
        if speed_steps and k:
            worst_speed_step = max(worst_speed_step, max(abs(a - b) for a, b in zip(u, u_held)) * design.force_lsb)
        if prev is not None:
            worst_step = max(worst_step, max(abs(a - b) for a, b in zip(u, prev)) * design.force_lsb)
        prev = u
    return err, worst_speed_step, worst_step


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="shorter runs (not for the recorded results)")
    args = p.parse_args()
    n = 4000 if args.quick else 20_000
    out: dict = {"machine": platform.platform(), "python": platform.python_version(), "quick": args.quick}
    with tempfile.TemporaryDirectory() as tmp:
        sched = make_schedule(Path(tmp))
        t0 = time.perf_counter()
        d = design_scheduled(sched, Ts=1e-3, umax=1500.0)
        out["design"] = {"seconds": round(time.perf_counter() - t0, 2), "grid_kmh": list(d.speeds_kmh),
                         "gain_shift": list(d.gain_shift), "filter_shift": list(d.filter_shift),
                         "gain_acc_of_2^63": [b / 2.0**63 for b in d.gain_acc_bound],
                         "filter_acc_of_2^63": [b / 2.0**63 for b in d.filter_acc_bound],
                         "eta_frac_bits": list(d.eta_frac_bits),
                         "eta_bound_of_2^31": [b / 2.0**31 for b in d.eta_bound],
                         "proof_cells": d.proof_cells, "proof_small_gain": d.proof_gain,
                         "weight_error_max": max(d.weight_error),
                         "error_bound_any_int32_N": scheduled_output_error_bound(d).tolist()}
        rows = []
        for v in (2000, 2750, 5000, 9000, 13000):
            reached = eta_bound_check(d, v)
            rows.append({"speed_raw": v, "reached_of_bound": [r / b for r, b in zip(reached, d.eta_bound)]})
        out["eta_worst_road"] = rows
        rng = np.random.default_rng(0)
        sig, raw = signals(rng, n, d)
        bound = scheduled_output_error_bound(d, x_abs_max=np.abs(sig[:, :8]).max(axis=0) + 1e-9,
                                             road_abs_max=float(np.abs(sig[:, 8]).max()) + 1e-9)
        rows = []
        for v in (2000, 2750, 4500, 10000, 13000):
            err, _, _ = run(d, sched, raw, [v] * n)
            rows.append({"speed_raw": v, "max_err_N": err.tolist(), "bound_N": bound.tolist()})
        out["float_constant_speed"] = rows
        rows = []
        for name, v0, v1, m in (("accelerate 20->120 km/h in 10 s", 2000, 12000, 10_000),
                                ("brake 120->20 km/h in 4 s", 12000, 2000, 4000)):
            m = min(m, n)
            speeds = np.round(np.linspace(v0, v1, m)).astype(int).tolist()
            err, ws, wa = run(d, sched, raw[:m], speeds, speed_steps=True)
            _, _, wa_held = run(d, sched, raw[:m], [speeds[0]] * m)
            rows.append({"run": name, "steps": m, "max_err_N": err.tolist(), "bound_frozen_speed_N": bound.tolist(),
                         "worst_force_step_from_speed_N": ws, "worst_force_step_N": wa,
                         "worst_force_step_speed_held_N": wa_held})
        out["ramp"] = rows
        import scipy.optimize

        def contraction(q):
            Lm = np.array([[np.exp(q[0]), q[1]], [0.0, np.exp(q[2])]])
            Li = np.linalg.inv(Lm)
            return max(np.linalg.norm(Lm @ A @ Li, 2) for A in d.Ad)

        lyap = np.random.default_rng(1)
        best = min(scipy.optimize.minimize(contraction, lyap.standard_normal(3) * 3, method="Nelder-Mead",
                                           options={"xatol": 1e-12, "fatol": 1e-14, "maxiter": 20000}).fun
                   for _ in range(30))
        out["common_quadratic_lyapunov"] = {"best_contraction": float(best),
                                            "largest_spectral_radius": float(max(np.abs(np.linalg.eigvals(A)).max()
                                                                                 for A in d.Ad))}
        rows = []
        step = BatchScheduledStep(d)
        runs, m = 200, (4000 if args.quick else 20_000)
        lo, hi = -(1 << 31), (1 << 31) - 1
        for name in ("random speed every step, random road signs",
                     "20 <-> 130 km/h every 200 ms, road sign every 100 ms"):
            eta = np.zeros((runs, 2), np.int64)
            peak, clamped = np.zeros(2), 0
            x = np.zeros((runs, 9), np.int64)
            for k in range(m):
                if name.startswith("random"):
                    v = rng.integers(0, 65536, runs)
                    x[:, 8] = np.where(rng.random(runs) < 0.5, lo, hi)
                else:
                    v = np.full(runs, d.speed_raw[0] if (k // 200) % 2 == 0 else d.speed_raw[-1])
                    x[:, 8] = hi if (k // 100) % 2 == 0 else lo
                _, _, eta = step(eta, x, v)
                at = np.abs(eta) >= np.asarray(d.eta_bound)
                clamped += int(at.any(axis=1).sum())
                peak = np.maximum(peak, np.abs(eta).max(axis=0))
            rows.append({"run": name, "runs": runs, "steps": m,
                         "peak_of_bound": (peak / np.asarray(d.eta_bound)).tolist(), "run_steps_at_the_clamp": clamped})
        out["clamp_stress"] = rows
        from firmware_model.qemu import missing_tools

        if not missing_tools():
            from firmware_model.qemu import build_image, image_instructions_per_step, write_sources

            image = build_image(write_sources(d, Path(tmp) / "qemu" / "c"), Path(tmp) / "qemu" / "obj", d)
            xq = np.round(rng.uniform(-0.3, 0.3, (1200, 9)) * np.r_[X_RANGE, 2.0] / np.asarray(d.input_lsb))
            walk = np.clip(3000 + np.cumsum(rng.integers(-40, 41, 1200)), 0, 65535)
            out["cortex_m4_instructions_per_step"] = {
                name: image_instructions_per_step(image, xq.astype(np.int64), Path(tmp) / "qemu" / name, speeds=vq)
                for name, vq in (("27.5 km/h", np.full(1200, 2750)), ("speed walk", walk),
                                 ("200 km/h (above the grid)", np.full(1200, 20000)))}
        core = ScheduledCCore.build(d, Path(tmp) / "c")
        rep = ScheduledReplica(d)
        m = 20_000 if args.quick else 100_000
        x = np.round(rng.uniform(-1, 1, (m, 9)) * np.r_[X_RANGE, 2.0] / np.asarray(d.input_lsb)).astype(np.int64)
        v = np.clip(3000 + np.cumsum(rng.integers(-60, 61, m)), 0, 65535)
        v[::997] = rng.integers(0, 65536, len(v[::997]))
        bad = sum(core.step(a, int(s)) != rep.step(a, int(s)) or core.state != rep.state
                  for a, s in zip(x.tolist(), v.tolist()))
        out["host_c_vectors"] = {"steps": m, "mismatches": int(bad), "distinct_speeds": int(len(set(v.tolist())))}
    RESULTS.write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
