"""``chmpc analyze``: a closed loop and its certificates."""

from __future__ import annotations

from typing import Any, TextIO

from chmpc.cli.args import (
    check_solver,
    fmt,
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
    cert = analyze(ctrl, res, samples=args.samples)
    doc = {"scenario": sc.name, **res.to_dict(), **cert.to_dict()}
    info.write(f"scenario {sc.name}: N={res.N} M={res.M} solver={res.solver}\n")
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
    info.write(certificate_table(cert))
    write_json(doc, args.json, out)
    return 0


def certificate_table(cert) -> str:
    """The certificates of one closed loop side by side, as text (what ``analyze`` prints)."""
    kind = "certificate" if cert.is_certificate else "estimate"
    Mp = "-" if cert.M_eff is None else f"M' = {cert.M_eff}, Ñ' = {cert.N_tilde}"
    rows = []
    thm_detail = cert.bound_reason or (
        f"beta = {fmt(cert.beta, '.6g')} at {_where(cert.beta_at)}; alpha J <= V_N(x0): yes"
        if cert.alpha_J_le_VN
        else f"beta = {fmt(cert.beta, '.6g')} at {_where(cert.beta_at)}"
    )
    rows.append(
        (
            f"Theorem 1, {cert.samples} set ({kind}; {Mp})",
            fmt(cert.alpha, ".4g"),
            fmt(cert.bound, ".6g"),
            "yes" if cert.theorem_applies else "no",
            thm_detail,
        )
    )
    post = cert.a_posteriori
    if post is not None:
        rows.append(
            (
                "a posteriori alpha (certificate)",
                fmt(post.alpha, ".4g"),
                fmt(post.bound, ".6g"),
                "yes" if post.applies else "no",
                post.reason or f"smallest decrease ratio at step {post.argmin}",
            )
        )
    brk = cert.bracket
    if brk is not None:
        rows.append(
            (
                "bracket J / V_N^full(x0) (certificate)",
                fmt(brk.ratio, ".4g"),
                "-",
                "yes" if brk.applies else "no",
                brk.reason
                or f"V_N^full(x0) = {fmt(brk.V_full, '.6g')} <= V_inf(x0): J is at most"
                f" {fmt(brk.ratio, '.4g')} x the infinite-horizon optimum",
            )
        )
    w = max(len(r[0]) for r in rows)
    lines = [f"  {'':{w}s}  {'alpha':>9s}  {'bound on J':>11s}  {'holds':5s}  detail"]
    lines += [f"  {a:{w}s}  {b:>9s}  {c:>11s}  {d:5s}  {e}" for a, b, c, d, e in rows]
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
