"""Receding-horizon closed loop ``x(k+1) = f(x(k), mu_N(x(k)))`` (paper, eqs. 10-11)."""

from __future__ import annotations

import enum

import numpy as np

from chmpc._validation import as_int, as_scalar
from chmpc.control.protocol import Controller
from chmpc.errors import ConfigurationError, InfeasibleError
from chmpc.simulation.result import ClosedLoopResult

__all__ = ["DEFAULT_TOL", "InfeasiblePolicy", "simulate"]

DEFAULT_TOL = 1e-9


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
        E.g. a :class:`~chmpc.linear.controller.ConstraintHorizonMPC`.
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
