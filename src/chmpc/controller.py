"""The constraint-horizon MPC controller ``mu_N`` (paper, eqs. 2 and 9)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .constraints import Constraints
from .cost import QuadraticCost
from .errors import ConfigurationError, InfeasibleError
from .problem import MPCProblem
from .qp import CondensedQP
from .solvers import DEFAULT_SOLVER, SOLVERS, BackendResult, SolveStatus, make_backend
from .systems import LinearSystem

__all__ = ["ConstraintHorizonMPC", "Solution"]


@dataclass(frozen=True)
class Solution:
    """Result of one MPC solve at a measured state.

    Attributes
    ----------
    status : SolveStatus
        ``OPTIMAL`` or why not.  When it is not optimal, ``u``, ``inputs``, ``states`` and
        ``value`` are ``None``: there is never a NaN or empty input to apply by mistake.
    u : ndarray (m,) or None
        First input ``mu_N(x) = u*(0)``.
    inputs : ndarray (N, m) or None
        Optimal input sequence ``u*(0) .. u*(N-1)``.
    states : ndarray (N+1, n) or None
        Predicted states ``x(0) .. x(N)``.
    value : float or None
        ``V_N(x)``: the true optimal cost, constant term included.
    iterations : int
        Solver iterations.
    solve_time : float
        Wall time of the solve in seconds (right-hand-side update, solve, reading the result).
    solver : str
        Backend name.
    raw_status : str
        The backend's own status text.
    info : dict
        Controller-specific extras (e.g. the slack of a relaxed CLF-CBF QP).
    """

    status: SolveStatus
    u: np.ndarray | None
    inputs: np.ndarray | None
    states: np.ndarray | None
    value: float | None
    iterations: int
    solve_time: float
    solver: str
    raw_status: str
    info: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """Whether the solve was optimal."""
        return self.status is SolveStatus.OPTIMAL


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


class MPCControllerBase:
    """What every MPC controller of chmpc shares (linear and nonlinear).

    Accessors of its ``problem`` (``system``, ``cost``, ``constraints``, ``N``, ``M``) and
    ``controller(x)``: the first input, or :class:`InfeasibleError` when there is none.
    """

    @property
    def system(self) -> Any:
        """The controlled system."""
        return self.problem.system

    @property
    def cost(self) -> Any:
        """The stage cost."""
        return self.problem.cost

    @property
    def constraints(self) -> Any:
        """The constraints."""
        return self.problem.constraints

    @property
    def N(self) -> int:
        """Prediction horizon."""
        return self.problem.N

    @property
    def M(self) -> int:
        """Constraint horizon."""
        return self.problem.M

    def __call__(self, x) -> np.ndarray:
        """Return the first input ``mu_N(x)``; raise :class:`InfeasibleError` if there is none."""
        sol = self.solve(x)
        if not sol.ok:
            raise InfeasibleError(
                f"{self.name}: problem not solved at x ="
                f" {np.array2string(np.asarray(x, float), precision=4)}: {sol.status} ({sol.raw_status})",
                state=np.asarray(x, float),
                status=str(sol.status),
            )
        return sol.u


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

        This is the hook that :mod:`chmpc.analysis` uses; any controller class that provides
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
