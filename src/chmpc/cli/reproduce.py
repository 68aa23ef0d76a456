"""``chmpc reproduce``: the paper's tables, figures and report."""

from __future__ import annotations

from typing import Any, TextIO

__all__ = ["add_parsers"]


def _cmd_reproduce(args, out: TextIO, info: TextIO) -> int:
    from chmpc.reports.reproduce import reproduce

    res = reproduce(args.out, quick=args.quick, progress=not args.no_progress)
    total = sum(res.timings.values())
    out.write(
        f"wrote {len(res.files)} files to {res.out} in {total:.1f} s; open {res.out / 'report.md'}\n"
    )
    for key, checks in res.checks.items():
        held = sum(c["holds"] for c in checks)
        out.write(f"  {key}: {held} of {len(checks)} claims of the paper hold (see the report)\n")
    return 0


def add_parsers(sub: Any) -> None:
    """Add ``reproduce`` to the subcommands ``sub`` (``parser.add_subparsers(...)``)."""
    r = sub.add_parser(
        "reproduce", help="reproduce the paper's tables and figures (writes report.md)"
    )
    r.add_argument(
        "--out", metavar="DIR", default="results", help="output folder (default: results)"
    )
    r.add_argument("--quick", action="store_true", help="reduced grid (for CI)")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.set_defaults(handler=_cmd_reproduce)
