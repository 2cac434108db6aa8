"""The standard conic form the solver works on: the ``svec`` convention, one PSD block's structure and
Schur-complement term, and the problem data.

Problem (the standard conic form cvxpy hands to SCS / Clarabel)::

    minimise    c'x
    subject to  A x + s = b,   s in K = {0}^f  x  R_+^l  x  S_+^{n_1}  x ... x  S_+^{n_p}

with every PSD block stored as ``svec``: the **lower triangle, column by column**, off-diagonal
entries multiplied by ``sqrt(2)`` (cvxpy's ``TriangleKind.LOWER`` with ``PSD_SQRT2_SCALING``, the SCS
convention), so that ``svec(X)'svec(Y) = trace(XY)``.

:class:`PsdCone` holds, per block, the sparse structure from which the block's term of the Schur
complement ``A_k' (V (x)_s V) A_k`` is formed (directly, :meth:`PsdCone.schur`, or in Gram form,
:meth:`PsdCone.schur_gram`); :class:`ConicProblem` splits ``A, b`` into the equality and the inequality
rows and builds the blocks.  The iteration itself is :func:`sdpipm.solver.solve_conic`.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

__all__ = ["svec", "smat", "PsdCone", "ConicProblem", "identity_e", "min_eig"]

_SQ2 = math.sqrt(2.0)


# ----------------------------------------------------------------------------------------------
# svec convention
# ----------------------------------------------------------------------------------------------

def _tri(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Row and column indices ``(i, j)``, ``i >= j``, of the lower triangle, column by column."""
    j, i = np.triu_indices(n)  # row-major upper (r <= c) == column-major lower with (i, j) = (c, r)
    return i, j


def svec(X: np.ndarray) -> np.ndarray:
    """Lower triangle of symmetric ``X`` column by column, off-diagonals times ``sqrt(2)``."""
    X = np.asarray(X, dtype=float)
    i, j = _tri(X.shape[0])
    v = X[i, j].copy()
    v[i != j] *= _SQ2
    return v


def smat(v: np.ndarray, n: int | None = None) -> np.ndarray:
    """Inverse of :func:`svec`."""
    v = np.asarray(v, dtype=float)
    if n is None:
        n = int(round((math.sqrt(8 * v.size + 1) - 1) / 2))
    i, j = _tri(n)
    w = v.copy()
    w[i != j] /= _SQ2
    X = np.zeros((n, n))
    X[i, j] = w
    X[j, i] = w
    return X


# ----------------------------------------------------------------------------------------------
# cones
# ----------------------------------------------------------------------------------------------

