"""Throughput of the workloads that are many solves: a sweep's closed loops and a certificate.

Reproduce (from the repository root)::

    python bench/bench_throughput.py                  # 5 repeats (about a minute on 2 cores)
    python bench/bench_throughput.py --repeats 3 --turns 20 --json out.json

Two measurements (issue 12), each against its floor, the bare solver call:

* ``sweep``: the closed loops of ``examples/sweep_paper.toml`` (468 loops, about 119 000 QP
  solves) run serially by ``run_sweep(plan, workers=1)`` into a fresh in-memory store; QP
  solves per second, end to end (store and bookkeeping included) and inside the tasks.  Its
  floor replays the same states with bare DAQP calls (one ``daqp.Model`` per (N, M) setting,
  set up once and reset to a cold start for each loop, as the sweep's worker does; data
  vectors precomputed), solves per second.  Target: the sweep within 1.5x of the floor.
* ``analyze``: ``chmpc.certificates.analyze`` on ``paper-certificate`` (N = 20, M = 10, its
  closed loop from the scenario's start): wall time, QP solves per closed-loop step and time
  per solve.  Its floor replays the very solves ``analyze`` made (each tail problem's data
  vectors, recorded in order from its batches, its group of passes
  (:class:`~chmpc.linear.lean_group.LeanGroup`) and its single solves) on bare ``daqp.Model``
  objects.  Three cases: a fresh controller
  of a problem not analysed before in the process (the kept sets cleared: every tail QP is
  built), a fresh controller of a problem analysed before (its tails from the kept set,
  :mod:`chmpc.certificates.kept`) and the same controller analysed again.  Target: time per
  solve within 2x of the bare call (issue 22, item 2).

Repeats alternate the measurement and its floor; reported are medians over repeats (ratios
formed within each repeat), with the load average before and after.  The analyze cases run
``--turns`` times per repeat (default 8, alternating with the floor; every turn's ratio
counts), and like the floor's replay each ``analyze`` call is timed with the garbage
collector off (its pauses land on whichever call allocates when a threshold is crossed).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import chmpc
from chmpc.certificates.analysis import analyze
from chmpc.certificates.kept import clear_tail_cache
from chmpc.linear.backends.base import _BIG
from chmpc.linear.backends.daqp import DAQPBackend
from chmpc.linear.kernel import SolveKernel

try:  # the proof set's passes as one group (not in older trees, see ab_trees.py)
    from chmpc.linear.lean_group import LeanGroup
except ImportError:
    LeanGroup = None
from chmpc.scenarios.loader import load_scenario
from chmpc.simulation.closed_loop import simulate
from chmpc.studies.plan import plan_sweep
from chmpc.studies.run import run_sweep
from chmpc.studies.spec import load_sweep_spec
from chmpc.studies.worker import _problem

ROOT = Path(__file__).resolve().parent.parent
SWEEP_TARGET = 1.5
ANALYZE_TARGET = 2.0  # issue 22, item 2 (it was 1.5 before the issue)


def _bare_model(backend: DAQPBackend):
    """A bare daqp.Model on the backend's condensed QP, with chmpc's settings."""
    import daqp

    qp = backend.qp
    m = backend._m
    bl = np.concatenate(
        [np.zeros(0) if qp.lb is None else np.maximum(qp.lb, -_BIG), np.full(qp.n_rows, -_BIG)]
    )
    model = daqp.Model()
    model.setup(
        np.ascontiguousarray(qp.H),
        np.zeros(qp.n_var),
        np.ascontiguousarray(qp.G),
        backend.data_map[:m, 0].copy(),
        bl,
    )
    settings = model.settings
    settings.update(backend.options)
    model.settings = settings
    return model, m, np.zeros(m, dtype=np.int32)


def _no_gc(fn):
    """``fn`` run with the garbage collector off, as :func:`_replay` runs the floor."""

    def run():
        gc.disable()
        try:
            return fn()
        finally:
            gc.enable()

    return run


def _replay(runs) -> float:
    """Seconds of bare update + solve calls over ``runs``: (model, sense0 or None, fs, bus)."""
    gc.disable()
    try:
        t0 = time.perf_counter()
        for model, sense0, fs, bus in runs:
            if sense0 is not None:
                model.update(sense=sense0.copy())  # a cold start, as the sweep's worker
            for f, bu in zip(fs, bus, strict=True):
                model.update(f=f, bupper=bu)
                model.solve()
        return time.perf_counter() - t0
    finally:
        gc.enable()


def _data(backend, X: np.ndarray) -> tuple[list, list]:
    """The solver's (f, bupper) for each row of X, precomputed."""
    P = np.hstack([np.ones((len(X), 1)), X])
    D = P @ backend.data_map.T
    m = backend._m
    return [np.ascontiguousarray(d[m:]) for d in D], [np.ascontiguousarray(d[:m]) for d in D]


