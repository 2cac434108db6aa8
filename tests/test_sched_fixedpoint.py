"""The speed-scheduled fixed-point controller: one format for the whole table, the integer interpolation rule,
the proofs (overflow, the filter state bound, the output error vs the float schedule law), bumpless speed changes,
the generated C bit-exact with the replica on 10^5 vectors with speed changes, and the export.

The schedules are built from ``tests/data/gain_pang2019_I.json`` with K scaled per grid point and the preview
delay L / v of each point (as tests/test_schedule_file.py does): no synthesis runs here.
"""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest

from can_bus.fingerprint import dbc_record
from codegen.fixedpoint import INPUT_ABS_MAX, INT32_MAX, INT64_MAX
from codegen.fxstep import reference_step
from codegen.sched_step import BatchScheduledStep, coefficients_at, eta_bound_check, schedule_weight, scheduled_step
from codegen.schedule import W_ONE, design_scheduled, point_design, scheduled_output_error_bound
from firmware_model.sched_replica import ScheduledCCore, ScheduledFloatLaw, ScheduledReplica
from suspension_core.errors import FixedPointError
from synthesis.artifact import read_gain, write_gain
from synthesis.schedule import GainSchedule, SchedulePoint, interpolation_weights, read_schedule, write_schedule

DATA = Path(__file__).parent / "data"
SPEEDS = (20.0, 35.0, 50.0, 65.0, 80.0, 100.0, 130.0)
#: physical ranges of the random states (SI): deflections, velocities, tyre deflections, wheel velocities
X_RANGE = (0.1, 0.1, 1.0, 1.0, 0.03, 0.03, 2.0, 2.0)
ROAD_RANGE = 2.0


def make_schedule(folder: Path, speeds=SPEEDS, spec_hash: str = "0" * 64, wheelbase: float = 2.8) -> Path:
    """A schedule.json of gains derived from the test gain (K scaled per point), made for the current DBC."""
    base = dataclasses.replace(read_gain(DATA / "gain_pang2019_I.json"), dbc=dbc_record())
    points = []
    for k, v in enumerate(speeds):
        art = dataclasses.replace(base, K=base.K * (1.0 + 0.3 * np.sin(k)), name=f"v{v:g}")
        rel = f"v{v:g}/gain.json"
        write_gain(folder / rel, art)
        points.append(SchedulePoint(v, wheelbase / (v / 3.6), read_gain(folder / rel), rel))
    sched = GainSchedule("pang2019_I-sched", "I", "ride", spec_hash, wheelbase, (speeds[0], speeds[-1]),
                         tuple(points), check={"passed": True}, dbc=dbc_record(), versions={})
    return write_schedule(folder / "schedule.json", sched)


@pytest.fixture(scope="module")
def sched(tmp_path_factory):
    return read_schedule(make_schedule(tmp_path_factory.mktemp("sched")))


@pytest.fixture(scope="module")
def design(sched):
    return design_scheduled(sched, Ts=1e-3, umax=1500.0)


@pytest.fixture(scope="module")
def core(design, tmp_path_factory):
    return ScheduledCCore.build(design, tmp_path_factory.mktemp("schedc"))


def raw_inputs(rng, n, design, full_range_share=0.1):
    """Random raw sensor integers: mostly physical (uniform in X_RANGE / ROAD_RANGE), some over the whole int32."""
    lsb = np.asarray(design.input_lsb)
    lim = np.array([*X_RANGE, ROAD_RANGE]) / lsb
    x = np.round(rng.uniform(-1, 1, (n, 9)) * lim).astype(np.int64)
    full = rng.random(n) < full_range_share
    x[full] = rng.integers(-(1 << 31), 1 << 31, (int(full.sum()), 9))
    return x


def speed_sequence(rng, n, design):
    """Raw speeds with random walks, ramps across the grid, jumps anywhere in uint16 and holds outside the grid."""
    out = np.empty(n, dtype=np.int64)
    v, k = 3000, 0
    while k < n:
        kind = rng.integers(0, 4)
        m = int(min(n - k, rng.integers(50, 2000)))
        if kind == 0:      # random walk
            seg = v + np.cumsum(rng.integers(-40, 41, m))
        elif kind == 1:    # ramp across grid points
            seg = np.linspace(v, rng.integers(0, 16000), m).round()
        elif kind == 2:    # jumps anywhere (corrupt or emulated speeds)
            seg = rng.integers(0, 65536, m)
        else:              # held outside the grid
            seg = np.full(m, rng.choice([0, 1, 1999, 13001, 20000, 65535]))
        seg = np.clip(seg, 0, 65535).astype(np.int64)
        out[k:k + m] = seg
        v = int(seg[-1])
        k += m
    return out


