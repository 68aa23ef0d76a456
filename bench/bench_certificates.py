"""Cost of each certificate per closed loop, and its result, on the built-in paper scenarios.

Reproduce (from the repository root)::

    python bench/bench_certificates.py              # paper N=13 M=3, N=20 M=5/10/19; paper-certificate N=20 M=5/10/19
    python bench/bench_certificates.py --repeats 5  # more repeats (medians are reported)

For each closed loop: the solves and the wall time of ``analyze`` with each sample set
(``proof``, ``predicted``, ``trajectory``; Theorem 1 only), of the a-posteriori alpha and of
the bracket, as medians over repeats with fresh controllers (so no warm start carries over),
per closed-loop step and per solve; and what each certifies (alpha, bound). Ratios against
the proof set are taken within each repeat.
"""

from __future__ import annotations

import argparse
import statistics
import time

from chmpc.certificates import (
    ValueFunctionEvaluator,
    a_posteriori_bound,
    analyze,
    optimality_bracket,
)
from chmpc.scenarios.loader import load_scenario

CASES = (
    ("paper", 13, 3),
    ("paper", 20, 5),
    ("paper", 20, 10),
    ("paper", 20, 19),
    ("paper-certificate", 20, 5),
    ("paper-certificate", 20, 10),
    ("paper-certificate", 20, 19),
)
SETS = ("proof", "predicted", "trajectory")


def _time(sc, N, M, res, **kw):
    ctrl = sc.controller(N, M)
    t0 = time.perf_counter()
    cert = analyze(ctrl, res, **kw)
    return time.perf_counter() - t0, cert


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    print(
        f"{'case':28s} {'T':>4s} {'set':10s} {'solves':>7s} {'solves/step':>11s}"
        f" {'time':>8s} {'us/solve':>9s} {'x proof':>8s}  {'alpha':>9s} {'bound':>9s}"
    )
    for name, N, M in CASES:
        sc = load_scenario(name)
        res = sc.simulate(N, M, on_infeasible="stop")
        times = {s: [] for s in (*SETS, "a posteriori + bracket")}
        certs = {}
        for _ in range(args.repeats):
            for s in SETS:
                dt, certs[s] = _time(sc, N, M, res, samples=s, a_posteriori=False, bracket=False)
                times[s].append(dt)
            ev = ValueFunctionEvaluator(sc.controller(N, M))
            t0 = time.perf_counter()
            VT = ev.tail(N).solve(res.states[res.T])
            post = a_posteriori_bound(res, VT.value if VT.ok else float("inf"))
            brk = optimality_bracket(ev, res)
            times["a posteriori + bracket"].append(time.perf_counter() - t0)
        label = f"{name} N={N} M={M}"
        for s in SETS:
            c = certs[s]
            med = statistics.median(times[s])
            ratio = statistics.median(t / p for t, p in zip(times[s], times["proof"], strict=True))
            print(
                f"{label:28s} {res.T:4d} {s:10s} {c.solves:7d} {c.solves / res.T:11.1f}"
                f" {med * 1e3:7.1f}ms {med / c.solves * 1e6:9.1f} {ratio:8.2f}"
                f"  {c.alpha if c.alpha is not None else float('nan'):9.4g}"
                f" {c.bound if c.bound is not None else float('nan'):9.4g}"
            )
        extra = statistics.median(times["a posteriori + bracket"])
        print(
            f"{label:28s} {res.T:4d} {'post+brkt':10s} {2:7d} {'':11s} {extra * 1e3:7.1f}ms"
            f" {'':9s} {'':8s}  alpha_post={post.alpha:.4g} bound={post.bound if post.bound else float('nan'):.4g}"
            f"  J/V_full={brk.ratio:.4g}"
        )


if __name__ == "__main__":
    main()
