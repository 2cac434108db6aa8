"""sdpipm (conic, solver, cvxpy_interface): the svec convention cvxpy hands over, small SDPs / LPs /
equality-constrained problems against Clarabel, the Gram-form Schur term, and Controller III through design()."""

from __future__ import annotations

import numpy as np
import pytest

cp = pytest.importorskip("cvxpy")

from sdpipm.conic import PsdCone, smat, svec  # noqa: E402
from sdpipm.cvxpy_interface import SOLVER_NAME, SuspensionIPM  # noqa: E402
from sdpipm.solver import solve_conic  # noqa: E402


def test_svec_convention_matches_cvxpy_data():
    """cvxpy's data for our solver: lower triangle, column by column, off-diagonals times sqrt(2)."""
    C = np.array([[1.0, 2.0, 3.0], [2.0, 5.0, 6.0], [3.0, 6.0, 9.0]])
    X = cp.Variable((3, 3), symmetric=True)
    prob = cp.Problem(cp.Minimize(cp.trace(X)), [X - C >> 0])
    data, _, _ = prob.get_problem_data(SuspensionIPM())
    assert list(data["dims"].psd) == [3]
    # s = b - A x = svec(X - C) at x = 0 gives b = -svec(C)
    assert np.allclose(data["b"], -svec(C))
    assert np.allclose(svec(C), [1, 2 * np.sqrt(2), 3 * np.sqrt(2), 5, 6 * np.sqrt(2), 9])
    assert np.allclose(smat(svec(C)), C)
    # trace inner product is preserved
    D = np.arange(9.0).reshape(3, 3)
    D = D + D.T
    assert svec(C) @ svec(D) == pytest.approx(np.trace(C @ D))


def _random_sdp(seed, n=6, m=5):
    rng = np.random.default_rng(seed)
    x = cp.Variable(m)
    Fs = [(lambda B: B + B.T)(rng.standard_normal((n, n))) for _ in range(m)]
    c = rng.standard_normal(m)
    cons = [n * np.eye(n) + sum(x[i] * Fs[i] for i in range(m)) >> 0, cp.norm(x, "inf") <= 10]
    return cp.Problem(cp.Minimize(c @ x), cons), x


@pytest.mark.parametrize("seed", range(5))
def test_random_sdp_matches_clarabel(seed):
    prob, x = _random_sdp(seed)
    prob.solve(solver="CLARABEL")
    ref = prob.value
    prob.solve(solver=SuspensionIPM())
    assert prob.status == "optimal"
    assert prob.value == pytest.approx(ref, rel=1e-6, abs=1e-6)


def test_lp_matches_clarabel():
    rng = np.random.default_rng(3)
    A = rng.standard_normal((30, 8))
    b = A @ rng.random(8) + rng.random(30)
    c = rng.random(8) + 0.1
    x = cp.Variable(8)
    prob = cp.Problem(cp.Minimize(c @ x), [A @ x <= b, x >= 0])
    prob.solve(solver="CLARABEL")
    ref = prob.value
    prob.solve(solver=SuspensionIPM())
    assert prob.status == "optimal"
    assert prob.value == pytest.approx(ref, rel=1e-6, abs=1e-6)


def test_equality_constrained_sdp():
    """min trace(C X) s.t. trace(A_i X) = b_i, X >= 0 (zero cone in the Newton system)."""
    rng = np.random.default_rng(7)
    n = 5
    C = (lambda B: B @ B.T)(rng.standard_normal((n, n))) + np.eye(n)
    As = [(lambda B: B + B.T)(rng.standard_normal((n, n))) for _ in range(3)]
    X0 = (lambda B: B @ B.T)(rng.standard_normal((n, n))) + np.eye(n)
    bs = [np.trace(Ai @ X0) for Ai in As]
    X = cp.Variable((n, n), symmetric=True)
    cons = [X >> 0] + [cp.trace(Ai @ X) == bi for Ai, bi in zip(As, bs)] + [cp.trace(X) == np.trace(X0)]
    prob = cp.Problem(cp.Minimize(cp.trace(C @ X)), cons)
    prob.solve(solver="CLARABEL")
    ref = prob.value
    prob.solve(solver=SuspensionIPM())
    assert prob.status == "optimal"
    assert prob.value == pytest.approx(ref, rel=1e-6, abs=1e-6)
    # (the optimal X itself is only weakly determined here: compare objective, feasibility, PSD)
    assert np.linalg.eigvalsh(X.value)[0] >= -1e-7
    for Ai, bi in zip(As, bs):
        assert np.trace(Ai @ X.value) == pytest.approx(bi, rel=1e-7, abs=1e-7)


