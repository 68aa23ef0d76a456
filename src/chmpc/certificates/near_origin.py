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

With a set-point the same holds about its target ``x_s`` (``V_n(x) = e'P_n e`` with
``e = x - x_s``), and with output weights the stage cost has the cross weight ``N`` (the
Riccati step ``K = (R + B'PB)^{-1}(B'PA + N')``, ``P+ = Q + A'PA - (A'PB + N) K``).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from chmpc.certificates.rowwise import row_abs_max
from chmpc.linear.condensed import CondensedQP

__all__ = ["UnconstrainedTails"]

_FEAS_TOL = 1e-12
"""Relative tolerance of the check that the unconstrained optimum is feasible."""


class UnconstrainedTails:
    """Riccati cost-to-go ``P_n`` and gains ``K_n`` of a linear problem, ``n = 0 .. N``.

    Parameters
    ----------
    problem : MPCProblem
        A linear problem (``system.A``, ``system.B``, ``cost.Q``, ``cost.R``, ``cost.P``).
    cost : QuadraticCost or StageCost, optional
        The stage cost (default ``problem.cost``); a ``StageCost`` brings its cross weight
        ``N`` and target ``x_s``.
    """

    def __init__(self, problem, cost=None):
        A, B = problem.system.A, problem.system.B
        cost = problem.cost if cost is None else cost
        Q, R = cost.Q, cost.R
        Nc = getattr(cost, "N", None)
        Nc = None if Nc is None or not np.any(Nc) else Nc
        P = np.zeros_like(Q) if cost.P is None else np.array(cost.P)
        self.Q, self.R, self.N = Q, R, Nc
        xs = getattr(cost, "x_s", None)
        self.x_s = np.zeros(Q.shape[0]) if xs is None else np.asarray(xs, dtype=float)
        self._maps: dict[int, tuple] = {}
        self._sure: dict[int, tuple] = {}
        self._sure_vec = np.zeros(problem.N + 1)  # _sure_constants: per horizon, and of whom
        self._sure_owner: list = [None] * (problem.N + 1)
        self._stack: np.ndarray | None = None
        self._stage: dict[int, np.ndarray] = {}
        self.P = [P]
        self.K: list[np.ndarray | None] = [None]
        for _ in range(problem.N):
            S = R + B.T @ P @ B
            if Nc is None:
                K = np.linalg.solve(S, B.T @ P @ A)
                P = Q + A.T @ P @ (A - B @ K)
            else:
                K = np.linalg.solve(S, B.T @ P @ A + Nc.T)
                P = Q + A.T @ P @ A - (A.T @ P @ B + Nc) @ K
            P = 0.5 * (P + P.T)
            self.P.append(P)
            self.K.append(K)

    def stage_matrix(self, n: int) -> np.ndarray:
        """``Q + K_n' R K_n`` (``- N K_n - K_n' N'``): ``l(x, mu_n(x))`` as a quadratic form."""
        S = self._stage.get(n)
        if S is None:
            K = self.K[n]
            if self.N is None:
                S = self.Q + K.T @ self.R @ K
            else:
                S = self.Q - self.N @ K - K.T @ self.N.T + K.T @ self.R @ K
                S = 0.5 * (S + S.T)
            self._stage[n] = S
        return S

    def _direction(self, x: np.ndarray) -> np.ndarray:
        e = x - self.x_s
        return e / np.linalg.norm(e)

    def _directions(self, X: np.ndarray) -> np.ndarray:
        E = X - self.x_s
        # np.linalg.norm(E, axis=1, keepdims=True), its own steps for real E, without its checks
        return E / np.sqrt(np.add.reduce(E * E, axis=1, keepdims=True))

    def ratio_7b(self, x: np.ndarray, n: int) -> float:
        """``V_n(x) / l(x, mu_n(x))`` of the unconstrained tail at ``x`` (``inf`` if l = 0 < V)."""
        d = self._direction(x)
        num, den = float(d @ self.P[n] @ d), float(d @ self.stage_matrix(n) @ d)
        return _quotient(num, den)

    def ratio_7a(self, x: np.ndarray, n: int) -> float:
        """``V_{n+1}(x) / V_n(x)`` of the unconstrained tails at ``x``."""
        d = self._direction(x)
        return _quotient(float(d @ self.P[n + 1] @ d), float(d @ self.P[n] @ d))

    def at_target(self, x: np.ndarray) -> bool:
        """Whether ``x`` is the target (the origin without a set-point)."""
        return not np.any(x - self.x_s)

    def limit_ratios(self, n: int) -> tuple[float, float]:
        """Suprema over directions: ``(lambda_max(P_n, Q + K_n'RK_n), lambda_max(P_{n+1}, P_n))``.

        ``inf`` where the second matrix is singular (then the ratio is unbounded near 0).
        """
        return _gen_eig_max(self.P[n], self.stage_matrix(n)), (
            _gen_eig_max(self.P[n + 1], self.P[n]) if n + 1 < len(self.P) else np.nan
        )

    def optimum_is_feasible(self, controller, x: np.ndarray) -> bool:
        """Whether the unconstrained optimum of ``controller``'s condensed QP is feasible at ``x``.

        Then it is the constrained optimum (the constraints are not active at ``x``).
        """
        return bool(self.feasible_many(controller, x[None, :])[0])

    def _feasibility_maps(self, controller) -> tuple:
        maps = self._maps.get(id(controller))
        if maps is None or maps[0] is not controller:
            qp, theta = _condensed(controller)
            if _plain(qp):  # U = gain @ x and the rows G U - E x are linear in x
                gain = -np.linalg.solve(qp.H, qp.F)
                rows = qp.G @ gain - qp.E if qp.n_rows else None
            else:  # a set-point: theta = [1; x; rho], checked state by state
                gain = rows = None
            maps = (controller, qp, gain, rows, theta)
            self._maps[id(controller)] = maps
        return maps

    def _sure_constant(self, controller) -> float:
        """``c`` with: ``|x|_inf c <= 1/2`` implies the unconstrained optimum is feasible at ``x``.

        With ``U = gain x`` and the rows ``rows x <= w``: ``|U_i| <= |gain_i|_1 |x|_inf`` and
        ``|r_i| <= |rows_i|_1 |x|_inf``, so at half the distance to every bound (``lb < 0 < ub``,
        ``w > 0``) each test of :meth:`feasible_many` passes with room for the round-off of
        the products (a few ulps of ``|row|_1 |x|_inf``): the same decision, without the
        products.  ``inf`` where a bound is not on the far side of the origin.
        """
        kept = self._sure.get(id(controller))
        if kept is not None and kept[0] is controller:
            return kept[1]
        _, qp, gain, rows, _ = self._feasibility_maps(controller)
        c = np.inf
        if gain is not None:
            parts = [0.0]
            if qp.lb is not None:
                reach = np.minimum(qp.ub, -qp.lb)
                g1 = np.abs(gain).sum(axis=1)
                with np.errstate(divide="ignore"):
                    parts.append(float(np.max(np.where(g1 > 0, g1 / reach, 0.0), initial=0.0)))
                if (reach <= 0).any():
                    parts.append(np.inf)
            if rows is not None:
                r1 = np.abs(rows).sum(axis=1)
                w = qp.w
                if ((r1 > 0) & (w <= 0)).any() or ((r1 == 0) & (w < 0)).any():
                    parts.append(np.inf)
                else:
                    with np.errstate(divide="ignore", invalid="ignore"):
                        parts.append(float(np.max(np.where(r1 > 0, r1 / w, 0.0), initial=0.0)))
            c = max(parts)
        self._sure[id(controller)] = (controller, c)
        return c

    def sure_where(
        self, tail_of, ns: np.ndarray, X: np.ndarray | None, xinf: np.ndarray | None = None
    ) -> np.ndarray:
        """Rows that :meth:`feasible_where` decides without a product: ``ns[k] = 0``, or near 0.

        ``|x|_inf c_n <= 1/2`` with the constant of :meth:`_sure_constant` of each row's
        horizon (kept per horizon and tail controller, so a kept controller's constants are
        not looked up again).  Each row is decided alone: the rows of several passes may be
        decided in one call.  ``xinf``: the rows' ``|x|_inf`` where the caller has them (then
        ``X`` is not read).
        """
        ns = np.asarray(ns)
        ok = ns == 0
        if not ns.shape[0] or ok.all():
            return ok
        present = np.zeros(max(len(self.P), int(ns.max()) + 1), dtype=bool)
        present[ns] = True
        present[0] = False
        consts = self._sure_constants(tail_of, np.flatnonzero(present).tolist())
        xinf = row_abs_max(X) if xinf is None else xinf
        with np.errstate(invalid="ignore"):
            ok |= xinf * consts[ns] <= 0.5
        return ok

    def _sure_constants(self, tail_of, hs: list[int]) -> np.ndarray:
        """:meth:`_sure_constant` of ``tail_of(h)`` at index ``h`` for ``h`` in ``hs`` (others: stale)."""
        vec, owners = self._sure_vec, self._sure_owner
        if len(vec) <= hs[-1]:
            vec = self._sure_vec = np.concatenate([vec, np.zeros(hs[-1] + 1 - len(vec))])
            owners += [None] * (len(vec) - len(owners))
        for h in hs:
            tail = tail_of(h)
            if owners[h] is not tail:
                vec[h], owners[h] = self._sure_constant(tail), tail
        return vec

    def feasible_where(
        self, tail_of, ns: np.ndarray, X: np.ndarray, sure: np.ndarray | None = None
    ) -> np.ndarray:
        """:meth:`feasible_many` of each row ``X[k]`` with the ``ns[k]``-step tail, in one pass.

        ``tail_of(n)`` gives the tail controller of ``n`` (``n = 0``: feasible).  Rows near
        the origin are decided by :meth:`sure_where` (``sure``: its result where the caller
        has it); the others by :meth:`feasible_many`, one pass per horizon among them.
        """
        ns = np.asarray(ns)
        ok = self.sure_where(tail_of, ns, X) if sure is None else sure.copy()
        rest = np.flatnonzero(~ok)
        if rest.size:
            for h in np.unique(ns[rest]).tolist():
                idx = rest[ns[rest] == h]
                ok[idx] = self.feasible_many(tail_of(h), X[idx])
        return ok

    def ratios_where(self, is_7a: np.ndarray, ns: np.ndarray, X: np.ndarray) -> np.ndarray:
        """:meth:`ratio_7a` (``is_7a``) or :meth:`ratio_7b` at each row ``X[k]`` (none the target).

        The quadratic forms of every row's horizon are gathered (``P_n`` stacked with the
        stage matrices): the same numbers as one pass per horizon.
        """
        if not X.shape[0]:
            return np.zeros(0)
        C = self._stacked()
        top = len(self.P)
        num_idx = np.where(is_7a, ns + 1, ns)
        den_idx = np.where(is_7a, ns, top + ns)
        D = self._directions(X)
        num = np.einsum("ki,kij,kj->k", D, C[num_idx], D)
        den = np.einsum("ki,kij,kj->k", D, C[den_idx], D)
        return _quotients(num, den)

    def _stacked(self) -> np.ndarray:
        """``[P_0 .. P_N, S_0 .. S_N]`` (``S_n`` the stage matrix, ``S_0`` unused: zero)."""
        C = self._stack
        if C is None:
            zero = np.zeros_like(self.Q)
            S = [zero] + [self.stage_matrix(n) for n in range(1, len(self.P))]
            C = self._stack = np.stack(self.P + S)
        return C

    def feasible_many(self, controller, X: np.ndarray) -> np.ndarray:
        """:meth:`optimum_is_feasible` at each row of ``X`` (K, n): a boolean array.

        The maps of the unconstrained optimum are computed once per tail controller.
        """
        _, qp, gain, rows, theta = self._feasibility_maps(controller)
        if gain is None:
            return np.array([_feasible_at(theta, qp, x) for x in X], dtype=bool)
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


def _condensed(controller) -> tuple[CondensedQP, object]:
    """The condensed QP of ``controller``'s problem and its ``theta(x)``.

    A controller on the sparse QP (OSQP) gets a condensed copy of its problem for this test
    only: the unconstrained optimum and its rows are read from the condensed form.
    """
    qp = controller.qp
    if isinstance(qp, CondensedQP):
        return qp, controller.theta
    cq = CondensedQP(controller.problem)
    return cq, lambda x: cq.theta(x, controller.u_prev, controller._rho(controller.clock))


def _plain(qp) -> bool:
    """``theta = [1; x]`` and ``z = U``: the unconstrained optimum is ``-H^{-1} F x``.

    A relaxed CBF's lifted omegas (``docs/cbf_forms.md``) have a constant term (the barrier's
    ``d``), so they take the general branch; at the unconstrained optimum their penalty is zero.
    """
    return qp.layout.plain and qp.n_var == qp.n_inputs


def _feasible_at(theta, qp, x: np.ndarray) -> bool:
    """The feasibility check of the unconstrained optimum at one state (any QP layout)."""
    if _plain(qp):
        f, rhs_w, rhs_x = qp.F @ x, qp.w, qp.E @ x
    else:  # a set-point (theta = [1; x; rho]) or a relaxed CBF's lifted omegas
        th = theta(x)
        f, rhs_w, rhs_x = qp.Fp @ th, qp.Ep[:, 0], qp.Ep[:, 1:] @ th[1:]
    U = -np.linalg.solve(qp.H, f)
    scale = _FEAS_TOL * (1.0 + float(np.abs(U).max(initial=0.0)))
    if qp.lb is not None and ((U < qp.lb - scale).any() or (U > qp.ub + scale).any()):
        return False
    if qp.n_rows:
        slack = qp.G @ U - rhs_w - rhs_x
        tol = _FEAS_TOL * (1.0 + np.abs(rhs_w) + np.abs(rhs_x) + np.abs(qp.G @ U))
        if (slack > tol).any():
            return False
    return True


def _quotient(num: float, den: float) -> float:
    if den > 0:
        return num / den
    return 1.0 if num <= 0 else np.inf


def _quotients(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """:func:`_quotient` of each pair, in one pass."""
    q = np.where(num <= 0, 1.0, np.inf)
    return np.divide(num, den, out=q, where=den > 0)


def _gen_eig_max(A: np.ndarray, B: np.ndarray) -> float:
    try:
        return float(sla.eigh(A, B, eigvals_only=True)[-1])
    except np.linalg.LinAlgError:  # B not positive definite
        return np.inf
