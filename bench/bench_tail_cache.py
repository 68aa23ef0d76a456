"""Memory and time of the kept sets of tail controllers (issue 22, item 2).

Reproduce (from the repository root)::

    python bench/bench_tail_cache.py                 # N in 20, 50, 100 (about two minutes on 2 cores)
    python bench/bench_tail_cache.py --write-doc     # also rewrite its block in bench/README.md

For each N (``paper-certificate``, M = 10, its closed loop from the scenario's start), in a
process of its own: ``K`` problems that differ in one entry of ``Q`` (relative 1e-9 apart, so
each has a kept set of its own) are analysed once each with a fresh controller; reported are
the growth of the process (resident set, ``/proc/self/statm``) per kept set, the estimate the
cache bounds itself by (:func:`chmpc.certificates.kept.estimated_bytes`), and the median time
of ``analyze`` with a fresh controller: first analysis of its problem (every tail built) and
again for the same problem (the kept set's tails), in turns.  Every N runs twice: with the
BLAS threads as the environment sets them, and with ``OPENBLAS_NUM_THREADS=1``.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

README = Path(__file__).with_name("README.md")
START, END = "<!-- bench_tail_cache:start -->", "<!-- bench_tail_cache:end -->"


def _rss() -> int:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def one(N: int, K: int, repeats: int) -> dict:
    """The numbers of one horizon (run in a process of its own)."""
    import chmpc
    from chmpc.certificates.analysis import analyze
    from chmpc.certificates.kept import (
        clear_tail_cache,
        estimated_bytes,
        kept_set,
        set_tail_cache,
        tail_cache_info,
    )
    from chmpc.scenarios.loader import load_scenario
    from chmpc.simulation.closed_loop import simulate

    sc = load_scenario("paper-certificate")
    base = sc.controller(N, 10, "daqp")
    loop = simulate(base, sc.x0, sc.max_steps, sc.tol)
    prob = base.problem
    set_tail_cache(True, K + 8, 2**40)

    def variant(k: int):
        Q = prob.cost.Q.copy()
        Q[0, 0] *= 1 + 1e-9 * (k + 1)
        return dataclasses.replace(prob, cost=dataclasses.replace(prob.cost, Q=Q))

    analyze(chmpc.ConstraintHorizonMPC.from_problem(variant(-1), "daqp"), loop)  # warm up
    clear_tail_cache()
    problems = [variant(k) for k in range(K)]
    gc.collect()
    r0 = _rss()
    for p in problems:
        analyze(chmpc.ConstraintHorizonMPC.from_problem(p, "daqp"), loop)
    gc.collect()
    grown = (_rss() - r0) / K
    assert tail_cache_info().entries == K
    est = statistics.median(
        estimated_bytes(kept_set(chmpc.ConstraintHorizonMPC.from_problem(p, "daqp")))
        for p in problems
    )
    clear_tail_cache()
    first, cached = [], []
    for r in range(repeats):
        for which in ("first", "cached") if r % 2 else ("cached", "first"):
            if which == "first":
                clear_tail_cache()
            else:  # the kept set of the problem exists
                analyze(chmpc.ConstraintHorizonMPC.from_problem(prob, "daqp"), loop)
            ctrl = chmpc.ConstraintHorizonMPC.from_problem(prob, "daqp")
            t0 = time.perf_counter()
            analyze(ctrl, loop)
            (first if which == "first" else cached).append(time.perf_counter() - t0)
    return {
        "N": N,
        "K": K,
        "rss_per_set": grown,
        "estimate_per_set": est,
        "first_s": statistics.median(first),
        "cached_s": statistics.median(cached),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--N", type=int, nargs="+", default=[20, 50, 100])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--K", type=int, default=None, help="kept sets per N (default 40 / N * 20)")
    ap.add_argument("--write-doc", action="store_true", help="rewrite the block in README.md")
    args = ap.parse_args(argv)
    if args.one is not None:
        print(json.dumps(one(args.one, args.K, args.repeats)))
        return 0
    load0 = os.getloadavg()
    rows = []
    default = os.environ.get("OPENBLAS_NUM_THREADS", "default")
    for threads in (default, "1"):
        env = dict(os.environ)
        if threads == "1":  # OpenBLAS's threads on a loaded machine: see the README
            env["OPENBLAS_NUM_THREADS"] = env["OMP_NUM_THREADS"] = "1"
        for N in args.N:
            K = args.K or max(4, 800 // N)
            cmd = [sys.executable, __file__, "--one", str(N), "--K", str(K)]
            out = subprocess.run(
                [*cmd, "--repeats", str(args.repeats)],
                check=True,
                capture_output=True,
                text=True,
                env=env,
            )
            rows.append({**json.loads(out.stdout.strip().splitlines()[-1]), "threads": threads})
    load1 = os.getloadavg()
    cmd = "python bench/bench_tail_cache.py " + " ".join(
        (["--N", *map(str, args.N)] if args.N != [20, 50, 100] else [])
        + ([f"--repeats {args.repeats}"] if args.repeats != 7 else [])
    )
    lines = [
        f"`{cmd.strip()}` ({os.cpu_count()} cores, load average"
        f" {' '.join(f'{v:.2f}' for v in load0)} before,"
        f" {' '.join(f'{v:.2f}' for v in load1)} after):",
        "",
        "| `OPENBLAS_NUM_THREADS` | N | kept sets | process growth per set | estimate per set |"
        " `analyze`, fresh controller, first analysis | the same, problem analysed before |"
        " ratio |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['threads']} | {r['N']} | {r['K']} | {r['rss_per_set'] / 1e6:.2f} MB |"
            f" {r['estimate_per_set'] / 1e6:.2f} MB | {1e3 * r['first_s']:.1f} ms |"
            f" {1e3 * r['cached_s']:.1f} ms | {r['first_s'] / r['cached_s']:.1f}x |"
        )
    text = "\n".join(lines)
    print(text)
    if args.write_doc:
        doc = README.read_text()
        i, j = doc.index(START) + len(START), doc.index(END)
        README.write_text(doc[:i] + "\n" + text + "\n" + doc[j:])
    return 0


if __name__ == "__main__":
    sys.exit(main())
