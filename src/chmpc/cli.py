"""The ``chmpc`` command line.

Subcommands::

    chmpc scenarios                      list the built-in scenarios
    chmpc simulate SCENARIO [options]    run one closed loop and summarise it
    chmpc analyze SCENARIO [options]     closed loop plus Theorem 1's certificate
    chmpc compare SCENARIO [options]     the MPC against CBF-QP, CLF-CBF QP, MPC-CBF, MPC-DC
    chmpc reproduce [--out DIR]          the paper's tables, figures and report (main job)
    chmpc sweep SPEC [--dask ADDRESS]    N, M, gamma and starts into a resumable SQLite store
    chmpc results DB [--csv FILE]        summarise or export a store
    chmpc certify-set SCENARIO [options] beta over samples of the safe set
    chmpc map SCENARIO [options]         feasibility / cost / margin maps over starts

Errors exit with status 2 and one line on standard error (no traceback).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

from . import __version__
from .errors import ChmpcError
from .solvers import SOLVERS

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors exit 2 with one line (argparse's default code)."""

    def error(self, message: str):  # noqa: D102
        self.exit(2, f"{self.prog}: error: {message}\n")


def _build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="chmpc", description="MPC with a constraint horizon (chmpc).")
    p.add_argument("--version", action="version", version=f"chmpc {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    sub.add_parser("scenarios", help="list the built-in scenarios")

    s = sub.add_parser("simulate", help="run one closed loop")
    _scenario_args(s)
    s.add_argument(
        "--steps", type=_positive_int, metavar="T", help="step limit (default: the scenario's)"
    )
    s.add_argument(
        "--solver",
        choices=[*sorted(SOLVERS), "ipopt"],
        help="solver (default: the scenario's, else daqp; ipopt for nonlinear scenarios)",
    )
    s.add_argument(
        "--on-infeasible",
        choices=["raise", "stop", "shifted"],
        help="policy for a failed solve (default: the scenario's, else raise)",
    )
    s.add_argument(
        "--json", metavar="FILE", help="write the result as JSON to FILE ('-' for standard output)"
    )
    s.add_argument(
        "--out", metavar="DIR", help="write result.json, trajectory.csv and trajectory.png to DIR"
    )
    a = sub.add_parser("analyze", help="closed loop plus the suboptimality certificate")
    _scenario_args(a)
    a.add_argument(
        "--steps", type=_positive_int, metavar="T", help="step limit (default: the scenario's)"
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

    c = sub.add_parser("compare", help="compare with the one-step and full-horizon alternatives")
    _scenario_args(c, several_M=True)
    c.add_argument(
        "--clf-rate",
        type=float,
        nargs="+",
        default=[0.1, 0.5],
        metavar="LAM",
        help="CLF decrease rates of the CLF-CBF programs (default: 0.1 0.5)",
    )
    c.add_argument(
        "--steps", type=_positive_int, metavar="T", help="step limit (default: the scenario's)"
    )
    c.add_argument("--gamma-sweep", action="store_true", help="also sweep gamma in 0.1 .. 1.0")
    c.add_argument("--out", metavar="DIR", help="write compare.csv/.json/.md and figures to DIR")
    c.add_argument(
        "--json",
        metavar="FILE",
        help="write the comparison as JSON to FILE ('-' for standard output)",
    )

    r = sub.add_parser(
        "reproduce", help="reproduce the paper's tables and figures (writes report.md)"
    )
    r.add_argument(
        "--out", metavar="DIR", default="results", help="output folder (default: results)"
    )
    r.add_argument("--quick", action="store_true", help="reduced grid (for CI)")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")

    from . import cli_sweep

    cli_sweep.add_parsers(sub, _Parser)  # sweep, results, certify-set, map
    return p


def _scenario_args(p: argparse.ArgumentParser, several_M: bool = False) -> None:
    p.add_argument(
        "scenario", metavar="SCENARIO", help="a scenario file (.toml) or a built-in name"
    )
    p.add_argument("-N", "--horizon", type=_positive_int, metavar="N", help="prediction horizon")
    p.add_argument(
        "-M",
        "--constraint-horizon",
        type=_nonneg_int,
        metavar="M",
        nargs="+" if several_M else None,
        help="one or more constraint horizons (default: the scenario's)"
        if several_M
        else "constraint horizon, 0 <= M <= N",
    )


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def _nonneg_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {v}")
    return v


def _write_json(doc: dict[str, Any], target: str | None, stdout: TextIO) -> None:
    if target is None:
        return
    text = json.dumps(doc, indent=2, allow_nan=False)
    if target == "-":
        stdout.write(text + "\n")
    else:
        Path(target).parent.mkdir(parents=True, exist_ok=True)
        Path(target).write_text(text + "\n")


def _fmt(v: float | None, spec: str = ".6g") -> str:
    return "n/a" if v is None else format(v, spec)


def _cmd_scenarios(args, out: TextIO) -> int:
    from .scenario import builtin_scenarios

    for name, desc in builtin_scenarios().items():
        out.write(f"{name:12s} {desc}\n")
    return 0


def _cmd_simulate(args, out: TextIO, info: TextIO) -> int:
    from .scenario import load_scenario

    sc = load_scenario(args.scenario)
    N = args.horizon
    M = args.constraint_horizon
    if M is not None and N is None and M > sc.problem.N:
        N = None  # let MPCProblem report M > N with the scenario's N
    res = sc.simulate(
        N, M, solver=args.solver, max_steps=args.steps, on_infeasible=args.on_infeasible
    )
    doc = {"scenario": sc.name, **res.to_dict()}
    info.write(
        f"scenario {sc.name}: N={res.N} M={res.M} solver={res.solver}\n"
        f"  status {res.status} after {res.T} steps (converged: {res.converged})\n"
        f"  closed-loop cost J = {_fmt(res.J)}   V_N(x0) = {_fmt(res.open_loop_value)}\n"
        f"  smallest barrier value {_fmt(res.min_barrier)}"
        f"   largest state-constraint violation {_fmt(res.max_state_violation)}\n"
        f"  solve time median {res.solve_time_median * 1e6:.1f} us, p90 {res.solve_time_p90 * 1e6:.1f} us\n"
    )
    if res.failure is not None:
        info.write(
            f"  stopped: solve failed at step {res.failure['step']} ({res.failure['status']})\n"
        )
    if res.shifted.any():
        info.write(f"  {int(res.shifted.sum())} step(s) applied a shifted previous plan\n")
    _write_json(doc, args.json, out)
    if args.out:
        from .io import write_closed_loop

        paths = write_closed_loop(res, sc, Path(args.out), doc)
        info.write("  wrote " + ", ".join(str(p) for p in paths) + "\n")
    return 0


def _cmd_analyze(args, out: TextIO, info: TextIO) -> int:
    from .analysis import analyze
    from .scenario import load_scenario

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
        f"  closed loop: status {res.status}, {res.T} steps, J = {_fmt(res.J)}, V_N(x0) = {_fmt(res.open_loop_value)}\n"
        f"  beta = {_fmt(cert.beta)} over {'closed-loop and predicted' if cert.samples == 'predicted' else 'closed-loop'} states (attained on the {cert.beta_argmax_set}"
        f" matrix at (row, sample) {cert.beta_argmax}); trajectory only: {_fmt(cert.beta_trajectory)};"
        f" {len(cert.excluded) + len(cert.predicted_excluded)} sample(s) excluded\n"
        f"  alpha = {_fmt(cert.alpha)}   stability constraint horizon floor(r)+1 = {_fmt(cert.stability_constraint_horizon, 'd')}\n"
    )
    if cert.bound is not None:
        info.write(
            f"  bound J <= V_N(x0)/alpha = {cert.bound:.6g}   (J / bound = {res.J / cert.bound:.4f};"
            f" alpha J <= V_N(x0): {cert.alpha_J_le_VN})\n"
        )
    else:
        info.write(f"  bound: not applicable ({cert.bound_reason})\n")
    _write_json(doc, args.json, out)
    return 0


def _cmd_compare(args, out: TextIO, info: TextIO) -> int:
    from .compare import compare, gamma_sweep, write_comparison
    from .scenario import load_scenario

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
            f"  {r['name']:34s} {r['status']:10s} {r['closed_loop_cost']:10.4f} {_fmt(r['min_barrier'], '9.4g')}"
            f" {r['steps']:6d} {r['infeasible_steps']:>3d}/{r['relaxed_steps']:<4d} {r['max_abs_input']:7.3f}"
            f" {med:>9s} {p90:>9s}\n"
        )
    best = cmp.lowest_cost()
    if best is not None:
        info.write(
            f"  lowest cost among safe, converged loops: {best['name']} (J = {best['closed_loop_cost']:.4f})\n"
        )
    _write_json(cmp.to_dict(), args.json, out)
    if args.out:
        files = write_comparison(cmp, sc, Path(args.out))
        info.write("  wrote " + ", ".join(str(p) for p in files) + "\n")
    return 0


