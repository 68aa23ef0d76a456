"""The linear constraint-horizon MPC controller ``mu_N`` (paper, eqs. 2 and 9) on the condensed QP."""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from chmpc.control.controller import MPCControllerBase
from chmpc.control.solution import Solution
from chmpc.control.status import SolveStatus
from chmpc.errors import ConfigurationError
from chmpc.linear.backends.base import BackendResult
from chmpc.linear.backends.registry import DEFAULT_SOLVER, SOLVERS, make_backend
from chmpc.linear.condensed import CondensedQP
from chmpc.model.constraints import Constraints
from chmpc.model.cost import QuadraticCost
from chmpc.model.problem import MPCProblem
from chmpc.model.systems import LinearSystem

__all__ = ["ConstraintHorizonMPC"]


class _MPCSolution(Solution):
    """A :class:`Solution` whose ``states`` and ``value`` are computed on first access.

    A closed loop that only applies ``u`` then pays neither the prediction (an
    ``(N+1)n x Nm`` product) nor the cost evaluation.  It is a ``Solution`` in every respect
    (frozen, ``dataclasses.fields``/``asdict``/``replace`` work); the two properties take
    precedence over the instance dictionary and cache their result there.
    """

    @classmethod
    def _make(cls, x, U, inputs, fval, iterations, elapsed, solver, raw_status, qp):
        # U is a fresh array from the backend, so u and inputs may be views of it
        self = object.__new__(cls)
        self.__dict__.update(
            status=SolveStatus.OPTIMAL,
            u=inputs[0],
            inputs=inputs,
            iterations=iterations,
            solve_time=elapsed,
            solver=solver,
            raw_status=raw_status,
            info={},
            _lazy=(x, U, fval, qp),
        )
        return self

    @property
    def states(self) -> np.ndarray:  # type: ignore[override]
        """Predicted states ``x(0) .. x(N)`` (computed on first access)."""
        d = self.__dict__
        if "_states" not in d:
            x, U, _, qp = d["_lazy"]
            d["_states"] = qp.predict(x, U)
        return d["_states"]

    @states.setter
    def states(self, v) -> None:  # used only by the dataclass __init__ (dataclasses.replace)
        self.__dict__["_states"] = v

    @property
    def value(self) -> float:  # type: ignore[override]
        """``V_N(x)``, constant term included (computed on first access)."""
        d = self.__dict__
        if "_value" not in d:
            x, U, fval, qp = d["_lazy"]
            d["_value"] = qp.value(x, U) if fval is None else float(fval + x @ qp.Y @ x)
        return d["_value"]

    @value.setter
    def value(self, v) -> None:  # used only by the dataclass __init__ (dataclasses.replace)
        self.__dict__["_value"] = v


