"""``chmpc analyze``: a closed loop and its certificates."""

from __future__ import annotations

from typing import Any, TextIO

from chmpc.cli.args import fmt, positive_int, scenario_args, write_json
from chmpc.linear.backends.registry import SOLVERS

__all__ = ["add_parsers"]


def _cmd_analyze(args, out: TextIO, info: TextIO) -> int:
    from chmpc.certificates.analysis import analyze
    from chmpc.scenarios.loader import load_scenario

    sc = load_scenario(args.scenario)
    ctrl = sc.controller(args.horizon, args.constraint_horizon, args.solver)
    res = sc.simulate(
        args.horizon,
        args.constraint_horizon,
        solver=args.solver,
        max_steps=args.steps,
        on_infeasible="stop",
    )
    cert = analyze(ctrl, res, samples=args.samples)
    doc = {"scenario": sc.name, **res.to_dict(), **cert.to_dict()}
    doc["beta"] = doc.pop("beta_matrix")
    doc["beta_max"] = cert.beta
    doc["excluded_samples"] = cert.excluded
    info.write(
        f"scenario {sc.name}: N={res.N} M={res.M} (Ñ = {res.N - res.M}) solver={res.solver}\n"
        f"  closed loop: status {res.status}, {res.T} steps, J = {fmt(res.J)}, V_N(x0) = {fmt(res.open_loop_value)}\n"
        f"  beta = {fmt(cert.beta)} over {'closed-loop and predicted' if cert.samples == 'predicted' else 'closed-loop'} states (attained on the {cert.beta_argmax_set}"
        f" matrix at (row, sample) {cert.beta_argmax}); trajectory only: {fmt(cert.beta_trajectory)};"
        f" {len(cert.excluded) + len(cert.predicted_excluded)} sample(s) excluded\n"
        f"  alpha = {fmt(cert.alpha)}   stability constraint horizon floor(r)+1 = {fmt(cert.stability_constraint_horizon, 'd')}\n"
    )
    if cert.bound is not None:
        info.write(
            f"  bound J <= V_N(x0)/alpha = {cert.bound:.6g}   (J / bound = {res.J / cert.bound:.4f};"
            f" alpha J <= V_N(x0): {cert.alpha_J_le_VN})\n"
        )
    else:
        info.write(f"  bound: not applicable ({cert.bound_reason})\n")
    write_json(doc, args.json, out)
    return 0


def add_parsers(sub: Any) -> None:
    """Add ``analyze`` to the subcommands ``sub`` (``parser.add_subparsers(...)``)."""
    a = sub.add_parser("analyze", help="closed loop plus the suboptimality certificate")
    scenario_args(a)
    a.add_argument(
        "--steps", type=positive_int, metavar="T", help="step limit (default: the scenario's)"
    )
    a.add_argument("--solver", choices=[*sorted(SOLVERS), "ipopt"], help="solver")
    a.add_argument(
        "--samples",
        choices=["predicted", "trajectory"],
        default="predicted",
        help="states beta is taken over: the closed loop and the predicted states the proof"
        " visits (default, a certificate) or the closed loop only (the paper's estimate)",
    )
    a.add_argument(
        "--json", metavar="FILE", help="write the result as JSON to FILE ('-' for standard output)"
    )
    a.set_defaults(handler=_cmd_analyze)
