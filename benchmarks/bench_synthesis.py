"""Controller I synthesis benchmark: formulation x solver, wall time, gamma, numpy verification.

    python benchmarks/bench_synthesis.py [--quick] [--with-naive]

Rows (all the same problem: the feasible set in (K, gamma) of Theorem 2 with the default config):

* ``naive`` (only with ``--with-naive``, ~10 min): published eq. 21 + eq. 22 cross conditions,
  cvxpy + Clarabel default settings.
* ``before``: published eq. 21 without the (implied) eq. 22 cross conditions, Clarabel defaults.
* ``reduced/CLARABEL``: the exact reduced form (X eliminated), ``SOLVER_PRESETS['CLARABEL']``.
* ``reduced/COPT``: the reduced form with COPT's SDP barrier (``pip install coptpy``; its bundled
  size-limited licence allows 2000 variables / 2000 constraints, non-commercial use).
* ``reduced/SUSPENSION_IPM``: the reduced form with :mod:`sdpipm.solver` (sparse Schur-complement
  primal-dual IPM, numpy/scipy only; the default solver of ``design()``),
  ``SOLVER_PRESETS['SUSPENSION_IPM']`` (Clarabel's stopping test at the CLARABEL preset's tolerances).
* ``reference``: a tight solve of the same problem: the first of Clarabel at its default tolerances
  (1e-8, reduced form; skipped with ``--quick``) and COPT at 1e-10 that ends 'optimal' *and* passes
  the numpy re-check.  Measured: Clarabel at 1e-8 ends in a solver error, so COPT is the reference
  (gamma = 16.003501; SDPA, run directly, and Clarabel at the preset agree to 2e-6).

Build time = LMI assembly + cvxpy canonicalisation (``get_problem_data``); solve time = the solver
call (``solve_via_data``).  Verification = the largest eigenvalue of every *published* LMI
recomputed in numpy from the returned variables (``verify_design``; negative = holds strictly).
Run one at a time on an otherwise idle machine: the numbers are wall-clock.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import cvxpy as cp  # noqa: E402

from suspension_core.config import load_config  # noqa: E402
from synthesis import design as D  # noqa: E402
from synthesis import lmi  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "synthesis.json"

CLARABEL_DEFAULTS: dict = {}
COPT_TIGHT = dict(FeasTol=1e-10, DualTol=1e-10, RelGap=1e-10, AbsGap=1e-10)


def build(ms, spec, form: str, cross: bool):
    """cvxpy problem of Controller I (delay LMIs + positivity + GH2 rows)."""
    n, nw = ms[0].n, ms[0].Bg1.shape[1]
    v = D.make_lmi_vars("delay", n, 4 * n + nw, len(ms), form)
    blocks = lmi.delay_lmis(ms, v, spec.tau_min, spec.tau_max, cp.bmat, np.zeros, np.eye, form=form,
                            cross=cross)
    for nm in ("Q1", "Q2", "S1", "S2"):
        blocks.append(lmi.LmiBlock(f"{nm} > 0", getattr(v, nm), +1))
    if spec.gh2:
        blocks += lmi.gh2_rows(ms[0], v.P, v.K, float(spec.w_l2_bound), cp.bmat)
    return v, cp.Problem(cp.Minimize(v.g), lmi.cvx_constraints(blocks, D.MARGIN)), len(blocks)


def run_case(name, ms, spec, form, cross, solver, options):
    if solver != D.sdp.SOLVER_NAME and solver not in cp.installed_solvers():
        print(f"  {name}: solver {solver} not installed, skipped", flush=True)
        return None
    print(f"  running {name} ({form}{'+cross' if cross else ''}, {solver}, {options}) ...", flush=True)
    t0 = time.perf_counter()
    v, prob, n_lmis = build(ms, spec, form, cross)
    t_asm = time.perf_counter() - t0
    status, iters = "solver_error", None
    ts = time.perf_counter()
    try:
        prob.solve(solver=D.sdp.SuspensionIPM() if solver == D.sdp.SOLVER_NAME else solver, **options)
        status = prob.status
        iters = prob.solver_stats.num_iters
    except cp.error.SolverError as exc:
        print(f"    solver error: {exc}", flush=True)
    t2 = time.perf_counter()
    # cvxpy's canonicalisation counts as build time, the rest of prob.solve() as solve time
    t1 = ts + (getattr(prob, "compilation_time", None) or 0.0)
    t1 = t0 + t_asm + (t1 - ts)
    t2 = t0 + t_asm + (t2 - ts)
    row = dict(case=name, formulation=form + ("+cross" if cross else ""), solver=solver, options=options,
               build_s=round(t1 - t0, 3), solve_s=round(t2 - t1, 3), wall_s=round(t2 - t0, 3),
               iterations=iters, status=status, n_variables=int(sum(x.size for x in prob.variables())), n_lmis=n_lmis,
               gamma=None, max_margin=None, verified=None)
    if v.g.value is not None:
        vals = D.lmi_values(v)
        margins = D.verify_design("delay", ms, vals, spec)
        row.update(gamma=float(np.sqrt(vals.g)), max_margin=float(max(margins.values())),
                   verified=bool(max(margins.values()) < 0))
    print(f"    -> {status}, {iters} it, build {row['build_s']:.2f} s, solve {row['solve_s']:.2f} s, "
          f"gamma {row['gamma']}, max margin {row['max_margin']}", flush=True)
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip the ~1 min Clarabel rows (before, tight reference)")
    ap.add_argument("--with-naive", action="store_true", help="also run the ~10 min naive published form")
    ap.add_argument("--out", default=str(RESULTS))
    a = ap.parse_args(argv)

    cfg = load_config()
    p, spec = cfg.vehicle, cfg.design
    ms, _ = D.scaled_models(p, spec, True)
    rows = []
    if a.with_naive:
        rows.append(run_case("naive", ms, spec, "published", True, "CLARABEL", CLARABEL_DEFAULTS))
    if not a.quick:
        rows.append(run_case("before", ms, spec, "published", False, "CLARABEL", CLARABEL_DEFAULTS))
    rows.append(run_case("reduced/CLARABEL", ms, spec, "reduced", False, "CLARABEL", D.SOLVER_PRESETS["CLARABEL"]))
    rows.append(run_case("reduced/COPT", ms, spec, "reduced", False, "COPT", D.SOLVER_PRESETS.get("COPT", {})))
    rows.append(run_case("reduced/SUSPENSION_IPM", ms, spec, "reduced", False, D.sdp.SOLVER_NAME,
                         D.SOLVER_PRESETS.get(D.sdp.SOLVER_NAME, {})))
    refs = []
    if not a.quick:
        refs.append(run_case("reference/CLARABEL-tight", ms, spec, "reduced", False, "CLARABEL", CLARABEL_DEFAULTS))
    refs.append(run_case("reference/COPT-tight", ms, spec, "reduced", False, "COPT", COPT_TIGHT))
    rows = [r for r in rows if r]
    refs = [r for r in refs if r]
    good = [r for r in refs if r["status"] == "optimal" and r["verified"]]
    ref = good[0] if good else None
    g_ref = ref["gamma"] if ref else None
    for r in rows + refs:
        r["rel_diff_to_ref"] = (None if g_ref is None or r["gamma"] is None
                                else (r["gamma"] - g_ref) / g_ref)

    hdr = (f"{'case':26s} {'form':16s} {'solver':14s} {'build s':>7s} {'solve s':>8s} {'it':>4s} "
           f"{'status':18s} {'gamma':>10s} {'rel.diff':>9s} {'max eig':>10s}")
    print(f"\nController I (reference gamma = {g_ref} from {ref['case'] if ref else '-'})")
    print(hdr)
    print("-" * len(hdr))
    for r in rows + refs:
        g = "-" if r["gamma"] is None else f"{r['gamma']:.5f}"
        d = "-" if r["rel_diff_to_ref"] is None else f"{100 * r['rel_diff_to_ref']:+.4f}%"
        e = "-" if r["max_margin"] is None else f"{r['max_margin']:.2e}"
        print(f"{r['case']:26s} {r['formulation']:16s} {r['solver']:14s} {r['build_s']:7.2f} {r['solve_s']:8.2f} "
              f"{str(r['iterations']):>4s} {r['status']:18s} {g:>10s} {d:>9s} {e:>10s}")
    for r in rows + refs:
        print(f"  {r['case']}: options {r['options']}")
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    import clarabel

    meta = dict(python=platform.python_version(), machine=platform.machine(), cpus=__import__("os").cpu_count(),
                cvxpy=cp.__version__, clarabel=clarabel.__version__, installed_solvers=cp.installed_solvers(),
                quick=a.quick, with_naive=a.with_naive, reference_case=ref["case"] if ref else None,
                reference_gamma=g_ref)
    out.write_text(json.dumps(dict(meta=meta, rows=rows, references=refs), indent=2) + "\n")
    print(f"\nwritten {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
