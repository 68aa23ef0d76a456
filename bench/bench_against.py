"""This working tree's controller against another git revision's, in one process (one run).

Reproduce (from the repository root)::

    python bench/bench_against.py                  # against main, N in {6, 20, 40}, 15 repeats
    python bench/bench_against.py --ref HEAD~3 --N 20 --repeats 30

The other revision's ``src/chmpc`` is exported with ``git archive`` into a temporary folder and
imported as the package ``chmpc_ref`` (its ``chmpc`` imports rewritten), so that both
implementations run in the same process, on the same states, taking turns within every repeat:
their ratio is not disturbed by the load of the machine.  Timed, per solve on the closed-loop
states of the built-in ``paper`` scenario (x0 and M from the file, M = min(5, N)):

* ``solve``: ``ConstraintHorizonMPC.solve(x)`` plus reading ``sol.u`` (fresh controller per
  repeat, the states in loop order);
* ``simulate``: the whole ``simulate(controller, x0, T, tol)`` call divided by its ``T`` steps.

Per repeat the median over the states is taken (simulate: the mean step); printed are the
medians over the repeats of each time and of the per-repeat ratio (this tree / the other).
Both are checked to give the same first inputs (to 1e-12).
"""

from __future__ import annotations

import argparse
import gc
import importlib
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def export_ref(ref: str, into: Path) -> Path:
    """``git archive REF src/chmpc`` into ``into``, as the package ``chmpc_ref``; returns its parent."""
    tar = subprocess.run(
        ["git", "-C", str(ROOT), "archive", ref, "src/chmpc"], check=True, capture_output=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=tar, check=True)
    src = into / "src" / "chmpc"
    dst = into / "chmpc_ref"
    src.rename(dst)
    pat = re.compile(r"\bchmpc(?=[.\s\"',)]|$)", re.M)
    for py in dst.rglob("*.py"):
        py.write_text(pat.sub("chmpc_ref", py.read_text()))
    return into


def timed_solves(pkg, problem, states) -> tuple[float, np.ndarray]:
    ctrl = pkg.ConstraintHorizonMPC.from_problem(problem)
    perf = time.perf_counter
    times, U0 = np.empty(len(states)), []
    gc.collect()
    gc.disable()
    try:
        for k, x in enumerate(states):
            t0 = perf()
            u = ctrl.solve(x).u
            times[k] = perf() - t0
            U0.append(u)
    finally:
        gc.enable()
    return float(np.median(times)), np.array(U0)


def timed_loop(pkg, problem, x0, T, tol) -> float:
    ctrl = pkg.ConstraintHorizonMPC.from_problem(problem)
    gc.collect()
    gc.disable()
    try:
        t0 = time.perf_counter()
        res = pkg.simulate(ctrl, x0, T, tol)
        elapsed = time.perf_counter() - t0
    finally:
        gc.enable()
    assert res.T == T, (res.T, T)
    return elapsed / T


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ref", default="main", help="git revision to compare with (main)")
    ap.add_argument("--N", type=int, nargs="+", default=[6, 20, 40])
    ap.add_argument("--repeats", type=int, default=15)
    args = ap.parse_args(argv)
    import chmpc
    from chmpc.scenarios.loader import load_scenario

    with tempfile.TemporaryDirectory() as tmp:
        sys.path.insert(0, str(export_ref(args.ref, Path(tmp))))
        ref = importlib.import_module("chmpc_ref")
        ref_loader = importlib.import_module("chmpc_ref.scenarios.loader")
        print(
            f"this tree ({ROOT.name}) against {args.ref}: python bench/bench_against.py"
            f" --ref {args.ref} --N {' '.join(map(str, args.N))} --repeats {args.repeats}"
        )
        print(f"{'N':>4s} {'what':9s} {'this us':>9s} {'ref us':>9s} {'this/ref':>9s}")
        for N in args.N:
            sc, sc_ref = load_scenario("paper"), ref_loader.load_scenario("paper")
            prob, prob_ref = sc.make_problem(N), sc_ref.make_problem(N)
            cl = chmpc.simulate(chmpc.ConstraintHorizonMPC.from_problem(prob), sc.x0, 2000)
            states, T = cl.states[: cl.T], cl.T
            rows = {"solve": [], "simulate": []}
            for r in range(args.repeats + 1):
                order = [(chmpc, prob), (ref, prob_ref)]
                if r % 2:
                    order.reverse()
                got = {}
                for pkg, p in order:
                    med, U0 = timed_solves(pkg, p, states)
                    step = timed_loop(pkg, p, sc.x0, T, sc.tol)
                    got[pkg.__name__] = (med, step, U0)
                if r == 0:  # warm-up
                    assert np.abs(got["chmpc"][2] - got["chmpc_ref"][2]).max() <= 1e-12
                    continue
                rows["solve"].append((got["chmpc"][0], got["chmpc_ref"][0]))
                rows["simulate"].append((got["chmpc"][1], got["chmpc_ref"][1]))
            for what, vals in rows.items():
                a = np.array(vals)
                ratio = float(np.median(a[:, 0] / a[:, 1]))
                print(
                    f"{N:4d} {what:9s} {np.median(a[:, 0]) * 1e6:9.2f}"
                    f" {np.median(a[:, 1]) * 1e6:9.2f} {ratio:9.3f}"
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
