"""Receding-horizon closed loop ``x(k+1) = f(x(k), mu_N(x(k)))`` (paper, eqs. 10-11)."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ._validation import as_int, as_scalar
from .constraints import Constraints
from .cost import QuadraticCost
from .errors import ConfigurationError, InfeasibleError
from .solvers import SolveStatus
from .systems import LinearSystem

__all__ = ["simulate", "ClosedLoopResult", "InfeasiblePolicy", "Controller", "DEFAULT_TOL"]

DEFAULT_TOL = 1e-9
"""Default convergence tolerance: the loop stops once a stage cost ``l(x(k), u(k))`` is at most this."""


@runtime_checkable
class Controller(Protocol):
    """What :func:`simulate` needs of a controller (every chmpc controller provides it)."""

    system: LinearSystem
    cost: QuadraticCost
    constraints: Constraints
    name: str

    def solve(self, x) -> Any:
        """Return an object with ``status``, ``ok``, ``u``, ``inputs``, ``value``, ``solve_time``, ``iterations``."""


class InfeasiblePolicy(enum.StrEnum):
    """What the closed loop does when a solve fails.

    ``RAISE``
        Raise :class:`~chmpc.errors.InfeasibleError` naming the step and the state (default).
    ``STOP``
        End the loop; the result is marked ``infeasible`` and keeps all data so far.
    ``SHIFTED``
        Apply the next input of the last successful plan (flagged per step in
        ``ClosedLoopResult.shifted``); stop as ``infeasible`` when that plan is used up or
        when there is none.
    """

    RAISE = "raise"
    STOP = "stop"
    SHIFTED = "shifted"


@dataclass(frozen=True)
class ClosedLoopResult:
    """A simulated closed loop.

    Attributes
    ----------
    states : ndarray (T+1, n)
        ``x(0) .. x(T)``.
    inputs : ndarray (T, m)
        Applied inputs ``u(0) .. u(T-1)``.
    stage_costs : ndarray (T,)
        ``l(x(k), u(k))``.
    J : float
        Closed-loop cost ``sum_k l(x(k), u(k))``.
    statuses : tuple of SolveStatus, length T
        Solver status of each applied step (a non-optimal one means a shifted input).
    shifted : ndarray of bool (T,)
        Steps whose input came from a previous plan.
    values : ndarray (T,)
        ``V_N(x(k))`` where the solve succeeded, NaN where it did not (shifted steps).
    solve_times, iterations : ndarray (T,)
    barrier_values : ndarray (T+1, n_barriers)
        ``h_j(x(k))`` for every barrier of the controller's constraints.
    barrier_names : tuple of str
    min_barrier : float or None
        Smallest barrier value over ``x(0) .. x(T)`` (``None`` without barriers).
    max_state_violation : float or None
        Largest ``H x - h`` over the states and every state polytope (``None`` without).
    converged : bool
        Whether a stage cost fell to ``tol``.
    T : int
        Number of applied steps.
    status : str
        ``"ok"`` (converged), ``"infeasible"`` (stopped on a failed solve) or
        ``"max_steps"`` (not converged within the step limit).
    open_loop_value : float or None
        ``V_N(x(0))`` (``None`` if the first solve failed).
    failure : dict or None
        When the loop stopped on a failed solve: ``step``, ``state`` and ``status``.
    controller, solver : str
    N, M : int or None
    tol : float
    step_info : tuple of dict
        Per applied step, the controller's ``Solution.info`` (e.g. slack use); empty dicts
        for controllers that report nothing.
    """

    states: np.ndarray
    inputs: np.ndarray
    stage_costs: np.ndarray
    J: float
    statuses: tuple[SolveStatus, ...]
    shifted: np.ndarray
    values: np.ndarray
    solve_times: np.ndarray
    iterations: np.ndarray
    barrier_values: np.ndarray
    barrier_names: tuple[str, ...]
    min_barrier: float | None
    max_state_violation: float | None
    converged: bool
    T: int
    status: str
    open_loop_value: float | None
    failure: dict | None
    controller: str
    solver: str
    N: int | None
    M: int | None
    tol: float
    step_info: tuple[dict, ...] = ()
    extras: dict = field(default_factory=dict)

    @property
    def solve_time_median(self) -> float:
        """Median solve time in seconds (NaN for an empty loop)."""
        return float(np.median(self.solve_times)) if self.T else float("nan")

    @property
    def solve_time_p90(self) -> float:
        """90th percentile of the solve time in seconds."""
        return float(np.percentile(self.solve_times, 90)) if self.T else float("nan")

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (the schema of ``chmpc simulate --json``)."""
        return {
            "controller": self.controller,
            "N": self.N,
            "M": self.M,
            "status": self.status,
            "closed_loop_cost": self.J,
            "open_loop_value": self.open_loop_value,
            "steps": self.T,
            "converged": self.converged,
            "tol": self.tol,
            "states": self.states.tolist(),
            "inputs": self.inputs.tolist(),
            "stage_costs": self.stage_costs.tolist(),
            "barrier_names": list(self.barrier_names),
            "barrier_values": self.barrier_values.tolist(),
            "min_barrier": self.min_barrier,
            "max_state_violation": self.max_state_violation,
            "step_status": [str(s) for s in self.statuses],
            "shifted_steps": int(self.shifted.sum()),
            "failure": None
            if self.failure is None
            else {
                "step": self.failure["step"],
                "state": np.asarray(self.failure["state"]).tolist(),
                "status": str(self.failure["status"]),
            },
            "solver": self.solver,
            "solve_time_median_s": _finite_or_none(self.solve_time_median),
            "solve_time_p90_s": _finite_or_none(self.solve_time_p90),
            "iterations_total": int(self.iterations.sum()),
        }


