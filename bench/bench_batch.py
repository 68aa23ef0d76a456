"""``simulate_many`` against a bare DAQP loop over the same starts (issue 22, item 1).

Reproduce (from the repository root)::

    python bench/bench_batch.py                      # paper, N = 20 / M = 5 and N = 13 / M = 3
    python bench/bench_batch.py --K 400 --repeats 9 --json batch.json
    python bench/bench_batch.py --split              # also the starts infeasible at once apart

The starts are a seeded grid of positions around the ``paper`` scenario's x0 (its velocity),
some of them infeasible at once.  Timed, in turns within each repeat (the order alternates, one
warm-up repeat is discarded, the garbage collector is off while timing):

* ``simulate_many``: ``simulate_many(ctrl, X0, max_steps, tol)`` (the table and the stacked
  trajectories), one controller built before timing (every loop starts cold);
* ``loop of simulate``: ``ctrl.reset(); simulate(ctrl, x0, ...)`` per start;
* ``bare formed``: a plain Python loop per start over a ``daqp.Model`` set up once on the same
  condensed QP: reset to a cold start, then per step the data ``D @ [1; x]``, ``update(f, bupper)``,
  ``solve()``, ``x <- A x + B u``, for the same number of solves as chmpc's loop (what a
  user's own loop does: no check, no records);
* ``bare replay``: the strict floor: only ``update + solve`` on precomputed vectors.

Reported: solves per second (medians of the repeats) and the throughput ratio
``simulate_many / bare`` formed within each repeat (median over repeats).  Target: >= 0.9x the
bare loop's throughput.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from bench_throughput import _bare_model, _data, _replay  # noqa: E402

import chmpc  # noqa: E402
from chmpc.scenarios.loader import load_scenario  # noqa: E402

TARGET = 0.9


def starts(sc, K: int, seed: int = 0) -> np.ndarray:
    """``K`` starts: the positions of x0 moved on a seeded uniform square of half-width 0.6."""
    rng = np.random.default_rng(seed)
    X = np.tile(sc.x0, (K, 1))
    X[:, :2] += rng.uniform(-0.6, 0.6, (K, 2))
    return X


def case(sc, N: int, M: int, K: int, X0: np.ndarray | None = None):
    """The timed callables of one (N, M): chmpc's batch, the simulate loop, the two floors."""
    ctrl = sc.controller(N, M, "daqp")
    X0 = starts(sc, K) if X0 is None else X0
    ref = chmpc.simulate_many(ctrl, X0, sc.max_steps, sc.tol)
    be = ctrl._backend
    model, m, sense0 = _bare_model(be)
    D = np.ascontiguousarray(be.data_map)
    A, B = sc.problem.system.A, sc.problem.system.B
    loops = [ref.states_of(i)[: ref.solves[i]] for i in range(K)]
    data = [_data(be, X) for X in loops]
    nu = B.shape[1]
    n_solves = int(ref.solves.sum())

    def run_many():
        t0 = time.perf_counter()
        chmpc.simulate_many(ctrl, X0, sc.max_steps, sc.tol)
        return time.perf_counter() - t0

    def run_loop():
        t0 = time.perf_counter()
        for x in X0:
            ctrl.reset()
            chmpc.simulate(ctrl, x, sc.max_steps, sc.tol, "stop")
        return time.perf_counter() - t0

    def run_formed():
        upd, solve, dot = model.update, model.solve, np.dot
        t0 = time.perf_counter()
        for x0, steps in zip(X0, ref.solves.tolist(), strict=True):
            if m:
                upd(sense=sense0.copy())
            p = np.concatenate([[1.0], x0])
            x = p[1:]
            for _ in range(steps):
                d = dot(D, p)
                upd(f=d[m:], bupper=d[:m])
                z = solve()[0]
                x[:] = dot(A, x) + dot(B, z[:nu])
        return time.perf_counter() - t0

    def run_replay():
        return _replay([(model, sense0 if m else None, fs, bus) for fs, bus in data])

    return (
        ref,
        n_solves,
        {
            "simulate_many": run_many,
            "loop of simulate": run_loop,
            "bare formed": run_formed,
            "bare replay": run_replay,
        },
    )


