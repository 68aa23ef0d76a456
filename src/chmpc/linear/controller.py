"""The linear constraint-horizon MPC controller ``mu_N`` (paper, eqs. 2 and 9)."""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any

import numpy as np

from chmpc._validation import as_float_array, as_int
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
from chmpc.model.outputs import OutputModel
from chmpc.model.problem import MPCProblem, chmpc_horizon, stage_cost_about
from chmpc.model.rates import as_u_prev
from chmpc.model.reference import Reference, ReferenceTrajectory, SteadyState
from chmpc.model.systems import MAX_STATE_MAGNITUDE, LinearSystem

__all__ = ["ConstraintHorizonMPC"]


def _check_states(system: LinearSystem, states) -> np.ndarray:
    """``states`` as a (K, n) float array of valid states, or raise naming ``states``."""
    X = as_float_array("states", states, "array")
    if X.ndim != 2 or X.shape[1] != system.n_x:
        raise ConfigurationError(
            f"states: expected an array of shape (K, {system.n_x}), got {np.shape(states)}"
        )
    X = np.ascontiguousarray(X)
    # one reduction decides both: the largest magnitude is NaN or inf where an entry is
    if X.size and not float(np.abs(X).max()) <= MAX_STATE_MAGNITUDE:
        if not np.isfinite(X).all():
            raise ConfigurationError("states: contains NaN or inf")
        raise ConfigurationError(
            f"states: an entry is beyond {MAX_STATE_MAGNITUDE:g} in magnitude (rescale the model)"
        )
    return X


def _statuses(codes: np.ndarray) -> tuple:
    """The statuses of a batch's codes (all optimal without a look-up per state)."""
    if not codes.any():
        return (SolveStatus.OPTIMAL,) * codes.shape[0]
    return tuple(map(STATUS_OF_CODE.__getitem__, codes.tolist()))


