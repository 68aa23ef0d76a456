"""``chmpc compare``: the MPC against its alternatives."""

from __future__ import annotations

from pathlib import Path
from typing import Any, TextIO

from chmpc.cli.args import fmt, positive_int, scenario_args, write_json

__all__ = ["add_parsers"]


def _cmd_compare(args, out: TextIO, info: TextIO) -> int:
    from chmpc.baselines.compare import compare, gamma_sweep
    from chmpc.reports.comparison import write_comparison
    from chmpc.scenarios.loader import load_scenario

    sc = load_scenario(args.scenario)
    cmp = compare(
        sc, args.horizon, args.constraint_horizon, clf_rates=args.clf_rate, max_steps=args.steps
    )
    if args.gamma_sweep:
        M = args.constraint_horizon[0] if args.constraint_horizon else None
        cmp.gamma_sweep = gamma_sweep(sc, args.horizon, M, max_steps=args.steps)
    info.write(f"scenario {sc.name}: N={cmp.N}, M in {list(cmp.Ms)}\n")
    info.write(
        f"  {'controller':34s} {'status':10s} {'J':>10s} {'margin':>9s} {'steps':>6s} {'inf/rel':>8s}"
        f" {'max|u|':>7s} {'median':>9s} {'p90':>9s}\n"
    )
    for r in cmp.rows:
        med = (
            "n/a" if r["solve_time_median_s"] is None else f"{r['solve_time_median_s'] * 1e6:.1f}us"
        )
        p90 = "n/a" if r["solve_time_p90_s"] is None else f"{r['solve_time_p90_s'] * 1e6:.1f}us"
        info.write(
            f"  {r['name']:34s} {r['status']:10s} {r['closed_loop_cost']:10.4f} {fmt(r['min_barrier'], '9.4g')}"
            f" {r['steps']:6d} {r['infeasible_steps']:>3d}/{r['relaxed_steps']:<4d} {r['max_abs_input']:7.3f}"
            f" {med:>9s} {p90:>9s}\n"
        )
    best = cmp.lowest_cost()
    if best is not None:
        info.write(
            f"  lowest cost among safe, converged loops: {best['name']} (J = {best['closed_loop_cost']:.4f})\n"
        )
    write_json(cmp.to_dict(), args.json, out)
    if args.out:
        files = write_comparison(cmp, sc, Path(args.out))
        info.write("  wrote " + ", ".join(str(p) for p in files) + "\n")
    return 0


def add_parsers(sub: Any) -> None:
    """Add ``compare`` to the subcommands ``sub`` (``parser.add_subparsers(...)``)."""
    c = sub.add_parser("compare", help="compare with the one-step and full-horizon alternatives")
    scenario_args(c, several_M=True)
    c.add_argument(
        "--clf-rate",
        type=float,
        nargs="+",
        default=[0.1, 0.5],
        metavar="LAM",
        help="CLF decrease rates of the CLF-CBF programs (default: 0.1 0.5)",
    )
    c.add_argument(
        "--steps", type=positive_int, metavar="T", help="step limit (default: the scenario's)"
    )
    c.add_argument("--gamma-sweep", action="store_true", help="also sweep gamma in 0.1 .. 1.0")
    c.add_argument("--out", metavar="DIR", help="write compare.csv/.json/.md and figures to DIR")
    c.add_argument(
        "--json",
        metavar="FILE",
        help="write the comparison as JSON to FILE ('-' for standard output)",
    )
    c.set_defaults(handler=_cmd_compare)
