"""The lean solve and closed-loop path (issue 12) and the hot-path items of issue 13.

Ground truths: the closed loops of the test suite as the code before the lean path computed
them (``data/closed_loops_reference.json.gz``, see ``data/capture_closed_loops.py``); the
generic Solution-per-step loop, run side by side on the same controllers; the dense
``Gamma' Qbar Gamma`` formula for the condensed QP; hand-made violating solutions for the
solution check; systems that cannot be stabilised for the divergence stop.
"""

from __future__ import annotations

import gzip
import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from helpers import random_constrained_problem, random_cost, random_system, run_cli

import chmpc
from chmpc import (
    AffineCBF,
    ConstraintHorizonMPC,
    Constraints,
    InputBox,
    InputPolytope,
    LinearSystem,
    MPCProblem,
    QuadraticCost,
    SolveStatus,
    StatePolytope,
    simulate,
)
from chmpc.certificates.value_functions import ValueFunctionEvaluator
from chmpc.errors import ConfigurationError
from chmpc.linear import sizes
from chmpc.linear.check import CHECK_TOL, ROUNDOFF, CondensedCheck
from chmpc.linear.condensed import CondensedQP, prediction_matrices

REFERENCE = Path(__file__).parent / "data" / "closed_loops_reference.json.gz"
RTOL = 1e-12


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------


def _problem_from_doc(p: dict) -> MPCProblem:
    box = None if p["box"] is None else InputBox(*p["box"])
    ip = tuple(InputPolytope(G, g, name) for G, g, name in p["input_polytopes"])
    sp = tuple(
        StatePolytope(H, h, name=name, horizon=hor) for H, h, name, hor in p["state_polytopes"]
    )
    bars = tuple(AffineCBF(c, d, g, name=name, horizon=hor) for c, d, g, name, hor in p["barriers"])
    cons = Constraints(inputs=box, input_polytopes=ip, state_polytopes=sp, barriers=bars)
    system = LinearSystem(p["A"], p["B"], dt=p["dt"])
    return MPCProblem(system, QuadraticCost(p["Q"], p["R"], p["P"]), cons, p["N"], p["M"])


def _close(a, b, rtol=RTOL) -> bool:
    """Equal to ``rtol`` relative to the largest entry of ``b`` (NaN where ``b`` is NaN)."""
    a = np.array(a, dtype=float)
    b = np.array([np.nan if v is None else v for v in np.ravel(b)], dtype=float).reshape(
        np.shape(b)
    )
    if a.size == b.size == 0:
        return True
    if a.shape != b.shape or not np.array_equal(np.isnan(a), np.isnan(b)):
        return False
    m = ~np.isnan(b)
    scale = max(float(np.abs(b[m]).max(initial=0.0)), 1e-300)
    return bool(np.all(np.abs(a[m] - b[m]) <= rtol * scale))


class _Plain:
    """A controller seen only through its public solve (drives the generic stepper)."""

    def __init__(self, ctrl):
        self._c = ctrl
        self.system, self.cost, self.constraints = ctrl.system, ctrl.cost, ctrl.constraints
        self.name, self.solver, self.N, self.M = ctrl.name, ctrl.solver, ctrl.N, ctrl.M

    def solve(self, x):
        return self._c.solve(x)


def _assert_same_loop(a, b, rtol=RTOL):
    assert (a.status, a.T, a.converged) == (b.status, b.T, b.converged)
    assert [str(s) for s in a.statuses] == [str(s) for s in b.statuses]
    np.testing.assert_array_equal(a.shifted, b.shifted)
    for f in ("states", "inputs", "stage_costs", "values", "barrier_values"):
        assert _close(getattr(a, f), getattr(b, f), rtol), f
    assert abs(a.J - b.J) <= rtol * max(abs(b.J), 1e-300)
    assert (a.failure is None) == (b.failure is None)
    if a.failure is not None:
        assert a.failure["step"] == b.failure["step"]
        assert str(a.failure["status"]) == str(b.failure["status"])


# ---------------------------------------------------------------------------------------------
# results equal those of the path before issue 12
# ---------------------------------------------------------------------------------------------


