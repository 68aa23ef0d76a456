"""The linear constraint-horizon MPC controller ``mu_N`` (paper, eqs. 2 and 9)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from chmpc._validation import as_float_array
from chmpc.control.controller import MPCControllerBase
from chmpc.control.solution import PlanBatch, Solution, SolveBatch
from chmpc.control.status import STATUS_OF_CODE, SolveStatus
from chmpc.errors import ConfigurationError
from chmpc.linear.backends.registry import SOLVERS
from chmpc.linear.condensed import CondensedQP
from chmpc.linear.kernel import SolveKernel
from chmpc.linear.sizes import SPARSE_SOLVERS, choose_solver
from chmpc.model.constraints import Constraints
from chmpc.model.cost import QuadraticCost
from chmpc.model.problem import MPCProblem
from chmpc.model.systems import MAX_STATE_MAGNITUDE, LinearSystem

__all__ = ["ConstraintHorizonMPC"]


def _check_states(system: LinearSystem, states) -> np.ndarray:
    """``states`` as a (K, n) float array of valid states, or raise naming ``states``."""
    X = as_float_array("states", states, "array")
    if X.ndim != 2 or X.shape[1] != system.n_x:
        raise ConfigurationError(
            f"states: expected an array of shape (K, {system.n_x}), got {np.shape(states)}"
        )
    X = np.ascontiguousarray(X, dtype=float)
    if not np.isfinite(X).all():
        raise ConfigurationError("states: contains NaN or inf")
    if X.size and float(np.abs(X).max()) > MAX_STATE_MAGNITUDE:
        raise ConfigurationError(
            f"states: an entry is beyond {MAX_STATE_MAGNITUDE:g} in magnitude (rescale the model)"
        )
    return X


class _MPCSolution(Solution):
    """A :class:`Solution` whose ``states`` and ``value`` are computed on first access.

    A closed loop that only applies ``u`` then pays neither the prediction nor the cost
    evaluation.  It is a ``Solution`` in every respect (frozen, ``dataclasses.fields`` /
    ``asdict`` / ``replace`` work); the two properties take precedence over the instance
    dictionary and cache their result there.
    """

    @classmethod
    def _make(cls, x, U, inputs, fval, iterations, elapsed, solver, raw_status, qp, z=None):
        # U is a fresh array, so u and inputs may be views of it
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
            _lazy=(x, U, fval, qp, z),
        )
        return self

    @property
    def states(self) -> np.ndarray:  # type: ignore[override]
        """Predicted states ``x(0) .. x(N)`` (computed on first access)."""
        d = self.__dict__
        if "_states" not in d:
            x, U, _, qp, z = d["_lazy"]
            d["_states"] = qp.predict(x, U) if z is None else qp.states_of(x, z)
        return d["_states"]

    @states.setter
    def states(self, v) -> None:  # used only by the dataclass __init__ (dataclasses.replace)
        self.__dict__["_states"] = v

    @property
    def value(self) -> float:  # type: ignore[override]
        """``V_N(x)``, constant term included (computed on first access)."""
        d = self.__dict__
        if "_value" not in d:
            x, U, fval, qp, z = d["_lazy"]
            if z is not None:
                d["_value"] = qp.value(x, z)
            else:
                d["_value"] = qp.value(x, U) if fval is None else float(fval + x @ qp.Y @ x)
        return d["_value"]

    @value.setter
    def value(self, v) -> None:  # used only by the dataclass __init__ (dataclasses.replace)
        self.__dict__["_value"] = v


class ConstraintHorizonMPC(MPCControllerBase):
    """MPC with prediction horizon ``N`` and constraint horizon ``M``.

    The QP is built once; each call to :meth:`solve` forms the state-dependent data with one
    product, calls the solver warm-started from the previous solve and checks the solution
    (:mod:`chmpc.linear.check`).  Closed loops of :func:`chmpc.simulation.simulate` run on
    the lean path of :mod:`chmpc.linear.kernel` (:meth:`closed_loop_stepper`).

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
    solver : str, optional
        Backend name: ``"daqp"``, ``"qpmad"`` or ``"osqp"``.  ``None`` (default): DAQP on the
        condensed QP, or OSQP on the sparse QP beyond
        :data:`~chmpc.linear.sizes.CONDENSED_MAX_VARIABLES` variables (``solver_note`` says
        so).  A horizon that cannot fit in memory raises before anything is built.
    solver_options : dict, optional
        Backend settings (unknown names raise).

    Attributes
    ----------
    solver : str
        The backend that is used.
    solver_note : str
        Why chmpc chose that backend, when it was not the default (else empty).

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
        solver: str | None = None,
        solver_options: dict[str, Any] | None = None,
    ):
        problem = MPCProblem(system, cost, constraints, N, M)
        self._init(problem, solver, solver_options)

    @classmethod
    def from_problem(
        cls, problem: MPCProblem, solver: str | None = None, solver_options: dict | None = None
    ) -> ConstraintHorizonMPC:
        """Build a controller for an existing :class:`MPCProblem` (``solver`` as in the class)."""
        if not isinstance(problem, MPCProblem):
            raise ConfigurationError(f"problem: expected MPCProblem, got {type(problem).__name__}")
        self = cls.__new__(cls)
        self._init(problem, solver, solver_options)
        return self

    def _init(self, problem: MPCProblem, solver: str | None, solver_options) -> None:
        options = dict(solver_options or {})
        solver, note = choose_solver(problem, solver, options)
        self.problem = problem
        self.solver = solver
        self.solver_note = note
        self.solver_options = options
        self._shape = (problem.N, problem.n_u)
        self._check_state = problem.system.check_state  # hot path: no property chain per solve
        if solver in SPARSE_SOLVERS:
            self._backend = SOLVERS[solver](problem, options)
            self.qp = self._backend.qp
            self._kernel = None
            return
        self.qp = CondensedQP(problem)
        self._backend = SOLVERS[solver](problem, options, qp=self.qp)
        self._kernel = SolveKernel(self.qp, self._backend)
        self._solve_at = self._kernel.solve_at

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
            predicted states and ``V_N(x)``.  A solution that fails chmpc's check against the
            constraints has status ``constraint_violation`` and no inputs.
        """
        x = self._check_state(x, "x")
        t0 = time.perf_counter()
        if self._kernel is None:
            return self._solve_sparse(x, t0)
        code, fval, iterations, text = self._solve_at(x)
        elapsed = time.perf_counter() - t0
        if code == 0:
            U = self._kernel.U.copy()
            return _MPCSolution._make(
                x, U, U.reshape(self._shape), fval, iterations, elapsed, self.solver, text, self.qp
            )
        return Solution(
            STATUS_OF_CODE[code], None, None, None, None, iterations, elapsed, self.solver, text
        )

    def _solve_sparse(self, x: np.ndarray, t0: float) -> Solution:
        res = self._backend.solve(x)
        elapsed = time.perf_counter() - t0
        if res.status is SolveStatus.OPTIMAL:
            U = np.array(res.U, dtype=float)
            return _MPCSolution._make(
                x,
                U,
                U.reshape(self._shape),
                None,
                res.iterations,
                elapsed,
                self.solver,
                res.raw_status,
                self.qp,
                res.z,
            )
        return Solution(
            res.status, None, None, None, None, res.iterations, elapsed, self.solver, res.raw_status
        )

    def solve_many(self, states) -> SolveBatch:
        """Solve at each row of ``states`` (K, n) in order; warm starts follow that order.

        On the lean path (DAQP, qpmad) the data of all states come from one product and the
        solutions are checked and valued in one pass; results equal those of :meth:`solve`
        state by state.

        Returns
        -------
        SolveBatch
        """
        X = _check_states(self.problem.system, states)
        if self._kernel is None:
            return super().solve_many(X)
        codes, values, Z, iters, times = self._kernel.solve_many(X)
        status = tuple(STATUS_OF_CODE[c] for c in codes.tolist())
        return SolveBatch(status, values, Z[:, : self.problem.n_u].copy(), iters, times)

    def plan_many(self, states) -> PlanBatch:
        """The optimal plan at each row of ``states`` (K, n), in order (see :meth:`solve_many`).

        Returns
        -------
        PlanBatch
            Statuses, ``V_N``, input sequences (K, N, m) and predicted states (K, N+1, n).
        """
        X = _check_states(self.problem.system, states)
        if self._kernel is None:
            return super().plan_many(X)
        codes, values, Z, _, _ = self._kernel.solve_many(X)
        status = tuple(STATUS_OF_CODE[c] for c in codes.tolist())
        N, m = self.problem.N, self.problem.n_u
        U = Z[:, : N * m]
        pred = self.qp.predict_many(X, U)
        return PlanBatch(status, values, U.reshape(-1, N, m).copy(), pred)

    def closed_loop_stepper(self) -> SolveKernel | None:
        """The lean closed loop of this controller (``None`` for the sparse backend).

        See :mod:`chmpc.control.stepper`; :func:`chmpc.simulation.simulate` uses it.
        """
        return self._kernel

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
