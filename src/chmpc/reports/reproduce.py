"""One-command reproduction of the paper's results (``chmpc reproduce``).

Produces, for each parameter set (built-in scenarios ``paper``, ``paper-certificate`` and
``paper-terminal``, the last with a terminal weight that the paper does not use):

* Table 1: the closed-loop cost J for N in {6, 13, 20} x M in {1, 3, 5, 7, 9} ("N.A." where
  M >= N), plus the reference column M = 0 (no state constraints at all);
* Fig. 2: N = 20, M = 1 .. 19 (the paper shows 8 .. 19): J beside the bounds of every
  certificate (Theorem 1 over the proof's sample set, over the closed loop alone as the paper
  does (an estimate), and at a few M over the predicted states; the a-posteriori alpha; the
  bracket V_N^full(x0) <= V_inf(x0)), and alpha, beta against M;
* Fig. 3: positions for N = 6 and M in {1, 3, 5} over the safe set;
* a comparison with the alternatives of :mod:`chmpc.baselines` on ``paper`` (and a gamma sweep);

as CSV and JSON (tables) and PNG and SVG (figures), and ``report.md`` that lays them out and
checks each claim of the paper (:mod:`chmpc.reports.claims`: holds, fails or not checked).  Deterministic: no random numbers; timings go to
``timings.json`` only.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from chmpc.certificates.analysis import analyze
from chmpc.certificates.theorem1 import beta_threshold
from chmpc.linear.controller import ConstraintHorizonMPC
from chmpc.reports.claims import check_claims
from chmpc.reports.files import safe_stem, unique_names, write_csv, write_text
from chmpc.reports.labels import state_labels
from chmpc.scenarios.loader import load_scenario
from chmpc.scenarios.toml_scenario import Scenario

__all__ = ["reproduce", "ReproductionResult", "PAPER_SCENARIOS", "grid"]

PAPER_SCENARIOS = ("paper", "paper-certificate", "paper-terminal", "paper-fit")

#: The sampling times of the sensitivity table of a scenario read in the paper's convention
#: (the fitted set): its own dt shifted by these, and the round dt = 0.1 (weights kept).
SENSITIVITY_DT_SHIFTS = (-0.0005, 0.0005)
SENSITIVITY_DT_ROUND = 0.1
SENSITIVITY_GRID = ((6, 1), (6, 3), (13, 1), (13, 3), (20, 1), (20, 3))
"""``(N, N - Ñ)`` of the sensitivity table."""


def grid(quick: bool) -> dict[str, Any]:
    """The horizons of each part (``quick`` is the reduced grid used in CI).

    The quick grid is a subset of the full one: the whole of Table 1 (its closed loops are
    short), three M of Fig. 2 and three gammas.  Claims that need the rest are reported as
    not checked by a quick run.
    """
    common = {
        "table_N": (6, 13, 20),
        "table_M": (0, 1, 3, 5, 7, 9),
        "fig2_N": 20,
        "fig3_N": 6,
        "fig3_M": (1, 3, 5),
        "compare_N": 20,
        "compare_M": (1, 3, 5),
    }
    if quick:
        return {
            **common,
            "fig2_M": (4, 8, 19),
            "fig2_predicted_M": (4, 8),
            "compare_gammas": (0.5, 0.8, 1.0),
        }
    return {
        **common,
        "fig2_M": tuple(range(1, 20)),
        # the predicted states' certificate costs about M'^2 solves a step: a few M show how
        # the proof's sample set compares with it (bench/bench_certificates.py has the rest)
        "fig2_predicted_M": (3, 5, 10),
        "compare_gammas": tuple(round(0.1 * k, 1) for k in range(1, 11)),
    }


@dataclass
class ReproductionResult:
    """What :func:`reproduce` computed and wrote.

    Attributes
    ----------
    out : Path
        Output folder.
    files : list of Path
        Every file written.
    table1, fig2, fig3 : dict
        Per scenario name, the numbers of each part.
    checks : dict
        Per scenario name, the claims of the paper as checked by
        :func:`chmpc.reports.claims.check_claims` (``claim``, ``verdict``, ``holds``, ``detail``).
    timings : dict
        Seconds per part.
    comparison : Comparison or None
        The comparison with the alternatives (on the first scenario).
    solve_times : dict
        Median and p90 solve time of each controller of the comparison.
    stems : dict
        Per scenario name, the file-name stem of its files (``table1_<stem>.csv``, ...).
    comparison_stem : str
        The stem of the comparison's files.
    sensitivity : dict
        Per scenario read in the paper's convention (the fitted set): J at nearby ``dt``.
    progress : dict
        Closed loops run and planned (``closed_loops``, ``closed_loops_planned``) and the
        progress bar's units (``work``, ``work_planned``): equal when every run was counted.
    """

    out: Path
    files: list[Path] = field(default_factory=list)
    table1: dict[str, Any] = field(default_factory=dict)
    fig2: dict[str, Any] = field(default_factory=dict)
    fig3: dict[str, Any] = field(default_factory=dict)
    checks: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    comparison: Any = None
    solve_times: dict[str, Any] = field(default_factory=dict)
    stems: dict[str, str] = field(default_factory=dict)
    comparison_stem: str = ""
    progress: dict[str, int] = field(default_factory=dict)
    sensitivity: dict[str, Any] = field(default_factory=dict)


def _dump(path: Path, doc: Any) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text(path, json.dumps(doc, indent=2, allow_nan=False) + "\n")
    return path


def _table1(sc: Scenario, g: dict, tick: Callable[[], None]) -> dict[str, Any]:
    rows = []
    for N in g["table_N"]:
        for M in g["table_M"]:
            entry: dict[str, Any] = {"N": N, "M": M}
            if M >= N and M > 0:
                entry.update(status="N.A.", J=None, steps=None)
            else:
                if M == 0 and sc.convention == "paper":  # the reference column: no constraint
                    ctrl = ConstraintHorizonMPC.from_problem(sc.problem.with_horizons(N, 0))
                    res = sc.simulate(controller=ctrl, on_infeasible="stop")
                else:
                    res = sc.simulate(N, M, on_infeasible="stop")
                entry["M_chmpc"] = res.M
                entry.update(
                    status=res.status,
                    J=res.J if res.status == "ok" else None,
                    steps=res.T,
                    min_barrier=res.min_barrier,
                    max_state_violation=res.max_state_violation,
                    max_abs_input=float(abs(res.inputs).max()) if res.T else None,
                )
            rows.append(entry)
            tick()
    return {"scenario": sc.name, "N": list(g["table_N"]), "M": list(g["table_M"]), "rows": rows}


def _fig2(sc: Scenario, g: dict, tick: Callable[[], None]) -> dict[str, Any]:
    """Every certificate of the closed loop for each M.

    Theorem 1 over three sample sets, the a-posteriori alpha and the bracket on the
    infinite-horizon optimum.
    """
    N, rows = g["fig2_N"], []
    for M in g["fig2_M"]:
        ctrl = sc.controller(N, M)
        res = sc.simulate(N, M, on_infeasible="stop")
        cert = analyze(ctrl, res)  # the proof's sample set (a certificate), a posteriori, bracket
        pred = None
        # the predicted states' certificate (about M'^2 solves a step) is shown for the sets
        # chmpc chose; the fitted set's loops are long (tol 1e-12) and it took 8 s of 32
        if M in g.get("fig2_predicted_M", ()) and sc.convention != "paper":
            pred = analyze(ctrl, res, samples="predicted", a_posteriori=False, bracket=False)
        est = analyze(ctrl, res, samples="trajectory", a_posteriori=False, bracket=False)
        post, brk = cert.a_posteriori, cert.bracket
        rows.append(
            {
                "M": M,
                "status": res.status,
                "J": res.J,
                "V_N_x0": res.open_loop_value,
                "M_eff": cert.M_eff,
                "beta": cert.beta,
                "beta_at": cert.beta_at,
                "alpha": cert.alpha,
                "bound": cert.bound,
                "bound_reason": cert.bound_reason,
                "theorem_applies": cert.theorem_applies,
                "alpha_J_le_VN": cert.alpha_J_le_VN,
                "beta_threshold": None if cert.M_eff is None else beta_threshold(cert.M_eff),
                "stability_constraint_horizon": cert.stability_constraint_horizon,
                "uncovered": cert.uncovered,
                "excluded_samples": cert.excluded_samples,
                "solves_proof": cert.solves,
                "M_eff_predicted": None if pred is None else pred.M_eff,
                "beta_predicted": None if pred is None else pred.beta,
                "alpha_predicted": None if pred is None else pred.alpha,
                "bound_predicted": None if pred is None else pred.bound,
                "predicted_samples": None
                if pred is None or pred.predicted_states is None
                else int(pred.predicted_states.shape[0]),
                "solves_predicted": None if pred is None else pred.solves,
                "beta_trajectory": est.beta,
                "alpha_trajectory": est.alpha,
                "bound_trajectory": est.bound,
                "alpha_J_le_VN_trajectory": est.alpha_J_le_VN,
                "alpha_sharp": None if cert.per_inequality is None else cert.per_inequality.alpha,
                "bound_sharp": None if cert.per_inequality is None else cert.per_inequality.bound,
                "M_eff_sharp": None if cert.per_inequality is None else cert.per_inequality.M_eff,
                "alpha_post": None if post is None else post.alpha,
                "bound_post": None if post is None else post.bound,
                "argmin_post": None if post is None else post.argmin,
                "V_full": None if brk is None else brk.V_full,
                "ratio_full": None if brk is None else brk.ratio,
                "samples": int(res.T),
            }
        )
        tick()
    return {"scenario": sc.name, "N": N, "rows": rows}


def _sensitivity(sc: Scenario, tick: Callable[[], None]) -> dict[str, Any]:
    """J of the fitted set at nearby sampling times (weights and terminal weight kept).

    The set sits on a feasibility edge: this table shows how far its costs move when only
    ``dt`` moves, and that the round ``dt = 0.1`` makes the ``N - Ñ = 1`` loops infeasible.
    """
    from dataclasses import replace

    from chmpc.model.systems import double_integrator

    dt0 = sc.problem.system.dt
    dts = [dt0 + s for s in SENSITIVITY_DT_SHIFTS] + [SENSITIVITY_DT_ROUND]
    rows = []
    for N, Mp in SENSITIVITY_GRID:
        row: dict[str, Any] = {"N": N, "M_paper": Mp}
        base = sc.simulate(N, Mp, on_infeasible="stop")
        row["J"] = base.J if base.status == "ok" else None
        tick()
        for k, dt in enumerate(dts):
            system = replace(double_integrator(2, dt), state_names=sc.system.state_names,
                             input_names=sc.system.input_names)  # fmt: skip
            prob = replace(sc.problem.with_horizons(N, min(Mp + 1, N)), system=system)
            res = sc.simulate(
                controller=ConstraintHorizonMPC.from_problem(prob), on_infeasible="stop"
            )
            tick()
            J = res.J if res.status == "ok" else None
            row[f"dt{k}"] = {
                "dt": dt,
                "status": res.status,
                "J": J,
                "change": None if J is None or row["J"] is None else J / row["J"] - 1.0,
            }
        rows.append(row)
    return {"scenario": sc.name, "dt": dt0, "dts": dts, "rows": rows}


def _fig3(sc: Scenario, g: dict, tick: Callable[[], None]) -> tuple[dict[str, Any], list]:
    N, runs, results = g["fig3_N"], [], []
    for M in g["fig3_M"]:
        res = sc.simulate(N, M, on_infeasible="stop")
        results.append(res)
        runs.append(
            {
                "M": M,
                "status": res.status,
                "J": res.J,
                "steps": res.T,
                "min_barrier": res.min_barrier,
                "positions": res.states[:, :2].tolist(),
            }
        )
        tick()
    return {"scenario": sc.name, "N": N, "runs": runs}, results


class _Progress:
    """The progress bar of the reproduction: every closed loop of every part is in its total.

    The bar advances by an estimated cost per run (a Fig. 2 run, with its certificate, costs
    about ``5 M`` table runs; a comparison run about 4), so that its ETA does not swing
    between the fast and the slow parts; the runs themselves are counted in its text.
    """

    WEIGHTS = {"table 1": 1, "fig 3": 1, "comparison": 4}

    def __init__(self, plan: list[tuple[str, list[int]]], enabled: bool):
        from tqdm.auto import tqdm

        self.plan = plan
        self.runs_total = sum(len(w) for _, w in plan)
        self.work_total = sum(sum(w) for _, w in plan)
        self.runs = self.work = 0
        self._bar = tqdm(
            total=self.work_total,
            disable=not enabled,
            dynamic_ncols=True,
            leave=True,
            smoothing=0.0,
            bar_format="reproduce {percentage:3.0f}%|{bar}| {desc} [{elapsed}<{remaining}]",
        )
        self._weights: list[int] = []
        self._label = ""
        self._part = 0

    def next_part(self) -> Callable[[], None]:
        """Start the next part of the plan; return the callable that counts one of its runs."""
        self._label, weights = self.plan[self._part]
        self._part += 1
        self._weights = list(weights)
        self._show()

        def tick() -> None:
            w = self._weights.pop(0) if self._weights else 1
            self.runs += 1
            self.work += w
            self._bar.update(w)
            self._show()

        return tick

    def _show(self) -> None:
        self._bar.set_description_str(
            f"{self._label} ({self.runs}/{self.runs_total} closed loops)", refresh=False
        )

    def close(self) -> None:
        """Close the bar."""
        self._bar.close()


def _plan(g: dict, keys: list[str], fitted=()) -> list[tuple[str, list[int]]]:
    """The parts of the reproduction in order, each with the estimated cost of each run.

    ``fitted``: the keys that get the sensitivity table (a scenario in the paper's convention).
    """
    from chmpc.baselines.compare import comparison_size

    w = _Progress.WEIGHTS
    plan = []
    n_sens = len(SENSITIVITY_GRID) * (2 + len(SENSITIVITY_DT_SHIFTS))
    for key in keys:
        n_table = len(g["table_N"]) * len(g["table_M"])
        plan.append((f"{key}: table 1", [w["table 1"]] * n_table))
        plan.append((f"{key}: fig 2", [5 * m for m in g["fig2_M"]]))
        plan.append((f"{key}: fig 3", [w["fig 3"]] * len(g["fig3_M"])))
        if key in fitted:
            plan.append((f"{key}: sensitivity", [w["table 1"]] * n_sens))
    n_cmp = comparison_size(g["compare_N"], g["compare_M"]) + 2 * len(g["compare_gammas"])
    plan.append((f"{keys[0]}: comparison", [w["comparison"]] * n_cmp))
    return plan


def _timed(result, label: str, fn, *args):
    """``fn(*args)``, its time recorded in ``result.timings[label]``."""
    t0 = time.perf_counter()
    value = fn(*args)
    result.timings[label] = time.perf_counter() - t0
    return value


def _table1_part(result, sc, key: str, stem: str, g: dict[str, Any], tick):
    """Table 1 of one parameter set: run, record and write its JSON and CSV."""
    out = result.out
    t1 = result.table1[key] = _timed(result, f"{key}/table1", _table1, sc, g, tick)
    result.files.append(_dump(out / f"table1_{stem}.json", t1))
    header = ["N"] + [f"M={m}" for m in g["table_M"]]
    J = {(r["N"], r["M"]): r for r in t1["rows"]}
    csv_rows = [
        [N]
        + [
            (
                "N.A."
                if J[N, M]["status"] == "N.A."
                else (J[N, M]["J"] if J[N, M]["J"] is not None else J[N, M]["status"])
            )
            for M in g["table_M"]
        ]
        for N in g["table_N"]
    ]
    result.files.append(write_csv(out / f"table1_{stem}.csv", header, csv_rows))
    return t1


def _fig2_part(result, sc, key: str, stem: str, g: dict[str, Any], tick):
    """Fig. 2 of one parameter set: the certificates of each closed loop, written and plotted."""
    from chmpc.reports.figures import plot_certificate_sweep, save_figure

    out = result.out
    f2 = result.fig2[key] = _timed(result, f"{key}/fig2", _fig2, sc, g, tick)
    result.files.append(_dump(out / f"fig2_{stem}.json", f2))
    cols = [
        "M",
        "J",
        "V_N_x0",
        "M_eff",
        "bound",
        "alpha",
        "beta",
        "beta_threshold",
        "stability_constraint_horizon",
        "bound_predicted",
        "alpha_predicted",
        "beta_predicted",
        "beta_trajectory",
        "alpha_trajectory",
        "bound_trajectory",
        "alpha_post",
        "bound_post",
        "V_full",
        "ratio_full",
        "excluded_samples",
        "uncovered",
        "samples",
        "predicted_samples",
    ]
    result.files.append(
        write_csv(
            out / f"fig2_{stem}.csv",
            cols,
            [[r[c] if r[c] is not None else "" for c in cols] for r in f2["rows"]],
        )
    )
    fig = plot_certificate_sweep(
        f2["rows"], title=f"{key}: N = {f2['N']}, the certificates of each closed loop"
    )
    result.files += save_figure(fig, out / f"fig2_{stem}")
    return f2


def _fig3_part(result, sc, key: str, stem: str, g: dict[str, Any], tick):
    """Fig. 3 of one parameter set: the trajectories, written and plotted in the plane."""
    import matplotlib.pyplot as plt

    from chmpc.reports.figures import plot_plane, save_figure

    out = result.out
    f3, runs = _timed(result, f"{key}/fig3", _fig3, sc, g, tick)
    result.fig3[key] = f3
    result.files.append(_dump(out / f"fig3_{stem}.json", f3))
    rows = [[r["M"], k, p[0], p[1]] for r in f3["runs"] for k, p in enumerate(r["positions"])]
    names = list(sc.state_names[:2])
    result.files.append(write_csv(out / f"fig3_{stem}.csv", ["M", "k", *names], rows))
    fig, ax = plt.subplots(figsize=(6.5, 5.5), layout="constrained")
    plot_plane(
        ax,
        runs,
        [
            f"M = {r['M']} (" + (f"J = {r['J']:.2f})" if r["status"] == "ok" else f"{r['status']})")
            for r in f3["runs"]
        ],
        sc.problem.constraints,
        state_labels(sc)[:2],
    )
    ax.set_title(f"{key}: N = {f3['N']}; circle start, cross end; red: unsafe")
    result.files += save_figure(fig, out / f"fig3_{stem}")


def _sensitivity_part(result, sc, key: str, stem: str, tick):
    """The fit's sensitivity of a fitted parameter set, recorded and written."""
    out = result.out
    sens = result.sensitivity[key] = _timed(result, f"{key}/sensitivity", _sensitivity, sc, tick)
    result.files.append(_dump(out / f"sensitivity_{stem}.json", sens))


def _comparison_part(result, sc, key: str, stem: str, g: dict[str, Any], tick):
    """The comparison with the usual alternatives on the first parameter set."""
    from chmpc.baselines.compare import compare, gamma_sweep
    from chmpc.reports.comparison import write_comparison

    out = result.out

    t0 = time.perf_counter()
    cmp = compare(sc, g["compare_N"], g["compare_M"], progress=tick)
    cmp.gamma_sweep = gamma_sweep(
        sc, g["compare_N"], max(g["compare_M"]), g["compare_gammas"], progress=tick
    )
    result.comparison_stem = f"compare_{stem}"
    result.files += write_comparison(cmp, sc, out, stem=result.comparison_stem, include_times=False)
    result.comparison = cmp
    result.timings[f"{key}/comparison"] = time.perf_counter() - t0
    result.solve_times = cmp.times()


def reproduce(
    out: str | Path = "results",
    quick: bool = False,
    progress: bool = True,
    scenarios: tuple[str, ...] = PAPER_SCENARIOS,
) -> ReproductionResult:
    """Reproduce Table 1, Fig. 2 and Fig. 3 of the paper and write the report.

    Parameters
    ----------
    out : path
        Output folder (created).  Every file is written into it, under a name made from the
        part and the scenario's name (reduced to a safe file-name stem).
    quick : bool
        Use the reduced grid of :func:`grid` (for CI).
    progress : bool
        Show a progress bar on standard error.
    scenarios : tuple of str
        Scenario names or files, one parameter set each.

    Returns
    -------
    ReproductionResult
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    g = grid(quick)
    result = ReproductionResult(out)
    scs = [load_scenario(s) for s in scenarios]
    keys = unique_names([sc.name for sc in scs])
    stems = unique_names([safe_stem(k) for k in keys])
    result.stems = dict(zip(keys, stems, strict=True))
    fitted = [k for k, sc in zip(keys, scs, strict=True) if sc.convention == "paper"]
    bar = _Progress(_plan(g, keys, fitted), progress)
    try:
        for sc, key, stem in zip(scs, keys, stems, strict=True):
            t1 = _table1_part(result, sc, key, stem, g, bar.next_part())
            f2 = _fig2_part(result, sc, key, stem, g, bar.next_part())
            _fig3_part(result, sc, key, stem, g, bar.next_part())
            result.checks[key] = check_claims(t1, f2, grid(False))
            if key in fitted:
                _sensitivity_part(result, sc, key, stem, bar.next_part())
        _comparison_part(result, scs[0], keys[0], stems[0], g, bar.next_part())
    finally:
        bar.close()
    result.progress = {
        "closed_loops": bar.runs,
        "closed_loops_planned": bar.runs_total,
        "work": bar.work,
        "work_planned": bar.work_total,
    }
    result.files.append(
        _dump(
            out / "timings.json",
            {"parts_s": result.timings, "comparison_solve_times": result.solve_times},
        )
    )
    from chmpc.reports.report import write_report

    result.files.append(write_report(result, scs, g, quick))
    return result
