"""Solve-time benchmark of chmpc in a closed loop on the built-in ``paper`` scenario.

Reproduce (from the repository root)::

    python bench/bench_solve.py                 # N in {6, 20, 40, 80}, 5 repeats
    python bench/bench_solve.py --quick         # N in {6, 20}, 2 repeats
    python bench/bench_solve.py --json out.json # also write every number to a file

What is timed, per solve, on the same sequence of closed-loop states:

* ``ctrl daqp`` / ``ctrl qpmad``: the whole ``ConstraintHorizonMPC.solve(x)`` call plus reading
  ``sol.u`` (``time.perf_counter`` around it).  The ``solve_time`` field of the Solution
  (``backend.solve`` only) is reported next to it.
* ``sim daqp`` / ``sim qpmad`` (issue 12): one closed-loop step of ``chmpc.simulate`` -- the
  whole ``simulate(controller, x0, ...)`` call (solve, check, read u, advance, record, the
  typed result) divided by its T steps, on a fresh controller per repeat.  Its floor is
  ``bare loop daqp`` / ``bare loop qpmad``: a plain Python loop of the bare solver call over
  the same states (vectors precomputed), divided by T.
* ``bare daqp``: the floor.  A ``daqp.Model`` set up once on the same condensed QP; timed is
  only ``model.update(f=..., bupper=...)`` + ``model.solve()``, with the vectors computed before
  timing for every state.  ``bare qpmad``: ``pyqpmad.Solver.solve`` with the Hessian's inverted
  Cholesky factor computed before timing and the vectors precomputed.
* ``OSQP direct``: OSQP on ``chmpc.linear.sparse.SparseQP`` (eps_abs = eps_rel = 1e-6, polished, warm
  started); timed is ``SparseQP.bounds(x)`` + ``update(l, u)`` + ``solve()``.
* ``CVXPY+Clarabel`` / ``CVXPY+OSQP``: the sparse formulation (states as variables, a
  ``cp.Parameter`` for x0, DPP so it is compiled once); timed is ``prob.solve(...)`` only with
  ``warm_start=True``.  OSQP through CVXPY at eps 1e-6, polished.

Issue 11 (MPC features): ``ctrl daqp +feat`` / ``ctrl qpmad +feat`` / ``sim daqp +feat`` are the
same calls on the same problem with tracking and input rates on: the positions as outputs, a
set-point (0.3, 0.2) with output weight 10 I, the rate weight Rdu = R and a rate box
|du| <= 1.5, replayed along that problem's own closed loop (from the same x0, u(-1) = 0); at
N = 20 also ``ctrl daqp +rate w.`` (tracking and the rate weight, no rate box).  The ratio
``ctrl_daqp+feat/ctrl_daqp`` is the target of issue 11 (<= 1.5x at N = 20); the rate box
adds 4N general rows to the QP.

The states are those of one ``chmpc.simulate`` run with the default backend (x0 and M from the
scenario file, M = min(5, N)).  Each repeat replays the whole trajectory in order, on freshly
set-up chmpc controllers / DAQP / qpmad / OSQP objects (so the warm start evolves as in the
closed loop and the first solve is cold; the qpmad controller factors its Hessian in that first
solve, as it would in use, while the bare qpmad call gets the factor ready-made); the CVXPY
problems are compiled once, before timing.
The methods take turns within each repeat (rotating order) so that load from other processes
hits them alike; one warm-up repeat is run first and discarded.  Per repeat the median and
p90 over the states are taken; the reported value is the median over the repeats ("best":
the smallest per-repeat median).  A ratio is formed within each repeat and its median over the
repeats is reported, so that a slow spell of the machine (other processes) cancels out.  Every method's first input is compared with
the controller's (``max|du0|``).  The garbage collector is disabled while timing (as
``timeit`` does).  CVXPY is timed on every state by default (about 1-3 ms a solve here);
``--cvxpy-states K`` limits it to the first K states, and the output then says so and forms
its ratio against the controller on the same K states.

Memory: ``tracemalloc`` peak while ``ConstraintHorizonMPC`` is built for N = 80 (target
< 50 MB).  tracemalloc sees numpy and Python allocations, not the solvers' own C workspaces;
the RSS change is printed next to it for those.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import sys
import time
import tracemalloc
import warnings

import numpy as np

import chmpc
from chmpc import ConstraintHorizonMPC, MPCProblem
from chmpc.linear.backends.daqp import DAQPBackend
from chmpc.linear.backends.qpmad import QPMADBackend
from chmpc.linear.condensed import CondensedQP
from chmpc.linear.sparse import SparseQP
from chmpc.scenarios.loader import load_scenario

US = 1e6
TARGET_N = 20
TARGETS = {  # name: (ratio key, comparison, threshold), checked at N = TARGET_N
    "controller/bare daqp <= 2x": ("ctrl_daqp/bare_daqp", "<=", 2.0),
    "CVXPY+Clarabel/controller >= 100x": ("cvxpy_clarabel/ctrl_daqp", ">=", 100.0),
    "OSQP direct/controller >= 10x": ("osqp_direct/ctrl_daqp", ">=", 10.0),
}
# issue 11: the controller with tracking and input rates on within 1.5x of it without, at N = 20
FEATURE_TARGETS = {
    "ctrl daqp tracking+rates/ctrl daqp <= 1.5x": ("ctrl_daqp+feat/ctrl_daqp", 1.5),
    "ctrl qpmad tracking+rates/ctrl qpmad <= 1.5x": ("ctrl_qpmad+feat/ctrl_qpmad", 1.5),
}
# issue 12: one closed-loop step of simulate within 1.3x of the bare solver call, at every N
LOOP_TARGETS = {
    "simulate step/bare daqp <= 1.3x": ("sim_daqp/bare_loop_daqp", 1.3),
    "simulate step/bare qpmad <= 1.3x": ("sim_qpmad/bare_loop_qpmad", 1.3),
}
MEM_LIMIT_MB = 50.0
AGREE_TOL = 1e-5


# --------------------------------------------------------------------------- environment
def env_info() -> dict:
    info = {
        "load_average": [round(v, 2) for v in os.getloadavg()],
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "numpy": np.__version__,
        "chmpc": chmpc.__version__,
    }
    if hasattr(os, "sched_getaffinity"):
        info["cpus_usable"] = len(os.sched_getaffinity(0))
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    info["cpu"] = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    for var in ("OPENBLAS_CORETYPE", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        if os.environ.get(var):
            info[var] = os.environ[var]
    from importlib import metadata

    for pkg in ("scipy", "daqp", "pyqpmad", "osqp", "cvxpy", "clarabel"):
        try:
            info[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            info[pkg] = None
    try:
        from threadpoolctl import threadpool_info

        info["blas"] = [
            f"{d.get('internal_api')} {d.get('version')} threads={d.get('num_threads')}"
            for d in threadpool_info()
        ]
    except ImportError:
        try:
            cfg = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
            info["blas"] = [f"{cfg.get('name')} {cfg.get('version')} (threadpoolctl not installed)"]
        except Exception:  # noqa: BLE001 - purely informative
            pass
    return info


def have(module: str) -> bool:
    try:
        __import__(module)
    except ImportError:
        return False
    return True


# --------------------------------------------------------------------------- statistics
def stats(times: np.ndarray) -> dict:
    """``times``: (R, T) seconds.  Median over repeats of the per-repeat median / p90 (us)."""
    times = np.atleast_2d(times)
    med = np.median(times, axis=1) * US
    p90 = np.percentile(times, 90, axis=1) * US
    return {
        "median_us": float(np.median(med)),
        "p90_us": float(np.median(p90)),
        "best_median_us": float(med.min()),
        "median_us_per_repeat": med.tolist(),
        "p90_us_per_repeat": p90.tolist(),
        "min_us": float(times.min() * US),
        "max_us": float(times.max() * US),
    }


class Method:
    """One timed method: ``make()`` builds a fresh solver object for a pass over the states,
    ``step(obj, k)`` solves at state ``k``, times itself and returns
    ``(seconds, first input, backend-only seconds or nan)``; ``info`` collects counters.
    """

    def __init__(self, name: str, states: np.ndarray, make, step, info: dict | None = None):
        self.name, self.states, self.make, self.step = name, states, make, step
        self.info = {} if info is None else info
        self.passes: list[np.ndarray] = []
        self.inner: list[np.ndarray] = []
        self.U0: np.ndarray | None = None

    def run_pass(self) -> None:
        obj = self.make()
        T = len(self.states)
        times, inner, U0 = np.empty(T), np.empty(T), []
        step = self.step
        gc.collect()
        gc.disable()
        try:
            for k in range(T):
                times[k], u0, inner[k] = step(obj, k)
                U0.append(u0)
        finally:
            gc.enable()
        self.passes.append(times)
        self.inner.append(inner)
        self.U0 = np.array(U0)


class LoopMethod(Method):
    """A method timed as one pass over all states: ``step(obj)`` returns (seconds, inputs).

    Each state gets the pass's mean time per step (so the "median" is that mean).
    """

    def run_pass(self) -> None:
        obj = self.make()
        T = len(self.states)
        gc.collect()
        gc.disable()
        try:
            elapsed, U0 = self.step(obj)
        finally:
            gc.enable()
        self.passes.append(np.full(T, elapsed / T))
        self.inner.append(np.full(T, NAN))
        self.U0 = np.asarray(U0)


def run_interleaved(methods: list[Method], repeats: int, warmup: int = 1) -> None:
    """``warmup + repeats`` passes; in each pass every method replays its states once.

    The methods take turns within a pass (in a rotating order), so that a burst of load on the
    machine hits all of them alike and the ratios stay meaningful.  Warm-up passes (cold caches,
    lazy imports, CPU clock ramp-up) are discarded.
    """
    for r in range(warmup + repeats):
        j = r % len(methods)
        for meth in methods[j:] + methods[:j]:
            meth.run_pass()
    for meth in methods:
        meth.times = np.array(meth.passes[warmup:])
        meth.inner_times = np.array(meth.inner[warmup:])


# --------------------------------------------------------------------------- methods
NAN = float("nan")


def feature_problem(problem: MPCProblem, box: bool = True) -> MPCProblem:
    """The paper problem with tracking and input rates on (see the module docstring)."""
    from dataclasses import replace

    from chmpc.model import InputRateBox, OutputModel, QuadraticCost, Reference

    c = problem.cost
    cost = QuadraticCost(c.Q, c.R, c.P, Qy=[10.0, 10.0], Rdu=c.R)
    cons = problem.constraints
    if box:
        cons = replace(cons, input_rates=InputRateBox([-1.5, -1.5], [1.5, 1.5]))
    out = OutputModel([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]], names=("px", "py"))
    return replace(
        problem, cost=cost, constraints=cons, outputs=out, reference=Reference([0.3, 0.2])
    )


def method_controller(
    problem: MPCProblem, solver: str, states: np.ndarray, suffix: str = ""
) -> Method:
    perf = time.perf_counter
    info = {"iterations": np.zeros(len(states), dtype=int)}
    iters = info["iterations"]

    def make():
        return ConstraintHorizonMPC.from_problem(problem, solver)

    def step(ctrl, k):
        x = states[k]
        t0 = perf()
        sol = ctrl.solve(x)
        u = sol.u
        t1 = perf()
        if u is None:
            raise RuntimeError(f"controller {solver}: solve failed at state {k}: {sol.status}")
        iters[k] = sol.iterations
        return t1 - t0, u, sol.solve_time

    return Method(f"ctrl_{solver}{suffix}", states, make, step, info)


def method_bare_daqp(problem: MPCProblem, states: np.ndarray) -> Method:
    import daqp

    big = 1e30
    qp = CondensedQP(problem)
    m = problem.n_u
    lo = [] if qp.lb is None else [np.maximum(qp.lb, -big)]
    hi = [] if qp.ub is None else [np.minimum(qp.ub, big)]
    bl = np.concatenate(lo + [np.full(qp.n_rows, -big)])
    F, E, w = qp.F, qp.E, qp.w
    fs = [np.ascontiguousarray(F @ x) for x in states]
    bus = [np.concatenate(hi + [w + E @ x]) for x in states]
    H, G = np.ascontiguousarray(qp.H), np.ascontiguousarray(qp.G)
    perf = time.perf_counter

    def make():
        model = daqp.Model()
        flag = model.setup(H, np.zeros(qp.n_var), G, bus[0].copy(), bl.copy())
        flag = flag[0] if isinstance(flag, tuple) else flag
        if flag < 0:
            raise RuntimeError(f"daqp setup failed: {flag}")
        settings = model.settings
        settings.update(DAQPBackend.defaults)  # the same settings as chmpc's backend
        model.settings = settings
        return model

    def step(model, k):
        f, bu = fs[k], bus[k]
        t0 = perf()
        model.update(f=f, bupper=bu)
        x, _fval, flag, _info = model.solve()
        t1 = perf()
        if flag < 1:
            raise RuntimeError(f"bare daqp: exit flag {flag} at state {k}")
        return t1 - t0, np.array(x[:m]), NAN

    return Method("bare_daqp", states, make, step)


def method_bare_qpmad(problem: MPCProblem, states: np.ndarray) -> Method:
    import pyqpmad

    qp = CondensedQP(problem)
    m = problem.n_u
    hs = [np.ascontiguousarray(qp.F @ x) for x in states]
    aubs = [np.ascontiguousarray(qp.w + qp.E @ x) for x in states]
    lb = None if qp.lb is None else np.ascontiguousarray(qp.lb)
    ub = None if qp.ub is None else np.ascontiguousarray(qp.ub)
    G = np.asfortranarray(qp.G) if qp.n_rows else None
    alb = np.full(qp.n_rows, -np.inf) if qp.n_rows else None
    if not qp.n_rows:
        aubs = [None] * len(states)
    # factor the Hessian once, before timing (chmpc's backend does it in its first solve)
    Hfac = np.asfortranarray(qp.H.copy())
    p0 = pyqpmad.SolverParameters()
    p0.tolerance = QPMADBackend.defaults["tolerance"]
    p0.return_inverted_cholesky_factor = True
    pyqpmad.Solver().solve(np.zeros(qp.n_var), Hfac, hs[0], lb, ub, G, alb, aubs[0], p0)
    perf = time.perf_counter
    ok = pyqpmad.ReturnStatus.OK

    def make():
        params = pyqpmad.SolverParameters()
        params.tolerance = QPMADBackend.defaults["tolerance"]
        params.max_iter = QPMADBackend.defaults["max_iter"]
        params.hessian_type = pyqpmad.HessianType.HESSIAN_INVERTED_CHOLESKY_FACTOR
        return pyqpmad.Solver(), params, np.zeros(qp.n_var)

    def step(obj, k):
        solver, params, z = obj
        h, aub = hs[k], aubs[k]
        t0 = perf()
        ret = solver.solve(z, Hfac, h, lb, ub, G, alb, aub, params)
        t1 = perf()
        if ret != ok:
            raise RuntimeError(f"bare qpmad: {ret} at state {k}")
        return t1 - t0, z[:m].copy(), NAN

    meth = Method("bare_qpmad", states, make, step)
    meth.arrays = {"H": Hfac, "lb": lb, "ub": ub, "G": G, "alb": alb}  # for the bare loop
    return meth


def method_simulate(
    scenario, problem: MPCProblem, solver: str, states: np.ndarray, suffix: str = ""
) -> Method:
    """One closed-loop step of ``simulate``: the whole call divided by its steps."""
    from chmpc import simulate

    T, x0, tol = len(states), states[0], scenario.tol
    perf = time.perf_counter

    def make():
        return ConstraintHorizonMPC.from_problem(problem, solver)

    def step(ctrl):
        t0 = perf()
        res = simulate(ctrl, x0, T, tol)
        t1 = perf()
        if res.T != T:
            raise RuntimeError(f"simulate {solver}: {res.T} steps, expected {T}")
        return t1 - t0, res.inputs

    return LoopMethod(f"sim_{solver}{suffix}", states, make, step)


def method_bare_loop(problem: MPCProblem, solver: str, states: np.ndarray) -> Method:
    """The floor of a closed loop: a plain Python loop of the bare solver call over the states.

    The timed loop does nothing but the calls (vectors precomputed); the first inputs are
    collected afterwards, untimed, from a second model on the same states.
    """
    inner = (method_bare_daqp if solver == "daqp" else method_bare_qpmad)(problem, states)
    qp = CondensedQP(problem)
    perf = time.perf_counter
    T = len(states)
    if solver == "daqp":
        big = 1e30
        hi = [] if qp.ub is None else [np.minimum(qp.ub, big)]
        args = [
            (np.ascontiguousarray(qp.F @ x), np.concatenate(hi + [qp.w + qp.E @ x])) for x in states
        ]

        def loop(model):
            upd, slv = model.update, model.solve
            t0 = perf()
            for f, bu in args:
                upd(f=f, bupper=bu)
                slv()
            return perf() - t0

    else:
        hs = [np.ascontiguousarray(qp.F @ x) for x in states]
        aubs = [np.ascontiguousarray(qp.w + qp.E @ x) for x in states] if qp.n_rows else None

        def loop(obj):
            solver_, params, z = obj
            a = inner.arrays
            H, lb, ub, G, alb = a["H"], a["lb"], a["ub"], a["G"], a["alb"]
            qsolve = solver_.solve
            t0 = perf()
            if aubs is None:
                for h in hs:
                    qsolve(z, H, h, lb, ub, None, None, None, params)
            else:
                for h, aub in zip(hs, aubs, strict=True):
                    qsolve(z, H, h, lb, ub, G, alb, aub, params)
            return perf() - t0

    def step(obj):
        elapsed = loop(obj)
        check = inner.make()
        U0 = [inner.step(check, k)[1] for k in range(T)]  # untimed: the first inputs
        return elapsed, U0

    return LoopMethod(f"bare_loop_{solver}", states, inner.make, step)


def method_osqp_direct(problem: MPCProblem, states: np.ndarray) -> Method:
    import osqp

    sqp = SparseQP(problem)
    m = problem.n_u
    opts = {
        "eps_abs": 1e-6,
        "eps_rel": 1e-6,
        "polishing": True,
        "warm_starting": True,
        "max_iter": 100000,
    }
    perf = time.perf_counter
    info = {"not_polished": 0, "iterations": np.zeros(len(states), dtype=int)}
    iters = info["iterations"]

    def make():
        lo, hi = sqp.bounds(states[0])
        prob = osqp.OSQP()
        prob.setup(sqp.P, sqp.q, sqp.A, lo, hi, verbose=False, **opts)
        return prob

    def step(prob, k):
        x = states[k]
        t0 = perf()
        lo, hi = sqp.bounds(x)
        prob.update(l=lo, u=hi)
        res = prob.solve()
        t1 = perf()
        if res.info.status_val != osqp.SolverStatus.OSQP_SOLVED:
            raise RuntimeError(f"OSQP direct: {res.info.status} at state {k}")
        if res.info.status_polish != 1:
            info["not_polished"] += 1
        iters[k] = res.info.iter
        return t1 - t0, np.array(res.x[:m]), NAN

    return Method("osqp_direct", states, make, step, info)


def cvxpy_problem(problem: MPCProblem):
    """The sparse formulation of ``problem`` in CVXPY; returns (prob, x0 parameter, U variable)."""
    import cvxpy as cp

    sysm, cost, cons = problem.system, problem.cost, problem.constraints
    A, B, N = sysm.A, sysm.B, problem.N
    n, m = sysm.n_x, sysm.n_u

    def sqrtm(S):  # symmetric square root: x'Sx = ||sqrtm(S) x||^2
        w, V = np.linalg.eigh(0.5 * (S + S.T))
        return (V * np.sqrt(np.maximum(w, 0.0))) @ V.T

    U = cp.Variable((N, m), name="U")
    X = cp.Variable((N + 1, n), name="X")
    x0 = cp.Parameter(n, name="x0")
    con = [X[0] == x0, X[1:] == X[:-1] @ A.T + U @ B.T]
    if cons.inputs is not None:
        for j in range(m):
            if np.isfinite(cons.inputs.lower[j]):
                con.append(U[:, j] >= cons.inputs.lower[j])
            if np.isfinite(cons.inputs.upper[j]):
                con.append(U[:, j] <= cons.inputs.upper[j])
    for poly in cons.input_polytopes:
        con.append(U @ poly.G.T <= poly.g)
    n_poly = len(cons.state_polytopes)
    for poly, hor in zip(cons.state_polytopes, problem.horizons[:n_poly], strict=True):
        if hor:
            con.append(X[1 : hor + 1] @ poly.H.T <= poly.h)
    for bar, hor in zip(cons.barriers, problem.horizons[n_poly:], strict=True):
        if hor:  # h(x(i+1)) >= (1 - gamma) h(x(i)), i = 0 .. hor-1
            con.append(
                X[1 : hor + 1] @ bar.c - (1.0 - bar.gamma) * (X[:hor] @ bar.c) >= -bar.gamma * bar.d
            )
    obj = cp.sum_squares(X[:N] @ sqrtm(cost.Q)) + cp.sum_squares(U @ sqrtm(cost.R))
    if cost.P is not None:
        obj = obj + cp.sum_squares(sqrtm(cost.P) @ X[N])
    prob = cp.Problem(cp.Minimize(obj), con)
    assert prob.is_dpp()
    return prob, x0, U


def method_cvxpy(problem: MPCProblem, states: np.ndarray, solver: str) -> Method:
    import cvxpy as cp

    prob, x0, U = cvxpy_problem(problem)
    kw = {"solver": solver, "warm_start": True}
    if solver == cp.OSQP:
        kw.update(eps_abs=1e-6, eps_rel=1e-6, polishing=True, max_iter=100000)
    x0.value = states[0]
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prob.solve(**kw)  # compiles the parametrised problem once, untimed
    info = {"compile_s": time.perf_counter() - t0, "not_optimal": 0}
    perf = time.perf_counter

    def step(_obj, k):
        x0.value = states[k]
        t0 = perf()
        prob.solve(**kw)
        t1 = perf()
        if prob.status != cp.OPTIMAL:
            info["not_optimal"] += 1
            if prob.status not in cp.settings.SOLUTION_PRESENT:
                raise RuntimeError(f"CVXPY {solver}: {prob.status} at state {k}")
        return t1 - t0, np.array(U.value[0]), NAN

    return Method(f"cvxpy_{solver.lower()}", states, lambda: None, step, info)


# --------------------------------------------------------------------------- memory
def rss_bytes() -> int | None:
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError):
        return None


def measure_memory(scenario, N: int) -> dict:
    p = scenario.problem
    M = min(p.M, N)
    ConstraintHorizonMPC(p.system, p.cost, p.constraints, N=6, M=min(M, 6))  # imports, caches
    solvers = ["daqp"] + (["qpmad"] if have("pyqpmad") else [])
    out = {"N": N, "M": M, "solvers": solvers}
    for solver in solvers:
        gc.collect()
        rss0 = rss_bytes()
        tracemalloc.start()
        base, _ = tracemalloc.get_traced_memory()
        ctrl = ConstraintHorizonMPC(p.system, p.cost, p.constraints, N=N, M=M, solver=solver)
        cur, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        rss1 = rss_bytes()
        mb = 1.0 / 2**20
        out[solver] = {
            "tracemalloc_peak_MB": (peak - base) * mb,
            "tracemalloc_retained_MB": (cur - base) * mb,
            "rss_delta_MB": None if rss0 is None else (rss1 - rss0) * mb,
            "qp_arrays_MB": sum(
                a.nbytes
                for a in (ctrl.qp.H, ctrl.qp.G, ctrl.qp.E, ctrl.qp.F, ctrl.qp.Phi, ctrl.qp.Gamma)
            )
            * mb,
        }
        del ctrl
    out["peak_MB"] = max(out[s]["tracemalloc_peak_MB"] for s in solvers)
    out["ok"] = out["peak_MB"] < MEM_LIMIT_MB
    return out


# --------------------------------------------------------------------------- one horizon
def bench_horizon(scenario, N: int, repeats: int, cvxpy_states: int | None, log) -> dict:
    problem = scenario.make_problem(N)  # M from the file, capped at N
    cl = scenario.simulate(N=N)
    states = cl.states[: cl.T]
    T = len(states)
    qp = CondensedQP(problem)
    log(
        f"\nN = {N}: M = {problem.M}, closed loop {cl.status!r} after T = {T} steps, "
        f"J = {cl.J:.6g}; condensed QP {qp.n_var} variables, {qp.n_rows} general rows "
        f"+ {0 if qp.lb is None else qp.n_var} bounds; {repeats} repeats"
    )
    methods = [method_controller(problem, "daqp", states), method_bare_daqp(problem, states)]
    methods += [
        method_simulate(scenario, problem, "daqp", states),
        method_bare_loop(problem, "daqp", states),
    ]
    if have("pyqpmad"):
        methods += [method_controller(problem, "qpmad", states), method_bare_qpmad(problem, states)]
        methods += [
            method_simulate(scenario, problem, "qpmad", states),
            method_bare_loop(problem, "qpmad", states),
        ]
    if have("osqp"):
        methods.append(method_osqp_direct(problem, states))
    # issue 11: tracking and input rates on, along that problem's own closed loop
    feat = feature_problem(problem)
    cl_f = chmpc.simulate(ConstraintHorizonMPC.from_problem(feat), scenario.x0, scenario.max_steps)
    st_f = cl_f.states[: cl_f.T]
    methods += [
        method_controller(feat, "daqp", st_f, "+feat"),
        method_simulate(scenario, feat, "daqp", st_f, "+feat"),
    ]
    if have("pyqpmad"):
        methods.append(method_controller(feat, "qpmad", st_f, "+feat"))
    if N == TARGET_N:
        feat_w = feature_problem(problem, box=False)
        cl_w = chmpc.simulate(
            ConstraintHorizonMPC.from_problem(feat_w), scenario.x0, scenario.max_steps
        )
        methods.append(method_controller(feat_w, "daqp", cl_w.states[: cl_w.T], "+ratew"))
    n_cvx = T if cvxpy_states is None else min(T, cvxpy_states)
    if have("cvxpy"):
        import cvxpy as cp

        for solver in (cp.CLARABEL, cp.OSQP):
            if solver in cp.installed_solvers():
                methods.append(method_cvxpy(problem, states[:n_cvx], solver))
    run_interleaved(methods, repeats)
    res = {meth.name: meth for meth in methods}

    ref = res["ctrl_daqp"].U0
    feat_ref = {"+feat": res["ctrl_daqp+feat"].U0}
    if "ctrl_daqp+ratew" in res:
        feat_ref["+ratew"] = res["ctrl_daqp+ratew"].U0
    out = {
        "N": N,
        "M": problem.M,
        "T": T,
        "closed_loop_status": cl.status,
        "J": cl.J,
        "n_var": qp.n_var,
        "n_rows": qp.n_rows,
        "repeats": repeats,
        "cvxpy_states": n_cvx,
        "methods": {},
    }
    for name, r in res.items():
        k = len(r.U0)
        base = next((feat_ref[sfx] for sfx in feat_ref if name.endswith(sfx)), ref)
        d = {
            **stats(r.times),
            "n_states": k,
            "max_abs_du0": float(np.abs(r.U0 - base[:k]).max()),
        }
        if name.startswith("ctrl_"):
            d["solve_time_field"] = stats(r.inner_times)
        for key, val in r.info.items():
            if key == "iterations":
                d["iterations_mean"], d["iterations_max"] = float(val.mean()), int(val.max())
            else:
                d[key] = val
        if k < T and "+" not in name:  # the controller on the same subset, for a fair ratio
            d["ctrl_daqp_same_states"] = stats(res["ctrl_daqp"].times[:, :k])
        out["methods"][name] = d

    meth = out["methods"]

    def per_repeat_ratio(num: dict, den: dict, q: str) -> float:
        # the ratio within each repeat (the methods of one repeat run back to back, under the
        # same machine load), then the median over the repeats
        key = f"{q}_per_repeat"
        return float(np.median(np.array(num[key]) / np.array(den[key])))

    def ratio(a, b, q="median_us"):
        if a not in meth or b not in meth:
            return None
        same = meth[a]["n_states"] == meth[b]["n_states"] or "+" in a  # features: own loop
        den = meth[b] if same else meth[a]["ctrl_daqp_same_states"]
        return per_repeat_ratio(meth[a], den, q)

    ratios = {}
    for a, b in [
        ("sim_daqp", "bare_loop_daqp"),
        ("sim_qpmad", "bare_loop_qpmad"),
        ("ctrl_daqp", "bare_daqp"),
        ("ctrl_qpmad", "bare_qpmad"),
        ("cvxpy_clarabel", "ctrl_daqp"),
        ("cvxpy_osqp", "ctrl_daqp"),
        ("osqp_direct", "ctrl_daqp"),
        ("ctrl_qpmad", "ctrl_daqp"),
        ("bare_qpmad", "bare_daqp"),
        ("ctrl_daqp+feat", "ctrl_daqp"),
        ("ctrl_qpmad+feat", "ctrl_qpmad"),
        ("sim_daqp+feat", "sim_daqp"),
        ("ctrl_daqp+ratew", "ctrl_daqp"),
    ]:
        r_med, r_p90 = ratio(a, b), ratio(a, b, "p90_us")
        if r_med is not None:
            ratios[f"{a}/{b}"] = {"median": r_med, "p90": r_p90}
    # backend-only (Solution.solve_time) over the floor
    for s in ("daqp", "qpmad"):
        if f"ctrl_{s}" in meth and f"bare_{s}" in meth:
            inner, bare = meth[f"ctrl_{s}"]["solve_time_field"], meth[f"bare_{s}"]
            ratios[f"ctrl_{s}[solve_time]/bare_{s}"] = {
                "median": per_repeat_ratio(inner, bare, "median_us"),
                "p90": per_repeat_ratio(inner, bare, "p90_us"),
            }
    out["ratios"] = ratios
    print_horizon(out, log)
    return out


LABELS = {
    "sim_daqp": "sim daqp     simulate(...) / T  (one loop step)",
    "bare_loop_daqp": "bare loop daqp   loop of update + solve / T",
    "sim_qpmad": "sim qpmad    simulate(...) / T  (one loop step)",
    "bare_loop_qpmad": "bare loop qpmad  loop of Solver.solve / T",
    "ctrl_daqp": "ctrl daqp    ConstraintHorizonMPC.solve(x)",
    "ctrl_qpmad": "ctrl qpmad   ConstraintHorizonMPC.solve(x)",
    "bare_daqp": "bare daqp    Model.update + solve",
    "bare_qpmad": "bare qpmad   Solver.solve (prefactored H)",
    "osqp_direct": "OSQP direct  bounds + update + solve, eps 1e-6",
    "cvxpy_clarabel": "CVXPY+Clarabel  prob.solve",
    "cvxpy_osqp": "CVXPY+OSQP      prob.solve, eps 1e-6",
    "ctrl_daqp+feat": "ctrl daqp +feat  tracking + rates (weight, box)",
    "ctrl_qpmad+feat": "ctrl qpmad +feat tracking + rates (weight, box)",
    "sim_daqp+feat": "sim daqp +feat   simulate(...) / T, tracking + rates",
    "ctrl_daqp+ratew": "ctrl daqp +rate w. tracking + rate weight, no box",
}


def print_horizon(out: dict, log) -> None:
    log(
        f"  {'method':48s} {'median us':>10s} {'p90 us':>10s} {'best us':>8s} {'states':>7s} "
        f"{'max|du0|':>9s}"
    )
    for name, d in out["methods"].items():
        log(
            f"  {LABELS[name]:48s} {d['median_us']:10.1f} {d['p90_us']:10.1f} "
            f"{d['best_median_us']:8.1f} {d['n_states']:7d} {d['max_abs_du0']:9.1e}"
            + ("  (reference)" if name == "ctrl_daqp" else "")
        )
        if "solve_time_field" in d:
            st = d["solve_time_field"]
            log(
                f"  {'    of which Solution.solve_time (backend.solve)':48s} "
                f"{st['median_us']:10.1f} {st['p90_us']:10.1f} {st['best_median_us']:8.1f}"
            )
    for name, d in out["methods"].items():
        if "ctrl_daqp_same_states" in d:
            s = d["ctrl_daqp_same_states"]
            log(
                f"  note: {name} timed on the first {d['n_states']} of {out['T']} states only "
                f"(ctrl daqp on those: median {s['median_us']:.1f} us, p90 {s['p90_us']:.1f} us; "
                "its ratio uses these)"
            )
    extra = []
    m = out["methods"]
    for name in ("ctrl_daqp", "ctrl_qpmad"):
        if name in m:
            extra.append(
                f"{name} iterations mean {m[name]['iterations_mean']:.2f} "
                f"max {m[name]['iterations_max']}"
            )
    if "osqp_direct" in m:
        extra.append(
            f"OSQP iterations mean {m['osqp_direct']['iterations_mean']:.1f}, "
            f"unpolished solves (all passes) {m['osqp_direct']['not_polished']}"
        )
    for name in ("cvxpy_clarabel", "cvxpy_osqp"):
        if name in m:
            extra.append(
                f"{name} compile {m[name]['compile_s'] * 1e3:.0f} ms "
                f"(untimed), non-'optimal' solves (all passes) {m[name]['not_optimal']}"
            )
    for e in extra:
        log(f"  {e}")
    agree = max(d["max_abs_du0"] for d in m.values())
    log(
        f"  largest first-input disagreement over all methods: {agree:.2e} "
        f"({'OK' if agree <= AGREE_TOL else 'ABOVE'} {AGREE_TOL:g})"
    )
    log("  ratios (median over repeats of the per-repeat ratio of medians, and of p90s):")
    for k, v in out["ratios"].items():
        log(f"    {k:38s} {v['median']:8.2f}x {v['p90']:8.2f}x")


# --------------------------------------------------------------------------- main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="N in {6, 20} and 2 repeats")
    ap.add_argument("--repeats", type=int, default=None, help="repeats of the trajectory (5)")
    ap.add_argument("--N", type=int, nargs="+", default=None, help="horizons (6 20 40 80)")
    ap.add_argument(
        "--cvxpy-states",
        type=int,
        default=None,
        help="time CVXPY on the first K states only (default: all)",
    )
    ap.add_argument("--json", metavar="FILE", help="write all numbers to FILE")
    args = ap.parse_args(argv)
    horizons = args.N or ([6, 20] if args.quick else [6, 20, 40, 80])
    repeats = args.repeats or (2 if args.quick else 5)

    lines: list[str] = []

    def log(s=""):
        print(s, flush=True)
        lines.append(s)

    t_start = time.perf_counter()
    env = env_info()
    log("chmpc solve-time benchmark (scenario 'paper'); python bench/bench_solve.py")
    log(f"  load average at the start {' '.join(f'{v:.2f}' for v in env['load_average'])}")
    log("  " + ", ".join(f"{k}={v}" for k, v in env.items() if k != "blas"))
    for b in env.get("blas", []):
        log(f"  BLAS: {b}")
    scenario = load_scenario("paper")

    results = {"env": env, "args": vars(args), "horizons": {}}
    # memory first, in a fresh process (so that the RSS change means something)
    mem = measure_memory(scenario, 80)
    results["memory"] = mem
    log(
        f"\nMemory, ConstraintHorizonMPC construction at N = {mem['N']}, M = {mem['M']} "
        "(tracemalloc peak; counts numpy/Python allocations, not the solvers' C workspaces):"
    )
    for s in mem["solvers"]:
        d = mem[s]
        rss = "n/a" if d["rss_delta_MB"] is None else f"{d['rss_delta_MB']:.2f} MB"
        log(
            f"  {s:6s} peak {d['tracemalloc_peak_MB']:.2f} MB, retained "
            f"{d['tracemalloc_retained_MB']:.2f} MB, QP arrays {d['qp_arrays_MB']:.2f} MB, "
            f"RSS delta {rss}"
        )
    log(f"  target < {MEM_LIMIT_MB:g} MB: {'MET' if mem['ok'] else 'MISSED'}")

    for N in horizons:
        results["horizons"][str(N)] = bench_horizon(scenario, N, repeats, args.cvxpy_states, log)

    summary = {}
    key = str(TARGET_N)
    if key in results["horizons"]:
        rat = results["horizons"][key]["ratios"]
        log(f"\nTargets at N = {TARGET_N} (median ratios measured in this run):")
        for label, (rk, op, thr) in TARGETS.items():
            if rk not in rat:
                log(f"  {label:36s} not measured")
                continue
            v = rat[rk]["median"]
            ok = v <= thr if op == "<=" else v >= thr
            summary[label] = {"ratio": v, "p90_ratio": rat[rk]["p90"], "met": ok}
            log(f"  {label:36s} {v:8.2f}x (p90 {rat[rk]['p90']:.2f}x)  {'MET' if ok else 'MISSED'}")
    log("\nIssue 12 targets, at every N (median of the per-repeat ratios, this run):")
    loop_summary = {}
    for label, (rk, thr) in LOOP_TARGETS.items():
        for N, h in results["horizons"].items():
            if rk not in h["ratios"]:
                continue
            v = h["ratios"][rk]["median"]
            loop_summary[f"{label} at N = {N}"] = {"ratio": v, "met": v <= thr}
            log(f"  {label} at N = {N:>3s}: {v:6.2f}x  {'MET' if v <= thr else 'MISSED'}")
    summary.update(loop_summary)
    key = str(TARGET_N)
    if key in results["horizons"]:
        rat = results["horizons"][key]["ratios"]
        meths = results["horizons"][key]["methods"]
        log(f"\nIssue 11 targets at N = {TARGET_N} (median of the per-repeat ratios, this run):")
        for label, (rk, thr) in FEATURE_TARGETS.items():
            if rk not in rat:
                continue
            v = rat[rk]["median"]
            summary[label] = {"ratio": v, "met": v <= thr}
            log(f"  {label:44s} {v:6.2f}x  {'MET' if v <= thr else 'MISSED'}")
        for rk in ("ctrl_daqp+ratew/ctrl_daqp", "sim_daqp+feat/sim_daqp"):
            if rk in rat:
                log(f"  (for information) {rk:34s} {rat[rk]['median']:6.2f}x")
        if "ctrl_daqp+feat" in meths:
            f, b = meths["ctrl_daqp+feat"], meths["ctrl_daqp"]
            log(
                f"  iterations mean: with the features {f['iterations_mean']:.2f}, without"
                f" {b['iterations_mean']:.2f}"
            )
    log(
        f"  memory: ConstraintHorizonMPC(N=80) construction peak {mem['peak_MB']:.2f} MB "
        f"< {MEM_LIMIT_MB:g} MB  {'MET' if mem['ok'] else 'MISSED'}"
    )
    log("\nFaster backend per N (controller call, median; bare solver in brackets):")
    for N, h in results["horizons"].items():
        r = h["ratios"].get("ctrl_qpmad/ctrl_daqp")
        rb = h["ratios"].get("bare_qpmad/bare_daqp")
        if r is None:
            continue
        faster = "qpmad" if r["median"] < 1 else "daqp"
        f = 1 / r["median"] if r["median"] < 1 else r["median"]
        fb = rb["median"]
        log(
            f"  N = {N:>3s}: {faster} faster by {f:.2f}x (qpmad/daqp = {r['median']:.2f}, "
            f"p90 {r['p90']:.2f}) [bare qpmad/daqp = {fb:.2f}]"
        )
    results["targets"] = summary
    elapsed = time.perf_counter() - t_start
    results["elapsed_s"] = elapsed
    results["printed"] = lines
    log(f"\nTotal benchmark time {elapsed:.1f} s")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2)
        log(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
