"""Sweep throughput: serial vs process pool vs Dask LocalCluster, and the per-task overhead.

Reproduce (from the repository root)::

    python bench/bench_sweep.py                  # about a minute serial, then pool and Dask
    python bench/bench_sweep.py --quick          # about 10 s serial
    python bench/bench_sweep.py --repeats 3      # 3 rounds, medians (for a shared machine)
    python bench/bench_sweep.py --json out.json  # also write every number

The sweep: built-in scenario ``paper``, N in {6, 13, 20} x M in {1, 3, 5}, closed loops
(``on_infeasible="stop"``, step limit 3000) from K seeded hit-and-run samples of the positions
``[-1, 1] x [-0.5, 1.5]`` inside the safe set, at rest (K = 1100: about 10 000 closed loops and
3.5 million QP solves; K = 200 with ``--quick``).  Each executor runs the same sweep into a
fresh store, with the default chunking (about 20 tasks per worker) unless ``--chunk`` is given:

* ``serial``: ``run_sweep(..., workers=1)``, in this process;
* ``pool``: the default local process pool with ``--workers`` processes (default 2);
* ``dask``: ``run_sweep(..., dask="local")``, a ``distributed.LocalCluster`` with
  ``--workers`` single-threaded worker processes.

Reported per executor: wall time end to end (start-up of the workers, planning and store
included), the start-up, the loop time (first task submitted to last task committed), closed
loops per second and QP solves per second (end to end), the speed-up over serial (serial wall
time / wall time, formed within each round), and the per-task overhead ``(loop time x workers
- sum of the tasks' compute times in the workers) / tasks`` (scheduling, pickling, transfer,
commits and idle workers at the end), in ms and as a share of the mean task time.  With
``--repeats R`` the executors take turns in R rounds (rotating order) and medians are shown.
The stores are compared row by row (they must be identical).

On a machine shared with other jobs the parallel runs suffer first.  Before every round a
*capacity probe* runs a fixed pure-Python CPU load in one process, then in two processes at
once, and prints the ratio: about 2 on two free cores, about 1 when another job holds a core.
The probe says what speed-up the machine could give at that moment.
"""

from __future__ import annotations

import argparse
import json
import logging
import multiprocessing
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import chmpc
from chmpc.scenarios.loader import load_scenario
from chmpc.studies.plan import plan_sweep
from chmpc.studies.run import run_sweep
from chmpc.studies.sampling import SafeSet
from chmpc.studies.spec import ComputeOptions, SweepSpec
from chmpc.studies.store import ResultStore


def build_spec(K: int) -> SweepSpec:
    sc = load_scenario("paper")
    ss = SafeSet.from_scenario(sc, coords=["px", "py"], lower=[-1.0, -0.5], upper=[1.0, 1.5])
    X = ss.sample(K, seed=0)
    return SweepSpec.build(
        "paper",
        N=[6, 13, 20],
        M=[1, 3, 5],
        x0s=X,
        compute=ComputeOptions(max_steps=3000),
        name=f"bench-{K}",
    )


def _burn(n: int) -> float:
    t = time.perf_counter()
    s = 0
    for i in range(n):
        s += i * i % 7
    return time.perf_counter() - t


def capacity(pool, n: int = 6_000_000) -> float:
    """Wall time of the load in one process x 2 / wall time of two copies at once."""
    one = pool.apply(_burn, (n,))
    t = time.perf_counter()
    pool.map(_burn, [n, n], chunksize=1)
    two = time.perf_counter() - t
    return 2 * one / two