class _MPCSolution(Solution):
    """A :class:`Solution` whose ``states`` and ``value`` are computed on first access.

    A closed loop that only applies ``u`` then pays neither the prediction nor the cost
    evaluation.  It is a ``Solution`` in every respect (frozen, ``dataclasses.fields`` /
    ``asdict`` / ``replace`` work); the two properties take precedence over the instance
    dictionary and cache their result there.
    """

    @classmethod
    def _make(
        cls,
        x,
        U,
        inputs,
        fval,
        iterations,
        elapsed,
        solver,
        raw_status,
        qp,
        z=None,
        theta=None,
        info=None,
    ):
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
            info={} if info is None else info,
            _lazy=(x, U, fval, qp, z, theta),
        )
        return self

    @property
    def states(self) -> np.ndarray:  # type: ignore[override]
        """Predicted states ``x(0) .. x(N)`` (computed on first access)."""
        d = self.__dict__
        if "_states" not in d:
            x, U, _, qp, z, _ = d["_lazy"]
            d["_states"] = qp.predict(x, U) if z is None else qp.states_of(x, z)
        return d["_states"]

    @states.setter
    def states(self, v) -> None:  # used only by the dataclass __init__ (dataclasses.replace)
        self.__dict__["_states"] = v

    @property
    def value(self) -> float:  # type: ignore[override]
        """``V_N(x)``, constant term included (computed on first access).

        ``theta`` in ``_lazy`` is the sparse QP's parameter vector, or for the condensed QP with
        rates, a reference or slacks ``(kernel, its parameters, f)`` of that solve.
        """
        d = self.__dict__
        if "_value" not in d:
            x, U, fval, qp, z, theta = d["_lazy"]
            if z is not None:
                d["_value"] = qp.value(x, z, theta)
            elif theta is None:
                d["_value"] = qp.value(x, U) if fval is None else float(fval + x @ qp.Y @ x)
            else:
                kern, p, f = theta
                if fval is None:
                    fval = 0.5 * U @ (qp.H @ U) + f @ U
                d["_value"] = float(fval) + kern.constant(p)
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
        Input box / polytopes / rate box (all steps), state and output polytopes and CBFs (on
        the constraint horizon), terminal polytopes (on ``x(N)``).
    N : int
        Prediction horizon, ``N >= 1``.
    M : int, optional
        Constraint horizon, ``0 <= M <= N`` (default ``N``).  The paper's ``Ñ`` is ``N - M``.
    solver : str, optional
        Backend name: ``"daqp"``, ``"qpmad"``, ``"osqp"`` or ``"piqp"``.  ``None`` (default):
        DAQP on the condensed QP, or PIQP on the sparse QP beyond
        :data:`~chmpc.linear.sizes.CONDENSED_MAX_VARIABLES` variables (``solver_note`` says
        so).  A horizon that cannot fit in memory raises before anything is built.
    solver_options : dict, optional
        Backend settings (unknown names raise).
    outputs : OutputModel, optional
        ``y = C x + D u`` (``docs/outputs.md``).
    reference : Reference or ReferenceTrajectory, optional
        What to track (``docs/tracking.md``); default: regulate to the origin.
    u_prev : array_like (m,), optional
        ``u(-1)``, the input applied before the first solve, for input rates
        (``docs/input_rates.md``).  Default: the target input ``u_s`` of the reference at
        step 0 (zero without a reference).
    convention : {"chmpc", "paper"}
        How ``M`` is read: chmpc's convention (default; ``x(1) .. x(M)`` constrained) or the
        paper's problem (4) read literally, where ``M`` is the paper's ``N - Ñ`` and the
        constraints span one step more, so that chmpc's ``M`` is ``min(M + 1, N)``
        (``docs/theory.md``).  The controller's ``M`` is always chmpc's.

    Attributes
    ----------
    solver : str
        The backend that is used.
    solver_note : str
        Why chmpc chose that backend, when it was not the default (else empty).
    u_prev0 : ndarray (m,)
        ``u(-1)`` of the first step (what :meth:`reset` restores and closed loops start from).
    u_prev : ndarray (m,)
        The controller's memory of the last input it returned (``u(-1)`` of the next
        :meth:`solve`).
    clock : int
        The step index of the next :meth:`solve` (reference trajectories; :meth:`reset` sets 0).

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
        *,
        outputs: OutputModel | None = None,
        reference: Reference | ReferenceTrajectory | None = None,
        u_prev=None,
        convention: str = "chmpc",
    ):
        groups = () if constraints is None else constraints.state_groups
        M = chmpc_horizon(N, M, convention, groups)
        problem = MPCProblem(system, cost, constraints, N, M, outputs=outputs, reference=reference)
        self._init(problem, solver, solver_options, u_prev)

    @classmethod
    def from_problem(
        cls,
        problem: MPCProblem,
        solver: str | None = None,
        solver_options: dict | None = None,
        u_prev=None,
    ) -> ConstraintHorizonMPC:
        """Build a controller for an existing :class:`MPCProblem` (``solver`` as in the class)."""
        if not isinstance(problem, MPCProblem):
            raise ConfigurationError(f"problem: expected MPCProblem, got {type(problem).__name__}")
        self = cls.__new__(cls)
        self._init(problem, solver, solver_options, u_prev)
        return self

    def _init(
        self, problem: MPCProblem, solver: str | None, solver_options, u_prev=None, qp=None
    ) -> None:
        """Set the controller up (``qp``: the condensed QP of ``problem``, when already built)."""
        if solver_options is not None and not isinstance(solver_options, dict):
            raise ConfigurationError(
                f"solver_options: expected a table of options (a dict), got {type(solver_options).__name__}"
            )
        options = dict(solver_options or {})
        solver, note = choose_solver(problem, solver, options)
        self.problem = problem
        self.solver = solver
        self.solver_note = note
        self.solver_options = options
        self._shape = (problem.N, problem.n_u)
        self._check_state = problem.system.check_state  # hot path: no property chain per solve
        # u(-1) and the clock matter only with input rates / a trajectory: ``_params`` says so
        self._params = problem.has_rates or problem.time_varying
        self._tv = problem.time_varying
        self.u_prev0 = self._initial_u_prev(u_prev)
        self.u_prev = self.u_prev0.copy()
        self.clock = 0
        self._fast = False
        self._up_slot = None
        if solver in SPARSE_SOLVERS:
            self._backend = SOLVERS[solver](problem, options)
            self.qp = self._backend.qp
            self._kernel = None
            return
        self.qp = CondensedQP(problem) if qp is None else qp
        self._backend = SOLVERS[solver](problem, options, qp=self.qp)
        self._kernel = SolveKernel(self.qp, self._backend)
        self._solve_at = self._kernel.solve_at
        self._fast = self.qp.layout.plain and self.qp.n_var == self.qp.n_inputs
        self._n_in = self.qp.n_inputs
        self._soft = bool(self.qp.soft_blocks) or bool(getattr(self.qp, "omega_blocks", ()))
        self._up_slot = self._kernel.u_prev if problem.has_rates else None
        if problem.target is not None:  # a set-point: its target pair stays in the kernel
            self._kernel.set_params(self.u_prev0, self._rho(0))

    # ------------------------------------------------------------------ parameters
    def _initial_u_prev(self, u_prev) -> np.ndarray:
        prob = self.problem
        m = prob.n_u
        if u_prev is not None:
            return as_u_prev(u_prev, m)
        if prob.target is not None:
            return np.array(prob.target.u_s, dtype=float)
        if prob.time_varying:
            return np.array(prob.target_map[prob.n_x :] @ prob.reference.at(0), dtype=float)
        return np.zeros(m)

    def _rho(self, k: int) -> np.ndarray | None:
        """The reference part of theta at step ``k`` (``None`` without a reference)."""
        prob = self.problem
        if prob.target is not None:
            return np.concatenate([prob.target.x_s, prob.target.u_s])
        if prob.time_varying:
            return prob.reference.stack(k, prob.N + 1).reshape(-1)
        return None

    def theta(self, x, u_prev=None, k: int | None = None) -> np.ndarray:
        """The QP's parameter vector ``[1; x; u_prev; rho]`` at ``x`` (defaults: the memory)."""
        up = self.u_prev if u_prev is None else as_u_prev(u_prev, self.problem.n_u)
        k = self.clock if k is None else as_int("k", k, 0)
        return self.qp.theta(np.asarray(x, float), up, self._rho(k))

    def _resolve(self, u_prev, k) -> tuple[np.ndarray, int]:
        up = self.u_prev if u_prev is None else as_u_prev(u_prev, self.problem.n_u)
        k = self.clock if k is None else as_int("k", k, 0)
        return up, k

    def stage_cost(self, x, u, u_prev=None, k: int = 0) -> float:
        """``l(x, u)`` at step ``k`` (about the reference's target; with the rate term)."""
        prob = self.problem
        if prob.time_varying:  # the target pair of r(k)
            t = prob.target_map @ prob.reference.at(k)
            n = prob.n_x
            pair = SteadyState(t[:n], t[n:], t[:0], t[:0], False, 0.0)
            sc = stage_cost_about(prob, pair)
        else:
            sc = prob.stage_cost
        if sc.S is not None:
            u_prev = self.u_prev0 if u_prev is None else u_prev
        return sc.stage(x, u, u_prev)

    def set_reference(self, reference: Reference) -> None:
        """Track another set-point (same kind and size) without rebuilding the QP."""
        prob = self.problem
        if prob.target is None or not isinstance(reference, Reference):
            raise ConfigurationError(
                "reference: set_reference changes a set-point of a controller built with one;"
                " build a new controller for another kind of reference"
            )
        new = replace(prob, reference=reference, target=None)
        self.problem = new
        if self._kernel is not None:
            self._kernel.set_params(self.u_prev, self._rho(0))
        else:
            self._backend.problem = new

    # ------------------------------------------------------------------ solves
    @property
    def has_parameters(self) -> bool:
        """Whether a solve depends on ``u_prev`` (input rates) or ``k`` (a reference trajectory)."""
        return self._params

    @property
    def name(self) -> str:
        """Short label, e.g. ``"MPC-CBF N=20 M=5"``."""
        return f"MPC-CBF N={self.N} M={self.M}"

    def solve(self, x, *, u_prev=None, k: int | None = None) -> Solution:
        """Solve the MPC problem at state ``x``.

        Parameters
        ----------
        x : array_like, shape (n,)
            Measured state (finite).
        u_prev : array_like (m,), optional
            ``u(-1)``, the input applied before ``x`` (input rates); default: the controller's
            memory :attr:`u_prev` (the last input it returned, :attr:`u_prev0` after
            :meth:`reset`).
        k : int, optional
            The step index of ``x`` (reference trajectories); default :attr:`clock`.

        Returns
        -------
        Solution
            With ``status`` and, when optimal, the first input, the input sequence, the
            predicted states and ``V_N(x)``.  A solution that fails chmpc's check against the
            constraints has status ``constraint_violation`` and no inputs.  With soft groups
            ``info["slack"]`` maps each group's name to its slacks (steps x rows) and
            ``info["max_slack"]`` is the largest.  After the solve the controller remembers
            ``u`` as :attr:`u_prev` (when optimal) and ``k + 1`` as :attr:`clock`.
        """
        x = self._check_state(x, "x")
        t0 = time.perf_counter()
        if self._fast:  # the condensed QP with theta = [1; x] and no slacks: the lean path
            code, fval, iterations, text = self._solve_at(x)
            elapsed = time.perf_counter() - t0
            if code == 0:
                U = self._kernel.U.copy()
                return _MPCSolution._make(
                    x,
                    U,
                    U.reshape(self._shape),
                    fval,
                    iterations,
                    elapsed,
                    self.solver,
                    text,
                    self.qp,
                )
            return Solution(
                STATUS_OF_CODE[code], None, None, None, None, iterations, elapsed, self.solver, text
            )
        return self._solve_general(x, u_prev, k, t0)

    def _solve_general(self, x: np.ndarray, u_prev, k, t0: float) -> Solution:
        """:meth:`solve` with input rates, a reference, slacks or the sparse QP."""
        params = self._params
        if params:
            up = self.u_prev if u_prev is None else as_u_prev(u_prev, self._shape[1])
            k = self.clock if k is None else as_int("k", k, 0)
        kern = self._kernel
        if kern is None:
            theta = None
            if not self.qp.layout.plain:
                theta = self.theta(x, up, k) if params else self.theta(x)
            sol = self._solve_sparse(x, t0, theta)
            if params:
                self.clock = k + 1
                if sol.ok:
                    self.u_prev = sol.u
            return sol
        if params:
            if self._up_slot is not None:
                self._up_slot[:] = up
            if self._tv:
                kern.set_params(None, self._rho(k))
            self.clock = k + 1
        code, fval, iterations, text = self._solve_at(x)
        elapsed = time.perf_counter() - t0
        if code:
            return Solution(
                STATUS_OF_CODE[code], None, None, None, None, iterations, elapsed, self.solver, text
            )
        z = kern.U.copy()
        sol = _MPCSolution._make(
            x,
            z,
            z[: self._n_in].reshape(self._shape),
            fval,
            iterations,
            elapsed,
            self.solver,
            text,
            self.qp,
            theta=(kern, kern.params_copy(), None if fval is not None else kern.f_copy()),
            info=self._soft_info(z, x) if self._soft else {},
        )
        if params:
            self.u_prev = sol.u  # a view of this solve's own copy of the solution
        return sol

    def _soft_info(self, z: np.ndarray | None, x: np.ndarray | None = None) -> dict:
        """``Solution.info``: soft groups' slacks (and the largest), relaxed CBFs' ``"omega"``."""
        blocks = getattr(self.qp, "soft_blocks", ())
        info: dict = {}
        if z is None:
            return info
        if getattr(self.qp, "omega_blocks", ()) and x is not None:
            info["omega"] = self.qp.omegas(z, x)
        if blocks:
            slack = {b.name: b.of(z).copy() for b in blocks}
            info |= {"slack": slack, "max_slack": max(float(v.max()) for v in slack.values())}
        return info

    def _solve_sparse(self, x: np.ndarray, t0: float, theta=None) -> Solution:
        res = self._backend.solve(x) if theta is None else self._backend.solve(x, theta)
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
                theta,
                self._soft_info(res.z),
            )
        return Solution(
            res.status, None, None, None, None, res.iterations, elapsed, self.solver, res.raw_status
        )

    def solve_many(
        self, states, *, u_prev=None, k: int | None = None, timed: bool = True
    ) -> SolveBatch:
        """Solve at each row of ``states`` (K, n) in order; warm starts follow that order.

        On the lean path (DAQP, qpmad) the data of all states come from one product and the
        solutions are checked and valued in one pass; results equal those of :meth:`solve`
        state by state.  Every state is solved with the same ``u_prev`` and ``k`` (defaults:
        the memory, see :meth:`solve`), and the memory is left as it is.  With input rates
        ``u_prev`` may also be an array (K, m): row ``i`` is ``u(-1)`` of state ``i``.
        ``timed=False`` leaves out the clock around each solver call (``solve_time`` is then
        NaN on the lean path without input rates): for callers that only use the values.

        Returns
        -------
        SolveBatch
        """
        X = _check_states(self.problem.system, states)
        rows = self._u_prev_rows(u_prev, X.shape[0])
        if rows is not None:  # input rates, one u(-1) per state
            _, k = self._resolve(None, k)
            if self._kernel is None:
                out = [
                    self._solve_sparse(x, 0.0, self.theta(x, up, k))
                    for x, up in zip(X, rows, strict=True)
                ]
                return _batch(out, self.problem.n_u)
            if self.problem.time_varying:
                self._kernel.set_params(None, self._rho(k))
            codes, values, Z, iters, times = self._kernel.solve_many(X, rows)
            status = _statuses(codes)
            return SolveBatch(status, values, Z[:, : self.problem.n_u].copy(), iters, times)
        if self._params:
            up, k = self._resolve(u_prev, k)
            if self._kernel is None:
                out = [self._solve_sparse(x, 0.0, self.theta(x, up, k)) for x in X]
                return _batch(out, self.problem.n_u)
            self._kernel.set_params(up, self._rho(k) if self.problem.time_varying else None)
        elif self._kernel is None:
            return super().solve_many(X)
        if self._kernel is None:  # pragma: no cover - handled above
            return super().solve_many(X)
        codes, values, Z, iters, times = self._kernel.solve_many(X, timed=timed)
        status = _statuses(codes)
        return SolveBatch(status, values, Z[:, : self.problem.n_u].copy(), iters, times)

    def _values_of_checked(
        self, X: np.ndarray, P: np.ndarray | None = None, quiet: bool = True
    ) -> tuple[np.ndarray | None, np.ndarray] | None:
        """``(codes, V_N)`` at the rows of ``X`` on the lean path, or ``None`` (not offered).

        For callers whose states are valid by construction (the certificates' predicted
        states): no check of ``X``, no statuses or inputs formed, no clock or iteration count
        per solve; the numbers are those of :meth:`solve_many`, the codes ``None`` where every
        solve passed.  ``None`` without the lean path or where the memory (``u(-1)``, the
        clock) enters the problem.  ``P`` and ``quiet``: see :meth:`SolveKernel.lean_many`.
        """
        if self._kernel is None or self._params:
            return None
        X = np.ascontiguousarray(X)
        codes, values, _, _, _ = self._kernel.lean_many(X, P=P, quiet=quiet)
        return codes, values

    def _fvals_of_checked(
        self, X: np.ndarray, P: np.ndarray, yx_out: np.ndarray
    ) -> tuple[np.ndarray | None, np.ndarray] | None:
        """``(codes, fvals)`` at the rows of ``X`` (rows ``P = [1; x]``), ``Y x`` into ``yx_out``.

        :meth:`_values_of_checked` with ``V_N = fvals + x'Y x`` left to the caller, which adds
        the quadratic term of many batches in one pass (:meth:`SolveKernel.lean_many`,
        ``yx_out``); NumPy's invalid-value warnings silenced by the caller.  ``None`` where
        that is not offered (no lean path, memory in the problem, or a kernel that does not
        split its values).
        """
        kern = self._kernel
        if kern is None or self._params or not kern.splits_values:
            return None
        codes, fvals, _, _, _ = kern.lean_many(X, P=P, quiet=False, yx_out=yx_out)
        return codes, fvals

    def _plans_of_checked(self, X: np.ndarray):
        """``(codes, V_N, inputs (K, N, m), states (K, N+1, n))`` on the lean path, or ``None``.

        :meth:`plan_many` for callers whose states are valid by construction (the loop's own
        states): no check of ``X``, no statuses formed (``codes`` ``None`` where every solve
        passed); the numbers are those of :meth:`plan_many`.  ``None`` where
        :meth:`_values_of_checked` is.
        """
        if self._kernel is None or self._params:
            return None
        X = np.ascontiguousarray(X)
        codes, values, Z, _, _ = self._kernel.lean_many(X)
        N, m = self.problem.N, self.problem.n_u
        U = Z[:, : N * m]
        return codes, values, U.reshape(-1, N, m), self.qp.predict_many(X, U)

    def plan_many(self, states, *, u_prev=None) -> PlanBatch:
        """The optimal plan at each row of ``states`` (K, n), in order (see :meth:`solve_many`).

        ``u_prev`` (input rates): an array (K, m), row ``i`` the ``u(-1)`` of state ``i``
        (default: the memory, as :meth:`solve`).

        Returns
        -------
        PlanBatch
            Statuses, ``V_N``, input sequences (K, N, m) and predicted states (K, N+1, n).
        """
        X = _check_states(self.problem.system, states)
        rows = self._u_prev_rows(u_prev, X.shape[0])
        if u_prev is not None and rows is None:
            raise ConfigurationError(
                "u_prev: plan_many takes one u(-1) per state (an array (K, m)) of a problem"
                " with input rates"
            )
        if self._kernel is None:
            return super().plan_many(X) if rows is None else _plans(self, X, rows)
        if rows is None:
            codes, values, Z, _, _ = self._kernel.lean_many(X)
            if codes is None:
                codes = np.zeros(X.shape[0], dtype=np.int8)
        else:
            codes, values, Z, _, _ = self._kernel.solve_many(X, rows)
        status = _statuses(codes)
        N, m = self.problem.N, self.problem.n_u
        U = Z[:, : N * m]
        if rows is None:
            pred = self.qp.predict_many(X, U)
        else:  # state by state, as the solves were (Solution.states)
            pred = np.array([self.qp.predict(x, u) for x, u in zip(X, U, strict=True)])
        return PlanBatch(status, values, U.reshape(-1, N, m).copy(), pred)

    def _u_prev_rows(self, u_prev, K: int) -> np.ndarray | None:
        """``u_prev`` as rows (K, m) when it is an array of one ``u(-1)`` per state, else None."""
        if u_prev is None or not self.problem.has_rates or np.ndim(u_prev) != 2:
            return None
        rows = as_float_array("u_prev", u_prev, "array")
        if rows.shape != (K, self.problem.n_u) or not np.isfinite(rows).all():
            raise ConfigurationError(
                f"u_prev: expected a finite array of shape ({K}, {self.problem.n_u}), got"
                f" {np.shape(u_prev)}"
            )
        return np.ascontiguousarray(rows, dtype=float)

    def closed_loop_stepper(self) -> SolveKernel | None:
        """The lean closed loop of this controller (``None`` for the sparse backend).

        See :mod:`chmpc.control.stepper`; :func:`chmpc.simulation.simulate` uses it.  A loop
        starts at step 0 from ``u(-1) = u_prev0``.
        """
        kern = self._kernel
        if kern is not None:
            kern.loop_u_prev = self.u_prev0
            ref = self.problem.reference
            kern.loop_reference = ref.stack if self.problem.time_varying else None
            if self.problem.target is not None:
                kern.set_params(self.u_prev0, self._rho(0))
        return kern

    def tail_controller(self, n: int) -> ConstraintHorizonMPC:
        """A new controller for the ``n``-step tail problem that defines ``V_n`` (same solver).

        This is the hook that :mod:`chmpc.certificates` uses; any controller class that provides
        ``problem`` (with ``N``, ``M``, ``n_x``, ``n_u``, ``cost.stage``,
        ``system.check_state``), ``solve`` and ``tail_controller`` can be analysed.
        """
        tail = self.problem.tail(n)
        if tail is self.problem and self._kernel is not None:  # n = N: the same condensed QP
            out = ConstraintHorizonMPC.__new__(ConstraintHorizonMPC)
            out._init(tail, self.solver, self.solver_options, self.u_prev0, qp=self.qp)
            return out
        return ConstraintHorizonMPC.from_problem(
            tail, self.solver, self.solver_options, self.u_prev0
        )

    def with_solver(self, solver: str, solver_options: dict | None = None) -> ConstraintHorizonMPC:
        """The same problem with another solver."""
        return ConstraintHorizonMPC.from_problem(self.problem, solver, solver_options, self.u_prev0)

    def reset(self) -> None:
        """Forget warm-start information (the next solve starts cold), ``u_prev`` and the clock.

        ``u_prev`` returns to :attr:`u_prev0` and :attr:`clock` to 0.
        """
        self._backend.reset()
        self.u_prev = self.u_prev0.copy()
        self.clock = 0

    def __repr__(self) -> str:
        return (
            f"ConstraintHorizonMPC(N={self.N}, M={self.M}, solver={self.solver!r}, {self.system!r})"
        )