def test_closed_loops_equal_the_path_before_the_lean_loop():
    """Every kind of closed loop of the suite (276: problem x solver x policy) as before."""
    with gzip.open(REFERENCE, "rb") as fh:
        loops = json.loads(fh.read())["loops"]
    assert len(loops) > 250
    bad = []
    for i, d in enumerate(loops):
        ctrl = ConstraintHorizonMPC.from_problem(_problem_from_doc(d["problem"]), d["solver"])
        try:
            res = simulate(ctrl, d["x0"], d["max_steps"], d["tol"], d["on_infeasible"])
        except chmpc.ChmpcError as exc:
            if type(exc).__name__ != d.get("error"):
                bad.append((i, type(exc).__name__))
            continue
        if "error" in d:
            bad.append((i, "no error"))
            continue
        ref, why = d["result"], []
        for f in ("status", "T", "converged"):
            if getattr(res, f) != ref[f]:
                why.append(f)
        if [str(s) for s in res.statuses] != ref["statuses"]:
            why.append("statuses")
        if int(res.iterations.sum()) != ref["iterations_total"]:
            why.append("iterations")
        for f in ("J", "open_loop_value", "min_barrier", "max_state_violation"):
            a, b = getattr(res, f), ref[f]
            # barrier values and violations are differences of order-one terms (often 0):
            # relative to max(1, |b|)
            if (a is None) != (b is None) or (
                a is not None and not abs(a - b) <= RTOL * max(1.0, abs(b))
            ):
                why.append(f)
        if (res.failure is None) != (ref["failure"] is None) or (
            res.failure is not None
            and (res.failure["step"], str(res.failure["status"]))
            != (ref["failure"]["step"], ref["failure"]["status"])
        ):
            why.append("failure")
        if "states" in ref:
            for f in ("states", "inputs", "values", "stage_costs"):
                if not _close(getattr(res, f), ref[f]):
                    why.append(f)
        else:
            if not _close(res.states[:5], ref["first_states"]):
                why.append("first states")
            if not _close(res.states[-5:], ref["last_states"]):
                why.append("last states")
            for f, rows in (("first_inputs", res.inputs[:5]), ("last_inputs", res.inputs[-5:])):
                if not _close(rows, ref[f]):
                    why.append(f)
            dev = np.abs(res.inputs.sum(axis=0) - ref["inputs_sum"])
            if not np.all(dev <= RTOL * np.array(ref["inputs_abs_sum"])):
                why.append("inputs sum")
            for f, v in (("values", ref["values_sum"]), ("stage_costs", ref["stage_costs_sum"])):
                if not _close([np.nansum(getattr(res, f))], [v]):
                    why.append(f)
        if why:
            bad.append((i, why))
    assert not bad, bad[:10]


@pytest.mark.parametrize("solver", ["daqp", "qpmad"])
@pytest.mark.parametrize("policy", ["stop", "shifted"])
def test_lean_loop_equals_the_generic_loop_on_random_problems(solver, policy):
    """The lean stepper and the Solution-per-step loop give the same closed loops."""
    steps, stopped_later = 0, 0
    for seed in range(20):
        prob, x0 = random_constrained_problem(seed)
        a = simulate(ConstraintHorizonMPC.from_problem(prob, solver), x0, 120, 1e-9, policy)
        b = simulate(_Plain(ConstraintHorizonMPC.from_problem(prob, solver)), x0, 120, 1e-9, policy)
        _assert_same_loop(a, b)
        steps += a.T
        stopped_later += a.status == "infeasible" and a.T > 0
    assert steps > 200 and stopped_later  # not vacuous: loops ran, one failed on the way


def _forced(ctrl, fail_at):
    """Make the lean path's solver report INFEASIBLE at the given calls (from the next loop)."""
    kernel, calls = ctrl.closed_loop_stepper(), [0]
    run = kernel._run

    def failing():
        k, calls[0] = calls[0], calls[0] + 1
        code, fval, it, text = run()
        return (1, None, it, "forced") if k in fail_at else (code, fval, it, text)

    kernel._run = failing
    return ctrl


class _ForcedPlain(_Plain):
    """The generic path with the same forced failures (the solve's Solution is replaced)."""

    def __init__(self, ctrl, fail_at):
        super().__init__(ctrl)
        self.fail_at, self.calls = set(fail_at), 0

    def solve(self, x):
        k, self.calls = self.calls, self.calls + 1
        sol = self._c.solve(x)
        if k in self.fail_at:
            return chmpc.Solution(SolveStatus.INFEASIBLE, None, None, None, None, 0, 0.0, "", "")
        return sol


@pytest.mark.parametrize("solver", ["daqp", "qpmad"])
@pytest.mark.parametrize("fail_at", [{3, 4}, set(range(3, 1000))], ids=["two", "all-after-3"])
def test_shifted_policy_on_the_lean_path_uses_the_plan(paper_scenario, solver, fail_at):
    """Failed solves in the middle apply the next planned inputs, as on the generic path."""
    a = simulate(
        _forced(paper_scenario.controller(8, 3, solver), fail_at),
        paper_scenario.x0,
        300,
        on_infeasible="shifted",
    )
    b = simulate(
        _ForcedPlain(paper_scenario.controller(8, 3, solver), fail_at),
        paper_scenario.x0,
        300,
        on_infeasible="shifted",
    )
    _assert_same_loop(a, b)
    assert a.shifted[3] and a.shifted[4] and not a.shifted[:3].any()
    assert a.statuses[3] is SolveStatus.INFEASIBLE and np.isnan(a.values[3])
    if len(fail_at) > 2:  # the plan of step 2 is used up after N - 1 shifted steps
        assert a.status == "infeasible" and a.T == 3 + 8 - 1


@pytest.mark.parametrize("solver", ["daqp", "qpmad", "osqp", "piqp"])
def test_solve_many_equals_solve_state_by_state(paper_scenario, solver):
    states = paper_scenario.simulate(6, 3).states[:40]
    a = ConstraintHorizonMPC.from_problem(paper_scenario.make_problem(6, 3), solver)
    b = ConstraintHorizonMPC.from_problem(paper_scenario.make_problem(6, 3), solver)
    batch = a.solve_many(states)
    sols = [b.solve(x) for x in states]
    assert [s.status for s in sols] == list(batch.status)
    tol = 1e-12 if solver != "osqp" else 1e-9  # OSQP iterates: agreement to its precision
    assert _close(batch.value, [s.value for s in sols], tol)
    assert _close(batch.u, [s.u for s in sols], tol)


