"""The vectorised numpy replica is bit-exact with the scalar replica (outputs, eta, force, mode)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from can_bus.frames import CtrlMode
from codegen.fixedpoint import INT32_MAX, INT32_MIN, design_from_artifact
from firmware_model.replica import BatchReplica, Replica, ReplicaState
from suspension_core.config import load_config
from synthesis.artifact import read_gain

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module", params=["pang2019_I", "pang2019_II"])
def design(request):
    cfg = load_config()
    return design_from_artifact(read_gain(DATA / f"gain_{request.param}.json"), cfg.controller.Ts,
                                cfg.vehicle.preview_delay, cfg.design.umax)


def _inputs(d, rng, n):
    kind = rng.integers(0, 3, (n, 1))
    full = rng.integers(INT32_MIN, INT32_MAX, (n, d.n_in), endpoint=True)
    small = rng.integers(-10**7, 10**7, (n, d.n_in))
    edge = rng.choice(np.array([INT32_MIN, -1, 0, 1, INT32_MAX]), (n, d.n_in))
    return np.where(kind == 0, full, np.where(kind == 1, small, edge))


def test_batch_equals_scalar_on_random_batches(design):
    """64 controllers x 400 steps with fail-safe and init events, states compared after every step."""
    rng = np.random.default_rng(3)
    n, steps = 64, 400
    batch = BatchReplica(design, n)
    scal = [Replica(design) for _ in range(n)]
    for k in range(steps):
        x = _inputs(design, rng, n)
        ev = rng.random(n)
        fs, ini = ev < 0.02, (ev > 0.99)
        if fs.any():
            batch.fail_safe(fs)
        if ini.any():
            batch.init(ini)
        u = batch.step(x)
        for i, r in enumerate(scal):
            if fs[i]:
                r.fail_safe()
            if ini[i]:
                r.init()
            mode, f = r.step(x[i].tolist())
            assert (int(batch.mode[i]), tuple(u[i].tolist())) == (int(mode), f), (k, i)
            assert tuple(batch.eta[i].tolist()) == r.eta and tuple(batch.force[i].tolist()) == r.force
    assert set(batch.mode.tolist()) <= {1, 2} and (batch.mode == 2).any()


def test_batch_from_loaded_states_near_the_bounds(design):
    """Filter states near their proven bounds and full-range inputs: still exact in int64."""
    rng = np.random.default_rng(4)
    n = 4000
    batch = BatchReplica(design, n)
    if design.n_eta:
        bound = np.array(design.eta_bound, dtype=np.int64)
        batch.eta = rng.integers(-bound, bound, (n, design.n_eta), endpoint=True)
    batch.force = rng.integers(-15000, 15000, (n, 2), endpoint=True)
    batch.mode = rng.choice([0, 1, 2], n).astype(np.int64)
    x = _inputs(design, rng, n)
    start = [ReplicaState(tuple(batch.eta[i].tolist()), tuple(batch.force[i].tolist()), CtrlMode(int(batch.mode[i])))
             for i in range(n)]
    u = batch.step(x)
    r = Replica(design)
    for i in range(n):
        r.load_state(start[i])
        mode, f = r.step(x[i].tolist())
        assert tuple(u[i].tolist()) == f and int(batch.mode[i]) == int(mode)
        assert tuple(batch.eta[i].tolist()) == r.eta


def test_batch_rejects_wrong_shapes(design):
    with pytest.raises(ValueError, match="expected"):
        BatchReplica(design, 3).step(np.zeros((2, design.n_in), dtype=np.int64))
    with pytest.raises(ValueError, match=">= 1"):
        BatchReplica(design, 0)
