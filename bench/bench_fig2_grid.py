"""Time `analyze` over the reproduction's Fig. 2 grid, the first time in a process, two trees in turns.

Reproduce with::

    mkdir -p /tmp/base-22e && git archive main | tar -x -C /tmp/base-22e
    python bench/bench_fig2_grid.py --base /tmp/base-22e/src --rounds 7
    python bench/bench_fig2_grid.py --base /tmp/base-22e/src --N 16 17 18 19 20  # a sweep

Each round starts one fresh process per tree (this tree's ``src`` and ``--base``), alternating
which goes first.  The process simulates the closed loops of ``paper-certificate`` for
``N = 20``, ``M = 1 .. 19`` (not timed; ``--scenario`` another one), then times ``analyze`` of each loop with a fresh
controller (``sc.controller(N, M)``, the proof's sample set with the a-posteriori alpha and the
bracket, as ``_fig2`` calls it), in order of ``M``: the first analysis of each problem in the
process, so the tails are built (or, with tails shared across parents, found).  ``--N`` with
several horizons runs the grid of every ``N`` given (``M = 1 .. N - 1``, ``N`` ascending), a
sweep over ``(N, M)`` whose parents of equal ``N - M`` share most tails; at ``N = 20`` alone
the tails ``analyze`` uses (``n >= N - M``, constraint horizon ``n - (N - M)``) all differ.  Printed: the
median over the rounds of the grid's total per tree, the median of the per-round ratio
this/base, and the certificates' digests (both trees must give the same certificates).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent / "src"

CHILD = r"""
import hashlib, json, time
from chmpc.certificates.analysis import analyze
from chmpc.scenarios.loader import load_scenario
sc = load_scenario(SCENARIO)
grid = [(N, M) for N in NS for M in range(1, N)]
loops = {g: sc.simulate(*g, on_infeasible="stop") for g in grid}
times, digest = [], hashlib.sha256()
for g in grid:
    ctrl = sc.controller(*g)
    t0 = time.perf_counter()
    cert = analyze(ctrl, loops[g])
    times.append(time.perf_counter() - t0)
    digest.update(json.dumps(cert.to_dict(), sort_keys=True, default=str).encode())
print(json.dumps({"times": times, "digest": digest.hexdigest()}))
"""


def _run(src: str, Ns: list[int], scenario: str) -> dict:
    env = dict(os.environ, PYTHONPATH=src, MPLBACKEND="Agg")
    code = f"NS = {sorted(Ns)!r}\nSCENARIO = {scenario!r}\n" + CHILD
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, check=True, capture_output=True, text=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="the other tree's src folder")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--N", type=int, nargs="+", default=[20], help="horizons (default 20)")
    ap.add_argument("--scenario", default="paper-certificate")
    args = ap.parse_args()
    trees = {"this": str(HERE), "base": args.base}
    totals: dict[str, list[float]] = {"this": [], "base": []}
    ratios, digests = [], set()
    for r in range(args.rounds):
        order = ["this", "base"] if r % 2 == 0 else ["base", "this"]
        got = {name: _run(trees[name], args.N, args.scenario) for name in order}
        for name, res in got.items():
            totals[name].append(sum(res["times"]))
            digests.add(res["digest"])
        ratios.append(totals["this"][-1] / totals["base"][-1])
    load = " ".join(f"{v:.2f}" for v in os.getloadavg())
    calls = sum(N - 1 for N in args.N)
    print(
        f"analyze on {args.scenario} over N in {sorted(args.N)}, M = 1..N-1 ({calls} calls,"
        " fresh controllers),"
        f" {args.rounds} rounds"
    )
    for name in ("this", "base"):
        t = totals[name]
        print(
            f"  {name}: median {1e3 * statistics.median(t):.1f} ms"
            f" (min {1e3 * min(t):.1f}, max {1e3 * max(t):.1f})"
        )
    print(
        f"  this/base: median {statistics.median(ratios):.3f}"
        f" (min {min(ratios):.3f}, max {max(ratios):.3f}); load average {load} at the end"
    )
    print(f"  the same certificates in both trees: {len(digests) == 1}")


if __name__ == "__main__":
    main()
