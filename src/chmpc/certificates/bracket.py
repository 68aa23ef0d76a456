"""A bracket on the infinite-horizon optimum: ``V_N^full(x0) <= V_inf(x0) <= J_inf``.

``V_inf(x0)`` is the optimal infinite-horizon cost under the constraints the MPC enforces: the
input constraints at every step and every state group with ``M_g >= 1`` (its polytope, or its
CBF condition) at every step.  ``V_N^full(x0)`` is the optimal cost of the ``N``-step problem
with those groups on all ``N`` steps and *without* a terminal weight.  Truncating any feasible
infinite input sequence after ``N`` steps gives a feasible ``N``-step one whose cost is no larger
(``l >= 0``), so ``V_N^full(x0) <= V_inf(x0)``: always, with no assumption.

The closed loop satisfies every enforced group at every applied step (each solve imposes it on
``x(1|k) = x(k+1)``), so while it stays feasible it is a feasible infinite sequence and
``V_inf(x0) <= J_inf``.  Hence, for a loop that converged (status ``"ok"``: ``J`` is ``J_inf``
but for a tail whose stage costs are below the loop's tolerance), ``J / V_N^full(x0)`` is a
certified upper bound on the closed loop's suboptimality ``J_inf / V_inf(x0)``.  A loop that
stopped on a failed solve, diverged or hit its step limit gets no bracket (its ``J`` is a
truncated sum; ``J_inf`` may be larger, or infinite): ``applies`` is false, ``reason`` says why.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from chmpc._validation import finite_or_none
from chmpc.certificates.nominal import not_nominal_reason
from chmpc.certificates.value_functions import ValueFunctionEvaluator, kept_controllers

__all__ = ["OptimalityBracket", "optimality_bracket", "fully_constrained"]


@dataclass(frozen=True)
class OptimalityBracket:
    """``V_N^full(x0) <= V_inf(x0)`` and the suboptimality bound ``J / V_N^full(x0)``.

    Attributes
    ----------
    V_full : float or None
        ``V_N^full(x0)`` (``None`` when that problem is infeasible at ``x0``).
    J : float or None
        The closed loop's cost.
    ratio : float or None
        ``J / V_N^full(x0)``: an upper bound on ``J / V_inf(x0)``.
    applies : bool
    reason : str
        Why no ratio is given (empty when it is).
    N : int
        The horizon of ``V_N^full``.
    groups : tuple of str
        The state groups of ``V_inf`` (those with ``M_g >= 1``).
    solves : int
    """

    V_full: float | None
    J: float | None
    ratio: float | None
    applies: bool
    reason: str
    N: int
    groups: tuple[str, ...]
    solves: int = 1

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return {
            "V_N_full": finite_or_none(self.V_full),
            "J": finite_or_none(self.J),
            "ratio_J_over_V_N_full": finite_or_none(self.ratio),
            "applies": self.applies,
            "reason": self.reason,
            "N": self.N,
            "groups": list(self.groups),
        }


def fully_constrained(problem):
    """The problem with every group of ``M_g >= 1`` on all ``N`` steps and no terminal weight.

    Groups with ``M_g = 0`` are dropped (the MPC never enforces them), and so are terminal
    polytopes (the closed loop is not held to them; truncating an infinite sequence does not
    end in them).  The reference and its target stay.  Works for linear and nonlinear
    problems (dataclasses with the fields ``cost``, ``constraints``, ``N`` and ``M``).
    """
    c, N = problem.constraints, problem.N
    ph, bh, oh = c.split(problem.horizons)
    polys = tuple(
        replace(g, horizon=N) for g, h in zip(c.state_polytopes, ph, strict=True) if h >= 1
    )
    bars = tuple(replace(g, horizon=N) for g, h in zip(c.barriers, bh, strict=True) if h >= 1)
    outputs = getattr(problem, "outputs", None)
    top = N - 1 if outputs is not None and outputs.has_feedthrough else N  # y(N) needs u(N)
    outs = tuple(
        replace(g, horizon=top) for g, h in zip(c.output_polytopes, oh, strict=True) if h >= 1
    )
    cons = replace(
        c, state_polytopes=polys, barriers=bars, output_polytopes=outs, terminal_polytopes=()
    )
    cost = problem.cost
    if hasattr(cost, "without_terminal"):
        cost = cost.without_terminal()
    elif getattr(cost, "terminal_function", None) is not None:
        cost = replace(cost, terminal_function=None)
    return replace(problem, cost=cost, constraints=cons, N=N, M=N)


def optimality_bracket(ev: ValueFunctionEvaluator, closed_loop) -> OptimalityBracket:
    """``V_N^full(x0)`` and ``J / V_N^full(x0)`` for a closed loop of ``ev``'s controller.

    Parameters
    ----------
    ev : ValueFunctionEvaluator
    closed_loop : ClosedLoopResult
        A loop that is not nominal (another plant, a disturbance, measurement noise) gets
        no bracket: ``applies`` is False and ``reason`` says why (no solve is spent).

    Returns
    -------
    OptimalityBracket
    """
    prob = ev.problem
    cache = kept_controllers(ev.controller)
    kept = None if cache is None else cache.get("fully constrained")
    if kept is None:  # the problem and its controller, built once per kept controller
        full = fully_constrained(prob)
        kept = (full, None)
    full, ctrl = kept
    groups = tuple(g.name for g in full.constraints.state_groups)
    J = closed_loop.J if closed_loop.T else None
    if (why := not_nominal_reason(closed_loop)) is not None:
        return OptimalityBracket(None, J, None, False, why, prob.N, groups, solves=0)
    if ctrl is None:
        ctrl = ValueFunctionEvaluator(full, ev.solver or None, ev.solver_options).controller
        if cache is not None:
            cache["fully constrained"] = (full, ctrl)
    elif hasattr(ctrl, "reset"):
        ctrl.reset()
    if getattr(prob, "has_rates", False):  # V_inf from (x(0), u(-1)): the loop's first u_prev
        sol = ctrl.solve(closed_loop.states[0], u_prev=ev.controller.u_prev0)
    else:
        sol = ctrl.solve(closed_loop.states[0])
    if not sol.ok:
        return OptimalityBracket(
            None,
            J,
            None,
            False,
            f"the fully constrained {prob.N}-step problem is not solved at x0 ({sol.status})",
            prob.N,
            groups,
        )
    V = float(sol.value)
    if J is None:
        return OptimalityBracket(V, None, None, False, "no applied step", prob.N, groups)
    if V <= 0:
        return OptimalityBracket(
            V, J, None, False, "V_N^full(x0) = 0 (x0 at the optimum)", prob.N, groups
        )
    if closed_loop.status != "ok":
        why = {
            "infeasible": "the closed loop stopped on a failed solve",
            "diverged": "the closed loop diverged",
            "max_steps": "the closed loop did not converge within its step limit",
        }.get(closed_loop.status, f"the closed loop ended with status {closed_loop.status}")
        reason = f"{why}, so J is not its infinite-horizon cost (J_inf may be larger)"
        return OptimalityBracket(V, J, J / V, False, reason, prob.N, groups)
    return OptimalityBracket(V, J, J / V, True, "", prob.N, groups)
