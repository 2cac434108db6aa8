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

Results: benchmarks/results/ride.json.  Wall-clock numbers: run on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import json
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
    from hil.runner import UNCONTROLLED, Scenario, parse_delay, run_scenario
    from suspension.config import load_config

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
        print(f"random, delay {delay}: d2zc {row['rms_d2zc_change_pct']:+.1f} %, d2phi {row['rms_d2phi_change_pct']:+.1f} % "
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


#: (w_phi, hinf_cap) of the frontier's points; the shipped design is (1.5, None = 1.134 x floor = 8.00)
FRONTIER = ((1.5, None), (1.5, 8.2), (2.5, 8.0), (2.5, 8.2), (4.0, 8.2), (4.0, 8.45))


def _frontier(duration: float, runs: Path) -> list[dict]:
    import numpy as np

    from hil.runner import UNCONTROLLED, Scenario, parse_delay, run_scenario
    from suspension.config import load_config
    from dataclasses import asdict

    from synthesis.artifact import GainArtifact, package_versions, write_gain
    from synthesis.certificate import certify
    from synthesis.pipeline import certificate_summary
    from synthesis.ride import RideOptions, design_ride

    cfg = load_config()
    ref = run_scenario(Scenario(controller=UNCONTROLLED, road="random", duration=duration, delay=parse_delay("sine"),
                                label="uncontrolled"), config=cfg, bus="virtual", runs_dir=runs).metrics["ride"]
    pts = []
    for w_phi, cap in FRONTIER:
        t0 = time.perf_counter()
        d = design_ride(cfg.vehicle, cfg.design, options=RideOptions(w_phi=w_phi, hinf_cap=cap))
        wall = time.perf_counter() - t0
        gpath = runs / f"frontier_{w_phi}_{cap}" / "gain.json"
        art = GainArtifact(name=f"frontier_{w_phi}_{cap}", controller="I", label="frontier", spec_hash=cfg.spec_hash(),
                           K=np.asarray(d.K), state_names=tuple(d.state_names), state_units=tuple(d.state_units),
                           input_names=("uf [N]", "ur [N]"), gamma=d.gamma, preview=True,
                           tau_certified_s=tuple(d.delay_certified), masses_kg=tuple(d.masses), w_l2_bound=None,
                           solver=asdict(d.solve), lmi_margins=d.lmi_margins,
                           certificate=certificate_summary(certify(cfg.vehicle, cfg.design, d.K, d.gamma,
                                                                   controller="I", preview=True)),
                           spec={"vehicle": asdict(cfg.vehicle), "design": asdict(cfg.design)},
                           versions=package_versions(), method="ride", design_extra=d.extra)
        write_gain(gpath, art)
        m = run_scenario(Scenario(controller=str(gpath), road="random", duration=duration, delay=parse_delay("sine"),
                                  label="frontier"), config=cfg, bus="virtual", runs_dir=runs).metrics["ride"]
        pr = d.extra["predicted_rms_ratio_mean"]
        pt = dict(w_phi=w_phi, hinf_cap=d.extra["tune"]["hinf_cap"], gamma=d.gamma, target_met=d.extra["gamma_target_met"],
                  predicted_rz=pr["d2zc"], predicted_rp=pr["d2phi"], hil_rz=m["rms_d2zc"] / ref["rms_d2zc"],
                  hil_rp=m["rms_d2phi"] / ref["rms_d2phi"], design_wall_s=wall)
        pts.append(pt)
        print(f"frontier w_phi {w_phi}, cap {pt['hinf_cap']}: gamma {d.gamma:.4f}, predicted {pr['d2zc']:.3f} / "
              f"{pr['d2phi']:.3f}, HIL {pt['hil_rz']:.3f} / {pt['hil_rp']:.3f} ({wall:.1f} s)", flush=True)
    return pts


def _plot_frontier(pts: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    g = [p["gamma"] for p in pts]
    for k, (what, lab) in enumerate((("rz", "RMS z̈c ratio"), ("rp", "RMS φ̈ ratio"))):
        ax[k].scatter([p[f"hil_{what}"] for p in pts], g, label="HIL τ(t)")
        ax[k].scatter([p[f"predicted_{what}"] for p in pts], g, marker="x", label="predicted")
        ax[k].axhline(8.5394, color="r", lw=0.8, label="paper's γ 8.5394")
        ax[k].axvline(0.5, color="k", lw=0.8, ls="--", label="−50 % target")
        ax[k].set_xlabel(lab + " (controlled / passive)")
    ax[0].set_ylabel("certified γ (channel LMI, τ(t) ∈ [5, 10] ms)")
    ax[1].legend(fontsize=8)
    fig.suptitle("ride design: certified γ against ride comfort (pang2019)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--hil-only", type=Path, default=None, metavar="GAIN_JSON")
    ap.add_argument("--frontier", action="store_true", help="trace the frontier instead (see above)")
    a = ap.parse_args()
    if a.frontier:
        with tempfile.TemporaryDirectory(prefix="bench-ride-") as tmp:
            pts = _frontier(a.duration, Path(tmp))
        out = RESULTS.with_name("ride_frontier.json")
        out.write_text(json.dumps(dict(machine=platform.platform(), hil_duration_s=a.duration, points=pts), indent=2)
                       + "\n")
        _plot_frontier(pts, out.with_suffix(".png"))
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
