"""The steady state of a set-point for a nonlinear model: ``f(x_s, u_s) = x_s`` by IPOPT.

A linear model (``NonlinearSystem.linear``) without nonlinear CBFs gets the exact least-norm
steady state of :func:`chmpc.model.reference.steady_state`.  Otherwise IPOPT solves

``min |T [x; u] - r|^2 + eps |[x; u]|^2  s.t.  f(x, u) = x``

(``T = [C, D]`` for outputs, ``[I, 0]`` for states; ``eps = 1e-8`` picks a small solution among
several, and a second solve with ``eps = 0`` from it removes its bias), first without the
other constraints: when the optimum misses ``r`` (by more than
``REACH_TOL * max(1, |r|)``) the set-point is unreachable; then the constraints the MPC enforces
are checked at it (the input box and polytopes, every state, output and terminal polytope, and
``h(x_s) >= 0`` for every CBF with a constraint horizon ``>= 1``).  With
``on_unreachable="nearest"`` the same problem with those constraints gives the admissible steady
state nearest to ``r``.  IPOPT finds a *local* solution of these nonconvex problems.
"""

from __future__ import annotations

import numpy as np

from chmpc.errors import ConfigurationError
from chmpc.model.reference import REACH_TOL, Reference, SteadyState, steady_state
from chmpc.nonlinear._casadi import _casadi

__all__ = ["nonlinear_steady_state"]

_EPS = 1e-8


def _fmt(v) -> str:
    return np.array2string(np.asarray(v, float), precision=6, separator=", ")


def nonlinear_steady_state(problem, reference: Reference, kind: str) -> SteadyState:
    """The steady state of ``reference`` for a :class:`~chmpc.nonlinear.problem.NonlinearProblem`.

    Raises
    ------
    ConfigurationError
        Naming ``reference.target``, as :func:`chmpc.model.reference.steady_state` does.
    """
    sysm, cons = problem.system, problem.constraints
    linear_bars = all(type(b).__name__ == "AffineCBF" for b in cons.barriers)
    if sysm.A is not None and linear_bars:
        return steady_state(problem, reference, kind)
    ca = _casadi()
    n, m = sysm.n_x, sysm.n_u
    z = ca.SX.sym("z", n + m)
    x, u = z[:n], z[n:]
    if kind == "state":
        y = x
    else:
        o = problem.outputs
        y = ca.mtimes(ca.DM(o.C), x) + ca.mtimes(ca.DM(o.D_matrix(m)), u)
    r = np.asarray(reference.target, float)
    obj = ca.sumsqr(y - ca.DM(r)), _EPS * ca.sumsqr(z)
    eq = sysm.f(x, u) - x
    rows, names = _rows(problem, x, u)
    z0 = np.zeros(n + m)
    sol, ok = _solve(ca, z, obj, eq, [], z0)
    if not ok:
        raise ConfigurationError(
            "reference.target: IPOPT found no steady state f(x, u) = x of the model"
        )
    ymap = ca.Function("y", [z], [y])
    offset = float(np.linalg.norm(np.asarray(ymap(sol)).ravel() - r))
    reached = offset <= REACH_TOL * max(1.0, float(np.linalg.norm(r)))
    what = "output" if kind == "output" else "state"
    gmap = ca.Function("g", [z], [ca.vertcat(*rows)]) if rows else None
    bad = []
    if gmap is not None:
        g = np.asarray(gmap(sol)).ravel()
        for name, v in zip(names, g, strict=True):
            if v > REACH_TOL * max(1.0, float(np.abs(sol).max())):
                bad.append(name)
    if reached and not bad:
        return SteadyState(sol[:n], sol[n:], np.asarray(ymap(sol)).ravel(), r.copy(), True, offset)
    y_got = _fmt(np.asarray(ymap(sol)).ravel())
    if not reached:
        why = (
            f"no steady state reaches the {what} target {_fmt(r)} (IPOPT's closest has {what}"
            f" {y_got}, offset {offset:.3g})"
        )
    else:
        why = f"the steady state of the {what} target {_fmt(r)} violates " + ", ".join(
            f"'{b}'" for b in dict.fromkeys(bad)
        )
    if reference.on_unreachable == "error":
        raise ConfigurationError(
            f"reference.target: {why}; pass on_unreachable='nearest' to track the admissible"
            " steady state nearest to it"
        )
    sol, ok = _solve(ca, z, obj, eq, rows, sol)
    if not ok:
        raise ConfigurationError(
            f"reference.target: {why}, and IPOPT found no steady state satisfying every constraint"
        )
    yv = np.asarray(ymap(sol)).ravel()
    offset = float(np.linalg.norm(yv - r))
    note = f"{why}; tracking the admissible steady state nearest to it: {what} {_fmt(yv)}"
    return SteadyState(sol[:n], sol[n:], yv, r.copy(), False, offset, note)