class PsdCone:
    """One PSD block: its rows in ``s`` and the sparse structure used to form its Schur term.

    Parameters
    ----------
    n : int
        Order of the block (its ``svec`` has ``n (n + 1) / 2`` rows).
    off : int
        Offset of the block's rows within the inequality rows (after the nonnegative ones).
    A_rows : scipy.sparse.csr_matrix
        The block's rows of ``A``.

    Attributes
    ----------
    sl : slice
        The block's rows within the inequality rows.
    J : numpy.ndarray
        The variables (columns of ``A``) that enter this block.
    """

    def __init__(self, n: int, off: int, A_rows: sp.csr_matrix):
        self.n, self.off = n, off
        self.nt = n * (n + 1) // 2
        self.sl = slice(off, off + self.nt)
        i, j = _tri(n)
        self.i, self.j = i, j
        self.scale = np.where(i == j, 1.0, _SQ2)
        Ac = A_rows.tocsc()
        J = np.flatnonzero(np.diff(Ac.indptr))
        self.J = J
        nJ = J.size
        coo = Ac[:, J].tocoo()
        t, jj, a = coo.row.astype(np.int64), coo.col.astype(np.int64), coo.data
        T = np.unique(t)
        self.T = T
        tpos = np.full(self.nt, -1, dtype=np.int64)
        tpos[T] = np.arange(T.size)
        # A_T' (|J| x |T|), so that M_loc = A_T' svec(H)
        self.AtT = sp.csr_matrix((a, (jj, tpos[t])), shape=(nJ, T.size))
        # full-matrix entries of every F_jj (both triangles)
        it, jt, val = i[t], j[t], a / self.scale[t]
        off_d = it != jt
        E_jj = np.concatenate([jj, jj[off_d]])
        E_p = np.concatenate([it, jt[off_d]])
        E_q = np.concatenate([jt, it[off_d]])
        E_v = np.concatenate([val, val[off_d]])
        key = E_jj * n + E_p
        ukey, inv = np.unique(key, return_inverse=True)
        R = ukey.size
        self.R = R
        # Fs: row r <-> (jj, p), Fs[r, q] = F_jj[p, q]  =>  G = Fs @ V holds the rows p of F_jj V
        self.Fs = sp.csr_matrix((E_v, (inv, E_q)), shape=(R, n))
        rjj, rp = ukey // n, ukey % n
        starts = np.searchsorted(rjj, np.arange(nJ + 1))
        cnt = np.diff(starts)
        # Vblk (|J| n x R): row (jj, a) has V[a, p_r] at the columns r of group jj
        row_len = np.repeat(cnt, n)
        self.vb_indptr = np.concatenate([[0], np.cumsum(row_len)]).astype(np.int64)
        tot = int(self.vb_indptr[-1])
        # column indices: for every row (jj, a) the range starts[jj] .. starts[jj+1]
        row_start = np.repeat(np.repeat(starts[:-1], n), row_len)
        pos_in_row = np.arange(tot) - np.repeat(self.vb_indptr[:-1], row_len)
        self.vb_indices = (row_start + pos_in_row).astype(np.int32 if R < 2**31 else np.int64)
        a_of_row = np.tile(np.arange(n), nJ)
        self.vb_vidx = np.repeat(a_of_row, row_len) * n + rp[self.vb_indices]
        self.vb_shape = (nJ * n, R)
        # gather of the needed entries of H_jj = V F_jj V: svec rows T of every jj
        hidx = (np.arange(nJ)[:, None] * n + i[T][None, :]) * n + j[T][None, :]
        self.hidx = hidx.astype(np.int64)
        self.scT = self.scale[T]
        # gather of all svec entries of Ri F_jj Ri' (Gram form of the Schur term)
        self.hidx_all = ((np.arange(nJ)[:, None] * n + i[None, :]) * n + j[None, :]).astype(np.int64)

    def schur_gram(self, Ri: np.ndarray) -> np.ndarray:
        """Same as :meth:`schur` but as the Gram matrix ``B B'`` of ``B_j = svec(Ri F_j Ri')`` (``V = Ri'Ri``):
        positive semidefinite by construction and accurate relative to its diagonal."""
        G = self.Fs @ Ri.T
        Vblk = sp.csr_matrix((Ri.ravel()[self.vb_vidx], self.vb_indices, self.vb_indptr), shape=self.vb_shape)
        H = Vblk @ G
        B = H.ravel()[self.hidx_all]
        B *= self.scale[None, :]
        return _gram(B)

    def schur(self, V: np.ndarray) -> np.ndarray:
        """``A_k' (V (x)_s V) A_k`` restricted to the variables ``J`` touching this block."""
        G = self.Fs @ V
        Vblk = sp.csr_matrix((V.ravel()[self.vb_vidx], self.vb_indices, self.vb_indptr), shape=self.vb_shape)
        H = Vblk @ G
        Hs = H.ravel()[self.hidx]
        Hs *= self.scT
        return np.asarray(self.AtT @ Hs.T)

    def smat(self, v: np.ndarray) -> np.ndarray:
        """The symmetric matrix of this block's ``svec`` ``v`` (:func:`smat` with the cached indices)."""
        w = v / self.scale
        X = np.zeros((self.n, self.n))
        X[self.i, self.j] = w
        X[self.j, self.i] = w
        return X

    def svec(self, X: np.ndarray) -> np.ndarray:
        """``svec`` of this block's symmetric matrix ``X`` (:func:`svec` with the cached indices)."""
        return X[self.i, self.j] * self.scale