@pytest.mark.parametrize("solver", ["daqp", "qpmad"])
def test_solve_many_untimed_gives_the_same_numbers(paper_scenario, solver):
    """``timed=False`` leaves the clocks out (NaN times) and nothing else."""
    states = paper_scenario.simulate(6, 3).states[:30]
    a = ConstraintHorizonMPC.from_problem(paper_scenario.make_problem(6, 3), solver)
    b = ConstraintHorizonMPC.from_problem(paper_scenario.make_problem(6, 3), solver)
    timed, untimed = a.solve_many(states), b.solve_many(states, timed=False)
    assert timed.status == untimed.status
    np.testing.assert_array_equal(timed.value, untimed.value)
    np.testing.assert_array_equal(timed.u, untimed.u)
    np.testing.assert_array_equal(timed.iterations, untimed.iterations)
    assert np.isfinite(timed.solve_time).all() and (timed.solve_time > 0).all()
    assert np.isnan(untimed.solve_time).all()


def test_solve_many_marks_failures_with_nan(paper_scenario):
    ctrl = paper_scenario.controller(6, 3, "daqp")
    far = np.array([[-0.8, 0.6, -0.45, 0.65], [5.0, -5.0, 3.0, -3.0]])  # the second: infeasible
    batch = ctrl.solve_many(far)
    assert batch.status[0] is SolveStatus.OPTIMAL and batch.status[1] is SolveStatus.INFEASIBLE
    assert np.isfinite(batch.value[0]) and np.isnan(batch.value[1]) and np.isnan(batch.u[1]).all()
    with pytest.raises(ConfigurationError, match=r"^states: expected an array of shape"):
        ctrl.solve_many(np.zeros(4))


# ---------------------------------------------------------------------------------------------
# the condensed QP built by the recursion equals the dense formula
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(8))
def test_condensed_qp_equals_the_dense_formula(seed):
    rng = np.random.default_rng(seed)
    sysm = random_system(seed)
    n, m = sysm.n_x, sysm.n_u
    c = random_cost(seed, n, m, terminal=bool(seed % 2))
    R = c.R + 0.3 * np.ones((m, m)) if m > 1 else c.R  # a full R in some cases
    cost = QuadraticCost(c.Q, R, c.P)
    N = int(rng.integers(1, 12))
    qp = CondensedQP(MPCProblem(sysm, cost, None, N))
    Phi, Gamma = prediction_matrices(sysm.A, sysm.B, N)
    Qbar = np.kron(np.eye(N + 1), cost.Q)
    Qbar[N * n :, N * n :] = 0.0 if cost.P is None else cost.P
    H = 2.0 * (Gamma.T @ Qbar @ Gamma + np.kron(np.eye(N), cost.R))
    np.testing.assert_allclose(qp.H, H, rtol=0, atol=1e-12 * np.abs(H).max())
    np.testing.assert_allclose(
        qp.F, 2.0 * Gamma.T @ Qbar @ Phi, rtol=0, atol=1e-12 * np.abs(H).max()
    )
    np.testing.assert_allclose(qp.Y, Phi.T @ Qbar @ Phi, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(qp.H, qp.H.T)


def test_overflowing_prediction_is_one_error():
    A = np.diag([1e6, 1e6])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ConfigurationError, match=r"^A: the prediction over N = 80 steps"):
            ConstraintHorizonMPC(LinearSystem(A, np.eye(2)), QuadraticCost([1, 1], [1, 1]), N=80)


# ---------------------------------------------------------------------------------------------
# the solution check (issue 13)
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("solver", "options"),
    [("daqp", {"primal_tol": 1e3}), ("osqp", {"eps_abs": 1.0, "eps_rel": 1.0})],
)
def test_loose_solver_options_give_a_constraint_violation(paper_scenario, solver, options):
    prob = paper_scenario.problem
    ctrl = ConstraintHorizonMPC.from_problem(prob, solver, options)
    sol = ctrl.solve(paper_scenario.x0)
    assert sol.status is SolveStatus.CONSTRAINT_VIOLATION and sol.u is None
    assert "solution check" in sol.raw_status
    res = simulate(ctrl, paper_scenario.x0, 20, on_infeasible="stop")
    # a failed solve is not an infeasible problem, and a loop of 0 steps showed no safety
    assert res.status == "solver_failed" and res.failure["status"] is SolveStatus.CONSTRAINT_VIOLATION
    assert res.T == 0 and res.safe is False
    with pytest.raises(chmpc.InfeasibleError, match="constraint_violation"):
        simulate(ctrl, paper_scenario.x0, 20)
    # the default options pass the same check along the whole loop
    ok = simulate(ConstraintHorizonMPC.from_problem(prob, solver), paper_scenario.x0, 300)
    assert ok.T > 50 and all(s is SolveStatus.OPTIMAL for s in ok.statuses)


