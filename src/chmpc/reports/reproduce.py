"""One-command reproduction of the paper's results (``chmpc reproduce``).

Produces, for each parameter set (built-in scenarios ``paper`` and ``paper-certificate``):

* Table 1: the closed-loop cost J for N in {6, 13, 20} x M in {1, 3, 5, 7, 9} ("N.A." where
  M >= N), plus the reference column M = 0 (no state constraints at all);
* Fig. 2: N = 20, M = 1 .. 19 (the paper shows 8 .. 19): J beside the bound V_N(x(0)) / alpha,
  and alpha, beta against M, for beta over the closed loop and the predicted states that the
  proof visits (a certificate) and over the closed loop alone (the paper's estimate);
* Fig. 3: positions for N = 6 and M in {1, 3, 5} over the safe set;
* a comparison with the alternatives of :mod:`chmpc.baselines` on ``paper`` (and a gamma sweep);

as CSV and JSON (tables) and PNG and SVG (figures), and ``report.md`` that lays them out and
checks each claim of the paper.  Deterministic: no random numbers; timings go to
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
from chmpc.reports.files import write_csv
from chmpc.scenarios.loader import load_scenario
from chmpc.scenarios.toml_scenario import Scenario

__all__ = ["reproduce", "ReproductionResult", "PAPER_SCENARIOS", "grid"]

PAPER_SCENARIOS = ("paper", "paper-certificate")


def grid(quick: bool) -> dict[str, Any]:
    """The horizons of each part (``quick`` is the reduced grid used in CI)."""
    common = {
        "fig2_N": 20,
        "fig3_N": 6,
        "fig3_M": (1, 3, 5),
        "compare_N": 20,
        "compare_M": (1, 3, 5),
    }
    if quick:
        return {
            **common,
            "table_N": (6, 20),
            "table_M": (0, 1, 3, 9),
            "fig2_M": (4, 8, 19),
            "compare_gammas": (0.5, 0.8, 1.0),
        }
    return {
        **common,
        "table_N": (6, 13, 20),
        "table_M": (0, 1, 3, 5, 7, 9),
        "fig2_M": tuple(range(1, 20)),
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
        Per scenario name, the list of claim checks (``claim``, ``holds``, ``detail``).
    timings : dict
        Seconds per part.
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


def _dump(path: Path, doc: Any) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
    return path


def _table1(sc: Scenario, g: dict, tick: Callable[[], None]) -> dict[str, Any]:
    rows = []
    for N in g["table_N"]:
        for M in g["table_M"]:
            entry: dict[str, Any] = {"N": N, "M": M}
            if M >= N and M > 0:
                entry.update(status="N.A.", J=None, steps=None)
            else:
                res = sc.simulate(N, M, on_infeasible="stop")
                entry.update(
                    status=res.status,
                    J=res.J if res.status == "ok" else None,
                    steps=res.T,
                    min_barrier=res.min_barrier,
                    max_state_violation=res.max_state_violation,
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
                "M_eff_predicted": pred.M_eff,
                "beta_predicted": pred.beta,
                "alpha_predicted": pred.alpha,
                "bound_predicted": pred.bound,
                "predicted_samples": 0
                if pred.predicted_states is None
                else int(pred.predicted_states.shape[0]),
                "solves_predicted": pred.solves,
                "beta_trajectory": est.beta,
                "alpha_trajectory": est.alpha,
                "bound_trajectory": est.bound,
                "alpha_J_le_VN_trajectory": est.alpha_J_le_VN,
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


def _fmt(v: float | None, spec: str = ".4f") -> str:
    return "-" if v is None else format(v, spec)


def _increases(J: dict, fixed, varying, rtol: float, by: str) -> list[str]:
    """Where ``J`` increases from one ``varying`` horizon to the next, for each ``fixed`` one.

    ``J`` is keyed by ``(N, M)``; ``by`` names the varying horizon (``"M"`` or ``"N"``).
    """
    out = []
    for f in fixed:
        for a, b in zip(varying, varying[1:], strict=False):
            ka, kb = ((f, a), (f, b)) if by == "M" else ((a, f), (b, f))
            if J.get(ka) is not None and J.get(kb) is not None and J[kb] > J[ka] * (1 + rtol):
                other = "N" if by == "M" else "M"
                out.append(f"{other}={f}: J({by}={a})={J[ka]:.4f} < J({by}={b})={J[kb]:.4f}")
    return out


def _claims(t1: dict, f2: dict) -> list[dict[str, Any]]:
    """Check each claim of the paper on one parameter set."""
    J = {(r["N"], r["M"]): r["J"] for r in t1["rows"]}
    Ns, Ms = t1["N"], [m for m in t1["M"] if m >= 1]
    out = []
    rtol = 1e-6
    viol = _increases(J, Ns, Ms, rtol, by="M")
    out.append(
        {
            "claim": "for every N, J is non-increasing in M",
            "holds": not viol,
            "detail": "; ".join(viol) or "no increase found",
        }
    )
    gaps = []
    for N in Ns:
        j1, rest = (
            J.get((N, 1)),
            [J.get((N, m)) for m in Ms if m >= 3 and J.get((N, m)) is not None],
        )
        if j1 is not None and rest:
            gaps.append((N, 100.0 * (j1 / max(rest) - 1.0), 100.0 * (j1 / min(rest) - 1.0)))
    ok = bool(gaps) and all(lo >= 10.0 - 0.5 and hi <= 13.0 + 0.5 for _, lo, hi in gaps)
    out.append(
        {
            "claim": "M = 1 is 10-13% costlier than M >= 3",
            "holds": ok,
            "detail": "; ".join(f"N={N}: {lo:.1f}% to {hi:.1f}%" for N, lo, hi in gaps),
        }
    )
    viol = _increases(J, Ms, Ns, rtol, by="N")
    out.append(
        {
            "claim": "for fixed M, J is non-increasing in N",
            "holds": not viol,
            "detail": "; ".join(viol) or "no increase found",
        }
    )
    flat = []
    for M in [m for m in Ms if m >= 3]:
        vals = [J.get((N, M)) for N in Ns if J.get((N, M)) is not None]
        if len(vals) >= 2:
            flat.append((M, 100.0 * (max(vals) / min(vals) - 1.0)))
    out.append(
        {
            "claim": "J is almost flat in N for M >= 3 (spread below 5%)",
            "holds": bool(flat) and all(s < 5.0 for _, s in flat),
            "detail": "; ".join(f"M={M}: spread {s:.1f}%" for M, s in flat),
        }
    )
    active = [(r["M"], r["alpha"]) for r in f2["rows"]]
    pos = [M for M, a in active if a is not None and a > 0]
    out.append(
        {
            "claim": f"N = {f2['N']}: alpha <= 0 for M = 1 .. 7 and alpha > 0 for M >= 8",
            "holds": bool(pos) and pos == [M for M, _ in active if M >= 8],
            "detail": (f"alpha > 0 for M in {pos}" if pos else "alpha <= 0 for every M shown")
            + " (beta over the loop and the predicted states)",
        }
    )
    bounds = [
        (r["M"], r["bound"], r["J"]) for r in f2["rows"] if r["bound"] is not None and r["M"] >= 8
    ]
    mono = all(
        b2 <= b1 * (1 + rtol) for (_, b1, _), (_, b2, _) in zip(bounds, bounds[1:], strict=False)
    )
    out.append(
        {
            "claim": "the bound improves monotonically in M (M = 8 .. 19)",
            "holds": bool(bounds) and mono,
            "detail": "; ".join(f"M={M}: bound/J = {b / j:.4f}" for M, b, j in bounds)
            or "no bound",
        }
    )
    tight = [b / j for _, b, j in bounds[-1:]]
    out.append(
        {
            "claim": "the bound is reasonably tight (within 10% of J at the largest M)",
            "holds": bool(tight) and tight[0] <= 1.10,
            "detail": f"bound/J = {tight[0]:.4f}" if tight else "no bound",
        }
    )
    held = all(r["alpha_J_le_VN"] for r in f2["rows"] if r["alpha_J_le_VN"] is not None)
    est = [r["M"] for r in f2["rows"] if r["alpha_J_le_VN_trajectory"] is False]
    out.append(
        {
            "claim": "Theorem 1 holds numerically: alpha J <= V_N(x0) whenever alpha > 0",
            "holds": held,
            "detail": f"certificate checked for M in {pos}"
            + (
                f"; the trajectory-only estimate violates it for M in {est}"
                if est
                else "; the trajectory-only estimate satisfies it too"
            ),
        }
    )
    return out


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
        Output folder (created).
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
    from tqdm.auto import tqdm

    from chmpc.reports.figures import plot_certificate_sweep, plot_plane, save_figure

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    g = grid(quick)
    per = len(g["table_N"]) * len(g["table_M"]) + len(g["fig2_M"]) + len(g["fig3_M"])
    result = ReproductionResult(out)
    scs = [load_scenario(s) for s in scenarios]
    bar = tqdm(
        total=per * len(scs),
        desc="reproduce",
        unit="run",
        disable=not progress,
        dynamic_ncols=True,
        leave=True,
    )

    def tick() -> None:
        bar.update(1)

    import matplotlib.pyplot as plt

    try:
        for sc in scs:
            key = sc.name
            bar.set_postfix_str(f"{key}: table 1")
            t0 = time.perf_counter()
            t1 = _table1(sc, g, tick)
            result.timings[f"{key}/table1"] = time.perf_counter() - t0
            result.table1[key] = t1
            result.files.append(_dump(out / f"table1_{key}.json", t1))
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
            result.files.append(write_csv(out / f"table1_{key}.csv", header, csv_rows))

            bar.set_postfix_str(f"{key}: fig 2")
            t0 = time.perf_counter()
            f2 = _fig2(sc, g, tick)
            result.timings[f"{key}/fig2"] = time.perf_counter() - t0
            result.fig2[key] = f2
            result.files.append(_dump(out / f"fig2_{key}.json", f2))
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
                    out / f"fig2_{key}.csv",
                    cols,
                    [[r[c] if r[c] is not None else "" for c in cols] for r in f2["rows"]],
                )
            )
            fig = plot_certificate_sweep(
                f2["rows"], title=f"{key}: N = {f2['N']}, the certificates of each closed loop"
            )
            result.files += save_figure(fig, out / f"fig2_{key}")

            bar.set_postfix_str(f"{key}: fig 3")
            t0 = time.perf_counter()
            f3, runs = _fig3(sc, g, tick)
            result.timings[f"{key}/fig3"] = time.perf_counter() - t0
            result.fig3[key] = f3
            result.files.append(_dump(out / f"fig3_{key}.json", f3))
            rows = [
                [r["M"], k, p[0], p[1]] for r in f3["runs"] for k, p in enumerate(r["positions"])
            ]
            result.files.append(write_csv(out / f"fig3_{key}.csv", ["M", "k", "px", "py"], rows))
            fig, ax = plt.subplots(figsize=(6.5, 5.5), layout="constrained")
            plot_plane(
                ax,
                runs,
                [f"M = {r['M']} (J = {r['J']:.2f})" for r in f3["runs"]],
                sc.problem.constraints,
                sc.state_names[:2],
            )
            ax.set_title(f"{key}: N = {f3['N']}; circle start, cross end; red: unsafe")
            result.files += save_figure(fig, out / f"fig3_{key}")
            result.checks[key] = _claims(t1, f2)

        from chmpc.baselines.compare import compare, gamma_sweep
        from chmpc.reports.comparison import write_comparison

        sc = scs[0]
        bar.set_postfix_str(f"{sc.name}: comparison")
        t0 = time.perf_counter()
        cmp = compare(sc, g["compare_N"], g["compare_M"], progress=tick)
        cmp.gamma_sweep = gamma_sweep(
            sc, g["compare_N"], max(g["compare_M"]), g["compare_gammas"], progress=tick
        )
        result.files += write_comparison(
            cmp, sc, out, stem=f"compare_{sc.name}", include_times=False
        )
        result.comparison = cmp
        result.timings[f"{sc.name}/comparison"] = time.perf_counter() - t0
        result.solve_times = cmp.times()
    finally:
        bar.close()
    result.files.append(
        _dump(
            out / "timings.json",
            {"parts_s": result.timings, "comparison_solve_times": result.solve_times},
        )
    )
    from chmpc.reports.report import write_report

    result.files.append(write_report(result, scs, g, quick))
    return result
