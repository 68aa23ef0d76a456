"""The constraint-horizon MPC against its alternatives: the comparison table and the gamma sweep."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chmpc._validation import Summary, short_number
from chmpc.baselines.cbf_filter import CBFQPFilter
from chmpc.baselines.clf_cbf import CLFCBFQP
from chmpc.baselines.mpc_variants import CBF_FORMS, DistanceConstraintMPC, with_cbf_form, with_gamma
from chmpc.baselines.summary import comparison_table
from chmpc.errors import ConfigurationError
from chmpc.linear.controller import ConstraintHorizonMPC
from chmpc.model.problem import MPCProblem
from chmpc.scenarios.toml_scenario import Scenario
from chmpc.simulation.closed_loop import simulate
from chmpc.simulation.result import ClosedLoopResult

__all__ = ["DEFAULT_GAMMAS", "Comparison", "compare", "comparison_size", "gamma_sweep"]

DEFAULT_GAMMAS = tuple(round(0.1 * k, 1) for k in range(1, 11))
_TIME_KEYS = ("solve_time_median_s", "solve_time_p90_s")


def _untimed(row: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in row.items() if k not in _TIME_KEYS}


@dataclass
class Comparison:
    """Closed loops of several controllers from one start.

    Attributes
    ----------
    scenario : str
    N : int
    Ms : tuple of int
    rows : list of dict
        One per controller: ``name``, ``status``, ``closed_loop_cost``, ``min_barrier``,
        ``steps``, ``converged``, ``infeasible_steps``, ``relaxed_steps``, ``shifted_steps``,
        ``max_abs_input``, ``solve_time_median_s``, ``solve_time_p90_s``, ``failure_step``.
    results : list of ClosedLoopResult
    gamma_sweep : dict or None
    """

    scenario: str
    N: int
    Ms: tuple[int, ...]
    rows: list[dict[str, Any]]
    results: list[ClosedLoopResult] = field(repr=False, default_factory=list)
    gamma_sweep: dict[str, Any] | None = None

    def __repr__(self) -> str:
        """One line: the scenario, the horizons and the lowest-cost controller."""
        best = self.lowest_cost()
        low = (
            "None"
            if best is None
            else f"{best['name']!r} (J={short_number(best['closed_loop_cost'])})"
        )
        gs = "" if self.gamma_sweep is None else ", gamma_sweep=True"
        return (
            f"Comparison(scenario={self.scenario!r}, N={self.N}, Ms={list(self.Ms)},"
            f" controllers={len(self.rows)}, lowest_cost={low}{gs})"
        )

    def summary(self) -> Summary:
        """The table ``chmpc compare`` prints (:func:`chmpc.baselines.summary.comparison_table`)."""
        return Summary(comparison_table(self))

    def plot(self, kind: str = "trajectories", scenario: Any = None) -> Any:
        """The closed loops per family (``"trajectories"``) or the gamma sweep (``"gamma"``).

        As ``chmpc compare`` draws them: :func:`chmpc.reports.plotting.plot_comparison`.
        Returns the Matplotlib Figure.
        """
        from chmpc.reports.plotting import plot_comparison

        return plot_comparison(self, kind, scenario)

    def to_pandas(self, table: str = "controllers") -> Any:
        """One row per controller (``"controllers"``) or per gamma and controller (``"gamma"``).

        See :func:`chmpc.reports.frames.comparison_frame` (needs pandas).
        """
        from chmpc.reports.frames import comparison_frame

        return comparison_frame(self, table)

    to_dataframe = to_pandas

    def to_dict(self, include_times: bool = True) -> dict[str, Any]:
        """JSON-ready: ``scenario``, ``N``, ``M``, ``controllers`` (the rows), ``gamma_sweep``.

        ``include_times=False`` drops the solve times (for deterministic files).
        """
        return {
            "scenario": self.scenario,
            "N": self.N,
            "M": list(self.Ms),
            "controllers": self.rows if include_times else [_untimed(r) for r in self.rows],
            "gamma_sweep": self.gamma_sweep,
        }

    def times(self) -> dict[str, dict[str, float | None]]:
        """Median and p90 solve time (seconds) of each controller."""
        return {
            r["name"]: {"median_s": r["solve_time_median_s"], "p90_s": r["solve_time_p90_s"]}
            for r in self.rows
        }

    def lowest_cost(self) -> dict[str, Any] | None:
        """The row with the lowest cost among the safe closed loops that converged."""
        ok = [
            r
            for r in self.rows
            if r["status"] == "ok" and (r["min_barrier"] is None or r["min_barrier"] >= -1e-7)
        ]
        return min(ok, key=lambda r: r["closed_loop_cost"]) if ok else None


def _row(name: str, res: ClosedLoopResult) -> dict[str, Any]:
    relaxed = sum(1 for i in res.step_info if i.get("relaxed"))
    infeasible = (1 if res.failure is not None else 0) + int(res.shifted.sum())
    finite = lambda v: None if v is None or not np.isfinite(v) else float(v)  # noqa: E731
    return {
        "name": name,
        "status": res.status,
        "closed_loop_cost": res.J if res.T else None,  # no step: nothing was measured
        "min_barrier": res.min_barrier,
        "safe": res.min_barrier is None or res.min_barrier >= -1e-7,
        "steps": res.T,
        "converged": res.converged,
        "infeasible_steps": infeasible,
        "relaxed_steps": relaxed,
        "shifted_steps": int(res.shifted.sum()),
        "max_abs_input": float(np.abs(res.inputs).max()) if res.T else None,
        "solve_time_median_s": finite(res.solve_time_median),
        "solve_time_p90_s": finite(res.solve_time_p90),
        "failure_step": None if res.failure is None else res.failure["step"],
    }


def comparison_size(
    N: int, Ms: Sequence[int], clf_rates: Sequence[float] = (0.1, 0.5), forms: Sequence[str] = ()
) -> int:
    """The number of closed loops (controllers) that :func:`compare` runs for these arguments.

    One CBF-QP filter, a hard and a relaxed CLF-CBF program per rate, one MPC-CBF per ``M``
    (and the full horizon ``M = N`` if it is not among them), one MPC-DC per distinct ``M``
    and ``N``, and one MPC per CBF form and ``M``.  For progress bars that know their total
    before the loops run.
    """
    Ms = tuple(int(m) for m in Ms)
    base = 1 + 2 * len(clf_rates) + len(Ms) + (N not in Ms) + len(set(Ms) | {N})
    return base + len(tuple(forms)) * len(Ms)


def _form_controllers(scenario, prob, N: int, Ms, forms, penalty: float) -> list:
    """The MPC with the scenario's CBFs in each of ``forms`` (``docs/cbf_forms.md``), per ``M``."""
    out = []
    for form in forms:
        if form not in CBF_FORMS:
            raise ConfigurationError(f"forms: expected 'relaxed' or 'higher_order', got {form!r}")
        cons = with_cbf_form(prob.constraints, form, penalty)
        base = MPCProblem(prob.system, prob.cost, cons, N, min(prob.M, N))
        solver = scenario.solver
        if form == "relaxed" and solver == "osqp":  # the lifted omegas: condensed QP only
            solver = None
        for m in Ms:
            label = "relaxed" if form == "relaxed" else "higher-order"
            ctrl = ConstraintHorizonMPC.from_problem(
                base.with_horizons(N, m), solver, scenario.solver_options if solver else None
            )
            out.append((f"MPC-CBF {label} N={N} M={m}", ctrl))
    return out


