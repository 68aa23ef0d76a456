"""One tail problem ``V_n`` as a convex program in ``(x, U)`` over a simplex of states.

The condensed QP of the ``n``-step tail problem (no input rates, no reference, no soft
groups) is ``V_n(x) = min_U J(x, U)`` with ``J(x, U) = 0.5 U'HU + x'F'U + x'Yx`` subject to
``lb <= U <= ub`` and ``G U <= w + E x``.  ``J`` is a positive semidefinite quadratic form in
``(x, U)`` (a sum of stage costs along the prediction) and the constraints are linear in
``(x, U)``, so over a simplex ``T = conv(v_0 .. v_d)`` (``x = V lambda``, ``lambda`` in the unit
simplex) three convex programs give what the branch and bound of
:mod:`chmpc.certificates.verified.branch_bound` needs:

* :meth:`TailProgram.least_value`: ``min_{x in T} V_n(x)`` (a QP in ``(lambda, U)``; ``inf``
  when no state of ``T`` is feasible);
* :meth:`TailProgram.ratio_bound`: an upper bound of a ratio over ``T`` whose numerator is
  the interpolation of vertex bounds of a convex function and whose denominator is ``V_n``
  itself or a lower bound of ``l(x, mu_n(x))``: over the plans with ``J <= cap`` for a cap
  that bounds ``V_n`` on ``T`` (the optimal plan ``U*(x)`` has ``J(x, U*(x)) = V_n(x) <= cap``),
  the least ``x'Qx + u_0'Ru_0`` is at most ``l(x, mu_n(x))`` (second-order cone programs,
  Dinkelbach's iteration);
* :meth:`TailProgram.box`: the bounding box of ``{x : V_n(x) <= c}`` (``2 n_x`` cone programs).

Each result is taken from Clarabel's primal and dual objectives and widened by the solvers'
accuracy (:data:`SOLVE_RTOL`) in the sound direction: lower bounds down, upper bounds up.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

from chmpc.errors import ConfigurationError
from chmpc.linear.condensed import CondensedQP

__all__ = ["SOLVE_RTOL", "TailProgram"]

#: Relative accuracy assumed of the convex programs' optimal values (lower bounds are taken
#: down, upper bounds up, by this much, plus ``SOLVE_RTOL`` times the scale of the values).
SOLVE_RTOL = 1e-6


def _settings():
    import clarabel

    s = clarabel.DefaultSettings()
    s.verbose = False
    s.max_iter = 400
    return s


class TailProgram:
    """``V_n`` of one tail problem as programs in ``(lambda, U)`` over simplices of states.

    Parameters
    ----------
    problem : MPCProblem
        The ``n``-step tail problem (``controller.problem.tail(n)``): linear, quadratic cost,
        no input rates, reference or soft groups.
    scale : float
        The scale of the values (the sublevel ``c``): the absolute part of the margins.
    state_rows : tuple of ndarray, optional
        ``(A, b)``: every program is restricted to the states with ``A x <= b`` (the domain's
        state constraints, see :func:`chmpc.certificates.verified.verify_set`).
    """

    def __init__(self, problem, scale: float, state_rows=None):
        qp = CondensedQP(problem)
        if not qp.layout.plain or qp.soft_blocks or qp.n_var != qp.n_inputs:
            raise ConfigurationError(
                "problem: verified set certificates need a problem whose only decision"
                " variables are the inputs (no input rates, reference, soft groups or relaxed"
                " decay rates)"
            )
        import clarabel

        self._cl = clarabel
        self.n = problem.N
        self.n_x = nx = problem.n_x
        self.m = problem.n_u
        self.nu = nu = qp.n_inputs
        self.Q, self.R = problem.cost.Q, problem.cost.R
        self.atol = SOLVE_RTOL * max(scale, 1e-300)
        W = np.zeros((nx + nu, nx + nu))
        W[:nx, :nx] = 2.0 * qp.Y
        W[nx:, :nx] = qp.F
        W[:nx, nx:] = qp.F.T
        W[nx:, nx:] = qp.H
        W = 0.5 * (W + W.T)
        ev, vec = np.linalg.eigh(0.5 * W)  # 0.5 z'Wz = |L z|^2
        self._neg = float(max(0.0, -ev.min()))
        self.L = (np.sqrt(np.maximum(ev, 0.0))[:, None] * vec.T)[ev > 1e-14 * max(ev.max(), 1)]
        self.W = W
        rows, rhs = [], []
        #: A bound of ``|U|_inf`` on every feasible plan (``inf`` without finite input bounds).
        self.u_bound = math.inf
        if qp.lb is not None:
            fin_u, fin_l = np.isfinite(qp.ub), np.isfinite(qp.lb)
            if fin_u.all() and fin_l.all():
                self.u_bound = float(max(np.abs(qp.ub).max(), np.abs(qp.lb).max()))
            eye = np.eye(nu)
            rows += [np.hstack([np.zeros((fin_u.sum(), nx)), eye[fin_u]])]
            rhs += [qp.ub[fin_u]]
            rows += [np.hstack([np.zeros((fin_l.sum(), nx)), -eye[fin_l]])]
            rhs += [-qp.lb[fin_l]]
        if qp.n_rows:
            rows.append(np.hstack([-qp.E, qp.G]))
            rhs.append(qp.w)
        self.n_qp_rows = sum(len(r) for r in rhs)  # the QP's own rows come first
        self.H, self.F = qp.H, qp.F
        if state_rows is not None and len(state_rows[1]):
            rows.append(np.hstack([state_rows[0], np.zeros((len(state_rows[1]), nu))]))
            rhs.append(np.asarray(state_rows[1], dtype=float))
        self.Cz = np.vstack(rows) if rows else np.zeros((0, nx + nu))  # Cz [x; U] <= cz
        self.cz = np.concatenate(rhs) if rhs else np.zeros(0)
        S = np.zeros((nx + nu, nx + nu))
        S[:nx, :nx] = self.Q
        S[nx : nx + self.m, nx : nx + self.m] = self.R
        self.S = S
        self.solves = 0

    # ------------------------------------------------------------------ building blocks
    def _lift(self, V: np.ndarray) -> np.ndarray:
        """``T`` with ``[x; U] = T [lambda; U]`` for the vertex matrix ``V`` (n_x, d+1)."""
        k = V.shape[1]
        T = np.zeros((self.n_x + self.nu, k + self.nu))
        T[: self.n_x, :k] = V
        T[self.n_x :, k:] = np.eye(self.nu)
        return T

    def _linear(self, V: np.ndarray | None) -> tuple[list, list, list]:
        """Rows ``A y + s = b`` of the simplex (or free ``x``) and the problem's constraints."""
        cl = self._cl
        if V is None:  # y = [x; U]
            A = [self.Cz]
            b = [self.cz]
            cones = [cl.NonnegativeConeT(len(self.cz))] if len(self.cz) else []
            return A, b, cones
        k = V.shape[1]
        T = self._lift(V)
        ny = T.shape[1]
        eq = np.zeros((1, ny))
        eq[0, :k] = 1.0
        neg = np.zeros((k, ny))
        neg[:, :k] = -np.eye(k)
        A = [eq, neg, self.Cz @ T]
        b = [np.ones(1), np.zeros(k), self.cz]
        cones = [cl.ZeroConeT(1), cl.NonnegativeConeT(k + len(self.cz))]
        return A, b, cones

    def _cap_cone(self, T: np.ndarray, a: np.ndarray, t0: float) -> tuple[np.ndarray, np.ndarray]:
        """Rows of ``|L T y|^2 <= a'y + t0`` as a second-order cone ``(t+1, t-1, 2 L T y)``."""
        ny = T.shape[1]
        LT = self.L @ T
        A = np.zeros((2 + LT.shape[0], ny))
        A[0, : len(a)] = -a
        A[1, : len(a)] = -a
        A[2:] = -2.0 * LT
        b = np.zeros(A.shape[0])
        b[0], b[1] = t0 + 1.0, t0 - 1.0
        return A, b

    def _solve(self, P, q, A, b, cones) -> tuple[str, float, float, np.ndarray]:
        cl = self._cl
        Asp = sp.csc_matrix(np.vstack(A))
        Psp = sp.csc_matrix(np.triu(P)) if P is not None else sp.csc_matrix((len(q), len(q)))
        solver = cl.DefaultSolver(Psp, q, Asp, np.concatenate(b), cones, _settings())
        sol = solver.solve()
        self.solves += 1
        st = str(sol.status)
        return (
            st,
            float(sol.obj_val),
            float(getattr(sol, "obj_val_dual", sol.obj_val)),
            np.array(sol.x),
        )

    @staticmethod
    def _ok(st: str) -> bool:
        return st in ("Solved", "AlmostSolved")

    @staticmethod
    def _infeasible(st: str) -> bool:
        return st in ("PrimalInfeasible",)

    # ------------------------------------------------------------------ programs
    def _program(self, V: np.ndarray, weight: str, caps, level: float | None):
        """``(P_q, A, b, cones)``: the denominator's quadratic ``q = y' P_q y`` over ``T``.

        ``weight="stage"``: ``q = x'Qx + u_0'Ru_0`` over the plans with ``J <= level`` (and
        ``J <=`` the interpolation of ``caps``); ``weight="value"``: ``q = J`` over every
        feasible plan.
        """
        T = self._lift(V)
        A, b, cones = self._linear(V)
        if weight == "value":
            return T.T @ (0.5 * self.W) @ T, A, b, cones
        slack = self.atol + SOLVE_RTOL * level + self._neg * 1e6
        Ac, bc = self._cap_cone(T, np.zeros(V.shape[1]), level + slack)
        A, b = A + [Ac], b + [bc]
        cones = cones + [self._cl.SecondOrderConeT(Ac.shape[0])]
        if caps is not None:
            c = np.asarray(caps, dtype=float) * (1 + SOLVE_RTOL) + slack
            Ac, bc = self._cap_cone(T, c, 0.0)
            A, b = A + [Ac], b + [bc]
            cones = cones + [self._cl.SecondOrderConeT(Ac.shape[0])]
        return T.T @ self.S @ T, A, b, cones

    def _least(self, Pq, A, b, cones, what: str) -> tuple[float, np.ndarray | None]:
        st, p, d, y = self._solve(2.0 * Pq, np.zeros(Pq.shape[0]), A, b, cones)
        if self._infeasible(st):
            return math.inf, None
        if not self._ok(st):
            raise ArithmeticError(f"{what} of V_{self.n} over a simplex: Clarabel {st}")
        lo = min(p, d)
        return max(0.0, lo - SOLVE_RTOL * abs(lo) - self.atol), y

    def least_value(self, V: np.ndarray) -> float:
        """A lower bound of ``min_{x in conv(V)} V_n(x)`` (``inf``: no feasible state there).

        Raises
        ------
        ArithmeticError
            When the solver returns neither an optimum nor a proof of infeasibility.
        """
        return self._least(*self._program(V, "value", None, None), "least value")[0]

    def ratio_bound(
        self,
        V: np.ndarray,
        numerators: np.ndarray,
        weight: str,
        caps: np.ndarray | None = None,
        level: float | None = None,
        iterations: int = 8,
        probe: list | None = None,
        ceiling: float = math.inf,
    ) -> float:
        """An upper bound of ``sup min(a'lambda, ceiling) / q`` over the simplex (Dinkelbach).

        ``a = numerators`` are upper bounds of a convex function at the vertices, so ``a'lambda``
        bounds it on the whole simplex (the values must not be clipped: an interpolation of
        clipped values is no bound); ``ceiling`` is a bound that holds on the domain (``c``).
        The denominator ``q`` is that of :meth:`_program`.  With ``t <= a'lambda``,
        ``t <= ceiling``: for any ``rho``, ``min (rho q - t) >= g`` over the program gives
        ``min(a'lambda, ceiling) / q <= rho - g / q_min``; Dinkelbach's iteration
        ``rho <- t / q`` at the minimiser drives ``g`` to 0, so the bound approaches the
        supremum, to second order in the simplex's size.

        ``probe``: a list that gets the state of the last maximiser (where the true ratio is
        worth evaluating: a candidate for the supremum).

        Returns
        -------
        float
            ``-inf`` when the program is infeasible (no state of the domain in the simplex),
            ``inf`` when its denominator can vanish.
        """
        Pq, A, b, cones = self._program(V, weight, caps, level)
        qmin, y = self._least(Pq, A, b, cones, "ratio bound")
        if not math.isfinite(qmin):
            return -math.inf
        if qmin <= 0:
            return math.inf
        k, ny = V.shape[1], Pq.shape[0]
        a = np.asarray(numerators, dtype=float)
        best = min(float(a.max()), ceiling) / qmin
        # y' = [y; t]: the rows of the program with a zero column, then t - a'lambda <= 0, t <= ceiling
        Ae = [np.hstack([blk, np.zeros((blk.shape[0], 1))]) for blk in A]
        rows = np.zeros((2 if math.isfinite(ceiling) else 1, ny + 1))
        rows[0, :k], rows[0, -1] = -a, 1.0
        rhs = [0.0]
        if math.isfinite(ceiling):
            rows[1, -1] = 1.0
            rhs.append(ceiling)
        Ae.append(rows)
        be = [*b, np.array(rhs)]
        ce = [*cones, self._cl.NonnegativeConeT(len(rhs))]
        P2 = np.zeros((ny + 1, ny + 1))
        q = np.zeros(ny + 1)
        q[-1] = -1.0

        def t_of(y: np.ndarray) -> float:
            return min(float(a @ y[:k]), ceiling)

        rho = t_of(y) / max(float(y @ Pq @ y), qmin)
        for _ in range(iterations):
            P2[:ny, :ny] = 2.0 * rho * Pq
            st, p, d, ye = self._solve(P2, q, Ae, be, ce)
            if not self._ok(st):
                break
            y = ye[:ny]
            g = min(p, d)
            g -= SOLVE_RTOL * (abs(g) + rho * qmin) + self.atol
            best = min(best, rho + max(0.0, -g) / qmin)
            qy = float(y @ Pq @ y)
            if qy <= 0:
                break
            new = t_of(y) / qy
            if new <= rho * (1 + 1e-9):
                break
            rho = new
        if probe is not None and y is not None:
            lam = np.clip(y[:k], 0.0, None)
            if lam.sum() > 0:
                probe.append(V @ (lam / lam.sum()))
        return best

    def box(self, level: float, basis: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """A box that contains ``{basis @ x : V_n(x) <= level}`` (widened by the solvers' accuracy).

        ``basis`` (n_x, n_x) is invertible (default the identity): a box in the coordinates
        ``y = basis @ x`` (a whitening of ``V_n`` makes it much tighter than a box in ``x``).

        Raises
        ------
        ConfigurationError
            When the sublevel set is unbounded (a state weight ``Q`` that is not positive
            definite can allow that).
        """
        nx = self.n_x
        lo, hi = np.empty(nx), np.empty(nx)
        for i in range(nx):
            row = np.eye(nx)[i] if basis is None else basis[i]
            lo[i] = -self.support(level, -row, f"x{i + 1}")
            hi[i] = self.support(level, row, f"x{i + 1}")
        return lo, hi

    def support(self, level: float, direction: np.ndarray, name: str = "a direction") -> float:
        """An upper bound of ``max direction'x`` over ``{V_n(x) <= level}`` and the state rows.

        Raises
        ------
        ConfigurationError
            When the sublevel set is unbounded in that direction.
        """
        nx, nu = self.n_x, self.nu
        slack = self.atol + SOLVE_RTOL * level
        A, b, cones = self._linear(None)
        Ac, bc = self._cap_cone(np.eye(nx + nu), np.zeros(0), level + slack)
        q = np.zeros(nx + nu)
        q[:nx] = -np.asarray(direction, dtype=float)
        st, p, d, _ = self._solve(
            None, q, A + [Ac], b + [bc], cones + [self._cl.SecondOrderConeT(Ac.shape[0])]
        )
        if st in ("DualInfeasible",):
            raise ConfigurationError(
                f"the sublevel set of V_{self.n} is unbounded in {name} (is Q positive"
                " definite?): no verified bound over it"
            )
        if not self._ok(st):
            raise ArithmeticError(f"bounding box of V_{self.n}: Clarabel {st}")
        v = -min(p, d)
        return v + 1e-6 * (1.0 + abs(v))
