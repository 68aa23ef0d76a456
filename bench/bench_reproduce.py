"""Time the full paper reproduction (the project's main job), and write the docs' time table.

Reproduce with::

    python bench/bench_reproduce.py               # full grid, 3 repeats, medians
    python bench/bench_reproduce.py --quick       # the CI grid
    python bench/bench_reproduce.py --write-doc   # also time `chmpc reproduce` as a user runs
                                                  # it and rewrite the table in docs/reproduction.md

Target (issue): the full ``chmpc reproduce`` finishes in under 60 s on 2 cores.  Prints the
median wall time of the whole run and of each part (table 1, fig. 2, fig. 3 per scenario).
``--write-doc`` runs ``chmpc reproduce`` (full and ``--quick``) as subprocesses, ``repeats``
times each, and writes their median wall and CPU times (user + sys of the child) with the
machine's load into the block between the page's time markers: the page quotes that run.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from chmpc.reports.doc_numbers import replace_block
from chmpc.reports.reproduce import reproduce

PAGE = Path(__file__).resolve().parent.parent / "docs" / "reproduction.md"
BEGIN = "<!-- time: written by `python bench/bench_reproduce.py --write-doc` -->"
END = "<!-- end of the time written by the benchmark -->"


def _command(quick: bool) -> tuple[float, float]:
    """Wall and CPU seconds of one ``chmpc reproduce`` subprocess."""
    exe = shutil.which("chmpc") or sys.exit("chmpc is not on PATH (pip install .)")
    with tempfile.TemporaryDirectory() as d:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        cmd = [exe, "reproduce", "--out", d, "--no-progress"] + (["--quick"] if quick else [])
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def _write_doc(repeats: int, parts: dict[str, list[float]], totals: list[float]) -> None:
    load = " ".join(f"{v:.2f}" for v in os.getloadavg())
    rows = []
    for quick in (False, True):
        runs = [_command(quick) for _ in range(repeats)]
        wall = statistics.median(w for w, _ in runs)
        cpu = statistics.median(c for _, c in runs)
        flag = " --quick" if quick else ""
        rows.append(
            f"| `chmpc reproduce{flag} --out results --no-progress` | {wall:.1f} s"
            f" ({min(w for w, _ in runs):.1f} to {max(w for w, _ in runs):.1f}) | {cpu:.1f} s |"
        )
    med = {k: statistics.median(v) for k, v in parts.items()}
    fig2 = {k.split("/")[0]: v for k, v in med.items() if k.endswith("/fig2")}
    rest = statistics.median(totals) - sum(med.values())
    block = (
        f"{BEGIN}\n"
        f"Measured by that command on {platform.processor() or platform.machine()}"
        f" ({os.cpu_count()} cores), load average {load} at the start, medians of {repeats} runs:\n\n"
        "| command | wall time (min to max) | CPU time (user + sys) |\n|---|---|---|\n"
        + "\n".join(rows)
        + "\n\nOf the full run (in-process, median of the same number of runs), Fig. 2 (the"
        " certificates, 19 closed loops per set) takes "
        + ", ".join(f"{v:.1f} s for `{k}`" for k, v in fig2.items())
        + f"; the comparison {med.get('paper/comparison', 0.0):.1f} s; figures, files and the"
        f" report {rest:.1f} s.\n{END}"
    )
    PAGE.write_text(replace_block(PAGE.read_text(), block, BEGIN, END))
    print(f"wrote the time table into {PAGE}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--write-doc", action="store_true")
    args = ap.parse_args()
    totals, parts = [], {}
    for _ in range(args.repeats):
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            res = reproduce(d, quick=args.quick, progress=False)
            totals.append(time.perf_counter() - t0)
        for k, v in res.timings.items():
            parts.setdefault(k, []).append(v)
    print(
        f"chmpc reproduce{' --quick' if args.quick else ''}: median wall time {statistics.median(totals):.2f} s"
        f" over {args.repeats} runs (min {min(totals):.2f}, max {max(totals):.2f}); target < 60 s"
    )
    for k, v in parts.items():
        print(f"  {k:32s} {statistics.median(v):7.3f} s")
    rest = statistics.median(totals) - sum(statistics.median(v) for v in parts.values())
    print(f"  {'figures, files, report, imports':32s} {rest:7.3f} s")
    if args.write_doc:
        if args.quick:
            sys.exit("--write-doc times the full grid; leave out --quick")
        _write_doc(args.repeats, parts, totals)


if __name__ == "__main__":
    main()