def compare(
    scenario: Scenario,
    N: int | None = None,
    Ms: Sequence[int] | None = None,
    clf_rates: Sequence[float] = (0.1, 0.5),
    max_steps: int | None = None,
    x0=None,
    progress=None,
    forms: Sequence[str] = (),
    penalty: float = 1.0,
) -> Comparison:
    """Run every controller from the scenario's start and tabulate the closed loops.

    Controllers: the one-step CBF-QP filter (LQR nominal), the hard and the relaxed CLF-CBF
    programs for each CLF rate, the constraint-horizon MPC for each ``M``, the full-horizon
    MPC-CBF (``M = N``) and MPC-DC at each ``M`` and at ``M = N``; with ``forms`` also the MPC
    with the scenario's plain CBFs in each CBF form (``"relaxed"`` with ``penalty``,
    ``"higher_order"`` with ``gammas = (gamma, gamma)``) for each ``M``.  The one-step
    baselines impose a higher-order CBF's condition on ``psi_{r-1}`` and a relaxed CBF's fixed
    rate (they have no omega).

    Parameters
    ----------
    scenario : Scenario
    N : int, optional
        Prediction horizon (default: the scenario's).
    Ms : sequence of int, optional
        Constraint horizons (default: the scenario's ``M``).
    clf_rates : sequence of float
        CLF decrease rates ``lam`` of the CLF-CBF programs.
    max_steps : int, optional
        Step limit (default: the scenario's).
    x0 : array_like, optional
        Start (default: the scenario's).
    progress : callable, optional
        Called once per finished closed loop.

    Returns
    -------
    Comparison
    """
    prob, N, Ms, start, steps = _check_compare(scenario, N, Ms, x0, max_steps)
    ctrls = _baseline_controllers(scenario, prob, N, Ms, clf_rates)
    ctrls += _form_controllers(scenario, prob, N, Ms, forms, penalty)
    rows, results = [], []
    for name, c in ctrls:
        res = simulate(c, start, max_steps=steps, tol=scenario.tol, on_infeasible="stop")
        rows.append(_row(name, res))
        results.append(res)
        if progress is not None:
            progress()
    return Comparison(scenario.name, N, Ms, rows, results)


