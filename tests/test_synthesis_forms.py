"""The reduced form of Theorem 1 (X eliminated, eq. 22 dropped) and the published form give the same
optimum; checked on a small 3-state, 2-input, 2-vertex instance so that every solve takes < 1 s."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import SimpleNamespace

import cvxpy as cp
import numpy as np
import pytest

from synthesis import design as D
from synthesis import lmi
from vehicle.halfcar import PreviewModel

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _toy_models() -> list[PreviewModel]:
    out = []
    for k in (2.0, 3.0):  # the uncertain stiffness, one model per polytope vertex
        Ag = np.array([[0.0, 1.0, 0.0], [-k, -0.8, 0.5], [0.0, 0.0, -1.0]])
        Bg1 = np.array([[0.0], [0.2], [1.0]])
        Bg2 = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
        C1 = np.array([[10.0, 0.0, 0.0], [0.0, 5.0, 0.0]])
        D1 = np.eye(2)
        C2 = np.zeros((6, 3))
        D2 = np.zeros((6, 2))
        out.append(PreviewModel(k, Ag, Bg1, Bg2, C1, D1, C2, D2, True))
    return out


SPEC = SimpleNamespace(tau_min=0.05, tau_max=0.15, gh2=False, w_l2_bound="none")


def _solve_published_nocross(ms, spec):
    n, nw = ms[0].n, ms[0].Bg1.shape[1]
    v = D.make_lmi_vars("delay", n, 4 * n + nw, len(ms), "published")
    blocks = lmi.delay_lmis(ms, v, spec.tau_min, spec.tau_max, cp.bmat, np.zeros, np.eye,
                            form="published", cross=False)
    blocks += [lmi.LmiBlock(f"{nm} > 0", getattr(v, nm), +1) for nm in ("Q1", "Q2", "S1", "S2")]
    prob = cp.Problem(cp.Minimize(v.g), lmi.cvx_constraints(blocks, D.MARGIN))
    prob.solve(solver="CLARABEL", **D.SOLVER_PRESETS["CLARABEL"])
    assert prob.status == "optimal"
    return v


@pytest.fixture(scope="module")
def gammas():
    ms = _toy_models()
    out = {}
    for form in ("published", "reduced"):  # published = eq. 21 + eq. 22 cross conditions
        v, info = D.solve_lmis("delay", ms, SPEC, form, "CLARABEL", {})
        assert info.status == "optimal", (form, info.status)
        vals = D.lmi_values(v)
        margins = D.verify_design("delay", ms, vals, SPEC)
        assert max(margins.values()) < 0, (form, max(margins, key=margins.get))
        out[form] = float(np.sqrt(vals.g))
    out["nocross"] = float(np.sqrt(_solve_published_nocross(ms, SPEC).g.value))
    return out


def test_reduced_equals_published(gammas):
    assert 0.1 < gammas["published"] < 100  # a non-trivial instance (gamma ~ O(1), well above MARGIN)
    assert gammas["reduced"] == pytest.approx(gammas["published"], rel=1e-3)


def test_cross_conditions_are_implied(gammas):
    assert gammas["nocross"] == pytest.approx(gammas["published"], rel=1e-3)


def test_free_weighting_x_rebuilds_published_lmis():
    ms = _toy_models()
    v, info = D.solve_lmis("delay", ms, SPEC, "reduced", "CLARABEL", {})
    vals = D.lmi_values(v)
    assert vals.X == []  # verify_design rebuilds X* = (e1 - e2)(S1 - 2P)/tau_min itself
    X = lmi.free_weighting_x(vals.P, vals.S1, SPEC.tau_min, 1)
    assert X.shape == (4 * 3 + 1, 3)
    assert np.allclose(X[:3], (vals.S1 - 2 * vals.P) / SPEC.tau_min)
    assert np.allclose(X[3:6], -(vals.S1 - 2 * vals.P) / SPEC.tau_min)
    assert not X[6:].any()



def test_bench_quick_cli_parses():
    spec = importlib.util.spec_from_file_location(
        "bench_synthesis", Path(__file__).resolve().parents[1] / "benchmarks" / "bench_synthesis.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert callable(mod.main) and callable(mod.build)