class ConstraintHorizonMPC(MPCControllerBase):
    """MPC with prediction horizon ``N`` and constraint horizon ``M``.

    The condensed QP is built once; each call to :meth:`solve` forms only the state-dependent
    vectors and warm-starts the solver from the previous solve.

    Parameters
    ----------
    system : LinearSystem
    cost : QuadraticCost
    constraints : Constraints, optional
        Input box / polytopes (all steps), state polytopes and CBFs (on the constraint horizon).
    N : int
        Prediction horizon, ``N >= 1``.
    M : int, optional
        Constraint horizon, ``0 <= M <= N`` (default ``N``).  The paper's ``Ñ`` is ``N - M``.
    solver : str
        Backend name: ``"daqp"`` (default), ``"qpmad"`` or ``"osqp"``.
    solver_options : dict, optional
        Backend settings (unknown names raise).

    Examples
    --------
    >>> from chmpc import ConstraintHorizonMPC, QuadraticCost, double_integrator
    >>> sys = double_integrator(2, dt=0.2)
    >>> mpc = ConstraintHorizonMPC(sys, QuadraticCost([1, 1, 1, 1], [1, 1]), N=10)
    >>> sol = mpc.solve([1.0, 0.0, 0.0, 0.0])
    >>> sol.ok
    True
    """

    def __init__(
        self,
        system: LinearSystem,
        cost: QuadraticCost,
        constraints: Constraints | None = None,
        N: int = 10,
        M: int | None = None,
        solver: str = DEFAULT_SOLVER,
        solver_options: dict[str, Any] | None = None,
    ):
        problem = MPCProblem(system, cost, constraints, N, M)
        self._init(problem, solver, solver_options)

    @classmethod
    def from_problem(
        cls, problem: MPCProblem, solver: str = DEFAULT_SOLVER, solver_options: dict | None = None
    ) -> ConstraintHorizonMPC:
        """Build a controller for an existing :class:`MPCProblem`."""
        if not isinstance(problem, MPCProblem):
            raise ConfigurationError(f"problem: expected MPCProblem, got {type(problem).__name__}")
        self = cls.__new__(cls)
        self._init(problem, solver, solver_options)
        return self

    def _init(self, problem: MPCProblem, solver: str, solver_options) -> None:
        if not isinstance(solver, str) or solver not in SOLVERS:  # str first: [..] is unhashable
            raise ConfigurationError(
                f"solver: unknown solver {solver!r} (choose from {', '.join(sorted(SOLVERS))})"
            )
        self.problem = problem
        self.solver = solver
        self.solver_options = dict(solver_options or {})
        self.qp = CondensedQP(problem)
        cls = SOLVERS[solver]
        if solver in ("daqp", "qpmad"):
            self._backend = cls(problem, self.solver_options, qp=self.qp)
        else:
            self._backend = make_backend(solver, problem, self.solver_options)
        self._shape = (problem.N, problem.n_u)
        self._check_state = problem.system.check_state  # hot path: no property chain per solve
        self._backend_solve = self._backend.solve

    @property
    def name(self) -> str:
        """Short label, e.g. ``"MPC-CBF N=20 M=5"``."""
        return f"MPC-CBF N={self.N} M={self.M}"

    def solve(self, x) -> Solution:
        """Solve the MPC problem at state ``x``.

        Parameters
        ----------
        x : array_like, shape (n,)
            Measured state (finite).

        Returns
        -------
        Solution
            With ``status`` and, when optimal, the first input, the input sequence, the
            predicted states and ``V_N(x)``.
        """
        x = self._check_state(x, "x")
        t0 = time.perf_counter()
        res: BackendResult = self._backend_solve(x)
        elapsed = time.perf_counter() - t0
        return self._solution(x, res, elapsed)

    def _solution(self, x: np.ndarray, res: BackendResult, elapsed: float) -> Solution:
        U = res.U
        if res.status is SolveStatus.OPTIMAL and U is not None:
            # a finite sum of squares means every entry is finite (fast path of isfinite().all())
            if math.isfinite(U @ U) or np.isfinite(U).all():
                return _MPCSolution._make(
                    x,
                    U,
                    U.reshape(self._shape),
                    res.fval,
                    res.iterations,
                    elapsed,
                    self.solver,
                    res.raw_status,
                    self.qp,
                )
            return Solution(
                SolveStatus.NUMERICAL_ERROR,
                None,
                None,
                None,
                None,
                res.iterations,
                elapsed,
                self.solver,
                res.raw_status + " (non-finite solution)",
            )
        status = (
            res.status if res.status is not SolveStatus.OPTIMAL else SolveStatus.NUMERICAL_ERROR
        )
        return Solution(
            status, None, None, None, None, res.iterations, elapsed, self.solver, res.raw_status
        )

    def tail_controller(self, n: int) -> ConstraintHorizonMPC:
        """A new controller for the ``n``-step tail problem that defines ``V_n`` (same solver).

        This is the hook that :mod:`chmpc.certificates` uses; any controller class that provides
        ``problem`` (with ``N``, ``M``, ``n_x``, ``n_u``, ``cost.stage``,
        ``system.check_state``), ``solve`` and ``tail_controller`` can be analysed.
        """
        return ConstraintHorizonMPC.from_problem(
            self.problem.tail(n), self.solver, self.solver_options
        )

    def with_solver(self, solver: str, solver_options: dict | None = None) -> ConstraintHorizonMPC:
        """The same problem with another solver."""
        return ConstraintHorizonMPC.from_problem(self.problem, solver, solver_options)

    def reset(self) -> None:
        """Forget warm-start information (the next solve starts cold)."""
        self._backend.reset()

    def __repr__(self) -> str:
        return (
            f"ConstraintHorizonMPC(N={self.N}, M={self.M}, solver={self.solver!r}, {self.system!r})"
        )
