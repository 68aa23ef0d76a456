"""Where a process pool pays: its start-up against the serial time of the example sweeps.

Reproduce (from the repository root)::

    python bench/bench_executor_choice.py               # the two example sweeps, 2 workers
    python bench/bench_executor_choice.py --workers 4
    python bench/bench_executor_choice.py --json out.json

For each example sweep (``examples/sweep_paper.toml``, ``examples/sweep_disturbance.toml``)
it runs, in one process and one after the other, into fresh stores:

* ``serial``: ``run_sweep(..., workers=1)``;
* ``pool``: ``run_sweep(..., workers=W)``, a process pool of W workers (forced);
* ``default``: ``run_sweep(...)`` without ``workers``: it runs the first two tasks here and
  starts a pool for the rest only where :func:`chmpc.studies.executors.pool_pays` says so
  (with the start-up :data:`~chmpc.studies.executors.POOL_STARTUP_S`).

Printed per sweep: wall time of each (from the call to its return), the pool's start-up
(``SweepReport.startup_seconds``), which executor the default chose, and the ratios pool /
serial and default / serial formed within the run.  The stores are compared row by row (the
executor never changes a result).  On a loaded machine a pool gains less than its worker
count; the start-up measured here is what ``POOL_STARTUP_S`` should be near.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import chmpc
from chmpc.studies.executors import POOL_STARTUP_S
from chmpc.studies.run import run_sweep
from chmpc.studies.spec import load_sweep_spec
from chmpc.studies.store import ResultStore

ROOT = Path(__file__).resolve().parents[1]
SPECS = ("examples/sweep_paper.toml", "examples/sweep_disturbance.toml")


def _rows(db: Path) -> list[tuple]:
    with ResultStore.open_existing(db) as st:
        return st.rows()


def run_one(spec, db: Path, **kw) -> dict:
    t0 = time.perf_counter()
    rep = run_sweep(spec, db, progress=False, **kw)
    return {
        "wall_s": time.perf_counter() - t0,
        "executor": rep.executor,
        "workers": rep.workers,
        "startup_s": rep.startup_seconds,
        "points": rep.points_computed,
        "note": rep.executor_note,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--workers", type=int, default=2, help="pool workers (default 2)")
    ap.add_argument("--json", metavar="FILE", help="write every number to FILE")
    args = ap.parse_args(argv)
    print(
        f"chmpc {chmpc.__version__}, Python {platform.python_version()}, {os.cpu_count()} cores,"
        f" load average {' '.join(f'{v:.2f}' for v in os.getloadavg())};"
        f" POOL_STARTUP_S = {POOL_STARTUP_S:g}\n"
    )
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for rel in SPECS:
            spec = load_sweep_spec(ROOT / rel)
            runs = {}
            for name, kw in (
                ("serial", {"workers": 1}),
                ("pool", {"workers": args.workers}),
                ("default", {}),
            ):
                runs[name] = run_one(spec, Path(tmp) / f"{spec.name}-{name}.db", **kw)
            same = len({tuple(_rows(Path(tmp) / f"{spec.name}-{n}.db")) for n in runs}) == 1
            s = runs["serial"]["wall_s"]
            print(f"{rel}: {runs['serial']['points']} points")
            for name, r in runs.items():
                print(
                    f"  {name:8s} {r['executor']:13s} x{r['workers']}  wall {r['wall_s']:6.2f} s"
                    f"  start-up {r['startup_s']:5.2f} s  ratio to serial {r['wall_s'] / s:5.2f}"
                )
            print(f"  default chose: {runs['default']['note'] or runs['default']['executor']}")
            print(f"  stores identical: {same}\n")
            out[rel] = {"runs": runs, "stores_identical": same}
            if not same:
                print("FAIL: the executors gave different stores", file=sys.stderr)
                return 1
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":  # needed: the process pool imports this script again in each worker
    sys.exit(main())
