"""What a compiled closed loop over DAQP's C API would give (issue 22, item 3): an estimate.

Reproduce (from the repository root)::

    python bench/bench_compiled_estimate.py                # N in 20, 50, 100, 200
    python bench/bench_compiled_estimate.py --N 20 50 --repeats 9

Not adopted (see bench/README.md); this measures its bounds along the ``paper`` loop (M = 5), per
step (means over the loop's steps), the fastest of the repeats (the least disturbed by other
processes):

* ``simulate``: one step of ``chmpc.simulate`` (the whole call over its T steps);
* ``bare Python``: ``model.update(f, bupper)`` + ``model.solve()`` from Python on precomputed
  vectors (what is left of a step when chmpc's own work is gone, Python's call overhead kept);
* ``DAQP inside``: DAQP's own ``solve_time`` (its ``info``), the solve in C without the update
  and without any Python: the floor of a compiled step;
* ``products``: the three NumPy products of a lean step (data, check, advance) timed in a loop,
  an upper bound of their cost in C.

A compiled step (data product, DAQP update and solve, check, advance, records, all in C) would
take between ``DAQP inside + products`` (the update is the O(n^2) part DAQP does not count) and
``bare Python``; the issue's target is a step within 1.1x of DAQP's own solve time.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from bench_throughput import _bare_model, _data  # noqa: E402

from chmpc.scenarios.loader import load_scenario  # noqa: E402
from chmpc.simulation.closed_loop import simulate  # noqa: E402


def case(sc, N: int, repeats: int) -> dict:
    ctrl = sc.controller(N, min(5, N), "daqp")
    ref = simulate(ctrl, sc.x0, sc.max_steps, sc.tol)
    T = ref.T
    be = ctrl._backend
    fs, bus = _data(be, ref.states[:T])
    kern = ctrl._kernel
    K1, SA, CL = kern._K1, kern._SA, kern._CL
    p = np.ones(K1.shape[1])
    w = np.ones(SA.shape[1])
    wc = np.ones(CL.shape[1])
    o1, o2, o3 = np.empty(K1.shape[0]), np.empty(SA.shape[0]), np.empty(CL.shape[0])
    out = {"sim": [], "bare": [], "inside": [], "products": []}
    for r in range(repeats + 1):
        gc.disable()
        try:
            c = sc.controller(N, min(5, N), "daqp")
            t0 = time.perf_counter()
            simulate(c, sc.x0, T, sc.tol)
            sim = (time.perf_counter() - t0) / T
            model = _bare_model(be)[0]
            inside, bare, prods, perf = [], [], [], time.perf_counter
            for f, bu in zip(fs, bus, strict=True):
                t0 = perf()
                model.update(f=f, bupper=bu)
                info = model.solve()[3]
                bare.append(perf() - t0)
                inside.append(info["solve_time"])
                t0 = perf()
                np.dot(K1, p, out=o1)
                np.dot(SA, w, out=o2)
                np.dot(CL, wc, out=o3)
                prods.append(perf() - t0)
            bare, prods = float(np.mean(bare)), float(np.mean(prods))
        finally:
            gc.enable()
        if r:
            out["sim"].append(sim)
            out["bare"].append(bare)
            out["inside"].append(float(np.mean(inside)))
            out["products"].append(prods)
    med = {k: min(v) for k, v in out.items()}  # the least disturbed repeat
    med["N"], med["T"], med["n_var"] = N, T, int(ctrl.qp.n_var)
    return med


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--N", type=int, nargs="+", default=[20, 50, 100, 200])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)
    sc = load_scenario("paper")
    print(
        f"python bench/bench_compiled_estimate.py --N {' '.join(map(str, args.N))}"
        f" --repeats {args.repeats}; load average " + " ".join(f"{v:.2f}" for v in os.getloadavg())
    )
    print(
        f"{'N':>5} {'simulate':>10} {'bare Python':>12} {'DAQP inside':>12} {'products':>9}"
        f" {'compiled, est.':>16} {'est. / inside':>14}"
    )
    rows = []
    for N in args.N:
        m = case(sc, N, args.repeats)
        lo = m["inside"] + m["products"]
        m["compiled_low"], m["compiled_high"] = lo, m["bare"]
        rows.append(m)
        us = 1e6
        print(
            f"{N:>5} {us * m['sim']:>8.1f}us {us * m['bare']:>10.1f}us {us * m['inside']:>10.1f}us"
            f" {us * m['products']:>7.1f}us {us * lo:>6.1f}-{us * m['bare']:<6.1f}us"
            f" {lo / m['inside']:>5.2f}-{m['bare'] / m['inside']:<5.2f}x"
        )
    print(
        "simulate / compiled estimate: "
        + ", ".join(
            f"N = {m['N']}: {m['sim'] / m['compiled_high']:.2f}-{m['sim'] / m['compiled_low']:.2f}x"
            for m in rows
        )
    )
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(rows, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