def test_check_catches_a_violating_or_nan_solution(paper_scenario):
    ctrl = paper_scenario.controller(6, 3, "daqp")
    assert ctrl.solve(paper_scenario.x0).ok
    kernel = ctrl.closed_loop_stepper()
    check = CondensedCheck(ctrl.qp)
    U = kernel.U.copy()
    assert kernel._check() == 0 and check.passes(paper_scenario.x0, U)
    kernel.U[3] = 2.0 + 10 * CHECK_TOL * 2  # beyond the input box |a| <= 2
    assert kernel._check() == 4 and not check.passes(paper_scenario.x0, kernel.U)
    kernel.U[:] = U
    kernel.U[0] = 1.9  # inside the box, but the first steps' CBF rows no longer hold
    assert (kernel._check() == 4) == (ctrl.qp.max_violation(paper_scenario.x0, kernel.U) > 1e-5)
    kernel.U[0] = np.nan
    assert kernel._check() == 3


def test_check_scale_follows_the_documented_rule():
    """A row a'U <= b passes up to CHECK_TOL * max(1, |a|_inf, |c|_inf, |b|)."""
    system = LinearSystem([[1.0]], [[1.0]])
    poly = StatePolytope([[1000.0]], [500.0])  # 1000 x(1) <= 500 (scale 1000)
    prob = MPCProblem(system, QuadraticCost([1.0], [1.0]), Constraints(state_polytopes=(poly,)), 2)
    qp = CondensedQP(prob)
    check = CondensedCheck(qp)
    x0 = np.array([0.0])
    # x(1) = u(0): 1000 u0 - 500 is the residual
    assert check.passes(x0, np.array([0.5 + 0.9e-6, 0.0]))  # residual 9e-4 <= 1e-6 * 1000
    assert not check.passes(x0, np.array([0.5 + 1.1e-6, 0.0]))


@pytest.mark.parametrize("solver", ["daqp", "qpmad"])
def test_box_check_allows_round_off_at_huge_states_only(solver):
    """The box's round-off allowance is ROUNDOFF * eps * |z_free|: nil at order one, not a pass."""
    ctrl = _unstabilisable(solver)
    check = CondensedCheck(ctrl.qp)
    eps = np.finfo(float).eps
    small, huge = np.array([1.0, 1.0]), np.array([4.7451e9, 2.8e-17])
    assert check.box_allowance(small) < 1e-10
    a = check.box_allowance(huge)
    z_free = np.linalg.solve(ctrl.qp.H, -ctrl.qp.Fp @ np.r_[1.0, huge])
    assert a == pytest.approx(ROUNDOFF * eps * np.abs(z_free).max(), rel=1e-6)
    U = np.full(ctrl.qp.n_var, -0.01)
    assert check.passes(huge, U - 0.5 * a)  # round-off of the size the solvers make: passes
    assert not check.passes(huge, U - 2 * a)  # beyond the allowance: a violation
    assert not check.passes(small, U - 2e-6)  # at order one the tolerance is 1e-6 as before
    assert check.codes(np.vstack([huge, huge]), np.vstack([U - 0.5 * a, U - 2 * a])).tolist() == [
        0,
        4,
    ]
    # the controller's solve at that state (where qpmad's bound is off by ~1e-6) is optimal
    sol = ctrl.solve(huge)
    assert sol.ok and np.all(np.abs(sol.inputs) <= 0.01 + a)


@pytest.mark.parametrize("seed", range(12))
def test_batch_check_equals_the_exact_check_row_by_row(seed):
    """``codes`` (one product over every residual, the exact check only where it fails) gives
    each row the code of the one-row check: 0 where ``violation <= CHECK_TOL``, 3 for NaN/inf, 4
    else, on solutions at, inside and beyond the box and the rows, at states of order one and
    huge (the magnitude-relative tolerance and the box's allowance)."""
    rng = np.random.default_rng(seed)
    prob, x0 = random_constrained_problem(seed)
    qp = CondensedQP(prob)
    check = CondensedCheck(qp)
    sol = ConstraintHorizonMPC.from_problem(prob).solve(x0)
    K, nv = 60, qp.n_var
    X = rng.normal(size=(K, prob.n_x)) * np.where(rng.random((K, 1)) < 0.2, 1e6, 1.0)
    Z = np.empty((K, nv))
    for k in range(K):
        z = np.linalg.solve(qp.H, -qp.Fp @ np.r_[1.0, X[k]])  # often beyond a bound
        kind = k % 6
        if kind == 1:  # at a bound
            z = np.clip(z, qp.lb, qp.ub)
        elif kind == 2:  # just beyond the box's threshold, or just inside it
            j = int(rng.integers(nv))
            z = np.clip(z, qp.lb, qp.ub)
            z[j] = qp.ub[j] + rng.choice([0.5, 2.0]) * CHECK_TOL * max(1.0, abs(qp.ub[j]))
        elif kind == 3:
            z[int(rng.integers(nv))] = rng.choice([np.nan, np.inf, -np.inf])
        elif kind == 4:
            z = np.zeros(nv)
        elif kind == 5 and sol.ok:  # an optimal solution: passes
            X[k], z = x0, sol.inputs.ravel()
        elif kind == 5:  # the origin, inside every constraint: passes
            X[k], z = 0.0, np.zeros(nv)
        Z[k] = z
    got = check.codes(X, Z)
    for k in range(K):
        v = check.violation(X[k], Z[k])
        want = 3 if not np.isfinite(Z[k]).all() else (0 if v <= CHECK_TOL else 4)
        assert got[k] == want, (k, v)
    assert {0, 3, 4} <= set(got.tolist())  # every outcome is exercised


