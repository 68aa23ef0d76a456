"""``chmpc scenarios`` and ``chmpc simulate``."""

from __future__ import annotations

from pathlib import Path
from typing import Any, TextIO

from chmpc.cli.args import (
    PY_TRUST,
    Parser,
    apply_start,
    check_solver,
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


def _cmd_scenarios(args, out: TextIO, info: TextIO) -> int:
    from chmpc.scenarios.builtin import builtin_scenarios

    scs = builtin_scenarios()
    width = max(map(len, scs), default=0)
    for name, desc in scs.items():
        out.write(f"{name:{width}s}  {desc}\n")
    return 0


def _cmd_scenarios_show(args, out: TextIO, info: TextIO) -> int:
    from chmpc.scenarios.builtin import builtin_scenario_text

    text, _ = builtin_scenario_text(args.name)
    out.write(text if text.endswith("\n") else text + "\n")
    return 0


def _cmd_simulate(args, out: TextIO, info: TextIO) -> int:
    from chmpc.scenarios.loader import load_scenario
    from chmpc.simulation.summary import closed_loop_summary

    sc, x0, start_note = apply_start(load_scenario(args.scenario), args)
    check_solver(sc, args.solver)
    N = args.horizon
    M = args.constraint_horizon
    if M is not None and N is None and M > sc.problem.N:
        N = None  # let MPCProblem report M > N with the scenario's N
    ctrl = sc.controller(N, M, args.solver)
    if note := getattr(ctrl, "solver_note", ""):  # before the loop: a long horizon takes time
        info.write(f"  {note}\n")
        info.flush()
    res = sc.simulate(
        max_steps=args.steps,
        on_infeasible=args.on_infeasible,
        seed=args.seed,
        nominal=args.nominal,
        controller=ctrl,
        x0=x0,
    )
    doc = {"scenario": sc.name, **res.to_dict()}
    head, rest = closed_loop_summary(res, f"scenario {sc.name}", paper_note(sc, res.M)).split(
        "\n", 1
    )
    info.write(f"{head}\n{start_note}{rest}")
    write_json(doc, args.json, out)
    if args.out:
        from chmpc.reports.files import write_closed_loop

        paths = write_closed_loop(res, sc, Path(args.out), doc)
        info.write("  wrote " + ", ".join(str(p) for p in paths) + "\n")
    return 0


def add_parsers(sub: Any) -> None:
    """Add ``scenarios`` and ``simulate`` to the subcommands ``sub`` (``parser.add_subparsers(...)``)."""
    sc = sub.add_parser(
        "scenarios",
        help="list the built-in scenarios, or print one's TOML (scenarios show NAME)",
        description="List the built-in scenarios with their descriptions (chmpc scenarios or"
        " chmpc scenarios list), or print the TOML file of one (chmpc scenarios show NAME >"
        " my.toml) as a starting point for your own scenario: every command takes the file"
        " in place of the name. The schema is in docs/scenarios.md.",
    )
    sc.set_defaults(handler=_cmd_scenarios)
    actions = sc.add_subparsers(dest="action", metavar="ACTION", parser_class=Parser)
    actions.add_parser(
        "list", help="list the built-in scenarios (the default)", description="List the"
        " built-in scenarios with their descriptions."
    ).set_defaults(handler=_cmd_scenarios)
    show = actions.add_parser(
        "show",
        help="print a built-in scenario's TOML",
        description="Print the TOML file of a built-in scenario on standard output (redirect"
        " it to a file to start a scenario of your own).",
    )
    show.add_argument("name", metavar="NAME", help="a built-in scenario (chmpc scenarios)")
    show.set_defaults(handler=_cmd_scenarios_show)

    s = sub.add_parser(
        "simulate",
        help="run one closed loop",
        description="Run one closed loop of a scenario and summarise it. " + PY_TRUST,
    )
    scenario_args(s)
    s.add_argument(
        "--steps", type=positive_int, metavar="T", help="step limit (default: the scenario's)"
    )
    solver_arg(s)
    start_args(s)
    uncertainty_args(s)
    s.add_argument(
        "--on-infeasible",
        choices=["raise", "stop", "shifted"],
        help="policy for a failed solve (default: the scenario's, else raise)",
    )
    s.add_argument(
        "--json",
        type=out_path,
        metavar="FILE",
        help="write the result as JSON to FILE ('-' for standard output)",
    )
    s.add_argument(
        "--out",
        type=out_path,
        metavar="DIR",
        help="write result.json, trajectory.csv and trajectory.png to DIR",
    )
    s.set_defaults(handler=_cmd_simulate)
