"""The generic stepper: a closed loop through any controller's ``solve`` (one Solution a step).

Controllers without a lean path of their own (the nonlinear MPC, the baselines, the sparse
OSQP backend, user classes) are driven through this stepper; its records are those of the
:class:`~chmpc.control.stepper.Stepper` contract.
"""

from __future__ import annotations

import numpy as np

from chmpc.control.protocol import Controller
from chmpc.control.status import STATUS_OF_CODE, SolveStatus
from chmpc.control.stepper import DIVERGED, LoopSteps, StepRecords, divergence_bound

__all__ = ["SolutionStepper"]

_CODE = {s: i for i, s in enumerate(STATUS_OF_CODE)}


class SolutionStepper:
    """Steps a closed loop with ``controller.solve(x)`` and the controller's nominal system.

    Parameters
    ----------
    controller : Controller
        Anything with ``system`` (``step``, ``n_u``), ``cost`` (``stage``) and ``solve``.
    """

    def __init__(self, controller: Controller):
        self.controller = controller

    def start(self, x0: np.ndarray, capacity: int, keep_plan: bool) -> LoopSteps:
        """Start a loop at ``x0`` (see :class:`~chmpc.control.stepper.Stepper`).

        An MPC controller with input rates or a reference trajectory is solved with
        ``u_prev`` (the previously applied input, ``controller.u_prev0`` at step 0) and the
        step ``k``; the stage cost is the controller's own (``controller.stage_cost``).
        """
        ctrl = self.controller
        system, cost = ctrl.system, ctrl.cost
        solve_at, stage_of = _solve_and_stage(ctrl, cost)
        bound = divergence_bound(x0)
        cur = {"x": np.array(x0, dtype=float), "u": None, "plan": None, "pos": 0}
        cur["u_prev"] = np.array(getattr(ctrl, "u_prev0", np.zeros(system.n_u)), dtype=float)
        states, inputs, stage, values = [], [], [], []
        times, iters, statuses, infos = [], [], [], []

        def solve(k: int) -> int:
            x = cur["x"]
            if not float(np.abs(x).max(initial=0.0)) <= bound:
                return DIVERGED
            sol = solve_at(x, cur["u_prev"], k)
            times.append(sol.solve_time)
            iters.append(sol.iterations)
            statuses.append(sol.status)
            infos.append(dict(getattr(sol, "info", {}) or {}))
            if sol.ok:
                cur["u"] = sol.u
                cur["plan"], cur["pos"] = sol.inputs, 1
                values.append(sol.value)
                return 0
            values.append(np.nan)
            status = sol.status if isinstance(sol.status, SolveStatus) else None
            return _CODE.get(status, 3) or 3

        def shift(k: int) -> bool:
            plan, pos = cur["plan"], cur["pos"]
            if plan is None or pos >= len(plan):
                return False
            cur["u"], cur["pos"] = plan[pos], pos + 1
            return True

        def advance(k: int) -> float:
            x, u = cur["x"], cur["u"]
            lk = stage_of(x, u, cur["u_prev"], k)
            cur["u_prev"] = np.asarray(u, dtype=float)
            states.append(x)
            inputs.append(np.asarray(u, dtype=float))
            stage.append(lk)
            cur["x"] = system.step(x, u)
            return lk

        def finish(T: int) -> StepRecords:
            X = np.array(states[:T] + [cur["x"]], dtype=float).reshape(T + 1, system.n_x)
            V = np.array(values[:T], dtype=float)
            return StepRecords(
                X,
                np.array(inputs[:T], dtype=float).reshape(T, system.n_u),
                np.array(stage[:T], dtype=float),
                V,
                np.array(times[:T], dtype=float),
                np.array(iters[:T], dtype=int),
                tuple(statuses[:T]),
                tuple(infos[:T]),
                float(V[0]) if T and np.isfinite(V[0]) else None,
            )

        def applied() -> np.ndarray:
            return cur["u"]

        def move(k: int, y: np.ndarray, lk: float) -> None:
            states.append(cur["x"])
            inputs.append(np.asarray(cur["u"], dtype=float))
            stage.append(lk)
            cur["u_prev"] = np.asarray(cur["u"], dtype=float)  # the input actually applied
            cur["x"] = np.array(y, dtype=float)

        return LoopSteps(solve, shift, advance, lambda: np.array(cur["x"]), finish, applied, move)


def _solve_and_stage(ctrl, cost):
    """``solve(x, u_prev, k)`` and ``stage(x, u, u_prev, k)`` of a controller.

    MPC controllers with input rates or a reference trajectory (``has_parameters``) are solved
    at the loop's ``u_prev`` and ``k``; a controller with ``stage_cost`` (chmpc's MPC) gives
    its own stage cost, any other the cost's ``l(x, u)``.
    """
    solve = ctrl.solve
    if getattr(ctrl, "has_parameters", False):

        def solve_at(x, u_prev, k):
            return solve(x, u_prev=u_prev, k=k)

    else:

        def solve_at(x, u_prev, k):
            return solve(x)

    own = getattr(ctrl, "stage_cost", None)
    if callable(own):

        def stage(x, u, u_prev, k):
            return own(x, u, u_prev, k)

    else:

        def stage(x, u, u_prev, k):
            return cost.stage(x, u)

    return solve_at, stage