def run_one(plan, name: str, kinds: dict, chunk, tmp: Path, rnd: int) -> dict:
    db = tmp / f"{name}-{rnd}.db"
    t0 = time.perf_counter()
    rep = run_sweep(plan, db, chunk=chunk, progress=False, **kinds[name])
    wall = time.perf_counter() - t0
    return {
        "db": str(db),
        "executor": rep.executor,
        "workers": rep.workers,
        "chunk": rep.chunk,
        "tasks": rep.tasks,
        "wall_s": wall,
        "startup_s": rep.startup_seconds,
        "loop_s": rep.loop_seconds,
        "compute_s": rep.compute_seconds,
        "closed_loops": rep.closed_loops,
        "solves": rep.solves,
        "closed_loops_per_s": rep.closed_loops / wall,
        "solves_per_s": rep.solves / wall,
        "overhead_per_task_s": rep.overhead_per_task or 0.0,
        "overhead_fraction": rep.overhead_fraction or 0.0,
        "mean_task_s": rep.compute_seconds / max(1, rep.tasks),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="a sweep of about 10 s serial")
    ap.add_argument("--K", type=int, help="initial states (default 1100, --quick 200)")
    ap.add_argument(
        "--workers", type=int, default=2, help="pool / LocalCluster workers (default 2)"
    )
    ap.add_argument("--chunk", type=int, help="points per task (default: run_sweep's)")
    ap.add_argument("--repeats", type=int, default=1, help="rounds (default 1)")
    ap.add_argument(
        "--only", nargs="+", choices=["serial", "pool", "dask"], default=["serial", "pool", "dask"]
    )
    ap.add_argument("--json", metavar="FILE", help="write every number to FILE")
    args = ap.parse_args(argv)
    logging.getLogger("distributed").setLevel(logging.ERROR)
    K = args.K or (200 if args.quick else 1100)
    plan = plan_sweep(build_spec(K))
    print(
        f"chmpc {chmpc.__version__}, Python {platform.python_version()}, {os.cpu_count()} cores,"
        f" load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}"
    )
    print(
        f"sweep: scenario paper, N in {{6, 13, 20}} x M in {{1, 3, 5}} x {K} starts ="
        f" {len(plan.points)} closed loops; {args.repeats} round(s)\n"
    )
    kinds = {
        "serial": {"workers": 1},
        "pool": {"workers": args.workers},
        "dask": {"workers": args.workers, "dask": "local"},
    }
    try:
        import distributed  # noqa: F401
    except ImportError:
        if "dask" in args.only:
            print("dask: skipped (distributed is not installed)")
        args.only = [k for k in args.only if k != "dask"]
    tmp = Path(tempfile.mkdtemp(prefix="chmpc-bench-sweep-"))
    runs: dict[str, list[dict]] = {k: [] for k in args.only}
    probes: list[float] = []
    ratios: dict[str, list[float]] = {k: [] for k in args.only}
    with multiprocessing.get_context("spawn").Pool(2) as probe_pool:
        probe_pool.map(_burn, [1000, 1000])
        for rnd in range(args.repeats):
            probes.append(capacity(probe_pool))
            order = args.only[rnd % len(args.only) :] + args.only[: rnd % len(args.only)]
            line = []
            for name in order:
                r = run_one(plan, name, kinds, args.chunk, tmp, rnd)
                runs[name].append(r)
                line.append(f"{name} {r['wall_s']:.1f} s")
            if "serial" in runs:
                for name in args.only:
                    ratios[name].append(runs["serial"][-1]["wall_s"] / runs[name][-1]["wall_s"])
            print(f"round {rnd + 1}: capacity probe {probes[-1]:.2f}x; " + ", ".join(line))
        probes.append(capacity(probe_pool))
    print(f"capacity probe after the last round: {probes[-1]:.2f}x\n")

    def med(name, key):
        return statistics.median(r[key] for r in runs[name])

    print(
        f"{'executor':18s} {'wall s':>7s} {'start s':>7s} {'loops/s':>8s} {'solves/s':>9s}"
        f" {'speed-up':>9s} {'tasks':>6s} {'chunk':>6s} {'task ms':>8s} {'overhead/task':>15s}"
    )
    summary = {}
    for name in args.only:
        sp = statistics.median(ratios[name]) if ratios[name] else float("nan")
        first = runs[name][0]
        summary[name] = {
            "executor": first["executor"],
            "wall_s": med(name, "wall_s"),
            "startup_s": med(name, "startup_s"),
            "loop_s": med(name, "loop_s"),
            "closed_loops_per_s": med(name, "closed_loops_per_s"),
            "solves_per_s": med(name, "solves_per_s"),
            "speedup": sp,
            "speedups": ratios[name],
            "tasks": first["tasks"],
            "chunk": first["chunk"],
            "mean_task_s": med(name, "mean_task_s"),
            "overhead_per_task_s": med(name, "overhead_per_task_s"),
            "overhead_fraction": med(name, "overhead_fraction"),
        }
        s = summary[name]
        print(
            f"{s['executor']:18s} {s['wall_s']:7.2f} {s['startup_s']:7.2f}"
            f" {s['closed_loops_per_s']:8.1f} {s['solves_per_s']:9.0f} {sp:8.2f}x {s['tasks']:6d}"
            f" {s['chunk']:6d} {1e3 * s['mean_task_s']:8.1f} {1e3 * s['overhead_per_task_s']:7.2f} ms"
            f" {100 * s['overhead_fraction']:4.1f}%"
        )
    rows = {}
    for name, rs in runs.items():
        for i, r in enumerate(rs):
            with ResultStore.open_existing(r["db"]) as st:
                rows[f"{name}-{i}"] = st.rows()
    ref = next(iter(rows.values()), None)
    same = all(v == ref for v in rows.values())
    print(f"\nstores identical across all {len(rows)} runs: {same}")
    if "pool" in summary and "serial" in summary:
        p = summary["pool"]
        print(
            f"targets: process pool >= 1.7x serial: {p['speedup']:.2f}x"
            f" ({'met' if p['speedup'] >= 1.7 else 'NOT met'}; capacity probes"
            f" {', '.join(f'{v:.2f}x' for v in probes)}); per-task overhead < 5%:"
            f" {100 * p['overhead_fraction']:.1f}% ({'met' if p['overhead_fraction'] < 0.05 else 'NOT met'})"
        )
    print(f"load average after: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    if args.json:
        doc = {
            "K": K,
            "points": len(plan.points),
            "workers": args.workers,
            "capacity_probes": probes,
            "summary": summary,
            "runs": runs,
            "stores_identical": same,
        }
        Path(args.json).write_text(json.dumps(doc, indent=2) + "\n")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
