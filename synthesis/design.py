"""Controllers I, II and III of Pang et al. (2019): Theorem 2 (and the bounded-real lemma) solved with
cvxpy, every LMI re-checked in numpy.

* **I**  - preview + delay: Theorem 2 on the preview-augmented model (eq. 13), n = 10.
* **II** - no preview + delay: Theorem 2 on the plain half-car (eq. 3), n = 8, w = [dzrf, dzrr].
* **III** - preview, designed without the delay: bounded-real lemma on eq. 13 with tau = 0.

All three carry the row-by-row generalised-H2 constraints (see :mod:`synthesis.lmi`) unless the spec
says ``w_l2_bound = "none"``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sdpipm import cvxpy_interface as sdp
from suspension_core.errors import InfeasibleSpecError, SolverError
from suspension_core.params import DesignSpec, VehicleParams
from synthesis import lmi
from synthesis.polytope import vertex_models
from vehicle.halfcar import AUG_STATE_NAMES, AUG_STATE_UNITS, STATE_NAMES, STATE_UNITS, PreviewModel

__all__ = ["CONTROLLERS", "SolveInfo", "GainDesign", "design", "verify_design", "SOLVER_PRESETS", "scaled_models",
           "make_lmi_vars", "solve_lmis", "lmi_values"]

log = logging.getLogger(__name__)

CONTROLLERS: dict[str, dict[str, Any]] = {
    "I": dict(preview=True, delay=True, label="preview + delay (Theorem 2 on eq. 13)"),
    "II": dict(preview=False, delay=True, label="no preview + delay (Theorem 2 on eq. 3)"),
    "III": dict(preview=True, delay=False, label="preview, designed without the delay (bounded-real lemma)"),
}

#: solver settings that reach status 'optimal' on the scaled problem (see benchmarks/bench_synthesis.py)
SOLVER_PRESETS: dict[str, dict] = {
    "CLARABEL": dict(tol_gap_rel=1e-6, tol_gap_abs=1e-6, tol_feas=1e-7, static_regularization_constant=1e-7),
    "SCS": dict(eps_abs=1e-7, eps_rel=1e-7, max_iters=200000),
    "SDPA": dict(),
    "CVXOPT": dict(),
    # COPT's SDP barrier (pip install coptpy; bundled licence: <= 2000 variables and constraints,
    # non-commercial use). Default tolerances reach 'optimal' on Controller I in ~2.5 s.
    "COPT": dict(),
    # sdpipm/solver.py: sparse Schur-complement primal-dual IPM (numpy/scipy); Clarabel's stopping
    # test (feasibility 1e-7, relative gap 1e-6), i.e. the same tolerances as the CLARABEL preset
    sdp.SOLVER_NAME: dict(tol_feas=1e-7, tol_gap_rel=1e-6),
}

#: strictness margin of the LMIs in scaled coordinates: every "< 0" is solved as "<= -MARGIN I"
MARGIN = 1e-6


@dataclass(frozen=True)
class SolveInfo:
    """How the SDP was solved."""

    solver: str
    status: str
    iterations: int | None
    setup_time_s: float
    solve_time_s: float
    wall_time_s: float
    formulation: str
    n_variables: int
    n_lmis: int
    options: dict = field(default_factory=dict)


@dataclass(frozen=True)
class GainDesign:
    """A designed state-feedback gain ``u = K xg`` (SI units) and its certificate."""

    controller: str
    K: np.ndarray
    state_names: tuple[str, ...]
    state_units: tuple[str, ...]
    gamma: float
    preview: bool
    delay_certified: tuple[float, float]
    masses: tuple[float, float]
    w_l2_bound: float | None
    solve: SolveInfo
    lmi_margins: dict[str, float]
    #: design method (:data:`synthesis.robust.METHODS`); ``"paper"`` for Theorem 2 / the BRL
    method: str = "paper"
    #: method-specific record (e.g. the H2 bound of the comfort design)
    extra: dict = field(default_factory=dict)

    @property
    def verified(self) -> bool:
        """Every LMI holds strictly when recomputed in numpy from the returned variables."""
        return all(v < 0 for v in self.lmi_margins.values())


def scaled_models(p: VehicleParams, spec: DesignSpec, preview: bool) -> tuple[list[PreviewModel], lmi.Scaling]:
    """The polytope's vertex models in the SDP's scaled coordinates (:func:`synthesis.lmi.default_scaling`)
    and the scaling, shared by the paper's design and the rcc design."""
    models = vertex_models(p, spec, preview)
    sc = lmi.default_scaling(models, spec.umax)
    return [lmi.scale_model(m, sc) for m in models], sc


