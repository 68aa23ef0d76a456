"""``chmpc compare``: the MPC against its alternatives."""

from __future__ import annotations

from pathlib import Path
from typing import Any, TextIO

from chmpc.cli.args import (
    PY_TRUST,
    nonneg_int,
    out_path,
    positive_int,
    scenario_args,
    uncertainty_note,
    write_json,
)
from chmpc.errors import ConfigurationError

__all__ = ["add_parsers"]


def _cmd_compare(args, out: TextIO, info: TextIO) -> int:
    from chmpc.baselines.compare import compare, gamma_sweep
    from chmpc.baselines.summary import comparison_table
    from chmpc.reports.comparison import write_comparison
    from chmpc.scenarios.loader import load_scenario

    sc = load_scenario(args.scenario)
    cmp = compare(
        sc,
        args.horizon,
        args.constraint_horizon,
        clf_rates=args.clf_rate,
        max_steps=args.steps,
        forms=args.cbf_form or (),
        penalty=args.omega_penalty,
    )
    if args.gamma_M is not None and not args.gamma_sweep:
        raise ConfigurationError("--gamma-M: only with --gamma-sweep")
    if args.gamma_sweep:
        M = args.gamma_M if args.gamma_M is not None else max(cmp.Ms)
        if M > cmp.N:
            raise ConfigurationError(f"--gamma-M: must satisfy M <= N = {cmp.N}, got {M}")
        cmp.gamma_sweep = gamma_sweep(sc, cmp.N, M, max_steps=args.steps)
    info.write(comparison_table(cmp, note=uncertainty_note(sc, used=False)))
    write_json(cmp.to_dict(), args.json, out)
    if args.out:
        files = write_comparison(cmp, sc, Path(args.out))
        info.write("  wrote " + ", ".join(str(p) for p in files) + "\n")
    return 0


def add_parsers(sub: Any) -> None:
    """Add ``compare`` to the subcommands ``sub`` (``parser.add_subparsers(...)``)."""
    c = sub.add_parser(
        "compare",
        help="compare with the one-step and full-horizon alternatives",
        description="Run the constraint-horizon MPC and its alternatives (CBF-QP filter,"
        " CLF-CBF programs, full-horizon MPC-CBF, MPC-DC) from the scenario's start. " + PY_TRUST,
    )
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
    c.add_argument(
        "--cbf-form",
        choices=("relaxed", "higher_order"),
        nargs="+",
        metavar="FORM",
        help="also run the MPC with the scenario's CBFs relaxed (omega per step) or of order 2"
        " (docs/cbf_forms.md), at each -M",
    )
    c.add_argument(
        "--omega-penalty",
        type=float,
        default=1.0,
        metavar="P",
        help="penalty p of the relaxed decay rate (default: 1.0)",
    )
    c.add_argument(
        "--gamma-sweep",
        action="store_true",
        help="also sweep gamma in 0.1 .. 1.0 (the CBF-QP filter and the MPC with --gamma-M)",
    )
    c.add_argument(
        "--gamma-M",
        type=nonneg_int,
        metavar="M",
        help="constraint horizon of the MPC in the gamma sweep (default: the largest -M, as in"
        " chmpc reproduce)",
    )
    c.add_argument(
        "--out",
        type=out_path,
        metavar="DIR",
        help="write compare.csv/.json/.md and figures to DIR",
    )
    c.add_argument(
        "--json",
        type=out_path,
        metavar="FILE",
        help="write the comparison as JSON to FILE ('-' for standard output)",
    )
    c.set_defaults(handler=_cmd_compare)