def _gram(B: np.ndarray) -> np.ndarray:
    """``B B'`` via the BLAS rank-k update (lower triangle), symmetrised."""
    from scipy.linalg.blas import dsyrk

    C = dsyrk(1.0, B, lower=1)
    il = np.triu_indices(C.shape[0], 1)
    C[il] = C.T[il]
    return C


# ----------------------------------------------------------------------------------------------
# the problem data
# ----------------------------------------------------------------------------------------------

class ConicProblem:
    """The data of ``min c'x  s.t.  A x + s = b, s in K``, split into equality and inequality rows.

    Parameters
    ----------
    c : array_like, shape (m,)
    A : sparse matrix, shape (N, m)
    b : array_like, shape (N,)
    f, l : int
        Number of zero-cone (equality) rows and of nonnegative rows, in that order at the top.
    psd : list of int
        Orders of the PSD blocks that follow, each as ``svec``.

    Attributes
    ----------
    Aeq, beq, Ain, bin : the equality and the inequality rows of ``A`` and ``b``
    cones : list of PsdCone
    nin : int
        Number of inequality rows.
    nu : int
        Degree of the cone.
    refine, pcg, pcg_tol, gram :
        The Newton solve's settings, set by :func:`sdpipm.solver.solve_conic` (``gram`` per iteration).

    Raises
    ------
    ValueError
        When the sizes of ``c``, ``A``, ``b`` and the cones disagree.
    """

    def __init__(self, c, A, b, f, l, psd):   # noqa: E741 - f, l, s: the cone sizes as cvxpy and SCS name them
        self.c = np.asarray(c, dtype=float).ravel()
        A = sp.csr_matrix(A, dtype=float)
        self.b = np.asarray(b, dtype=float).ravel()
        self.m = self.c.size
        nrows = f + l + sum(k * (k + 1) // 2 for k in psd)
        if A.shape != (nrows, self.m) or self.b.size != nrows:
            raise ValueError(f"A is {A.shape}, b has {self.b.size} rows; the cones need {nrows} rows "
                             f"and c has {self.m} entries")
        self.f, self.l = f, l
        self.A = A
        self.Aeq = A[:f]
        self.AeqT = self.Aeq.T.tocsr()
        self.beq = self.b[:f]
        self.Ain = A[f:]
        self.AinT = self.Ain.T.tocsr()
        self.bin = self.b[f:]
        self.Al = A[f:f + l]
        self.cones = []
        off = l  # offsets within the inequality part
        for k in psd:
            cone = PsdCone(k, off, A[f + off:f + off + k * (k + 1) // 2])
            self.cones.append(cone)
            off += cone.nt
        self.nin = off
        self.nu = l + sum(psd)  # degree of the cone
        self.nb = max(1.0, float(np.linalg.norm(self.b)))
        self.nc = max(1.0, float(np.linalg.norm(self.c)))
        self.nb_inf = float(np.max(np.abs(self.b))) if self.b.size else 0.0
        self.nc_inf = float(np.max(np.abs(self.c))) if self.c.size else 0.0
        # the Newton solve's settings (solve_conic sets them from its options)
        self.refine, self.pcg, self.pcg_tol, self.gram = 0, 0, 0.0, False


def identity_e(P: ConicProblem) -> np.ndarray:
    """The identity of the inequality cone: ones on the nonnegative rows, ``svec(I)`` on every PSD block."""
    e = np.zeros(P.nin)
    e[:P.l] = 1.0
    for k in P.cones:
        e[k.sl] = k.svec(np.eye(k.n))
    return e


def min_eig(P: ConicProblem, v: np.ndarray) -> float:
    """The smallest eigenvalue of the inequality-cone point ``v`` over all blocks (1.0 with no rows)."""
    vals = [np.min(v[:P.l])] if P.l else []
    for k in P.cones:
        vals.append(np.linalg.eigvalsh(k.smat(v[k.sl]))[0])
    return float(min(vals)) if vals else 1.0
