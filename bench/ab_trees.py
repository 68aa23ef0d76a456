"""A/B timing of this tree's chmpc against another source tree, interleaved in one run.

Reproduce (from the repository root)::

    git archive main | tar -x -C /tmp/chmpc-main     # the tree to compare against
    python bench/ab_trees.py --base /tmp/chmpc-main/src
    python bench/ab_trees.py --base /tmp/chmpc-main/src --N 6 20 80 --rounds 21 --json ab.json

Two worker processes are started, one importing chmpc from ``--base`` and one from this
tree's ``src``; both build the same controllers (the built-in ``paper`` scenario, M =
min(5, N)) and the parent asks them in turn, alternating which goes first, to time:

* ``sim daqp`` / ``sim qpmad``: one ``simulate(controller, x0, T, tol)`` call on a freshly
  built controller (the nominal loop), divided by its T steps; best of ``--reps``;
* ``ctrl daqp`` / ``ctrl qpmad``: ``controller.solve(x)`` + reading ``sol.u`` over the
  loop's states, in order, on a fresh controller (median per solve); best of ``--reps``;
* ``sweep``: the first ``--sweep-points`` points of ``examples/sweep_paper.toml`` run serially
  (``run_sweep(plan, workers=1)``, in-memory store), seconds per point;
* with ``--analyze``: ``analyze(controller, loop)`` (the proof set, a posteriori and bracket) on
  ``paper-certificate`` (N = 20, M = 10), ``paper`` (20, 5) and ``tracking`` (20, 5), with a
  controller analysed before (``kept``: its tail controllers kept, as in a sweep task) and a
  fresh one (``fresh``: the tail QPs built in the call); best of ``--reps``.  Only these with
  ``--only-analyze``.

A ratio ``this / base`` is formed per round and its median over the rounds is reported with
the smallest and largest; the garbage collector is off while timing.  Both trees must agree
on every result (same T and J of the loop to the bit, same stored rows of the sweep; the
certificates' solves, beta, alpha and per-inequality alpha to 1e-9 relative).

    python bench/ab_trees.py --base /tmp/base/src --only-analyze --rounds 9    # issue 22, item 2
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SRC = HERE.parent / "src"
SPEC = HERE.parent / "examples" / "sweep_paper.toml"


# ------------------------------------------------------------------------------------- worker
def _worker() -> None:  # pragma: no cover - runs in the child processes
    import numpy as np

    from chmpc.scenarios.loader import load_scenario
    from chmpc.simulation.closed_loop import simulate
    from chmpc.studies.plan import SweepPlan, plan_sweep
    from chmpc.studies.run import run_sweep
    from chmpc.studies.spec import load_sweep_spec

    sc = load_scenario("paper")
    states: dict[tuple, np.ndarray] = {}
    loops: dict[tuple, tuple] = {}
    for line in sys.stdin:
        cmd = json.loads(line)
        gc.collect()
        gc.disable()
        try:
            if cmd["what"] == "sweep":
                plan = plan_sweep(load_sweep_spec(SPEC))
                sub = SweepPlan(plan.spec, plan.points[: cmd["points"]], plan.spec_hash)
                t0 = time.perf_counter()
                rep = run_sweep(sub, None, workers=1, progress=False, keep_results=True)
                dt = (time.perf_counter() - t0) / len(sub.points)
                check = [(r.idx, r.status, r.T, r.J) for r in rep.results]
                out = {"seconds": dt, "check": check}
            elif cmd["what"] == "analyze":
                out = _time_analyze(cmd, loops)
            else:
                N, solver, best = cmd["N"], cmd["solver"], []
                for _ in range(cmd["reps"]):  # best of reps, each on a fresh controller
                    ctrl = sc.controller(N, min(5, N), solver)
                    if cmd["what"] == "sim":
                        t0 = time.perf_counter()
                        res = simulate(ctrl, sc.x0, sc.max_steps, sc.tol)
                        best.append((time.perf_counter() - t0) / res.T)
                        states[(N, solver)] = res.states[: res.T]
                        check = [res.T, res.J]
                    else:
                        X = states[(N, solver)]
                        times = []
                        perf = time.perf_counter
                        for x in X:
                            t0 = perf()
                            ctrl.solve(x).u  # noqa: B018 - reading u is part of a solve's use
                            times.append(perf() - t0)
                        best.append(statistics.median(times))
                        check = len(X)
                out = {"seconds": min(best), "check": check}
        finally:
            gc.enable()
        sys.stdout.write(json.dumps(out) + "\n")
        sys.stdout.flush()


def _time_analyze(cmd: dict, loops: dict) -> dict:  # pragma: no cover - in the children
    """``analyze`` on a kept or a fresh controller: best of ``reps`` seconds and the numbers."""
    from chmpc.certificates.analysis import analyze
    from chmpc.scenarios.loader import load_scenario
    from chmpc.simulation.closed_loop import simulate

    key = (cmd["scenario"], cmd["N"], cmd["M"])
    if key not in loops:
        sc = load_scenario(cmd["scenario"])
        ctrl = sc.controller(cmd["N"], cmd["M"], "daqp")
        loop = simulate(ctrl, sc.x0, sc.max_steps, sc.tol)
        analyze(ctrl, loop)  # its tail controllers are built now and kept
        loops[key] = (sc, ctrl, loop)
    sc, kept, loop = loops[key]
    best = []
    for _ in range(cmd["reps"]):
        ctrl = kept if cmd["mode"] == "kept" else sc.controller(cmd["N"], cmd["M"], "daqp")
        t0 = time.perf_counter()
        cert = analyze(ctrl, loop)
        best.append(time.perf_counter() - t0)
    sharp = cert.per_inequality
    check = [cert.solves, cert.beta, cert.alpha, None if sharp is None else sharp.alpha]
    return {"seconds": min(best), "check": check}


def _same(a, b) -> bool:
    """The workers' checks agree (floats to 1e-9 relative: the certificates' numbers)."""
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(u, v) for u, v in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float):
        return a == b or abs(a - b) <= 1e-9 * max(abs(a), abs(b))
    return a == b


# ------------------------------------------------------------------------------------- parent
def _start(src: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(src))
    return subprocess.Popen(
        [sys.executable, __file__, "--worker"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env=env,
        cwd=str(HERE.parent),
    )


def _ask(proc: subprocess.Popen, cmd: dict) -> dict:
    proc.stdin.write(json.dumps(cmd) + "\n")
    proc.stdin.flush()
    line = proc.stdout.readline()
    if not line:
        raise RuntimeError("a worker died (see its error above)")
    return json.loads(line)


def main(argv: list[str] | None = None) -> int:
    """Run the A/B comparison and print one line per quantity."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", type=Path, help="the other tree's src folder (required)")
    ap.add_argument("--N", type=int, nargs="+", default=[6, 20])
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--reps", type=int, default=5, help="best of REPS per round (sim, ctrl)")
    ap.add_argument("--sweep-points", type=int, default=60)
    ap.add_argument("--analyze", action="store_true", help="time analyze too (issue 22)")
    ap.add_argument("--only-analyze", action="store_true", help="time analyze only")
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        _worker()
        return 0
    if args.base is None:
        ap.error("--base is required")
    procs = {"base": _start(args.base.resolve()), "this": _start(SRC)}
    cmds = []
    for N in [] if args.only_analyze else args.N:
        for solver in ("daqp", "qpmad"):
            cmds += [{"what": "sim", "N": N, "solver": solver, "reps": args.reps}]
            cmds += [{"what": "ctrl", "N": N, "solver": solver, "reps": args.reps}]
    if args.sweep_points and not args.only_analyze:
        cmds.append({"what": "sweep", "points": args.sweep_points})
    if args.analyze or args.only_analyze:
        for name, N, M in (("paper-certificate", 20, 10), ("paper", 20, 5), ("tracking", 20, 5)):
            for mode in ("kept", "fresh"):
                cmds.append(
                    {"what": "analyze", "scenario": name, "N": N, "M": M, "mode": mode,
                     "reps": args.reps}
                )  # fmt: skip
    times: dict[str, dict[str, list[float]]] = {}
    try:
        for r in range(args.rounds + 1):  # round 0 warms up and is discarded
            order = ["base", "this"] if r % 2 else ["this", "base"]
            for cmd in cmds:
                if cmd["what"] == "analyze":
                    label = f"analyze {cmd['mode']} {cmd['scenario']}"
                else:
                    label = cmd["what"] + (f" {cmd['solver']} N={cmd['N']}" if "N" in cmd else "")
                got = {tree: _ask(procs[tree], cmd) for tree in order}
                if not _same(got["base"]["check"], got["this"]["check"]):
                    raise SystemExit(f"{label}: the trees disagree on the result")
                if r:
                    for tree in order:
                        times.setdefault(label, {}).setdefault(tree, []).append(
                            got[tree]["seconds"]
                        )
    finally:
        for p in procs.values():
            p.stdin.close()
            p.wait(timeout=30)
    load = " ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"this tree ({SRC}) against --base {args.base}, {args.rounds} rounds, interleaved")
    print(f"  load average at the end: {load}")
    print(f"  {'':32s} {'base':>10s} {'this':>10s}  ratio this/base: median [min, max]")
    doc = {}
    for label, t in times.items():
        ratios = [a / b for a, b in zip(t["this"], t["base"], strict=True)]
        unit = 1e6 if not label.startswith(("sweep", "analyze")) else 1e3
        u = "us" if unit == 1e6 else "ms"
        mb, mt = statistics.median(t["base"]) * unit, statistics.median(t["this"]) * unit
        rm = statistics.median(ratios)
        print(
            f"  {label:32s} {mb:8.2f}{u} {mt:8.2f}{u}  {rm:.3f} [{min(ratios):.3f},"
            f" {max(ratios):.3f}]"
        )
        doc[label] = {"base_s": t["base"], "this_s": t["this"], "ratio_median": rm}
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