# --------------------------------------------------------------------------- sweep
def sweep_case():
    spec = load_sweep_spec(ROOT / "examples" / "sweep_paper.toml")
    plan = plan_sweep(spec)
    sc = spec.scenario.scenario
    # the states of every loop (untimed), and one backend per (N, M, gamma) setting
    loops, backends = [], {}
    for point in plan.points:
        params = point.params
        setting = (params["N"], params["M"], params["gamma"])
        if setting not in backends:
            prob = _problem(sc, *setting)
            backends[setting] = chmpc.ConstraintHorizonMPC.from_problem(prob, "daqp")._backend
        ctrl = chmpc.ConstraintHorizonMPC.from_problem(backends[setting].problem, "daqp")
        res = simulate(ctrl, np.array(params["x0"]), params["max_steps"], params["tol"], "stop")
        n_solved = res.T + (1 if res.failure is not None else 0)
        loops.append((setting, res.states[:n_solved]))
    data = [(s, *_data(backends[s], X)) for s, X in loops]
    models = {s: _bare_model(b) for s, b in backends.items()}
    solves = sum(len(f) for _, f, _ in data)

    def run_chmpc():
        t0 = time.perf_counter()
        rep = run_sweep(plan, None, workers=1, progress=False)
        return time.perf_counter() - t0, rep.compute_seconds, rep.solves

    def run_bare():
        runs = []
        for s, fs, bus in data:
            model, m, sense0 = models[s]
            runs.append((model, sense0 if m else None, fs, bus))
        return _replay(runs)

    return plan, solves, run_chmpc, run_bare


# --------------------------------------------------------------------------- analyze
def analyze_case():
    sc = load_scenario("paper-certificate")
    ctrl = sc.controller(20, 10, "daqp")
    cl = simulate(ctrl, sc.x0, sc.max_steps, sc.tol)
    # record the data vectors of every solve analyze makes, per tail problem, in order
    seq: dict[int, list] = {}
    backends: dict[int, DAQPBackend] = {}
    # the batches: lean_many (solve_many's path without rates too), or solve_many where a tree
    # has no lean_many
    name = "lean_many" if hasattr(SolveKernel, "lean_many") else "solve_many"
    orig_many, orig_at = getattr(SolveKernel, name), SolveKernel._make_solve_at

    def many(self, X, *a, **kw):  # paper-certificate: plain states, no u(-1)
        backends[id(self)] = self.backend
        seq.setdefault(id(self), []).extend(np.hstack([np.ones((len(X), 1)), X]))
        return orig_many(self, X, *a, **kw)

    def make_at(self):
        inner = orig_at(self)

        def at(state):
            backends[id(self)] = self.backend
            seq.setdefault(id(self), []).append(np.concatenate([[1.0], state]))
            return inner(state)

        return at

    # the proof set's passes as one group (a tree with LeanGroup): each kernel's rows P[j]
    group_run = getattr(LeanGroup, "run", None) if LeanGroup is not None else None

    def run_group(self, P, *a, **kw):
        for kern, rows in zip(self.kernels, P, strict=True):
            backends[id(kern)] = kern.backend
            seq.setdefault(id(kern), []).extend(rows)
        return group_run(self, P, *a, **kw)

    setattr(SolveKernel, name, many)
    SolveKernel._make_solve_at = make_at
    if group_run is not None:
        LeanGroup.run = run_group
    try:
        cert = analyze(sc.controller(20, 10, "daqp"), cl)
    finally:
        setattr(SolveKernel, name, orig_many)
        SolveKernel._make_solve_at = orig_at
        if group_run is not None:
            LeanGroup.run = group_run
    replay = []
    for kid, rows in seq.items():
        be = backends[kid]
        D = np.array(rows) @ be.data_map.T
        m = be._m
        fs = [np.ascontiguousarray(d[m:]) for d in D]
        bus = [np.ascontiguousarray(d[:m]) for d in D]
        replay.append((be, fs, bus))
    made = sum(len(f) for _, f, _ in replay)

    def run_chmpc():  # a fresh controller of a problem not analysed before: every tail built
        clear_tail_cache()
        c = sc.controller(20, 10, "daqp")
        t0 = time.perf_counter()
        out = analyze(c, cl)
        return time.perf_counter() - t0, out.solves

    def run_cached():  # a fresh controller of a problem analysed before: the kept set's tails
        c = sc.controller(20, 10, "daqp")
        t0 = time.perf_counter()
        out = analyze(c, cl)
        return time.perf_counter() - t0, out.solves

    kept = sc.controller(20, 10, "daqp")
    analyze(kept, cl)  # its tail controllers are built now and kept (what a sweep task does)

    def run_kept():
        t0 = time.perf_counter()
        out = analyze(kept, cl)
        return time.perf_counter() - t0, out.solves

    def run_bare():
        return _replay([(_bare_model(be)[0], None, fs, bus) for be, fs, bus in replay])

    return cl, cert, made, _no_gc(run_chmpc), run_bare, _no_gc(run_kept), _no_gc(run_cached)