# ---- formats and proofs --------------------------------------------------------------------------------

def test_one_format_for_the_whole_table(design):
    d = design
    assert d.n_points == len(SPEEDS) and d.speed_raw == tuple(round(v * 100) for v in SPEEDS)
    for tab, shifts, accs, width in ((d.gain_coeffs, d.gain_shift, d.gain_acc_bound, 10),
                                     (d.filter_coeffs, d.filter_shift, d.filter_acc_bound, 3)):
        C = np.asarray(tab, dtype=object)
        assert C.shape == (d.n_points, 2, width)
        assert max(abs(int(c)) for c in C.ravel()) <= INT32_MAX
        for r in range(2):
            env = [max(abs(int(C[p, r, j])) for p in range(d.n_points)) for j in range(width)]
            assert accs[r] == sum(e * INPUT_ABS_MAX for e in env) + (1 << (shifts[r] - 1)) <= INT64_MAX
    # each grid point's integers are its own real coefficients quantised at the common shift
    for p in range(d.n_points):
        for r in range(2):
            got = np.asarray(d.gain_coeffs[p][r], float) / 2.0 ** d.gain_shift[r]
            np.testing.assert_allclose(got, d.gain_ideal[p, r], rtol=0, atol=2.0 ** -d.gain_shift[r])
    assert all(0 < b <= INT32_MAX for b in d.eta_bound)
    assert d.proof_gain < 1 and max(d.weight_error) < 2.0 ** -15


def test_weight_rule_is_the_float_rule_to_within_its_error(design):
    """Every raw speed of the uint16 range: the segment is interpolation_weights' and |W/2^16 - w| <= the
    per-segment weight error the design records (which the output error bound uses)."""
    raw = np.arange(65536)
    seg, w = BatchScheduledStep(design).weights(raw)
    for v in list(range(0, 65536, 7)) + list(design.speed_raw) + [g + 1 for g in design.speed_raw]:
        i, wf = interpolation_weights(design.speeds_kmh, v * design.speed_lsb)
        assert (int(seg[v]), int(w[v])) == schedule_weight(design, v)
        assert int(seg[v]) == i, v
        assert abs(int(w[v]) / W_ONE - wf) <= design.weight_error[i] + 1e-12, v
    assert w.min() == 0 and w.max() == W_ONE
    assert int(w[0]) == 0 and int(w[65535]) == W_ONE and int(seg[65535]) == design.n_points - 2


def test_interpolated_coefficients_lie_between_their_end_points(design):
    raw = np.arange(0, 65536, 3)
    seg, _ = BatchScheduledStep(design).weights(raw)
    g, f = BatchScheduledStep(design).coefficients(raw)
    for tab, got in ((np.asarray(design.gain_coeffs), g), (np.asarray(design.filter_coeffs), f)):
        lo = np.minimum(tab[seg], tab[seg + 1])
        hi = np.maximum(tab[seg], tab[seg + 1])
        assert ((got >= lo) & (got <= hi)).all()
    # and the scalar rule (the replica's) gives the same integers
    for v in (0, 2000, 2001, 2750, 3499, 3500, 9999, 13000, 40000):
        gs, fs = coefficients_at(design, v)
        k = int(np.searchsorted(raw, v))
        if raw[k] == v:
            assert np.array_equal(np.asarray(gs), g[k]) and np.array_equal(np.asarray(fs), f[k])


def test_at_a_grid_speed_the_step_is_the_fixed_speed_step_of_that_point(design):
    rng = np.random.default_rng(3)
    for p in range(design.n_points):
        fx = point_design(design, p)
        for x in raw_inputs(rng, 200, design).tolist():
            eta = [int(v) for v in rng.integers(-design.eta_bound[0], design.eta_bound[0], 1)] + \
                  [int(v) for v in rng.integers(-design.eta_bound[1], design.eta_bound[1], 1)]
            u, us, e = scheduled_step(design, eta, x, design.speed_raw[p])
            ru, rus, re_ = reference_step(fx, eta, x)
            # arbitrary (unreachable) states and road values may leave the proven bound: the clamp
            assert (u, us) == (ru, rus) and e == tuple(max(-b, min(b, v)) for v, b in zip(re_, design.eta_bound))