@pytest.mark.parametrize("seed", range(6))
def test_batch_check_finds_nan_and_inf_without_a_box(seed):
    """Without an input box a NaN or an infinite entry still fails the one-product test, even
    where the product skips zero coefficients (as some BLAS do, so that ``0 * nan`` never
    appears): the guard rows ``+-sum(z) - inf`` have a coefficient on every entry.  Each entry
    NaN, +inf and -inf in turn: with the zero-skipping product the largest row is NaN or
    positive; a clean row passes; the batch's codes are those of the one-row check."""
    prob, x0 = random_constrained_problem(seed, with_box=False)
    qp = CondensedQP(prob)
    check = CondensedCheck(qp)
    assert not check.has_box
    nv, F = qp.n_var, check.F
    nt = F.shape[1] - nv

    def skipping_product(w):  # F @ w, leaving out every zero coefficient
        out = np.empty(F.shape[0])
        for i, row in enumerate(F):
            nz = np.flatnonzero(row)
            out[i] = np.sum(row[nz] * w[nz])
        return out

    sol = ConstraintHorizonMPC.from_problem(prob).solve(x0)
    if not sol.ok:  # without the box x0 may be infeasible; the origin is inside every row
        x0 = np.zeros_like(x0)
        sol = ConstraintHorizonMPC.from_problem(prob).solve(x0)
    theta = np.r_[1.0, x0]
    assert nt == theta.size
    assert sol.ok and qp.n_var == sol.inputs.size
    z_opt = np.asarray(sol.inputs, dtype=float).ravel()
    with np.errstate(invalid="ignore"):
        assert skipping_product(np.r_[theta, z_opt]).max() <= 0.0  # the optimum passes
        for j in range(nv):
            for bad in (np.nan, np.inf, -np.inf):
                z = z_opt.copy()
                z[j] = bad
                top = skipping_product(np.r_[theta, z]).max()
                assert not top <= 0.0, (j, bad, top)
    X = np.tile(x0, (3 * nv + 1, 1))
    Z = np.tile(z_opt, (3 * nv + 1, 1))
    for j in range(nv):
        Z[3 * j, j], Z[3 * j + 1, j], Z[3 * j + 2, j] = np.nan, np.inf, -np.inf
    got = check.codes(X, Z)
    assert got[:-1].tolist() == [3] * (3 * nv)
    assert got[-1] == 0


@pytest.mark.parametrize("seed", range(4))
def test_kept_row_buffers_change_no_number_and_alias_nothing(seed, monkeypatch):
    """A small batch's data product goes into a kept buffer whose row views the loop reads
    (:mod:`chmpc.linear.row_buffers`): the numbers are those of the batch that makes its views
    as it goes, bit for bit; what a batch returns is not overwritten by the next batch of the
    same layout; a thread keeps at most ``MAX_BUFFERS`` layouts."""
    from chmpc.linear import kernel as kernel_mod
    from chmpc.linear import row_buffers

    prob, x0 = random_constrained_problem(seed)
    rng = np.random.default_rng(seed)
    X = np.vstack([x0 * s for s in rng.uniform(0.2, 2.0, size=20)])
    Y = np.vstack([x0 * s for s in rng.uniform(0.2, 2.0, size=20)])
    kept = ConstraintHorizonMPC.from_problem(prob)._kernel
    first = kept.lean_many(X)
    saved = [None if a is None else a.copy() for a in first[:3]]
    kept.lean_many(Y)  # the same layout: the buffer is overwritten
    for a, b in zip(first[:3], saved, strict=True):
        if a is None:
            assert b is None
        else:
            np.testing.assert_array_equal(a, b)
    monkeypatch.setattr(kernel_mod, "MAX_ROWS", 0)  # every batch makes its own views
    plain = ConstraintHorizonMPC.from_problem(prob)._kernel.lean_many(X)
    for a, b in zip(first[:3], plain[:3], strict=True):
        if a is None:
            assert b is None
        else:
            np.testing.assert_array_equal(a, b)
    for w in range(row_buffers.MAX_BUFFERS + 5):
        row_buffers.row_buffer(3 + w, 1, 2)
    assert len(row_buffers._KEPT.by_layout) == row_buffers.MAX_BUFFERS
    buf = row_buffers.row_buffer(7, 2, 5)
    buf.data[0] = np.arange(7.0)
    assert buf.bupper_rows[0].tolist() == [0.0, 1.0]
    assert buf.f_rows[0].tolist() == [2.0, 3.0, 4.0]


