"""Long horizons: sparse QP solvers from PyPI on chmpc's sparse QP, N = 1,000 .. 100,000 (issue 22).

Reproduce (from the repository root)::

    pip install piqp clarabel osqp
    python bench/bench_long_solvers.py                                # N in 1e3, 1e4, 1e5
    python bench/bench_long_solvers.py --N 1000 3000 --solver osqp piqp --json long.json

Each (N, solver) runs in a fresh process (its peak resident memory is its own).  The problem
is the ``paper`` scenario with M = 5 (state constraints and CBFs on the first 5 steps, the input
box on all N): ``chmpc.linear.sparse.SparseQP`` builds ``0.5 z'Pz + q'z`` with
``l <= A z <= u`` (dynamics as equality rows) in O(N); each solver gets those matrices in its
own form, solves at the scenario's x0 (cold, set-up included), then at the state one step
later (bounds updated, warm where the solver can).  Printed: the build time of the QP, set-up
+ first solve, the second solve, the iterations, the peak RSS and ``V_N(x0)``, which every
solver must give to 1e-5 relative (the objective ``0.5 z'Pz + q'z + c``).

With ``--crossover``: chmpc's own controllers, ``chmpc-daqp`` (condensed QP) and
``chmpc-piqp`` (sparse QP), build included, and the median of 7 solves along the loop after
the first; the time of a 200-step closed loop is estimated as build + first solve + 199 times
that median, which is what the size rule of ``chmpc.linear.sizes`` decides between.

Solvers: ``osqp`` (ADMM, QDLDL; eps 1e-7 with polishing, as chmpc's backend), ``clarabel``
(interior point, QDLDL), ``piqp`` (proximal interior point, its sparse LDL'), ``piqp-ms``
(PIQP's ``sparse_multistage`` KKT solver, which exploits the block-tridiagonal structure).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

CHILD = r"""
import json, resource, sys, time
import numpy as np, scipy.sparse as sp
from chmpc.linear.sparse import SparseQP
from chmpc.scenarios.loader import load_scenario
N, solver = int(sys.argv[1]), sys.argv[2]
sc = load_scenario("paper")
prob = sc.problem.with_horizons(N, 5)
x0 = np.array(sc.x0)
t0 = time.perf_counter()
qp = SparseQP(prob)
build = time.perf_counter() - t0
P, A = qp.P.tocsc(), qp.A.tocsc()
def bounds(x):
    l, u = qp.bounds(x)
    return np.asarray(l, float), np.asarray(u, float)
l, u = bounds(x0)
eq = l == u
def solve_osqp():
    import osqp
    m = osqp.OSQP()
    m.setup(P, qp.q, A, l, u, eps_abs=1e-7, eps_rel=1e-7, polishing=True, verbose=False, max_iter=200000)
    def run(lo, up, first):
        if not first:
            m.update(l=lo, u=up)
        r = m.solve()
        return r.x, int(r.info.iter), str(r.info.status)
    return run
def solve_clarabel():
    import clarabel
    Ae, Ai = A[eq], A[~eq]
    def make(lo, up):
        fu, fl = np.isfinite(up[~eq]), np.isfinite(lo[~eq])
        Ac = sp.vstack([Ae, Ai[fu], -Ai[fl]]).tocsc()
        b = np.concatenate([lo[eq], up[~eq][fu], -lo[~eq][fl]])
        cones = [clarabel.ZeroConeT(int(eq.sum())), clarabel.NonnegativeConeT(int(fu.sum() + fl.sum()))]
        return Ac, b, cones
    st = clarabel.DefaultSettings(); st.verbose = False
    def run(lo, up, first):
        Ac, b, cones = make(lo, up)
        s = clarabel.DefaultSolver(sp.triu(P).tocsc(), qp.q, Ac, b, cones, st)
        r = s.solve()
        return np.array(r.x), int(r.iterations), str(r.status)
    return run
def solve_piqp(kkt=None):
    import piqp
    Ae, Ai = A[eq].tocsc(), A[~eq].tocsc()
    s = piqp.SparseSolver()
    s.settings.verbose = False
    s.settings.eps_abs, s.settings.eps_rel = 1e-8, 1e-9
    if kkt is not None:
        s.settings.kkt_solver = kkt
    def run(lo, up, first):
        hl, hu = lo[~eq], up[~eq]
        hl = np.where(np.isfinite(hl), hl, -1e30); hu = np.where(np.isfinite(hu), hu, 1e30)
        if first:
            s.setup(P, qp.q, Ae, lo[eq], Ai, hl, hu)
        else:
            s.update(b=lo[eq], h_l=hl, h_u=hu)
        st = s.solve()
        return np.array(s.result.x), int(s.result.info.iter), str(st)
    return run
def make():
    if solver == "osqp": return solve_osqp()
    if solver == "clarabel": return solve_clarabel()
    if solver == "piqp": return solve_piqp()
    if solver == "piqp-ms":
        import piqp
        return solve_piqp(piqp.KKTSolver.sparse_multistage)
    raise SystemExit(f"unknown solver {solver}")
