"""A small sparse primal-dual interior-point solver for the design SDPs (numpy / scipy only).

It matches Clarabel on small SDPs and LPs and on Controllers I-III (tests/test_sdp.py,
tests/test_synthesis.py, benchmarks/bench_synthesis.py); ``design()`` still re-checks every LMI of
the returned point in numpy.

Problem: ``min c'x  s.t.  A x + s = b, s in K`` in the standard conic form cvxpy hands to SCS / Clarabel,
every PSD block as ``svec`` (see :mod:`sdpipm.conic`).  The dual is ``max -b'z`` s.t. ``A'z + c = 0``,
``z in K*`` (``z`` free on the zero cone).

Method: infeasible-start primal-dual path following with Nesterov-Todd scaling and Mehrotra's
predictor-corrector (as in SDPT3 and CVXOPT's ``conelp``), equal (or, optionally, separate) primal
and dual step lengths.
Each iteration forms the Schur complement

    M = sum_k A_k' (W_k^-1 (x)_s W_k^-1) A_k,     M_ij = sum_k trace(F_ki V_k F_kj V_k),  V_k = W_k^-1,

exploiting that every variable enters a PSD block through a few rows ``F_kj``: per block the
products ``G = F V`` (only the nonzero rows of every ``F_j``) and ``H_j = V F_j V`` (a sparse-times-
dense product) are batched over all variables, ``M_k = A_k' svec(H)`` is a sparse-times-dense
product, and ``M`` (m x m, dense) is factored by Cholesky.

Near the optimum of the design SDPs the optimum is not unique (many ``P, K`` attain the same
``gamma``), so ``M`` has eigenvalues ~ mu next to eigenvalues ~ 1/mu; formed as ``A'(V (x) V)A`` its
entries then carry errors ~ eps cond(V) relative to its diagonal, the Cholesky factor fails or is
wrong, and the dual residual (which inherits every error of the Newton solve) stalls at 1e-6..1e-3.
Three measures make the solve accurate enough for a 1e-7 / 1e-6 stopping test:

* **Gram form** (option ``gram``): once the worst residual is below ``gram`` (default 1e-3), ``M`` is
  formed as ``B B'`` with ``B_j = svec(Ri F_j Ri')`` (``V = Ri'Ri``): positive semidefinite by
  construction and accurate relative to its diagonal (costs a dense rank-k update per block, so it
  is used only late; early iterations use the cheaper ``V F V`` form).
* **Jacobi scaling** (``jacobi``) of ``M`` before the Cholesky factorisation (regularised only if it
  fails), so that the factor is accurate relative to the diagonal.
* **PCG on the exact operator** (``pcg``): the Newton system is solved by preconditioned conjugate
  gradients on ``dx -> A'(V (A dx) V)`` with the (regularised) Cholesky factor as preconditioner, so
  that a few nearly singular directions cost a few extra PCG steps instead of accuracy.

Equal primal and dual step lengths (``same_step``) keep the residuals and the gap decreasing
together (with separate steps the dual residual lags: on Controller II the 1e-7 / 1e-6 test was first
met at iteration 35, with equal steps at 21), and the stopping test is Clarabel's
(``normalise="clarabel"``, see :func:`solve_conic`).

Equality rows (the zero cone) are kept in the Newton system as ``[[M + Aeq'Aeq, Aeq'], [Aeq, 0]]`` and eliminated
by a second Schur complement.

The package by job: :mod:`sdpipm.conic` (the ``svec`` convention, the PSD blocks' structure and Schur
terms, the problem data), :mod:`sdpipm.linalg` (NT scaling, the Schur complement's factorisation, PCG, step
lengths), this module (the iteration: :func:`solve_conic`, :class:`SdpResult`, :data:`DEFAULTS`) and
:mod:`sdpipm.cvxpy_interface` (:class:`~sdpipm.cvxpy_interface.SuspensionIPM`, which plugs the solver into
cvxpy: ``prob.solve(solver=SuspensionIPM())``).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from sdpipm.conic import ConicProblem, identity_e, min_eig
from sdpipm.linalg import KKTFactor, NTScaling, max_step_lin, max_step_psd, pcg, schur_complement

__all__ = ["SdpResult", "solve_conic", "DEFAULTS"]

log = logging.getLogger(__name__)

#: default settings of :func:`solve_conic`
DEFAULTS: dict = dict(
    max_iters=100,
    tol_gap_rel=1e-8,          # relative duality gap for 'optimal'
    tol_feas=1e-8,             # relative primal / dual residual for 'optimal'
    tol_gap_rel_inacc=1e-5,    # ... for 'optimal_inaccurate'
    tol_feas_inacc=1e-6,
    tol_infeas=1e-8,           # certificate tolerance for 'infeasible' / 'unbounded'
    step=0.99,                 # fraction of the step to the boundary
    refine=3,                  # iterative-refinement steps on the Schur system (with a zero cone or pcg=0)
    stall_iters=10,            # stop when the worst residual has not halved in this many iterations
    reg=0.0,                   # static regularisation of the Schur complement (relative)
    jacobi=True,               # Jacobi-scale the Schur complement before the Cholesky factorisation
    normalise="clarabel",      # stopping test: "clarabel" (see solve_conic) or "l2" (||r||/max(1,||b||))
    same_step=True,            # equal primal and dual step lengths
    gram=1e-3,                 # Gram form B B' of the Schur complement: True, False, or once the worst residual < this
    pcg=20,                    # >0: up to this many PCG steps on the exact Schur operator (without a zero cone)
    pcg_tol=1e-13,             # relative residual at which PCG stops
)


# ----------------------------------------------------------------------------------------------
# result
# ----------------------------------------------------------------------------------------------

@dataclass
class SdpResult:
    """Outcome of :func:`solve_conic`.

    Attributes
    ----------
    x, s, y : numpy.ndarray
        primal variables, primal slacks and dual variables (all rows, zero cone first).
    status : str
        ``"optimal"``, ``"optimal_inaccurate"``, ``"infeasible"``, ``"unbounded"``,
        ``"max_iterations"``, ``"stalled"`` or ``"numerical_error"``.
    iterations : int
    pobj, dobj : float
        ``c'x`` and ``-b'y``.
    pres, dres, gap_rel : float
        relative primal residual, dual residual and duality gap at the returned point.
    setup_time_s, solve_time_s : float
    timing : dict
        seconds spent per phase over all iterations (``schur``, ``factor``, ``solve``, ``scaling``,
        ``step``, ``residual``).
    """

    x: np.ndarray
    s: np.ndarray
    y: np.ndarray
    status: str
    iterations: int
    pobj: float
    dobj: float
    pres: float
    dres: float
    gap_rel: float
    setup_time_s: float
    solve_time_s: float
    timing: dict = field(default_factory=dict)

    @property
    def solved(self) -> bool:
        return self.status in ("optimal", "optimal_inaccurate")


# ----------------------------------------------------------------------------------------------
# the solver
# ----------------------------------------------------------------------------------------------

def solve_conic(c, A, b, cones: dict, *, verbose: bool = False, **options) -> SdpResult:
    """Solve ``min c'x  s.t.  A x + s = b, s in K``.

    Parameters
    ----------
    c : array_like, shape (m,)
    A : sparse matrix, shape (N, m)
    b : array_like, shape (N,)
    cones : dict
        ``{"f": zero-cone rows, "l": nonnegative rows, "s": [PSD block sizes]}``, rows in that order,
        every PSD block as ``svec`` (lower triangle column by column, off-diagonals times sqrt(2)).
    verbose : bool
        log one line per iteration at INFO level (DEBUG otherwise).
    **options
        overrides of :data:`DEFAULTS`.

    Returns
    -------
    SdpResult

    Notes
    -----
    Stopping test with ``normalise="clarabel"`` (the default; the definitions Clarabel uses, infinity
    norms)::

        pres = ||A x + s - b|| / max(1, ||b|| + ||x|| + ||s||)  <= tol_feas
        dres = ||A'z + c||     / max(1, ||c|| + ||x|| + ||z||)  <= tol_feas
        gap  = |c'x + b'z|     / max(1, min(|c'x|, |b'z|))      <= tol_gap_rel

    ``normalise="l2"``: ``||r_p|| / max(1, ||b||)``, ``||r_d|| / max(1, ||c||)`` (2-norms) and the gap
    as ``max(|s'z|, |c'x + b'z|) / max(1, min(|c'x|, |b'z|))``.
    """
    opts = dict(DEFAULTS)
    unknown = set(options) - set(opts)
    if unknown:
        raise TypeError(f"unknown option(s) {sorted(unknown)}; known: {sorted(opts)}")
    opts.update(options)
    if opts["normalise"] not in ("clarabel", "l2"):
        raise ValueError(f"normalise = {opts['normalise']!r}: expected 'clarabel' or 'l2'")
    lvl = logging.INFO if verbose else logging.DEBUG
    t0 = time.perf_counter()
    f, l, psd = int(cones.get("f", 0)), int(cones.get("l", 0)), [int(k) for k in cones.get("s", [])]  # noqa: E741
    P = ConicProblem(c, A, b, f, l, psd)
    P.refine = int(opts["refine"])
    P.pcg = int(opts["pcg"])
    P.gram = False
    P.pcg_tol = float(opts["pcg_tol"])
    timing = dict(schur=0.0, factor=0.0, solve=0.0, scaling=0.0, step=0.0, residual=0.0)
    t_setup = time.perf_counter() - t0
    m, nin = P.m, P.nin
    e = identity_e(P)

    def newton(kkt, r_d, T_list, rp_in, rp_eq, scal, dl, wl):
        """Newton direction for the scaled complementarity target ``T``.

        Scaled equations (per block, ``~`` = NT-scaled): ``A dx + ds = rp``, ``A'dz + Aeq'dy = -r_d``,
        ``ds~ + dz~ = T`` with ``ds~ = R^-1 ds R^-T``, ``dz~ = R' dz R``.  Eliminating gives
        ``M dx + Aeq'dy = -r_d - A'(R^-T T R^-1 - V rp V)``.  The direction is refined against the
        explicit operator ``A' V (A .) V`` (not the rounded ``M``), ``ds = rp - A dx`` is exact and
        ``dz~ = T - ds~`` keeps the linearised complementarity exact in the scaled space.
        Returns ``dx, dy, ds, dz, ds~, dz~`` (scaled parts as lists, nonnegative block first).
        """
        t = time.perf_counter()
        u = np.empty(nin)
        if P.l:
            u[:P.l] = (T_list[0] - rp_in[:P.l] / wl) / wl
        for k, sc, T in zip(P.cones, scal, T_list[1:]):
            Rp = k.smat(rp_in[k.sl])
            u[k.sl] = k.svec(sc.Ri.T @ T @ sc.Ri - sc.V @ Rp @ sc.V)
        r1 = -r_d - P.AinT @ u
        dx, dy = kkt.solve(r1, rp_eq)

        def apply_M(dx):
            Adx = P.Ain @ dx
            w = np.empty(nin)
            if P.l:
                w[:P.l] = dl * Adx[:P.l]
            for k, sc in zip(P.cones, scal):
                w[k.sl] = k.svec(sc.V @ k.smat(Adx[k.sl]) @ sc.V)
            return P.AinT @ w, Adx

        if f == 0 and P.pcg:
            dx = pcg(lambda v: apply_M(v)[0], kkt.solve_m, r1, dx, P.pcg, P.pcg_tol)
        else:
            # safeguarded iterative refinement: keep a correction only while it lowers the residual
            def resid(dx, dy):
                Mdx, _ = apply_M(dx)
                e1 = r1 - Mdx - (P.AeqT @ dy if f else 0.0)
                e2 = rp_eq - P.Aeq @ dx if f else rp_eq
                return e1, e2, math.hypot(np.linalg.norm(e1), np.linalg.norm(e2))

            e1, e2, nrm = resid(dx, dy)
            for _ in range(P.refine):
                ddx, ddy = kkt.solve(e1, e2)
                dx2, dy2 = dx + ddx, dy + ddy
                e1b, e2b, nrm2 = resid(dx2, dy2)
                if not nrm2 < nrm:
                    break
                dx, dy, e1, e2, nrm = dx2, dy2, e1b, e2b, nrm2
                if nrm <= 1e-14 * max(1.0, float(np.linalg.norm(r1))):
                    break
        ds = rp_in - P.Ain @ dx
        dz = np.empty(nin)
        ds_sc, dz_sc = [None], [None]
        if P.l:
            ds_sc[0] = ds[:P.l] / wl
            dz_sc[0] = T_list[0] - ds_sc[0]
            dz[:P.l] = dz_sc[0] / wl
        for k, sc, T in zip(P.cones, scal, T_list[1:]):
            Ds = sc.Ri @ k.smat(ds[k.sl]) @ sc.Ri.T
            Ds = (Ds + Ds.T) / 2
            Dz = T - Ds
            ds_sc.append(Ds)
            dz_sc.append(Dz)
            dz[k.sl] = k.svec(sc.Ri.T @ Dz @ sc.Ri)
        timing["solve"] += time.perf_counter() - t
        return dx, dy, ds, dz, ds_sc, dz_sc

    def max_steps(ds_sc, dz_sc, lam_l, scal):
        t = time.perf_counter()
        ap = az = math.inf
        if P.l:
            ap = min(ap, max_step_lin(lam_l, ds_sc[0]))
            az = min(az, max_step_lin(lam_l, dz_sc[0]))
        for sc, Ds, Dz in zip(scal, ds_sc[1:], dz_sc[1:]):
            ap = min(ap, max_step_psd(sc.lam, Ds))
            az = min(az, max_step_psd(sc.lam, Dz))
        timing["step"] += time.perf_counter() - t
        return ap, az

    # ---------------- initial point (CVXOPT conelp style, with W = I) ----------------
    t = time.perf_counter()
    ident = []
    for k in P.cones:
        sc = NTScaling.__new__(NTScaling)
        sc.R = sc.Ri = sc.V = np.eye(k.n)
        sc.lam = np.ones(k.n)
        ident.append(sc)
    M = schur_complement(P, ident, np.ones(P.l), timing)
    try:
        kkt = KKTFactor(P, M, 0.0)
    except np.linalg.LinAlgError:
        return _fail(P, "numerical_error", 0, t0, t_setup, timing)
    x, yeq = kkt.solve(P.AinT @ P.bin, P.beq)
    s = P.bin - P.Ain @ x
    u, ny = kkt.solve(P.c, np.zeros(f))
    z = -(P.Ain @ u)
    y = -ny
    for v in (s, z):
        a = -min_eig(P, v) if nin else -1.0
        if a >= -1e-8 * max(float(np.linalg.norm(v)), 1.0):
            v += (1.0 + a) * e
    timing["factor"] += time.perf_counter() - t

    status, it = "max_iterations", 0
    best = None
    info = {}
    hist: list[float] = []
    for it in range(int(opts["max_iters"]) + 1):
        t = time.perf_counter()
        Ax = P.A @ x
        rp_eq = P.beq - Ax[:f]
        rp_in = P.bin - Ax[f:] - s
        ATz = P.AinT @ z + (P.AeqT @ y if f else 0.0)
        r_d = P.c + ATz
        pobj = float(P.c @ x)
        dobj = -float(P.bin @ z + P.beq @ y)
        gap = float(s @ z)
        if opts["normalise"] == "clarabel":
            # Clarabel's definitions (infinity norms, residuals relative to the iterate's size)
            nx = float(np.max(np.abs(x))) if m else 0.0
            ns = float(np.max(np.abs(s))) if nin else 0.0
            nz = max(float(np.max(np.abs(z))) if nin else 0.0, float(np.max(np.abs(y))) if f else 0.0)
            pres = max(float(np.max(np.abs(rp_eq))) if f else 0.0,
                       float(np.max(np.abs(rp_in))) if nin else 0.0) / max(1.0, P.nb_inf + nx + ns)
            dres = (float(np.max(np.abs(r_d))) if m else 0.0) / max(1.0, P.nc_inf + nx + nz)
            gap_rel = abs(pobj - dobj) / max(1.0, min(abs(pobj), abs(dobj)))
        else:
            pres = math.hypot(np.linalg.norm(rp_eq), np.linalg.norm(rp_in)) / P.nb
            dres = float(np.linalg.norm(r_d)) / P.nc
            gap_rel = max(abs(gap), abs(pobj - dobj)) / max(1.0, min(abs(pobj), abs(dobj)))
        info = dict(pobj=pobj, dobj=dobj, pres=pres, dres=dres, gap_rel=gap_rel)
        timing["residual"] += time.perf_counter() - t
        log.log(lvl, "it %3d  pobj %+.9e  dobj %+.9e  pres %.2e  dres %.2e  gap %.2e", it, pobj, dobj,
                pres, dres, gap_rel)
        if pres <= opts["tol_feas"] and dres <= opts["tol_feas"] and gap_rel <= opts["tol_gap_rel"]:
            status = "optimal"
            break
        merit = max(pres, dres, gap_rel)
        # progress towards an infeasibility certificate counts as progress (for the stall test)
        bz = -float(P.bin @ z + P.beq @ y)
        cert = float(np.linalg.norm(ATz)) / bz if bz > 0 else math.inf
        cx = -pobj
        if cx > 0:
            cert = min(cert, math.hypot(np.linalg.norm(Ax[:f]), np.linalg.norm(Ax[f:] + s)) / cx)
        hist.append(min(merit, cert))
        w = int(opts["stall_iters"])
        if len(hist) > max(2 * w, 20) and min(hist[-w:]) > 0.5 * min(hist[:-w]):
            status = "stalled"
            break
        if pres <= opts["tol_feas_inacc"] and dres <= opts["tol_feas_inacc"] and gap_rel <= opts["tol_gap_rel_inacc"]:
            if best is None or merit < best[0]:
                best = (merit, x.copy(), s.copy(), y.copy(), z.copy(), dict(info))
        # infeasibility certificates
        if bz > 0 and np.linalg.norm(ATz) / bz <= opts["tol_infeas"]:
            status = "infeasible"
            break
        if cx > 0 and math.hypot(np.linalg.norm(Ax[:f]), np.linalg.norm(Ax[f:] + s)) / cx <= opts["tol_infeas"]:
            status = "unbounded"
            break
        if it == opts["max_iters"]:
            break
        # ---------------- scaling and Schur complement ----------------
        t = time.perf_counter()
        try:
            scal = [NTScaling(k.smat(s[k.sl]), k.smat(z[k.sl])) for k in P.cones]
        except np.linalg.LinAlgError:
            status = "numerical_error"
            break
        if P.l:
            sl, zl = s[:P.l], z[:P.l]
            wl = np.sqrt(sl / zl)
            lam_l = np.sqrt(sl * zl)
            dl = zl / sl
        else:
            wl = lam_l = dl = np.zeros(0)
        timing["scaling"] += time.perf_counter() - t
        g = opts["gram"]
        P.gram = bool(g) if not isinstance(g, float) else merit < g
        M = schur_complement(P, scal, dl, timing)
        t = time.perf_counter()
        try:
            kkt = KKTFactor(P, M, opts["reg"], opts["jacobi"])
        except np.linalg.LinAlgError:
            status = "numerical_error"
            break
        timing["factor"] += time.perf_counter() - t
        mu = gap / P.nu if P.nu else 0.0
        # ---------------- predictor ----------------
        T_aff = [-lam_l] + [-np.diag(sc.lam) for sc in scal]
        dxa, dya, dsa, dza, dsa_sc, dza_sc = newton(kkt, r_d, T_aff, rp_in, rp_eq, scal, dl, wl)
        ap, az = max_steps(dsa_sc, dza_sc, lam_l, scal)
        ap, az = min(1.0, ap), min(1.0, az)
        mu_aff = float((s + ap * dsa) @ (z + az * dza)) / P.nu if P.nu else 0.0
        sigma = min(1.0, max(0.0, mu_aff / mu)) ** 3 if mu > 0 else 0.0
        # ---------------- corrector ----------------
        T_c = []
        if P.l:
            T_c.append((sigma * mu - lam_l * lam_l - dsa_sc[0] * dza_sc[0]) / lam_l)
        else:
            T_c.append(None)
        for sc, Ds, Dz in zip(scal, dsa_sc[1:], dza_sc[1:]):
            lam = sc.lam
            Q = -0.5 * (Ds @ Dz + Dz @ Ds)
            Q[np.diag_indices_from(Q)] += sigma * mu - lam * lam
            T_c.append(2.0 * Q / (lam[:, None] + lam[None, :]))
        dx, dy, ds, dz, ds_sc, dz_sc = newton(kkt, r_d, T_c, rp_in, rp_eq, scal, dl, wl)
        ap, az = max_steps(ds_sc, dz_sc, lam_l, scal)
        ap, az = min(1.0, opts["step"] * ap), min(1.0, opts["step"] * az)
        if opts["same_step"]:
            ap = az = min(ap, az)
        x = x + ap * dx
        s = s + ap * ds
        y = y + az * dy
        z = z + az * dz
        log.log(lvl, "       sigma %.2e  step p %.3f d %.3f  schur %s", sigma, ap, az,
                "gram" if P.gram else "direct")
    if status not in ("optimal", "infeasible", "unbounded") and best is not None:
        _, x, s, y, z, info = best
        status = "optimal_inaccurate"
    t_end = time.perf_counter()
    log.log(lvl, "status %s after %d iterations, %.3f s; %s", status, it, t_end - t0,
            ", ".join(f"{k} {v:.3f} s" for k, v in timing.items()))
    return SdpResult(x=x, s=np.concatenate([np.zeros(f), s]), y=np.concatenate([y, z]), status=status,
                     iterations=it, pobj=info.get("pobj", math.nan), dobj=info.get("dobj", math.nan),
                     pres=info.get("pres", math.nan), dres=info.get("dres", math.nan),
                     gap_rel=info.get("gap_rel", math.nan), setup_time_s=t_setup,
                     solve_time_s=t_end - t0 - t_setup, timing=timing)


def _fail(P, status, it, t0, t_setup, timing):
    t_end = time.perf_counter()
    nan = math.nan
    return SdpResult(x=np.full(P.m, nan), s=np.full(P.b.size, nan), y=np.full(P.b.size, nan), status=status,
                     iterations=it, pobj=nan, dobj=nan, pres=nan, dres=nan, gap_rel=nan, setup_time_s=t_setup,
                     solve_time_s=t_end - t0 - t_setup, timing=timing)

