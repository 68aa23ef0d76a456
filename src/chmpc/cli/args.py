"""Argument types and output helpers shared by the command groups."""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path
from typing import Any, TextIO

from chmpc._validation import did_you_mean, fmt

__all__ = [
    "FILE_OPTIONS",
    "paper_note",
    "preflight_outputs",
    "process_wall_time",
    "PY_TRUST",
    "Parser",
    "check_solver",
    "finite_float",
    "fmt",
    "nonneg_int",
    "one_line",
    "out_path",
    "positive_int",
    "scenario_args",
    "solver_arg",
    "write_json",
]

PY_TRUST = (
    "A .py scenario file is imported: its code runs with your rights, as any Python program"
    " does. Only run files you trust."
)
"""The trust note of Python scenario files (``--help`` of the commands that take them)."""


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors exit 2 with one line (argparse's default code)."""

    def error(self, message: str):  # noqa: D102
        self.exit(2, f"{self.prog}: error: {message}\n")

    def _check_value(self, action, value):
        """Argparse's check of a choice, with the closest choice where one is close."""
        try:
            super()._check_value(action, value)
        except argparse.ArgumentError as exc:
            hint = did_you_mean(str(value), [str(c) for c in action.choices or ()])
            if not hint:
                raise
            raise argparse.ArgumentError(action, f"{exc.message}{hint}") from None


def scenario_args(p: argparse.ArgumentParser, several_M: bool = False) -> None:
    """Add the positional SCENARIO and the ``-N`` / ``-M`` options to ``p``."""
    p.add_argument(
        "scenario",
        metavar="SCENARIO",
        help="a scenario: a TOML file (.toml), a Python file (.py) with scenario() (imported:"
        " only files you trust), or a built-in name (chmpc scenarios)",
    )
    p.add_argument("-N", "--horizon", type=positive_int, metavar="N", help="prediction horizon")
    p.add_argument(
        "-M",
        "--constraint-horizon",
        type=nonneg_int,
        metavar="M",
        nargs="+" if several_M else None,
        help="one or more constraint horizons (default: the scenario's)"
        if several_M
        else "constraint horizon, 0 <= M <= N",
    )


def uncertainty_args(p: argparse.ArgumentParser) -> None:
    """Add ``--seed`` and ``--nominal`` (the scenario's plant, disturbance, measurement noise)."""
    p.add_argument(
        "--seed",
        type=nonneg_int,
        metavar="S",
        help="seed of the closed loop's disturbance and measurement noise (default: the"
        " scenario's simulation.seed, else a fresh one, printed)",
    )
    p.add_argument(
        "--nominal",
        action="store_true",
        help="leave out the scenario's [plant], [disturbance] and [measurement_noise]: the"
        " nominal closed loop",
    )


def gamma_value(text: str) -> float:
    """Argument type: a CBF decay rate, ``0 < gamma <= 1``."""
    v = finite_float(text)
    if not 0.0 < v <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a decay rate with 0 < gamma <= 1, got {v:g}")
    return v


def start_args(p: argparse.ArgumentParser) -> None:
    """Add ``--x0`` (the initial state) and ``--gamma`` (every barrier's decay rate) to ``p``."""
    p.add_argument(
        "--x0",
        type=finite_float,
        nargs="+",
        metavar="X",
        help="the initial state, one number per state (default: the scenario's simulation.x0)",
    )
    p.add_argument(
        "--gamma",
        type=gamma_value,
        metavar="G",
        help="the CBF decay rate of every barrier, 0 < G <= 1 (default: the scenario's)",
    )


def apply_start(sc, args) -> tuple[Any, Any, str]:
    """The scenario with ``--gamma`` applied, and ``--x0`` checked against its state.

    Returns ``(scenario, x0, note)``; ``x0`` is ``None`` without ``--x0`` (the scenario's
    start); ``note`` says in lines what was overridden (``""``: nothing).  Raises :class:`ConfigurationError` naming the
    option: ``--x0`` with the wrong number of values, ``--gamma`` for a scenario without
    barriers.
    """
    from chmpc.errors import ConfigurationError

    note = ""
    x0 = getattr(args, "x0", None)
    if x0 is not None:
        n = sc.problem.n_x
        if len(x0) != n:
            names = ", ".join(getattr(sc, "state_names", ()) or ())
            raise ConfigurationError(
                f"--x0: expected {n} numbers (the state{': ' + names if names else ''}),"
                f" got {len(x0)}"
            )
        note += f"  start x0 = [{', '.join(f'{v:g}' for v in x0)}] (--x0)\n"
    gamma = getattr(args, "gamma", None)
    if gamma is not None:
        from dataclasses import replace

        from chmpc.baselines.mpc_variants import with_gamma

        cons = sc.problem.constraints
        if not getattr(cons, "barriers", ()):
            raise ConfigurationError(f"--gamma: scenario '{sc.name}' has no barrier (CBF)")
        sc = replace(sc, problem=replace(sc.problem, constraints=with_gamma(cons, gamma)))
        note += f"  gamma = {gamma:g} for every barrier (--gamma)\n"
    return sc, x0, note


def uncertainty_note(sc, used: bool, seed: int | None = None) -> str:
    """A line saying whether the scenario's plant, disturbance and noise are used (or ``""``)."""
    tables = [k for k in ("plant", "disturbance", "measurement_noise") if getattr(sc, k, None)]
    if not tables:
        return ""
    names = ", ".join(f"[{k}]" for k in tables)
    if used:
        return (
            f"  the loops run with the scenario's {names} (seed {'-' if seed is None else seed})\n"
        )
    return f"  note: nominal loops: the scenario's {names} are not used here\n"


def _int_at_least(minimum: int, what: str):
    """An argument type: an integer ``>= minimum`` (``what`` names it in the error)."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if v < minimum:
            raise argparse.ArgumentTypeError(f"expected {what}, got {v}")
        return v

    parse.__doc__ = f"Argument type: an integer >= {minimum}."
    return parse


positive_int = _int_at_least(1, "a positive integer")
nonneg_int = _int_at_least(0, "a non-negative integer")


def finite_float(text: str) -> float:
    """Argument type: a finite number (no nan, no inf)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def out_path(text: str) -> str:
    """Argument type: a file or folder path to write (not empty)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("expected a path, got an empty string")
    return text


#: The options that name one output file (``'-'``: standard output where it is allowed).
FILE_OPTIONS = ("json", "csv", "parquet", "plot")


def preflight_outputs(args) -> None:
    """Check, before any work, that every output the command will write can be written.

    A file option (``--json``, ``--csv``, ``--parquet``) needs an existing folder (chmpc
    creates only ``--out`` folders, never the parents of a file) and a file that can be
    created there: it is opened for appending and, if it did not exist, removed again.  An
    ``--out`` that exists must be a folder.  Raises :class:`ConfigurationError` naming the option.
    """
    from chmpc.errors import ConfigurationError

    for name in FILE_OPTIONS:
        target = getattr(args, name, None)
        if not isinstance(target, str) or target == "-":
            continue
        p = Path(target)
        opt = f"--{name}"
        if p.is_dir():
            raise ConfigurationError(f"{opt}: {target} is a folder, expected a file")
        if not p.parent.is_dir():
            raise ConfigurationError(
                f"{opt}: the folder {p.parent} does not exist (chmpc creates --out folders only)"
            )
        existed = p.exists()
        try:
            with open(p, "a"):
                pass
        except OSError as exc:
            raise ConfigurationError(f"{opt}: cannot write {target} ({exc.strerror})") from None
        if not existed:
            p.unlink()
    out = getattr(args, "out", None)
    if isinstance(out, str) and Path(out).exists() and not Path(out).is_dir():
        raise ConfigurationError(f"--out: {out} exists and is not a folder")


def write_json(doc: dict[str, Any], target: str | None, stdout: TextIO) -> None:
    """Write ``doc`` as JSON to the file ``target`` (``'-'``: ``stdout``; ``None``: nowhere).

    The folder of ``target`` must exist (:func:`preflight_outputs` checked it).
    """
    if target is None:
        return
    text = json.dumps(doc, indent=2, allow_nan=False)
    if target == "-":
        stdout.write(text + "\n")
    else:
        Path(target).write_text(text + "\n")


def one_line(exc: BaseException) -> str:
    """An exception's message on one line (for ``chmpc: error: ...``)."""
    return " ".join(str(exc).split())


def check_solver(sc, solver: str | None) -> None:
    """A QP solver for a linear scenario, ipopt for a nonlinear one (one-line error otherwise)."""
    from chmpc.errors import ConfigurationError
    from chmpc.linear.backends.registry import SOLVERS
    from chmpc.model.problem import MPCProblem

    if solver is None:
        return
    linear = isinstance(sc.problem, MPCProblem)
    if linear and solver not in SOLVERS:
        raise ConfigurationError(
            f"--solver: {solver} solves nonlinear scenarios; '{sc.name}' is linear (a QP):"
            f" choose {', '.join(sorted(SOLVERS))}"
        )
    if not linear and solver in SOLVERS:
        raise ConfigurationError(
            f"--solver: {solver} is a QP solver; '{sc.name}' is nonlinear (an NLP): choose ipopt"
        )


def solver_arg(p: argparse.ArgumentParser) -> None:
    """Add ``--solver`` (a QP solver for linear scenarios, ipopt for nonlinear ones)."""
    from chmpc.linear.backends.registry import SOLVERS
    from chmpc.linear.sizes import CONDENSED_MAX_VARIABLES, LONG_HORIZON_SOLVER

    p.add_argument(
        "--solver",
        choices=[*sorted(SOLVERS), "ipopt"],
        help=f"solver: {', '.join(sorted(SOLVERS))} for a linear scenario (a QP), ipopt for a"
        " nonlinear one (an NLP); default: the scenario's, or where it names none, daqp up to"
        f" {CONDENSED_MAX_VARIABLES} condensed variables (N m) and {LONG_HORIZON_SOLVER} on the"
        " sparse QP beyond",
    )


def process_wall_time(fallback_start: float) -> float:
    """Seconds of wall time since this process started (interpreter start and imports included).

    Read from ``/proc`` where there is one (Linux); elsewhere the time since
    ``fallback_start`` (a ``time.perf_counter()`` reading).
    """
    try:
        with open("/proc/self/stat") as fh:
            after_name = fh.read().rsplit(")", 1)[1].split()
        with open("/proc/uptime") as fh:
            uptime = float(fh.read().split()[0])
        started = int(after_name[19]) / os.sysconf("SC_CLK_TCK")  # field 22: starttime
        age = uptime - started
        if age >= 0:
            return age
    except (OSError, ValueError, IndexError, AttributeError):
        pass
    return time.perf_counter() - fallback_start


def paper_note(sc, M: int | None) -> str:
    """`` (the paper's N - Ñ = 1, convention 'paper')`` for a scenario read in the paper's convention."""
    if getattr(sc, "convention", "chmpc") != "paper" or M is None:
        return ""
    return f" (chmpc's M; the paper's N - Ñ = {sc.paper_M(M)}, convention 'paper')"