def _rows(problem, x, u):
    """The enforced constraints at a steady state as expressions ``g(x, u) <= 0``, with names."""
    ca = _casadi()
    cons, m = problem.constraints, problem.n_u
    rows, names = [], []

    def add(expr, name: str) -> None:
        for i in range(expr.shape[0]):
            rows.append(expr[i])
            names.append(name)

    box = cons.inputs
    if box is not None:
        for j in range(m):
            if np.isfinite(box.upper[j]):
                add(u[j] - box.upper[j], "inputs.upper")
            if np.isfinite(box.lower[j]):
                add(box.lower[j] - u[j], "inputs.lower")
    for p in cons.input_polytopes:
        add(ca.mtimes(ca.DM(p.G), u) - ca.DM(p.g), p.name)
    ph, bh, oh = cons.split(problem.horizons)
    for g, h in zip(cons.state_polytopes, ph, strict=True):
        if h >= 1:
            add(ca.mtimes(ca.DM(g.H), x) - ca.DM(g.h), g.name)
    for b, h in zip(cons.barriers, bh, strict=True):
        if h >= 1:
            from chmpc.nonlinear.barriers import _barrier_expression

            add(-_barrier_expression(b, x), b.name)
    if cons.output_polytopes:
        o = problem.outputs
        y = ca.mtimes(ca.DM(o.C), x) + ca.mtimes(ca.DM(o.D_matrix(m)), u)
        for g, h in zip(cons.output_polytopes, oh, strict=True):
            if h >= 1:
                add(ca.mtimes(ca.DM(g.H), y) - ca.DM(g.h), g.name)
    for t in cons.terminal_polytopes:
        add(ca.mtimes(ca.DM(t.H), x) - ca.DM(t.h), t.name)
    return rows, names


def _solve(ca, z, obj, eq, rows, z0) -> tuple[np.ndarray, bool]:
    """IPOPT on ``obj = (misfit, regularisation)``: with it, then without it from there."""
    g = ca.vertcat(eq, *rows) if rows else eq
    n_eq = eq.shape[0]
    lbg = np.concatenate([np.zeros(n_eq), np.full(len(rows), -np.inf)])
    ubg = np.zeros(n_eq + len(rows))
    opts = {
        "ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-12, "max_iter": 3000},
        "print_time": False,
        "error_on_fail": False,
    }
    misfit, reg = obj
    zs, ok = z0, True
    for f in (misfit + reg, misfit):
        solver = ca.nlpsol("chmpc_steady_state", "ipopt", {"x": z, "f": f, "g": g}, opts)
        res = solver(x0=zs, lbg=lbg, ubg=ubg)
        st = solver.stats().get("return_status", "")
        zs = np.asarray(res["x"], dtype=float).ravel()
        ok = st in ("Solve_Succeeded", "Solved_To_Acceptable_Level") and np.isfinite(zs).all()
        if not ok:
            break
    return zs, ok
