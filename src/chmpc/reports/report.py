"""``report.md`` of the paper reproduction (see :mod:`chmpc.reports.reproduce`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from chmpc._version import __version__
from chmpc.reports.claims import FAILS, HOLDS, NOT_CHECKED, count_verdicts
from chmpc.reports.files import write_text

__all__ = ["claims_summary", "write_report"]


def _f(v: float | None, spec: str = ".4f") -> str:
    return "–" if v is None else format(v, spec)


def _matrix(mat: np.ndarray) -> str:
    if mat.shape[0] == mat.shape[1] and np.allclose(mat, np.diag(np.diag(mat))):
        return "diag(" + ", ".join(f"{v:g}" for v in np.diag(mat)) + ")"
    return "[" + "; ".join(" ".join(f"{v:g}" for v in row) for row in mat) + "]"


def _table1_md(t1: dict) -> list[str]:
    J = {(r["N"], r["M"]): r for r in t1["rows"]}
    head = (
        "| N | "
        + " | ".join("M = 0 (no state constraints)" if m == 0 else f"M = {m}" for m in t1["M"])
        + " |"
    )
    lines = [head, "|" + "---|" * (len(t1["M"]) + 1)]
    for N in t1["N"]:
        cells = []
        for M in t1["M"]:
            r = J[N, M]
            if r["status"] == "N.A.":
                cells.append("N.A.")
            elif r["J"] is None:
                cells.append(f"{r['status']} (T={r['steps']})")
            else:
                cells.append(f"{r['J']:.4f}")
        lines.append(f"| {N} | " + " | ".join(cells) + " |")
    return lines


def _unconstrained_note(t1: dict, sc) -> list[str]:
    """Why the unconstrained column (M = 0) costs more than the constrained ones, where it does."""
    J = {(r["N"], r["M"]): r for r in t1["rows"]}
    box = sc.problem.constraints.inputs
    u_bound = None
    if box is not None:
        u_bound = float(np.min(np.minimum(-box.lower, box.upper)))
    L = []
    for N in t1["N"]:
        free = J.get((N, 0))
        rest = [
            J[N, m]["J"] for m in t1["M"] if m >= 1 and J.get((N, m)) and J[N, m]["J"] is not None
        ]
        if free is None or free["J"] is None or not rest or free["J"] <= max(rest):
            continue
        umax = free.get("max_abs_input")
        sat = (
            ""
            if umax is None or u_bound is None or not np.isfinite(u_bound)
            else (
                f"; its inputs stay far from their bound (largest |u| = {umax:.3g} against"
                f" {u_bound:g}), so this is not input saturation"
                if umax < 0.95 * u_bound
                else f"; its inputs reach their bound ({umax:.3g} of {u_bound:g})"
            )
        )
        horizon = (
            f"{N} steps = {N * sc.problem.system.dt:g} s" if sc.problem.system.dt else f"{N} steps"
        )
        L.append(
            f"At N = {N} the unconstrained loop costs more (J = {free['J']:.4f}) than every"
            f" constrained one ({min(rest):.4f} .. {max(rest):.4f}): with a short horizon"
            f" ({horizon}) and no terminal cost its plan sees too little of the future to brake"
            f" early{sat}: the initial velocity carries the state far out, through the unsafe"
            f" set (smallest barrier value {_f(free.get('min_barrier'), '.3g')}), before it turns"
            " back. The CBF conditions stop the constrained loops at the barrier, nearer the"
            " origin, which here is cheaper."
        )
    return ["", *L] if L else []


def _fit_label(sens: dict | None, stem: str) -> list[str]:
    """What the fitted set is and is not, and how fragile it is (the sensitivity table)."""
    L = [
        "- **A fit, not the paper's setting.** Six numbers (dt, four weights of Q, R, and the"
        " scale of the terminal weight) were fitted to a table with few independent features."
        " The set reads the paper's problem (4) literally (`convention = \"paper\"`: the"
        " constraints span one step more than chmpc's reading), adds a terminal weight"
        " P = 4.22 x DARE(A, B, Q, R) that the paper says it does not use, and has a sampling"
        " time that is not a round number. It shows that chmpc's controller can produce the"
        " paper's Table 1; it is no evidence about the paper's own parameters.",
    ]
    if not sens:
        return L
    dts = sens["dts"]
    head = " | ".join(f"dt = {dt:.6g} s" for dt in dts)
    L += [
        "",
        f"**Fragile** (`sensitivity_{stem}.json`): J at the fitted dt = {sens['dt']:.8g} s and at"
        " nearby sampling times, every other number kept (the terminal weight too); a change is"
        " relative to the fitted J.",
        "",
        f"| N | N - Ñ (paper) | J at the fitted dt | {head} |",
        "|---|---|---|" + "---|" * len(dts),
    ]
    for r in sens["rows"]:
        cells = []
        for k in range(len(dts)):
            c = r[f"dt{k}"]
            if c["J"] is None:
                cells.append(f"{c['status']}")
            elif c["change"] is None:
                cells.append(f"{c['J']:.4f}")
            else:
                cells.append(f"{c['J']:.4f} ({100 * c['change']:+.2f} %)")
        base = "–" if r["J"] is None else f"{r['J']:.4f}"
        L.append(f"| {r['N']} | {r['M_paper']} | {base} | " + " | ".join(cells) + " |")
    return L


def _fig2_md(f2: dict) -> list[str]:
    """The certificates of each closed loop of Fig. 2, side by side."""
    lines = [
        "| M | J | V_N(x0) | Theorem 1, proof set: M', beta, alpha, bound | predicted states:"
        " beta, alpha | trajectory only (estimate): beta, alpha | one bound per inequality:"
        " M', alpha, bound | a posteriori: alpha, bound | J / V_N^full(x0) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in f2["rows"]:
        thm = (
            f"M' = {_f(r['M_eff'], 'd')}, {_f(r['beta'])}, {_f(r['alpha'], '.4g')},"
            f" {_f(r['bound'])}"
        )
        lines.append(
            f"| {r['M']} | {_f(r['J'])} | {_f(r['V_N_x0'])} | {thm} |"
            f" {_f(r['beta_predicted'])}, {_f(r['alpha_predicted'], '.4g')} |"
            f" {_f(r['beta_trajectory'])}, {_f(r['alpha_trajectory'], '.4g')} |"
            f" M' = {_f(r.get('M_eff_sharp'), 'd')}, {_f(r.get('alpha_sharp'), '.6g')},"
            f" {_f(r.get('bound_sharp'))} |"
            f" {_f(r['alpha_post'], '.4g')}, {_f(r['bound_post'])} | {_f(r['ratio_full'])} |"
        )
    return lines


def _fig2_certified(f2: dict) -> list[str]:
    """Which M each certificate certifies, in words."""

    def ms(key: str) -> str:
        vals = [r["M"] for r in f2["rows"] if r.get(key) is not None]
        return _ranges(vals) if vals else "none"

    return [
        f"- Theorem 1 with the proof's sample set certifies M in {ms('bound')};"
        f" with the predicted states (a superset; computed at M in"
        f" {_ranges([r['M'] for r in f2['rows'] if r.get('solves_predicted') is not None]) or 'none'})"
        f" M in {ms('bound_predicted')};"
        f" the trajectory-only estimate claims M in {ms('bound_trajectory')} (an estimate only).",
        f"- Theorem 1 with one bound per inequality (the same proof, each inequality with its own"
        f" constant, per step; docs/theory.md, Lemma 3) certifies M in {ms('bound_sharp')}.",
        f"- The a-posteriori alpha certifies M in {ms('bound_post')}.",
        f"- The bracket J / V_N^full(x0) bounds the suboptimality against the infinite-horizon"
        f" optimum for M in {ms('ratio_full')}.",
    ]


def _ranges(vals: list[int]) -> str:
    """``[1, 2, 3, 5]`` -> ``"1-3, 5"``."""
    out, start, prev = [], None, None
    for v in sorted(vals):
        if start is None:
            start = prev = v
        elif v == prev + 1:
            prev = v
        else:
            out.append(f"{start}" if start == prev else f"{start}-{prev}")
            start = prev = v
    if start is not None:
        out.append(f"{start}" if start == prev else f"{start}-{prev}")
    return ", ".join(out)


def claims_summary(checks: list[dict[str, Any]]) -> str:
    """``"2 hold, 3 fail, 3 not checked (of 8 claims)"`` for a list of checked claims."""
    n = count_verdicts(checks)
    return (
        f"{n[HOLDS]} hold, {n[FAILS]} fail, {n[NOT_CHECKED]} not checked (of {len(checks)} claims)"
    )


def _claims_md(checks: list[dict[str, Any]], quick: bool) -> list[str]:
    mark = {HOLDS: "yes", FAILS: "**no**", NOT_CHECKED: "not checked"}
    L = [
        claims_summary(checks)
        + ". A claim is *not checked* where it says nothing here (it is vacuous) or where some"
        " of its points gave no value"
        + (" or are not in the quick grid: run without `--quick` to decide it." if quick else "."),
        "",
        "| claim | holds here | detail |",
        "|---|---|---|",
    ]
    for c in checks:
        L.append(f"| {c['claim']} | {mark[c['verdict']]} | {c['detail']} |")
    return L


def _comparison_claims(cmp) -> list[str]:
    rows = {r["name"]: r for r in cmp.rows}
    mpc = [r for r in cmp.rows if r["name"].startswith("MPC-CBF")]
    filt = next(r for r in cmp.rows if r["name"].startswith("CBF-QP"))
    L = ["The paper's claims about the alternatives, on this example:", ""]
    best_mpc = min(
        (r for r in mpc if r["status"] == "ok"), key=lambda r: r["closed_loop_cost"], default=None
    )
    if best_mpc is not None and filt["status"] == "ok" and mpc[0]["status"] == "ok":
        gap = 100.0 * (filt["closed_loop_cost"] / best_mpc["closed_loop_cost"] - 1.0)
        L.append(
            f"- *A constraint horizon mitigates the myopia of the one-step CBF-QP filter*: the filter's J ="
            f" {filt['closed_loop_cost']:.4f} is {gap:.1f}% above the best constraint-horizon MPC"
            f" ({best_mpc['name']}, J = {best_mpc['closed_loop_cost']:.4f}); the MPC with M = 1 is as myopic"
            f" as the filter (J = {mpc[0]['closed_loop_cost']:.4f})."
        )
    hard = [r for n, r in rows.items() if n.startswith("CLF-CBF QP hard")]
    bad = [r for r in hard if r["status"] == "infeasible"]
    if hard:
        L.append(
            "- *The MPC resolves CLF-CBF compatibility issues*: "
            + (
                ", ".join(f"{r['name']} became infeasible at step {r['failure_step']}" for r in bad)
                if bad
                else "no hard CLF-CBF program became infeasible here"
            )
            + "; every constraint-horizon MPC stayed feasible"
            + (" and converged." if all(r["status"] == "ok" for r in mpc) else ".")
        )
    dc = [r for r in cmp.rows if r["name"].startswith("MPC-DC") and r["status"] != "ok"]
    if dc:
        L.append(
            "- *CBF constraints keep short horizons recursively feasible, distance constraints do not*: "
            + ", ".join(f"{r['name']} became infeasible at step {r['failure_step']}" for r in dc)
            + "."
        )
    L.append("")
    return L


def _intro_md(scenarios, quick: bool) -> list[str]:
    """The report's title, how it was made and the conventions it follows."""
    return [
        '# Reproduction of "Constraint Horizon in Model Predictive Control"',
        "",
        f"Generated by chmpc {__version__} with `chmpc reproduce{' --quick' if quick else ''}`."
        + (
            " **Quick mode: reduced grid (CI smoke run); run without `--quick` for the full results.**"
            if quick
            else ""
        ),
        "",
        "Conventions (see `docs/theory.md`): the constraint horizon M = N - Ñ constrains the successor states"
        " x(1) .. x(M); a CBF condition at step i couples x(i) and x(i+1) for i = 0 .. M-1; inputs are"
        " constrained at every step. The closed loop runs until a stage cost falls below the scenario's"
        " tolerance; J is the sum of the stage costs.",
        "",
        "**The paper does not state the sampling time dt, the weights Q and R or the simulation length,"
        f" and its numbers cannot be matched from its text.** chmpc uses {len(scenarios)} parameter"
        " sets, each a built-in scenario that says which phenomenon it shows; each is reported in"
        " full below.",
        "",
    ]


