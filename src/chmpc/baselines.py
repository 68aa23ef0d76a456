"""The usual alternatives to a constraint-horizon MPC, behind the same controller interface.

* :class:`CBFQPFilter` -- one-step discrete-time CBF-QP safety filter over a nominal
  controller (default: the infinite-horizon LQR gain of the cost):
  ``min ||u - u_nom(x)||_R^2`` s.t. ``h(Ax + Bu) >= (1 - gamma) h(x)`` for every CBF, the input
  limits and (by default) the state polytopes on ``x+``.
* :class:`CLFCBFQP` -- discrete-time CLF-CBF program with ``V(x) = x'Px`` from the discrete
  algebraic Riccati equation and ``V(x+) <= (1 - lam) V(x)``; hard (reports the steps where
  CLF and CBF conditions are incompatible as infeasible) or relaxed (slack ``delta >= 0`` on
  the CLF condition with the exact penalty ``slack_weight * delta``; slack per step in
  ``Solution.info["slack"]``).  The CLF condition is quadratic in ``u``; the program is a
  small second-order cone program solved exactly by Clarabel.
* :func:`full_horizon_mpc_cbf` -- MPC-CBF with the constraints on the whole horizon (M = N),
  as in Zeng et al. (2021).
* :class:`DistanceConstraintMPC` -- MPC-DC: ``h(x(i)) >= 0`` on the predicted states
  ``x(1) .. x(M)`` instead of CBF conditions, with its own constraint horizon.

Each controller has ``system``, ``cost``, ``constraints``, ``name`` and ``solve(x)`` returning
a :class:`~chmpc.controller.Solution`, so :func:`~chmpc.closed_loop.simulate`, the result type
and the plots work for all of them.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
import scipy.sparse as sp
from scipy.linalg import solve_discrete_are

from ._validation import as_scalar
from .constraints import AffineCBF, Constraints, StatePolytope
from .controller import ConstraintHorizonMPC, Solution
from .cost import QuadraticCost
from .errors import ConfigurationError
from .solvers import SolveStatus
from .systems import LinearSystem

__all__ = ["CBFQPFilter", "CLFCBFQP", "DistanceConstraintMPC", "full_horizon_mpc_cbf", "lqr_gain"]

_BIG = 1e30


def lqr_gain(system: LinearSystem, cost: QuadraticCost) -> tuple[np.ndarray, np.ndarray]:
    """Infinite-horizon discrete LQR: return ``(K, P)`` with ``u = -K x`` and ``V(x) = x'Px``.

    Raises
    ------
    ConfigurationError
        If the Riccati equation has no stabilising solution (e.g. not stabilisable).
    """
    try:
        P = solve_discrete_are(system.A, system.B, cost.Q, cost.R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ConfigurationError(
            f"cost: the discrete Riccati equation has no stabilising solution ({exc})"
        ) from None
    P = 0.5 * (P + P.T)
    BP = system.B.T @ P
    K = np.linalg.solve(cost.R + BP @ system.B, BP @ system.A)
    return K, P


def _one_step_rows(system: LinearSystem, cons: Constraints, include_states: bool):
    """Rows ``G u <= w + E x`` of the one-step conditions on ``x+ = Ax + Bu``."""
    A, B = system.A, system.B
    G, w, E = [], [], []
    for bar in cons.barriers:
        keep = 1.0 - bar.gamma
        # c(Ax + Bu) + d >= (1-gamma)(c x + d)  <=>  -cB u <= (cA - (1-gamma)c) x + gamma d
        G.append(-(bar.c @ B)[None, :])
        w.append([bar.gamma * bar.d])
        E.append((bar.c @ A - keep * bar.c)[None, :])
    if include_states:
        for poly in cons.state_polytopes:
            G.append(poly.H @ B)
            w.append(poly.h)
            E.append(-poly.H @ A)
    for poly in cons.input_polytopes:
        G.append(poly.G)
        w.append(poly.g)
        E.append(np.zeros((poly.G.shape[0], system.n_x)))
    if not G:
        return np.zeros((0, system.n_u)), np.zeros(0), np.zeros((0, system.n_x))
    return np.vstack(G), np.concatenate([np.asarray(v, float) for v in w]), np.vstack(E)


class CBFQPFilter:
    """One-step discrete-time CBF-QP safety filter.

    Parameters
    ----------
    system : LinearSystem
    cost : QuadraticCost
        ``R`` weighs the distance to the nominal input; ``Q, R`` give the default LQR nominal.
    constraints : Constraints
        Input box/polytopes and CBFs; state polytopes are imposed on ``x+`` when
        ``include_state_constraints`` (default).
    nominal : callable ``x -> u``, optional
        Nominal controller (default: ``u = -K x``, the infinite-horizon LQR gain).
    include_state_constraints : bool
        Impose the state polytopes on the successor state (default True).
    solver_options : dict, optional
        DAQP settings.
    """

    solver = "daqp"

    def __init__(
        self,
        system: LinearSystem,
        cost: QuadraticCost,
        constraints: Constraints | None = None,
        nominal: Callable[[np.ndarray], np.ndarray] | None = None,
        include_state_constraints: bool = True,
        solver_options: dict | None = None,
    ):
        import daqp

        self.system, self.cost = system, cost
        self.constraints = constraints if constraints is not None else Constraints()
        self.constraints.check_dimensions(system.n_x, system.n_u)
        if nominal is None:
            K, _ = lqr_gain(system, cost)
            self.K = K

            def nominal(x, K=K):
                return -K @ x

        elif not callable(nominal):
            raise ConfigurationError(
                f"nominal: expected a callable x -> u, got {type(nominal).__name__}"
            )
        self.nominal = nominal
        self.name = "CBF-QP filter"
        self.N = 1
        self.M = 1
        m = system.n_u
        self._G, self._w, self._E = _one_step_rows(
            system, self.constraints, include_state_constraints
        )
        box = self.constraints.inputs
        self._nb = 0 if box is None else m
        lo = [] if box is None else [np.maximum(box.lower, -_BIG)]
        hi = [] if box is None else [np.minimum(box.upper, _BIG)]
        self._zero_rows = np.flatnonzero(np.all(self._G == 0.0, axis=1))
        self._bu = np.concatenate(hi + [self._w])
        self._bl = np.concatenate(lo + [np.full(self._G.shape[0], -_BIG)])
        self._H = 2.0 * cost.R
        self._model = daqp.Model()
        if self._bu.size == 0:
            return
        self._model.setup(
            np.ascontiguousarray(self._H),
            np.zeros(m),
            np.ascontiguousarray(self._G),
            self._bu.copy(),
            self._bl.copy(),
        )
        settings = self._model.settings
        settings.update({"primal_tol": 1e-9, **(solver_options or {})})
        self._model.settings = settings

    def solve(self, x) -> Solution:
        """Filter the nominal input at state ``x``."""
        x = self.system.check_state(x, "x")
        t0 = time.perf_counter()
        u_nom = np.asarray(self.nominal(x), dtype=float).reshape(self.system.n_u)
        if not np.isfinite(u_nom).all():
            raise ConfigurationError(f"nominal: returned a non-finite input {u_nom} at x = {x}")
        rhs = self._w + self._E @ x
        # rows that do not depend on u (cB = 0 or HB = 0) decide feasibility by themselves;
        # DAQP drops all-zero rows, so check them here
        if self._zero_rows.size and (rhs[self._zero_rows] < -1e-9).any():
            return self._failed(
                SolveStatus.INFEASIBLE,
                0,
                t0,
                "a constraint independent of u is violated at x",
                u_nom,
            )
        if self._bu.size == 0:  # no constraint at all: the nominal input is the answer
            u, flag, iters = u_nom.copy(), 1, 0
        else:
            bu = self._bu
            bu[self._nb :] = rhs
            self._model.update(f=-self._H @ u_nom, bupper=bu)
            u, _f, flag, info = self._model.solve()
            iters = int(info.get("iterations", 0))
            if int(flag) not in (1, 2):
                status = SolveStatus.INFEASIBLE if int(flag) == -1 else SolveStatus.NUMERICAL_ERROR
                return self._failed(status, iters, t0, f"daqp exitflag {flag}", u_nom)
        u = np.array(u, dtype=float)
        elapsed = time.perf_counter() - t0
        d = u - u_nom
        return Solution(
            SolveStatus.OPTIMAL,
            u,
            u[None, :],
            np.vstack([x, self.system.step(x, u)]),
            float(d @ self.cost.R @ d),
            iters,
            elapsed,
            self.solver,
            f"daqp exitflag {flag}",
            {"u_nom": u_nom, "filter_active": bool(np.abs(d).max() > 1e-9)},
        )

    def _failed(self, status, iters, t0, text, u_nom) -> Solution:
        return Solution(
            status,
            None,
            None,
            None,
            None,
            iters,
            time.perf_counter() - t0,
            self.solver,
            text,
            {"u_nom": u_nom},
        )


class CLFCBFQP:
    """Discrete-time CLF-CBF program (hard or relaxed), solved by Clarabel.

    ``min u'Ru (+ slack_weight * delta)`` subject to
    ``V(Ax + Bu) <= (1 - lam) V(x) (+ delta)``, ``delta >= 0``, every CBF condition on ``x+``,
    the input limits and (by default) the state polytopes on ``x+``.

    Parameters
    ----------
    system, cost, constraints
        As for the MPC; ``V(x) = x'Px`` solves the DARE of ``(A, B, Q, R)``.
    lam : float
        CLF decrease rate, ``0 < lam <= 1`` (default 0.1).
    relaxed : bool
        Add the slack ``delta`` (default False: the hard form, infeasible when the CLF and CBF
        conditions are incompatible).
    slack_weight : float
        Weight of the linear slack penalty ``slack_weight * delta`` in the relaxed form
        (default 1e3). A linear (exact) penalty scales like ``u'Ru`` near the origin, so the
        slack stays zero wherever the hard form is feasible and the weight is large enough; a
        quadratic penalty would let the slack take over near the origin and stall the loop.
    include_state_constraints : bool
        Impose the state polytopes on the successor state (default True).
    """

    solver = "clarabel"

    def __init__(
        self,
        system: LinearSystem,
        cost: QuadraticCost,
        constraints: Constraints | None = None,
        lam: float = 0.1,
        relaxed: bool = False,
        slack_weight: float = 1e3,
        include_state_constraints: bool = True,
    ):
        self.system, self.cost = system, cost
        self.constraints = constraints if constraints is not None else Constraints()
        self.constraints.check_dimensions(system.n_x, system.n_u)
        lam = as_scalar("lam", lam)
        if not 0.0 < lam <= 1.0:
            raise ConfigurationError(
                f"lam: the CLF decrease rate must satisfy 0 < lam <= 1, got {lam}"
            )
        slack_weight = as_scalar("slack_weight", slack_weight)
        if slack_weight <= 0:
            raise ConfigurationError(f"slack_weight: must be positive, got {slack_weight}")
        self.lam, self.relaxed, self.slack_weight = lam, bool(relaxed), slack_weight
        self.name = "CLF-CBF QP (relaxed)" if relaxed else "CLF-CBF QP (hard)"
        self.N = 1
        self.M = 1
        _, self.P = lqr_gain(system, cost)
        self._L = np.linalg.cholesky(self.P + 1e-14 * np.eye(system.n_x))  # P = L L'
        self._G, self._w, self._E = _one_step_rows(
            system, self.constraints, include_state_constraints
        )
        n, m = system.n_x, system.n_u
        self._nv = m + (1 if relaxed else 0)
        Pobj = np.zeros((self._nv, self._nv))
        Pobj[:m, :m] = 2.0 * cost.R
        self._Pobj = sp.csc_matrix(Pobj)
        self._q = np.zeros(self._nv)
        if relaxed:  # exact (linear) penalty: delta = 0 whenever the hard form is feasible and
            self._q[m] = slack_weight  # the weight exceeds the CLF condition's multiplier
        # Non-negative rows: G u <= w + E x ; input box ; -delta <= 0
        lin_A, lin_b0, lin_E = [], [], []
        if self._G.shape[0]:
            lin_A.append(np.hstack([self._G, np.zeros((self._G.shape[0], self._nv - m))]))
            lin_b0.append(self._w)
            lin_E.append(self._E)
        box = self.constraints.inputs
        if box is not None:
            for sign, bound in ((1.0, box.upper), (-1.0, -box.lower)):
                fin = np.isfinite(bound)
                rows = np.zeros((int(fin.sum()), self._nv))
                rows[np.arange(fin.sum()), np.flatnonzero(fin)] = sign
                lin_A.append(rows)
                lin_b0.append(bound[fin])
                lin_E.append(np.zeros((rows.shape[0], n)))
        if relaxed:
            row = np.zeros((1, self._nv))
            row[0, m] = -1.0
            lin_A.append(row)
            lin_b0.append(np.zeros(1))
            lin_E.append(np.zeros((1, n)))
        self._linA = np.vstack(lin_A) if lin_A else np.zeros((0, self._nv))
        self._linb0 = np.concatenate(lin_b0) if lin_b0 else np.zeros(0)
        self._linE = np.vstack(lin_E) if lin_E else np.zeros((0, n))
        # Second-order cone: s = [(tau+1)/2, L'(Ax+Bu), (tau-1)/2], tau = (1-lam)V(x) + delta
        LtB = self._L.T @ system.B
        soc = np.zeros((n + 2, self._nv))
        soc[1 : n + 1, :m] = -LtB
        if relaxed:
            soc[0, m] = -0.5
            soc[n + 1, m] = -0.5
        self._socA = soc
        self._A = sp.csc_matrix(np.vstack([self._linA, soc]))
        import clarabel

        self._clarabel = clarabel
        self._cones = (
            [clarabel.NonnegativeConeT(self._linA.shape[0])] if self._linA.shape[0] else []
        ) + [clarabel.SecondOrderConeT(n + 2)]
        self._settings = clarabel.DefaultSettings()
        self._settings.verbose = False
        self._settings.tol_gap_abs = self._settings.tol_gap_rel = 1e-9
        self._settings.tol_feas = 1e-9

    def clf(self, x) -> float:
        """The CLF value ``V(x) = x'Px``."""
        x = np.asarray(x, dtype=float)
        return float(x @ self.P @ x)

    def _violation(self, z: np.ndarray, b: np.ndarray) -> float:
        """Largest violation of the program's constraints by ``z`` (<= 0 when feasible)."""
        if not np.isfinite(z).all():
            return np.inf
        s = b - self._A @ z
        k = self._linA.shape[0]
        lin = float(-s[:k].min()) if k else -np.inf
        cone = float(np.linalg.norm(s[k + 1 :]) - s[k])
        return max(lin, cone)

    def solve(self, x) -> Solution:
        """Solve the CLF-CBF program at state ``x``."""
        x = self.system.check_state(x, "x")
        t0 = time.perf_counter()
        m = self.system.n_u
        Vx = self.clf(x)
        # The program is homogeneous: with x = s xs, u = s us, delta = s^2 ds (s = sqrt(V(x)))
        # every constraint and the objective scale exactly, so solve at V(xs) = 1, where
        # Clarabel's absolute tolerances mean the same thing at every distance from the origin.
        scale = math.sqrt(Vx) if Vx > 1e-300 else 1.0
        xs = x / scale
        tau0 = (1.0 - self.lam) * (Vx / scale**2)
        b = np.concatenate(
            [
                self._linb0 / scale + self._linE @ xs,
                [(tau0 + 1.0) / 2.0],
                self._L.T @ self.system.A @ xs,
                [(tau0 - 1.0) / 2.0],
            ]
        )
        res = self._clarabel.DefaultSolver(
            self._Pobj, self._q, self._A, b, self._cones, self._settings
        ).solve()
        st = str(res.status)
        S = self._clarabel.SolverStatus
        z = np.array(res.x, dtype=float)
        if res.status in (S.Solved, S.AlmostSolved) and self._violation(z, b) <= 1e-7:
            status = SolveStatus.OPTIMAL
        elif res.status in (S.PrimalInfeasible, S.AlmostPrimalInfeasible):
            status = SolveStatus.INFEASIBLE
        elif res.status == S.MaxIterations:
            status = SolveStatus.MAX_ITER
        else:
            status = SolveStatus.NUMERICAL_ERROR
        if status is not SolveStatus.OPTIMAL or not np.isfinite(z).all():
            status = status if status is not SolveStatus.OPTIMAL else SolveStatus.NUMERICAL_ERROR
            # incompatible = infeasible although the CBF and input constraints alone are not
            incompatible = (
                status is SolveStatus.INFEASIBLE and not self.relaxed and self._linear_feasible(b)
            )
            return Solution(
                status,
                None,
                None,
                None,
                None,
                int(res.iterations),
                time.perf_counter() - t0,
                self.solver,
                f"clarabel {st}",
                {"clf_cbf_incompatible": incompatible},
            )
        u = scale * z[:m]
        slack = scale**2 * float(max(z[m], 0.0)) if self.relaxed else 0.0
        info = {"slack": slack, "relaxed": bool(self.relaxed and z[m] > 1e-7 * tau0 + 1e-14)}
        return Solution(
            SolveStatus.OPTIMAL,
            u,
            u[None, :],
            np.vstack([x, self.system.step(x, u)]),
            scale**2 * float(res.obj_val),
            int(res.iterations),
            time.perf_counter() - t0,
            self.solver,
            f"clarabel {st}",
            info,
        )

    def _linear_feasible(self, b: np.ndarray) -> bool:
        """Whether the linear rows alone (CBFs, inputs, state polytopes) are feasible at ``b``."""
        k = self._linA.shape[0]
        if k == 0:
            return True
        m = self.system.n_u
        res = self._clarabel.DefaultSolver(
            sp.csc_matrix(self._Pobj[:m, :m]),
            np.zeros(m),
            sp.csc_matrix(self._linA[:, :m]),
            b[:k],
            [self._clarabel.NonnegativeConeT(k)],
            self._settings,
        ).solve()
        return res.status in (
            self._clarabel.SolverStatus.Solved,
            self._clarabel.SolverStatus.AlmostSolved,
        )


