"""Time the full paper reproduction (the project's main job).

Reproduce with::

    python bench/bench_reproduce.py            # full grid, 3 repeats, medians
    python bench/bench_reproduce.py --quick    # the CI grid

Target (issue): the full ``chmpc reproduce`` finishes in under 60 s on 2 cores.  Prints the
median wall time of the whole run and of each part (table 1, fig. 2, fig. 3 per scenario).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time

from chmpc.reports.reproduce import reproduce


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int, default=3)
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


if __name__ == "__main__":
    main()