@pytest.mark.parametrize("where", ["first", "mid-segment", "last", "above"])
def test_filter_bound_holds_against_the_worst_road_at_constant_speed(design, where):
    """The worst-case sign sequence of RoadVelF = +-2^31 at a constant speed reaches at most the proven bound
    (and the proof is not loose by orders of magnitude: the peak over components is at least 1/4 of it)."""
    v = {"first": design.speed_raw[0], "mid-segment": (design.speed_raw[0] + design.speed_raw[1]) // 2,
         "last": design.speed_raw[-1], "above": 60000}[where]
    reached = eta_bound_check(design, v)
    assert all(r <= b for r, b in zip(reached, design.eta_bound)), (reached, design.eta_bound)
    assert max(r / b for r, b in zip(reached, design.eta_bound)) > 0.25


def test_refuses_a_grid_speed_between_lsbs(tmp_path):
    s = read_schedule(make_schedule(tmp_path, speeds=(20.0, 45.005, 90.0)))
    with pytest.raises(FixedPointError, match=r"grid speed 45.005 km/h: expected a whole number of VehicleSpeed"):
        design_scheduled(s, Ts=1e-3, umax=1500.0)


# ---- bit-exact: replica, batch and the compiled C ------------------------------------------------------

def test_c_bit_exact_with_the_replica_on_1e5_vectors_with_speed_changes(design, core):
    """10^5 steps through one controller state, with random walks, ramps, jumps and holds of the raw speed
    across and outside the grid, physical and full-int32 sensor values, and a fail-safe / init now and then:
    forces, mode and the whole state agree bit for bit at every step."""
    rng = np.random.default_rng(17)
    n = 100_000
    x = raw_inputs(rng, n, design).tolist()
    v = speed_sequence(rng, n, design).tolist()
    events = rng.random(n)
    rep = ScheduledReplica(design)
    core.init()
    crossings = 0
    for k in range(n):
        if events[k] < 2e-4:
            assert rep.fail_safe() == core.fail_safe()
        elif events[k] < 4e-4:
            rep.init()
            core.init()
        got, want = core.step(x[k], v[k]), rep.step(x[k], v[k])
        assert got == want, (k, v[k], got, want)
        assert core.state == rep.state, k
        crossings += k > 0 and schedule_weight(design, v[k])[0] != schedule_weight(design, v[k - 1])[0]
    assert crossings > 1000          # the sequence really changes segment often


def test_c_interpolation_is_the_replica_interpolation(design, core):
    rng = np.random.default_rng(5)
    speeds = list(rng.integers(0, 65536, 5000)) + [g + d for g in design.speed_raw for d in (-1, 0, 1)] + [0, 65535]
    for s in speeds:
        assert core.coefficients(int(s)) == coefficients_at(design, int(s)), s


def test_batch_step_is_the_scalar_step(design):
    rng = np.random.default_rng(9)
    n = 20_000
    x = raw_inputs(rng, n, design, full_range_share=0.3)
    eta = np.stack([rng.integers(-b, b + 1, n) for b in design.eta_bound], axis=1)
    eta[:100] = rng.integers(-(1 << 31), 1 << 31, (100, 2))    # beyond the bound: the clamp acts
    v = rng.integers(0, 65536, n)
    u, us, e = BatchScheduledStep(design)(eta, x, v)
    for k in range(0, n, 7):
        a, b, c = scheduled_step(design, eta[k].tolist(), x[k].tolist(), int(v[k]))
        assert (tuple(u[k]), tuple(us[k]), tuple(e[k])) == (a, b, c), k


# ---- float agreement and bumpless ----------------------------------------------------------------------

def _smooth(rng, n, scale, fc=2.0, Ts=1e-3):
    """A smooth random signal (first-order filtered noise), peak-normalised to ``scale``."""
    a = np.exp(-2 * np.pi * fc * Ts)
    w = rng.standard_normal(n)
    y = np.zeros(n)
    for k in range(1, n):
        y[k] = a * y[k - 1] + (1 - a) * w[k]
    return y / np.abs(y).max() * scale


def _trajectory(rng, n, design, scale=0.5):
    sig = np.stack([_smooth(rng, n, s * scale) for s in X_RANGE] + [_smooth(rng, n, ROAD_RANGE * scale, fc=20)],
                   axis=1)
    return sig, np.round(sig / np.asarray(design.input_lsb)).astype(np.int64)


