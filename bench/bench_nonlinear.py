"""Time per closed-loop step of chmpc's NMPC (CasADi + IPOPT) against do-mpc, in one run.

Reproduce (from the repository root; needs ``pip install casadi do-mpc``)::

    python bench/bench_nonlinear.py                   # both problems, N = 20, 5 repeats
    python bench/bench_nonlinear.py --quick           # 2 repeats, 25 steps
    python bench/bench_nonlinear.py --problem unicycle --N 10 20 40 --json out.json

The problem (the same NLP in both libraries)
--------------------------------------------
do-mpc has no constraint horizon, and its nonlinear constraints (``set_nl_cons``) act on the
states ``x(0) .. x(N-1)`` of every stage; ``x(0)`` is the measured state, so for a safe start
that constraint is a constant.  chmpc expresses the same set with the distance constraint
(a CBF with ``gamma = 1``, i.e. ``h(x(i)) >= 0``) and constraint horizon ``M = N - 1``, which
constrains ``x(1) .. x(N-1)``.  Problems:

* ``unicycle``: ``examples/unicycle.py`` (RK4, 4 substeps, two circular obstacles, input box),
  with ``gamma = 1`` and ``M = N - 1``;
* ``double_integrator``: ``examples/double_integrator_obstacles.py`` (linear dynamics, the
  velocity polytope as four linear constraints, two circular obstacles, input box), likewise.

Both get the same dynamics function (chmpc's CasADi function, called on do-mpc's SX
symbols), the same stage cost ``x'Qx + u'Ru`` with no terminal cost, the same horizon, the same
IPOPT options (``IPOPT_OPTIONS`` below: chmpc's defaults, MUMPS) and the same start.  The
closed loop applies each method's first input to the same discrete dynamics for a fixed number
of steps (no early stop), and the inputs of the methods are compared (``max|du|``).

What is timed
-------------
* ``chmpc``: ``NonlinearMPC.solve(x)`` (default warm start: the previous solution shifted by
  one step, multipliers shifted too), wall time with ``time.perf_counter``;
* ``chmpc (unshifted)``: the same with ``warm_start="previous"``: the unshifted previous
  solution, do-mpc's warm start;
* ``do-mpc``: ``MPC.make_step(x)`` (do-mpc's default settings: the previous solution and
  multipliers as the initial guess, its data logging on).

Every repeat builds fresh controllers and runs the whole closed loop with each method in
turn (rotating order, one discarded warm-up repeat, garbage collector off while timing).
Reported: the median over repeats of the per-repeat median time per step, and the ratio
chmpc / do-mpc formed within each repeat (median over repeats).  Where the time goes is read
off CasADi's solver statistics (``record_time``): ``t_wall_total`` (time inside IPOPT),
of which ``t_wall_nlp_*`` (CasADi's function and derivative evaluations), ``iter_count``; the
rest of a step is Python overhead (the chmpc / do-mpc code around the solver call).  The NLP
build (expressions, derivatives, ``nlpsol``) is timed once per controller.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples"))

import casadi as ca  # noqa: E402

from chmpc.nonlinear import (  # noqa: E402
    IPOPT_DEFAULTS,
    NonlinearCBF,
    NonlinearConstraints,
    NonlinearMPC,
    NonlinearProblem,
)

with warnings.catch_warnings():  # do-mpc warns about optional features it cannot import
    warnings.simplefilter("ignore")
    import do_mpc

IPOPT_OPTIONS = {k: v for k, v in IPOPT_DEFAULTS.items() if k not in ("print_level", "sb")}
"""IPOPT options given to both libraries (besides print_level 0 and sb yes)."""
AGREE_TOL = 1e-4


@dataclass
class Case:
    """One benchmark problem: the chmpc problem and what do-mpc needs to state the same NLP."""

    name: str
    problem: NonlinearProblem
    x0: np.ndarray
    dt: float
    obstacles: tuple
    polytope: tuple | None = None  # (H, h) imposed on x(1) .. x(N-1)
    info: dict = field(default_factory=dict)


def make_case(name: str, N: int) -> Case:
    """The problem of the example ``name`` with gamma = 1 and M = N - 1 (see module docstring)."""
    if name == "unicycle":
        import unicycle as ex
    elif name == "double_integrator":
        import double_integrator_obstacles as ex
    else:  # pragma: no cover - argparse restricts the choices
        raise SystemExit(f"unknown problem {name}")
    sc = ex.scenario()
    base = sc.problem
    n = base.n_x
    bars = [
        NonlinearCBF.circle(c, r, 1.0, n_x=n, name=f"obstacle{i + 1}")
        for i, (c, r) in enumerate(ex.OBSTACLES)
    ]
    c = base.constraints
    polys = tuple(c.state_polytopes)
    cons = NonlinearConstraints(c.inputs, c.input_polytopes, polys, bars)
    prob = NonlinearProblem(base.system, base.cost, cons, N, N - 1)
    poly = (polys[0].H, polys[0].h) if polys else None
    return Case(name, prob, np.array(sc.x0, float), base.system.dt, ex.OBSTACLES, poly)


# --------------------------------------------------------------------------- controllers
def ipopt_opts_casadi() -> dict:
    """The IPOPT options in CasADi's ``nlpsol_opts`` form (as do-mpc takes them)."""
    out = {f"ipopt.{k}": v for k, v in IPOPT_OPTIONS.items()}
    out.update({"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": 0, "record_time": True})
    return out