if solver.startswith("chmpc-"):  # chmpc's controller: its build, then two solves
    from chmpc import ConstraintHorizonMPC
    t0 = time.perf_counter()
    c = ConstraintHorizonMPC.from_problem(prob, solver[6:])
    build = time.perf_counter() - t0
    t0 = time.perf_counter(); s1 = c.solve(x0); first = time.perf_counter() - t0
    x, ts, s2 = prob.system.A @ x0 + prob.system.B @ s1.u, [], s1
    for _ in range(7):  # the next solves along the loop: their median
        t0 = time.perf_counter(); s2 = c.solve(x); ts.append(time.perf_counter() - t0)
        x = prob.system.A @ x + prob.system.B @ s2.u
    second = float(np.median(ts))
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps(dict(N=N, solver=solver, build_s=build, first_s=first, second_s=second,
        iters=[s1.iterations, s2.iterations], status=[str(s1.status), str(s2.status)],
        rss_mb=rss, V=float(s1.value), n_var=int(c.qp.n_var))))
    raise SystemExit(0)
t0 = time.perf_counter()
run = make()
z, it1, st1 = run(l, u, True)
first = time.perf_counter() - t0
V = qp.value(x0, z)
x1 = prob.system.A @ x0 + prob.system.B @ qp.inputs_of(z)[: prob.n_u]
l1, u1 = bounds(x1)
t0 = time.perf_counter()
z1, it2, st2 = run(l1, u1, False)
second = time.perf_counter() - t0
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps(dict(N=N, solver=solver, build_s=build, first_s=first, second_s=second,
    iters=[it1, it2], status=[st1, st2], rss_mb=rss, V=float(V), n_var=int(qp.n_var))))
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--N", type=int, nargs="+", default=[1000, 10000, 100000])
    ap.add_argument("--solver", nargs="+", default=["osqp", "clarabel", "piqp", "piqp-ms"])
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds per case")
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument(
        "--crossover",
        action="store_true",
        help="chmpc's controllers chmpc-daqp (condensed) and chmpc-piqp (sparse), build"
        " included, at N = 250 .. 2000: where the size rule should switch",
    )
    args = ap.parse_args(argv)
    if args.crossover:
        if args.N == ap.get_default("N"):
            args.N = [250, 500, 1000, 1500, 2000]
        if args.solver == ap.get_default("solver"):
            args.solver = ["chmpc-daqp", "chmpc-piqp"]
    print("python bench/bench_long_solvers.py --N " + " ".join(map(str, args.N)))
    rows = []
    for N in args.N:
        for solver in args.solver:
            try:
                out = subprocess.run(
                    [sys.executable, "-c", CHILD, str(N), solver],
                    capture_output=True,
                    text=True,
                    timeout=args.timeout,
                )
            except subprocess.TimeoutExpired:
                print(f"N = {N:6d} {solver:8s}: more than {args.timeout:.0f} s")
                rows.append({"N": N, "solver": solver, "timeout_s": args.timeout})
                continue
            if out.returncode:
                tail = (out.stderr.strip().splitlines() or ["?"])[-1]
                print(f"N = {N:6d} {solver:8s}: failed ({tail})")
                rows.append({"N": N, "solver": solver, "error": tail})
                continue
            r = json.loads(out.stdout.strip().splitlines()[-1])
            rows.append(r)
            print(
                f"N = {N:6d} {solver:8s}: QP build {r['build_s']:6.2f} s, set-up + solve"
                f" {r['first_s']:7.2f} s, next solve {r['second_s']:7.2f} s,"
                f" iterations {r['iters']}, peak RSS {r['rss_mb']:5.0f} MB,"
                f" V_N(x0) = {r['V']:.9g} ({r['status'][0]})"
            )
    by_n: dict[int, list] = {}
    for r in rows:
        if "V" in r:
            by_n.setdefault(r["N"], []).append(r)
    for N, rs in by_n.items():
        vs = [r["V"] for r in rs]
        spread = (max(vs) - min(vs)) / max(1.0, abs(min(vs)))
        best = min(rs, key=lambda r: r["second_s"])
        print(
            f"N = {N}: V_N(x0) agrees to {spread:.1e} relative; fastest next solve:"
            f" {best['solver']} ({best['second_s']:.3f} s)"
        )
    if args.crossover:
        _crossover(rows, T=200)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(rows, fh, indent=2)
    return 0


def _crossover(rows: list, T: int) -> None:
    """A closed loop of ``T`` steps per controller: build + first solve + (T - 1) next solves."""
    loop: dict[int, dict[str, float]] = {}
    for r in rows:
        if "V" in r:
            t = r["build_s"] + r["first_s"] + (T - 1) * r["second_s"]
            loop.setdefault(r["N"], {})[r["solver"]] = t
    print(f"\na closed loop of {T} steps (build + first solve + {T - 1} x the next solve):")
    first_sparse = None
    for N in sorted(loop):
        ts = loop[N]
        print(f"  N = {N:5d}: " + ", ".join(f"{k} {v:.2f} s" for k, v in sorted(ts.items())))
        d, p = ts.get("chmpc-daqp"), ts.get("chmpc-piqp")
        if first_sparse is None and d is not None and p is not None and p < d:
            first_sparse = N
    print(f"  the sparse QP (PIQP) is faster from N = {first_sparse} on (of those measured)")


if __name__ == "__main__":
    raise SystemExit(main())