def _check_compare(scenario: Scenario, N, Ms, x0, max_steps):
    """The problem, ``N``, the ``M`` values, the start and the step limit, checked."""
    prob = scenario.problem
    if not isinstance(prob, MPCProblem):
        raise ConfigurationError(
            f"scenario: compare needs a linear problem; '{scenario.name}' is {type(prob).__name__}"
        )
    beyond = [f for f in prob.features if not f.startswith("terminal weight")]
    if beyond:
        raise ConfigurationError(
            f"scenario: compare runs the paper's baselines (the CBF-QP filter and the CLF-CBF"
            f" programs regulate to the origin with hard constraints); '{scenario.name}' uses"
            f" {', '.join(beyond)}, which they do not have"
        )
    N = prob.N if N is None else int(N)
    Ms = (min(prob.M, N),) if not Ms else tuple(int(m) for m in Ms)
    for m in Ms:
        if not 0 <= m <= N:
            raise ConfigurationError(
                f"M: each constraint horizon must satisfy 0 <= M <= N = {N}, got {m}"
            )
    start = scenario.x0 if x0 is None else x0
    if start is None:
        raise ConfigurationError(f"x0: scenario '{scenario.name}' gives no initial state")
    steps = scenario.max_steps if max_steps is None else max_steps
    return prob, N, Ms, start, steps


def _baseline_controllers(scenario: Scenario, prob, N: int, Ms, clf_rates) -> list:
    """The controllers of the table, ``(name, controller)``, in its order.

    The one-step baselines, the MPC-CBF at each ``M`` and at ``M = N``, and MPC-DC at each
    ``M`` and at ``M = N``.
    """
    sysm, cost, cons = prob.system, prob.cost, prob.constraints
    ctrls: list[tuple[str, Any]] = [("CBF-QP filter (LQR nominal)", CBFQPFilter(sysm, cost, cons))]
    for lam in clf_rates:
        ctrls.append((f"CLF-CBF QP hard, lam={lam:g}", CLFCBFQP(sysm, cost, cons, lam=lam)))
        ctrls.append(
            (f"CLF-CBF QP relaxed, lam={lam:g}", CLFCBFQP(sysm, cost, cons, lam=lam, relaxed=True))
        )
    for m in Ms:
        ctrls.append(
            (
                f"MPC-CBF N={N} M={m}",
                ConstraintHorizonMPC.from_problem(
                    prob.with_horizons(N, m), scenario.solver, scenario.solver_options
                ),
            )
        )
    if N not in Ms:
        ctrls.append(
            (
                f"MPC-CBF full N={N} M={N}",
                ConstraintHorizonMPC.from_problem(
                    prob.with_horizons(N, N), scenario.solver, scenario.solver_options
                ),
            )
        )
    for m in sorted(set(Ms) | {N}):
        ctrls.append(
            (
                f"MPC-DC N={N} M={m}",
                DistanceConstraintMPC(
                    sysm,
                    cost,
                    cons,
                    N=N,
                    M=m,
                    solver=scenario.solver,
                    solver_options=scenario.solver_options,
                ),
            )
        )
    return ctrls


def gamma_sweep(
    scenario: Scenario,
    N: int | None = None,
    M: int | None = None,
    gammas: Sequence[float] = DEFAULT_GAMMAS,
    max_steps: int | None = None,
    progress=None,
    x0=None,
) -> dict[str, Any]:
    """Closed-loop cost and safety margin of the CBF-QP filter and the MPC against gamma.

    Every CBF of the scenario gets the same ``gamma``.

    Returns
    -------
    dict
        ``gamma`` (list) and, per controller name, lists ``J``, ``min_barrier``, ``status``,
        ``steps``.
    """
    start = scenario.x0 if x0 is None else x0
    if start is None:
        raise ConfigurationError(f"x0: scenario '{scenario.name}' gives no initial state")
    prob = scenario.problem
    N = prob.N if N is None else int(N)
    M = min(prob.M, N) if M is None else int(M)
    steps = scenario.max_steps if max_steps is None else max_steps
    out: dict[str, Any] = {"gamma": [float(g) for g in gammas], "N": N, "M": M, "controllers": {}}
    for g in gammas:
        cons = with_gamma(prob.constraints, g)
        pairs = [
            ("CBF-QP filter", CBFQPFilter(prob.system, prob.cost, cons)),
            (
                f"MPC-CBF N={N} M={M}",
                ConstraintHorizonMPC(
                    prob.system,
                    prob.cost,
                    cons,
                    N=N,
                    M=M,
                    solver=scenario.solver,
                    solver_options=scenario.solver_options,
                ),
            ),
        ]
        for name, c in pairs:
            res = simulate(c, start, max_steps=steps, tol=scenario.tol, on_infeasible="stop")
            d = out["controllers"].setdefault(
                name, {"J": [], "min_barrier": [], "status": [], "steps": []}
            )
            d["J"].append(res.J)
            d["min_barrier"].append(res.min_barrier)
            d["status"].append(res.status)
            d["steps"].append(res.T)
            if progress is not None:
                progress()
    return out
