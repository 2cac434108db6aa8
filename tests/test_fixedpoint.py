"""Fixed-point formats: rounding rule, overflow proofs (gain rows, preview filter state), refusal of
gains that do not fit, and the |u_fixed - u_float| bound."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from codegen.fixedpoint import (
    INPUT_ABS_MAX,
    INT32_MAX,
    INT32_MIN,
    INT64_MAX,
    MIN_FRAC_BITS,
    design_fixed_point,
    design_from_artifact,
    l1_impulse,
    output_error_bound,
    quantize_row,
    round_half_away,
    round_shift,
)
from codegen.fxstep import (
    BatchStep,
    filter_bound_check,
    ramp_to_zero,
    ramp_to_zero_array,
    reference_step,
    round_shift_array,
)
from suspension_core.errors import FixedPointError, GainOverflowError
from synthesis.artifact import read_gain

DATA = Path(__file__).parent / "data"
TS, D, UMAX = 1e-3, 0.224, 1500.0


@pytest.fixture(scope="module")
def art():
    return read_gain(DATA / "gain_pang2019_I.json")


@pytest.fixture(scope="module")
def design(art):
    return design_from_artifact(art, TS, D, UMAX)


def test_round_shift_is_round_half_away_from_zero():
    rng = np.random.default_rng(1)
    for _ in range(5000):
        s = int(rng.integers(1, 63))
        a = int(rng.integers(-(1 << 62), 1 << 62))
        assert round_shift(a, s) == round_half_away(Fraction(a, 1 << s))
    # ties go away from zero, symmetric in sign
    assert [round_shift(v, 1) for v in (-3, -2, -1, 1, 2, 3)] == [-2, -1, -1, 1, 1, 2]
    assert round_shift(6, 2) == 2 and round_shift(-6, 2) == -2 and round_shift(5, 2) == 1 and round_shift(-5, 2) == -1


def test_gain_rows_fit_and_accumulators_cannot_overflow(design):
    for row in design.gain_rows + design.filter_rows:
        assert row.shift >= MIN_FRAC_BITS
        assert max(abs(c) for c in row.coeffs) <= INT32_MAX
        assert row.acc_bound <= INT64_MAX
        # the worst int32 inputs (sign of each coefficient, magnitude 2^31) stay inside the proof
        worst = sum(abs(c) * INPUT_ABS_MAX for c in row.coeffs)
        assert worst + (1 << (row.shift - 1)) == row.acc_bound
        # the shift is the largest that fits: one more bit breaks the int32 or the int64 limit
        if row.shift < 62:
            c2 = [round_half_away(Fraction(v) * (1 << (row.shift + 1))) for v in row.ideal]
            assert (max(map(abs, c2)) > INT32_MAX
                    or sum(abs(c) for c in c2) * INPUT_ABS_MAX + (1 << row.shift) > INT64_MAX)
    assert [r.qformat for r in design.gain_rows] == ["Q-10.41", "Q-10.41"]


def test_worst_case_inputs_through_reference_step(design):
    """Inputs at the int32 extremes with the coefficient signs: the exact sum matches the bound."""
    for r, row in enumerate(design.gain_rows):
        x = [INT32_MAX if c >= 0 else INT32_MIN for c in row.coeffs[:8]]
        eta = [INT32_MAX if c >= 0 else INT32_MIN for c in row.coeffs[8:]]
        acc = sum(c * v for c, v in zip(row.coeffs, x + eta))
        assert abs(acc) < row.acc_bound <= INT64_MAX
        u, us, _ = reference_step(design, eta, x + [0])
        assert us[r] == design.umax_raw  # saturated, never wrapped


def test_l1_impulse_matches_closed_form():
    a, b = 0.9, 2.0  # x[k+1] = a x + b w: l1 = b / (1 - a)
    assert l1_impulse(np.array([[a]]), np.array([[b]]))[0, 0] == pytest.approx(20.0, rel=1e-8)
    assert l1_impulse(np.array([[a]]), np.array([[b]]))[0, 0] >= 20.0
    with pytest.raises(FixedPointError, match="spectral radius"):
        l1_impulse(np.array([[1.0]]), np.array([[1.0]]))


def test_preview_filter_state_cannot_overflow(design):
    """The bound comes from the quantised filter's l1 norm x the RoadVelF range + its rounding errors;
    the worst-case sign sequence gets within 1e-6 of it and never past it, and it fits int32."""
    assert design.preview and design.n_eta == 2
    assert all(b <= INT32_MAX for b in design.eta_bound)
    reached, bound = filter_bound_check(design)
    for r, b in zip(reached, bound):
        assert r <= b <= INT32_MAX
        assert r >= b * (1 - 1e-6)
    # the formats are the finest that fit: one more fractional bit would overflow
    for i in range(len(design.eta_frac_bits)):
        assert 2 * (INPUT_ABS_MAX * design.eta_l1_input[i]) > INT32_MAX
    # the physical bound: |dzrf| <= 21.47 m/s gives |eta1| <= 2.8 x that, |eta2| <= 71 / s x that
    assert design.eta_lsb == (4e-08, 1.28e-06)


def test_random_road_filter_stays_within_bound(design):
    rng = np.random.default_rng(7)
    eta = [0, 0]
    for k in range(20000):
        r = int(rng.choice([INT32_MIN, INT32_MAX])) if k % 3 else int(rng.integers(INT32_MIN, INT32_MAX))
        _, _, eta = reference_step(design, eta, [0] * 8 + [r])
        assert all(abs(e) <= b for e, b in zip(eta, design.eta_bound))


def test_gain_that_does_not_fit_is_refused(art):
    K = art.K.copy()
    K[1, 5] = 8.4e12  # 84 000 force LSB per TyreDeflR LSB: beyond Q15.16
    with pytest.raises(GainOverflowError, match=r"K\[1,5\] = 8\.4e\+12 N/m .*does not fit Q15\.16 \(max 32767\.99\)"):
        design_fixed_point(K, art.state_names, Ts=TS, preview_delay=D, umax=UMAX, preview=True)
    K = art.K.copy()
    K[0, 2] = 3e5  # beyond the old fixed bound of 2e5, but one BodyVelF LSB moves ForceF by 0.03 force LSB: accepted
    assert design_fixed_point(K, art.state_names, Ts=TS, preview_delay=D, umax=UMAX, preview=True).K[0, 2] == 3e5
    K[0, 2] = 6e5  # fits the integers, but one LSB (1e-8 m/s) moves the force by 6e-3 N = 0.06 force LSB > 0.05
    with pytest.raises(GainOverflowError, match=r"^sensor resolution: one LSB of PlantSensors\.BodyVelF \(1e-08 m/s\) "
                       r"moves the force by 0\.006 N = 0\.06 force LSB \(gain 600000 N/m/s\): expected <= 0\.05 force "
                       r"LSB, i\.e\. a gain <= 500000 N/m/s"):
        design_fixed_point(K, art.state_names, Ts=TS, preview_delay=D, umax=UMAX, preview=True)
    K = art.K.copy()
    K[0, 0] = float("nan")
    with pytest.raises(GainOverflowError, match="non-finite"):
        design_fixed_point(K, art.state_names, Ts=TS, preview_delay=D, umax=UMAX, preview=True)


def test_quantize_row_accumulator_limit_is_refused():
    # each coefficient fits Q15.16 but the sum of |c| x 2^31 overflows int64 at every shift >= 16
    with pytest.raises(GainOverflowError, match="accumulator"):
        quantize_row("u", ["a"] * 4, [30000.0] * 4, [INPUT_ABS_MAX] * 4, min_shift=16)


def test_force_limit_and_ramp(design):
    assert design.umax_raw == 15000 and design.force_raw_max == 32767 and design.ramp_raw == 150
    assert ramp_to_zero(15000, 150) == 14850 and ramp_to_zero(-100, 150) == 0 and ramp_to_zero(-151, 150) == -1
    with pytest.raises(FixedPointError, match="umax"):
        design_fixed_point(np.zeros((2, 8)), ["x"] * 8, Ts=TS, preview_delay=D, umax=4000.0, preview=False)


def test_round_shift_array_matches_round_shift():
    rng = np.random.default_rng(0)
    s = rng.integers(1, 63, 20000)
    a = rng.integers(-(1 << 62), 1 << 62, 20000)
    got = round_shift_array(a, s)
    assert got.tolist() == [round_shift(int(x), int(k)) for x, k in zip(a, s)]
    ties = np.array([-5, -3, -1, 1, 3, 5], dtype=np.int64)
    assert round_shift_array(ties, 1).tolist() == [round_shift(int(t), 1) for t in ties]


def test_ramp_to_zero_array_matches_ramp_to_zero():
    u = np.arange(-400, 401, dtype=np.int64)
    assert ramp_to_zero_array(u, 150).tolist() == [ramp_to_zero(int(v), 150) for v in u]


@pytest.mark.parametrize("case", ["pang2019_I", "pang2019_II"])
def test_batch_step_equals_reference_step(case):
    """BatchStep (numpy int64) gives reference_step's forces before and after saturation and its eta[k+1]
    bit for bit: full-range, edge and small inputs, filter states up to their proven bounds, and the
    inputs that drive each gain row's accumulator to its extremes."""
    d = design_from_artifact(read_gain(DATA / f"gain_{case}.json"), TS, D, UMAX)
    rng = np.random.default_rng(11)
    n = 6000
    kind = rng.integers(0, 3, (n, 1))
    x = np.where(kind == 0, rng.integers(INT32_MIN, INT32_MAX, (n, d.n_in), endpoint=True),
                 np.where(kind == 1, rng.integers(-10**6, 10**6, (n, d.n_in)),
                          rng.choice(np.array([INT32_MIN, -1, 0, 1, INT32_MAX]), (n, d.n_in))))
    bound = np.array(d.eta_bound, dtype=np.int64).reshape(1, d.n_eta)
    eta = rng.integers(-bound, bound, (n, d.n_eta), endpoint=True) if d.n_eta else np.zeros((n, 0), np.int64)
    for r, row in enumerate(d.gain_rows):   # |acc| at its proven extreme, both signs
        for sign, k in ((1, 2 * r), (-1, 2 * r + 1)):
            x[k, :8] = [INT32_MAX if sign * c >= 0 else INT32_MIN for c in row.coeffs[:8]]
            eta[k] = [sign * b if c >= 0 else -sign * b for c, b in zip(row.coeffs[8:], d.eta_bound)]
    u, us, eta_next = BatchStep.from_design(d)(eta, x)
    assert u.dtype == us.dtype == eta_next.dtype == np.int64 and eta_next.shape == (n, d.n_eta)
    for i in range(n):
        ru, rus, reta = reference_step(d, eta[i].tolist(), x[i].tolist())
        assert (tuple(u[i].tolist()), tuple(us[i].tolist()), tuple(eta_next[i].tolist())) == (ru, rus, reta), i
    assert (np.abs(us) == d.umax_raw).any() and (np.abs(us) < d.umax_raw).any()


