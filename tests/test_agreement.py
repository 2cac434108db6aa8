"""Agreement of the compiled C, the bit-exact Python replica and the float reference (issue 5, parts a and c).

(a) C (gcc, ctypes) vs replica: outputs AND internal state (eta, force, mode) identical on > 10^5 single
    steps from random states (numpy batches through a harness entry point compiled only here), on
    10^5 carried-state steps with mode commands, on hypothesis examples (fixed seed), and over whole
    closed-loop runs with a ZOH-sampled half-car on an ISO 8608 class-B road.  A one-LSB change to one
    generated constant (K[0][3] + 1 in the rendered header) is detected by the same comparison.
(c) replica vs float on the same plant-state sequence: |u_fixed - u_float| <= output_error_bound at
    every step of a 20 s class-B run, and the closed-loop RMS of the heave acceleration within 1 %;
    a replica with another rounding rule (floor / truncation) violates the bound and disagrees with C.
"""

from __future__ import annotations

import ctypes
import logging
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st

from can_bus.frames import CtrlMode
from codegen.fixedpoint import INT32_MAX, INT32_MIN, FixedPointDesign, design_from_artifact, output_error_bound
from firmware_model.c_core import CCore, render_and_build
from firmware_model.float_ref import FloatController
from firmware_model.loop import PLAUSIBLE_RAW
from firmware_model.replica import Replica, ReplicaState, floor_shift, truncate_shift
from synthesis.artifact import read_gain
from synthesis.discretize import zoh
from vehicle.halfcar import half_car
from vehicle.road import RandomRoad, wheel_inputs

log = logging.getLogger(__name__)

DATA = Path(__file__).parent / "data"
CASES = ["pang2019_I", "pang2019_II"]
N_INDEPENDENT = 120_000
N_SEQUENTIAL = 100_000
N_HYPOTHESIS = 3_000
RUN_S = 20.0
DELAY_SAMPLES = 7          # actuator delay 7 ms, inside the certified [5, 10] ms
ROAD_SEED = 20190845

HARNESS = r"""
#include <stddef.h>
#include <stdint.h>
#include "suspension_ctrl.h"

/* Test harness only (never part of the generated code): n commands on one state.
 * cmd bit 2: first load the state from eta_in/force_in/mode_in[k]; cmd & 3: 0 step, 1 fail_safe, 2 init.
 * After each command: the returned mode, the output forces and the whole state are recorded. */
void harness_run(suspension_ctrl_state_t *st, uint32_t n, const uint8_t *cmd, const int32_t *in,
                 const int32_t *eta_in, const int16_t *force_in, const uint8_t *mode_in,
                 uint8_t *mode_out, int16_t *force_out, int32_t *eta_out, int16_t *sforce_out, uint8_t *smode_out);

void harness_run(suspension_ctrl_state_t *st, uint32_t n, const uint8_t *cmd, const int32_t *in,
                 const int32_t *eta_in, const int16_t *force_in, const uint8_t *mode_in,
                 uint8_t *mode_out, int16_t *force_out, int32_t *eta_out, int16_t *sforce_out, uint8_t *smode_out)
{
    size_t k;
    int i;

    for (k = 0; k < (size_t)n; k++) {
        int16_t f[SUSPENSION_CTRL_N_FORCE] = { 0, 0 };
        uint8_t mode;
        unsigned int c = cmd[k];

        if ((c & 4u) != 0u) {
#if SUSPENSION_CTRL_N_ETA > 0
            for (i = 0; i < SUSPENSION_CTRL_N_ETA; i++) {
                st->eta[i] = eta_in[k * (size_t)SUSPENSION_CTRL_N_ETA + (size_t)i];
            }
#else
            (void)eta_in;
#endif
            for (i = 0; i < SUSPENSION_CTRL_N_FORCE; i++) {
                st->force[i] = force_in[k * 2u + (size_t)i];
            }
            st->mode = mode_in[k];
        }
        if ((c & 3u) == 0u) {
            mode = suspension_ctrl_step(st, &in[k * (size_t)SUSPENSION_CTRL_N_IN], f);
        } else if ((c & 3u) == 1u) {
            mode = suspension_ctrl_fail_safe(st, f);
        } else {
            suspension_ctrl_init(st);
            mode = st->mode;
            f[0] = st->force[0];
            f[1] = st->force[1];
        }
        mode_out[k] = mode;
        for (i = 0; i < SUSPENSION_CTRL_N_FORCE; i++) {
            force_out[k * 2u + (size_t)i] = f[i];
            sforce_out[k * 2u + (size_t)i] = st->force[i];
        }
#if SUSPENSION_CTRL_N_ETA > 0
        for (i = 0; i < SUSPENSION_CTRL_N_ETA; i++) {
            eta_out[k * (size_t)SUSPENSION_CTRL_N_ETA + (size_t)i] = st->eta[i];
        }
#else
        (void)eta_out;
#endif
        smode_out[k] = st->mode;
    }
}
"""