def _blocks(kind: str, ms: list[PreviewModel], v, spec: DesignSpec, be: str, form: str, gh2: str = "all"):
    """All LMI blocks of one design, for back end 'cvx' or 'np'."""
    if be == "cvx":
        import cvxpy as cp

        bmat, zeros, eye = cp.bmat, np.zeros, np.eye
    else:
        bmat, zeros, eye = lmi.np_block, np.zeros, np.eye
    out = []
    if kind == "delay":
        out += lmi.delay_lmis(ms, v, spec.tau_min, spec.tau_max, bmat, zeros, eye, form=form,
                              cross=(form == "published"))
        for nm in ("Q1", "Q2", "S1", "S2"):
            out.append(lmi.LmiBlock(f"{nm} > 0", getattr(v, nm), +1))
    else:
        out += lmi.brl_lmis(ms, v.P, v.K, v.g, bmat, zeros, eye)
        out.append(lmi.LmiBlock("P > 0", v.P, +1))
    if spec.gh2 and gh2 != "none":
        rows = lmi.gh2_rows(ms[0], v.P, v.K, float(spec.w_l2_bound), bmat)
        groups = {"defl": rows[0:2], "tyre": rows[2:4], "u": rows[4:6]}
        for gname, grp in groups.items():
            if gh2 == "all" or gh2 == gname:
                out += grp
    return out


def make_lmi_vars(kind: str, n: int, N: int, nv: int, form: str):
    """The cvxpy variables of Theorem 2 (``kind="delay"``) or of the bounded-real lemma (``"brl"``).

    Parameters
    ----------
    n, N, nv : int
        state dimension, rows of the free-weighting matrices (``4 n + nw``), polytope vertices.
    form : {"reduced", "published"}
        ``published`` adds the theorem's X matrices, which the reduced form eliminates.
    """
    import cvxpy as cp

    sym = lambda: cp.Variable((n, n), symmetric=True)  # noqa: E731
    if kind == "brl":
        return lmi.DelayLmiVars(P=sym(), Q1=None, Q2=None, S1=None, S2=None, K=cp.Variable((2, n)),
                                g=cp.Variable(nonneg=True))
    return lmi.DelayLmiVars(
        P=sym(), Q1=sym(), Q2=sym(), S1=sym(), S2=sym(), K=cp.Variable((2, n)),
        X=[cp.Variable((N, n)) for _ in range(nv)] if form == "published" else [],
        Y=[cp.Variable((N, n)) for _ in range(nv)], M=[cp.Variable((N, n)) for _ in range(nv)],
        g=cp.Variable(nonneg=True))


def solve_lmis(kind, ms, spec, form, solver, options, gh2="all", verbose=False):
    """Build and solve the LMIs of ``kind`` over the vertex models ``ms``; returns ``(variables, SolveInfo)``.

    ``gh2`` selects the generalised-H2 rows (``"all"``, ``"none"`` or one group: ``"defl"``, ``"tyre"``,
    ``"u"``); a solver failure is a status (``"solver_error"``), not an exception.  Read the values with
    :func:`lmi_values`.
    """
    import cvxpy as cp

    n, nw = ms[0].n, ms[0].Bg1.shape[1]
    v = make_lmi_vars(kind, n, 4 * n + nw, len(ms), form)
    t0 = time.perf_counter()
    blocks = _blocks(kind, ms, v, spec, "cvx", form, gh2)
    prob = cp.Problem(cp.Minimize(v.g), lmi.cvx_constraints(blocks, MARGIN))
    opts = dict(SOLVER_PRESETS.get(solver, {}))
    opts.update(options or {})
    t1 = time.perf_counter()
    # our own solver is not registered with cvxpy: hand it over as a custom-solver instance
    solver_arg = sdp.SuspensionIPM() if solver == sdp.SOLVER_NAME else solver
    try:
        prob.solve(solver=solver_arg, verbose=verbose, **opts)
        status = prob.status
    except cp.error.SolverError as exc:
        log.warning("%s failed: %s", solver, exc)
        status = "solver_error"
    t2 = time.perf_counter()
    stats = prob.solver_stats
    info = SolveInfo(solver=solver, status=status, iterations=getattr(stats, "num_iters", None),
                     setup_time_s=t1 - t0, solve_time_s=(t2 - t1), wall_time_s=t2 - t0, formulation=form,
                     n_variables=int(sum(x.size for x in prob.variables())), n_lmis=len(blocks), options=opts)
    return v, info


def _diagnose(kind, ms, spec, form, solver, options) -> str:
    """Name the constraint set that makes the design infeasible."""
    v, info = solve_lmis(kind, ms, spec, form, solver, options, gh2="none")
    core = "delay LMIs (eq. 21-22)" if kind == "delay" else "bounded-real LMIs"
    if info.status not in ("optimal", "optimal_inaccurate"):
        return (f"the {core} alone are infeasible for tau in [{spec.tau_min_ms}, {spec.tau_max_ms}] ms "
                f"and ms in [{spec.ms_min}, {spec.ms_max}] kg")
    culprits = []
    for grp, label in (("defl", "suspension-deflection"), ("tyre", "tyre-load"), ("u", "actuator-force")):
        _, gi = solve_lmis(kind, ms, spec, form, solver, options, gh2=grp)
        if gi.status not in ("optimal", "optimal_inaccurate"):
            culprits.append(label)
    which = ", ".join(culprits) if culprits else "deflection, tyre-load and actuator (only together)"
    return (f"the generalised-H2 rows ({which}) with design.w_l2_bound = {spec.w_l2_bound} cannot hold "
            f"together with the {core}; lower w_l2_bound or set it to 'none'")