def _finite_or_none(v: float) -> float | None:
    return v if np.isfinite(v) else None


def simulate(
    controller: Controller,
    x0,
    max_steps: int = 200,
    tol: float = DEFAULT_TOL,
    on_infeasible: str | InfeasiblePolicy = InfeasiblePolicy.RAISE,
) -> ClosedLoopResult:
    """Run the receding-horizon closed loop from ``x0``.

    At each step the controller is solved at ``x(k)``, its first input is applied to the
    controller's (nominal) system, and the stage cost is added to ``J``.  The loop stops
    when ``l(x(k), u(k)) <= tol`` (converged), when ``max_steps`` inputs were applied, or on a
    failed solve (see ``on_infeasible``).

    Parameters
    ----------
    controller : Controller
        E.g. a :class:`~chmpc.controller.ConstraintHorizonMPC`.
    x0 : array_like, shape (n,)
        Initial state.  A state outside the safe set is allowed (a CBF condition lets the
        state recover); the result reports the barrier values.
    max_steps : int
        Step limit (>= 1).
    tol : float
        Convergence tolerance on the stage cost (> 0).
    on_infeasible : {"raise", "stop", "shifted"}
        Policy for a failed solve, see :class:`InfeasiblePolicy`.

    Returns
    -------
    ClosedLoopResult

    Raises
    ------
    InfeasibleError
        With ``on_infeasible="raise"``, naming the step and the state.
    ConfigurationError
        On a bad ``x0``, ``max_steps``, ``tol`` or policy.
    """
    try:
        policy = InfeasiblePolicy(on_infeasible)
    except ValueError:
        raise ConfigurationError(
            f"on_infeasible: unknown policy {on_infeasible!r} (choose raise, stop or shifted)"
        ) from None
    system, cost = controller.system, controller.cost
    x = system.check_state(x0, "x0")
    max_steps = as_int("max_steps", max_steps, 1)
    tol = as_scalar("tol", tol)
    if tol <= 0:
        raise ConfigurationError(f"tol: must be positive, got {tol}")

    states, inputs, stage, values, times, iters, statuses, shifted = [x], [], [], [], [], [], [], []
    infos: list[dict] = []
    plan, plan_pos = None, 0
    converged, failure, v0 = False, None, None
    for k in range(max_steps):
        sol = controller.solve(x)
        if sol.ok:
            u = sol.u
            plan, plan_pos = sol.inputs, 1
            values.append(sol.value)
            shifted.append(False)
            if k == 0:
                v0 = sol.value
        else:
            if policy is InfeasiblePolicy.RAISE:
                raise InfeasibleError(
                    f"{controller.name}: solve failed at step {k} ({sol.status}) at state"
                    f" x = {np.array2string(x, precision=6, separator=', ')}",
                    step=k,
                    state=x.copy(),
                    status=str(sol.status),
                )
            if policy is InfeasiblePolicy.SHIFTED and plan is not None and plan_pos < len(plan):
                u = plan[plan_pos]
                plan_pos += 1
                values.append(np.nan)
                shifted.append(True)
            else:
                failure = {"step": k, "state": x.copy(), "status": sol.status}
                break
        l_k = cost.stage(x, u)
        x = system.step(x, u)
        inputs.append(np.asarray(u, dtype=float))
        stage.append(l_k)
        times.append(sol.solve_time)
        iters.append(sol.iterations)
        statuses.append(sol.status)
        infos.append(dict(getattr(sol, "info", {}) or {}))
        states.append(x)
        if l_k <= tol:
            converged = True
            break

    X = np.array(states)
    T = len(inputs)
    U = np.array(inputs).reshape(T, system.n_u)
    cons = controller.constraints
    bvals = cons.barrier_values(X)
    status = "ok" if converged else ("infeasible" if failure is not None else "max_steps")
    return ClosedLoopResult(
        states=X,
        inputs=U,
        stage_costs=np.array(stage, dtype=float),
        J=float(np.sum(stage)),
        statuses=tuple(statuses),
        shifted=np.array(shifted, dtype=bool),
        values=np.array(values, dtype=float),
        solve_times=np.array(times, dtype=float),
        iterations=np.array(iters, dtype=int),
        barrier_values=bvals,
        barrier_names=tuple(b.name for b in cons.barriers),
        min_barrier=float(bvals.min()) if bvals.size else None,
        max_state_violation=float(cons.state_violation(X).max()) if cons.state_polytopes else None,
        converged=converged,
        T=T,
        status=status,
        open_loop_value=v0,
        failure=failure,
        controller=controller.name,
        solver=getattr(controller, "solver", ""),
        N=getattr(controller, "N", None),
        M=getattr(controller, "M", None),
        tol=tol,
        step_info=tuple(infos),
    )