def test_float_law_is_the_schedule_law(sched, design):
    law = ScheduledFloatLaw(sched, design)
    for raw in (0, 2000, 2001, 4321, 10000, 12999, 13000, 50000):
        K, A, B = law.law_at(raw)
        A2, B2 = sched.filter_at(raw * 0.01, 1e-3)
        np.testing.assert_array_equal(K, sched.gain_at(raw * 0.01))
        np.testing.assert_allclose(A, A2, rtol=1e-15, atol=1e-15)
        np.testing.assert_allclose(B, B2, rtol=1e-15, atol=1e-15)


@pytest.mark.parametrize("speed", [1000, 2000, 2750, 5123, 13000, 30000])
def test_replica_agrees_with_the_float_schedule_law_within_the_proven_bound(sched, design, speed):
    rng = np.random.default_rng(speed)
    n = 4000
    sig, raw = _trajectory(rng, n, design)
    bound = scheduled_output_error_bound(design, x_abs_max=np.abs(sig[:, :8]).max(axis=0) + 1e-9,
                                         road_abs_max=float(np.abs(sig[:, 8]).max()) + 1e-9)
    rep, law = ScheduledReplica(design), ScheduledFloatLaw(sched, design)
    worst = np.zeros(2)
    for k in range(n):
        _, u = rep.step(raw[k].tolist(), speed)
        worst = np.maximum(worst, np.abs(np.asarray(u) * design.force_lsb - law.step_raw(raw[k].tolist(), speed)))
    assert (worst <= bound).all(), (worst, bound)
    assert (bound < 5.0).all()        # a useful bound (N) at physical signal levels


def test_speed_ramp_is_bumpless(sched, design):
    """Accelerating 20 -> 120 km/h in 10 s on a rough road: the force step that the speed change causes (the
    step at v[k] minus the step at v[k-1] from the same state and inputs) stays below a bound derived from the
    table (coefficient change per raw speed unit times the signal size, plus the rounding), and the float law's
    forces are followed throughout (no reset, no format switch)."""
    rng = np.random.default_rng(1)
    n = 10_000
    sig, raw = _trajectory(rng, n, design, scale=0.3)
    v = np.round(np.linspace(2000, 12000, n)).astype(int).tolist()
    rep, law = ScheduledReplica(design), ScheduledFloatLaw(sched, design)
    tab = np.asarray(design.gain_coeffs, float)
    dC = np.abs(np.diff(tab, axis=0))                                        # (segments, 2, 10)
    per_raw = (dC / np.diff(design.speed_raw)[:, None, None]).max(axis=0)   # coefficient change per raw unit
    worst_speed_step = 0.0
    worst_float = 0.0
    for k in range(n):
        eta_before = np.asarray(rep.state.eta, float)
        if k:
            twin = ScheduledReplica(design)
            twin.load_state(rep.state)
            _, u_prev_speed = twin.step(raw[k].tolist(), v[k - 1])
        _, u = rep.step(raw[k].tolist(), v[k])
        uf = law.step_raw(raw[k].tolist(), v[k])
        worst_float = max(worst_float, float(np.abs(np.asarray(u) * design.force_lsb - uf).max()))
        if k:
            xe = np.abs(np.concatenate([raw[k][:8].astype(float), eta_before]))
            coef_step = per_raw * (abs(v[k] - v[k - 1]) + 1) + 2.0   # +1 raw unit of weight rounding, 2 roundings
            bound = float(((coef_step @ xe) / 2.0 ** np.asarray(design.gain_shift)).max()) + 1.0
            step = max(abs(a - b) for a, b in zip(u, u_prev_speed))
            assert step <= bound, (k, step, bound)
            worst_speed_step = max(worst_speed_step, step * design.force_lsb)
    assert worst_speed_step < 1.0         # N per 1 ms step, for 10 km/h/s
    assert worst_float < 5.0


# ---- export ------------------------------------------------------------------------------------------

def _schedule_for_default_config(tmp_path: Path) -> Path:
    from suspension.loading import DEFAULT_CONFIG
    from suspension_core.config import load_config

    cfg = load_config(DEFAULT_CONFIG)
    return make_schedule(tmp_path / "sched", spec_hash=cfg.spec_hash(), wheelbase=cfg.vehicle.wheelbase)