def _parameter_set_md(result, sc, key: str, stem: str, quick: bool) -> list[str]:
    """One parameter set's section: its setting, Table 1, Fig. 2, Fig. 3 and the claims."""
    L: list[str] = []
    t1, f2, f3 = result.table1[key], result.fig2[key], result.fig3[key]
    prob = sc.problem
    L += [
        f"## Parameter set `{key}`",
        "",
        f"{sc.description}.",
        "",
        f"- dt = {prob.system.dt:g} s, Q = {_matrix(prob.cost.Q)}, R = {_matrix(prob.cost.R)}"
        + ("" if prob.cost.P is None else f", terminal weight P = {_matrix(prob.cost.P)}")
        + (
            " (FITTED to the paper's Table 1 by a search over the unstated parameters; not"
            " the paper's stated setting)"
            if sc.convention == "paper"
            else " (chosen by chmpc; not in the paper)"
        ),
        f"- x(0) = [{', '.join(f'{v:g}' for v in sc.x0)}], gamma = {prob.constraints.barriers[0].gamma:g},"
        f" step limit {sc.max_steps}, convergence tolerance l(x, u) <= {sc.tol:g}",
    ]
    if prob.cost.P is not None:
        L.append(
            "- **The paper states that it uses no terminal cost; this set adds one, so it is a"
            " hypothesis about the paper's experiments, not its text.** The value functions"
            " start from V_0(x) = x'Px."
        )
    if sc.convention == "paper":
        L += _fit_label(result.sensitivity.get(key), stem)
    L += [
        "",
        f"### Table 1: closed-loop cost J (`table1_{stem}.csv`, `.json`)",
        "",
    ]
    if sc.convention == "paper":
        L += [
            "Here M is the paper's N - Ñ in its literal index reading (chmpc's M is"
            " min(M + 1, N)); the M = 0 column is chmpc's M = 0, no state constraint.",
            "",
        ]
    L += _table1_md(t1)
    L += [
        "",
        "M = 0 is a reference column: the same MPC without any state or CBF constraint"
        " (inputs bounded). Where it equals the other columns the state constraints were inactive.",
    ]
    L += _unconstrained_note(t1, sc)
    L += [
        "",
        f"### Fig. 2: certificate at N = {f2['N']} (`fig2_{stem}.png`, `.svg`, `.csv`, `.json`)",
        "",
        f"![fig2](fig2_{stem}.png)",
        "",
    ]
    L += _fig2_md(f2)
    L += [""] + _fig2_certified(f2)
    L += [
        "",
        "Theorem 1 (proof set): beta is the largest ratio of exactly the inequalities that the proof"
        " of Theorem 1 uses along this closed loop ((7b) with n = N at every x(k); (7b) with n = N-1-j"
        " at the j-th state of the optimal (N-1)-step prediction from x(k+1), and (7a) at its"
        " (M'-1)-th); the theorem is applied with the admissible constraint horizon M' <= min(M, N-1)"
        " that gives the largest alpha. The bound V_N(x0)/alpha is then a certificate for this closed"
        ' loop. "Predicted states" (computed at a few M: it costs about M\'^2 solves a step against'
        " M' for the proof set) takes every condition at the closed-loop and the predicted"
        ' states, a superset (also a certificate, more conservative); "trajectory only" takes beta'
        " over the closed-loop states alone, as the paper does: an estimate, not a certificate. The"
        " a-posteriori alpha = min_k (V_N(x(k)) - V_N(x(k+1))) / l(x(k), u(k)) needs no assumption"
        " (alpha J <= V_N(x0) whenever it is positive). V_N^full(x0) <= V_inf(x0), so J / V_N^full(x0)"
        " bounds the closed loop's suboptimality against the infinite-horizon optimum. What each"
        " assumes and checks: `docs/theory.md`. The paper's figure shows M = 8 .. 19.",
        "",
    ]
    L += [
        f"### Fig. 3: trajectories at N = {f3['N']} (`fig3_{stem}.png`, `.svg`, `.csv`, `.json`)",
        "",
        f"![fig3](fig3_{stem}.png)",
        "",
    ]
    for r in f3["runs"]:
        L.append(
            f"- M = {r['M']}: J = {_f(r['J'])}, {r['steps']} steps ({r['status']}),"
            f" smallest barrier value {_f(r['min_barrier'], '.3g')}"
        )
    L += ["", "### The paper's claims on this parameter set", ""]
    L += _claims_md(result.checks[key], quick)
    L.append("")
    return L