def lmi_values(v):
    """The numeric values of :func:`make_lmi_vars`' variables after a solve (``DelayLmiVars`` of arrays)."""
    def val(x):
        return None if x is None else np.asarray(x.value, dtype=float)

    return lmi.DelayLmiVars(P=val(v.P), Q1=val(v.Q1), Q2=val(v.Q2), S1=val(v.S1), S2=val(v.S2), K=val(v.K),
                            X=[val(x) for x in v.X], Y=[val(x) for x in v.Y], M=[val(x) for x in v.M],
                            g=float(v.g.value))


def verify_design(kind: str, ms: list[PreviewModel], vals, spec: DesignSpec) -> dict[str, float]:
    """Recompute every LMI of the *published* theorem from numeric variables; return for each the
    largest eigenvalue of ``sign * -M`` (negative means it holds strictly)."""
    if kind == "delay" and not vals.X:
        nw = ms[0].Bg1.shape[1]
        xs = lmi.free_weighting_x(vals.P, vals.S1, spec.tau_min, nw)
        vals = lmi.DelayLmiVars(P=vals.P, Q1=vals.Q1, Q2=vals.Q2, S1=vals.S1, S2=vals.S2, K=vals.K,
                                X=[xs for _ in ms], Y=vals.Y, M=vals.M, g=vals.g)
    return lmi.numpy_margins(_blocks(kind, ms, vals, spec, "np", "published"))


def design(p: VehicleParams, spec: DesignSpec, controller: str, *, solver: str = sdp.SOLVER_NAME,
           form: str = "reduced", options: dict | None = None, verbose: bool = False) -> GainDesign:
    """Solve the design SDP for Controller ``"I"``, ``"II"`` or ``"III"``.

    Raises
    ------
    InfeasibleSpecError
        the spec admits no controller; the message names the constraint set responsible.
    SolverError
        the solver failed without proving infeasibility, or the returned point does not pass the
        numpy re-check of every LMI.
    """
    if controller not in CONTROLLERS:
        raise ValueError(f"controller = {controller!r}: expected one of {', '.join(CONTROLLERS)}")
    c = CONTROLLERS[controller]
    import cvxpy as cp

    known = set(cp.installed_solvers()) | {"SUSPENSION_IPM"}
    if solver not in known:
        from suspension_core.errors import ConfigError

        raise ConfigError(f"solver = {solver!r}: expected one of the installed solvers {', '.join(sorted(known))}")
    kind = "delay" if c["delay"] else "brl"
    if kind == "delay" and spec.tau_min <= 0:
        form = "published"
    ms, sc = scaled_models(p, spec, c["preview"])
    log.info("Controller %s: %s; %s formulation, solver %s", controller, c["label"], form, solver)
    v, info = solve_lmis(kind, ms, spec, form, solver, options, verbose=verbose)
    if info.status in ("infeasible", "infeasible_inaccurate"):
        raise InfeasibleSpecError(f"Controller {controller}: " + _diagnose(kind, ms, spec, form, solver, options))
    if info.status not in ("optimal", "optimal_inaccurate") or v.g.value is None:
        raise SolverError(f"Controller {controller}: solver {solver} ended with status {info.status!r} "
                          f"after {info.solve_time_s:.1f} s")
    vals = lmi_values(v)
    margins = verify_design(kind, ms, vals, spec)
    worst = max(margins, key=lambda k: margins[k])
    if margins[worst] >= 0:
        raise SolverError(f"Controller {controller}: returned point violates {worst} "
                          f"(eigenvalue {margins[worst]:.3g} >= 0) when recomputed in numpy")
    Kt = vals.K @ np.linalg.inv(vals.P)
    K = sc.gain_from_scaled(Kt)
    names = AUG_STATE_NAMES if c["preview"] else STATE_NAMES
    units = AUG_STATE_UNITS if c["preview"] else STATE_UNITS
    gamma = float(np.sqrt(vals.g))
    log.info("Controller %s: gamma = %.5g (%s, %s iterations, %.1f s)", controller, gamma, info.status,
             info.iterations, info.wall_time_s)
    return GainDesign(controller=controller, K=K, state_names=names, state_units=units, gamma=gamma,
                      preview=c["preview"], delay_certified=(spec.tau_min, spec.tau_max) if c["delay"] else (0.0, 0.0),
                      masses=(spec.ms_min, spec.ms_max),
                      w_l2_bound=float(spec.w_l2_bound) if spec.gh2 else None, solve=info, lmi_margins=margins)
