"""The checks that a closed loop is one the certificates of a controller can speak about."""

from __future__ import annotations

import math

from chmpc.certificates.value_functions import ValueFunctionEvaluator
from chmpc.errors import ConfigurationError
from chmpc.model.problem import MPCProblem
from chmpc.simulation.result import ClosedLoopResult

__all__ = ["OWN_LOOP_RTOL", "check_loop", "check_own_loop"]


def check_loop(controller, closed_loop) -> None:
    """Raise unless ``controller`` can be analysed and ``closed_loop`` has its ``N`` and ``M``."""
    if not hasattr(controller, "tail_controller"):
        raise ConfigurationError(
            f"controller: expected an MPC controller with tail_controller(n) (e.g."
            f" ConstraintHorizonMPC), got {type(controller).__name__}"
        )
    if not isinstance(closed_loop, ClosedLoopResult):
        raise ConfigurationError(
            f"closed_loop: expected ClosedLoopResult, got {type(closed_loop).__name__}"
        )
    if closed_loop.N is not None and (closed_loop.N, closed_loop.M) != (controller.N, controller.M):
        raise ConfigurationError(
            f"closed_loop: was run with N={closed_loop.N}, M={closed_loop.M}, the controller"
            f" has N={controller.N}, M={controller.M}"
        )


#: Relative tolerance of :func:`check_own_loop` (solver tolerances are far below it).
OWN_LOOP_RTOL = 1e-5


def check_own_loop(ev: ValueFunctionEvaluator, closed_loop) -> int:
    """Raise unless ``closed_loop`` is a loop of ``ev``'s controller; return the solves spent.

    The certificates combine the loop's own values and stage costs with the controller's
    tail value functions, so both must be of one problem.  For a linear, time-invariant
    problem (a convex QP: ``V_N`` is unique) ``V_N(x(0))`` is solved again and compared with the
    loop's ``open_loop_value``; a loop of another problem with the same ``N`` and ``M`` (other
    weights, constraints or model) is an error that says so.  NMPC loops are not checked (a
    local optimum from another warm start may differ).
    """
    prob = ev.problem
    V0 = closed_loop.open_loop_value
    if not isinstance(prob, MPCProblem) or prob.time_varying or V0 is None or not closed_loop.T:
        return 0
    kw = {"u_prev": ev.controller.u_prev0} if prob.has_rates else {}
    sol = ev.tail(prob.N).solve(closed_loop.states[0], **kw)
    mine = float(sol.value) if sol.ok else math.inf
    if not abs(mine - V0) <= OWN_LOOP_RTOL * (1.0 + abs(V0)):
        raise ConfigurationError(
            f"closed_loop: its V_N(x(0)) = {V0:.10g}, but this controller gives {mine:.10g} at"
            " the same x(0): the loop was not run by this controller (pass the controller that"
            " produced it)"
        )
    return 1