def _comparison_md(result) -> list[str]:
    """The comparison with the usual alternatives (empty when it was not run)."""
    if result.comparison is None:
        return []
    L: list[str] = []
    from chmpc.reports.comparison import comparison_markdown

    stem = result.comparison_stem
    L += comparison_markdown(
        result.comparison,
        {"trajectories": f"{stem}_trajectories.png", "gamma": f"{stem}_gamma.png"},
        heading="##",
        include_times=False,
    )
    L += [
        "",
        f"(Files: `{stem}.csv`, `.json`, `.md`, `{stem}_trajectories.png`, `.svg`, `{stem}_gamma.png`, `.svg`.)",
        "",
    ]
    L += _comparison_claims(result.comparison)
    return L


def _differences_md(result) -> list[str]:
    """Where the results differ from the paper, and why."""
    L: list[str] = []
    L += ["## Where the results differ from the paper, and why", ""]
    for key in result.stems:
        for verdict, head, says in (
            (FAILS, "", "does not hold "),
            (NOT_CHECKED, ", not checked", ""),
        ):
            these = [c for c in result.checks[key] if c["verdict"] == verdict]
            if these:
                L.append(
                    f"- `{key}`{head}: "
                    + "; ".join(f"*{c['claim']}* {says}({c['detail']})" for c in these)
                    + "."
                )
    L += [
        "",
        "- **No numbers can be compared directly.** The paper omits dt, Q, R and the simulation length; the"
        " values here are chmpc's choices, stated in each scenario file.",
        "- **One parameter set does not show everything at once.** The certificate needs a small beta,"
        " i.e. value functions V_n close to the stage cost l(x, mu_n(x)): the closed loop must settle within"
        " few steps relative to the horizon (longer dt, cheaper input). The myopia of a short constraint horizon"
        " needs CBFs that are active on a slow, input-penalised approach. In the parameter sets that chmpc"
        " examined (dt in {0.1, 0.2, 0.3}, Q in {1, 10} per position/velocity, R in {0.1, 1, 10}) the two did"
        " not occur together, so `paper` shows Table 1 and Fig. 3, and `paper-certificate` shows Fig. 2."
        " With `paper` the beta stays above beta*(M) for every M <= 19, so alpha <= 0:"
        " the theorem gives no bound although every closed loop is safe and converges (alpha > 0 is"
        " sufficient, not necessary). With `paper-certificate` beta is about 2.1-2.3 for every M, so alpha > 0"
        " already from M = 5 (beta*(5) = 2.148), not from M = 8 as in the paper's figure; chmpc did not tune"
        " the parameters to move that threshold."
        + (
            " `paper-terminal` adds a terminal weight P = 10 Q, which the paper says it does not"
            " use: with it Table 1 has the structure the paper reports (J nearly flat in N for"
            " M >= 3, M = 1 about 10% costlier), but beta stays above beta*(M), so there is no"
            " bound; it is a hypothesis about the paper's experiments, not a reading of its text."
            if "paper-terminal" in result.stems
            else ""
        ),
        "- **Beta along the trajectory is an estimate, not a certificate.** The paper takes beta over the"
        " closed-loop states. The proof of Theorem 1, however, applies Assumption 1 also at the states of the"
        " optimal (N-1)-step predictions from every x(k+1) (the induction of Lemma 2 runs down that"
        " prediction), and chmpc's test suite contains a closed loop where the trajectory-only beta gives"
        " alpha > 0 although alpha J > V_N(x(0)). chmpc's certificate takes beta over exactly the"
        " inequalities the proof uses; all three are reported. None certifies starts other than x(0); a"
        " beta over finitely many samples of a set (`chmpc certify-set`) is an estimate for that set, not a"
        " guarantee, and the paper's example set is not control invariant (at x = [0, -0.5/9, 0, -2],"
        " inside it, every problem with M >= 1 is infeasible). Near the origin, where the ratios are 0/0,"
        " they are evaluated in closed form from the Riccati recursion where no constraint is active;"
        " an entry that cannot be evaluated is counted as uncovered and voids the certificate.",
        "- **Index convention.** The paper's literal index range would constrain M + 1 predicted states; chmpc"
        " constrains M, following the paper's own value-function recursion (see `docs/theory.md`).",
        "",
        "Timings of each part are in `timings.json` (not in this report, so that the report is deterministic).",
        "",
    ]
    return L


def write_report(result, scenarios, g: dict[str, Any], quick: bool) -> Path:
    """Write ``report.md`` into ``result.out`` and return its path."""
    L = _intro_md(scenarios, quick)
    for sc, (key, stem) in zip(scenarios, result.stems.items(), strict=True):
        L += _parameter_set_md(result, sc, key, stem, quick)
    L += _comparison_md(result)
    L += _differences_md(result)
    path = Path(result.out) / "report.md"
    write_text(path, "\n".join(L))
    return path