def full_horizon_mpc_cbf(
    system: LinearSystem,
    cost: QuadraticCost,
    constraints: Constraints,
    N: int,
    solver: str = "daqp",
) -> ConstraintHorizonMPC:
    """MPC-CBF with constraints on the whole prediction horizon (M = N), as in Zeng et al. 2021."""
    return ConstraintHorizonMPC(system, cost, constraints, N=N, M=N, solver=solver)


def _distance_constraints(constraints: Constraints) -> Constraints:
    """Replace each CBF ``c.x + d`` by the state polytope ``-c.x <= d`` (same horizon)."""
    polys = tuple(
        StatePolytope(-b.c[None, :], [b.d], horizon=b.horizon, name=f"{b.name}>=0")
        for b in constraints.barriers
    )
    return Constraints(
        constraints.inputs, constraints.input_polytopes, constraints.state_polytopes + polys, ()
    )


class DistanceConstraintMPC(ConstraintHorizonMPC):
    """MPC-DC: distance constraints ``h(x(i)) >= 0`` on ``x(1) .. x(M)`` instead of CBF conditions.

    Each CBF of ``constraints`` becomes the state polytope ``-c.x <= d`` with the same horizon,
    so ``h`` must hold on the predicted states themselves.  The barrier values of closed loops
    are still reported for the original CBFs.

    Parameters
    ----------
    system, cost, constraints, N, M, solver, solver_options
        As for :class:`~chmpc.controller.ConstraintHorizonMPC`.
    """

    def __init__(
        self,
        system: LinearSystem,
        cost: QuadraticCost,
        constraints: Constraints | None = None,
        N: int = 10,
        M: int | None = None,
        solver: str = "daqp",
        solver_options: dict | None = None,
    ):
        cons = constraints if constraints is not None else Constraints()
        super().__init__(
            system,
            cost,
            _distance_constraints(cons),
            N=N,
            M=M,
            solver=solver,
            solver_options=solver_options,
        )
        self.original_constraints = cons

    @property
    def constraints(self) -> Constraints:
        """The original constraints (with the CBFs), for barrier reporting."""
        return self.original_constraints

    @property
    def name(self) -> str:
        """Short label."""
        return f"MPC-DC N={self.N} M={self.M}"


def with_gamma(constraints: Constraints, gamma: float) -> Constraints:
    """Return ``constraints`` with every CBF's ``gamma`` replaced."""
    bars = tuple(
        AffineCBF(b.c, b.d, gamma, horizon=b.horizon, name=b.name) for b in constraints.barriers
    )
    return Constraints(
        constraints.inputs, constraints.input_polytopes, constraints.state_polytopes, bars
    )