def _plans(ctrl, X: np.ndarray, rows: np.ndarray) -> PlanBatch:
    """:meth:`ConstraintHorizonMPC.plan_many` state by state, ``u(-1)`` from ``rows``."""
    K, N, m, n = X.shape[0], ctrl.problem.N, ctrl.problem.n_u, ctrl.problem.n_x
    value = np.full(K, np.nan)
    inputs, pred = np.full((K, N, m), np.nan), np.full((K, N + 1, n), np.nan)
    status = []
    for k in range(K):
        sol = ctrl.solve(X[k], u_prev=rows[k])
        status.append(sol.status)
        if sol.status is SolveStatus.OPTIMAL:
            value[k], inputs[k], pred[k] = sol.value, sol.inputs, sol.states
    return PlanBatch(tuple(status), value, inputs, pred)


def _batch(sols, m: int) -> SolveBatch:
    K = len(sols)
    value, u = np.full(K, np.nan), np.full((K, m), np.nan)
    its, times = np.zeros(K, dtype=int), np.zeros(K)
    for i, sol in enumerate(sols):
        its[i], times[i] = sol.iterations, sol.solve_time
        if sol.ok:
            value[i], u[i] = sol.value, sol.u
    return SolveBatch(tuple(s.status for s in sols), value, u, its, times)
