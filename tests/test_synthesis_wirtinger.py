"""The rcc (descriptor / Jensen / reciprocally convex) criterion, the method wiring and the comfort checks
(the channel analysis LMI and the ride design: tests/test_synthesis_channel.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from can_bus.fingerprint import dbc_record
from synthesis import wirtinger as W
from synthesis.artifact import read_gain
from synthesis.comfort import h2_norm, predicted_ride
from synthesis.lmi import np_block
from synthesis.pipeline import artifact_name, gain_path
from synthesis.robust import METHODS
from vehicle.halfcar import PreviewModel


def _scalar_model(a: float = -2.0, b: float = 1.0) -> PreviewModel:
    return PreviewModel(1.0, np.array([[a]]), np.array([[1.0]]), np.array([[b]]), np.array([[1.0]]),
                        np.array([[0.0]]), np.zeros((6, 1)), np.zeros((6, 1)), False)


def test_lmi_size_is_smaller_than_theorem_1():
    # Controller I: n = 10, nw = 1, nz = 2 -> 53 against 73 (reduced) and 83 (published)
    assert W.lmi_size(10, 1, 2) == 53
    assert W.lmi_size(10, 1, 2) < 7 * 10 + 1 + 2 < 8 * 10 + 1 + 2


def test_rcc_blocks_numpy_shapes_and_symmetry():
    m = _scalar_model()
    n = 1
    eye = np.eye(n)
    v = W.RccVars(X=eye, K=np.zeros((1, n)), P=[eye], Q1=[eye], Q2=[eye], R1=[eye], R2=[eye],
                  S12=[np.zeros((n, n))], g=4.0)
    blocks = W.rcc_lmis([m], v, 0.005, 0.01, 0.01, np_block, np.zeros, np.eye)
    main = blocks[0].matrix
    assert main.shape == (W.lmi_size(1, 1, 1),) * 2
    assert np.allclose(main, main.T)


def test_rcc_certifies_a_stable_scalar_delay_system():
    """dx = -2x + w, no control: the criterion must find gamma close to the true H-inf norm 1/2."""
    import cvxpy as cp

    m = _scalar_model()
    n = 1
    sym = lambda: cp.Variable((n, n), symmetric=True)  # noqa: E731
    v = W.RccVars(X=cp.Variable((n, n)), K=np.zeros((1, n)), P=[sym()], Q1=[sym()], Q2=[sym()], R1=[sym()],
                  R2=[sym()], S12=[cp.Variable((n, n))], g=cp.Variable(nonneg=True))
    blocks = W.rcc_lmis([m], v, 0.005, 0.01, 0.01, cp.bmat, np.zeros, np.eye)
    cons = []
    for b in blocks:
        M = (b.matrix + b.matrix.T) / 2
        Id = np.eye(M.shape[0])
        cons.append(M << -1e-8 * Id if b.sign < 0 else M >> 1e-8 * Id)
    prob = cp.Problem(cp.Minimize(v.g), cons)
    prob.solve(solver="CLARABEL")
    assert prob.status == "optimal"
    assert 0.5 <= np.sqrt(v.g.value) < 0.52


def test_h2_norm_first_order():
    # 1/(s + 2): H2^2 = 1/(2*2) = 0.25
    m = _scalar_model()
    assert h2_norm(m, np.zeros((1, 1)), 0.0) == pytest.approx(0.5, rel=1e-3)


def test_predicted_ride_uncontrolled_matches_hil_scale(cfg):
    r = predicted_ride(cfg.vehicle, cfg.design, None, 0.0, cfg.vehicle.ms)
    # HIL (20 s, seed 1) measured 0.3388 / 0.2539: the stationary prediction is within a few per cent
    assert r.rms["d2zc"] == pytest.approx(0.3487, rel=1e-2)
    assert r.rms["d2phi"] == pytest.approx(0.2677, rel=1e-2)


def test_artifact_names_do_not_clobber_the_reproduction(tmp_path):
    assert artifact_name("pang2019", "I") == "pang2019_I"
    assert artifact_name("pang2019", "I", "rcc") == "pang2019_I-rcc"
    assert gain_path(tmp_path, "pang2019", "I", "ride").parent.name == "pang2019_I-ride"
    assert set(METHODS) == {"paper", "rcc", "ride"}


def test_method_round_trips_and_is_required(tmp_path):
    from suspension_core.errors import ArtifactError
    from synthesis.artifact import GainArtifact, canonical_checksum, write_gain

    art = GainArtifact(name="x", controller="I", label="l", spec_hash="0" * 64, K=np.zeros((2, 10)),
                       state_names=tuple(f"s{i}" for i in range(10)), state_units=("m",) * 10,
                       input_names=("uf [N]", "ur [N]"), gamma=1.0, preview=True, tau_certified_s=(0.005, 0.01),
                       masses_kg=(621.0, 759.0), w_l2_bound=0.05, solver={}, lmi_margins={}, certificate={},
                       spec={}, versions={}, dbc=dbc_record())
    p = write_gain(tmp_path / "g.json", art)
    back = read_gain(p)
    assert back.method == "paper" and back.design_extra == {}
    d = json.loads(p.read_text())
    del d["method"], d["checksum"]                      # format/2 always records the method
    p.write_text(json.dumps({**d, "checksum": canonical_checksum(d)}))
    with pytest.raises(ArtifactError, match="missing key 'method'"):
        read_gain(p)


@pytest.mark.slow
def test_rcc_design_beats_theorem_1_and_passes_certificate(cfg, tmp_path):
    from synthesis.pipeline import synthesize

    art, path, reused = synthesize(cfg, "I", tmp_path, method="rcc", dbc=dbc_record())
    assert not reused and path.parent.name == "pang2019_I-rcc"
    assert art.method == "rcc"
    assert art.gamma < 9.5                   # Theorem 1 (reduced form, same rows): 16.0
    assert art.certificate["passed"]
    assert art.certificate["worst_norm"] <= art.gamma * (1 + 1e-6)
    assert all(v < 0 for v in art.lmi_margins.values())
    assert read_gain(path).method == "rcc"