@pytest.mark.parametrize("seed", range(6))
def test_lean_batch_equals_solve_many(seed):
    """``lean_many`` (the certificates' batch: codes ``None`` where all pass) gives the values,
    solutions and codes of ``solve_many``, bit for bit, from the same warm start."""
    prob, x0 = random_constrained_problem(seed)
    a, b = (ConstraintHorizonMPC.from_problem(prob) for _ in range(2))
    rng = np.random.default_rng(seed)
    X = np.vstack([x0 * s for s in rng.uniform(0.2, 3.0, size=12)])
    codes, values, Z, _, _ = a._kernel.solve_many(X, timed=False)
    lean, lv, lz, it, tm = b._kernel.lean_many(X)
    assert it is None and tm is None
    if lean is None:
        assert not codes.any()
    else:
        assert lean.tolist() == codes.tolist()
    np.testing.assert_array_equal(lv, values)
    np.testing.assert_array_equal(lz, Z)


# ---------------------------------------------------------------------------------------------
# closed loops: divergence, arguments, nothing measured (issue 13)
# ---------------------------------------------------------------------------------------------


def _unstabilisable(solver="daqp"):
    system = LinearSystem([[1.5, 0.0], [0.0, 0.5]], [[1.0], [0.0]])
    cons = Constraints(inputs=InputBox([-0.01], [0.01]))
    return ConstraintHorizonMPC(system, QuadraticCost([1.0, 1.0], [1.0]), cons, N=4, solver=solver)


@pytest.mark.parametrize("solver", ["daqp", "qpmad", "osqp"])
def test_a_diverging_loop_stops_with_a_status_and_no_warning(solver):
    ctrl = _unstabilisable(solver)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        res = simulate(ctrl, [1.0, 1.0], 300)
        plain = simulate(_Plain(_unstabilisable(solver)), [1.0, 1.0], 300)
    assert res.status == "diverged" and not res.converged
    k = res.failure["step"]
    assert res.T == k and res.failure["status"] == "diverged"
    bound = chmpc.control.stepper.divergence_bound(np.array([1.0, 1.0]))
    assert np.abs(res.states[k]).max() > bound >= np.abs(res.states[k - 1]).max()
    assert np.isfinite(res.J) and np.isfinite(res.states).all()
    assert (plain.status, plain.T, plain.failure["step"]) == (res.status, res.T, k)
    assert res.to_dict()["failure"]["status"] == "diverged"


@pytest.mark.parametrize("solver", ["daqp", "qpmad", "osqp"])
def test_a_diverged_loop_leaves_no_warm_start_behind(paper_scenario, solver):
    """After a loop that met a state of 1e199, the controller solves x(0) correctly again.

    (DAQP's working set from the solve at 1e199 gave "optimal" answers at x(0) that violated
    the constraints by 0.07, until the controller was reset.)
    """
    ctrl = paper_scenario.controller(6, 3, solver)
    x0 = paper_scenario.x0
    ref = ctrl.solve(x0)
    res = simulate(ctrl, x0, 50, plant=lambda x, u: x * 1e200, on_infeasible="stop")
    assert res.status == "diverged"
    again = ctrl.solve(x0)
    assert again.ok, again.raw_status
    np.testing.assert_allclose(again.u, ref.u, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("steps", [2 * 10**9, 10**12])
def test_a_step_limit_whose_records_cannot_fit_is_an_error_before_the_loop(paper_scenario, steps):
    ctrl = paper_scenario.controller(6, 3)
    with pytest.raises(ConfigurationError, match=r"^max_steps: .* GiB of records; at most \d+ fit"):
        simulate(ctrl, paper_scenario.x0, steps)


def test_a_huge_standard_deviation_is_an_error_not_an_overflow():
    from chmpc.model.disturbance import GaussianNoise

    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        with pytest.raises(ConfigurationError, match=r"^std: standard deviations must be at most"):
            GaussianNoise(std=[1e300, 0.0])


def test_simulate_names_a_wrong_controller():
    with pytest.raises(ConfigurationError, match=r"^controller: expected a controller.*dict"):
        simulate({"A": 1}, [0.0])
    with pytest.raises(ConfigurationError, match=r"^controller: .* without system, cost"):
        simulate(object(), [0.0])


def test_a_loop_that_never_ran_has_no_solve_time(paper_scenario):
    start = np.array([5.0, -5.0, 3.0, -3.0])  # infeasible at step 0
    for policy in ("stop", "shifted"):
        res = simulate(paper_scenario.controller(6, 3), start, 10, on_infeasible=policy)
        assert res.T == 0 and res.status == "infeasible"
        assert res.solve_time_median is None and res.solve_time_p90 is None
        doc = res.to_dict()
        assert doc["solve_time_median_s"] is None and doc["solve_time_p90_s"] is None


# ---------------------------------------------------------------------------------------------
# horizons and sizes (issue 13)
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("N", [10**9, 10**20])
def test_a_horizon_that_cannot_fit_is_an_error_before_building(N):
    system = LinearSystem([[1.0]], [[1.0]])
    with pytest.raises(ConfigurationError, match=rf"^N: a horizon of {N} steps needs about"):
        ConstraintHorizonMPC(system, QuadraticCost([1.0], [1.0]), N=N)
    with pytest.raises(ConfigurationError, match=r"^N: .* for the sparse QP"):
        ConstraintHorizonMPC(system, QuadraticCost([1.0], [1.0]), N=N, solver="osqp")


def test_long_horizons_get_the_sparse_qp_unless_a_solver_is_chosen(monkeypatch):
    monkeypatch.setattr(sizes, "CONDENSED_MAX_VARIABLES", 10)
    system = LinearSystem([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]])
    cost, cons = QuadraticCost([1.0, 1.0], [1.0]), Constraints(inputs=InputBox([-1.0], [1.0]))
    auto = ConstraintHorizonMPC(system, cost, cons, N=12)
    assert auto.solver == sizes.LONG_HORIZON_SOLVER == "piqp"
    assert "12 variables (> 10)" in auto.solver_note
    res = simulate(auto, [0.5, 0.0], 200)
    assert res.status == "ok" and res.extras["solver_note"] == auto.solver_note
    chosen = ConstraintHorizonMPC(system, cost, cons, N=12, solver="daqp")
    assert (chosen.solver, chosen.solver_note) == ("daqp", "")
    ref = simulate(chosen, [0.5, 0.0], 200)
    assert abs(res.J - ref.J) <= 1e-6 * ref.J  # the same closed loop (PIQP's precision)
    assert ConstraintHorizonMPC(system, cost, cons, N=8).solver == "daqp"


