"""The project's own SDP solver, registered with cvxpy as ``SUSPENSION_IPM``: a sparse Schur-complement
primal-dual interior-point method in numpy/scipy.  It imports nothing of the project.

Modules by job: :mod:`sdpipm.conic` (the standard conic form: ``svec`` convention, PSD blocks, problem
data), :mod:`sdpipm.linalg` (NT scaling, Schur complement, factorisation, PCG, step lengths),
:mod:`sdpipm.solver` (the iteration, :func:`~sdpipm.solver.solve_conic`) and :mod:`sdpipm.cvxpy_interface`
(:class:`~sdpipm.cvxpy_interface.SuspensionIPM`, the cvxpy ``ConicSolver``)."""