EDGES = np.array([INT32_MIN, INT32_MIN + 1, -(1 << 30), -65536, -2, -1, 0, 1, 2, 65535, 1 << 30, INT32_MAX - 1,
                  INT32_MAX], dtype=np.int64)


# ---- builds ---------------------------------------------------------------------------------------

def _design(cfg, case: str) -> FixedPointDesign:
    return design_from_artifact(read_gain(DATA / f"gain_{case}.json"), cfg.controller.Ts, cfg.vehicle.preview_delay,
                                cfg.design.umax)


@pytest.fixture(scope="module", params=CASES)
def design(request, cfg):
    return _design(cfg, request.param)


class Harness:
    """The compiled C with the batch entry point, and a CCore on the same library."""

    def __init__(self, lib_path: Path, design: FixedPointDesign) -> None:
        self.core = CCore(lib_path, design)
        self.design = design
        lib = self.core.lib
        P = ctypes.POINTER
        lib.harness_run.restype = None
        lib.harness_run.argtypes = [P(self.core.State), ctypes.c_uint32, P(ctypes.c_uint8), P(ctypes.c_int32),
                                    P(ctypes.c_int32), P(ctypes.c_int16), P(ctypes.c_uint8), P(ctypes.c_uint8),
                                    P(ctypes.c_int16), P(ctypes.c_int32), P(ctypes.c_int16), P(ctypes.c_uint8)]
        self.lib = lib

    def run(self, cmd, inputs, eta_in=None, force_in=None, mode_in=None, state: ReplicaState | None = None):
        """Run the commands; returns (mode, force, eta, state_force, state_mode) arrays."""
        d = self.design
        n = len(cmd)
        ne = max(d.n_eta, 1)
        cmd = np.ascontiguousarray(cmd, dtype=np.uint8)
        inputs = np.ascontiguousarray(inputs, dtype=np.int32).reshape(n, d.n_in)
        eta_in = np.ascontiguousarray(np.zeros((n, ne)) if eta_in is None else eta_in, dtype=np.int32)
        force_in = np.ascontiguousarray(np.zeros((n, 2)) if force_in is None else force_in, dtype=np.int16)
        mode_in = np.ascontiguousarray(np.zeros(n) if mode_in is None else mode_in, dtype=np.uint8)
        mode = np.zeros(n, np.uint8)
        force = np.zeros((n, 2), np.int16)
        eta = np.zeros((n, ne), np.int32)
        sforce = np.zeros((n, 2), np.int16)
        smode = np.zeros(n, np.uint8)
        if state is not None:
            self.core.load_state(state)
        else:
            self.core.init()

        def p(a, t):
            return a.ctypes.data_as(ctypes.POINTER(t))
        self.lib.harness_run(ctypes.byref(self.core.struct), n, p(cmd, ctypes.c_uint8), p(inputs, ctypes.c_int32),
                             p(eta_in, ctypes.c_int32), p(force_in, ctypes.c_int16), p(mode_in, ctypes.c_uint8),
                             p(mode, ctypes.c_uint8), p(force, ctypes.c_int16), p(eta, ctypes.c_int32),
                             p(sforce, ctypes.c_int16), p(smode, ctypes.c_uint8))
        return mode, force, eta[:, :d.n_eta], sforce, smode


def _build(design: FixedPointDesign, out: Path, patch=None) -> Harness:
    return Harness(render_and_build(design, out, patch=patch, extra_sources={"harness.c": HARNESS}), design)