# ---------------------------------------------------------------------------------------------
# value functions at many states
# ---------------------------------------------------------------------------------------------


def test_evaluate_many_equals_evaluate_and_the_read_ahead(paper_scenario):
    ctrl = paper_scenario.controller(8, 4)
    X = paper_scenario.simulate(8, 4).states[:30]
    ns = [0, 4, 5, 6, 8]
    tab = ValueFunctionEvaluator(ctrl).evaluate_many(X, ns)
    single = ValueFunctionEvaluator(ctrl)  # copies: no read-ahead, one state at a time
    ahead = ValueFunctionEvaluator(ctrl)  # rows of X: read-ahead
    for k in range(len(X)):
        a, b, c = tab.at(k), single.evaluate(X[k].copy(), ns), ahead.evaluate(X[k], ns)
        for n in ns:
            assert a.status[n] is b.status[n] is c.status[n]
            assert _close([a.V[n], c.V[n]], [b.V[n], b.V[n]])
            assert _close([a.stage[n], c.stage[n]], [b.stage[n], b.stage[n]])
            if n:
                assert _close([a.mu[n], c.mu[n]], [b.mu[n], b.mu[n]])
    assert tab.ok and tab.solves == 4 * len(X)


def test_read_ahead_never_serves_stale_rows(paper_scenario):
    ctrl = paper_scenario.controller(6, 3)
    X = paper_scenario.simulate(6, 3).states[:10].copy()
    ev = ValueFunctionEvaluator(ctrl)
    first = ev.evaluate(X[2], [6])
    X[3] *= 0.5  # the caller changes a row that was read ahead
    changed = ev.evaluate(X[3], [6])
    fresh = ValueFunctionEvaluator(ctrl).evaluate(X[3].copy(), [6])
    assert _close([changed.V[6]], [fresh.V[6]]) and first.ok
    bad = X.copy()
    bad[5, 0] = np.nan  # an invalid later row: the valid row is still evaluated
    assert ValueFunctionEvaluator(ctrl).evaluate(bad[4], [6]).ok


# ---------------------------------------------------------------------------------------------
# the command line: one line and exit status 2 (issue 13)
# ---------------------------------------------------------------------------------------------

_TOML = """\
name = "tiny"
[system]
{system}
[cost]
Q = [1.0, 1.0]
R = [1.0]
[inputs]
lower = [{lower}]
upper = [{upper}]
[[barriers]]
name = "wall"
c = [1.0, 0.0]
d = 1.0
gamma = 0.5
[horizon]
N = 10
M = 3
[simulation]
x0 = [{x0}]
{extra}
"""
_SYSTEM = "A = [[1.0, 0.1], [0.0, 1.0]]\nB = [[0.005], [0.1]]\ndt = 0.1"


def _scenario(tmp_path, **kw) -> str:
    doc = {"system": _SYSTEM, "lower": "-1.0", "upper": "1.0", "x0": "0.5, 0.0", "extra": ""}
    doc.update(kw)
    path = tmp_path / "s.toml"
    path.write_text(_TOML.format(**doc))
    return str(path)


