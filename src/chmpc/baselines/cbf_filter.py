"""The one-step CBF-QP safety filter around a nominal controller (an LQR by default)."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from scipy.linalg import solve_discrete_are

from chmpc.control.solution import Solution
from chmpc.control.status import SolveStatus
from chmpc.errors import ConfigurationError
from chmpc.model.cbf_forms import cbf_condition
from chmpc.model.constraints import Constraints
from chmpc.model.cost import QuadraticCost
from chmpc.model.systems import LinearSystem

__all__ = ["lqr_gain", "CBFQPFilter"]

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
        c, d, gamma = cbf_condition(bar, A, B)  # psi_{r-1} of a higher-order CBF
        keep = 1.0 - gamma
        # c(Ax + Bu) + d >= (1-gamma)(c x + d)  <=>  -cB u <= (cA - (1-gamma)c) x + gamma d
        G.append(-(c @ B)[None, :])
        w.append([gamma * d])
        E.append((c @ A - keep * c)[None, :])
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
        bu0 = self._bu.copy()  # rows without u are checked per solve: open at set-up
        bu0[self._nb + self._zero_rows] = _BIG
        self._model.setup(
            np.ascontiguousarray(self._H),
            np.zeros(m),
            np.ascontiguousarray(self._G),
            bu0,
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
