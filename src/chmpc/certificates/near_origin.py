"""Ratios of Assumption 1 near the origin, in closed form (linear problems).

Near the origin the ratios ``V_n(x) / l(x, mu_n(x))`` and ``V_{n+1}(x) / V_n(x)`` are 0/0, and
the solver's values are dominated by its tolerance there, so chmpc does not use them (see
:data:`chmpc.certificates.beta.DENOMINATOR_TOL`).  Where the *unconstrained* optimum of the
``n``-step tail problem at ``x`` satisfies every constraint of that problem, it is the
constrained optimum, so ``V_n(x) = x' P_n x`` and ``mu_n(x) = -K_n x`` with the Riccati
cost-to-go ``P_n`` (from the terminal weight, ``P_0 = P`` or 0) and gain ``K_n``.  Both
ratios are then quotients of quadratic forms, which are exact at ``x / |x|``: no 0/0.

Over a neighbourhood of the origin where no constraint is active the suprema of the ratios
are the generalized eigenvalues of ``(P_n, Q + K_n' R K_n)`` (condition 7b) and
``(P_{n+1}, P_n)`` (7a); :func:`UnconstrainedTails.limit_ratios` returns them.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

__all__ = ["UnconstrainedTails"]

_FEAS_TOL = 1e-12
"""Relative tolerance of the check that the unconstrained optimum is feasible."""


class UnconstrainedTails:
    """Riccati cost-to-go ``P_n`` and gains ``K_n`` of a linear problem, ``n = 0 .. N``.

    Parameters
    ----------
    problem : MPCProblem
        A linear problem (``system.A``, ``system.B``, ``cost.Q``, ``cost.R``, ``cost.P``).
    """

    def __init__(self, problem):
        A, B = problem.system.A, problem.system.B
        Q, R = problem.cost.Q, problem.cost.R
        P = np.zeros_like(Q) if problem.cost.P is None else np.array(problem.cost.P)
        self.Q, self.R = Q, R
        self._maps: dict[int, tuple] = {}
        self._stage: dict[int, np.ndarray] = {}
        self.P = [P]
        self.K: list[np.ndarray | None] = [None]
        for _ in range(problem.N):
            S = R + B.T @ P @ B
            K = np.linalg.solve(S, B.T @ P @ A)
            P = Q + A.T @ P @ (A - B @ K)
            P = 0.5 * (P + P.T)
            self.P.append(P)
            self.K.append(K)

    def stage_matrix(self, n: int) -> np.ndarray:
        """``Q + K_n' R K_n``: the stage cost ``l(x, mu_n(x))`` as a quadratic form."""
        S = self._stage.get(n)
        if S is None:
            K = self.K[n]
            S = self._stage[n] = self.Q + K.T @ self.R @ K
        return S

    def ratio_7b(self, x: np.ndarray, n: int) -> float:
        """``V_n(x) / l(x, mu_n(x))`` of the unconstrained tail at ``x`` (``inf`` if l = 0 < V)."""
        d = x / np.linalg.norm(x)
        num, den = float(d @ self.P[n] @ d), float(d @ self.stage_matrix(n) @ d)
        return _quotient(num, den)

    def ratio_7a(self, x: np.ndarray, n: int) -> float:
        """``V_{n+1}(x) / V_n(x)`` of the unconstrained tails at ``x``."""
        d = x / np.linalg.norm(x)
        return _quotient(float(d @ self.P[n + 1] @ d), float(d @ self.P[n] @ d))

    def limit_ratios(self, n: int) -> tuple[float, float]:
        """Suprema over directions: ``(lambda_max(P_n, Q + K_n'RK_n), lambda_max(P_{n+1}, P_n))``.

        ``inf`` where the second matrix is singular (then the ratio is unbounded near 0).
        """
        return _gen_eig_max(self.P[n], self.stage_matrix(n)), (
            _gen_eig_max(self.P[n + 1], self.P[n]) if n + 1 < len(self.P) else np.nan
        )

    def _feasibility_maps(self, controller) -> tuple:
        maps = self._maps.get(id(controller))
        if maps is None or maps[0] is not controller:
            qp = controller.qp
            gain = -np.linalg.solve(qp.H, qp.F)  # U = gain @ x
            rows = qp.G @ gain - qp.E if qp.n_rows else None
            maps = (controller, qp, gain, rows)
            self._maps[id(controller)] = maps
        return maps

    def optimum_is_feasible(self, controller, x: np.ndarray) -> bool:
        """Whether the unconstrained optimum of ``controller``'s condensed QP is feasible at ``x``.

        Then it is the constrained optimum (the constraints are not active at ``x``).  The
        optimum ``U = -H^{-1} F x`` and the rows ``G U - E x`` are linear in ``x``: their maps
        are computed once per tail controller.
        """
        return bool(self.feasible_many(controller, x[None, :])[0])

    def feasible_many(self, controller, X: np.ndarray) -> np.ndarray:
        """:meth:`optimum_is_feasible` at each row of ``X`` (K, n): a boolean array."""
        _, qp, gain, rows = self._feasibility_maps(controller)
        U = X @ gain.T
        scale = _FEAS_TOL * (1.0 + np.abs(U).max(axis=1, initial=0.0))[:, None]
        ok = np.ones(X.shape[0], dtype=bool)
        if qp.lb is not None:
            ok &= ~((U < qp.lb - scale) | (U > qp.ub + scale)).any(axis=1)
        if rows is not None:
            r = X @ rows.T
            tol = _FEAS_TOL * (1.0 + np.abs(qp.w) + np.abs(r))
            ok &= ~(r - qp.w > tol).any(axis=1)
        return ok

    def ratio_7b_many(self, X: np.ndarray, n: int) -> np.ndarray:
        """:meth:`ratio_7b` at each (nonzero) row of ``X``."""
        D = X / np.linalg.norm(X, axis=1, keepdims=True)
        num = np.einsum("ki,ij,kj->k", D, self.P[n], D)
        den = np.einsum("ki,ij,kj->k", D, self.stage_matrix(n), D)
        return np.array([_quotient(a, b) for a, b in zip(num, den, strict=True)])

    def ratio_7a_many(self, X: np.ndarray, n: int) -> np.ndarray:
        """:meth:`ratio_7a` at each (nonzero) row of ``X``."""
        D = X / np.linalg.norm(X, axis=1, keepdims=True)
        num = np.einsum("ki,ij,kj->k", D, self.P[n + 1], D)
        den = np.einsum("ki,ij,kj->k", D, self.P[n], D)
        return np.array([_quotient(a, b) for a, b in zip(num, den, strict=True)])


def _quotient(num: float, den: float) -> float:
    if den > 0:
        return num / den
    return 1.0 if num <= 0 else np.inf


def _gen_eig_max(A: np.ndarray, B: np.ndarray) -> float:
    try:
        return float(sla.eigh(A, B, eigvals_only=True)[-1])
    except np.linalg.LinAlgError:  # B not positive definite
        return np.inf
