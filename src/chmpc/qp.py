"""Quadratic programs of the constraint-horizon MPC, built once per problem.

Two formulations of the same problem (paper eq. 2 for linear ``f`` and quadratic ``l``):

* :class:`CondensedQP` eliminates the states: decision variable ``U = [u(0); ..; u(N-1)]``,
  ``min 0.5 U'HU + (F x0)'U`` subject to ``lb <= U <= ub`` and ``G U <= w + E x0``.  The true
  cost is ``0.5 U'HU + (F x0)'U + x0'Y x0``.  Dense and small: for active-set solvers.
* :class:`SparseQP` keeps the states: ``z = [U; x(1); ..; x(N)]`` with the dynamics as
  equality rows and bounds ``l0 + Lx x0 <= A z <= u0 + Ux x0``.  Sparse: for long horizons and
  for independent cross-checks.

Everything that does not depend on ``x0`` is precomputed, so that a solve only forms a few
matrix-vector products.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .problem import MPCProblem

__all__ = ["CondensedQP", "SparseQP", "prediction_matrices"]


def prediction_matrices(A: np.ndarray, B: np.ndarray, N: int) -> tuple[np.ndarray, np.ndarray]:
    """Return ``Phi`` ((N+1)n x n) and ``Gamma`` ((N+1)n x Nm) with ``X = Phi x0 + Gamma U``.

    ``X`` stacks ``x(0) .. x(N)``; block row ``i`` of ``Gamma`` is
    ``[A^{i-1} B, .., A B, B, 0, .., 0]``.
    """
    n, m = B.shape
    Phi = np.zeros(((N + 1) * n, n))
    Gamma = np.zeros(((N + 1) * n, N * m))
    Phi[:n] = np.eye(n)
    for i in range(1, N + 1):
        Phi[i * n : (i + 1) * n] = A @ Phi[(i - 1) * n : i * n]
        Gamma[i * n : (i + 1) * n, : (i - 1) * m] = A @ Gamma[(i - 1) * n : i * n, : (i - 1) * m]
        Gamma[i * n : (i + 1) * n, (i - 1) * m : i * m] = B
    return Phi, Gamma


@dataclass(frozen=True, eq=False)
class _Rows:
    """General inequality rows ``G U <= w + E x0`` plus a label per row."""

    G: np.ndarray
    w: np.ndarray
    E: np.ndarray
    labels: tuple[tuple[str, int], ...]


class CondensedQP:
    """The condensed (state-eliminated) QP of an :class:`~chmpc.problem.MPCProblem`.

    Parameters
    ----------
    problem : MPCProblem

    Attributes
    ----------
    H : ndarray (Nm, Nm)
        Hessian, ``2 (Gamma' Qbar Gamma + Rbar)``; positive definite because ``R`` is.
    F : ndarray (Nm, n)
        Linear term ``f = F x0``.
    Y : ndarray (n, n)
        Constant term ``x0' Y x0`` of the cost.
    lb, ub : ndarray (Nm,) or None
        Simple bounds on ``U`` from the input box (``None`` without one).
    G, w, E : ndarrays
        General rows ``G U <= w + E x0`` (input polytopes, state polytopes, CBF conditions).
    row_labels : tuple of (str, int)
        For each general row, the group name and the predicted step it constrains.
    """

    def __init__(self, problem: MPCProblem):
        self.problem = problem
        sysm, cost, cons = problem.system, problem.cost, problem.constraints
        A, B, N = sysm.A, sysm.B, problem.N
        n, m = sysm.n_x, sysm.n_u
        Phi, Gamma = prediction_matrices(A, B, N)
        self.Phi, self.Gamma = Phi, Gamma
        Qbar = np.kron(np.eye(N + 1), cost.Q)
        Qbar[N * n :, N * n :] = 0.0 if cost.P is None else cost.P
        Rbar = np.kron(np.eye(N), cost.R)
        QG = Qbar @ Gamma
        H = 2.0 * (Gamma.T @ QG + Rbar)
        self.H = 0.5 * (H + H.T)
        self.F = 2.0 * QG.T @ Phi
        self.Y = Phi.T @ Qbar @ Phi
        self.n_var = N * m
        if cons.inputs is not None:
            self.lb = np.tile(cons.inputs.lower, N)
            self.ub = np.tile(cons.inputs.upper, N)
        else:
            self.lb = self.ub = None
        rows = self._general_rows(problem, Phi, Gamma)
        self.G, self.w, self.E, self.row_labels = rows.G, rows.w, rows.E, rows.labels

    @staticmethod
    def _general_rows(problem: MPCProblem, Phi: np.ndarray, Gamma: np.ndarray) -> _Rows:
        cons, N = problem.constraints, problem.N
        n, m = problem.n_x, problem.n_u
        nv = N * m
        G_parts, w_parts, E_parts, labels = [], [], [], []

        def Gi(i):  # rows of Gamma / Phi for x(i)
            return Gamma[i * n : (i + 1) * n], Phi[i * n : (i + 1) * n]

        for poly in cons.input_polytopes:
            for i in range(N):
                Gp = np.zeros((poly.G.shape[0], nv))
                Gp[:, i * m : (i + 1) * m] = poly.G
                G_parts.append(Gp)
                w_parts.append(poly.g)
                E_parts.append(np.zeros((poly.G.shape[0], n)))
                labels += [(poly.name, i)] * poly.G.shape[0]
        n_poly = len(cons.state_polytopes)
        for poly, hor in zip(cons.state_polytopes, problem.horizons[:n_poly], strict=True):
            for i in range(1, hor + 1):
                Gam, Ph = Gi(i)
                G_parts.append(poly.H @ Gam)
                w_parts.append(poly.h)
                E_parts.append(-poly.H @ Ph)
                labels += [(poly.name, i)] * poly.H.shape[0]
        for bar, hor in zip(cons.barriers, problem.horizons[n_poly:], strict=True):
            keep = 1.0 - bar.gamma
            for i in range(hor):
                Gam0, Ph0 = Gi(i)
                Gam1, Ph1 = Gi(i + 1)
                # -(c x(i+1)) + (1 - gamma) c x(i) <= gamma d
                G_parts.append((-bar.c @ Gam1 + keep * bar.c @ Gam0)[None, :])
                w_parts.append(np.array([bar.gamma * bar.d]))
                E_parts.append((bar.c @ Ph1 - keep * bar.c @ Ph0)[None, :])
                labels.append((bar.name, i))
        if G_parts:
            G, w, E = np.vstack(G_parts), np.concatenate(w_parts), np.vstack(E_parts)
        else:
            G, w, E = np.zeros((0, nv)), np.zeros(0), np.zeros((0, n))
        return _Rows(G, w, E, tuple(labels))

    @property
    def n_rows(self) -> int:
        """Number of general inequality rows."""
        return self.G.shape[0]

    def value(self, x0: np.ndarray, U: np.ndarray) -> float:
        """Return the true cost of input sequence ``U`` (flat) from ``x0``, constant included."""
        return float(0.5 * U @ self.H @ U + (self.F @ x0) @ U + x0 @ self.Y @ x0)

    def predict(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Return the predicted states ``x(0) .. x(N)`` as an (N+1, n) array."""
        return (self.Phi @ x0 + self.Gamma @ U).reshape(self.problem.N + 1, self.problem.n_x)

    def max_violation(self, x0: np.ndarray, U: np.ndarray) -> float:
        """Largest violation of any constraint by ``U`` at ``x0`` (<= 0 means feasible)."""
        viol = [-np.inf]
        if self.n_rows:
            viol.append(float((self.G @ U - self.w - self.E @ x0).max()))
        if self.lb is not None:
            viol.append(float((self.lb - U).max()))
            viol.append(float((U - self.ub).max()))
        return max(viol)


class SparseQP:
    """The sparse (states kept) QP of an :class:`~chmpc.problem.MPCProblem`.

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
