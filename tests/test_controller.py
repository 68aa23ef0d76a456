"""The controller's value V_N and first input against independent references.

* unconstrained problems: the finite-horizon Riccati recursion (exact);
* constrained problems: a CVXPY + Clarabel sparse formulation written from the conventions
  note (``helpers.RefMPC``), on seeded random systems and with Hypothesis on the paper system;
* M = N, constraints acting beyond M, per-group horizons;
* infeasible solves.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from helpers import (
    RefMPC,
    random_constrained_problem,
    random_cost,
    random_system,
    rel_err,
    riccati_value,
)
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

import chmpc
from chmpc import (
    AffineCBF,
    ConstraintHorizonMPC,
    Constraints,
    InputBox,
    MPCProblem,
    SolveStatus,
    StatePolytope,
)
from chmpc.errors import InfeasibleError

SOLVERS = ("daqp", "qpmad", "osqp")
TOL = {"daqp": 1e-9, "qpmad": 1e-9, "osqp": 1e-6}

# Regression: DAQPBackend used to pass an empty ``bupper`` (and, in reset, an empty
# ``sense``) to daqp when the problem has no input box and no general rows;
# ``daqp.Model.update`` then raised IndexError.  The "absent" Riccati cases and
# test_daqp_without_any_constraint catch it.

# Regression (fixed in ece09a2): the qpmad backend used to take qpmad's returned factor as
# L^-T, but qpmad leaves the plain factor L in H when a solve activates no constraint, so every
# later solve used a wrong Hessian.  The Riccati test below and the two qpmad tests catch it.

# Regression (robustness): the osqp backend (eps 1e-7, max_iter 1e5) used to stop at MAX_ITER
# on feasible, well-posed problems of the built-in paper scenario (N = 8, M = 2 at its step 1:
# both h2 CBF rows active with multipliers ~285 and ~119, and OSQP's adaptive rho stuck at
# 5.8 while its own estimate is 22.5, inside the 5x update tolerance).  The backend now
# retries once with OSQP's rho estimate and accepts only a verified solution.


def _box(m, kind):
    if kind == "huge":
        return InputBox([-1e6] * m, [1e6] * m)
    if kind == "infinite":
        return InputBox([-np.inf] * m, [np.inf] * m)
    return None


def _bound_params():
    out = []
    for solver in SOLVERS:
        for bounds in ("huge", "infinite", "absent"):
            out.append(pytest.param(solver, bounds, id=f"{solver}-{bounds}"))
    return out


# ---------------------------------------------------------------------------------------------
# 1. unconstrained: Riccati
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("solver", "bounds"), _bound_params())
@pytest.mark.parametrize("terminal", [False, True], ids=["noP", "P"])
@pytest.mark.parametrize("seed", range(4))
def test_unconstrained_value_equals_riccati(seed, terminal, solver, bounds):
    sysm = random_system(seed)
    cost = random_cost(seed, sysm.n_x, sysm.n_u, terminal=terminal)
    cons = Constraints(inputs=_box(sysm.n_u, bounds))
    rng = np.random.default_rng(seed + 1)
    for N in (1, 4, 11):
        mpc = ConstraintHorizonMPC(sysm, cost, cons, N=N, solver=solver)
        for _ in range(2):
            x0 = rng.normal(size=sysm.n_x) * 2.0
            V, u0 = riccati_value(sysm.A, sysm.B, cost.Q, cost.R, N, x0, cost.P)
            sol = mpc.solve(x0)
            assert sol.ok
            assert rel_err(sol.value, V) <= TOL[solver]
            np.testing.assert_allclose(
                sol.u, u0, rtol=0, atol=TOL[solver] * 10 * max(1, np.abs(u0).max())
            )
            # the plan is consistent with the dynamics and with the reported value
            X = sol.states
            np.testing.assert_allclose(X[0], x0, atol=1e-12)
            for i in range(N):
                np.testing.assert_allclose(
                    X[i + 1], sysm.A @ X[i] + sysm.B @ sol.inputs[i], atol=1e-9
                )
            direct = sum(cost.stage(X[i], sol.inputs[i]) for i in range(N)) + cost.terminal(X[N])
            assert rel_err(direct, sol.value) <= 1e-10


@pytest.mark.parametrize("solver", SOLVERS)
def test_M_zero_ignores_state_constraints_and_cbfs(solver):
    """With M = 0, state polytopes and CBFs (even violated ones) do not matter: Riccati again."""
    sysm = random_system(7, n=3, m=2)
    cost = random_cost(7, 3, 2)
    x0 = np.array([1.0, -2.0, 0.5])
    cons = Constraints(
        inputs=InputBox([-1e6, -1e6], [1e6, 1e6]),
        # x0 itself violates both; with M = 0 they must be ignored entirely
        state_polytopes=(StatePolytope(np.eye(3), [0.1, 0.1, 0.1], name="tight"),),
        barriers=(AffineCBF([1.0, 0.0, 0.0], -5.0, 0.5, name="far"),),
    )
    for N in (1, 6):
        mpc = ConstraintHorizonMPC(sysm, cost, cons, N=N, M=0, solver=solver)
        V, u0 = riccati_value(sysm.A, sysm.B, cost.Q, cost.R, N, x0)
        sol = mpc.solve(x0)
        assert sol.ok
        assert rel_err(sol.value, V) <= TOL[solver]
        np.testing.assert_allclose(sol.u, u0, atol=1e-6 * max(1, np.abs(u0).max()))
        # and the same groups with M = 1 make it infeasible: they are really there
        assert not ConstraintHorizonMPC(sysm, cost, cons, N=N, M=1, solver=solver).solve(x0).ok


def test_daqp_without_any_constraint():
    sysm = chmpc.double_integrator(1, 0.1)
    cost = chmpc.QuadraticCost([1.0, 1.0], [1.0])
    mpc = ConstraintHorizonMPC(sysm, cost, None, N=3, solver="daqp")
    sol = mpc.solve([1.0, 0.0])
    V, _ = riccati_value(sysm.A, sysm.B, cost.Q, cost.R, 3, np.array([1.0, 0.0]))
    assert rel_err(sol.value, V) <= 1e-9
    mpc.reset()  # no working set to clear: must not crash either
    assert rel_err(mpc.solve([1.0, 0.0]).value, V) <= 1e-9


@pytest.mark.parametrize("seed", range(4))
def test_qpmad_first_solve_equals_riccati(seed):
    """The first qpmad solve of a fresh controller is right."""
    sysm = random_system(seed)
    cost = random_cost(seed, sysm.n_x, sysm.n_u, terminal=True)
    cons = Constraints(inputs=_box(sysm.n_u, "huge"))
    x0 = np.random.default_rng(seed).normal(size=sysm.n_x)
    for N in (1, 4, 11):
        V, u0 = riccati_value(sysm.A, sysm.B, cost.Q, cost.R, N, x0, cost.P)
        sol = ConstraintHorizonMPC(sysm, cost, cons, N=N, solver="qpmad").solve(x0)
        assert rel_err(sol.value, V) <= 1e-9
        np.testing.assert_allclose(sol.u, u0, atol=1e-8 * max(1, np.abs(u0).max()))


def test_qpmad_second_solve_after_an_unconstrained_first_solve():
    sysm = chmpc.double_integrator(1, 0.2)
    cost = chmpc.QuadraticCost([1.0, 1.0], [1.0])
    cons = Constraints(inputs=InputBox([-1.0], [1.0]))
    mpc = ConstraintHorizonMPC(sysm, cost, cons, N=5, solver="qpmad")
    ref = ConstraintHorizonMPC(sysm, cost, cons, N=5, solver="daqp")
    small, large = np.array([0.01, 0.0]), np.array([5.0, 0.0])  # box inactive / active
    assert rel_err(mpc.solve(small).value, ref.solve(small).value) <= 1e-9
    assert rel_err(mpc.solve(large).value, ref.solve(large).value) <= 1e-9
    assert rel_err(mpc.solve(small).value, ref.solve(small).value) <= 1e-9


# ---------------------------------------------------------------------------------------------
# 2. constrained random problems against CVXPY + Clarabel
# ---------------------------------------------------------------------------------------------

SEEDS = range(30)


@functools.cache
def _case(seed):
    """(problem, x0, reference solution) for a seed (cached: used by several tests)."""
    problem, x0 = random_constrained_problem(seed)
    return problem, x0, RefMPC.from_problem(problem).solve(x0)


def _without(problem, *, box=False, polys=False, cbfs=False):
    c = problem.constraints
    cons = Constraints(
        None if box else c.inputs,
        c.input_polytopes,
        () if polys else c.state_polytopes,
        () if cbfs else c.barriers,
    )
    return MPCProblem(problem.system, problem.cost, cons, problem.N, problem.M)


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("seed", SEEDS)
def test_constrained_value_matches_cvxpy(seed, solver):
    problem, x0, ref = _case(seed)
    assert problem.M < problem.N
    sol = ConstraintHorizonMPC.from_problem(problem, solver).solve(x0)
    if not ref.ok:
        assert ref.status == "infeasible"
        assert sol.status is SolveStatus.INFEASIBLE
        assert sol.u is None and sol.value is None
        return
    assert sol.ok, sol.raw_status
    assert rel_err(sol.value, ref.value) <= 1e-6
    np.testing.assert_allclose(sol.inputs, ref.inputs, atol=1e-4 * max(1, np.abs(ref.inputs).max()))
    # the chmpc plan is feasible for the constraints as the conventions note states them
    X, U, c = sol.states, sol.inputs, problem.constraints
    tol = 1e-7
    assert (U >= c.inputs.lower - tol).all() and (U <= c.inputs.upper + tol).all()
    for poly, hor in zip(c.state_polytopes, problem.horizons, strict=False):
        assert (X[1 : hor + 1] @ poly.H.T <= poly.h + tol).all()
    for bar in c.barriers:
        h = X @ bar.c + bar.d
        assert (h[1 : problem.M + 1] >= (1 - bar.gamma) * h[: problem.M] - tol).all()


def test_random_cases_are_not_vacuous():
    """Most random cases are feasible, and every kind of constraint is active in some case."""
    feasible = active_cbf = active_poly = active_box = 0
    for seed in SEEDS:
        problem, x0, ref = _case(seed)
        if not ref.ok:
            continue
        feasible += 1
        for kind in ("box", "polys", "cbfs"):
            relaxed = RefMPC.from_problem(_without(problem, **{kind: True})).solve(x0)
            active = relaxed.value < ref.value * (1 - 1e-6)
            active_box += kind == "box" and active
            active_poly += kind == "polys" and active
            active_cbf += kind == "cbfs" and active
    assert feasible >= 10
    assert active_cbf >= 5
    assert active_poly >= 1
    assert active_box >= 1


@pytest.mark.parametrize("seed", range(12))
def test_random_group_horizons_match_cvxpy(seed):
    """Random per-group horizons (some beyond M, some 0), against the reference."""
    problem, x0, _ = _case(seed)
    rng = np.random.default_rng(seed + 77)
    c = problem.constraints
    N = problem.N
    polys = tuple(
        StatePolytope(p.H, p.h, horizon=int(rng.integers(0, N + 1)), name=p.name)
        for p in c.state_polytopes
    )
    bars = tuple(
        AffineCBF(b.c, b.d, b.gamma, horizon=None if j == 0 else int(rng.integers(0, N + 1)))
        for j, b in enumerate(c.barriers)
    )
    prob = MPCProblem(
        problem.system, problem.cost, Constraints(c.inputs, (), polys, bars), N, problem.M
    )
    ref = RefMPC.from_problem(prob).solve(x0)
    sol = ConstraintHorizonMPC.from_problem(prob).solve(x0)
    assert sol.ok == ref.ok
    if ref.ok:
        assert rel_err(sol.value, ref.value) <= 1e-6


# Hypothesis: the paper's system and constraints, random start, horizons and decay rates.
@settings(
    max_examples=25,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow],
)
@given(
    data=st.data(),
    N=st.integers(1, 10),
    gamma=st.sampled_from([0.2, 0.5, 0.8, 1.0]),
)
def test_paper_system_random_states_match_cvxpy(paper_problem, data, N, gamma):
    M = data.draw(st.integers(0, N), label="M")
    px = data.draw(st.floats(-1.5, 1.5), label="px")
    py = data.draw(st.floats(-1.0, 1.5), label="py")
    vx = data.draw(st.floats(-1.0, 1.0), label="vx")
    vy = data.draw(st.floats(-1.0, 1.0), label="vy")
    x0 = np.array([px, py, vx, vy])
    c = paper_problem.constraints
    bars = tuple(AffineCBF(b.c, b.d, gamma, name=b.name) for b in c.barriers)
    assume((x0 @ np.stack([b.c for b in bars], 1) + [b.d for b in bars] > 0).all())
    prob = MPCProblem(
        paper_problem.system,
        paper_problem.cost,
        Constraints(c.inputs, (), c.state_polytopes, bars),
        N,
        M,
    )
    ref = RefMPC.from_problem(prob).solve(x0)
    sol = ConstraintHorizonMPC.from_problem(prob).solve(x0)
    assert sol.ok == ref.ok
    event("feasible" if ref.ok else "infeasible")
    if ref.ok:
        assert rel_err(sol.value, ref.value) <= 1e-6
        np.testing.assert_allclose(sol.u, ref.inputs[0], atol=1e-5)


# ---------------------------------------------------------------------------------------------
# 3. M = N, constraints beyond M, per-group horizons
# ---------------------------------------------------------------------------------------------


def _fully_constrained_reference(problem: MPCProblem) -> RefMPC:
    """Every state group on x(1..N), every CBF condition for i = 0..N-1, written out."""
    c = problem.constraints
    N = problem.N
    s = problem.system
    return RefMPC(
        s.A,
        s.B,
        problem.cost.Q,
        problem.cost.R,
        N,
        problem.cost.P,
        (c.inputs.lower, c.inputs.upper),
        [(p.H, p.h, N) for p in c.state_polytopes],
        [(b.c, b.d, b.gamma, N) for b in c.barriers],
    )


@pytest.mark.parametrize("N", [3, 6, 10])
def test_M_equal_N_is_fully_constrained_mpc(paper_scenario, N):
    mpc = paper_scenario.controller(N=N, M=N)
    ref = _fully_constrained_reference(mpc.problem)
    x0s = [paper_scenario.x0, np.array([0.5, 0.3, 0.4, -0.8]), np.array([-1.0, 0.2, 0.0, 0.9])]
    for x0 in x0s:
        r = ref.solve(x0)
        sol = mpc.solve(x0)
        assert r.ok and sol.ok
        assert rel_err(sol.value, r.value) <= 1e-6
    # not vacuous: the constraints do bind at the paper's start (M = 0 gives a lower value)
    v_full = mpc.solve(paper_scenario.x0).value
    v_free = paper_scenario.controller(N=N, M=0).solve(paper_scenario.x0).value
    assert v_full > v_free * 1.5


@pytest.mark.parametrize("seed", range(10))
def test_M_equal_N_random_matches_fully_constrained(seed):
    problem, x0, _ = _case(seed)
    full = problem.with_horizons(M=problem.N)
    assert full.horizons == (problem.N,) * len(full.horizons)
    ref = _fully_constrained_reference(full).solve(x0)
    sol = ConstraintHorizonMPC.from_problem(full).solve(x0)
    assert sol.ok == ref.ok
    if ref.ok:
        assert rel_err(sol.value, ref.value) <= 1e-6


def _halfspace_cutting_only_after(X, M, rng):
    """A half-space a.x <= b that holds at x(1..M) of X but not at x(M+1)."""
    cands = [X[M + 1] - X[j] for j in range(0, M + 1)] + list(rng.normal(size=(200, X.shape[1])))
    for a in cands:
        inside = max(X[1 : M + 1] @ a)
        out = X[M + 1] @ a
        if out > inside + 1e-3:
            return a, 0.5 * (inside + out)
    raise AssertionError("no separating half-space found")  # pragma: no cover


@pytest.mark.parametrize(("N", "M"), [(10, 1), (10, 2), (6, 3), (20, 5)])
def test_constraint_beyond_M_changes_nothing(paper_scenario, N, M, rng):
    x0 = paper_scenario.x0
    base = paper_scenario.controller(N=N, M=M)
    sol = base.solve(x0)
    a, b = _halfspace_cutting_only_after(sol.states, M, rng)
    p = base.problem
    c = p.constraints
    extra = StatePolytope(a[None, :], [b], name="late")
    cons = Constraints(c.inputs, (), c.state_polytopes + (extra,), c.barriers)
    with_extra = ConstraintHorizonMPC(p.system, p.cost, cons, N=N, M=M).solve(x0)
    assert with_extra.ok
    assert rel_err(with_extra.value, sol.value) <= 1e-9
    np.testing.assert_allclose(with_extra.inputs, sol.inputs, atol=1e-7)
    # ... while the same half-space on one more state, or in the full problem, does cut:
    one_more = ConstraintHorizonMPC(
        p.system,
        p.cost,
        Constraints(
            c.inputs,
            (),
            c.state_polytopes + (StatePolytope(a[None, :], [b], horizon=M + 1),),
            c.barriers,
        ),
        N=N,
        M=M,
    ).solve(x0)
    assert one_more.value > sol.value * (1 + 1e-6)
    # in the fully constrained problem (every group on x(1..N)) the half-space cuts
    full_with = RefMPC.from_problem(MPCProblem(p.system, p.cost, cons, N, N)).solve(x0)
    full_without = RefMPC.from_problem(p.with_horizons(M=N)).solve(x0)
    assert full_without.ok
    assert not full_with.ok or full_with.value > full_without.value * (1 + 1e-6)


@pytest.mark.parametrize("k", [1, 2, 3])
def test_group_horizon_is_enforced_exactly(paper_problem, k):
    """h2 (active at the paper's start) with its own horizon k; others on M = 1 / own horizons."""
    x0 = np.array([-0.8, 0.6, -0.45, 0.65])
    c = paper_problem.constraints
    vel = c.state_polytopes[0]
    h1, h2 = c.barriers
    N = 10

    def build(kh2):
        cons = Constraints(
            c.inputs,
            (),
            (StatePolytope(vel.H, vel.h, horizon=4, name="velocity"),),
            (
                AffineCBF(h1.c, h1.d, h1.gamma, name="h1"),
                AffineCBF(h2.c, h2.d, h2.gamma, horizon=kh2, name="h2"),
            ),
        )
        return MPCProblem(paper_problem.system, paper_problem.cost, cons, N, 1)

    prob = build(k)
    assert prob.horizons == (4, 1, k)
    sol = ConstraintHorizonMPC.from_problem(prob).solve(x0)
    refs = {j: RefMPC.from_problem(build(j)).solve(x0).value for j in (k - 1, k, k + 1)}
    assert rel_err(sol.value, refs[k]) <= 1e-6
    # an off-by-one would be caught: the neighbouring horizons give other values
    assert abs(refs[k - 1] - refs[k]) > 1e-4 * refs[k]
    assert abs(refs[k + 1] - refs[k]) > 1e-6 * refs[k]


def test_polytope_group_horizon_is_enforced_exactly(paper_problem):
    """A state polytope px >= -0.9 (cut by the free motion) with its own horizon."""
    x0 = np.array([-0.8, 0.6, -0.45, 0.65])
    c = paper_problem.constraints
    N = 8

    def build(k):
        wall = StatePolytope([[-1.0, 0.0, 0.0, 0.0]], [0.9], horizon=k, name="wall")
        cons = Constraints(c.inputs, (), (wall,), ())
        return MPCProblem(paper_problem.system, paper_problem.cost, cons, N, 0)

    vals = {}
    for k in range(0, 6):
        ref = RefMPC.from_problem(build(k)).solve(x0)
        sol = ConstraintHorizonMPC.from_problem(build(k)).solve(x0)
        assert ref.ok and sol.ok
        assert rel_err(sol.value, ref.value) <= 1e-6
        vals[k] = ref.value
        assert (sol.states[1 : k + 1, 0] >= -0.9 - 1e-7).all()
    # the free motion crosses px = -0.9 at steps 2, 3, 4: each extra step changes the value
    for k in (2, 3, 4):
        assert vals[k] > vals[k - 1] * (1 + 1e-5)
    assert rel_err(vals[5], vals[4]) <= 1e-6


def test_tail_problem_horizons(paper_problem):
    """tail(n) puts each group on its first max(0, n - (N - M_g)) states (conventions note)."""
    c = paper_problem.constraints
    polys = (StatePolytope(c.state_polytopes[0].H, c.state_polytopes[0].h, horizon=7),)
    bars = (AffineCBF(c.barriers[0].c, 0.1, 0.8), AffineCBF(c.barriers[1].c, 1.6, 0.8, horizon=2))
    prob = MPCProblem(
        paper_problem.system, paper_problem.cost, Constraints(c.inputs, (), polys, bars), 10, 4
    )
    assert prob.horizons == (7, 4, 2)
    for n in range(1, 11):
        t = prob.tail(n)
        shift = 10 - n
        assert t.N == n
        assert t.M == max(0, 4 - shift)
        assert t.horizons == tuple(max(0, h - shift) for h in (7, 4, 2))
    assert prob.tail(10) is prob


# ---------------------------------------------------------------------------------------------
# infeasible solves
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("solver", SOLVERS)
def test_infeasible_solution_has_no_inputs(paper_scenario, solver):
    mpc = paper_scenario.controller(N=10, M=3, solver=solver)
    bad = np.array([-0.8, 0.6, -3.0, -3.0])
    sol = mpc.solve(bad)
    assert not sol.ok
    assert sol.status is SolveStatus.INFEASIBLE
    assert sol.u is None and sol.inputs is None and sol.states is None and sol.value is None
    with pytest.raises(InfeasibleError) as info:
        mpc(bad)
    assert info.value.status == "infeasible"
    np.testing.assert_array_equal(info.value.state, bad)
    assert "-3" in str(info.value)
    # a failed solve does not spoil the warm start: the next solve is right
    good = mpc.solve(paper_scenario.x0)
    cold = paper_scenario.controller(N=10, M=3, solver="daqp").solve(paper_scenario.x0)
    assert good.ok
    assert rel_err(good.value, cold.value) <= TOL[solver]
    np.testing.assert_allclose(mpc(paper_scenario.x0), cold.u, atol=1e-6)


@pytest.mark.parametrize("solver", SOLVERS)
def test_solvers_agree_along_a_closed_loop(paper_scenario, solver):
    """Warm-started solves along a trajectory equal cold daqp solves."""
    res = chmpc.simulate(
        paper_scenario.controller(N=8, M=2, solver="daqp"), paper_scenario.x0, max_steps=40
    )
    mpc = paper_scenario.controller(N=8, M=2, solver=solver)
    for k, x in enumerate(res.states[:-1]):
        sol = mpc.solve(x)
        assert sol.ok
        assert rel_err(sol.value, res.values[k]) <= TOL[solver]
        np.testing.assert_allclose(sol.u, res.inputs[k], atol=1e-5)


def test_osqp_solves_paper_state(paper_scenario):
    x = np.array([-0.85307335, 0.69256718, -0.08073345, 0.27567184])  # step 1 of N=8, M=2
    ref = paper_scenario.controller(N=8, M=2, solver="daqp").solve(x)
    assert ref.ok
    sol = paper_scenario.controller(N=8, M=2, solver="osqp").solve(x)
    assert sol.ok, sol.raw_status
    assert rel_err(sol.value, ref.value) <= 1e-6


# x(76) of the N = 6, M = 3 closed loop: a cold osqp solve needs about 92000 iterations.
PAPER_N6_M3_STEP76 = np.array([0.350219, -0.249467, -0.004869, -0.001491])


def test_osqp_retry_after_max_iter(paper_scenario):
    """With max_iter below what ADMM needs, the one retry (OSQP's rho estimate) solves it."""
    x = PAPER_N6_M3_STEP76
    ref = paper_scenario.controller(N=6, M=3, solver="daqp").solve(x)
    mpc = paper_scenario.controller(N=6, M=3, solver="osqp", solver_options={"max_iter": 50000})
    sol = mpc.solve(x)
    assert sol.ok, sol.raw_status
    assert "retried" in sol.raw_status and sol.raw_status.endswith("verified")
    assert sol.iterations > 50000  # both attempts are counted
    assert rel_err(sol.value, ref.value) <= 1e-6
    np.testing.assert_allclose(sol.u, ref.u, atol=1e-6)


def test_osqp_failed_retry_reports_max_iter(paper_scenario):
    """A retry that does not converge either is reported as it is, with no inputs."""
    mpc = paper_scenario.controller(N=6, M=3, solver="osqp", solver_options={"max_iter": 20000})
    sol = mpc.solve(PAPER_N6_M3_STEP76)
    assert sol.status is SolveStatus.MAX_ITER and sol.u is None and sol.value is None
    assert "retried" in sol.raw_status and sol.iterations == 40000


def test_osqp_verification_rejects_a_wrong_solution(paper_scenario):
    """The check behind an accepted retry: residuals of the sparse QP at the tolerance."""
    from chmpc.linear.backends.osqp import OSQPBackend

    x = PAPER_N6_M3_STEP76
    backend = OSQPBackend(paper_scenario.make_problem(6, 3))
    backend.solve(x)
    res = backend._prob.solve()  # warm: the solution again
    lo, hi = backend.qp.bounds(x)
    assert backend._verifies(res.x, res.y, lo, hi)
    z = res.x.copy()
    z[0] += 1e-5
    assert not backend._verifies(z, res.y, lo, hi)  # primal residual
    assert not backend._verifies(res.x, 1.001 * res.y, lo, hi)  # dual residual


def test_osqp_reset_is_a_cold_start(paper_scenario):
    x0 = paper_scenario.x0
    fresh = paper_scenario.controller(N=6, M=3, solver="osqp").solve(x0)
    mpc = paper_scenario.controller(N=6, M=3, solver="osqp", solver_options={"max_iter": 50000})
    cold = paper_scenario.controller(N=6, M=3, solver="osqp", solver_options={"max_iter": 50000})
    mpc.solve(PAPER_N6_M3_STEP76)  # a retry changes rho
    mpc.reset()
    assert mpc.solve(x0).iterations == cold.solve(x0).iterations
    assert rel_err(mpc.solve(x0).value, fresh.value) <= 1e-9


def test_osqp_agrees_with_daqp_along_random_closed_loops():
    """Warm-started osqp along daqp closed loops of the first five feasible random cases."""
    checked = 0
    for seed in SEEDS:
        problem, x0, ref = _case(seed)
        if not ref.ok:
            continue
        res = chmpc.simulate(
            ConstraintHorizonMPC.from_problem(problem), x0, max_steps=30, on_infeasible="stop"
        )
        mpc = ConstraintHorizonMPC.from_problem(problem, "osqp")
        for k in range(res.T):
            sol = mpc.solve(res.states[k])
            assert sol.ok, sol.raw_status
            assert rel_err(sol.value, res.values[k]) <= 1e-6
        checked += 1
        if checked == 5:
            break
    assert checked == 5


@pytest.mark.parametrize("solver", ["daqp", "qpmad", "osqp"])
def test_constraint_independent_of_the_inputs_decides_feasibility(solver):
    """A CBF row with c B = 0 at step 0 does not depend on U; DAQP drops such rows."""
    from chmpc import AffineCBF, ConstraintHorizonMPC, Constraints, LinearSystem, QuadraticCost

    system = LinearSystem(np.eye(2), [[0.0], [1.0]])
    cbf = AffineCBF([1.0, 0.0], 0.0, 0.5)  # h(x+) = x1 regardless of u
    ctrl = ConstraintHorizonMPC(
        system, QuadraticCost([1, 1], [1]), Constraints(barriers=[cbf]), 3, 1, solver=solver
    )
    assert ctrl.solve([1.0, 0.3]).ok  # h(x1) = 1 >= 0.5 h(x0)
    sol = ctrl.solve([-1.0, 0.3])  # h(x1) = -1 < 0.5 h(x0) = -0.5: infeasible whatever u
    assert sol.status is SolveStatus.INFEASIBLE and sol.u is None
    assert ctrl.solve([1.0, 0.3]).ok  # and the next solve is fine again