@pytest.mark.parametrize(
    ("kw", "argv", "message"),
    [
        ({"x0": "1e308, 0.0"}, [], r"simulation\.x0: an entry of magnitude 1e\+308"),
        ({"system": _SYSTEM.replace("[1.0, 0.1]", "[1e200, 0.1]")}, [], r"^chmpc: error: A: "),
        (
            {"system": "A = [[1e6, 0.0], [0.0, 1e6]]\nB = [[0.005], [0.1]]\ndt = 0.1"},
            ["-N", "80"],
            r"^chmpc: error: A: the prediction over N = 80 steps overflows",
        ),
        (
            {"system": "Ac = [[1e6, 0.0], [0.0, 1.0]]\nBc = [[0.0], [1.0]]\ndt = 0.1"},
            [],
            r"^chmpc: error: system\.Ac: exp\(Ac dt\) overflows",
        ),
        ({}, ["-N", "99999999999999999999"], r"^chmpc: error: N: a horizon of 9+ steps"),
        ({}, ["-N", "1000000000"], r"^chmpc: error: N: a horizon of 1000000000 steps"),
        ({"extra": "[solver]\nname = 'daqp'\noptions = { iter_limit = 1 }"}, [], r"max_iter"),
    ],
    ids=["x0-1e308", "A-1e200", "A-eig-1e6-N80", "Ac-huge", "N-beyond-int64", "N-1e9", "iter1"],
)
def test_cli_bad_models_are_one_line(tmp_path, capsys, kw, argv, message):
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        rc, out, err = run_cli(capsys, "simulate", _scenario(tmp_path, **kw), *argv)
    assert rc == 2 and err.count("\n") == 1 and "Warning" not in err
    assert err.startswith("chmpc: error: ")
    import re

    assert re.search(message, err), err


@pytest.mark.parametrize(
    ("kw", "check"),
    [
        ({"lower": "0.5", "upper": "0.5"}, lambda U: np.allclose(U, 0.5, rtol=0, atol=1e-12)),
        ({"lower": "-0.0"}, lambda U: np.all(U >= 0.0)),
        ({"system": "A = [[1.0, 0.1], [0.0, 1.0]]\nB = [[0.0], [0.0]]"}, lambda U: True),
    ],
    ids=["lower-equals-upper", "lower-minus-zero", "B-zero"],
)
def test_cli_valid_edge_models_run(tmp_path, capsys, kw, check):
    out_json = tmp_path / "r.json"
    rc, out, err = run_cli(
        capsys, "simulate", _scenario(tmp_path, **kw), "--steps", "20", "--json", out_json
    )
    assert rc == 0, err
    doc = json.loads(out_json.read_text())
    assert doc["steps"] == 20 and check(np.array(doc["inputs"]))


def test_cli_prints_a_dash_where_no_solve_time_was_measured(tmp_path, capsys):
    path = _scenario(tmp_path, x0="-0.9, -5.0", extra="")  # the wall cannot hold at step 0
    rc, out, err = run_cli(capsys, "simulate", path, "--on-infeasible", "stop")
    assert rc == 0, err
    assert "after 0 steps" in out and "solve time median -, p90 -" in out and "nan" not in out


def test_deferred_values_equal_and_survive_pickling(paper_scenario):
    """qpmad's values are computed when read; they equal DAQP's and pickle like any result."""
    import copy
    import pickle

    a = simulate(paper_scenario.controller(20, 5, "qpmad"), paper_scenario.x0, 300)
    b = simulate(paper_scenario.controller(20, 5, "daqp"), paper_scenario.x0, 300)
    assert isinstance(a, chmpc.ClosedLoopResult) and a.T == b.T
    again = pickle.loads(pickle.dumps(a))
    assert _close(again.values, b.values, 1e-9) and _close(a.values, b.values, 1e-9)
    assert a.open_loop_value == pytest.approx(a.values[0], rel=1e-12)
    assert _close(copy.deepcopy(a).values, a.values)
    import dataclasses

    assert _close(dataclasses.replace(a, J=0.0).values, a.values)


def test_scenarios_without_a_named_solver_let_chmpc_choose(monkeypatch, capsys):
    """A scenario file that names no solver takes the size rule (long horizons from the CLI)."""
    import tomllib

    from chmpc.scenarios import PythonScenario, load_scenario, scenario_from_dict

    monkeypatch.setattr(sizes, "CONDENSED_MAX_VARIABLES", 30)
    paper = load_scenario("paper")  # its file has no [solver] table
    assert paper.solver == "daqp" and not paper.solver_named
    assert paper.controller(15, 5).solver == "daqp"  # N m = 30 variables
    auto = paper.controller(16, 5)  # 32 variables
    assert auto.solver == "piqp" and "32 variables (> 30)" in auto.solver_note
    assert paper.controller(16, 5, "daqp").solver == "daqp"  # an explicit choice wins
    text = (Path(chmpc.__file__).parent / "scenarios" / "data" / "paper.toml").read_text()
    named = scenario_from_dict(tomllib.loads(text + '\n[solver]\nname = "daqp"\n'))
    assert named.solver_named and named.controller(16, 5).solver == "daqp"
    py = PythonScenario("p", paper.problem, paper.x0)
    assert not py.solver_named and py.controller(16, 5).solver == "piqp"
    chosen = PythonScenario("p", paper.problem, paper.x0, solver="qpmad")
    assert chosen.solver_named and chosen.controller(16, 5).solver == "qpmad"
    rc, out, _ = run_cli(capsys, "simulate", "paper", "-N", 16, "-M", 5, "--steps", 2)
    assert rc == 0 and "solver=piqp" in out and out.count("chosen for N = 16") == 1
    assert out.index("chosen for N = 16") < out.index("status")  # said before the loop runs
    argv = ("simulate", "paper", "-N", 16, "-M", 5, "--steps", 2, "--solver", "daqp")
    rc, out, _ = run_cli(capsys, *argv)
    assert rc == 0 and "solver=daqp" in out and "chosen for" not in out