def measure(fns: dict, repeats: int) -> list[dict]:
    runs = []
    names = list(fns)
    for r in range(repeats + 1):
        order = names if r % 2 else names[::-1]
        gc.disable()
        try:
            out = {name: fns[name]() for name in order}
        finally:
            gc.enable()
        if r:
            runs.append(out)
    return runs


def split(sc, N: int, M: int, ref, X0: np.ndarray, repeats: int) -> dict:
    """``simulate_many`` against the bare loop on the starts infeasible at once and the rest.

    Per part: the ratio of the smallest times of ``repeats`` turns and chmpc's time beyond the
    bare loop's per start.
    """
    out = {}
    at_once = ref.status == "infeasible"
    at_once &= ref.T == 0
    for name, sel in (("infeasible at once", at_once), ("the rest", ~at_once)):
        if not sel.any():
            continue
        _, n, fns = case(sc, N, M, int(sel.sum()), X0[sel])
        fns = {k: fns[k] for k in ("simulate_many", "bare formed")}
        runs = measure(fns, repeats)
        best = {k: min(o[k] for o in runs) for k in fns}
        out[name] = {
            "starts": int(sel.sum()),
            "solves": n,
            "ratio": best["bare formed"] / best["simulate_many"],
            "extra_us_per_start": (best["simulate_many"] - best["bare formed"])
            / int(sel.sum())
            * 1e6,
            "bare_us_per_start": best["bare formed"] / int(sel.sum()) * 1e6,
        }
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--K", type=int, default=200, help="starts (default 200)")
    ap.add_argument("--repeats", type=int, default=7, help="repeats (default 7)")
    ap.add_argument("--json", metavar="FILE", help="write every number to FILE")
    ap.add_argument(
        "--split",
        action="store_true",
        help="also time the starts infeasible at once and the rest apart (smallest of turns)",
    )
    args = ap.parse_args(argv)
    sc = load_scenario("paper")
    load0 = os.getloadavg()
    print(
        f"python bench/bench_batch.py --K {args.K} --repeats {args.repeats}\n"
        f"  chmpc {chmpc.__version__}, {os.cpu_count()} cores, load average "
        + " ".join(f"{v:.2f}" for v in load0)
    )
    med = statistics.median
    doc = {"K": args.K, "repeats": args.repeats, "cases": []}
    for N, M in ((20, 5), (13, 3)):
        ref, n, fns = case(sc, N, M, args.K)
        runs = measure(fns, args.repeats)
        per = {k: n / med(o[k] for o in runs) for k in fns}
        ratio = {
            k: med(o[k] / o["simulate_many"] for o in runs)
            for k in ("loop of simulate", "bare formed", "bare replay")
        }
        counts = dict(zip(*np.unique(ref.status, return_counts=True), strict=True))
        print(
            f"\npaper N = {N}, M = {M}: {args.K} starts"
            f" ({', '.join(f'{k} {v}' for k, v in counts.items())}), {n} solves"
        )
        for k in fns:
            r = "" if k == "simulate_many" else f"   simulate_many / this: {ratio[k]:.3f}x"
            print(f"  {k:<17} {per[k]:>9.0f} solves/s{r}")
        met = ratio["bare formed"] >= TARGET
        print(
            f"  target >= {TARGET}x the bare loop (formed data, advanced state):"
            f" {'MET' if met else 'MISSED'}; against the precomputed replay"
            f" {ratio['bare replay']:.3f}x"
        )
        doc["cases"].append(
            {
                "N": N,
                "M": M,
                "solves": n,
                "solves_per_s": per,
                "throughput_ratio": ratio,
                "met": met,
                "statuses": {str(k): int(v) for k, v in counts.items()},
            }
        )
        if args.split:
            parts = split(sc, N, M, ref, starts(sc, args.K), args.repeats)
            doc["cases"][-1]["split"] = parts
            for name, p in parts.items():
                print(
                    f"  {name}: {p['starts']} starts, {p['solves']} solves, ratio {p['ratio']:.3f}x"
                    f" (smallest times), chmpc {p['extra_us_per_start']:.1f} us a start beyond"
                    f" the bare loop's {p['bare_us_per_start']:.1f} us"
                )
    load1 = os.getloadavg()
    print("\nload average after " + " ".join(f"{v:.2f}" for v in load1))
    doc["load"] = [load0, load1]
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(doc, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
