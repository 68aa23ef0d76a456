"""The sparse (states kept) QP of a linear constraint-horizon MPC, built once.

``z = [U; x(1); ..; x(N)]`` with the dynamics as equality rows and bounds
``l0 + Lx x0 <= A z <= u0 + Ux x0``: for long horizons and independent cross-checks.  The
matrices are assembled from index arrays, so memory and time grow linearly with ``N``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from chmpc.model.problem import MPCProblem

__all__ = ["SparseQP", "sparse_bytes"]


def sparse_bytes(n_x: int, n_u: int, N: int, n_rows_per_step: int = 0) -> int:
    """Estimated memory of the sparse QP with OSQP, in bytes (before building it).

    The constraint matrix, its bounds and OSQP's factorised KKT system are banded with a
    band of about ``n + m`` plus the constraint rows of a step; a generous constant covers
    the solver's work vectors.
    """
    band = n_x + n_u + n_rows_per_step
    return 8 * 24 * N * band * (band + n_x + 2)


def _tiled(block: np.ndarray, count: int, row0: int, row_step: int, col0: int, col_step: int):
    """COO entries of ``count`` copies of the dense ``block`` (zeros skipped).

    Copy ``k`` has its top-left corner at ``(row0 + k row_step, col0 + k col_step)``.
    """
    r, c = np.nonzero(block)
    k = np.arange(count)[:, None]
    rows = (row0 + k * row_step + r[None, :]).ravel()
    cols = (col0 + k * col_step + c[None, :]).ravel()
    vals = np.broadcast_to(block[r, c], (count, r.size)).ravel()
    return rows, cols, vals


class SparseQP:
    """The sparse (states kept) QP of an :class:`~chmpc.model.problem.MPCProblem`.

    Decision variable ``z = [u(0); ..; u(N-1); x(1); ..; x(N)]``; cost ``0.5 z'Pz + x0'Qx0``;
    constraints ``l0 + Lx x0 <= A z <= u0 + Ux x0`` (equality rows have ``l = u``).

    Attributes
    ----------
    P : scipy.sparse.csc_matrix
    A : scipy.sparse.csc_matrix
    l0, u0 : ndarray
    Lx, Ux : ndarray
        Dense (rows, n) maps from ``x0`` to the bounds (mostly zero).
    """

    def __init__(self, problem: MPCProblem):
        self.problem = problem
        sysm, cost, cons = problem.system, problem.cost, problem.constraints
        A, B, N = sysm.A, sysm.B, problem.N
        n, m = sysm.n_x, sysm.n_u
        nu, nx = N * m, N * n
        self.n_var = nu + nx
        P_term = np.zeros((n, n)) if cost.P is None else cost.P
        blocks = [sp.kron(sp.identity(N), sp.csr_matrix(cost.R))]
        if N > 1:
            blocks.append(sp.kron(sp.identity(N - 1), sp.csr_matrix(cost.Q)))
        blocks.append(sp.csr_matrix(P_term))
        self.P = (2.0 * sp.block_diag(blocks, format="csc")).tocsc()
        self.P.eliminate_zeros()

        rows, cols, vals = [], [], []
        lo, hi, lo_x, hi_x = [], [], {}, {}  # lo_x / hi_x: row -> (n,) coefficient of x0
        r0 = 0

        def put(entries):
            rows.append(entries[0])
            cols.append(entries[1])
            vals.append(entries[2])

        # dynamics: x(i+1) - A x(i) - B u(i) = 0, with x(0) = x0 moved to the bounds
        put(_tiled(np.eye(n), N, 0, n, nu, n))
        put(_tiled(-B, N, 0, n, 0, m))
        if N > 1:
            put(_tiled(-A, N - 1, n, n, nu, n))
        lo.append(np.zeros(nx))
        hi.append(np.zeros(nx))
        for a in range(n):
            lo_x[a] = hi_x[a] = A[a]
        r0 = nx
        if cons.inputs is not None:
            put(_tiled(np.eye(m), N, r0, m, 0, m))
            lo.append(np.tile(cons.inputs.lower, N).astype(float))
            hi.append(np.tile(cons.inputs.upper, N).astype(float))
            r0 += nu
        for poly in cons.input_polytopes:
            p = poly.G.shape[0]
            put(_tiled(poly.G, N, r0, p, 0, m))
            lo.append(np.full(N * p, -np.inf))
            hi.append(np.tile(poly.g, N).astype(float))
            r0 += N * p
        n_poly = len(cons.state_polytopes)
        for poly, hor in zip(cons.state_polytopes, problem.horizons[:n_poly], strict=True):
            p = poly.H.shape[0]
            if hor:
                put(_tiled(poly.H, hor, r0, p, nu, n))
            lo.append(np.full(hor * p, -np.inf))
            hi.append(np.tile(poly.h, hor).astype(float))
            r0 += hor * p
        for bar, hor in zip(cons.barriers, problem.horizons[n_poly:], strict=True):
            keep = 1.0 - bar.gamma
            # c x(i+1) - (1 - gamma) c x(i) >= -gamma d, i = 0 .. hor-1 (x(0) = x0 in the bound)
            if hor:
                put(_tiled(bar.c[None, :], hor, r0, 1, nu, n))
            if hor > 1:
                put(_tiled(-keep * bar.c[None, :], hor - 1, r0 + 1, 1, nu, n))
            if hor:
                lo_x[r0] = keep * bar.c
            lo.append(np.full(hor, -bar.gamma * bar.d))
            hi.append(np.full(hor, np.inf))
            r0 += hor
        self.A = sp.csc_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
            shape=(r0, self.n_var),
        )
        self.l0, self.u0 = np.concatenate(lo), np.concatenate(hi)
        self.Lx, self.Ux = np.zeros((r0, n)), np.zeros((r0, n))
        for r, coef in lo_x.items():
            self.Lx[r] = coef
        for r, coef in hi_x.items():
            self.Ux[r] = coef
        self.q = np.zeros(self.n_var)

    def bounds(self, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return the constraint bounds ``(l, u)`` at ``x0``."""
        return self.l0 + self.Lx @ x0, self.u0 + self.Ux @ x0

    def inputs_of(self, z: np.ndarray) -> np.ndarray:
        """Return the flat input sequence ``U`` contained in ``z``."""
        return z[: self.problem.N * self.problem.n_u]

    def states_of(self, x0: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Return the predicted states ``x(0) .. x(N)`` contained in ``z`` (an (N+1, n) array)."""
        N, n = self.problem.N, self.problem.n_x
        X = np.empty((N + 1, n))
        X[0] = x0
        X[1:] = z[N * self.problem.n_u :].reshape(N, n)
        return X

    def value(self, x0: np.ndarray, z: np.ndarray) -> float:
        """Return the true cost ``0.5 z'Pz + x0'Qx0`` of ``z`` from ``x0``."""
        return float(0.5 * z @ (self.P @ z) + x0 @ self.problem.cost.Q @ x0)
