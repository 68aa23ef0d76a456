"""``chmpc analyze``: a closed loop and its certificates."""

from __future__ import annotations

from typing import Any, TextIO

import numpy as np

from chmpc.cli.args import (
    check_solver,
    fmt,
    paper_note,
    positive_int,
    scenario_args,
    solver_arg,
    uncertainty_args,
    write_json,
)

__all__ = ["add_parsers", "certificate_table"]


def _cmd_analyze(args, out: TextIO, info: TextIO) -> int:
    from chmpc.certificates.analysis import analyze
    from chmpc.scenarios.loader import load_scenario

    sc = load_scenario(args.scenario)
    check_solver(sc, args.solver)
    ctrl = sc.controller(args.horizon, args.constraint_horizon, args.solver)
    res = sc.simulate(
        max_steps=args.steps,
        on_infeasible="stop",
        seed=args.seed,
        nominal=args.nominal,
        controller=ctrl,  # the loop and its certificates share one built QP
    )
    if res.T == 0 and res.failure is not None:  # as simulate: nothing ran, nothing to certify
        from chmpc.errors import InfeasibleError

        f = res.failure
        raise InfeasibleError(
            f"{res.controller}: solve failed at step 0 ({f['status']}) at state x ="
            f" {np.array2string(np.asarray(f['state']), precision=6, separator=', ')}:"
            " no closed loop to analyze",
            step=0,
            state=f["state"],
            status=str(f["status"]),
        )
    cert = analyze(ctrl, res, samples=args.samples)
    doc = {"scenario": sc.name, **res.to_dict(), **cert.to_dict()}
    info.write(
        f"scenario {sc.name}: N={res.N} M={res.M}{paper_note(sc, res.M)} solver={res.solver}\n"
    )
    info.write(
        f"  closed loop: status {res.status}, {res.T} steps, J = {fmt(res.J)},"
        f" V_N(x0) = {fmt(res.open_loop_value)}\n"
    )
    if res.T and res.status != "ok":  # J is a truncated sum: say what the bounds are about
        info.write(
            f"  the loop did not converge ({res.status}): J and the bounds below are over the"
            f" {res.T} step(s) it ran, not an infinite-horizon cost\n"
        )
    if not res.is_nominal:
        from chmpc.cli.simulate import uncertainty_lines

        info.write(uncertainty_lines(res))
    info.write(certificate_table(cert, nonlinear=not hasattr(ctrl, "qp")))
    write_json(doc, args.json, out)
    return 0


def _status(applies: bool, is_certificate: bool, check: bool | None, nonlinear: bool) -> str:
    """The status column: what the row establishes, in words."""
    if not applies:
        return "not claimed"
    if not is_certificate:  # an estimate: say whether its own conclusion held on this loop
        return "estimate, fails" if check is False else "estimate"
    return "certified*" if nonlinear else "certified"


def _headline(cert, nonlinear: bool) -> list[str]:
    """What a user asks first: how large J may be, and how far above the optimum."""
    J = cert.J
    star = " (* if IPOPT's local optima are global)" if nonlinear else ""
    out = []
    best = []
    sharp = cert.per_inequality
    if sharp is not None and sharp.applies and sharp.is_certificate and sharp.bound is not None:
        best.append(
            (
                sharp.bound,
                f"Theorem 1 with one bound per inequality (alpha = {fmt(sharp.alpha, '.6g')}, M' = {sharp.M_eff})",
            )
        )
    if cert.theorem_applies and cert.is_certificate and cert.bound is not None:
        best.append(
            (
                cert.bound,
                f"Theorem 1 in the paper's form (alpha = {fmt(cert.alpha, '.4g')}, M' = {cert.M_eff})",
            )
        )
    post = cert.a_posteriori
    if post is not None and post.applies and post.bound is not None:
        best.append((post.bound, f"the a-posteriori alpha = {fmt(post.alpha, '.6g')}"))
    if best and J is not None:
        b, why = min(best, key=lambda t: t[0])
        out.append(
            f"  certified: the closed-loop cost is at most {fmt(b, '.6g')} (J = {fmt(J)}), by {why}{star}"
        )
    elif J is not None:
        out.append("  certified: no bound on the closed-loop cost (see the reasons below)")
    brk = cert.bracket
    if brk is not None and brk.applies:
        pct = 100.0 * (brk.ratio - 1.0)
        out.append(
            f"  certified: J is at most {pct:.3g}% above the infinite-horizon optimum V_inf(x0),"
            f" because V_N^full(x0) = {fmt(brk.V_full, '.6g')} <= V_inf(x0){star}"
        )
    return out


