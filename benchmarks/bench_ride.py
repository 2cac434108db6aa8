"""The shipped design (``suspension synth --controller I``, method ``ride``): design time from a cold start and
its HIL figures over the delay range.

    python benchmarks/bench_ride.py [--repeat 3] [--hil-only GAIN_JSON] [--duration 20]

1. **Design time**: ``--repeat`` runs of ``suspension synth --controller I --force`` each in a fresh Python
   process (cold start: imports, the delay-free floor, tuning, certified descent, the independent
   certificate), into a temporary build folder; wall time of the whole command.
2. **HIL**: the last gain, lockstep, firmware replica over python-can's virtual bus, Python plant, ISO 8608
   class B at the configuration's speed (45 km/h), 20 s, seed 1, for tau = 0, constant 5 / 7.5 / 10 ms and the
   paper's tau(t); RMS d2zc and d2phi, plain and ISO 2631 Wk / We weighted, against the uncontrolled car in the
   same scenario; and the paper's bump with tau(t) (peak force, requirements (2)-(4)).

3. **Frontier** (``--frontier``): the design for several pitch weights and tuning caps (``RideOptions``), each
   point's certified gamma against its predicted and HIL (tau(t)) RMS heave and pitch ratios; written to
   benchmarks/results/ride_frontier.json and plotted to benchmarks/results/ride_frontier.png.

4. **Bounds** (``--bounds``): the constant-delay relaxation (:mod:`synthesis.bounds`: the best ride of gains
   whose exact constant-delay norms stay below the paper's 8.5394, which any time-varying-delay certificate
   implies) for several pitch weights, bump margins and starts, the same with no cap and with caps 8.8 / 9.2
   (where 50 % / 50 % becomes reachable), and the adversarial time-varying-delay lower bound
   (:mod:`synthesis.worstdelay`) of the shipped gain and of the best-balanced relaxed gain; written to
   benchmarks/results/ride_bounds.json.

Results: benchmarks/results/ride.json.  Wall-clock numbers: run on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

RESULTS = ROOT / "benchmarks" / "results" / "ride.json"
DELAYS = ("zero", "constant:5", "constant:7.5", "constant:10", "sine")


def _design(repeat: int, build: Path) -> list[dict]:
    rows = []
    for k in range(repeat):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "suspension.cli", "synth", "--controller", "I", "--force",
                        "--build-dir", str(build)], check=True, capture_output=True, text=True, cwd=ROOT)
        wall = time.perf_counter() - t0
        g = json.loads((build / "pang2019_I-ride" / "gain.json").read_text())
        rows.append(dict(run=k, command_wall_s=wall, design_wall_s=g["solver"]["wall_time_s"], gamma=g["gamma"],
                         certificate_worst=g["certificate"]["worst_norm"], passed=g["certificate"]["passed"],
                         tune_s=g["design_extra"]["tune_time_s"], descent_s=g["design_extra"]["descent_time_s"]))
        print(f"design run {k}: {wall:.1f} s command ({g['solver']['wall_time_s']:.1f} s design), "
              f"gamma {g['gamma']:.4f}, certificate worst {g['certificate']['worst_norm']:.4f}", flush=True)
    return rows


def _hil(gain: Path, duration: float, runs: Path) -> dict:
    from hil.runner import run_scenario
    from hil.scenario import UNCONTROLLED, Scenario, parse_delay
    from suspension_core.config import load_config

    cfg = load_config()
    keys = ("rms_d2zc", "rms_d2phi", "wk_rms_d2zc", "we_rms_d2phi")
    out = {}
    for delay in DELAYS:
        res = {}
        for who, ctrl in (("uncontrolled", UNCONTROLLED), ("ride", str(gain))):
            sc = Scenario(controller=ctrl, road="random", duration=duration, delay=parse_delay(delay), label=who)
            res[who] = run_scenario(sc, config=cfg, bus="virtual", runs_dir=runs).metrics["ride"]
        row = {k: res["ride"][k] for k in keys}
        row.update({f"uncontrolled_{k}": res["uncontrolled"][k] for k in keys})
        row.update({f"{k}_change_pct": 100 * (res["ride"][k] - res["uncontrolled"][k]) / res["uncontrolled"][k]
                    for k in keys})
        out[delay] = row
        print(f"random, delay {delay}: d2zc {row['rms_d2zc_change_pct']:+.1f} %, "
              f"d2phi {row['rms_d2phi_change_pct']:+.1f} % "
              f"(Wk {row['wk_rms_d2zc_change_pct']:+.1f} %, We {row['we_rms_d2phi_change_pct']:+.1f} %)", flush=True)
    sc = Scenario(controller=str(gain), road="bump", duration=3.0, delay=parse_delay("sine"), label="ride")
    m = run_scenario(sc, config=cfg, bus="virtual", runs_dir=runs).metrics["ride"]
    bump = {k: m.get(k) for k in ("peak_force", "peak_deflection_ratio", "peak_tyre_load_ratio", "force_violations",
                                  "deflection_violations", "tyre_load_violations")}
    umax = float(cfg.design.umax)
    bump["no_sample_at_limit"] = all(abs(x) < umax for x in m["peak_force"])
    print(f"bump tau(t): peak |u| {m['peak_force']} N, deflection ratio {m['peak_deflection_ratio']}, "
          f"tyre ratio {m['peak_tyre_load_ratio']}", flush=True)
    return dict(random=out, bump=bump)


def _frontier(duration: float, runs: Path) -> tuple[list, list[dict]]:
    from dataclasses import asdict

    from can_bus.fingerprint import dbc_record
    from hil.runner import run_scenario
    from hil.scenario import UNCONTROLLED, Scenario, parse_delay
    from suspension_core.config import load_config
    from synthesis.artifact import GainArtifact, package_versions, write_gain
    from synthesis.certificate import certify
    from synthesis.pipeline import certificate_summary
    from synthesis.ride import trace_frontier

    cfg = load_config()
    ref = run_scenario(Scenario(controller=UNCONTROLLED, road="random", duration=duration, delay=parse_delay("sine"),
                                label="uncontrolled"), config=cfg, bus="virtual", runs_dir=runs).metrics["ride"]
    pts, rows = trace_frontier(cfg.vehicle, cfg.design), []
    for i, pt in enumerate(pts):
        gpath = runs / f"frontier_{i}" / "gain.json"
        cert = certify(cfg.vehicle, cfg.design, pt.K, pt.gamma, controller="I", preview=True)
        d = pt.design
        art = GainArtifact(name=f"frontier_{i}", controller="I", label="frontier", spec_hash=cfg.spec_hash(), K=d.K,
                           state_names=tuple(d.state_names), state_units=tuple(d.state_units),
                           input_names=("uf [N]", "ur [N]"), gamma=d.gamma, preview=True,
                           tau_certified_s=tuple(d.delay_certified), masses_kg=tuple(d.masses), w_l2_bound=None,
                           solver=asdict(d.solve), lmi_margins=d.lmi_margins, certificate=certificate_summary(cert),
                           spec={"vehicle": asdict(cfg.vehicle), "design": asdict(cfg.design)},
                           versions=package_versions(), method="ride", design_extra=d.extra, dbc=dbc_record())
        write_gain(gpath, art)
        m = run_scenario(Scenario(controller=str(gpath), road="random", duration=duration, delay=parse_delay("sine"),
                                  label="frontier"), config=cfg, bus="virtual", runs_dir=runs).metrics["ride"]
        row = dict(w_phi=pt.w_phi, hinf_cap=pt.hinf_cap, gamma=pt.gamma, target_met=pt.gamma_target_met,
                   certificate_passed=cert.passed, predicted_rz=pt.predicted_rz, predicted_rp=pt.predicted_rp,
                   hil_rz=m["rms_d2zc"] / ref["rms_d2zc"], hil_rp=m["rms_d2phi"] / ref["rms_d2phi"],
                   design_wall_s=pt.design_time_s)
        rows.append(row)
        print(f"frontier w_phi {pt.w_phi}, cap {pt.hinf_cap}: gamma {pt.gamma:.4f}, predicted {pt.predicted_rz:.3f} / "
              f"{pt.predicted_rp:.3f}, HIL {row['hil_rz']:.3f} / {row['hil_rp']:.3f} ({pt.design_time_s:.1f} s)",
              flush=True)
    return pts, rows


def _bounds() -> dict:
    from dataclasses import asdict

    from suspension_core.config import load_config
    from synthesis.bounds import best_balanced, relaxed_frontier
    from synthesis.ride import design_ride

    cfg = load_config()
    p, spec = cfg.vehicle, cfg.design
    t0 = time.perf_counter()
    shipped = design_ride(p, spec)
    print(f"shipped design: gamma {shipped.gamma:.4f} ({time.perf_counter() - t0:.1f} s)", flush=True)
    starts = {"passive": None, "shipped": shipped.K}

    def row(q):
        d = asdict(q)
        d["K"] = q.K.tolist()
        print(f"relaxed cap {q.gamma_cap:g}, w_phi {q.w_phi:g}, bump {q.bump_margin:g}, {q.start}: constant-delay "
              f"norm {q.constant_norm:.4f} ({'met' if q.cap_met else 'NOT met'}), predicted {q.predicted_rz:.3f} / "
              f"{q.predicted_rp:.3f} ({q.time_s:.1f} s)", flush=True)
        return d

    groups = {}
    for name, cap, kw in (("paper_gamma", 8.5394, {}),
                          ("no_cap", math.inf, dict(w_phis=(1.5, 4.0), bump_margins=(0.85,), starts={"passive": None})),
                          ("cap_8.8", 8.8, dict(w_phis=(2.5, 4.0), bump_margins=(0.98,))),
                          ("cap_9.2", 9.2, dict(w_phis=(2.5, 4.0), bump_margins=(0.98,)))):
        kw.setdefault("starts", starts)
        pts = relaxed_frontier(p, spec, cap, **kw)
        b = best_balanced(pts)
        groups[name] = dict(gamma_cap=None if not math.isfinite(cap) else cap, points=[row(q) for q in pts],
                            best_balanced=None if b is None else dict(w_phi=b.w_phi, bump_margin=b.bump_margin,
                                                                      start=b.start, rz=b.predicted_rz,
                                                                      rp=b.predicted_rp, constant_norm=b.constant_norm))
    return dict(machine=platform.platform(), shipped_gamma=shipped.gamma, shipped_K=shipped.K.tolist(),
                relaxation=groups, wall_s=time.perf_counter() - t0)


def _bounds_certify(rec: dict) -> dict:
    """Stage 2 of ``--bounds`` (alone: ``--bounds-certify``, on the recorded gains): the channel LMI's certified
    gamma of every relaxed gain, and the adversarial delay's lower bound of the shipped gain and of the
    best-balanced relaxed gain at the paper's gamma (4 s horizon)."""
    import numpy as np

    from suspension_core.config import load_config
    from synthesis.channel import certify_channel
    from synthesis.polytope import model_at
    from synthesis.worstdelay import worst_delay_gain

    cfg = load_config()
    p, spec = cfg.vehicle, cfg.design
    if "shipped_K" not in rec:                       # a record of the first version of this benchmark
        from synthesis.ride import design_ride

        rec["shipped_K"] = design_ride(p, spec).K.tolist()
    rec.pop("worst_delay", None)
    for name, g in rec["relaxation"].items():
        for q in g["points"]:
            c = certify_channel(p, spec, np.asarray(q["K"], float))
            q["channel_gamma"] = c.gamma if c.verified else None
            print(f"{name}: w_phi {q['w_phi']:g}, bump {q['bump_margin']:g}, {q['start']}: constant-delay norm "
                  f"{q['constant_norm']:.4f}, channel LMI {c.gamma:.4f}", flush=True)
    bb = rec["relaxation"]["paper_gamma"]["best_balanced"]
    best = next(q for q in rec["relaxation"]["paper_gamma"]["points"]
                if (q["w_phi"], q["bump_margin"], q["start"]) == (bb["w_phi"], bb["bump_margin"], bb["start"]))
    lower = []
    for label, K in (("shipped", rec["shipped_K"]), ("best-balanced relaxed at 8.5394", best["K"])):
        for ms in (spec.ms_min, spec.ms_max):
            r = worst_delay_gain(model_at(p, spec, ms, True), np.asarray(K, float), (spec.tau_min, spec.tau_max),
                                 horizon_s=4.0, iterations=60)
            lower.append(dict(gain=label, ms_kg=ms, tv_lower_bound=r.gain, held_delay=r.constant_gain,
                              horizon_s=r.horizon_s, dt_s=r.dt_s, n_switches=r.n_switches, time_s=r.time_s))
            print(f"worst delay ({label}, {ms:g} kg): gain >= {r.gain:.4f} (held delay {r.constant_gain:.4f}, "
                  f"{r.horizon_s:g} s horizon, {r.n_switches} switches, {r.time_s:.1f} s)", flush=True)
    rec["worst_delay"] = lower
    return rec


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--hil-only", type=Path, default=None, metavar="GAIN_JSON")
    ap.add_argument("--frontier", action="store_true", help="trace the frontier instead (see above)")
    ap.add_argument("--bounds", action="store_true", help="the relaxation and lower bounds instead (see above)")
    ap.add_argument("--bounds-certify", action="store_true",
                    help="only the certification stage of --bounds, on the gains recorded in ride_bounds.json")
    a = ap.parse_args()
    if a.bounds or a.bounds_certify:
        out = RESULTS.with_name("ride_bounds.json")
        rec = json.loads(out.read_text()) if a.bounds_certify else _bounds()
        out.write_text(json.dumps(_bounds_certify(rec), indent=2, default=float) + "\n")
        print(f"wrote {out}")
        return 0
    if a.frontier:
        from studies.figures import plot_frontier

        with tempfile.TemporaryDirectory(prefix="bench-ride-") as tmp:
            pts, rows = _frontier(a.duration, Path(tmp))
        out = RESULTS.with_name("ride_frontier.json")
        out.write_text(json.dumps(dict(machine=platform.platform(), hil_duration_s=a.duration, points=rows), indent=2)
                       + "\n")
        plot_frontier(out.with_suffix(".png"), pts, 8.5394, hil=[(r["hil_rz"], r["hil_rp"]) for r in rows],
                      title="ride design: certified γ against ride comfort (pang2019, HIL 20 s, τ(t))")
        print(f"wrote {out} and {out.with_suffix('.png')}")
        return 0
    with tempfile.TemporaryDirectory(prefix="bench-ride-") as tmp:
        tmp = Path(tmp)
        if a.hil_only is None:
            rows = _design(a.repeat, tmp / "build")
            gain = tmp / "build" / "pang2019_I-ride" / "gain.json"
        else:
            rows, gain = [], a.hil_only
        hil = _hil(gain, a.duration, tmp / "runs")
        K = json.loads(gain.read_text())
    out = dict(machine=platform.platform(), python=platform.python_version(), cores=2, design_runs=rows,
               best_command_wall_s=min((r["command_wall_s"] for r in rows), default=None),
               gamma=K["gamma"], certificate_worst=K["certificate"]["worst_norm"], hil_duration_s=a.duration, hil=hil)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
