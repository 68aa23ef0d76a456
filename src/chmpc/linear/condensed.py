"""The condensed (state-eliminated) QP of a linear constraint-horizon MPC, built once.

Decision variable ``U = [u(0); ..; u(N-1)]``, ``min 0.5 U'HU + (F x0)'U`` subject to
``lb <= U <= ub`` and ``G U <= w + E x0``; the true cost is ``0.5 U'HU + (F x0)'U + x0'Y x0``.
Dense and small: for active-set solvers.  Everything that does not depend on ``x0`` is
precomputed, so a solve forms a few matrix-vector products.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chmpc.model.problem import MPCProblem

__all__ = ["prediction_matrices", "CondensedQP"]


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
    """The condensed (state-eliminated) QP of an :class:`~chmpc.model.problem.MPCProblem`.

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