def test_solve_conic_direct_lp():
    """The raw interface: min -x1 - x2 s.t. x1 + 2 x2 <= 4, 3 x1 + x2 <= 6, x >= 0 -> (1.6, 1.2)."""
    import scipy.sparse as sps

    A = sps.csr_matrix(np.array([[1.0, 2.0], [3.0, 1.0], [-1.0, 0.0], [0.0, -1.0]]))
    b = np.array([4.0, 6.0, 0.0, 0.0])
    res = solve_conic(np.array([-1.0, -1.0]), A, b, dict(f=0, l=4, s=[]))
    assert res.status == "optimal"
    assert np.allclose(res.x, [1.6, 1.2], atol=1e-6)
    assert res.pobj == pytest.approx(-2.8, abs=1e-7)
    assert set(res.timing) >= {"schur", "factor", "solve"}


def test_unknown_option_is_rejected():
    with pytest.raises(TypeError):
        solve_conic(np.ones(1), np.ones((1, 1)), np.ones(1), dict(l=1), tolerance=1)


def test_controller_III_matches_clarabel(cfg):
    from synthesis.design import design

    d_ref = design(cfg.vehicle, cfg.design, "III", solver="CLARABEL")
    d = design(cfg.vehicle, cfg.design, "III", solver=SOLVER_NAME)
    assert d.solve.status == "optimal"
    assert d.verified
    assert d.gamma == pytest.approx(d_ref.gamma, rel=1e-4)


def test_controller_III_reaches_tight_tolerances(cfg):
    """With the Gram-form Schur complement, Jacobi scaling and PCG the solver gets to 1e-8 on III
    (before: the dual residual stalled at ~1e-4)."""
    from synthesis.design import design

    d = design(cfg.vehicle, cfg.design, "III", solver=SOLVER_NAME,
               options=dict(tol_feas=1e-8, tol_gap_rel=1e-8))
    assert d.solve.status == "optimal"
    assert d.verified


def test_gram_form_equals_direct_schur_term():
    """B B' with B_j = svec(Ri F_j Ri') equals A_k'(V (x) V)A_k, V = Ri'Ri."""
    import scipy.sparse as sps

    rng = np.random.default_rng(11)
    n, m = 5, 7
    nt = n * (n + 1) // 2
    A = sps.random(nt, m, density=0.3, random_state=3, format="csr")
    A = A + sps.csr_matrix((np.ones(m), (rng.integers(0, nt, m), np.arange(m))), shape=(nt, m))
    cone = PsdCone(n, 0, sps.csr_matrix(A))
    Ri = rng.standard_normal((n, n)) + n * np.eye(n)
    V = Ri.T @ Ri
    direct = cone.schur(V)
    gram = cone.schur_gram(Ri)
    # reference: M_ij = trace(F_i V F_j V) with F_j = smat(A[:, j])
    Ad = A.toarray()
    ref = np.array([[np.trace(smat(Ad[:, i]) @ V @ smat(Ad[:, j]) @ V) for j in cone.J] for i in cone.J])
    assert np.allclose(direct, ref, rtol=1e-10, atol=1e-10)
    assert np.allclose(gram, ref, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("opts", [dict(normalise="l2"), dict(same_step=False, gram=False, pcg=0, jacobi=False)])
def test_option_variants_still_solve(opts):
    prob, x = _random_sdp(2)
    prob.solve(solver="CLARABEL")
    ref = prob.value
    prob.solve(solver=SuspensionIPM(), **opts)
    assert prob.status == "optimal"
    assert prob.value == pytest.approx(ref, rel=1e-6, abs=1e-6)


def test_bad_normalise_is_rejected():
    with pytest.raises(ValueError):
        solve_conic(np.ones(1), np.ones((1, 1)), np.ones(1), dict(l=1), normalise="linf")
