"""The project's own SDP solver (:mod:`sdpipm.solver`, registered with cvxpy as ``SUSPENSION_IPM``): a sparse
Schur-complement primal-dual interior-point method in numpy/scipy.  It imports nothing of the project."""
