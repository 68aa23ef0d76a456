"""Long horizons: build time, solve time and memory of each backend (docs/solvers.md's table).

Reproduce (from the repository root)::

    python bench/bench_long.py                       # N in {500, 1000}, daqp qpmad osqp
    python bench/bench_long.py --N 2000 --solver daqp osqp

Each (N, solver) runs in a fresh process (so that its peak RSS is its own): it builds
``ConstraintHorizonMPC`` for the ``paper`` scenario with M = 5, solves at the scenario's start
and again at the state one step later, and prints the build time, both solve times, the
process's peak resident memory and V_N(x0) (all backends must agree).
"""

from __future__ import annotations

import argparse
import subprocess
import sys

CHILD = r"""
import resource, sys, time
import numpy as np
from chmpc import ConstraintHorizonMPC
from chmpc.scenarios.loader import load_scenario
N, solver = int(sys.argv[1]), sys.argv[2]
sc = load_scenario("paper")
p = sc.problem
x0 = np.array(sc.x0)
t0 = time.perf_counter()
c = ConstraintHorizonMPC(p.system, p.cost, p.constraints, N=N, M=5, solver=solver)
build = time.perf_counter() - t0
t0 = time.perf_counter()
sol = c.solve(x0)
first = time.perf_counter() - t0
x1 = c.system.step(x0, sol.u)
t0 = time.perf_counter()
c.solve(x1)
second = time.perf_counter() - t0
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(f"N = {N:5d} {solver:6s}: build {build:7.2f} s, solve {1e3 * first:8.1f} ms then "
      f"{1e3 * second:8.1f} ms, peak RSS {rss:6.0f} MB, V_N(x0) = {sol.value:.9g} ({sol.status})")
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--N", type=int, nargs="+", default=[500, 1000])
    ap.add_argument("--solver", nargs="+", default=["daqp", "qpmad", "osqp"])
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per case")
    args = ap.parse_args(argv)
    print("python bench/bench_long.py --N " + " ".join(map(str, args.N)))
    for N in args.N:
        for solver in args.solver:
            try:
                out = subprocess.run(
                    [sys.executable, "-c", CHILD, str(N), solver],
                    capture_output=True,
                    text=True,
                    timeout=args.timeout,
                )
                print(out.stdout.strip() or out.stderr.strip().splitlines()[-1], flush=True)
            except subprocess.TimeoutExpired:
                print(f"N = {N:5d} {solver:6s}: more than {args.timeout:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