def _cmd_reproduce(args, out: TextIO) -> int:
    from .reproduce import reproduce

    res = reproduce(args.out, quick=args.quick, progress=not args.no_progress)
    total = sum(res.timings.values())
    out.write(
        f"wrote {len(res.files)} files to {res.out} in {total:.1f} s; open {res.out / 'report.md'}\n"
    )
    for key, checks in res.checks.items():
        held = sum(c["holds"] for c in checks)
        out.write(f"  {key}: {held} of {len(checks)} claims of the paper hold (see the report)\n")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit status (0 ok, 2 error)."""
    parser = _build_parser()
    args = parser.parse_args(argv)
    out = sys.stdout
    info = sys.stderr if getattr(args, "json", None) == "-" else sys.stdout
    try:
        if args.command == "scenarios":
            return _cmd_scenarios(args, out)
        if args.command == "simulate":
            return _cmd_simulate(args, out, info)
        if args.command == "analyze":
            return _cmd_analyze(args, out, info)
        if args.command == "compare":
            return _cmd_compare(args, out, info)
        if args.command == "reproduce":
            return _cmd_reproduce(args, out)
        from . import cli_sweep

        if (rc := cli_sweep.dispatch(args, out, info)) is not None:
            return rc
        parser.error(f"unknown command {args.command}")  # pragma: no cover
    except ChmpcError as exc:
        sys.stderr.write(f"chmpc: error: {_one_line(exc)}\n")
        return 2
    except OSError as exc:
        sys.stderr.write(
            f"chmpc: error: {exc.strerror or exc}: {exc.filename or ''}\n".rstrip() + "\n"
        )
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("chmpc: interrupted\n")
        return 130
    return 0


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