def test_no_preview_design():
    a = read_gain(DATA / "gain_pang2019_II.json")
    d = design_from_artifact(a, TS, D, UMAX)
    assert d.n_eta == 0 and d.filter_rows == () and len(d.gain_rows[0].coeffs) == 8
    u, us, eta = reference_step(d, [], [1000] * 9)
    assert eta == ()


def _float_law(design, xs, rs):
    """The same law in float64 (no quantisation) on the physical values of the same raw integers."""
    K = design.K
    eta = np.zeros(design.n_eta)
    out = []
    for x, r in zip(xs, rs):
        xp = np.asarray(x, float) * np.asarray(design.input_lsb[:8])
        u = K[:, :8] @ xp + (K[:, 8:] @ eta if design.n_eta else 0.0)
        out.append(np.clip(u, -design.umax, design.umax))
        if design.n_eta:
            eta = design.Ad @ eta + design.Bd[:, 0] * (r * design.input_lsb[-1])
    return np.asarray(out)


def test_output_error_bound_holds(design):
    rng = np.random.default_rng(3)
    n = 3000
    env = np.array([0.1, 0.1, 3, 3, 0.02, 0.02, 3, 3])
    xs = (rng.uniform(-1, 1, (n, 8)) * env / np.asarray(design.input_lsb[:8]) * 0.05).astype(np.int64)
    rs = (np.cumsum(rng.normal(0, 0.05, n)) / design.input_lsb[-1]).astype(np.int64)
    rs = np.clip(rs, -300_000_000, 300_000_000)
    bound = output_error_bound(design, env, 3.0)
    assert np.all(bound > 0.05) and np.all(bound < 0.07)  # dominated by the final 1/2-LSB rounding
    assert np.all(output_error_bound(design) >= bound)
    ref = _float_law(design, xs, rs)
    eta = [0, 0]
    worst = np.zeros(2)
    for k in range(n):
        _, us, eta = reference_step(design, eta, [int(v) for v in xs[k]] + [int(rs[k])])
        err = np.abs(np.asarray(us) * design.force_lsb - ref[k])
        worst = np.maximum(worst, err)
    assert np.all(worst <= bound)
    assert np.all(worst > 0.03)  # the test does exercise the rounding


def test_output_error_bound_detects_another_rounding_rule(design):
    """Truncation instead of round-half-away breaks the bound: the bound is tight enough to tell."""
    rng = np.random.default_rng(5)
    bound = output_error_bound(design, [0.1, 0.1, 3, 3, 0.02, 0.02, 3, 3], 3.0)
    row = design.gain_rows[0]
    errs = []
    for _ in range(2000):
        x = [int(v) for v in rng.integers(-10**7, 10**7, 8)]
        acc = sum(c * v for c, v in zip(row.coeffs, x + [0, 0]))
        trunc = -((-acc) >> row.shift) if acc < 0 else acc >> row.shift  # toward zero
        exact = float(design.K[0, :8] @ (np.asarray(x) * np.asarray(design.input_lsb[:8])))
        errs.append(abs(trunc * design.force_lsb - exact))
    assert max(errs) > bound[0]
