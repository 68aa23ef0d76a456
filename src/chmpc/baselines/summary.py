"""The text of a comparison (:class:`~chmpc.baselines.compare.Comparison`): what ``chmpc compare`` prints.

Also the data behind the gamma-sweep table and figure (:func:`gamma_sweep_series`), shared by
this table and :mod:`chmpc.reports.figures`.
"""

from __future__ import annotations

import math
from typing import Any

from chmpc._validation import duration

__all__ = ["comparison_table", "dash", "gamma_sweep_series", "gamma_table"]


def dash(v: float | None, spec: str) -> str:
    """``v`` formatted, or ``-`` where nothing was measured (``None`` or not finite)."""
    return "-" if v is None or not math.isfinite(v) else format(v, spec)


def comparison_table(cmp: Any, note: str = "") -> str:
    """The comparison as text: one row per controller, then the gamma sweep if it ran.

    Parameters
    ----------
    cmp : Comparison
        From :func:`chmpc.baselines.compare.compare`.
    note : str
        Lines put under the first one (the CLI's note on the scenario's uncertainty).

    Returns
    -------
    str
        The text ``chmpc compare`` prints.
    """
    lines = [
        f"scenario {cmp.scenario}: N={cmp.N}, M in {list(cmp.Ms)}\n",
        note,
        f"  {'controller':34s} {'status':10s} {'J':>10s} {'margin':>9s} {'steps':>6s} {'inf/rel':>8s}"
        f" {'max|u|':>7s} {'median':>9s} {'p90':>9s}\n",
    ]
    for r in cmp.rows:
        J = r["closed_loop_cost"] if r["status"] in ("ok", "max_steps") else None
        lines.append(
            f"  {r['name']:34s} {r['status']:10s} {dash(J, '10.4f'):>10s}"
            f" {dash(r['min_barrier'], '9.4g'):>9s} {r['steps']:6d}"
            f" {r['infeasible_steps']:>3d}/{r['relaxed_steps']:<4d}"
            f" {dash(r['max_abs_input'], '7.3f'):>7s} {duration(r['solve_time_median_s']):>9s}"
            f" {duration(r['solve_time_p90_s']):>9s}\n"
        )
    best = cmp.lowest_cost()
    if best is not None:
        lines.append(
            f"  lowest cost among safe, converged loops: {best['name']} (J = {best['closed_loop_cost']:.4f})\n"
        )
    if cmp.gamma_sweep is not None:
        lines.append(gamma_table(cmp.gamma_sweep))
    return "".join(lines)


def gamma_table(gs: dict) -> str:
    """The gamma sweep as text: per gamma, each controller's ``J / margin`` or its outcome.

    Parameters
    ----------
    gs : dict
        From :func:`chmpc.baselines.compare.gamma_sweep`.

    Returns
    -------
    str
    """
    series = gamma_sweep_series(gs)
    lines = [
        f"  gamma sweep at N={gs['N']}, M={gs['M']} (J / margin; - where none):\n",
        f"  {'gamma':>6s}" + "".join(f"  {n[:30]:>30s}" for n in series) + "\n",
    ]
    for i, g in enumerate(gs["gamma"]):
        cells = []
        for d in series.values():
            cell = (
                f"{dash(d['J'][i], '.4f')} / {dash(d['margin'][i], '.4g')}"
                if d["outcome"][i] in ("ok",) or d["margin"][i] is not None
                else d["outcome"][i]
            )
            cells.append(f"  {cell:>30s}")
        lines.append(f"  {g:6g}" + "".join(cells) + "\n")
    return "".join(lines)


def _outcome(status: str, steps: int) -> str:
    """Why a run has no value: ``"infeasible at step 3"``, ``"no convergence in 200 steps"``."""
    if status == "ok":
        return "ok"
    if status == "max_steps":
        return f"no convergence in {steps} steps"
    return f"{status} at step {steps}"


def gamma_sweep_series(sweep: dict) -> dict[str, dict]:
    """What the gamma-sweep figure draws, per controller (the data behind the plot).

    A converged loop gives its cost J and its margin (the smallest barrier value); a loop that
    did not converge gives its margin but no J; a loop stopped by a failed solve gives
    neither: it is drawn as a failure marker, never as a value (the barrier value at the state
    where it stopped is not a safety margin of a closed loop).

    Parameters
    ----------
    sweep : dict
        From :func:`chmpc.baselines.compare.gamma_sweep`.

    Returns
    -------
    dict
        Per controller name: ``gamma`` (list), ``J`` and ``margin`` (lists, ``None`` where
        nothing is drawn), ``outcome`` (one text per gamma: ``"ok"``, ``"infeasible at step
        0"``, ``"no convergence in T steps"``), ``failed`` (the gammas of the failure markers)
        and ``unconverged`` (the gammas where only J is missing).
    """
    g = [float(v) for v in sweep["gamma"]]
    out = {}
    for name, d in sweep["controllers"].items():
        J, margin, outcome, failed, unconverged = [], [], [], [], []
        for gi, j, mb, st, T in zip(
            g, d["J"], d["min_barrier"], d["status"], d["steps"], strict=True
        ):
            outcome.append(_outcome(st, T))
            if st == "ok":
                J.append(j)
                margin.append(mb)
            elif st == "max_steps":
                J.append(None)
                margin.append(mb)
                unconverged.append(gi)
            else:
                J.append(None)
                margin.append(None)
                failed.append(gi)
        out[name] = {
            "gamma": g,
            "J": J,
            "margin": margin,
            "outcome": outcome,
            "failed": failed,
            "unconverged": unconverged,
        }
    return out
