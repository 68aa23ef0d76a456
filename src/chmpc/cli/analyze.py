"""``chmpc analyze``: a closed loop and its certificates."""

from __future__ import annotations

from typing import Any, TextIO

import numpy as np

from chmpc.cli.args import (
    PY_TRUST,
    apply_start,
    check_solver,
    fmt,
    out_path,
    paper_note,
    positive_int,
    scenario_args,
    solver_arg,
    start_args,
    uncertainty_args,
    write_json,
)

__all__ = ["add_parsers"]


def _cmd_analyze(args, out: TextIO, info: TextIO) -> int:
    from chmpc.certificates.analysis import analyze
    from chmpc.scenarios.loader import load_scenario

    if args.plot:  # before any work: the figure's format is its suffix
        from chmpc.reports.certificate_figure import check_figure_path

        check_figure_path(args.plot, "--plot")
    sc, x0, start_note = apply_start(load_scenario(args.scenario), args)
    check_solver(sc, args.solver)
    ctrl = sc.controller(args.horizon, args.constraint_horizon, args.solver)
    res = sc.simulate(
        max_steps=args.steps,
        on_infeasible="stop",
        seed=args.seed,
        nominal=args.nominal,
        controller=ctrl,  # the loop and its certificates share one built QP
        x0=x0,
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
        + start_note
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
        from chmpc.simulation.summary import uncertainty_lines

        info.write(uncertainty_lines(res))
    info.write(cert.summary())
    write_json(doc, args.json, out)
    if args.plot:
        from chmpc.reports.certificate_figure import write_certificate_figure

        path = write_certificate_figure(res, cert, args.plot, title=f"scenario {sc.name}")
        info.write(f"  wrote {path}\n")
    return 0


def add_parsers(sub: Any) -> None:
    """Add ``analyze`` to the subcommands ``sub`` (``parser.add_subparsers(...)``)."""
    a = sub.add_parser(
        "analyze",
        help="closed loop plus its certificates (Theorem 1, a posteriori, optimum bracket)",
        description="Run one closed loop of a scenario (as chmpc simulate) and compute what"
        " certifies its cost: Theorem 1 of the paper (beta over the inequalities its proof"
        " uses, in the paper's form and with one bound per inequality), the a-posteriori"
        " alpha of the decrease of V_N along the loop, and the bracket J / V_N^full(x0) on the"
        " infinite-horizon optimum. Prints what is certified first, then the table; --plot"
        " draws the decrease of V_N against alpha l and the bounds. What each certificate"
        " means: docs/theory.md. " + PY_TRUST,
    )
    scenario_args(a)
    a.add_argument(
        "--steps", type=positive_int, metavar="T", help="step limit (default: the scenario's)"
    )
    solver_arg(a)
    start_args(a)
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
    a.add_argument(
        "--plot",
        type=out_path,
        metavar="FILE",
        help="draw the decrease of V_N along the loop against alpha l, and the bounds on J, to"
        " FILE (.png, .svg or .pdf; only that file is written, its folder must exist)",
    )
    a.set_defaults(handler=_cmd_analyze)