def test_export_schedule_builds_with_both_compilers_and_loads_back(tmp_path, capsys):
    from codegen.build import find_tool
    from codegen.export_schedule import load_scheduled_design
    from suspension.cli import main
    from suspension.loading import DEFAULT_CONFIG, load_project
    from suspension_core.errors import ToolchainError

    try:
        find_tool("arm-none-eabi-gcc")
    except ToolchainError as exc:
        pytest.skip(str(exc))
    path = _schedule_for_default_config(tmp_path)
    assert main(["export", "--schedule", str(path)]) == 0
    out = capsys.readouterr().out
    c = path.parent / "c"
    assert sorted(p.name for p in c.iterdir()) == ["suspension_can.c", "suspension_can.h", "suspension_fw.c",
                                                   "suspension_fw.h", "suspension_sched.c", "suspension_sched.h"]
    assert re.search(r"Cortex-M4 .*flash \d+ B", out) and "7 grid speeds 20, 35, 50, 65, 80, 100, 130 km/h" in out
    assert (path.parent / "obj" / "host" / "libsuspension_ctrl.so").is_file()
    assert (path.parent / "obj" / "arm" / "suspension_sched.o").is_file()
    assert (path.parent / "obj" / "arm" / "suspension_fw.o").is_file()      # the firmware loop around it
    loaded = load_scheduled_design(path, load_project(DEFAULT_CONFIG))
    assert loaded.export is not None
    fresh = design_scheduled(loaded.schedule, Ts=1e-3, umax=1500.0)
    for f in dataclasses.fields(fresh):
        a, b = getattr(loaded.design, f.name), getattr(fresh, f.name)
        assert (np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b), f.name
    # the loaded design drives the compiled export bit for bit
    lib = ScheduledCCore(path.parent / "obj" / "host" / "libsuspension_ctrl.so", loaded.design)
    rep = ScheduledReplica(loaded.design)
    rng = np.random.default_rng(0)
    for x, v in zip(raw_inputs(rng, 500, loaded.design).tolist(), rng.integers(0, 20000, 500).tolist()):
        assert lib.step(x, v) == rep.step(x, v)
    # a second export replaces the first; an edited design file is refused as stale
    assert main(["export", "--schedule", str(path), "--no-arm"]) == 0
    fp = path.parent / "schedule_fixedpoint.json"
    doc = json.loads(fp.read_text())
    doc["schedule"]["checksum"] = "0" * 64
    fp.write_text(json.dumps(doc))
    from suspension_core.errors import ArtifactError
    with pytest.raises(ArtifactError, match="not from .*schedule.json: run `suspension export --schedule"):
        load_scheduled_design(path, load_project(DEFAULT_CONFIG))


