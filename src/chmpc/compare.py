"""Safety-critical comparison of the constraint-horizon MPC with the usual alternatives.

:func:`compare` runs every controller of :mod:`chmpc.baselines` and the constraint-horizon
MPC from the same start through the same closed-loop simulator and tabulates closed-loop
cost, safety margin (smallest barrier value), steps, infeasible or relaxed steps, largest
input and solve times.  :func:`gamma_sweep` shows how the one-step filter and the
constraint-horizon MPC change with the CBF decay rate gamma.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .baselines import CLFCBFQP, CBFQPFilter, DistanceConstraintMPC, with_gamma
from .closed_loop import ClosedLoopResult, simulate
from .controller import ConstraintHorizonMPC
from .errors import ConfigurationError
from .problem import MPCProblem
from .scenario import Scenario

__all__ = ["compare", "gamma_sweep", "Comparison", "write_comparison", "DEFAULT_GAMMAS"]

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
        "closed_loop_cost": res.J,
        "min_barrier": res.min_barrier,
        "safe": res.min_barrier is None or res.min_barrier >= -1e-7,
        "steps": res.T,
        "converged": res.converged,
        "infeasible_steps": infeasible,
        "relaxed_steps": relaxed,
        "shifted_steps": int(res.shifted.sum()),
        "max_abs_input": float(np.abs(res.inputs).max()) if res.T else 0.0,
        "solve_time_median_s": finite(res.solve_time_median),
        "solve_time_p90_s": finite(res.solve_time_p90),
        "failure_step": None if res.failure is None else res.failure["step"],
    }


def compare(
    scenario: Scenario,
    N: int | None = None,
    Ms: Sequence[int] | None = None,
    clf_rates: Sequence[float] = (0.1, 0.5),
    max_steps: int | None = None,
    x0=None,
    progress=None,
) -> Comparison:
    """Run every controller from the scenario's start and tabulate the closed loops.

    Controllers: the one-step CBF-QP filter (LQR nominal), the hard and the relaxed CLF-CBF
    programs for each CLF rate, the constraint-horizon MPC for each ``M``, the full-horizon
    MPC-CBF (``M = N``) and MPC-DC at each ``M`` and at ``M = N``.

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
    prob = scenario.problem
    if not isinstance(prob, MPCProblem):
        raise ConfigurationError(
            f"scenario: compare needs a linear problem; '{scenario.name}' is {type(prob).__name__}"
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
    rows, results = [], []
    for name, c in ctrls:
        res = simulate(c, start, max_steps=steps, tol=scenario.tol, on_infeasible="stop")
        rows.append(_row(name, res))
        results.append(res)
        if progress is not None:
            progress()
    return Comparison(scenario.name, N, Ms, rows, results)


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


def _md_table(rows: list[dict[str, Any]], include_times: bool = True) -> list[str]:
    def f(v, spec=".4f"):
        return "–" if v is None else format(v, spec)

    if not include_times:
        L = _md_table(rows, True)
        return ["|".join(line.split("|")[:-3]) + "|" for line in L]

    L = [
        "| controller | status | J | min barrier (margin) | steps | infeasible / relaxed steps | max abs(u) | median solve | p90 solve |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        st = r["status"] + (
            f" at step {r['failure_step']}" if r["failure_step"] is not None else ""
        )
        L.append(
            f"| {r['name']} | {st} | {f(r['closed_loop_cost'])} | {f(r['min_barrier'], '.4g')} | {r['steps']} |"
            f" {r['infeasible_steps']} / {r['relaxed_steps']} | {f(r['max_abs_input'], '.3f')} |"
            f" {f(None if r['solve_time_median_s'] is None else r['solve_time_median_s'] * 1e6, '.1f')} us |"
            f" {f(None if r['solve_time_p90_s'] is None else r['solve_time_p90_s'] * 1e6, '.1f')} us |"
        )
    return L


def comparison_markdown(
    cmp: Comparison, figure_names: dict[str, str], heading: str = "#", include_times: bool = True
) -> list[str]:
    """Markdown lines of a comparison (used by ``compare.md`` and the reproduction report)."""
    L = [
        f"{heading} Comparison on `{cmp.scenario}` (N = {cmp.N}, M in {list(cmp.Ms)})",
        "",
        "Every controller starts from the scenario's x(0) and runs in the same closed-loop simulator; a failed"
        " solve stops the loop (policy `stop`). The margin is the smallest barrier value over the closed loop"
        " (>= 0 means safe). Solve times are wall times of one controller call (the one-step programs that"
        " use Clarabel set up a new solver at each call).",
        "",
    ]
    L += _md_table(cmp.rows, include_times)
    if not include_times:
        L += [
            "",
            "(Solve times are left out of this table so that the file is reproducible; see `timings.json`.)",
        ]
    best = cmp.lowest_cost()
    unsafe = [r["name"] for r in cmp.rows if not r["safe"]]
    L.append("")
    if best is not None:
        L.append(
            f"Lowest closed-loop cost among the safe, converged loops: **{best['name']}** (J = {best['closed_loop_cost']:.4f})."
        )
    L.append(
        "Safety: "
        + (
            "every controller kept every barrier >= 0."
            if not unsafe
            else "barrier violated by " + ", ".join(unsafe) + "."
        )
    )
    infeas = [r["name"] for r in cmp.rows if r["infeasible_steps"]]
    if infeas:
        L.append(
            "Infeasible (stopped): "
            + ", ".join(infeas)
            + " — for the hard CLF-CBF program this is the"
            " CLF/CBF incompatibility; the relaxed form resolves it with slack (relaxed steps)."
        )
    if "trajectories" in figure_names:
        L += ["", f"![trajectories]({figure_names['trajectories']})"]
    gs = cmp.gamma_sweep
    if gs is not None:
        L += [
            "",
            f"{heading}# Gamma sweep (N = {gs['N']}, M = {gs['M']})",
            "",
            "| gamma | "
            + " | ".join(f"{n}: J" for n in gs["controllers"])
            + " | "
            + " | ".join(f"{n}: margin" for n in gs["controllers"])
            + " |",
            "|---|" + "---|" * (2 * len(gs["controllers"])),
        ]
        for i, g in enumerate(gs["gamma"]):
            Js = [d["J"][i] if d["status"][i] == "ok" else None for d in gs["controllers"].values()]
            ms = [d["min_barrier"][i] for d in gs["controllers"].values()]
            L.append(
                f"| {g:g} | "
                + " | ".join("–" if v is None else f"{v:.4f}" for v in Js)
                + " | "
                + " | ".join("–" if v is None else f"{v:.4g}" for v in ms)
                + " |"
            )
        if "gamma" in figure_names:
            L += ["", f"![gamma sweep]({figure_names['gamma']})"]
    return L


def write_comparison(
    cmp: Comparison,
    scenario: Scenario,
    out: Path,
    stem: str = "compare",
    include_times: bool = True,
) -> list[Path]:
    """Write ``<stem>.csv``, ``.json``, figures (PNG, SVG) and ``<stem>.md`` into ``out``.

    ``include_times=False`` leaves the solve times out of every file (reproducible output).
    """
    import json

    import matplotlib.pyplot as plt

    from .io import write_csv
    from .plotting import plot_gamma_sweep, plot_plane, save_figure

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    cols = [
        "name",
        "status",
        "closed_loop_cost",
        "min_barrier",
        "steps",
        "converged",
        "infeasible_steps",
        "relaxed_steps",
        "max_abs_input",
        "solve_time_median_s",
        "solve_time_p90_s",
    ]
    if not include_times:
        cols = [c for c in cols if c not in _TIME_KEYS]
    files.append(
        write_csv(
            out / f"{stem}.csv",
            cols,
            [[("" if r[c] is None else r[c]) for c in cols] for r in cmp.rows],
        )
    )
    p = out / f"{stem}.json"
    p.write_text(json.dumps(cmp.to_dict(include_times), indent=2, allow_nan=False) + "\n")
    files.append(p)
    fig, ax = plt.subplots(figsize=(8, 6.5), layout="constrained")
    plot_plane(
        ax,
        cmp.results,
        [r["name"] for r in cmp.rows],
        scenario.problem.constraints,
        scenario.state_names[:2],
    )
    ax.set_title(f"{cmp.scenario}: closed loops (circle start, cross end; red: unsafe)")
    files += save_figure(fig, out / f"{stem}_trajectories")
    names = {"trajectories": f"{stem}_trajectories.png"}
    if cmp.gamma_sweep is not None:
        files += save_figure(plot_gamma_sweep(cmp.gamma_sweep, cmp.scenario), out / f"{stem}_gamma")
        names["gamma"] = f"{stem}_gamma.png"
    md = out / f"{stem}.md"
    md.write_text("\n".join(comparison_markdown(cmp, names, include_times=include_times)) + "\n")
    files.append(md)
    return files