def certificate_table(cert, nonlinear: bool = False) -> str:
    """The certificates of one closed loop side by side, as text (what ``analyze`` prints).

    Leads with what they certify in a user's words; the table keeps the proof's vocabulary.
    ``nonlinear``: the loop is the NLP path's, whose certificates assume that the local optima
    IPOPT found are global (marked ``*``).
    """
    kind = "certificate" if cert.is_certificate else "estimate"
    Mp = "-" if cert.M_eff is None else f"M' = {cert.M_eff}, Ñ' = {cert.N_tilde}"
    rows = []
    sharp = cert.per_inequality
    if sharp is not None:
        form = "per step" if sharp.form == "per step" else "per row of the matrix"
        where = f"; smallest alpha_k at step {sharp.argmin}" if sharp.argmin is not None else ""
        rows.append(
            (
                f"Theorem 1, one bound per inequality ({cert.samples} set, {kind})",
                fmt(sharp.alpha, ".6g"),
                fmt(sharp.bound, ".6g"),
                _status(sharp.applies, sharp.is_certificate, sharp.alpha_J_le_VN, nonlinear),
                f"({sharp.reason})"
                if not sharp.applies
                else f"constants {form}; M' = {sharp.M_eff}{where}",
            )
        )
    thm_detail = (
        f"({cert.bound_reason})"
        if not cert.theorem_applies
        else f"beta = {fmt(cert.beta, '.6g')} at {_where(cert.beta_at)}; {Mp}"
    )
    if cert.theorem_applies and cert.alpha_J_le_VN is False:
        thm_detail += "; alpha J > V_N(x0) on this loop: the estimate is wrong here"
    rows.append(
        (
            f"Theorem 1, the paper's one beta ({cert.samples} set, {kind})",
            fmt(cert.alpha, ".4g"),
            fmt(cert.bound, ".6g"),
            _status(cert.theorem_applies, cert.is_certificate, cert.alpha_J_le_VN, nonlinear),
            thm_detail,
        )
    )
    post = cert.a_posteriori
    if post is not None:
        rows.append(
            (
                "a posteriori alpha (certificate)",
                fmt(post.alpha, ".6g"),
                fmt(post.bound, ".6g"),
                _status(post.applies, True, post.alpha_J_le_VN, nonlinear),
                f"({post.reason})"
                if not post.applies
                else f"smallest decrease ratio at step {post.argmin}",
            )
        )
    brk = cert.bracket
    if brk is not None:
        if brk.applies:
            detail = (
                f"J / V_N^full(x0) = {fmt(brk.ratio, '.8g')} with V_N^full(x0) ="
                f" {fmt(brk.V_full, '.6g')} <= V_inf(x0)"
            )
            if brk.clipped is not None:
                detail += f" (computed {brk.clipped:.10g} < 1 from the tail of J: shown as 1)"
        else:
            detail = f"({brk.reason})"
        rows.append(
            (
                "bracket on the infinite-horizon optimum (certificate)",
                "-",
                "-",
                _status(brk.applies, True, None, nonlinear),
                detail,
            )
        )
    w = max(len(r[0]) for r in rows)
    lines = _headline(cert, nonlinear)
    lines.append(f"  {'':{w}s}  {'alpha':>9s}  {'bound on J':>11s}  {'status':15s}  detail")
    lines += [f"  {a:{w}s}  {b:>9s}  {c:>11s}  {d:15s}  {e}" for a, b, c, d, e in rows]
    if nonlinear:
        lines.append(
            "  * NLP path: these certificates assume that the local optima IPOPT found are"
            " global (a nonconvex problem may have others); docs/nonlinear.md"
        )
    adm = cert.admissible
    if adm is not None:
        lines.append(f"  admissible M' for Theorem 1: {_span(adm.values)} ({adm.reason})")
    n_cf = sum(e["how"] == "closed form" for e in cert.excluded)
    if cert.excluded:
        lines.append(
            f"  {len(cert.excluded)} entr{'y' if len(cert.excluded) == 1 else 'ies'} at"
            f" {cert.excluded_samples} state(s) not taken from the solver (denominator below"
            f" tolerance): {n_cf} in closed form near the origin, {cert.uncovered} uncovered"
        )
    if cert.beta_trajectory is not None and cert.samples != "trajectory":
        lines.append(
            f"  beta over the closed-loop states only (the paper's estimate): {fmt(cert.beta_trajectory, '.6g')}"
        )
    return "\n".join(lines) + "\n"


def _where(at: dict | None) -> str:
    if not at:
        return "-"
    return f"({at['condition']}, n = {at['n']}) at {at['state']}"


def _span(values: tuple[int, ...]) -> str:
    if not values:
        return "none"
    return f"{values[0]}..{values[-1]}" if len(values) > 1 else str(values[0])


def add_parsers(sub: Any) -> None:
    """Add ``analyze`` to the subcommands ``sub`` (``parser.add_subparsers(...)``)."""
    a = sub.add_parser(
        "analyze",
        help="closed loop plus its certificates (Theorem 1, a posteriori, optimum bracket)",
    )
    scenario_args(a)
    a.add_argument(
        "--steps", type=positive_int, metavar="T", help="step limit (default: the scenario's)"
    )
    solver_arg(a)
    uncertainty_args(a)
    a.add_argument(
        "--samples",
        choices=["proof", "predicted", "trajectory"],
        default="proof",
        help="what beta is taken over: exactly the inequalities the proof of Theorem 1 uses"
        " along the loop (default, a certificate), every condition at the closed-loop and"
        " predicted states (a certificate, more conservative), or at the closed-loop states only"
        " (the paper's estimate, not a certificate)",
    )
    a.add_argument(
        "--json", metavar="FILE", help="write the result as JSON to FILE ('-' for standard output)"
    )
    a.set_defaults(handler=_cmd_analyze)
