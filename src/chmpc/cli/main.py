"""The ``chmpc`` command line: the parser and the dispatch to the command groups.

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

Each command group is a module with ``add_parsers(sub)``, which sets a ``handler(args, out,
info) -> int`` on its subparsers.  Errors exit with status 2 and one line on standard error
(no traceback).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from chmpc._version import __version__
from chmpc.cli import analyze, compare, reproduce, simulate, studies
from chmpc.cli.args import Parser, one_line, preflight_outputs
from chmpc.errors import ChmpcError

__all__ = ["main", "build_parser"]

GROUPS = (simulate, analyze, compare, reproduce, studies)
"""The command-group modules, in the order of ``chmpc --help``."""


def build_parser() -> argparse.ArgumentParser:
    """The ``chmpc`` parser with the subcommands of every command group."""
    p = Parser(prog="chmpc", description="MPC with a constraint horizon (chmpc).")
    p.add_argument("--version", action="version", version=f"chmpc {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    for group in GROUPS:
        group.add_parsers(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit status (0 ok, 2 error, 130 interrupted)."""
    for name in ("stdout", "stderr"):  # a closed stream (``>&-``) is None: write nowhere
        if getattr(sys, name) is None:
            setattr(sys, name, open(os.devnull, "w"))  # noqa: SIM115 - for the process
    parser = build_parser()
    args = parser.parse_args(argv)
    out = sys.stdout
    info = sys.stderr if getattr(args, "json", None) == "-" else sys.stdout
    scenario = getattr(args, "scenario", None)
    if isinstance(scenario, str) and scenario.endswith(".py"):  # say so before its code runs
        info.write(
            f"note: running the Python code of {scenario} (a scenario file runs with your rights)\n"
        )
    try:
        preflight_outputs(args)
        return args.handler(args, out, info)
    except ChmpcError as exc:
        sys.stderr.write(f"chmpc: error: {one_line(exc)}\n")
        return 2
    except OSError as exc:
        sys.stderr.write(
            f"chmpc: error: {exc.strerror or exc}: {exc.filename or ''}\n".rstrip() + "\n"
        )
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("chmpc: interrupted\n")
        return 130
