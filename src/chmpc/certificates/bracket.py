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

The step ``V_inf(x0) <= J_inf`` needs every *applied* step to satisfy every enforced group.  A
step that applied a shifted input (``on_infeasible="shifted"``: ``u(1|k-1)`` of the previous
plan) was not computed at ``x(k)``, and its successor need not satisfy the groups (the CBF
condition at that step is not imposed at all), so a loop with a shifted step gets no bracket;
nor does a loop that violates an enforced group beyond :data:`GROUP_TOL` (relative).

``J`` stops where a stage cost falls below the loop's tolerance, so ``J / V_N^full(x0)`` can
fall below 1 by a little (the tail of ``J`` and solver tolerance: up to about ``1e-9``).  The
ratio is then shown as 1 (``clipped`` says so), since ``J_inf >= V_inf(x0) >= V_N^full(x0)``.
A deficit beyond ``1e-8 V_N^full(x0) + T tol`` is no round-off: ``V_N^full(x0)`` is then not the
optimum (on the NLP path IPOPT found a local one, e.g. on the obstacle example), and the bracket
is not claimed.  On the NLP path every bracket assumes that IPOPT's optimum is global.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from chmpc._validation import finite_or_none
from chmpc.certificates.nominal import not_nominal_reason
from chmpc.certificates.value_functions import ValueFunctionEvaluator
from chmpc.simulation.features import realised_violation

__all__ = ["GROUP_TOL", "OptimalityBracket", "optimality_bracket", "fully_constrained"]

#: A closed loop satisfies a group when its largest violation is at most this times
#: ``max(1, |x|_inf over the loop)``: the solution check's tolerance (``chmpc.linear.check``).
GROUP_TOL = 1e-6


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
    clipped : float or None
        The computed ``J / V_N^full(x0)`` where it fell below 1 and ``ratio`` shows 1.
    """

    V_full: float | None
    J: float | None
    ratio: float | None
    applies: bool
    reason: str
    N: int
    groups: tuple[str, ...]
    solves: int = 1
    clipped: float | None = None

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
            "clipped_from": finite_or_none(self.clipped),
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
    cache = ev.kept()
    kept = None if cache is None else cache.get("fully constrained")
    if kept is None:  # the problem, its groups' names and its controller, built once
        full = fully_constrained(prob)
        kept = (full, tuple(g.name for g in full.constraints.state_groups), None)
    full, groups, ctrl = kept
    J = closed_loop.J if closed_loop.T else None
    if (why := not_nominal_reason(closed_loop)) is not None:
        return OptimalityBracket(None, J, None, False, why, prob.N, groups, solves=0)
    if ctrl is None:
        ctrl = ValueFunctionEvaluator(full, ev.solver or None, ev.solver_options).controller
        if cache is not None:
            cache["fully constrained"] = (full, groups, ctrl)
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
            "infeasible": "the closed loop stopped where the problem is infeasible",
            "solver_failed": "the closed loop stopped on a failed solve",
            "diverged": "the closed loop diverged",
            "max_steps": "the closed loop did not converge within its step limit",
        }.get(closed_loop.status, f"the closed loop ended with status {closed_loop.status}")
        reason = f"{why}, so J is not its infinite-horizon cost (J_inf may be larger)"
        return OptimalityBracket(V, J, J / V, False, reason, prob.N, groups)
    if (why := _unenforced_reason(prob, closed_loop)) is not None:
        return OptimalityBracket(V, J, J / V, False, why, prob.N, groups)
    ratio = J / V
    if ratio < 1.0:
        tail = 1e-8 * V + closed_loop.tol * max(closed_loop.T, 1)
        if V - J <= tail:  # the truncated tail of J and solver tolerance
            return OptimalityBracket(V, J, 1.0, True, "", prob.N, groups, clipped=ratio)
        reason = (
            f"J = {J:.6g} is below V_N^full(x0) = {V:.6g} by more than the tail of J and solver"
            " tolerance, so V_N^full(x0) is not the optimum it stands for"
            + (" (a nonconvex NLP: IPOPT found a local optimum)" if not hasattr(ctrl, "qp") else "")
        )
        return OptimalityBracket(V, J, ratio, False, reason, prob.N, groups)
    return OptimalityBracket(V, J, ratio, True, "", prob.N, groups)


def _unenforced_reason(prob, closed_loop) -> str | None:
    """Why the loop is not a feasible sequence of ``V_inf`` (a shifted step, a violated group)."""
    shifted = np.asarray(closed_loop.shifted, dtype=bool)
    if shifted.any():
        shifted = np.flatnonzero(shifted)
        steps = ", ".join(str(int(k)) for k in shifted[:5]) + (", ..." if shifted.size > 5 else "")
        return (
            f"step(s) {steps} applied a shifted input (not computed at that state), so the loop"
            " need not satisfy the enforced groups there and V_inf(x0) <= J is not shown"
        )
    X, U, T = closed_loop.states, closed_loop.inputs, closed_loop.T
    scale = max(1.0, float(np.abs(X[: T + 1]).max(initial=0.0)))
    for g, h in zip(prob.constraints.state_groups, prob.horizons, strict=True):
        if h < 1:
            continue
        v = realised_violation(g, prob, X, U, T, closed_loop.outputs)
        if v is not None and v > GROUP_TOL * scale:
            return (
                f"the closed loop violates the enforced group '{g.name}' by {v:.3g}, so it is"
                " not a feasible sequence of V_inf and V_inf(x0) <= J is not shown"
            )
    return None