class ChmpcMethod:
    """chmpc's NonlinearMPC with its default warm start, or with do-mpc's (``dompc_like``)."""

    def __init__(self, case: Case, dompc_like: bool = False):
        self.case = case
        self.extra = {"warm_start": "previous", "warm_start_duals": False} if dompc_like else {}
        self.label = "chmpc (do-mpc's ws)" if dompc_like else "chmpc"

    def build(self):
        t0 = time.perf_counter()
        ctrl = NonlinearMPC.from_problem(
            self.case.problem, solver_options={**IPOPT_OPTIONS, **self.extra}
        )
        return ctrl, time.perf_counter() - t0, ctrl.nlp_info.build_time

    @staticmethod
    def step(ctrl, x):
        t0 = time.perf_counter()
        sol = ctrl.solve(x)
        dt = time.perf_counter() - t0
        if not sol.ok:
            raise RuntimeError(f"chmpc solve failed: {sol.raw_status}")
        return dt, sol.u, ctrl.last_stats, sol.info["t_call"]


class _TimedSolver:
    """Wraps do-mpc's ``nlpsol`` object to time the call itself (do-mpc calls ``S(**kw)``)."""

    def __init__(self, S):
        self.S, self.t_call = S, 0.0

    def __call__(self, **kw):
        t0 = time.perf_counter()
        out = self.S(**kw)
        self.t_call = time.perf_counter() - t0
        return out

    def stats(self):
        return self.S.stats()


class DoMPCMethod:
    """do-mpc's MPC on the same NLP (``dual_ws``: also IPOPT's ``warm_start_init_point``)."""

    def __init__(self, case: Case, dual_ws: bool = False):
        self.case, self.dual_ws = case, dual_ws
        self.label = "do-mpc (+dual ws)" if dual_ws else "do-mpc"

    def build(self):
        case = self.case
        prob = case.problem
        n, m, N = prob.n_x, prob.n_u, prob.N
        t0 = time.perf_counter()
        model = do_mpc.model.Model("discrete", "SX")
        x = model.set_variable("_x", "x", shape=(n, 1))
        u = model.set_variable("_u", "u", shape=(m, 1))
        model.set_rhs("x", prob.system.f(x, u))
        model.setup()
        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = N
        mpc.settings.t_step = case.dt
        mpc.settings.n_robust = 0
        mpc.settings.store_full_solution = False
        mpc.settings.nlpsol_opts = ipopt_opts_casadi()
        if self.dual_ws:
            mpc.settings.nlpsol_opts["ipopt.warm_start_init_point"] = "yes"
        Q, R = ca.DM(prob.cost.Q), ca.DM(prob.cost.R)
        lterm = ca.mtimes([x.T, Q, x]) + ca.mtimes([u.T, R, u])
        mpc.set_objective(lterm=lterm, mterm=ca.DM(0.0) * x[0])
        mpc.set_rterm(u=np.zeros(m))
        box = prob.constraints.inputs
        mpc.bounds["lower", "_u", "u"] = box.lower
        mpc.bounds["upper", "_u", "u"] = box.upper
        for i, (c, r) in enumerate(case.obstacles):
            h = (x[0] - c[0]) ** 2 + (x[1] - c[1]) ** 2 - r**2
            mpc.set_nl_cons(f"obstacle{i + 1}", -h, ub=0.0)
        if case.polytope is not None:
            H, hv = case.polytope
            for j in range(H.shape[0]):
                mpc.set_nl_cons(f"poly{j}", ca.mtimes(ca.DM(H[j : j + 1]), x), ub=float(hv[j]))
        with warnings.catch_warnings():  # do-mpc calls numpy on CasADi values (a FutureWarning)
            warnings.simplefilter("ignore", FutureWarning)
            mpc.setup()
        t_build = time.perf_counter() - t0
        mpc.S = _TimedSolver(mpc.S)
        mpc.x0 = case.x0.reshape(-1, 1)
        mpc.set_initial_guess()
        return mpc, t_build, float("nan")

    @staticmethod
    def step(mpc, x):
        t0 = time.perf_counter()
        u = mpc.make_step(x.reshape(-1, 1))
        dt = time.perf_counter() - t0
        st = mpc.solver_stats
        if not st.get("success", False):
            raise RuntimeError(f"do-mpc solve failed: {st.get('return_status')}")
        return dt, np.asarray(u, float).reshape(-1), st, mpc.S.t_call


