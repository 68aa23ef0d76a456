"""Files of a comparison: ``compare.csv/.json/.md`` and its figures."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from chmpc.baselines.compare import _TIME_KEYS, Comparison
from chmpc.scenarios.toml_scenario import Scenario

__all__ = ["comparison_markdown", "write_comparison"]

#: Statuses of a loop that ran to its end (converged or at its step limit), not stopped by a
#: failed solve: only these have a closed-loop cost in the tables.
_RAN = ("ok", "max_steps")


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
        ran = r["status"] in _RAN
        J = r["closed_loop_cost"] if ran else None
        margin = f(r["min_barrier"], ".4g")
        if not ran and r["min_barrier"] is not None:
            margin += " (until it stopped)"  # over the states before the failed solve only
        L.append(
            f"| {r['name']} | {st} | {f(J)} | {margin} | {r['steps']} |"
            f" {r['infeasible_steps']} / {r['relaxed_steps']} | {f(r['max_abs_input'], '.3f')} |"
            f" {_time(r['solve_time_median_s'])} | {_time(r['solve_time_p90_s'])} |"
        )
    return L


def _time(seconds: float | None) -> str:
    """A solve time in us, ms or s (:func:`chmpc._validation.duration`), "–" where none."""
    from chmpc._validation import duration

    return "–" if seconds is None else duration(seconds)


def comparison_markdown(
    cmp: Comparison, figure_names: dict[str, str], heading: str = "#", include_times: bool = True
) -> list[str]:
    """Markdown lines of a comparison (used by ``compare.md`` and the reproduction report)."""
    L = [
        f"{heading} Comparison on `{cmp.scenario}` (N = {cmp.N}, M in {list(cmp.Ms)})",
        "",
        "Every controller starts from the scenario's x(0) and runs in the same closed-loop simulator; a failed"
        " solve stops the loop (policy `stop`). The margin is the smallest barrier value over the closed loop"
        " (>= 0 means safe); for a loop stopped by a failed solve it is taken over the states before the"
        ' failure only, and its J is "–". Solve times are wall times of one controller call (the one-step programs that'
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
    stopped = sum(r["status"] not in _RAN for r in cmp.rows)
    L.append("")
    if best is not None:
        L.append(
            f"Lowest closed-loop cost among the safe, converged loops: **{best['name']}** (J = {best['closed_loop_cost']:.4f})."
        )
    L.append(
        "Safety: "
        + (
            "every controller kept every barrier >= 0"
            + (
                f" over the steps it ran ({stopped} loop(s) stopped by a failed solve)."
                if stopped
                else "."
            )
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
        from chmpc.reports.figures import gamma_sweep_series

        series = gamma_sweep_series(gs)
        names = list(series)
        L += [
            "",
            f"{heading}# Gamma sweep (N = {gs['N']}, M = {gs['M']})",
            "",
            "| gamma | " + " | ".join(f"{n}: outcome | {n}: J | {n}: margin" for n in names) + " |",
            "|---|" + "---|" * (3 * len(names)),
        ]
        for i, g in enumerate(gs["gamma"]):
            cells = []
            for n in names:
                d = series[n]
                cells += [
                    d["outcome"][i],
                    "–" if d["J"][i] is None else f"{d['J'][i]:.4f}",
                    "–" if d["margin"][i] is None else f"{d['margin'][i]:.4g}",
                ]
            L.append(f"| {g:g} | " + " | ".join(cells) + " |")
        L += [
            "",
            'A cell is "–" where its loop gives no value: a loop stopped by a failed solve'
            ' ("infeasible at step k") has neither a closed-loop cost nor a margin, a loop that'
            " did not converge within the step limit has a margin but no J. The figure draws"
            " those as markers, not as values.",
        ]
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

    ``stem`` is reduced to a safe file-name stem (:func:`chmpc.reports.files.safe_stem`), so
    every file lands in ``out``.  ``include_times=False`` leaves the solve times out of every
    file (reproducible output).
    """
    import json

    from chmpc.reports.figures import plot_gamma_sweep, plot_trajectory_panels, save_figure
    from chmpc.reports.files import safe_stem, write_csv, write_text
    from chmpc.reports.labels import barrier_unit, state_labels

    out = Path(out)
    stem = safe_stem(stem, default="compare")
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
    write_text(p, json.dumps(cmp.to_dict(include_times), indent=2, allow_nan=False) + "\n")
    files.append(p)
    fig = plot_trajectory_panels(
        [r["name"] for r in cmp.rows],
        cmp.results,
        scenario.problem.constraints,
        state_labels(scenario)[:2],
        title=f"{cmp.scenario}: closed loops (circle start, cross end; red: unsafe)",
    )
    files += save_figure(fig, out / f"{stem}_trajectories")
    names = {"trajectories": f"{stem}_trajectories.png"}
    if cmp.gamma_sweep is not None:
        unit = barrier_unit(scenario.problem.constraints, getattr(scenario, "state_units", ()))
        fig = plot_gamma_sweep(cmp.gamma_sweep, cmp.scenario, barrier_unit=unit)
        files += save_figure(fig, out / f"{stem}_gamma")
        names["gamma"] = f"{stem}_gamma.png"
    md = out / f"{stem}.md"
    write_text(md, "\n".join(comparison_markdown(cmp, names, include_times=include_times)) + "\n")
    files.append(md)
    return files
