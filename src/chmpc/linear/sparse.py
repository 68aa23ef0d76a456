"""The sparse (states kept) QP of a linear constraint-horizon MPC, built once.

``z = [U; x(1); ..; x(N)]`` with the dynamics as equality rows and bounds
``l0 + Lx x0 <= A z <= u0 + Ux x0``: for long horizons and independent cross-checks.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from chmpc.model.problem import MPCProblem

__all__ = ["SparseQP"]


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
        Qs = [cost.Q] * (N - 1) + [P_term]
        self.P = (
            2.0 * sp.block_diag([sp.kron(sp.eye(N), cost.R)] + [sp.csc_matrix(q) for q in Qs])
        ).tocsc()

        def xcol(i):  # column slice of x(i), i >= 1, in z
            return slice(nu + (i - 1) * n, nu + i * n)

        rows_A, l0, u0, Lx, Ux = [], [], [], [], []

        def add(block, lo, hi, lo_x=None, hi_x=None):
            r = block.shape[0]
            rows_A.append(sp.csr_matrix(block))
            l0.append(np.broadcast_to(lo, (r,)).astype(float))
            u0.append(np.broadcast_to(hi, (r,)).astype(float))
            Lx.append(np.zeros((r, n)) if lo_x is None else lo_x)
            Ux.append(np.zeros((r, n)) if hi_x is None else hi_x)

        # dynamics: x(i+1) - A x(i) - B u(i) = 0, with x(0) = x0 moved to the bounds
        for i in range(N):
            blk = np.zeros((n, self.n_var))
            blk[:, xcol(i + 1)] = np.eye(n)
            blk[:, i * m : (i + 1) * m] = -B
            if i == 0:
                add(blk, 0.0, 0.0, A.copy(), A.copy())
            else:
                blk[:, xcol(i)] = -A
                add(blk, 0.0, 0.0)
        if cons.inputs is not None:
            blk = sp.hstack([sp.eye(nu), sp.csr_matrix((nu, nx))])
            add(blk.toarray(), np.tile(cons.inputs.lower, N), np.tile(cons.inputs.upper, N))
        for poly in cons.input_polytopes:
            for i in range(N):
                blk = np.zeros((poly.G.shape[0], self.n_var))
                blk[:, i * m : (i + 1) * m] = poly.G
                add(blk, -np.inf, poly.g)
        n_poly = len(cons.state_polytopes)
        for poly, hor in zip(cons.state_polytopes, problem.horizons[:n_poly], strict=True):
            for i in range(1, hor + 1):
                blk = np.zeros((poly.H.shape[0], self.n_var))
                blk[:, xcol(i)] = poly.H
                add(blk, -np.inf, poly.h)
        for bar, hor in zip(cons.barriers, problem.horizons[n_poly:], strict=True):
            keep = 1.0 - bar.gamma
            for i in range(hor):
                # c x(i+1) - (1 - gamma) c x(i) >= -gamma d
                blk = np.zeros((1, self.n_var))
                blk[0, xcol(i + 1)] = bar.c
                lo_x = None
                if i == 0:
                    lo_x = (keep * bar.c)[None, :]
                else:
                    blk[0, xcol(i)] = -keep * bar.c
                add(blk, -bar.gamma * bar.d, np.inf, lo_x=lo_x)
        self.A = sp.vstack(rows_A).tocsc()
        self.l0, self.u0 = np.concatenate(l0), np.concatenate(u0)
        self.Lx, self.Ux = np.vstack(Lx), np.vstack(Ux)
        self.q = np.zeros(self.n_var)

    def bounds(self, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return the constraint bounds ``(l, u)`` at ``x0``."""
        return self.l0 + self.Lx @ x0, self.u0 + self.Ux @ x0

    def inputs_of(self, z: np.ndarray) -> np.ndarray:
        """Return the flat input sequence ``U`` contained in ``z``."""
        return z[: self.problem.N * self.problem.n_u]
