"""HIL vs the offline float simulation (issue 6, part 6).

A lockstep HIL run (the firmware replica over CAN: quantised sensors, fixed-point law, E2E, the
plant's time-varying delay and saturation) and :func:`hil.offline.simulate_float` of the same
scenario (the float law on the exact plant states, no CAN) must agree:

* RMS of d2zc (and of d2phi) within 1 %;
* force trajectories: at every step, the HIL's commanded force minus the float law evaluated on the
  HIL's *own* plant states is within the quantisation bound of the firmware-replica issue
  (:func:`codegen.fixedpoint.output_error_bound`) plus the sensor-quantisation term (half an LSB of
  every signal through |K|, and through the preview filter's l1 gain for the road velocity);
* between the two *independent* runs the forces differ by at most that bound plus |K| times the
  measured state divergence, and that divergence is tiny.  Both runs compute the force arrivals
  from the same delay schedule at event-time resolution (no time grid), so the delay's timing
  resolution adds nothing here.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from codegen.fixedpoint import design_from_artifact, l1_impulse, output_error_bound
from firmware_model.float_ref import FloatController
from hil.offline import simulate_float
from hil.outputs import SIGNAL_COLUMNS
from hil.runner import run_scenario
from hil.scenario import Scenario
from synthesis.artifact import read_gain

log = logging.getLogger(__name__)
DATA = Path(__file__).parent / "data"
COL = {n: i for i, n in enumerate(SIGNAL_COLUMNS)}
X_COLS = [COL[n] for n in SIGNAL_COLUMNS[1:9]]
CASES = [("I", "random", 20.0), ("II", "bump", 3.0), ("I", "bump", 3.0)]


def _design(cfg, c):
    art = read_gain(DATA / f"gain_pang2019_{c}.json")
    return design_from_artifact(art, cfg.controller.Ts, cfg.vehicle.preview_delay, cfg.design.umax)


def sensor_quantisation_term(design) -> np.ndarray:
    """max |K (x_q - x)| per force when each raw sensor is rounded to the nearest LSB (N)."""
    K = np.asarray(design.K, float)
    lsb = np.asarray(design.input_lsb, float)
    term = 0.5 * np.abs(K[:, :8]) @ lsb[:8]
    if design.n_eta:    # the road velocity reaches the force through the preview filter: its l1 gain
        Ad, Bd = np.asarray(design.Ad, float), np.asarray(design.Bd, float).reshape(-1, 1)
        term = term + 0.5 * lsb[8] * l1_impulse(Ad, Bd, K[:, 8:])[:, 0]
    return term


@pytest.fixture(scope="module", params=CASES, ids=[f"{c}-{r}" for c, r, _ in CASES])
def pair(request, cfg, tmp_path_factory):
    c, road, dur = request.param
    sc = Scenario(controller=DATA / f"gain_pang2019_{c}.json", road=road, duration=dur, label=c)
    hil = run_scenario(sc, config=cfg, runs_dir=tmp_path_factory.mktemp("runs"))
    sig = np.loadtxt(hil.files["signals"], delimiter=",", skiprows=1)
    return c, _design(cfg, c), hil, sig, simulate_float(sc, cfg)


def test_rms_within_one_percent(pair):
    c, _, hil, _, off = pair
    for key in ("rms_d2zc", "rms_d2phi"):
        a, b = hil.metrics["ride"][key], off.ride[key]
        log.info("%s %s: HIL %.6f, offline float %.6f", c, key, a, b)
        assert b > 0.05 and abs(a - b) <= 0.01 * b, (key, a, b)


def test_forces_within_the_quantisation_bound_on_the_same_states(pair):
    c, design, hil, sig, _ = pair
    x = sig[:, X_COLS]
    vf = sig[:, COL["road_vel_f"]]
    u_hil = sig[:, [COL["u_cmd_f"], COL["u_cmd_r"]]]
    flt = FloatController.from_design(design)
    u_flt = np.array([flt.step(x[k], vf[k]) for k in range(len(x))])
    err = np.abs(u_hil - u_flt)
    peak = np.concatenate([np.abs(x).max(axis=0), [np.abs(vf).max()]])
    bound = output_error_bound(design, x_abs_max=peak[:8] * 1.001 + 1e-9, road_abs_max=peak[8] * 1.001 + 1e-9) \
        + sensor_quantisation_term(design)
    log.info("%s: max |u_HIL - u_float(same x)| = %s N, bound %s N", c, err.max(axis=0), bound)
    assert np.all(err <= bound), (err.max(axis=0), bound)
    assert np.abs(u_hil).max() > 100.0 and err.max() > 0.01      # real forces, really quantised
    assert np.all(bound < 0.1)


def test_independent_runs_force_trajectories_agree(pair):
    c, design, hil, sig, off = pair
    dx = np.abs(sig[:, X_COLS] - off.x).max(axis=0)
    scale = np.abs(off.x).max(axis=0)
    assert np.all(dx <= 1e-4 * scale), (dx, scale)            # the loops hardly diverge
    K = np.asarray(design.K, float)[:, :8]
    peak = np.concatenate([np.abs(off.x).max(axis=0), [np.abs(off.road_vel_front).max()]]) * 1.01
    bound = output_error_bound(design, x_abs_max=peak[:8], road_abs_max=peak[8]) + sensor_quantisation_term(design) \
        + np.abs(K) @ dx
    for cmd, app in (("u_cmd_f", "u_applied_f"), ("u_cmd_r", "u_applied_r")):
        r = 0 if cmd.endswith("f") else 1
        e_cmd = np.abs(sig[:, COL[cmd]] - off.u_cmd[:, r]).max()
        e_app = np.abs(sig[:, COL[app]] - off.u_applied[:, r]).max()
        log.info("%s %s: max |HIL - offline| commanded %.4f N, applied %.4f N, bound %.4f N", c, cmd, e_cmd, e_app,
                 bound[r])
        assert e_cmd <= bound[r] and e_app <= bound[r]
