"""``certify_set`` throughput in QP solves per second, against a bare DAQP replay (issue 22).

Reproduce (from the repository root)::

    python bench/bench_certify_set.py                    # paper-certificate, N = 20, M = 8, K = 100
    python bench/bench_certify_set.py --K 200 --repeats 5 --json cs.json

One recording run of ``certify_set(scenario, N, M, K, workers=1)`` logs every DAQP call it
makes, in order, per backend (the solver's data vector of each solve, single or in a batch's
loop, and each reset to a cold start).  Timed, in turns (one warm-up round discarded, garbage collector off):

* ``certify_set``: the whole call (sampling, the sweep of one state certificate per sample in
  a fresh in-memory store, the estimate and the scenario's x0 loop);
* ``certify_set, per task``: the same with the worker's controllers built anew in every task
  (what chmpc did before issue 22: the tail QPs of the certificates were built per task);
* ``bare replay``: the same solves on bare ``daqp.Model`` objects set up before timing
  (``update(f, bupper)`` + ``solve()``, resets as recorded), vectors precomputed: the floor.

Reported: the solves, solves per second of both (medians) and the ratio of the times per solve
(median of per-round ratios).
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

from bench_throughput import _bare_model  # noqa: E402

import chmpc  # noqa: E402
import chmpc.studies.worker as worker  # noqa: E402
from chmpc.linear.backends.daqp import DAQPBackend  # noqa: E402
from chmpc.studies import certify_set  # noqa: E402


def record(run):
    """Run ``run()`` logging the DAQP calls: ``[(backend, data or None for a reset)]``."""
    log: list = []
    orig_bind, orig_reset = DAQPBackend._bind_plain, DAQPBackend.reset
    orig_rows = DAQPBackend.bind_rows

    def rows(self):  # the batch loop: one logged solve per data row
        inner = orig_rows(self)
        if inner is None:
            return None

        def loop_logged(D, *args):  # (timed, counts, views) as the tree's loop takes them
            if D is None:  # a LeanGroup's batch: the rows' views (f rows, bupper rows) alone
                F, BU = args[2]
                rows = [
                    f.copy() if bu is None else np.concatenate([bu, f])
                    for f, bu in zip(F, BU, strict=True)
                ]
            else:
                rows = [d.copy() for d in D]
            log.extend((self, d) for d in rows)
            return inner(D, *args)

        return loop_logged

    def bind(self, data, z):
        inner = orig_bind(self, data, z)

        def run_logged():
            log.append((self, data.copy()))
            return inner()

        return run_logged

    def reset(self):
        log.append((self, None))
        return orig_reset(self)

    DAQPBackend._bind_plain, DAQPBackend.reset, DAQPBackend.bind_rows = bind, reset, rows
    try:
        out = run()
    finally:
        DAQPBackend._bind_plain, DAQPBackend.reset = orig_bind, orig_reset
        DAQPBackend.bind_rows = orig_rows
    return out, log


def replayer(log):
    """The bare replay of ``log`` (models set up now) and its number of solves."""
    models = {}
    steps = []
    for be, data in log:
        if id(be) not in models:
            models[id(be)] = _bare_model(be)
        model, m, sense0 = models[id(be)]
        if data is None:
            if m:
                steps.append((model.update, {"sense": sense0}))
        else:
            f, bu = np.ascontiguousarray(data[m:]), np.ascontiguousarray(data[:m])
            steps.append((model, (f, bu) if m else (f, None)))
    n = sum(1 for _, d in log if d is not None)

    def run():
        gc.disable()
        try:
            t0 = time.perf_counter()
            for a, b in steps:
                if isinstance(b, dict):
                    a(sense=b["sense"].copy())
                else:
                    f, bu = b
                    if bu is None:
                        a.update(f=f)
                    else:
                        a.update(f=f, bupper=bu)
                    a.solve()
            return time.perf_counter() - t0
        finally:
            gc.enable()

    return run, n


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="paper-certificate")
    ap.add_argument("-N", type=int, default=20)
    ap.add_argument("-M", type=int, default=8)
    ap.add_argument("--K", type=int, default=100, help="samples (default 100)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)
    load0 = os.getloadavg()
    print(
        f"python bench/bench_certify_set.py --scenario {args.scenario} -N {args.N} -M {args.M}"
        f" --K {args.K} --repeats {args.repeats}\n  chmpc {chmpc.__version__},"
        f" {os.cpu_count()} cores, load average " + " ".join(f"{v:.2f}" for v in load0)
    )

    def run_chmpc():
        t0 = time.perf_counter()
        cert = certify_set(args.scenario, args.N, args.M, args.K, workers=1, progress=False)
        return time.perf_counter() - t0, cert

    def run_per_task():
        keep = worker._keep
        worker._CONTROLLER_CACHE.clear()
        worker._keep = lambda *a: None
        try:
            return run_chmpc()[0]
        finally:
            worker._keep = keep

    (_, cert), log = record(run_chmpc)
    bare, n_bare = replayer(log)
    rounds = []
    for r in range(args.repeats + 1):
        fns = [("chmpc", lambda: run_chmpc()[0]), ("per task", run_per_task), ("bare", bare)]
        out = {k: fn() for k, fn in (fns if r % 2 else fns[::-1])}
        if r:
            rounds.append(out)
    med = statistics.median
    t_c, t_b = med(o["chmpc"] for o in rounds), med(o["bare"] for o in rounds)
    t_p = med(o["per task"] for o in rounds)
    ratio = med(o["chmpc"] / o["bare"] for o in rounds)
    ratio_p = med(o["per task"] / o["bare"] for o in rounds)
    reported = int(cert.report.solves) if cert.report is not None else None
    doc = {
        "scenario": args.scenario,
        "N": args.N,
        "M": args.M,
        "K": args.K,
        "solves": n_bare,
        "sweep_reported_solves": reported,
        "certify_set_s": t_c,
        "bare_s": t_b,
        "solves_per_s": n_bare / t_c,
        "bare_solves_per_s": n_bare / t_b,
        "ratio": ratio,
        "per_task_s": t_p,
        "per_task_solves_per_s": n_bare / t_p,
        "per_task_ratio": ratio_p,
        "load": [load0, os.getloadavg()],
    }
    print(
        f"\ncertify_set {args.scenario} N = {args.N}, M = {args.M}, K = {args.K}:"
        f" {n_bare} DAQP solves ({reported} counted by the sweep)\n"
        f"  certify_set, controllers per task (before)  {1e3 * t_p:8.1f} ms"
        f"  {doc['per_task_solves_per_s']:9.0f} solves/s  {ratio_p:6.2f}x the bare replay\n"
        f"  certify_set, controllers kept               {1e3 * t_c:8.1f} ms"
        f"  {doc['solves_per_s']:9.0f} solves/s  {ratio:6.2f}x the bare replay\n"
        f"  bare replay                                 {1e3 * t_b:8.1f} ms"
        f"  {doc['bare_solves_per_s']:9.0f} solves/s"
    )
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(doc, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
