"""Synthesis: Controllers I-III solve, verify in numpy, pass the independent certificate; the
artifact is written, reused, refused when corrupt; an infeasible spec writes nothing."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from can_bus.fingerprint import dbc_record
from suspension_core.config import DEFAULT_CONFIG, load_config
from suspension_core.errors import ArtifactError, InfeasibleSpecError
from synthesis.artifact import read_gain
from synthesis.certificate import certify
from synthesis.design import design, scaled_models, verify_design
from synthesis.pipeline import synthesize

CLI = [sys.executable, "-m", "suspension.cli"]


def test_controller_III_is_verified_and_certified(cfg):
    d = design(cfg.vehicle, cfg.design, "III")
    assert d.solve.status == "optimal"
    assert d.verified and max(d.lmi_margins.values()) < 0
    r = certify(cfg.vehicle, cfg.design, d.K, d.gamma, controller="III", delay_free=True)
    assert r.passed
    # the certificate is tight: the achieved norm is the claimed gamma to solver accuracy
    assert r.worst_norm == pytest.approx(d.gamma, rel=1e-3)
    assert r.uncontrolled_norm > 2 * d.gamma


def test_numpy_recheck_catches_a_violated_lmi(cfg):
    """verify_design recomputes the LMIs: scaling the returned K-bar breaks at least one of them."""
    import cvxpy as cp  # noqa: F401

    from synthesis import design as dm

    ms, sc = scaled_models(cfg.vehicle, cfg.design, True)
    v, info = dm.solve_lmis("brl", ms, cfg.design, "reduced", "CLARABEL", None)
    vals = dm.lmi_values(v)
    good = verify_design("brl", ms, vals, cfg.design)
    assert max(good.values()) < 0
    bad = replace(vals, K=3 * vals.K)
    assert max(verify_design("brl", ms, bad, cfg.design).values()) > 0


def test_clarabel_cross_checked_against_sdpa(cfg):
    """Two interior-point solvers of different lineage agree on gamma; both points pass the numpy re-check."""
    d1 = design(cfg.vehicle, cfg.design, "III", solver="CLARABEL")
    d2 = design(cfg.vehicle, cfg.design, "III", solver="SDPA")
    assert d1.verified and d2.verified
    assert d2.gamma == pytest.approx(d1.gamma, rel=1e-4)


def test_suspension_ipm_cross_checked_against_clarabel(cfg):
    """The default solver (sdpipm.solver) and Clarabel agree on gamma; both points pass the numpy re-check."""
    d1 = design(cfg.vehicle, cfg.design, "III", solver="CLARABEL")
    d2 = design(cfg.vehicle, cfg.design, "III", solver="SUSPENSION_IPM")
    assert d1.solve.status == "optimal" and d2.solve.status == "optimal"
    assert d1.verified and d2.verified
    assert d2.gamma == pytest.approx(d1.gamma, rel=1e-4)


@pytest.mark.slow
def test_all_three_controllers_certified(built, cfg):
    _, arts = built
    g = {c: a.gamma for c, (a, _) in arts.items()}
    for c, (art, path) in arts.items():
        assert path.is_file()
        assert art.solver["status"] == "optimal", c
        assert art.certificate["passed"] and art.certificate["all_stable"], c
        assert art.certificate["worst_norm"] <= art.gamma * (1 + 1e-6), c
        assert art.certificate["uncontrolled_norm"] > art.certificate["worst_norm"], c
        assert all(m < 0 for m in art.lmi_margins.values()), c
    # ordering the paper's argument relies on: the delay-free design has the smallest bound,
    # and certifying the delay costs performance
    assert g["III"] < g["I"]
    # Controller III's gain over the real delay range does not meet its own delay-free claim
    art3 = arts["III"][0]
    r = certify(cfg.vehicle, cfg.design, art3.K, art3.gamma, controller="III@delay", preview=True)
    assert not r.passed


@pytest.mark.slow
def test_wrong_gain_fails_the_certificate(built, cfg):
    art, _ = built[1]["I"]
    for K in (3 * art.K, -art.K):
        r = certify(cfg.vehicle, cfg.design, K, art.gamma, controller="I-wrong", preview=True)
        assert not r.passed


@pytest.mark.slow
def test_gain_json_contents_and_reuse(built, cfg):
    root, arts = built
    art, path = arts["I"]
    d = json.loads(path.read_text())
    assert d["format"] == "suspension-gain/2"
    assert len(d["K"]) == 2 and len(d["K"][0]) == len(d["state_names"]) == 10
    assert d["state_names"][0] == "zsf-zuf" and d["state_units"][0] == "m"
    assert d["spec_hash"] == cfg.spec_hash()
    for key in ("status", "iterations", "solve_time_s", "wall_time_s", "solver"):
        assert key in d["solver"]
    for key in ("numpy", "cvxpy", "clarabel", "python"):
        assert key in d["versions"]
    mtime = path.stat().st_mtime_ns
    art2, path2, reused = synthesize(cfg, "I", root, method="paper", dbc=dbc_record())
    assert reused and path2 == path and path.stat().st_mtime_ns == mtime
    np.testing.assert_array_equal(art2.K, art.K)


def test_infeasible_spec_exits_2_and_writes_nothing(tmp_path):
    text = DEFAULT_CONFIG.read_text().replace("w_l2_bound = 0.05", "w_l2_bound = 0.3512")
    assert "0.3512" in text
    bad = tmp_path / "infeasible.toml"
    bad.write_text(text)
    out = tmp_path / "build"
    r = subprocess.run(CLI + ["synth", "--config", str(bad), "--controller", "III", "--build-dir", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    err = [ln for ln in r.stderr.splitlines() if "error" in ln]
    assert len(err) == 1 and "InfeasibleSpecError" in err[0] and "w_l2_bound = 0.3512" in err[0]
    assert "Traceback" not in r.stderr
    assert not out.exists()


def test_infeasible_raises_library_error(cfg):
    spec = replace(cfg.design, w_l2_bound=0.3512)
    with pytest.raises(InfeasibleSpecError, match="generalised-H2"):
        design(cfg.vehicle, spec, "III")


def test_synth_cli_writes_and_reuses(tmp_path):
    out = tmp_path / "build"
    args = CLI + ["synth", "--controller", "III", "--build-dir", str(out)]
    r1 = subprocess.run(args, capture_output=True, text=True)
    assert r1.returncode == 0, r1.stderr
    gain = out / "pang2019_III" / "gain.json"
    assert gain.is_file() and "wrote" in r1.stdout
    r2 = subprocess.run(args, capture_output=True, text=True)
    assert r2.returncode == 0 and "reused" in r2.stdout
    r3 = subprocess.run(CLI + ["certify", "--gain", str(gain)], capture_output=True, text=True)
    assert r3.returncode == 0 and "III" in r3.stdout


@pytest.mark.parametrize("mutate, match, reseal", [
    (lambda d: d.update(K=[[1.0, 2.0]]), "shape", True),
    (lambda d: d.update(format="other/9"), "format", True),
    (lambda d: d.pop("gamma"), "gamma", True),
    (lambda d: d.update(gamma=-1.0), "gamma", True),
    (lambda d: d.update(gamma=d["gamma"] * 0.5), "checksum mismatch", False),   # hand-edited
])
def test_corrupt_gain_json_is_refused(tmp_path, mutate, match, reseal):
    from synthesis.artifact import canonical_checksum

    out = tmp_path / "build"
    art, path, _ = synthesize(load_config(), "III", out, dbc=dbc_record())
    d = json.loads(path.read_text())
    mutate(d)
    if reseal:   # a fresh checksum, so that the field check (not the checksum) refuses it
        d.pop("checksum")
        d["checksum"] = canonical_checksum(d)
    path.write_text(json.dumps(d))
    with pytest.raises(ArtifactError, match=match):
        read_gain(path)
    r = subprocess.run(CLI + ["certify", "--gain", str(path)], capture_output=True, text=True)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert len([ln for ln in r.stderr.splitlines() if "error" in ln]) == 1


def test_truncated_gain_json_is_refused(tmp_path):
    p = tmp_path / "gain.json"
    p.write_text('{"format": "suspension-gain/2", "K": [[1')
    with pytest.raises(ArtifactError, match="not valid JSON"):
        read_gain(p)


def test_gain_for_another_spec_is_refused_by_certify(tmp_path):
    out = tmp_path / "build"
    _, path, _ = synthesize(load_config(), "III", out, dbc=dbc_record())
    other = tmp_path / "other.toml"
    other.write_text(DEFAULT_CONFIG.read_text().replace("ms = 690.0", "ms = 700.0"))
    r = subprocess.run(CLI + ["certify", "--gain", str(path), "--config", str(other)], capture_output=True, text=True)
    assert r.returncode == 2 and "spec_hash" in r.stderr


def test_synthesize_reports_its_stages(tmp_path):
    """``on_progress(i, n, what)`` before each stage of the design and before the independent certificate, the
    last stage ``n`` of ``n`` (what ``suspension synth`` shows as stage, i/n, elapsed and estimate)."""
    seen = []
    synthesize(load_config(), "III", tmp_path, dbc=dbc_record(), on_progress=lambda i, n, w: seen.append((i, n, w)))
    assert [(i, n) for i, n, _ in seen] == [(1, 2), (2, 2)]
    assert "LMIs" in seen[0][2] and "certificate" in seen[1][2]
