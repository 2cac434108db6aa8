"""The cvxpy interface of the solver: :class:`SuspensionIPM`, a ``ConicSolver`` that hands cvxpy's conic data
(zero, nonnegative and PSD cones, ``svec`` lower triangle with ``sqrt(2)`` scaling) to
:func:`sdpipm.solver.solve_conic` and maps its :class:`~sdpipm.solver.SdpResult` back
(``prob.solve(solver=SuspensionIPM(), **options)``, options: :data:`sdpipm.solver.DEFAULTS`).

The class is built on first use (``SuspensionIPM`` is looked up through the module's ``__getattr__``), so that
importing this module does not import cvxpy.
"""

from __future__ import annotations

from sdpipm.solver import SdpResult, solve_conic

__all__ = ["SOLVER_NAME", "SuspensionIPM"]   # noqa: F822 - SuspensionIPM comes from __getattr__ below

#: the name the cvxpy hook answers to (``design(..., solver=SOLVER_NAME)``)
SOLVER_NAME = "SUSPENSION_IPM"


def _make_cvxpy_solver():
    import cvxpy.settings as s
    from cvxpy.constraints import SvecPSD
    from cvxpy.error import SolverError
    from cvxpy.reductions.solution import Solution, failure_solution
    from cvxpy.reductions.solvers import utilities
    from cvxpy.reductions.solvers.conic_solvers.conic_solver import ConicSolver
    from cvxpy.utilities.psd_utils import TriangleKind

    class SuspensionIPM(ConicSolver):
        """cvxpy interface: ``prob.solve(solver=SuspensionIPM(), **options)``
        (options: :data:`sdpipm.solver.DEFAULTS`)."""

        MIP_CAPABLE = False
        # cvxpy's own annotations declare the two PSD settings None and its constraint list without SvecPSD
        SUPPORTED_CONSTRAINTS = ConicSolver.SUPPORTED_CONSTRAINTS + [SvecPSD]  # type: ignore[list-item]
        PSD_TRIANGLE_KIND = TriangleKind.LOWER  # type: ignore[assignment]
        PSD_SQRT2_SCALING = True  # type: ignore[assignment]
        STATUS_MAP = {"optimal": s.OPTIMAL, "optimal_inaccurate": s.OPTIMAL_INACCURATE,
                      "infeasible": s.INFEASIBLE, "unbounded": s.UNBOUNDED,
                      "max_iterations": s.USER_LIMIT, "numerical_error": s.SOLVER_ERROR,
                      "stalled": s.SOLVER_ERROR}

        def name(self):
            return SOLVER_NAME

        def import_solver(self) -> None:
            return None

        def cite(self, data):
            return ""

        def solve_via_data(self, data, warm_start: bool, verbose: bool, solver_opts, solver_cache=None):
            dims = data[ConicSolver.DIMS]
            if dims.soc or dims.exp or dims.p3d or getattr(dims, "pnd", None):
                raise SolverError(f"{SOLVER_NAME} handles zero, nonnegative and PSD cones only")
            return solve_conic(data[s.C], data[s.A], data[s.B],
                               dict(f=dims.zero, l=dims.nonneg, s=list(dims.psd)), verbose=verbose,
                               **solver_opts)

        def invert(self, solution: SdpResult, inverse_data):
            status = self.STATUS_MAP.get(solution.status, s.SOLVER_ERROR)
            attr = {s.SOLVE_TIME: solution.solve_time_s, s.SETUP_TIME: solution.setup_time_s,
                    s.NUM_ITERS: solution.iterations, s.EXTRA_STATS: solution}
            if status in s.SOLUTION_PRESENT:
                zero = inverse_data[ConicSolver.DIMS].zero
                dual_vars = utilities.get_dual_values(solution.y[:zero], utilities.extract_dual_value,
                                                      inverse_data[self.EQ_CONSTR])
                dual_vars.update(utilities.get_dual_values(solution.y[zero:], utilities.extract_dual_value,
                                                           inverse_data[self.NEQ_CONSTR]))
                return Solution(status, solution.pobj + inverse_data[s.OFFSET],
                                {inverse_data[self.VAR_ID]: solution.x}, dual_vars, attr)
            return failure_solution(status, attr)

    return SuspensionIPM


def __getattr__(name):
    # the cvxpy subclass is built on first use so that importing this module does not import cvxpy
    if name == "SuspensionIPM":
        cls = _make_cvxpy_solver()
        globals()["SuspensionIPM"] = cls
        return cls
    raise AttributeError(name)
