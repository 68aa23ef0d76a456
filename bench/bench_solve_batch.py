"""One batch of solves (``solve_many``) against the bare DAQP calls it makes (issue 22, item 2).

Reproduce (from the repository root)::

    python bench/bench_solve_batch.py                  # 300 rounds
    python bench/bench_solve_batch.py --rounds 600 --n 15

The batch is one of ``analyze``'s: the closed loop of ``paper-certificate`` (N = 20, M = 10),
its states ``x(1) .. x(T)`` solved by the ``n``-step tail controller (default ``n = 15``, a
numerator pass of (7a)).  Timed in turns, each round from a cold start (the working set
cleared), garbage collector off:

* ``bare``: ``model.update(f=f, bupper=bu)`` + ``model.solve()`` on a bare ``daqp.Model`` set
  up with chmpc's data, the data vectors precomputed (the floor);
* ``rows``: the backend's batch loop alone over the same data (``bind_rows``);
* ``kernel``: ``SolveKernel.solve_many`` (the data product, the loop, the solution check, the
  values), untimed per solve as the certificates call it;
* ``solve_many``: the public ``ConstraintHorizonMPC.solve_many`` (states checked, statuses).

Printed: the median time of each per round and the median over rounds of the per-round ratio
to ``bare``.
"""

from __future__ import annotations

import argparse
import gc
import os
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from bench_throughput import _bare_model  # noqa: E402

from chmpc.scenarios.loader import load_scenario  # noqa: E402
from chmpc.simulation.closed_loop import simulate  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=300)
    ap.add_argument("--n", type=int, default=15, help="the tail's horizon (default 15)")
    args = ap.parse_args(argv)
    sc = load_scenario("paper-certificate")
    ctrl = sc.controller(20, 10, "daqp")
    cl = simulate(ctrl, sc.x0, sc.max_steps, sc.tol)
    tail = ctrl.tail_controller(args.n)
    X = np.ascontiguousarray(cl.states[1 : cl.T + 1])
    be, kern = tail._backend, tail._kernel
    m = be._m
    D = np.hstack([np.ones((len(X), 1)), X]) @ be.data_map.T
    fs = [np.ascontiguousarray(d[m:]) for d in D]
    bus = [np.ascontiguousarray(d[:m]) for d in D]
    model, _, sense0 = _bare_model(be)
    loop = be.bind_rows()
    Dd = np.ascontiguousarray(D)
    perf = time.perf_counter

    def bare():
        model.update(sense=sense0.copy())
        t0 = perf()
        for f, bu in zip(fs, bus, strict=True):
            model.update(f=f, bupper=bu)
            model.solve()
        return perf() - t0

    def rows():
        be.reset()
        t0 = perf()
        loop(Dd, False)
        return perf() - t0

    def kernel():
        be.reset()
        t0 = perf()
        kern.lean_many(X)
        return perf() - t0

    def public():
        be.reset()
        t0 = perf()
        tail.solve_many(X, timed=False)
        return perf() - t0

    fns = {"bare": bare, "rows": rows, "kernel": kernel, "solve_many": public}
    out: dict[str, list] = {k: [] for k in fns}
    load0 = os.getloadavg()[0]
    gc.disable()
    try:
        for r in range(args.rounds + 1):
            order = list(fns.items()) if r % 2 else list(fns.items())[::-1]
            times = {k: f() for k, f in order}
            if r:
                for k, t in times.items():
                    out[k].append(t)
    finally:
        gc.enable()
    K = len(X)
    print(
        f"paper-certificate (20, 10), the {args.n}-step tail over x(1) .. x({K}): {K} solves,"
        f" {args.rounds} rounds in turns; load average {load0:.2f} -> {os.getloadavg()[0]:.2f}"
    )
    base = out["bare"]
    for k, v in out.items():
        ratio = statistics.median(t / b for t, b in zip(v, base, strict=True))
        print(
            f"  {k:<11} {1e6 * statistics.median(v):8.1f} us  ({1e6 * statistics.median(v) / K:5.2f} us"
            f" a solve)  {ratio:.2f}x bare"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