def test_export_schedule_refuses_another_configuration(tmp_path, capsys):
    from suspension.cli import main

    path = make_schedule(tmp_path / "s")                      # spec hash 000...: not the default config's
    assert main(["export", "--schedule", str(path), "--no-arm"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "spec_hash 000000000000... differs from" in err[0]
    assert not (tmp_path / "s" / "c").exists()


def test_fixed_speed_c_is_unchanged(tmp_path):
    """The scheduled controller is beside the fixed-speed one: the latter's generated C is byte-identical to
    the golden files (main's export of tests/data/gain_pang2019_I.json)."""
    from codegen import render
    from codegen.fixedpoint import design_from_artifact

    art = read_gain(DATA / "gain_pang2019_I.json")
    files = render.render_all(design_from_artifact(art, 1e-3, 2.8 / 12.5, 1500.0))
    for name in (render.HEADER_NAME, render.SOURCE_NAME, render.FW_HEADER_NAME, render.FW_SOURCE_NAME):
        assert files[name] == (Path(__file__).parent / "golden" / "pang2019_I" / name).read_text(encoding="utf-8")


def test_the_agreement_checks_catch_a_wrong_rounding_and_a_changed_constant(design, tmp_path):
    """The bit-exact comparison can fail: a floor-rounding replica, and a C whose table has one coefficient
    changed by one LSB (an interior grid point's, seen only between its neighbours), both disagree."""
    from firmware_model.c_core import render_and_build
    from firmware_model.replica import floor_shift

    rng = np.random.default_rng(2)
    x = raw_inputs(rng, 3000, design).tolist()
    v = speed_sequence(rng, 3000, design).tolist()
    good, bad = ScheduledReplica(design), ScheduledReplica(design, rounding=floor_shift)
    assert any(good.step(a, s) != bad.step(a, s) for a, s in zip(x, v))
    old = list(design.gain_coeffs[2][0])
    old[2] += 1
    table = list(design.gain_coeffs)
    table[2] = (tuple(old), design.gain_coeffs[2][1])
    changed = dataclasses.replace(design, gain_coeffs=tuple(table))
    lib = ScheduledCCore(render_and_build(changed, tmp_path), design)
    # sensitivity vectors: a large BodyVelF b, and the input of the largest coefficient chosen so that the sum
    # sits just below the rounding boundary 2^(s-1): the one-LSB change (+b) crosses it
    g, sh = design.gain_coeffs[2][0], design.gain_shift[0]
    vs = design.speed_raw[2]
    k = max((j for j in range(8) if j != 2), key=lambda j: abs(g[j]))
    found = []
    for b in rng.integers(abs(g[k]) + 1, INT32_MAX, 50).tolist():
        x0 = [0] * 9
        x0[2] = b
        x0[k] = ((1 << (sh - 1)) - 1 - g[2] * b) // g[k] if g[k] > 0 else -(((1 << (sh - 1)) - 1 - g[2] * b) // -g[k])
        if scheduled_step(changed, [0, 0], x0, vs)[1] != scheduled_step(design, [0, 0], x0, vs)[1]:
            found.append(x0)
    assert len(found) >= 5
    for x0 in found[:20]:
        lib.init()
        assert lib.step(x0, vs) != ScheduledReplica(design).step(x0, vs)


def test_a_grid_gain_that_does_not_fit_is_refused_naming_the_point(tmp_path):
    from suspension_core.errors import GainOverflowError

    folder = tmp_path / "s"
    path = make_schedule(folder)
    s = read_schedule(path)
    p = s.points[3]
    huge = dataclasses.replace(p, gain=dataclasses.replace(p.gain, K=p.gain.K * 1e4))
    s = dataclasses.replace(s, points=s.points[:3] + (huge,) + s.points[4:])
    with pytest.raises(GainOverflowError, match=r"grid point 65 km/h \(v65/gain.json\): "):
        design_scheduled(s, Ts=1e-3, umax=1500.0)


def test_speed_fed_core_runs_in_the_firmware_loop_interface(design, core):
    """SpeedFedCore gives a scheduled core the fixed-speed core's interface (what FirmwareLoop and the HIL node
    call): the same forces as stepping the scheduled core at the speed set before each step."""
    from firmware_model.loop import ControllerCore
    from firmware_model.sched_replica import SpeedFedCore

    fed: ControllerCore = SpeedFedCore(ScheduledReplica(design))
    core.init()
    rng = np.random.default_rng(4)
    for x, v in zip(raw_inputs(rng, 2000, design).tolist(), speed_sequence(rng, 2000, design).tolist()):
        fed.speed_raw = v          # type: ignore[attr-defined]
        assert fed.step(x) == core.step(x, v)
        assert fed.state == core.state
    assert fed.fail_safe() == core.fail_safe()


def test_the_scheduled_and_the_fixed_replica_share_one_step_interface(design):
    """``step(inputs, speed_raw=None)`` for both: at a grid speed the scheduled replica runs as the fixed-gain
    replica of that point (modes and fail-safe ramp included) on physical inputs, which keep the filter inside its
    proven bound; the fixed-gain law takes no speed; a scheduled step without a speed is refused and leaves the
    state as it was."""
    from firmware_model.replica import Replica

    p = design.n_points // 2
    sched, fixed, plain = ScheduledReplica(design), Replica(point_design(design, p)), Replica(point_design(design, p))
    rng = np.random.default_rng(9)
    x = raw_inputs(rng, 300, design, full_range_share=0.0).tolist()
    for k, xk in enumerate(x):
        if k == 150:
            assert sched.fail_safe() == fixed.fail_safe() == plain.fail_safe()
        if k == 200:
            sched.init(), fixed.init(), plain.init()
        assert sched.step(xk, design.speed_raw[p]) == fixed.step(xk, 12_345) == plain.step(xk)
        assert sched.state == fixed.state == plain.state
    before = sched.state
    with pytest.raises(ValueError, match="needs the raw VehicleSpeed"):
        sched.step(x[0])
    assert sched.state == before