def closed_loop(method, steps: int) -> dict:
    """Build a fresh controller and run ``steps`` closed-loop steps; per-step records."""
    case = method.case
    obj, t_build, t_nlp_build = method.build()
    x = case.x0.copy()
    f = case.problem.system.step
    rec = {k: np.empty(steps) for k in ("time", "call", "ipopt", "eval", "iters")}
    U = np.empty((steps, case.problem.n_u))
    X = np.empty((steps + 1, case.problem.n_x))
    X[0] = x
    gc.collect()
    gc.disable()
    try:
        for k in range(steps):
            dt, u, st, t_call = method.step(obj, x)
            rec["time"][k] = dt
            rec["call"][k] = t_call
            rec["ipopt"][k] = st.get("t_wall_total", np.nan)
            rec["eval"][k] = sum(
                v for kk, v in st.items() if kk.startswith("t_wall_nlp_") and v == v
            )
            rec["iters"][k] = st.get("iter_count", 0)
            U[k] = u
            x = f(x, u)
            X[k + 1] = x
    finally:
        gc.enable()
    rec.update(U=U, X=X, build=t_build, nlp_build=t_nlp_build)
    return rec


# --------------------------------------------------------------------------- main
def env_info() -> dict:
    from importlib import metadata

    info = {
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
    }
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    info["cpu"] = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    for pkg in ("casadi", "do-mpc", "numpy", "chmpc"):
        try:
            info[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            info[pkg] = None
    return info


def summarize(recs: list[dict], steps: int, case: Case) -> dict:
    """Statistics of one method over the repeats (times in ms)."""
    med = [np.median(x["time"]) for x in recs]
    its = np.concatenate([x["iters"] for x in recs])
    mean = {
        k: float(np.mean([np.mean(x[k]) for x in recs]) * 1e3)
        for k in ("time", "call", "ipopt", "eval")
    }
    X, U = recs[0]["X"], recs[0]["U"]
    return {
        "step_median_ms": float(np.median(med) * 1e3),
        "step_best_median_ms": float(np.min(med) * 1e3),
        "step_p90_ms": float(np.median([np.percentile(x["time"], 90) for x in recs]) * 1e3),
        "step_mean_ms": mean["time"],
        "mean_ipopt_ms": mean["ipopt"],
        "mean_eval_ms": mean["eval"],
        "mean_casadi_call_outside_ipopt_ms": mean["call"] - mean["ipopt"],
        "mean_python_ms": mean["time"] - mean["call"],
        "iterations_median": float(np.median(its)),
        "iterations_mean": float(np.mean(its)),
        "ms_per_iteration": float(
            np.median([np.sum(x["ipopt"]) / max(np.sum(x["iters"]), 1) for x in recs]) * 1e3
        ),
        "first_step_ms": float(np.median([x["time"][0] for x in recs]) * 1e3),
        "build_ms": float(np.median([x["build"] for x in recs]) * 1e3),
        "nlp_build_ms": float(np.median([x["nlp_build"] for x in recs]) * 1e3),
        "J": float(sum(case.problem.cost.stage(X[k], U[k]) for k in range(steps))),
    }


def bench_case(case: Case, steps: int, repeats: int, out) -> dict:
    methods = [
        ChmpcMethod(case),
        ChmpcMethod(case, dompc_like=True),
        DoMPCMethod(case),
        DoMPCMethod(case, dual_ws=True),
    ]
    runs: dict[str, list[dict]] = {m.label: [] for m in methods}
    for r in range(1 + repeats):  # the first repeat is a warm-up
        j = r % len(methods)
        for meth in methods[j:] + methods[:j]:
            rec = closed_loop(meth, steps)
            if r > 0:
                runs[meth.label].append(rec)
    res: dict = {"problem": case.name, "N": case.problem.N, "M": case.problem.M, "steps": steps}
    rows = {label: summarize(recs, steps, case) for label, recs in runs.items()}
    ref = runs["do-mpc"][0]["U"]
    for label, recs in runs.items():
        rows[label]["max_du_vs_do_mpc"] = float(np.abs(recs[0]["U"] - ref).max())

    def ratio(a: str, b: str) -> float:
        return float(
            np.median(
                [
                    np.median(x["time"]) / np.median(y["time"])
                    for x, y in zip(runs[a], runs[b], strict=True)
                ]
            )
        )

    ratios = {
        "chmpc / do-mpc (each library's default warm start)": ratio("chmpc", "do-mpc"),
        "chmpc with do-mpc's warm start / do-mpc (the same algorithm)": ratio(
            "chmpc (do-mpc's ws)", "do-mpc"
        ),
        "chmpc / do-mpc (+dual ws)": ratio("chmpc", "do-mpc (+dual ws)"),
    }
    res["methods"], res["ratios"] = rows, ratios
    out(
        f"\n== {case.name}: N = {case.problem.N}, constraints on x(1..N-1), {steps} closed-loop"
        f" steps, {repeats} repeats"
    )
    out(
        "time per step: median over repeats of the per-repeat median; breakdown: means per step"
        " (they add up to the mean step)"
    )
    out(
        f"{'method':20s} {'median':>8s} {'p90':>8s} {'mean':>8s} = {'IPOPT':>7s} {'(evals)':>8s}"
        f" + {'call':>6s} + {'python':>6s}  {'iters':>5s} {'ms/it':>6s} {'1st':>7s}"
        f" {'build':>7s} {'max|du|':>8s}"
    )
    for label, row in rows.items():
        out(
            f"{label:20s} {row['step_median_ms']:6.2f}ms {row['step_p90_ms']:6.2f}ms"
            f" {row['step_mean_ms']:6.2f}ms = {row['mean_ipopt_ms']:5.2f}ms"
            f" ({row['mean_eval_ms']:5.2f}ms) + {row['mean_casadi_call_outside_ipopt_ms']:4.2f}ms"
            f" + {row['mean_python_ms']:4.2f}ms  {row['iterations_median']:5.1f}"
            f" {row['ms_per_iteration']:6.3f} {row['first_step_ms']:5.1f}ms"
            f" {row['build_ms']:5.0f}ms {row['max_du_vs_do_mpc']:8.1e}"
        )
    for text, v in ratios.items():
        out(f"  {text}: {v:.3f}")
    main = ratios["chmpc / do-mpc (each library's default warm start)"]
    out(f"  target chmpc / do-mpc <= 1: {'met' if main <= 1.0 else 'NOT met'} ({main:.3f})")
    agree = max(rows[k]["max_du_vs_do_mpc"] for k in ("chmpc", "chmpc (do-mpc's ws)"))
    res["agree"] = bool(agree <= AGREE_TOL)
    out(
        f"  chmpc applies do-mpc's inputs to {agree:.1e} (tolerance {AGREE_TOL:g}):"
        f" {'yes' if res['agree'] else 'NO'}"
    )
    other = rows["do-mpc (+dual ws)"]["max_du_vs_do_mpc"]
    if other > AGREE_TOL:
        out(
            f"  note: do-mpc (+dual ws) reached a different local solution (max|du| = {other:.2g}"
            " against do-mpc), so its time is not for the same closed loop"
        )
    return res


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--problem", choices=["unicycle", "double_integrator", "all"], default="all")
    p.add_argument("--N", type=int, nargs="+", default=[20])
    p.add_argument("--steps", type=int, default=40, help="closed-loop steps per run")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--quick", action="store_true", help="2 repeats of 25 steps")
    p.add_argument("--json", metavar="FILE")
    args = p.parse_args(argv)
    if args.quick:
        args.repeats, args.steps = 2, 25
    lines: list[str] = []

    def out(s: str) -> None:
        print(s, flush=True)
        lines.append(s)

    env = env_info()
    out("environment: " + ", ".join(f"{k} {v}" for k, v in env.items()))
    out("IPOPT options (both): " + ", ".join(f"{k}={v}" for k, v in IPOPT_OPTIONS.items()))
    problems = ["unicycle", "double_integrator"] if args.problem == "all" else [args.problem]
    results = []
    t0 = time.perf_counter()
    for name in problems:
        for N in args.N:
            results.append(bench_case(make_case(name, N), args.steps, args.repeats, out))
    out(f"\ntotal {time.perf_counter() - t0:.1f} s")
    if args.json:
        Path(args.json).write_text(
            json.dumps({"env": env, "results": results, "text": lines}, indent=2) + "\n"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