@pytest.fixture(scope="module")
def harness(design, tmp_path_factory):
    return _build(design, tmp_path_factory.mktemp(f"c_{design.gain_name}"))


def bump_constant(name: str, delta: int = 1):
    """A patch for :func:`render_and_build`: the header's ``#define name (INT32_C(v))`` becomes ``v + delta``."""
    pat = re.compile(rf"^(#define {name} \(INT32_C\()(-?\d+)(\)\))", re.M)

    def patch(files):
        files = dict(files)
        h = files["suspension_ctrl.h"]
        new, n = pat.subn(lambda m: f"{m.group(1)}{int(m.group(2)) + delta}{m.group(3)}", h)
        assert n == 1, f"{name} not found in the header"
        files["suspension_ctrl.h"] = new
        return files
    return patch


# ---- vectors --------------------------------------------------------------------------------------

def _tie_vectors(d: FixedPointDesign, rng: np.random.Generator, n: int) -> np.ndarray:
    """Inputs where a force row's accumulator is exactly (m + 1/2) 2^s (a rounding tie), eta = 0."""
    out = []
    tries = 0
    while len(out) < n and tries < 50 * n:
        tries += 1
        row = d.gain_rows[tries % 2]
        j1, j2 = (int(v) for v in rng.choice(8, 2, replace=False))
        c1, c2 = row.coeffs[j1], row.coeffs[j2]
        g, a, b = _egcd(c1, c2)
        m = int(rng.integers(-d.umax_raw - 20, d.umax_raw + 20))
        target = (2 * m + 1) << (row.shift - 1)
        if target % g:
            continue
        a, b = a * (target // g), b * (target // g)
        # general solution a + t c2/g, b - t c1/g: take the t that makes |a| smallest
        t = -round(a / (c2 // g))
        a, b = a + t * (c2 // g), b - t * (c1 // g)
        if INT32_MIN <= a <= INT32_MAX and INT32_MIN <= b <= INT32_MAX:
            v = [0] * d.n_in
            v[j1], v[j2] = a, b
            assert sum(c * x for c, x in zip(row.coeffs, v)) == target
            out.append(v)
    return np.array(out, dtype=np.int64).reshape(-1, d.n_in)


def _egcd(a: int, b: int) -> tuple[int, int, int]:
    """(g, x, y) with a x + b y = g = gcd(a, b) > 0."""
    x0, y0, x1, y1 = 1, 0, 0, 1
    while b:
        q, a, b = a // b, b, a % b
        x0, x1 = x1, x0 - q * x1
        y0, y1 = y1, y0 - q * y1
    if a < 0:
        a, x0, y0 = -a, -x0, -y0
    return a, x0, y0


def make_inputs(d: FixedPointDesign, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` raw input vectors, a mix of: physical envelope, anywhere in int32, range edges (int32 and
    the DBC / plausibility limits), near saturation, small values with sign changes, rounding ties."""
    lsb = np.asarray(d.input_lsb)
    env = np.array([0.1, 0.1, 3, 3, 0.02, 0.02, 3, 3, 3]) / lsb
    plaus = np.array([PLAUSIBLE_RAW[s][1] for s in d.input_signals], dtype=np.int64)
    kinds = rng.integers(0, 7, n)
    out = np.empty((n, d.n_in), dtype=np.int64)
    for kind in range(7):
        idx = np.flatnonzero(kinds == kind)
        m = idx.size
        if kind == 0:
            v = np.rint(rng.uniform(-1, 1, (m, d.n_in)) * env)
        elif kind == 1:
            v = rng.integers(INT32_MIN, INT32_MAX, (m, d.n_in), endpoint=True)
        elif kind == 2:
            v = rng.choice(EDGES, (m, d.n_in))
        elif kind == 3:  # plausibility-envelope and DBC ends, +-1
            v = plaus * rng.choice([-1, 1], (m, d.n_in)) + rng.integers(-1, 2, (m, d.n_in))
            v = np.where(rng.random((m, d.n_in)) < 0.3, rng.choice([INT32_MIN, INT32_MAX], (m, d.n_in)), v)
        elif kind == 4:  # scaled so that the front force lands within a few LSB of +-umax
            dirn = rng.uniform(-1, 1, (m, d.n_in)) * env
            k = np.array(d.gain_rows[0].coeffs[:8], dtype=float) / 2.0 ** d.gain_rows[0].shift
            u = dirn[:, :8] @ k
            target = rng.choice([-1, 1], m) * (d.umax_raw + rng.integers(-3, 4, m))
            scale = np.where(np.abs(u) > 1e-9, target / np.where(np.abs(u) > 1e-9, u, 1.0), 0.0)
            v = np.clip(np.rint(dirn * scale[:, None]), INT32_MIN, INT32_MAX)
        elif kind == 5:  # small values: signs change from vector to vector
            v = rng.integers(-3000, 3001, (m, d.n_in)) * rng.choice([1, 1000, 100000], (m, 1))
        else:
            t = _tie_vectors(d, rng, m)
            v = np.vstack([t, rng.integers(-100, 101, (m - t.shape[0], d.n_in))]) if t.shape[0] < m else t
        out[idx] = v.astype(np.int64)
    return out


def make_states(d: FixedPointDesign, n: int, rng: np.random.Generator, inputs: np.ndarray | None = None):
    """Random states: eta within half its proven bound (reachable magnitudes; edges 0 / +-bound/2 too),
    any int16 force, any mode.  Rows of ``inputs`` that are exact rounding ties (with eta = 0) get
    eta = 0 and mode ACTIVE, so that the tie reaches the rounding."""
    if d.n_eta:
        half = np.array(d.eta_bound, dtype=np.int64) // 2
        eta = rng.integers(-half, half, (n, d.n_eta), endpoint=True)
        r = rng.random((n, 1))
        eta = np.where(r < 0.5, rng.integers(-(1 << 24), 1 << 24, (n, d.n_eta), endpoint=True), eta)  # physical
        eta = np.where(r > 0.9, rng.choice([-1, 0, 1], (n, d.n_eta)) * half, eta)                     # edges
    else:
        eta = np.zeros((n, 1), dtype=np.int64)
    force = rng.integers(-(1 << 15), (1 << 15) - 1, (n, 2), endpoint=True)
    small = rng.random(n) < 0.5
    force[small] = rng.integers(-d.umax_raw, d.umax_raw, (int(small.sum()), 2), endpoint=True)
    mode = rng.choice([0, 1, 2], n, p=[0.3, 0.5, 0.2])
    if inputs is not None:
        tie = np.zeros(n, dtype=bool)
        for row in d.gain_rows:  # exact in int64: the accumulator bound of the row
            acc = inputs[:, :8] @ np.array(row.coeffs[:8], dtype=np.int64)
            tie |= (acc + (1 << (row.shift - 1))) % (1 << row.shift) == 0
        eta[tie] = 0
        mode[tie] = 1
    return eta, force, mode


def _worst_road(d: FixedPointDesign, i: int, steps: int) -> np.ndarray:
    ne = d.n_eta
    Aq = np.array([[r.coeffs[j] / 2.0 ** r.shift for j in range(ne)] for r in d.filter_rows])
    P = np.array([r.coeffs[ne] / 2.0 ** r.shift for r in d.filter_rows])
    h = np.zeros(steps)
    for k in range(steps):
        h[k] = P[i]
        P = Aq @ P
    return np.where(h[::-1] >= 0, INT32_MAX, INT32_MIN)


def replica_run(rep: Replica, cmd, inputs, eta_in=None, force_in=None, mode_in=None):
    """The same commands on the replica; returns the arrays Harness.run returns."""
    n = len(cmd)
    d = rep.design
    mode = np.zeros(n, np.int64)
    force = np.zeros((n, 2), np.int64)
    eta = np.zeros((n, d.n_eta), np.int64)
    sforce = np.zeros((n, 2), np.int64)
    smode = np.zeros(n, np.int64)
    rows = inputs.tolist()
    etas = eta_in.tolist() if eta_in is not None else None
    forces = force_in.tolist() if force_in is not None else None
    modes = mode_in.tolist() if mode_in is not None else None
    for k, c in enumerate(cmd.tolist()):
        if c & 4:
            rep.load_state(ReplicaState(tuple(etas[k][:d.n_eta]), tuple(forces[k]), CtrlMode(modes[k])))
        op = c & 3
        if op == 0:
            m, f = rep.step(rows[k])
        elif op == 1:
            m, f = rep.fail_safe()
        else:
            rep.init()
            m, f = rep.mode, rep.force
        mode[k] = m
        force[k] = f
        if d.n_eta:
            eta[k] = rep.eta
        sforce[k] = rep.force
        smode[k] = rep.mode
    return mode, force, eta, sforce, smode


def mismatches(a, b) -> int:
    """Number of commands where any output or state field differs."""
    bad = np.zeros(len(a[0]), dtype=bool)
    for x, y in zip(a, b):
        x = np.asarray(x, np.int64).reshape(len(bad), -1)
        y = np.asarray(y, np.int64).reshape(len(bad), -1)
        bad |= np.any(x != y, axis=1)
    return int(bad.sum())


# ---- (a) C vs replica ----------------------------------------------------------------------------

def test_replica_step_is_reference_step_on_its_state(design):
    """Replica.step carries eta and force exactly as codegen.fxstep.reference_step computes them."""
    from codegen.fxstep import reference_step
    rng = np.random.default_rng(1)
    a = Replica(design)
    eta = [0] * design.n_eta
    for v in make_inputs(design, 5000, rng).tolist():
        _, us, eta = reference_step(design, eta, v)
        assert a.step(v) == (CtrlMode.ACTIVE, us)
        assert a.eta == tuple(eta) and a.force == us


def test_c_and_replica_agree_on_independent_vectors(design, harness):
    """> 10^5 single steps from random states (any mode), inputs over the whole int32 range."""
    rng = np.random.default_rng(5)
    n = N_INDEPENDENT
    inputs = make_inputs(design, n, rng)
    eta, force, mode = make_states(design, n, rng, inputs)
    cmd = np.full(n, 4, dtype=np.uint8)  # load state, then step
    cmd[rng.random(n) < 0.05] = 5        # load state, then fail_safe
    c_out = harness.run(cmd, inputs, eta, force, mode)
    r_out = replica_run(Replica(design), cmd, inputs, eta, force, mode)
    assert mismatches(c_out, r_out) == 0
    # the vectors really cover saturation, both signs, every mode and the ramp
    f = c_out[1].astype(np.int64)
    assert np.sum(np.abs(f) == design.umax_raw) > n // 10
    assert np.sum(f > 0) > n // 10 and np.sum(f < 0) > n // 10
    assert set(np.unique(c_out[0]).tolist()) == {1, 2}
    act = (c_out[0] == 1)
    assert np.sum(act & (np.abs(f[:, 0]) < design.umax_raw)) > n // 10
    if design.n_eta:
        assert np.all(np.abs(c_out[2].astype(np.int64)) <= np.array(design.eta_bound))


def test_c_and_replica_agree_on_a_carried_state_sequence(design, harness):
    """10^5 commands on one carried state: steps on mixed inputs, fail-safe episodes, re-inits."""
    rng = np.random.default_rng(6)
    n = N_SEQUENTIAL
    inputs = make_inputs(design, n, rng)
    cmd = np.zeros(n, dtype=np.uint8)
    r = rng.random(n)
    cmd[r < 0.03] = 1
    cmd[r < 0.005] = 2
    # worst-case +-2^31 road sequences (sign of the filter's impulse response, as in
    # codegen.fxstep.filter_bound_check) drive each filter state to near its proven bound
    for i, a in enumerate((10_000, 20_000)[:design.n_eta]):
        inputs[a:a + 4000, design.road_index] = _worst_road(design, i, 4000)
        cmd[a - 1] = 2  # init (leaves FAIL_SAFE), then 4000 steps
        cmd[a:a + 4000] = 0
    c_out = harness.run(cmd, inputs)
    r_out = replica_run(Replica(design), cmd, inputs)
    assert mismatches(c_out, r_out) == 0
    assert set(np.unique(c_out[4]).tolist()) == {0, 1, 2}
    if design.n_eta:  # each filter state came within 1 % of its proven bound
        peak = np.max(np.abs(c_out[2].astype(np.int64)), axis=0)
        assert np.all(peak >= 0.99 * np.array(design.eta_bound)), (peak, design.eta_bound)


INT32 = st.integers(INT32_MIN, INT32_MAX)


@pytest.mark.parametrize("case", CASES)
@seed(20240605)
@settings(max_examples=N_HYPOTHESIS, derandomize=True, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_c_and_replica_agree_hypothesis(case, data, cfg, tmp_path_factory):
    h = _hyp_harness(case, cfg, tmp_path_factory)
    d = h.design
    inputs = data.draw(st.lists(st.one_of(INT32, st.sampled_from(EDGES.tolist()), st.integers(-70_000, 70_000)),
                                min_size=d.n_in, max_size=d.n_in))
    eta = tuple(data.draw(st.lists(st.integers(-(b // 2), b // 2), min_size=1, max_size=1))[0] for b in d.eta_bound)
    force = tuple(data.draw(st.lists(st.integers(-(1 << 15), (1 << 15) - 1), min_size=2, max_size=2)))
    mode = data.draw(st.sampled_from(list(CtrlMode)))
    steps = data.draw(st.integers(1, 3))
    s0 = ReplicaState(eta, force, mode)
    rep, core = Replica(d), h.core
    rep.load_state(s0)
    core.load_state(s0)
    for _ in range(steps):
        assert core.step(inputs) == rep.step(inputs)
        assert core.state == rep.state


_HYP: dict[str, Harness] = {}


def _hyp_harness(case: str, cfg, tmp_path_factory) -> Harness:
    if case not in _HYP:
        d = _design(cfg, case)
        _HYP[case] = _build(d, tmp_path_factory.mktemp(f"hyp_{case}"))
    return _HYP[case]


def test_one_lsb_change_of_a_generated_constant_is_detected(design, harness, tmp_path):
    """K[0][3] + 1 in the rendered header: the same comparison as above fails.

    The change moves the front-force accumulator by ``BodyVelR`` raw units, i.e. by ``in_3 * 2^-K_SHIFT_0``
    force LSB (2^-41 for Controller I): it shows where that crosses a rounding boundary, which the
    exact-tie vectors and the full-range inputs provoke; with physical inputs alone (|in_3| ~ 1e7) it
    would show once in ~2e5 steps.
    """
    mutant = _build(design, tmp_path / "mutant", patch=bump_constant("SUSPENSION_CTRL_K_0_3", +1))
    harness.core.init()
    assert mutant.core.state == harness.core.state  # same layout, same init
    rng = np.random.default_rng(5)
    n = N_INDEPENDENT
    inputs = make_inputs(design, n, rng)
    eta, force, mode = make_states(design, n, rng, inputs)
    cmd = np.full(n, 4, dtype=np.uint8)
    r_out = replica_run(Replica(design), cmd, inputs, eta, force, mode)
    assert mismatches(harness.run(cmd, inputs, eta, force, mode), r_out) == 0
    bad = mismatches(mutant.run(cmd, inputs, eta, force, mode), r_out)
    log.info("%s: K[0][3] + 1 detected on %d of %d vectors", design.gain_name, bad, n)
    assert bad > 0


# ---- closed loop ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class SampledPlant:
    """The nominal half-car, ZOH-sampled at Ts, with an input delay of an integer number of samples."""

    Phi: np.ndarray
    Gw: np.ndarray
    Gu: np.ndarray
    Cacc: np.ndarray
    Dacc: np.ndarray
    Ts: float
    delay_samples: int
    speed: float
    wheelbase: float

    @classmethod
    def from_config(cls, cfg, Ts: float, delay_samples: int = DELAY_SAMPLES) -> SampledPlant:
        car = half_car(cfg.vehicle, zmax=cfg.design.zmax, umax=cfg.design.umax)
        Phi, G = zoh(car.A, np.hstack([car.B1, car.B2]), Ts)
        return cls(Phi, G[:, :2].copy(), G[:, 2:].copy(), car.Cacc, car.Dacc, Ts, delay_samples,
                   cfg.vehicle.speed, cfg.vehicle.wheelbase)


def road_velocities(plant: SampledPlant, duration: float, seed_: int = ROAD_SEED) -> np.ndarray:
    """ISO 8608 class B at the configured speed (45 km/h): [dzrf, dzrr] at every sample, (N, 2)."""
    road = RandomRoad.generate("B", speed=plant.speed, duration=duration + 1.0, seed=seed_)
    t = np.arange(int(round(duration / plant.Ts))) * plant.Ts
    w = wheel_inputs(road, t, plant.wheelbase)
    return w.W


@dataclass(frozen=True)
class LoopResult:
    u: np.ndarray            # (N, 2) commanded force, N
    acc: np.ndarray          # (N,) heave acceleration d2zc, m/s^2
    raw: np.ndarray          # (N, 9) sensor integers fed to the controller
    u_float_shadow: np.ndarray | None
    shadow_mismatch_steps: int


def _sense(x: np.ndarray, dzrf: float, lsb: np.ndarray) -> list[int]:
    v = np.rint(np.append(x, dzrf) / lsb)
    return [int(min(INT32_MAX, max(INT32_MIN, e))) for e in v]


def closed_loop(plant: SampledPlant, design: FixedPointDesign, W: np.ndarray, controller, *, shadow=None,
                float_shadow: FloatController | None = None, fail_safe_at: tuple[int, int] | None = None) -> LoopResult:
    """Run the sampled plant with ``controller`` (Replica / CCore: raw integers in, raw forces out, or a
    FloatController: exact float states in).  ``shadow`` (a core) gets the same raw inputs and is compared
    step by step (outputs and state); ``float_shadow`` is evaluated on the same raw inputs with its own filter.
    ``fail_safe_at = (k0, k1)``: fail-safe from step k0, re-init (the loop's recovery) at k1."""
    n = W.shape[0]
    m = plant.delay_samples
    lsb = np.asarray(design.input_lsb)
    flsb = design.force_lsb
    x = np.zeros(8)
    hist = np.zeros((n + m + 1, 2))
    u_out = np.zeros((n, 2))
    acc = np.zeros(n)
    raws = np.zeros((n, design.n_in), dtype=np.int64)
    fshadow = np.zeros((n, 2)) if float_shadow is not None else None
    is_float = isinstance(controller, FloatController)
    controller.reset() if is_float else controller.init()
    if shadow is not None:
        shadow.init()
    mism = 0
    for k in range(n):
        raw = _sense(x, W[k, 0], lsb)
        raws[k] = raw
        if is_float:
            u = controller.step(x, W[k, 0])
        else:
            if fail_safe_at is not None and fail_safe_at[0] <= k < fail_safe_at[1]:
                _, f = controller.fail_safe()
                if shadow is not None:
                    _, fs = shadow.fail_safe()
            else:
                if fail_safe_at is not None and k == fail_safe_at[1]:
                    controller.init()
                    if shadow is not None:
                        shadow.init()
                _, f = controller.step(raw)
                if shadow is not None:
                    _, fs = shadow.step(raw)
            if shadow is not None and (fs != f or shadow.state != controller.state):
                mism += 1
            u = np.array(f, dtype=float) * flsb
        if float_shadow is not None:
            fshadow[k] = float_shadow.step_raw(raw)
        hist[k + m] = u
        ua = hist[k]
        u_out[k] = u
        acc[k] = plant.Cacc[0] @ x + plant.Dacc[0] @ ua
        x = plant.Phi @ x + plant.Gw @ W[k] + plant.Gu @ ua
    return LoopResult(u_out, acc, raws, fshadow, mism)


@pytest.fixture(scope="module")
def plant(cfg, design):
    return SampledPlant.from_config(cfg, design.Ts)


@pytest.fixture(scope="module")
def road(plant):
    return road_velocities(plant, RUN_S)


def test_c_and_replica_agree_over_closed_loop_runs(design, harness, plant, road):
    """20 s class-B closed loop driven by the replica, the C shadowing it on the same sensor integers:
    identical at every step; then the same with the C driving, and a fail-safe + re-init episode."""
    res = closed_loop(plant, design, road, Replica(design), shadow=harness.core)
    assert res.shadow_mismatch_steps == 0
    res_c = closed_loop(plant, design, road[:5000], harness.core, shadow=Replica(design), fail_safe_at=(2000, 2300))
    assert res_c.shadow_mismatch_steps == 0
    np.testing.assert_array_equal(res_c.u[:2000], res.u[:2000])
    assert np.all(res_c.u[2200:2300] == 0.0)
    assert np.max(np.abs(res.u)) > 100.0  # the road really moves the actuators


def _per_step_bound(design: FixedPointDesign, raws: np.ndarray) -> np.ndarray:
    lsb = np.asarray(design.input_lsb)
    peak = np.max(np.abs(raws), axis=0) * lsb
    return output_error_bound(design, x_abs_max=peak[:8], road_abs_max=float(peak[8]))


def _fixed_vs_float(plant, design, road, rounding=None):
    rep = Replica(design) if rounding is None else Replica(design, rounding=rounding)
    res = closed_loop(plant, design, road, rep, float_shadow=FloatController.from_design(design))
    err = np.abs(res.u - res.u_float_shadow)
    return res, err, _per_step_bound(design, res.raw)


def test_replica_within_the_format_error_bound_of_float(design, plant, road):
    """(c) at every step of a 20 s class-B run, on the same plant-state sequence."""
    res, err, bound = _fixed_vs_float(plant, design, road)
    log.info("%s: max |u_fixed - u_float| = %s N, bound %s N", design.gain_name, err.max(axis=0), bound)
    assert np.all(err <= bound), (err.max(axis=0), bound)
    assert np.all(bound < 0.1)  # about half a force LSB: the bound is tight, not vacuous
    assert err.max() > 0.02     # and the fixed point really is quantised
    assert np.max(np.abs(res.u)) > 100.0


def test_closed_loop_rms_of_heave_acceleration_within_one_percent(design, plant, road):
    """(c) two separate closed loops, replica (integers) vs float (no quantisation at all)."""
    fixed = closed_loop(plant, design, road, Replica(design))
    flt = closed_loop(plant, design, road, FloatController.from_design(design))
    r_fix, r_flt = float(np.sqrt(np.mean(fixed.acc ** 2))), float(np.sqrt(np.mean(flt.acc ** 2)))
    log.info("%s: RMS d2zc fixed %.6f, float %.6f m/s^2", design.gain_name, r_fix, r_flt)
    assert r_flt > 0.1
    assert abs(r_fix - r_flt) <= 0.01 * r_flt


@pytest.mark.parametrize("rule", [floor_shift, truncate_shift], ids=["floor", "truncate"])
def test_another_rounding_rule_fails_the_checks(design, plant, road, harness, rule):
    """A replica that shifts with floor / truncation instead of round-half-away violates the per-step
    bound of (c) and disagrees with the C in (a)."""
    _, err, bound = _fixed_vs_float(plant, design, road[:5000], rounding=rule)
    assert np.any(err > bound), (err.max(axis=0), bound)
    rng = np.random.default_rng(9)
    inputs = make_inputs(design, 5000, rng)
    cmd = np.zeros(5000, dtype=np.uint8)
    assert mismatches(harness.run(cmd, inputs), replica_run(Replica(design, rounding=rule), cmd, inputs)) > 100


@pytest.mark.slow
def test_controller_III_from_a_fresh_synthesis_agrees(built, cfg, tmp_path):
    """Controller III (the session's fresh synthesis): C vs replica on 10^5 vectors, and the bound of (c)."""
    _, arts = built
    art, _ = arts["III"]
    d = design_from_artifact(art, cfg.controller.Ts, cfg.vehicle.preview_delay, cfg.design.umax)
    h = _build(d, tmp_path / "c")
    rng = np.random.default_rng(7)
    n = 100_000
    inputs = make_inputs(d, n, rng)
    eta, force, mode = make_states(d, n, rng, inputs)
    cmd = np.full(n, 4, dtype=np.uint8)
    assert mismatches(h.run(cmd, inputs, eta, force, mode), replica_run(Replica(d), cmd, inputs, eta, force, mode)) == 0
    plant = SampledPlant.from_config(cfg, d.Ts)
    _, err, bound = _fixed_vs_float(plant, d, road_velocities(plant, RUN_S))
    assert np.all(err <= bound), (err.max(axis=0), bound)
