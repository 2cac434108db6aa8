"""The linear algebra of one interior-point iteration: the Nesterov-Todd scaling of a PSD block, the Schur
complement and its factorisation, preconditioned conjugate gradients on the exact Schur operator, and the
step lengths to the cone's boundary.

Why the Schur complement is formed and solved this way (Gram form late, Jacobi scaling, PCG on the exact
operator) is told in :mod:`sdpipm.solver`; the blocks' own terms are :meth:`sdpipm.conic.PsdCone.schur`
and :meth:`sdpipm.conic.PsdCone.schur_gram`.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from sdpipm.conic import ConicProblem

__all__ = ["NTScaling", "KKTFactor", "pcg", "schur_complement", "max_step_psd", "max_step_lin"]

log = logging.getLogger(__name__)


class NTScaling:
    """Nesterov-Todd scaling of one PSD block: ``R' Z R = R^-1 S R^-T = diag(lam)``, ``W = R R'``.

    Parameters
    ----------
    S, Z : numpy.ndarray
        The block's primal slack and dual variable (symmetric, positive definite).

    Attributes
    ----------
    R, Ri : numpy.ndarray
        ``R`` and its inverse.
    lam : numpy.ndarray
        The scaled point's eigenvalues ``diag(lam)``.
    V : numpy.ndarray
        ``W^-1 = Ri' Ri``.

    Raises
    ------
    numpy.linalg.LinAlgError
        On a singular iterate.
    """

    __slots__ = ("R", "Ri", "lam", "V")

    def __init__(self, S: np.ndarray, Z: np.ndarray):
        Ls, Lz = _chol(S), _chol(Z)
        U, lam, Vt = np.linalg.svd(Lz.T @ Ls)
        if not np.all(lam > 0):
            raise np.linalg.LinAlgError("NT scaling: singular iterate")
        rl = 1.0 / np.sqrt(lam)
        self.R = (Ls @ Vt.T) * rl[None, :]
        self.Ri = rl[:, None] * (U.T @ Lz.T)
        self.lam = lam
        self.V = self.Ri.T @ self.Ri


def _chol(X: np.ndarray) -> np.ndarray:
    try:
        return np.linalg.cholesky(X)
    except np.linalg.LinAlgError:
        e, Q = np.linalg.eigh((X + X.T) / 2)
        if e.max() <= 0:
            raise
        e = np.maximum(e, e.max() * 1e-15)
        # any factor L with L L' = X serves: use Q sqrt(e) (not triangular; fine for the SVD step)
        return Q * np.sqrt(e)[None, :]


def max_step_psd(lam: np.ndarray, D: np.ndarray) -> float:
    """Largest ``a`` with ``diag(lam) + a D >= 0``."""
    r = 1.0 / np.sqrt(lam)
    e = np.linalg.eigvalsh(r[:, None] * D * r[None, :])
    return math.inf if e[0] >= 0 else -1.0 / e[0]


def max_step_lin(v: np.ndarray, dv: np.ndarray) -> float:
    """Largest ``a`` with ``v + a dv >= 0`` (``inf`` when ``dv >= 0``)."""
    neg = dv < 0
    return math.inf if not np.any(neg) else float(np.min(-v[neg] / dv[neg]))


class KKTFactor:
    """Factorisation of the Schur system ``[[M, Aeq'], [Aeq, 0]]``.

    Parameters
    ----------
    P : ConicProblem
    M : numpy.ndarray
        The Schur complement (overwritten: ``Aeq'Aeq`` added, Jacobi-scaled, regularised).
    reg : float
        Static regularisation (relative to the diagonal).
    jacobi : bool
        Jacobi-scale ``M`` before the Cholesky factorisation.

    Raises
    ------
    numpy.linalg.LinAlgError
        When ``M`` is not positive definite even after regularisation.
    """

    def __init__(self, P: ConicProblem, M: np.ndarray, reg: float, jacobi: bool = False):
        self.P = P
        if P.f:
            M += (P.AeqT @ P.Aeq).toarray()
        # Jacobi scaling + static regularisation: M ~ D (Ms + reg I) D
        if jacobi:
            dg = np.diag(M).copy()
            dg[dg <= 0] = 1.0
            self.d = 1.0 / np.sqrt(dg)
            M *= self.d[:, None]
            M *= self.d[None, :]
        else:
            self.d = np.ones(M.shape[0])
        if reg:
            M[np.diag_indices_from(M)] += reg * (1.0 if jacobi else float(np.mean(np.diag(M))))
        self.L = _cho(M)
        if P.f:
            X = self._msolve(P.AeqT.toarray())
            self.X = X
            self.Ls = _cho(np.asarray(P.Aeq @ X))

    def solve_m(self, r):
        """``M^-1 r`` with the factor of the (scaled, regularised) ``M`` (the PCG preconditioner)."""
        return self._msolve(r)

    def _msolve(self, r):
        d = self.d if r.ndim == 1 else self.d[:, None]
        return d * sla.cho_solve(self.L, d * r, check_finite=False)

    def solve(self, r1, r2):
        """The Newton system's solution ``dx, dy`` for the right-hand sides ``r1`` (variables) and ``r2``
        (equality rows; ``dy`` is empty without a zero cone)."""
        P = self.P
        if P.f:
            r1 = r1 + P.AeqT @ r2
            u = self._msolve(r1)
            dy = sla.cho_solve(self.Ls, P.Aeq @ u - r2, check_finite=False)
            dx = u - self.X @ dy
            return dx, dy
        return self._msolve(r1), np.zeros(0)


def pcg(apply, prec, b, x, maxit, tol):
    """Preconditioned conjugate gradients on ``apply(x) = b`` from ``x``; returns the iterate with the
    smallest residual seen (the preconditioner is the regularised Cholesky factor of the formed M)."""
    r = b - apply(x)
    nb = max(float(np.linalg.norm(b)), 1e-300)
    best_x, best_r = x, float(np.linalg.norm(r))
    if best_r <= tol * nb:
        return x
    zr = prec(r)
    p = zr.copy()
    rz = float(r @ zr)
    for _ in range(maxit):
        Ap = apply(p)
        pAp = float(p @ Ap)
        if not pAp > 0:
            break
        a = rz / pAp
        x = x + a * p
        r = r - a * Ap
        nr = float(np.linalg.norm(r))
        if nr < best_r:
            best_x, best_r = x, nr
        if nr <= tol * nb:
            break
        zr = prec(r)
        rz_new = float(r @ zr)
        p = zr + (rz_new / rz) * p
        rz = rz_new
    log.debug("pcg: relative residual %.2e", best_r / nb)
    return best_x


def _cho(M: np.ndarray):
    d = np.diag(M)
    scale = max(1.0, float(np.max(np.abs(d)))) if d.size else 1.0
    reg = 0.0
    for _ in range(4):
        try:
            if reg:
                M2 = M.copy()
                M2[np.diag_indices_from(M2)] += reg
            else:
                M2 = M
            return sla.cho_factor(M2, lower=True, check_finite=False)
        except np.linalg.LinAlgError:
            reg = 1e-12 * scale if reg == 0 else reg * 1000
            log.debug("Cholesky failed; regularising with %.1e", reg)
    raise np.linalg.LinAlgError("Schur complement is not positive definite")


def schur_complement(P: ConicProblem, scal, dl, timing) -> np.ndarray:
    """The Schur complement ``M = Al' diag(dl) Al + sum_k A_k' (V_k (x)_s V_k) A_k`` (dense, m x m).

    Parameters
    ----------
    P : ConicProblem
        ``P.gram`` chooses the Gram form of the PSD blocks' terms.
    scal : list of NTScaling
        One per PSD block.
    dl : numpy.ndarray
        ``z / s`` on the nonnegative rows.
    timing : dict
        Its ``"schur"`` entry is increased by the seconds spent.
    """
    t = time.perf_counter()
    M = np.zeros((P.m, P.m))
    if P.l:
        M += (P.Al.T @ sp.diags(dl) @ P.Al).toarray()
    for k, sc in zip(P.cones, scal):
        Mk = k.schur_gram(sc.Ri) if P.gram else k.schur(sc.V)
        M[np.ix_(k.J, k.J)] += Mk
    timing["schur"] += time.perf_counter() - t
    return M


