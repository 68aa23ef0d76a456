"""What a cluster buys the verified set certificate (issue 21, item 4).

    python bench/bench_verified_cluster.py              # prints the tables
    python bench/bench_verified_cluster.py --write-doc  # and writes them into docs/verified.md

Each row of Assumption 1 is one task (:func:`chmpc.certificates.verified.rows.bound_rows`), so a
cluster can run at most as many tasks at once as there are rows, and a run can be no shorter
than its slowest row.  For each case this script

1. runs :func:`~chmpc.certificates.verified.verify_set` (every admissible ``M'`` tried, the
   default) in one process and records each row's time (``bounded``: one task per row);
2. runs it again on 2 processes (``workers=2``) and on a local Dask cluster of 2 workers
   (``dask="local"``), wall clock, cluster start included: this machine has 2 cores, so that is
   all that can be *measured* here;
3. *projects* the wall time on W workers from the measured row times: the rows scheduled longest
   first on W workers (the makespan of that schedule), plus the start-up of a local Dask
   cluster (measured alone: start, two trivial tasks, close).  The limit, W >= rows, is the
   slowest row plus that start-up.  A real cluster's start-up and transfers differ; the
   projection says how much of a run's work can run at once, not what a given cluster takes.

Every run must give the same alpha (checked): the rows are independent and deterministic.
"""

from __future__ import annotations

import argparse
import heapq
import os
import platform
import re
import sys
import time
from pathlib import Path

import numpy as np
from bench_verified import _di  # the same double integrator as the scale table

from chmpc.certificates.verified import verify_set

DOC = Path(__file__).resolve().parent.parent / "docs" / "verified.md"
BEGIN = "<!-- cluster: written by `python bench/bench_verified_cluster.py --write-doc` -->"
END = "<!-- end of the cluster table -->"
WORKERS = (2, 4, 8, 16)


BOX = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])


def makespan(times: list[float], workers: int) -> float:
    """The finish time of ``times`` scheduled longest first on ``workers`` machines."""
    loads = [0.0] * workers
    heapq.heapify(loads)
    for t in sorted(times, reverse=True):
        heapq.heappush(loads, heapq.heappop(loads) + t)
    return max(loads)


def _noop(i: int) -> int:
    return i


def dask_startup() -> float:
    """Seconds to start a local Dask cluster of 2 workers, run 2 trivial tasks and close it."""
    from distributed import Client, LocalCluster

    t = time.perf_counter()
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None)
    with Client(cluster) as client:
        client.gather(client.map(_noop, [0, 1]))
    cluster.close()
    return time.perf_counter() - t


def run_case(N: int, M: int, budget: int, rtol: float, route: str) -> dict:
    """One case: serial, 2 processes, Dask 2 workers, and the projection."""
    kw = dict(rtol=rtol, max_simplices=budget, route=route)
    t = time.perf_counter()
    serial = verify_set(_di(N, M), BOX, **kw)
    t_serial = time.perf_counter() - t
    rows = [r.seconds for r in serial.bounded]
    t = time.perf_counter()
    pool = verify_set(_di(N, M), BOX, workers=2, **kw)
    t_pool = time.perf_counter() - t
    t = time.perf_counter()
    dask = verify_set(_di(N, M), BOX, workers=2, dask="local", **kw)
    t_dask = time.perf_counter() - t
    for other in (pool, dask):
        if other.alpha != serial.alpha:
            raise SystemExit(f"N={N}: alpha differs between runs: {serial.alpha} {other.alpha}")
    start = dask_startup()
    return dict(
        N=N, M=M, route=route, Mp=serial.M_eff, alpha=serial.alpha, rows=rows, serial=t_serial, pool=t_pool, dask=t_dask,
        start=start, projected={w: makespan(rows, w) + start for w in WORKERS},
        limit=max(rows) + start,
    )  # fmt: skip


def table(cases: list[dict]) -> list[str]:
    head = (
        "| route | N | M | M' | rows | alpha | serial (s) | 2 processes (s) | Dask, 2 workers (s) |"
    )
    head += "".join(f" W = {w} (projected) |" for w in WORKERS[1:])
    head += " W >= rows (projected) | slowest row / all rows |"
    out = [head, "|" + "---|" * (11 + len(WORKERS) - 1)]
    for c in cases:
        s = c["serial"]
        cells = [
            c["route"], str(c["N"]), str(c["M"]), str(c["Mp"]), str(len(c["rows"])), f"{c['alpha']:.4g}", f"{s:.1f}",
            f"{c['pool']:.1f} ({s / c['pool']:.2f}x)", f"{c['dask']:.1f} ({s / c['dask']:.2f}x)",
        ]  # fmt: skip
        cells += [f"{c['projected'][w]:.1f} ({s / c['projected'][w]:.2f}x)" for w in WORKERS[1:]]
        cells.append(f"{c['limit']:.1f} ({s / c['limit']:.2f}x)")
        cells.append(f"{max(c['rows']) / sum(c['rows']):.0%}")
        out.append("| " + " | ".join(cells) + " |")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--N", type=int, nargs="+", default=[8, 15, 30])
    ap.add_argument("--routes", nargs="+", default=["explicit", "simplices"])
    ap.add_argument("--budget", type=int, default=3000)
    ap.add_argument("--rtol", type=float, default=0.01)
    ap.add_argument("--write-doc", action="store_true")
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    cases = []
    for route in args.routes:
        for N in args.N:
            M = {8: 3, 15: 5, 30: 10}.get(N, max(1, N // 3))
            cases.append(run_case(N, M, args.budget, args.rtol, route))
            print(f"{route} N={N}: done", file=sys.stderr)
    lines = table(cases)
    load1 = os.getloadavg()[0]
    intro = (
        f"Measured by `python bench/bench_verified_cluster.py --write-doc` (double integrator 1-D,"
        f" S = box 0.5, M = 3, 5, 10 at N = 8, 15, 30, budget {args.budget} simplices per row, rtol {args.rtol};"
        f" {os.cpu_count()} cores, load average {load0:.2f} at the start and {load1:.2f} at the"
        f" end, Python {platform.python_version()}). Serial, 2 processes and Dask are measured"
        " wall clock (start-up included); the W = 4 .. 16 and W >= rows columns are projected"
        " from the serial run's row times (longest first on W workers, plus the Dask start-up"
        " measured alone):"
    )
    text = "\n".join([intro, "", *lines])
    print(text)
    if args.write_doc:
        doc = DOC.read_text()
        block = f"{BEGIN}\n{text}\n{END}"
        if BEGIN in doc:
            doc = re.sub(
                re.escape(BEGIN) + ".*?" + re.escape(END), lambda m: block, doc, flags=re.S
            )
        else:
            raise SystemExit(f"{DOC}: no '{BEGIN}' marker to write the table at")
        DOC.write_text(doc)


if __name__ == "__main__":
    main()
