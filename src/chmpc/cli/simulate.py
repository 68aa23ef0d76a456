"""``chmpc scenarios`` and ``chmpc simulate``."""

from __future__ import annotations

from pathlib import Path
from typing import Any, TextIO

from chmpc.cli.args import (
    PY_TRUST,
    check_solver,
    fmt,
    out_path,
    paper_note,
    positive_int,
    scenario_args,
    solver_arg,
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


def _us(seconds: float | None) -> str:
    """A solve time in microseconds, or "-" where nothing was measured."""
    return "-" if seconds is None else f"{seconds * 1e6:.1f} us"


def _cmd_simulate(args, out: TextIO, info: TextIO) -> int:
    from chmpc.scenarios.loader import load_scenario

    sc = load_scenario(args.scenario)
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
    )
    doc = {"scenario": sc.name, **res.to_dict()}
    margin = None if res.max_state_violation is None else -res.max_state_violation
    info.write(
        f"scenario {sc.name}: N={res.N} M={res.M}{paper_note(sc, res.M)} solver={res.solver}\n"
        f"  status {res.status} after {res.T} steps (converged: {res.converged})\n"
        f"  closed-loop cost J = {fmt(res.J if res.T else None)}"
        f"   {'V_N(y(0))' if res.measured_states is not None else 'V_N(x0)'} ="
        f" {fmt(res.open_loop_value)}\n"
        f"  smallest barrier value {fmt(res.min_barrier)}"
        f"   smallest state-constraint margin {fmt(margin)} (>= 0: satisfied)\n"
        f"  solve time median {_us(res.solve_time_median)}, p90 {_us(res.solve_time_p90)}\n"
    )
    info.write(uncertainty_lines(res))
    info.write(feature_summary(res))
    if res.failure is not None and res.status == "diverged":
        info.write(f"  stopped: the state diverged at step {res.failure['step']}\n")
    elif res.failure is not None:
        info.write(
            f"  stopped: solve failed at step {res.failure['step']} ({res.failure['status']})\n"
        )
    if res.shifted.any():
        info.write(f"  {int(res.shifted.sum())} step(s) applied a shifted previous plan\n")
    write_json(doc, args.json, out)
    if args.out:
        from chmpc.reports.files import write_closed_loop

        paths = write_closed_loop(res, sc, Path(args.out), doc)
        info.write("  wrote " + ", ".join(str(p) for p in paths) + "\n")
    return 0


def feature_summary(res) -> str:
    """Lines on the tracking error, the steady state and the soft groups of a closed loop."""
    lines = []
    ss = res.steady_state
    if ss is not None and not ss.exact:
        lines.append(f"  set-point not reached exactly: {ss.note}")
    if res.tracking_error is not None:
        what = "outputs" if res.outputs is not None else "states"
        names = res.output_names if res.outputs is not None else res.state_names
        lines.append(
            f"  tracking error ({what} {', '.join(names)}): rms {fmt(res.tracking_error_rms)},"
            f" largest {fmt(res.tracking_error_max)}, at the last step {fmt(res.tracking_error_final)}"
        )
    for name, g in res.soft.items():
        slack = g["slack"]
        top = float(max((v for v in slack if v == v), default=float("nan")))
        viol = g["max_violation"]
        kept = "kept" if viol is not None and viol <= 1e-9 else "violated"
        lines.append(
            f"  soft '{name}': largest slack {fmt(top if top == top else None)}, largest"
            f" violation along the loop {fmt(viol)} ({kept})"
        )
    return "".join(line + "\n" for line in lines)


def uncertainty_lines(res) -> str:
    """What a loop with a plant, a disturbance or measurement noise ran with, and its safety."""
    safe = "yes" if res.safe else "no"
    if res.is_nominal:
        return f"  safe (every state satisfies every barrier and state constraint): {safe}\n"
    unc = res.uncertainty
    parts = [f"plant {unc['plant'] or 'the model'}"]
    for key, label in (("disturbance", "disturbance"), ("measurement_noise", "measurement noise")):
        parts.append(f"{label} {unc[key]['kind'] if unc[key] else 'none'}")
    seed = "-" if res.seed is None else str(res.seed)
    return (
        f"  not the nominal loop: {', '.join(parts)}; seed {seed}\n"
        f"  safe on the true states (every barrier and state constraint): {safe}\n"
    )


def add_parsers(sub: Any) -> None:
    """Add ``scenarios`` and ``simulate`` to the subcommands ``sub`` (``parser.add_subparsers(...)``)."""
    sc = sub.add_parser("scenarios", help="list the built-in scenarios")
    sc.set_defaults(handler=_cmd_scenarios)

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
