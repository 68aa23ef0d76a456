"""``chmpc reproduce``: the paper's tables, figures and report."""

from __future__ import annotations

import time
from typing import Any, TextIO

from chmpc.cli.args import out_path, process_wall_time

__all__ = ["add_parsers"]


def _cmd_reproduce(args, out: TextIO, info: TextIO) -> int:
    t0 = time.perf_counter()
    from chmpc.reports.report import claims_summary
    from chmpc.reports.reproduce import reproduce

    res = reproduce(args.out, quick=args.quick, progress=not args.no_progress)
    wall = process_wall_time(t0)
    parts = sum(res.timings.values())
    out.write(
        f"wrote {len(res.files)} files to {res.out} in {wall:.1f} s of wall time"
        f" ({parts:.1f} s in its computed parts, the rest in imports, figures and files);"
        f" open {res.out / 'report.md'}\n"
    )
    for key, checks in res.checks.items():
        out.write(f"  {key}: claims of the paper: {claims_summary(checks)}\n")
    if args.quick:
        out.write("  (quick grid: claims it cannot decide are not checked; run without --quick)\n")
    return 0


def add_parsers(sub: Any) -> None:
    """Add ``reproduce`` to the subcommands ``sub`` (``parser.add_subparsers(...)``)."""
    r = sub.add_parser(
        "reproduce",
        help="reproduce the paper's tables and figures (writes report.md)",
        description="Recompute the paper's Table 1, Fig. 2 (J and the bound against M) and"
        " Fig. 3 (the trajectories) for the four built-in parameter sets, compare with the"
        " alternatives on 'paper', check each claim of the paper (holds, fails, not checked)"
        " and write the tables, figures and report.md into --out. Deterministic: every file"
        " but timings.json is byte-identical across runs. docs/reproduction.md describes every"
        " file.",
    )
    r.add_argument(
        "--out",
        type=out_path,
        metavar="DIR",
        default="results",
        help="output folder (default: results); every file is written inside it",
    )
    r.add_argument(
        "--quick",
        action="store_true",
        help="reduced grid (for CI): claims it cannot decide are reported as not checked",
    )
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.set_defaults(handler=_cmd_reproduce)
