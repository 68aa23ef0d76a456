"""Where the time of one closed-loop step goes: the parts of the lean path, timed one by one.

Reproduce (from the repository root)::

    python bench/profile_step.py                 # N in {6, 20, 80}, daqp and qpmad
    python bench/profile_step.py --N 20 --solver daqp
    python bench/profile_step.py --cprofile      # also cProfile's summary of 20 loops

At a state a third of the way along the ``paper`` closed loop (M = 5), each part of a step of
:mod:`chmpc.linear.kernel` is timed on its own with ``timeit`` (best of 7 repeats):

* ``bare``: the solver call on precomputed vectors (the floor);
* ``bound call``: the backend's bound solve (``bind``), i.e. the solver call plus reading
  its result into chmpc's buffer;
* ``check``: the solution check (one product and two or three reductions);
* ``solve(k)``: the loop's solve step (bound call, check, records of time and iterations);
* ``advance(k)``: one product ``[x+; L v; data(x+)]``, the stage cost, one record row;
* ``step``: ``solve(k)`` + ``advance(k)`` + the loop's own bookkeeping;
* ``simulate / T``: a whole ``simulate`` call per applied step (set-up and the typed result
  included).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import sys
import time
import timeit

import numpy as np

from chmpc import ConstraintHorizonMPC, simulate
from chmpc.scenarios.loader import load_scenario


def _t(f, number: int = 20000) -> float:
    return min(timeit.repeat(f, number=number, repeat=7)) / number * 1e6


def profile(N: int, solver: str) -> dict:
    sc = load_scenario("paper")
    prob = sc.make_problem(N)
    ctrl = ConstraintHorizonMPC.from_problem(prob, solver)
    res = simulate(ctrl, sc.x0, 3000, sc.tol)
    xs = res.states[res.T // 3].copy()
    kernel = ctrl.closed_loop_stepper()
    steps = kernel.start(xs, 10, False)
    x = kernel.x
    run, check = kernel._run, kernel._check_loop
    be = ctrl._backend
    run()
    if solver == "daqp":
        mdl, m = be._model, be._m
        f, bu = kernel._data[m:].copy(), kernel._data[:m].copy()

        def bare():
            mdl.update(f=f, bupper=bu)
            mdl.solve()

    else:
        s, nv = be._solver, kernel.n_var
        z, h, aub = np.zeros(nv), kernel._data[:nv].copy(), kernel._data[nv:].copy()
        args = (z, be._H, h, be._lb, be._ub, be._G, be._Alb, aub if aub.size else None, be._params)

        def bare():
            s.solve(*args)

    solve, advance = steps.solve, steps.advance

    def restore():
        x[:] = xs

    def adv():
        advance(0)
        x[:] = xs

    def step():
        if solve(0) == 0:
            advance(0)
        x[:] = xs

    out = {
        "bare": _t(bare),
        "bound call": _t(run),
        "check": _t(check),
        "solve(k)": _t(lambda: solve(0)),
        "advance(k)": _t(adv) - _t(restore),
        "step": _t(step) - _t(restore),
    }
    t0 = time.perf_counter()
    for _ in range(20):
        simulate(ctrl, sc.x0, 3000, sc.tol)
    out["simulate / T"] = (time.perf_counter() - t0) / 20 / res.T * 1e6
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--N", type=int, nargs="+", default=[6, 20, 80])
    ap.add_argument("--solver", nargs="+", default=["daqp", "qpmad"])
    ap.add_argument("--cprofile", action="store_true", help="cProfile of 20 loops at each N")
    args = ap.parse_args(argv)
    print("python bench/profile_step.py: parts of one closed-loop step, us (best of 7)")
    for N in args.N:
        for solver in args.solver:
            p = profile(N, solver)
            line = ", ".join(f"{k} {v:.2f}" for k, v in p.items())
            print(f"  N = {N:3d} {solver:6s}: {line}; step/bare {p['step'] / p['bare']:.2f}x")
            if args.cprofile:
                sc = load_scenario("paper")
                ctrl = ConstraintHorizonMPC.from_problem(sc.make_problem(N), solver)
                pr = cProfile.Profile()
                pr.enable()
                for _ in range(20):
                    simulate(ctrl, sc.x0, 3000, sc.tol)
                pr.disable()
                buf = io.StringIO()
                pstats.Stats(pr, stream=buf).sort_stats("tottime").print_stats(8)
                print(buf.getvalue())
    return 0


if __name__ == "__main__":
    sys.exit(main())
