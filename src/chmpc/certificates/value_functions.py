"""The value functions ``V_0 .. V_N`` of the tail problems (paper, eqs. 4-6).

``V_n`` is the optimal cost of the ``n``-step problem with input constraints at every step and
each state group on its first ``max(0, n - (N - M_g))`` successor states (conventions note).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from chmpc.control.status import SolveStatus
from chmpc.errors import ConfigurationError
from chmpc.linear.backends.registry import DEFAULT_SOLVER
from chmpc.linear.controller import ConstraintHorizonMPC
from chmpc.model.problem import MPCProblem

__all__ = ["ValueFunctions", "ValueFunctionEvaluator", "value_functions"]


@dataclass(frozen=True)
class ValueFunctions:
    """``V_n(x)`` for the requested ``n`` at one state (``V_0`` is the terminal cost, 0 by default).

    Attributes
    ----------
    x : ndarray (n_x,)
    ns : tuple of int
        The horizons evaluated (``0`` gives ``V_0 = 0`` without a solve).
    V : dict int -> float
        ``V_n(x)`` (``nan`` where the solve failed, see ``status``).
    mu : dict int -> ndarray or None
        ``mu_n(x)``, the first input of the optimal ``n``-step solution (``None`` for ``n = 0``).
    stage : dict int -> float
        ``l(x, mu_n(x))``.
    status : dict int -> SolveStatus
    """

    x: np.ndarray
    ns: tuple[int, ...]
    V: dict[int, float]
    mu: dict[int, np.ndarray | None]
    stage: dict[int, float]
    status: dict[int, SolveStatus]

    @property
    def ok(self) -> bool:
        """Whether every solve succeeded."""
        return all(s is SolveStatus.OPTIMAL for s in self.status.values())

    def as_array(self) -> np.ndarray:
        """``V_n`` in the order of ``ns``."""
        return np.array([self.V[n] for n in self.ns])


class ValueFunctionEvaluator:
    """Evaluates ``V_n`` of one MPC problem at many states.

    Each tail problem (``n = 1 .. N``) is built once, on first use, and reused for every
    state, so evaluating ``k`` horizons at ``T`` states costs ``k T`` ordinary solves.

    Parameters
    ----------
    problem : MPCProblem or ConstraintHorizonMPC
        The MPC problem (a controller's problem, solver and options are taken over).
    solver : str, optional
    solver_options : dict, optional
    """

    def __init__(
        self,
        problem: MPCProblem | ConstraintHorizonMPC,
        solver: str | None = None,
        solver_options: dict | None = None,
    ):
        self._tails: dict[int, Any] = {}
        if isinstance(problem, MPCProblem):
            problem = ConstraintHorizonMPC.from_problem(
                problem, solver or DEFAULT_SOLVER, solver_options
            )
        elif type(problem).__name__ == "NonlinearProblem":  # avoid importing casadi eagerly
            from chmpc.nonlinear.controller import NonlinearMPC

            problem = NonlinearMPC.from_problem(problem, solver or "ipopt", solver_options)
        elif not hasattr(problem, "tail_controller"):
            raise ConfigurationError(
                f"problem: expected MPCProblem or a controller with tail_controller(n), got {type(problem).__name__}"
            )
        elif solver is not None or solver_options is not None:
            problem = problem.with_solver(solver or problem.solver, solver_options)
        self.controller = problem
        self.problem = problem.problem
        self.solver = getattr(problem, "solver", "")
        self.solver_options = dict(getattr(problem, "solver_options", {}) or {})

    def tail(self, n: int):
        """The controller of the ``n``-step tail problem (built once, on first use)."""
        if n not in self._tails:
            self._tails[n] = self.controller.tail_controller(n)
        return self._tails[n]

    def evaluate(self, x, ns=None) -> ValueFunctions:
        """Evaluate ``V_n(x)`` for ``n`` in ``ns`` (default ``0 .. N``)."""
        N = self.problem.N
        x = self.problem.system.check_state(x, "x")
        ns = tuple(range(N + 1)) if ns is None else tuple(int(n) for n in ns)
        for n in ns:
            if not 0 <= n <= N:
                raise ConfigurationError(f"ns: horizons must lie in 0..N = {N}, got {n}")
        V, mu, stage, status = {}, {}, {}, {}
        cost = self.problem.cost
        for n in ns:
            if n == 0:
                # no step left: only a terminal weight (none by default, as in the paper)
                V[0], mu[0], stage[0], status[0] = cost.terminal(x), None, 0.0, SolveStatus.OPTIMAL
                continue
            sol = self.tail(n).solve(x)
            status[n] = sol.status
            if sol.ok:
                V[n], mu[n], stage[n] = sol.value, sol.u, cost.stage(x, sol.u)
            else:
                V[n], mu[n], stage[n] = math.nan, None, math.nan
        return ValueFunctions(x, ns, V, mu, stage, status)


def value_functions(problem: MPCProblem | ConstraintHorizonMPC, x, ns=None) -> ValueFunctions:
    """Return ``V_0(x) .. V_N(x)`` with ``mu_n(x)`` and ``l(x, mu_n(x))``.

    ``V_n`` is the optimal cost of the ``n``-step problem with input constraints at every
    step and each state group on its first ``max(0, n - (N - M_g))`` successor states; so
    ``V_n`` is only input-constrained for ``n <= N - M``, and ``V_N`` is the MPC value.

    Parameters
    ----------
    problem : MPCProblem or ConstraintHorizonMPC
    x : array_like (n_x,)
    ns : iterable of int, optional
        Which ``n`` to evaluate (default all ``0 .. N``).

    Returns
    -------
    ValueFunctions

    Notes
    -----
    For many states build one :class:`ValueFunctionEvaluator` and call ``evaluate``: it
    builds each tail problem once.
    """
    return ValueFunctionEvaluator(problem).evaluate(x, ns)
