"""A certified bound of a ratio of quadratic forms over a simplex cut by a convex quadratic.

On a simplex where the explicit law is affine, ``V_n``, the numerator and the denominator of a
row are quadratic forms of the barycentric coordinates ``lambda`` (``A``, ``B`` and ``A_V``), and
the row's domain ``{V_n <= c}`` is ``lambda'G lambda <= 0`` with ``G = A_V - c 11'`` (``1'lambda =
1`` on the simplex).  For any ``rho``, ``mu >= 0`` and symmetric ``N >= 0`` (entrywise),

    ``lambda'(rho B - A) lambda >= lambda'(rho B - A + mu G - N) lambda``

on ``{lambda >= 0, lambda'G lambda <= 0}``, so ``rho B - A + mu G - N`` positive semidefinite
gives ``ratio <= rho`` there (the S-procedure with a nonnegative multiplier of the sign
constraints).  :func:`sublevel_ratio_bound` finds the least such ``rho`` by one semidefinite
program (Clarabel) and then *checks* the certificate with NumPy: the multipliers are clipped
to their cones and the matrix's least eigenvalue, divided by a lower bound of the
denominator, is added, so the bound does not rest on the solver's accuracy.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

__all__ = ["sublevel_ratio_bound"]


def _svec_index(k: int) -> list[tuple[int, int]]:
    """The entries of Clarabel's triangle vectorisation (upper triangle, column by column)."""
    return [(i, j) for j in range(k) for i in range(j + 1)]


def _svec(M: np.ndarray, idx) -> np.ndarray:
    r2 = math.sqrt(2.0)
    return np.array([M[i, j] * (1.0 if i == j else r2) for i, j in idx])


def sublevel_ratio_bound(A: np.ndarray, B: np.ndarray, G: np.ndarray, den_min: float) -> float:
    """An upper bound of ``lambda'A lambda / lambda'B lambda`` over the simplex cut by ``G``.

    The set is ``{lambda >= 0, 1'lambda = 1, lambda'G lambda <= 0}``; ``den_min > 0`` is a lower
    bound of ``lambda'B lambda`` on the simplex (the caller's, e.g. the least ``V_n``).  With
    ``M = rho B - A + mu G - N`` and ``e = max(0, -lambda_min(M))``, ``lambda'(rho B - A)lambda
    >= -e |lambda|^2 >= -e`` there, so the ratio is at most ``rho + e / den_min``.  ``inf`` where
    the program fails or ``den_min`` is not positive.
    """
    import clarabel

    k = A.shape[0]
    if not den_min > 0:
        return math.inf
    idx = _svec_index(k)
    off = [(i, j) for i, j in idx if i != j]
    nv = 2 + len(off)  # rho, mu, N_ij (i < j): the diagonal of N only lowers the bound's room
    m = len(idx)
    Amat = np.zeros((m + 1 + len(off), nv))
    Amat[:m, 0] = -_svec(B, idx)
    Amat[:m, 1] = -_svec(G, idx)
    for t, (i, j) in enumerate(off):
        E = np.zeros((k, k))
        E[i, j] = E[j, i] = 1.0
        Amat[:m, 2 + t] = _svec(E, idx)
    Amat[m:, 1:] = -np.eye(1 + len(off))
    b = np.zeros(Amat.shape[0])
    b[:m] = _svec(-A, idx)
    q = np.zeros(nv)
    q[0] = 1.0
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.max_iter = 200
    cones = [clarabel.PSDTriangleConeT(k), clarabel.NonnegativeConeT(1 + len(off))]
    try:
        sol = clarabel.DefaultSolver(
            sp.csc_matrix((nv, nv)), q, sp.csc_matrix(Amat), b, cones, s
        ).solve()
    except Exception:  # noqa: BLE001 - any solver failure means no bound from this route
        return math.inf
    if str(sol.status) not in ("Solved", "AlmostSolved"):
        return math.inf
    x = np.array(sol.x)
    rho, mu = float(x[0]), max(float(x[1]), 0.0)
    N = np.zeros((k, k))
    for t, (i, j) in enumerate(off):
        N[i, j] = N[j, i] = max(float(x[2 + t]), 0.0)
    M = rho * B - A + mu * G - N
    M = 0.5 * (M + M.T)
    e = max(0.0, -float(np.linalg.eigvalsh(M)[0]))
    scale = float(np.abs(A).max() + abs(rho) * np.abs(B).max() + mu * np.abs(G).max() + N.max())
    return rho + (e + 1e-12 * scale) / den_min