# --------------------------------------------------------------------------- main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5, help="repeats (default 5)")
    ap.add_argument("--json", metavar="FILE", help="write every number to FILE")
    ap.add_argument("--turns", type=int, default=8, help="analyze turns per repeat (default 8)")
    args = ap.parse_args(argv)
    load0 = os.getloadavg()
    print(
        f"chmpc throughput benchmark; python bench/bench_throughput.py --repeats {args.repeats}"
        f" --turns {args.turns}\n"
        f"  chmpc {chmpc.__version__}, {os.cpu_count()} cores, load average "
        + " ".join(f"{v:.2f}" for v in load0)
    )
    plan, bare_solves, sweep_chmpc, sweep_bare = sweep_case()
    cl, cert, made, an_chmpc, an_bare, an_kept, an_cached = analyze_case()
    sweep_runs, an_runs = [], []
    for r in range(args.repeats + 1):  # the first round warms up and is discarded
        pair = [("chmpc", sweep_chmpc), ("bare", sweep_bare)]
        out = {}
        for name, fn in pair if r % 2 else pair[::-1]:
            out[name] = fn()
        apair = [("chmpc", an_chmpc), ("bare", an_bare), ("kept", an_kept), ("cached", an_cached)]
        turns = []
        for t in range(args.turns):
            aout = {}
            for name, fn in apair if (r + t) % 2 else apair[::-1]:
                aout[name] = fn()
            turns.append(aout)
        if r:
            sweep_runs.append(out)
            an_runs.extend(turns)

    med = statistics.median
    wall = med(o["chmpc"][0] for o in sweep_runs)
    compute = med(o["chmpc"][1] for o in sweep_runs)
    solves = sweep_runs[0]["chmpc"][2]
    bare = med(o["bare"] for o in sweep_runs)
    ratio = med(o["chmpc"][0] / solves / (o["bare"] / bare_solves) for o in sweep_runs)
    ratio_c = med(o["chmpc"][1] / solves / (o["bare"] / bare_solves) for o in sweep_runs)
    sweep = {
        "loops": len(plan.points),
        "solves": solves,
        "bare_solves": bare_solves,
        "wall_s": wall,
        "compute_s": compute,
        "solves_per_s": solves / wall,
        "solves_per_s_in_tasks": solves / compute,
        "bare_s": bare,
        "bare_solves_per_s": bare_solves / bare,
        "ratio": ratio,
        "ratio_in_tasks": ratio_c,
        "met": ratio <= SWEEP_TARGET,
    }
    a_wall = med(o["chmpc"][0] for o in an_runs)
    a_bare = med(o["bare"] for o in an_runs)
    a_ratio = med((o["chmpc"][0] / cert.solves) / (o["bare"] / made) for o in an_runs)
    k_wall = med(o["kept"][0] for o in an_runs)
    k_ratio = med((o["kept"][0] / cert.solves) / (o["bare"] / made) for o in an_runs)
    c_wall = med(o["cached"][0] for o in an_runs)
    c_ratio = med((o["cached"][0] / cert.solves) / (o["bare"] / made) for o in an_runs)
    an = {
        "T": cl.T,
        "solves": cert.solves,
        "solves_made": made,
        "solves_per_step": cert.solves / cl.T,
        "wall_s": a_wall,
        "us_per_solve": 1e6 * a_wall / cert.solves,
        "bare_s": a_bare,
        "bare_us_per_solve": 1e6 * a_bare / made,
        "ratio": a_ratio,
        "met": a_ratio <= ANALYZE_TARGET,
        "kept_wall_s": k_wall,
        "kept_us_per_solve": 1e6 * k_wall / cert.solves,
        "kept_ratio": k_ratio,
        "kept_met": k_ratio <= ANALYZE_TARGET,
        "cached_wall_s": c_wall,
        "cached_us_per_solve": 1e6 * c_wall / cert.solves,
        "cached_ratio": c_ratio,
        "cached_met": c_ratio <= ANALYZE_TARGET,
    }
    load1 = os.getloadavg()
    print(
        f"\nsweep examples/sweep_paper.toml, serial: {sweep['loops']} closed loops,"
        f" {solves} QP solves\n"
        f"  run_sweep(workers=1): {wall:.2f} s end to end ({sweep['solves_per_s']:.0f} solves/s),"
        f" {compute:.2f} s in the tasks ({sweep['solves_per_s_in_tasks']:.0f} solves/s)\n"
        f"  bare DAQP loop over the same states: {bare:.2f} s"
        f" ({sweep['bare_solves_per_s']:.0f} solves/s)\n"
        f"  ratio (time per solve, sweep / bare): {ratio:.2f}x end to end, {ratio_c:.2f}x in the"
        f" tasks; target <= {SWEEP_TARGET}x: {'MET' if sweep['met'] else 'MISSED'}"
    )
    print(
        f"\nanalyze on paper-certificate (N = 20, M = 10), closed loop of T = {cl.T} steps:\n"
        f"  {cert.solves} QP solves ({an['solves_per_step']:.1f} per closed-loop step;"
        f" {made} made, read-ahead included)\n"
        f"  bare DAQP replay of the same solves: {1e3 * a_bare:.1f} ms,"
        f" {an['bare_us_per_solve']:.2f} us per solve\n"
        f"  fresh controller, first analysis of this problem in the process (kept sets"
        f" cleared, every tail built): {1e3 * a_wall:.1f} ms, {an['us_per_solve']:.2f} us per"
        f" solve, {a_ratio:.2f}x; target <= {ANALYZE_TARGET}x: {'MET' if an['met'] else 'MISSED'}\n"
        f"  fresh controller of a problem analysed before (the kept set's tails, reset):"
        f" {1e3 * c_wall:.1f} ms, {an['cached_us_per_solve']:.2f} us per solve, {c_ratio:.2f}x;"
        f" target <= {ANALYZE_TARGET}x: {'MET' if an['cached_met'] else 'MISSED'}\n"
        f"  the same controller analysed before (as in a sweep task):"
        f" {1e3 * k_wall:.1f} ms, {an['kept_us_per_solve']:.2f} us per solve, {k_ratio:.2f}x;"
        f" target <= {ANALYZE_TARGET}x: {'MET' if an['kept_met'] else 'MISSED'}"
    )
    print(
        "\nload average before "
        + " ".join(f"{v:.2f}" for v in load0)
        + ", after "
        + " ".join(f"{v:.2f}" for v in load1)
    )
    if args.json:
        doc = {
            "sweep": sweep,
            "analyze": an,
            "load_before": load0,
            "load_after": load1,
            "repeats": args.repeats,
            "turns": args.turns,
        }
        Path(args.json).write_text(json.dumps(doc, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
