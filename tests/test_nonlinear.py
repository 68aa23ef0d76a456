"""Tests of the nonlinear extension (``chmpc.nonlinear``, ``chmpc.scenarios.python_scenario``, the examples).

Ground truths:

* on linear systems with affine CBFs, the QP path (``ConstraintHorizonMPC`` with DAQP, itself
  tested against CVXPY + Clarabel and Riccati): V_N, the first input, the closed-loop cost and
  every value function V_n agree with the NLP path to 1e-6 relative (IPOPT at tol 1e-10);
* the conventions note: the CBF condition ``h(x(i+1)) >= (1-gamma) h(x(i))`` on the first M
  steps, which in closed loop (M >= 1) gives ``h(x(k+1)) >= (1-gamma) h(x(k))`` at every step;
* the Bellman recursion ``V_n(x) = l(x, mu_n(x)) + V_{n-1}(f(x, mu_n(x)))`` of the analysis;
* exact discretisations (RK4 is exact on the double integrator; SciPy's ``solve_ivp`` for a
  pendulum) and analytic Jacobians.
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from helpers import random_constrained_problem, random_cost

import chmpc
from chmpc import (
    AffineCBF,
    ConfigurationError,
    ConstraintHorizonMPC,
    Constraints,
    InfeasibleError,
    InputBox,
    QuadraticCost,
    SolveStatus,
    StatePolytope,
    double_integrator,
    simulate,
)
from chmpc.certificates.analysis import Certificate, analyze
from chmpc.certificates.value_functions import ValueFunctionEvaluator, value_functions
from chmpc.errors import ScenarioError
from chmpc.model.problem import MPCProblem
from chmpc.nonlinear import (
    NonlinearCBF,
    NonlinearConstraints,
    NonlinearCost,
    NonlinearMPC,
    NonlinearProblem,
    NonlinearSystem,
)
from chmpc.scenarios.python_scenario import PythonScenario, load_python_scenario

ca = pytest.importorskip(
    "casadi",
    reason="the nonlinear tests need CasADi: pip install -e '.[test-all]' (CI installs it)",
)

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
TIGHT = {"tol": 1e-10}
REL = 1e-6


def rel(a, b) -> float:
    return abs(a - b) / max(abs(b), 1e-12)


def urel(u, v) -> float:
    return float(np.abs(np.asarray(u) - np.asarray(v)).max() / max(np.abs(v).max(), 1e-9))


def example(name: str):
    return load_python_scenario(EXAMPLES / f"{name}.py")


def no_nan(res) -> None:
    for arr in (res.states, res.inputs, res.stage_costs, res.barrier_values):
        assert np.isfinite(arr).all()
    assert math.isfinite(res.J)


# ---------------------------------------------------------------------------------------------
# 1. the NLP path agrees with the QP path on linear problems with affine CBFs
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("N", [6, 8, 10])
def test_nlp_agrees_with_qp_on_the_paper_scenario(paper_scenario, N):
    prob = paper_scenario.make_problem(N, min(5, N))
    qp = ConstraintHorizonMPC.from_problem(prob, "daqp")
    nl = NonlinearMPC.from_problem(prob, solver_options=TIGHT)
    x0 = paper_scenario.x0
    a, b = qp.solve(x0), nl.solve(x0)
    assert a.ok and b.ok and b.status is SolveStatus.OPTIMAL
    assert rel(b.value, a.value) <= REL
    assert urel(b.u, a.u) <= REL
    assert b.states.shape == (N + 1, 4) and b.inputs.shape == (N, 2)
    np.testing.assert_allclose(b.states[0], x0)
    # the predicted states follow the dynamics
    A, B = prob.system.A, prob.system.B
    np.testing.assert_allclose(b.states[1:], b.states[:-1] @ A.T + b.inputs @ B.T, atol=1e-9)
    # closed loop: same inputs, states and cost
    ra = simulate(qp, x0, max_steps=60)
    rb = simulate(nl, x0, max_steps=60)
    assert (ra.T, ra.status) == (rb.T, rb.status)
    assert rel(rb.J, ra.J) <= REL
    assert rel(rb.open_loop_value, ra.open_loop_value) <= REL
    assert np.abs(rb.inputs - ra.inputs).max() <= REL * np.abs(ra.inputs).max()
    # the CBFs active: the QP's closed loop touches h1 = 0's decay bound
    assert rb.min_barrier >= -1e-6
    assert rb.max_state_violation <= 1e-6
    assert rb.barrier_names == ra.barrier_names
    assert rb.controller == f"NMPC-CBF N={N} M={min(5, N)}" and rb.solver == "ipopt"


def _random_cases(count, group_horizons=False):
    out, seed = [], 100
    while len(out) < count:
        prob, x0 = random_constrained_problem(seed)
        if group_horizons:
            rng = np.random.default_rng(seed)
            c = prob.constraints
            polys = tuple(
                replace(p, horizon=int(rng.integers(0, prob.N + 1))) for p in c.state_polytopes
            )
            bars = tuple(replace(b, horizon=int(rng.integers(1, prob.N + 1))) for b in c.barriers)
            prob = MPCProblem(
                prob.system,
                prob.cost,
                Constraints(c.inputs, c.input_polytopes, polys, bars),
                prob.N,
                prob.M,
            )
        if ConstraintHorizonMPC.from_problem(prob).solve(x0).ok:
            out.append((seed, prob, x0))
        seed += 1
    return out


@pytest.mark.parametrize("group_horizons", [False, True], ids=["common-M", "per-group"])
def test_nlp_agrees_with_qp_on_random_systems(group_horizons):
    for seed, prob, x0 in _random_cases(3, group_horizons):
        qp = ConstraintHorizonMPC.from_problem(prob, "daqp")
        nl = NonlinearMPC.from_problem(prob, solver_options=TIGHT)
        a, b = qp.solve(x0), nl.solve(x0)
        assert b.ok, (seed, b.raw_status)
        assert rel(b.value, a.value) <= REL, seed
        assert urel(b.u, a.u) <= REL, seed
        ra = simulate(qp, x0, max_steps=40, on_infeasible="stop")
        rb = simulate(nl, x0, max_steps=40, on_infeasible="stop")
        assert (ra.T, ra.status) == (rb.T, rb.status), seed
        assert rel(rb.J, ra.J) <= REL, seed
        # every value function, i.e. the tail problems follow the same conventions
        xs = [x0, ra.states[min(2, ra.T)]]
        for x in xs:
            va, vb = value_functions(qp, x), value_functions(nl, x)
            assert va.status == vb.status, seed
            for n in va.ns:
                if va.status.get(n, SolveStatus.OPTIMAL) is SolveStatus.OPTIMAL:
                    assert rel(vb.V[n], va.V[n]) <= REL or abs(vb.V[n] - va.V[n]) <= 1e-9


def test_nlp_agrees_with_qp_with_a_terminal_weight():
    seed, prob, x0 = _random_cases(1)[0]
    cost = random_cost(seed, prob.n_x, prob.n_u, terminal=True)
    prob = MPCProblem(prob.system, cost, prob.constraints, prob.N, prob.M)
    a = ConstraintHorizonMPC.from_problem(prob).solve(x0)
    b = NonlinearMPC.from_problem(prob, solver_options=TIGHT).solve(x0)
    assert a.ok and b.ok
    assert rel(b.value, a.value) <= REL and urel(b.u, a.u) <= REL


def test_general_casadi_cost_equals_the_quadratic_cost(paper_scenario):
    prob = paper_scenario.make_problem(6, 3)
    Q, R = prob.cost.Q, prob.cost.R
    cost = NonlinearCost(
        lambda x, u: ca.mtimes([x.T, ca.DM(Q), x]) + ca.mtimes([u.T, ca.DM(R), u]), n_x=4, n_u=2
    )
    nl = NonlinearProblem(prob.system, cost, prob.constraints, 6, 3)
    a = NonlinearMPC.from_problem(prob, solver_options=TIGHT).solve(paper_scenario.x0)
    b = NonlinearMPC.from_problem(nl, solver_options=TIGHT).solve(paper_scenario.x0)
    assert rel(b.value, a.value) <= 1e-9 and urel(b.u, a.u) <= 1e-7
    x, u = np.ones(4), np.array([0.5, -1.0])
    assert cost.stage(x, u) == pytest.approx(prob.cost.stage(x, u), rel=1e-14)
    assert cost.terminal(x) == 0.0


# ---------------------------------------------------------------------------------------------
# 2. nonlinear CBFs hold along closed loops of the examples
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def example_loops():
    out = {}
    for name, (N, M) in (("double_integrator_obstacles", (10, 3)), ("unicycle", (10, 3))):
        sc = example(name)
        ctrl = sc.controller(N, M, solver_options=TIGHT)
        res = simulate(ctrl, sc.x0, max_steps=sc.max_steps, tol=sc.tol)
        out[name] = (sc, ctrl, res)
    return out


@pytest.mark.parametrize("name", ["double_integrator_obstacles", "unicycle"])
def test_nonlinear_cbfs_hold_along_the_examples(example_loops, name):
    sc, ctrl, res = example_loops[name]
    assert res.status == "ok" and res.converged, (res.status, res.T)
    no_nan(res)
    H = res.barrier_values
    assert H.shape == (res.T + 1, len(sc.extras["obstacles"]))
    assert H.min() >= -1e-6 and res.min_barrier >= -1e-6
    # barrier values are the obstacle distances, written down here
    for j, (c, r) in enumerate(sc.extras["obstacles"]):
        d2 = (res.states[:, 0] - c[0]) ** 2 + (res.states[:, 1] - c[1]) ** 2 - r**2
        np.testing.assert_allclose(H[:, j], d2, rtol=1e-12, atol=1e-12)
    # M >= 1: the applied input satisfies the first CBF condition at every step
    gammas = np.array([b.gamma for b in ctrl.constraints.barriers])
    assert (H[1:] - (1 - gammas) * H[:-1]).min() >= -1e-6
    # the obstacles matter: without them the loop would cross one
    free = NonlinearMPC(ctrl.system, ctrl.cost, NonlinearConstraints(ctrl.constraints.inputs), 10)
    r0 = simulate(free, sc.x0, max_steps=sc.max_steps, tol=sc.tol)
    assert ctrl.constraints.barrier_values(r0.states).min() < -0.05
    if name == "double_integrator_obstacles":
        assert res.max_state_violation <= 1e-6
    sol = ctrl.solve(sc.x0)
    assert sol.info["ipopt_status"] == "Solve_Succeeded"
    assert sol.info["warm_start"] in ("cold", "previous") or sol.info["warm_start"].startswith(
        "shift"
    )


def test_closed_loop_warm_start_is_the_shifted_plan(example_loops):
    _, _, res = example_loops["unicycle"]
    kinds = [s["warm_start"] for s in res.step_info]
    assert kinds[0] == "cold" and set(kinds[1:]) == {"shift 1"}
    assert not any(s["retried_cold"] for s in res.step_info)
    # warm-started solves need fewer IPOPT iterations than the cold first one
    assert np.median(res.iterations[1:]) < res.iterations[0]


# ---------------------------------------------------------------------------------------------
# 3. analysis: Bellman identities and the certificate
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["double_integrator_obstacles", "unicycle"])
def test_bellman_identities_hold_within_the_nlp_tolerance(example_loops, name):
    sc, ctrl, res = example_loops[name]
    N = ctrl.N
    checked = 0
    for k in (0, res.T // 3, (2 * res.T) // 3):
        x = res.states[k]
        vf = value_functions(ctrl, x)
        assert vf.ok, vf.status
        assert vf.V[0] == 0.0 and vf.mu[0] is None
        assert vf.V[N] == pytest.approx(res.values[k], rel=1e-6)
        for n in range(1, N + 1):
            assert vf.V[n] >= vf.V[n - 1] - 1e-7 * abs(vf.V[n])
            u = vf.mu[n]
            assert np.all(u <= ctrl.constraints.inputs.upper + 1e-9)
            assert vf.stage[n] == pytest.approx(ctrl.cost.stage(x, u), rel=1e-12)
            x1 = ctrl.system.step(x, u)
            tail = value_functions(ctrl, x1, ns=[n - 1])
            assert tail.ok
            rhs = vf.stage[n] + tail.V[n - 1]
            assert abs(vf.V[n] - rhs) <= 1e-6 * max(abs(vf.V[n]), 1e-9), (k, n, vf.V[n], rhs)
            checked += 1
    assert checked == 3 * N


def test_analyze_gives_a_certificate_for_a_nonlinear_loop(example_loops):
    sc, ctrl, res = example_loops["unicycle"]
    cert = analyze(ctrl, res)
    assert isinstance(cert, Certificate)
    assert (cert.N, cert.M, cert.samples) == (ctrl.N, ctrl.M, "proof")
    assert cert.beta_matrix.shape == (cert.M_eff + 1, res.T)
    assert cert.beta is not None and math.isfinite(cert.beta)
    assert cert.J == res.J and cert.V_N0 == res.open_loop_value
    # no closed form near the origin on the NLP path: such entries are uncovered, and then
    # the theorem is not claimed
    if cert.uncovered:
        assert not cert.theorem_applies and "could not be checked" in cert.bound_reason
    assert cert.a_posteriori is not None and cert.bracket is not None
    json.dumps(cert.to_dict(), allow_nan=False)
    pred = analyze(ctrl, res, samples="predicted")
    assert pred.predicted_states.shape[1] == 3
    # the trajectory-only estimate too
    assert analyze(ctrl, res, samples="trajectory").beta == pytest.approx(pred.beta_trajectory)


def test_certificate_of_the_nlp_path_equals_the_qp_path(paper_scenario):
    prob = paper_scenario.make_problem(6, 3)
    qp = ConstraintHorizonMPC.from_problem(prob)
    nl = NonlinearMPC.from_problem(prob, solver_options=TIGHT)
    ra = simulate(qp, paper_scenario.x0, max_steps=25)
    rb = simulate(nl, paper_scenario.x0, max_steps=25)
    ca_, cb = analyze(qp, ra, samples="trajectory"), analyze(nl, rb, samples="trajectory")
    fa, fb = np.isfinite(ca_.beta_matrix), np.isfinite(cb.beta_matrix)
    assert (fa == fb).all()
    np.testing.assert_allclose(cb.beta_matrix[fb], ca_.beta_matrix[fa], rtol=1e-5, atol=1e-6)
    assert cb.beta == pytest.approx(ca_.beta, rel=1e-5)
    # the default certificates too: the proof set's beta and alpha, the a-posteriori alpha
    # and the bracket's V_N^full (the same problems, solved by IPOPT instead of DAQP)
    pa, pb = analyze(qp, ra), analyze(nl, rb)
    assert (pa.M_eff, pa.samples) == (pb.M_eff, pb.samples) == (pa.M_eff, "proof")
    assert pb.beta == pytest.approx(pa.beta, rel=1e-5)
    assert pb.alpha == pytest.approx(pa.alpha, rel=1e-5, abs=1e-6)
    assert pb.a_posteriori.alpha == pytest.approx(pa.a_posteriori.alpha, rel=1e-5, abs=1e-6)
    assert pb.bracket.V_full == pytest.approx(pa.bracket.V_full, rel=1e-6)
    assert pb.bracket.applies == pa.bracket.applies
    # summary(): the NLP path's table marks what assumes IPOPT's optima are global (issue 20)
    assert "IPOPT found are global" in pb.summary() and "IPOPT" not in pa.summary()


def test_value_function_evaluator_builds_each_tail_once(example_loops):
    _, ctrl, res = example_loops["double_integrator_obstacles"]
    ev = ValueFunctionEvaluator(ctrl)
    assert ev.problem is ctrl.problem and ev.solver == "ipopt"
    t3 = ev.tail(3)
    assert ev.tail(3) is t3 and isinstance(t3, NonlinearMPC)
    assert (t3.N, t3.M) == (3, max(0, ctrl.M - (ctrl.N - 3)))
    assert t3.solver_options == ctrl.solver_options


# ---------------------------------------------------------------------------------------------
# 4. an IPOPT failure is a status, handled by the policy; never a crash or a NaN
# ---------------------------------------------------------------------------------------------


def _di_problem(N=8, M=4, **kw):
    sysm = NonlinearSystem.linear(double_integrator(2, dt=0.2))
    obst = NonlinearCBF.circle((-1.0, 0.0), 0.4, kw.pop("gamma", 0.5), n_x=4, name="obs")
    cons = NonlinearConstraints(InputBox([-2, -2], [2, 2]), barriers=[obst])
    return NonlinearProblem(sysm, QuadraticCost([1, 1, 1, 1], [1, 1]), cons, N, M)


def _check_failed(sol, statuses):
    assert not sol.ok and sol.status in statuses, (sol.status, sol.raw_status)
    assert sol.u is None and sol.inputs is None and sol.states is None and sol.value is None
    assert isinstance(sol.raw_status, str) and sol.raw_status


@pytest.mark.parametrize("policy", ["raise", "stop", "shifted"])
def test_max_iter_is_a_status_handled_by_each_policy(policy):
    ctrl = NonlinearMPC.from_problem(_di_problem(), solver_options={"max_iter": 1})
    x0 = [-2.0, 0.1, 0.0, 0.0]
    sol = ctrl.solve(x0)
    _check_failed(sol, {SolveStatus.MAX_ITER})
    assert "Maximum_Iterations_Exceeded" in sol.raw_status
    if policy == "raise":
        with pytest.raises(InfeasibleError) as ei:
            simulate(ctrl, x0, on_infeasible=policy)
        assert ei.value.step == 0 and ei.value.status == "max_iter"
        with pytest.raises(InfeasibleError):
            ctrl(x0)
        return
    res = simulate(ctrl, x0, on_infeasible=policy)
    assert res.status == "solver_failed" and res.T == 0 and res.open_loop_value is None
    assert res.failure["status"] is SolveStatus.MAX_ITER and res.safe is False
    no_nan(res)
    json.dumps(res.to_dict(), allow_nan=False)


def test_an_infeasible_start_is_a_status():
    # inside the obstacle with the distance constraint (gamma = 1) on every step: x(1) cannot
    # leave the disc under the input bound
    ctrl = NonlinearMPC.from_problem(_di_problem(N=6, M=6, gamma=1.0))
    x0 = [-1.0, 0.01, 0.0, 0.0]
    _check_failed(ctrl.solve(x0), {SolveStatus.INFEASIBLE})
    res = simulate(ctrl, x0, on_infeasible="stop")
    assert res.status == "infeasible" and res.failure["step"] == 0
    no_nan(res)
    with pytest.raises(InfeasibleError, match="solve failed at step 0"):
        simulate(ctrl, x0)
    # a start outside works, and the controller recovers (cold start after the failure)
    assert ctrl.solve([-2.0, 0.2, 0.0, 0.0]).ok
    # an infeasible linear state constraint: px(1) <= -1 from rest at the origin
    wall = StatePolytope([[1.0, 0, 0, 0]], [-1.0], name="wall")
    cons = NonlinearConstraints(InputBox([-2, -2], [2, 2]), state_polytopes=[wall])
    c2 = NonlinearMPC(ctrl.system, ctrl.cost, cons, 6, 6)
    _check_failed(c2.solve(np.zeros(4)), {SolveStatus.INFEASIBLE})
    # the same wall outside the constraint horizon (M = 0) is no constraint at all
    assert NonlinearMPC(ctrl.system, ctrl.cost, cons, 6, 0).solve(np.zeros(4)).ok


def test_an_exception_inside_the_solver_mid_loop_is_handled_by_the_shifted_policy(monkeypatch):
    ctrl = NonlinearMPC.from_problem(_di_problem())
    x0 = np.array([-2.0, 0.1, 0.0, 0.0])
    calls = {"n": 0}
    real = ctrl._call

    def flaky(x, w0, lx0, lg0):
        calls["n"] += 1
        if 3 <= calls["n"] <= 4:  # the warm-started call at step 2 and its cold retry
            raise RuntimeError("simulated CasADi failure")
        return real(x, w0, lx0, lg0)

    def raising(x, w0, lx0, lg0):  # ``_call`` itself catches; emulate the solver raising
        try:
            return flaky(x, w0, lx0, lg0)
        except RuntimeError as exc:
            return None, f"RuntimeError: {exc}", {}

    monkeypatch.setattr(ctrl, "_call", raising)
    res = simulate(ctrl, x0, max_steps=6, on_infeasible="shifted")
    assert res.shifted.tolist() == [False, False, True, False, False, False]
    assert res.statuses[2] is SolveStatus.NUMERICAL_ERROR
    assert np.isnan(res.values[2]) and np.isfinite(np.delete(res.values, 2)).all()
    no_nan(res)


def test_solver_exceptions_are_caught():
    ctrl = NonlinearMPC.from_problem(_di_problem())

    class Broken:
        def call(self, args):
            raise RuntimeError("boom")

        def stats(self):  # pragma: no cover - not reached
            return {}

    ctrl._solver = ctrl._warm_solver = Broken()
    sol = ctrl.solve([-2.0, 0.1, 0.0, 0.0])
    _check_failed(sol, {SolveStatus.NUMERICAL_ERROR})
    assert "boom" in sol.raw_status


def test_nan_in_the_dynamics_is_a_numerical_error_not_a_nan():
    # sqrt of a negative number: IPOPT meets an invalid number at the start
    sysm = NonlinearSystem(lambda x, u: x + 0.1 * u + ca.sqrt(x - 10.0), n_x=1, n_u=1)
    ctrl = NonlinearMPC(sysm, QuadraticCost([1.0], [1.0]), N=3)
    sol = ctrl.solve([1.0])
    _check_failed(sol, {SolveStatus.NUMERICAL_ERROR, SolveStatus.INFEASIBLE})
    res = simulate(ctrl, [1.0], on_infeasible="stop")
    expected = "infeasible" if res.failure["status"] is SolveStatus.INFEASIBLE else "solver_failed"
    assert res.status == expected and res.T == 0
    no_nan(res)


def test_an_unavailable_linear_solver_is_a_status():
    ctrl = NonlinearMPC.from_problem(_di_problem(), solver_options={"linear_solver": "ma27"})
    sol = ctrl.solve([-2.0, 0.1, 0.0, 0.0])
    if sol.ok:  # pragma: no cover - HSL is installed here
        pytest.skip("HSL's MA27 is available")
    _check_failed(sol, {SolveStatus.NUMERICAL_ERROR})
    assert sol.raw_status == "Invalid_Option" and sol.iterations == 0


def test_acceptable_level_policy():
    ctrl = NonlinearMPC.from_problem(_di_problem(), solver_options={"accept_acceptable": False})
    assert ctrl._status_of("Solved_To_Acceptable_Level") is SolveStatus.NUMERICAL_ERROR
    ctrl = NonlinearMPC.from_problem(_di_problem())
    assert ctrl._status_of("Solved_To_Acceptable_Level") is SolveStatus.OPTIMAL
    assert ctrl._status_of("Restoration_Failed") is SolveStatus.NUMERICAL_ERROR
    assert ctrl._status_of("Infeasible_Problem_Detected") is SolveStatus.INFEASIBLE
    assert ctrl._status_of("Maximum_CpuTime_Exceeded") is SolveStatus.MAX_ITER


# ---------------------------------------------------------------------------------------------
# 5. systems, barriers, problems, warm starts
# ---------------------------------------------------------------------------------------------


def test_rk4_is_exact_on_the_double_integrator_and_euler_is_not():
    ref = double_integrator(2, dt=0.3)

    def fc(x, u):
        return ca.vertcat(x[2], x[3], u[0], u[1])

    rk4 = NonlinearSystem.from_continuous(fc, 0.3, n_x=4, n_u=2, substeps=1)
    eul = NonlinearSystem.from_continuous(fc, 0.3, n_x=4, n_u=2, integrator="euler", substeps=3)
    rng = np.random.default_rng(0)
    for _ in range(5):
        x, u = rng.normal(size=4), rng.normal(size=2)
        np.testing.assert_allclose(rk4.step(x, u), ref.step(x, u), atol=1e-13)
        assert np.abs(eul.step(x, u) - ref.step(x, u)).max() > 1e-3
    assert rk4.discretization == "rk4, 1 substep of dt/1" and rk4.dt == 0.3
    assert "euler, 3 substeps" in repr(eul)


def test_rk4_substeps_converge_to_the_ode_solution():
    from scipy.integrate import solve_ivp

    def pend(x, u):
        return ca.vertcat(x[1], -9.81 * ca.sin(x[0]) - 0.1 * x[1] + u[0])

    x0, u0, dt = np.array([1.0, -0.5]), np.array([0.3]), 0.2
    exact = solve_ivp(
        lambda t, x: [x[1], -9.81 * np.sin(x[0]) - 0.1 * x[1] + u0[0]],
        (0, dt),
        x0,
        rtol=1e-12,
        atol=1e-12,
    ).y[:, -1]
    err = [
        np.abs(
            NonlinearSystem.from_continuous(pend, dt, n_x=2, n_u=1, substeps=k).step(x0, u0) - exact
        ).max()
        for k in (1, 2, 4)
    ]
    assert err[2] < 1e-5 and err[0] > err[1] > err[2]
    assert err[0] / err[1] > 10  # fourth order: about 16


def test_system_constructors_and_linearization():
    x, u = ca.SX.sym("x", 3), ca.SX.sym("u", 2)
    expr = x + 0.2 * ca.vertcat(u[0] * ca.cos(x[2]), u[0] * ca.sin(x[2]), u[1])
    s1 = NonlinearSystem.from_expression(x, u, expr, dt=0.2)
    s2 = NonlinearSystem(ca.Function("f", [x, u], [expr]))
    mx, mu = ca.MX.sym("x", 3), ca.MX.sym("u", 2)
    s3 = NonlinearSystem(
        ca.Function(
            "f",
            [mx, mu],
            [mx + 0.2 * ca.vertcat(mu[0] * ca.cos(mx[2]), mu[0] * ca.sin(mx[2]), mu[1])],
        )
    )
    xv, uv = np.array([0.3, -0.2, 0.7]), np.array([0.5, -0.4])
    for s in (s1, s2, s3):
        assert (s.n_x, s.n_u) == (3, 2)
        np.testing.assert_allclose(s1.step(xv, uv), s.step(xv, uv), atol=1e-15)
    lin = s1.linearize(xv, uv)
    A = np.eye(3)
    A[0, 2], A[1, 2] = -0.2 * 0.5 * np.sin(0.7), 0.2 * 0.5 * np.cos(0.7)
    B = 0.2 * np.array([[np.cos(0.7), 0], [np.sin(0.7), 0], [0, 1]])
    np.testing.assert_allclose(lin.A, A, atol=1e-14)
    np.testing.assert_allclose(lin.B, B, atol=1e-14)
    lsys = chmpc.LinearSystem(np.eye(2), np.ones((2, 1)), dt=0.1)
    wrapped = NonlinearSystem.linear(lsys)
    assert wrapped.dt == 0.1 and wrapped.discretization == "linear"
    np.testing.assert_allclose(wrapped.step(np.ones(2), np.ones(1)), [2.0, 2.0])
    np.testing.assert_allclose(np.asarray(wrapped.f([1, 1], [1])).ravel(), [2.0, 2.0])
    with pytest.raises(ConfigurationError, match="x0"):
        wrapped.check_state([1.0, np.nan])
    # an MX problem that cannot be expanded is built in MX and still solves
    ctrl = NonlinearMPC(s3, QuadraticCost([1, 1, 0.1], [1, 1]), N=4)
    assert ctrl.nlp_info.symbolic == "SX"  # expandable: expanded to SX
    assert ctrl.solve([0.5, 0.5, 0.0]).ok


def test_nonlinear_cbf_forms():
    x = ca.SX.sym("x", 4)
    e = (x[0] - 1) ** 2 + x[1] ** 2 - 0.25
    b1 = NonlinearCBF(e, 0.5, x=x, name="e")
    b2 = NonlinearCBF(lambda z: (z[0] - 1) ** 2 + z[1] ** 2 - 0.25, 0.5, n_x=4, name="c")
    b3 = NonlinearCBF.circle((1.0, 0.0), 0.5, 0.5, n_x=4, name="circle")
    b4 = NonlinearCBF(ca.Function("h", [x], [e]), 0.5, name="f.1")
    X = np.random.default_rng(1).normal(size=(7, 4))
    for b in (b1, b2, b3, b4):
        np.testing.assert_allclose(b.value(X), (X[:, 0] - 1) ** 2 + X[:, 1] ** 2 - 0.25)
        assert b.value(X[0]) == pytest.approx((X[0, 0] - 1) ** 2 + X[0, 1] ** 2 - 0.25)
        assert b.depends_on == (0, 1) and b.n_x == 4
    cons = NonlinearConstraints(
        barriers=[b1, AffineCBF([1, 0, 0, 0], 0.5, 1.0, name="lin")],
        state_polytopes=[StatePolytope([[1, 0, 0, 0]], [3.0])],
    )
    H = cons.barrier_values(X)
    assert H.shape == (7, 2)
    np.testing.assert_allclose(H[:, 1], X[:, 0] + 0.5)
    np.testing.assert_allclose(cons.state_violation(X), X[:, 0] - 3.0)
    assert NonlinearConstraints().barrier_values(X).shape == (7, 0)
    # tail problems move the horizons like the core
    prob = NonlinearProblem(_di_problem().system, QuadraticCost([1] * 4, [1, 1]), cons, 6, 4)
    core = MPCProblem(
        double_integrator(2, 0.2),
        QuadraticCost([1] * 4, [1, 1]),
        Constraints(
            state_polytopes=cons.state_polytopes,
            barriers=(cons.barriers[1], replace(cons.barriers[1], name="lin2")),
        ),
        6,
        4,
    )
    for n in range(1, 7):
        assert prob.tail(n).horizons == core.tail(n).horizons
        assert (prob.tail(n).N, prob.tail(n).M) == (core.tail(n).N, core.tail(n).M)
    assert prob.tail(6) is prob


def test_warm_start_choice_and_reset():
    ctrl = NonlinearMPC.from_problem(_di_problem())
    x0 = np.array([-2.0, 0.1, 0.0, 0.0])
    s0 = ctrl.solve(x0)
    assert s0.info["warm_start"] == "cold"
    assert ctrl.solve(x0).info["warm_start"] == "previous"
    s1 = ctrl.solve(s0.states[1])
    assert s1.info["warm_start"] == "shift 1"
    assert ctrl.solve(s1.states[3]).info["warm_start"] == "shift 3"
    ctrl.reset()
    assert ctrl.solve(x0).info["warm_start"] == "cold"
    c2 = NonlinearMPC.from_problem(_di_problem(), solver_options={"warm_start": "cold"})
    c2.solve(x0)
    assert c2.solve(s0.states[1]).info["warm_start"] == "cold"
    for opts in ({"warm_start": "previous"}, {"warm_start_duals": False}):
        c3 = NonlinearMPC.from_problem(_di_problem(), solver_options=opts)
        a = c3.solve(x0)
        b = c3.solve(a.states[1])
        assert b.ok and urel(b.u, s1.u) <= 1e-5
    assert ctrl.nlp_info.n_variables == 8 * 6 and ctrl.nlp_info.warm_build_time is not None


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"solver": "daqp"}, "solver: unknown NLP solver"),
        ({"solver_options": {"bogus_option": 1}}, "No such IPOPT option: bogus_option"),
        ({"solver_options": {"nlpsol": {"bogus": 1}}}, "Unknown option: bogus"),
        ({"solver_options": {"max_iter": -3}}, "solver_options"),
        ({"solver_options": {"warm_start": "sideways"}}, "solver_options.warm_start"),
        ({"solver_options": {"accept_acceptable": "yes"}}, "solver_options.accept_acceptable"),
        ({"solver_options": {"retry_cold": 1}}, "solver_options.retry_cold"),
        ({"solver_options": {"nlpsol": 3}}, "solver_options.nlpsol"),
        ({"solver_options": [1]}, "solver_options"),
        ({"M": 9}, "M: the constraint horizon"),
        ({"N": 0}, "N: must be >= 1"),
    ],
)
def test_controller_validation_errors_name_the_argument(kwargs, match):
    prob = _di_problem()
    args = {"N": prob.N, "M": prob.M, **kwargs}
    with pytest.raises(ConfigurationError, match=match):
        NonlinearMPC(prob.system, prob.cost, prob.constraints, **args)


@pytest.mark.filterwarnings("ignore::FutureWarning")  # np.linalg.inv on a CasADi symbol
def test_model_validation_errors_name_the_argument():
    x = ca.SX.sym("x", 2)
    with pytest.raises(ConfigurationError, match="f: a Python callable needs the dimensions"):
        NonlinearSystem(lambda x, u: x + u)
    with pytest.raises(ConfigurationError, match="f: its output has size 1"):
        NonlinearSystem(lambda x, u: x[0] + u, n_x=2, n_u=1)
    with pytest.raises(ConfigurationError, match="f: calling it on CasADi symbols failed"):
        NonlinearSystem(lambda x, u: np.linalg.inv(x), n_x=2, n_u=1)
    with pytest.raises(ConfigurationError, match="f: expected a casadi.Function"):
        NonlinearSystem(3.0)
    with pytest.raises(ConfigurationError, match="integrator"):
        NonlinearSystem.from_continuous(lambda x, u: u, 0.1, n_x=1, n_u=1, integrator="rk45")
    with pytest.raises(ConfigurationError, match="substeps"):
        NonlinearSystem.from_continuous(lambda x, u: u, 0.1, n_x=1, n_u=1, substeps=0)
    with pytest.raises(ConfigurationError, match="dt: must be positive"):
        NonlinearSystem.from_continuous(lambda x, u: u, -0.1, n_x=1, n_u=1)
    with pytest.raises(ConfigurationError, match="obs.gamma"):
        NonlinearCBF(x[0], 1.5, x=x, name="obs")
    with pytest.raises(ConfigurationError, match="obs.h: a CasADi expression needs its symbols"):
        NonlinearCBF(x[0], 0.5, name="obs")
    with pytest.raises(ConfigurationError, match="obs.radius"):
        NonlinearCBF.circle((0, 0), -1.0, 0.5, n_x=2, name="obs")
    with pytest.raises(ConfigurationError, match="obs.h: takes a state of size 2"):
        NonlinearProblem(
            _di_problem().system,
            QuadraticCost([1] * 4, [1, 1]),
            NonlinearConstraints(barriers=[NonlinearCBF(x[0], 0.5, x=x, name="obs")]),
            5,
        )
    with pytest.raises(ConfigurationError, match="R: the cost takes 1 inputs"):
        NonlinearProblem(_di_problem().system, QuadraticCost([1] * 4, [1]), None, 5)
    with pytest.raises(ConfigurationError, match="obs.horizon"):
        NonlinearProblem(
            _di_problem().system,
            QuadraticCost([1] * 4, [1, 1]),
            NonlinearConstraints(
                barriers=[NonlinearCBF.circle((0, 0), 1, 0.5, n_x=4, horizon=9, name="obs")]
            ),
            5,
        )
    with pytest.raises(ConfigurationError, match="barriers: duplicate name"):
        NonlinearConstraints(
            barriers=[
                NonlinearCBF(x[0], 0.5, x=x, name="a"),
                NonlinearCBF(x[1], 0.5, x=x, name="a"),
            ]
        )
    with pytest.raises(ConfigurationError, match="system: expected NonlinearSystem"):
        NonlinearProblem("sys", QuadraticCost([1], [1]))


# ---------------------------------------------------------------------------------------------
# 6. Python scenarios and the command line
# ---------------------------------------------------------------------------------------------


SCENARIO_ATTRS = (
    "name",
    "description",
    "problem",
    "x0",
    "max_steps",
    "tol",
    "on_infeasible",
    "solver",
    "solver_options",
    "state_names",
    "input_names",
    "source",
)


@pytest.mark.parametrize("name", ["double_integrator_obstacles", "unicycle"])
def test_python_scenarios_of_the_examples(name):
    sc = example(name)
    assert isinstance(sc, PythonScenario)
    for attr in SCENARIO_ATTRS:
        assert hasattr(sc, attr), attr
    assert sc.source.endswith(f"{name}.py") and sc.solver == "ipopt"
    assert isinstance(sc.problem, NonlinearProblem)
    assert len(sc.state_names) == sc.problem.n_x and len(sc.input_names) == sc.problem.n_u
    ctrl = sc.controller(8, 2)
    assert isinstance(ctrl, NonlinearMPC) and (ctrl.N, ctrl.M) == (8, 2)
    res = sc.simulate(8, 2, max_steps=5)
    assert res.T == 5 and res.status == "max_steps" and (res.N, res.M) == (8, 2)


def test_python_scenario_loader_errors(tmp_path):
    with pytest.raises(ScenarioError, match="file not found"):
        load_python_scenario(tmp_path / "missing.py")
    with pytest.raises(ScenarioError, match="not a Python file"):
        load_python_scenario(tmp_path / "x.toml")
    bad = tmp_path / "noscenario.py"
    bad.write_text("x = 1\n")
    with pytest.raises(ScenarioError, match="defines no function scenario"):
        load_python_scenario(bad)
    broken = tmp_path / "broken.py"
    broken.write_text("import not_a_module_anywhere\n")
    with pytest.raises(ScenarioError, match="importing .*broken.py failed"):
        load_python_scenario(broken)
    raising = tmp_path / "raising.py"
    raising.write_text("def scenario():\n    raise ValueError('nope')\n")
    with pytest.raises(ScenarioError, match="scenario\\(\\) failed .*nope"):
        load_python_scenario(raising)
    wrong = tmp_path / "wrong.py"
    wrong.write_text("def scenario():\n    return 3\n")
    with pytest.raises(ScenarioError, match="returned int"):
        load_python_scenario(wrong)
    badkey = tmp_path / "badkey.py"
    badkey.write_text(
        "from chmpc import double_integrator, QuadraticCost, MPCProblem\n"
        "def scenario():\n"
        "    p = MPCProblem(double_integrator(1), QuadraticCost([1, 1], [1]), N=5)\n"
        "    return {'name': 'lin', 'problem': p, 'x0': [1.0, 0.0], 'colour': 'red'}\n"
    )
    with pytest.raises(ScenarioError, match="colour: unknown key"):
        load_python_scenario(badkey)
    badx0 = tmp_path / "badx0.py"
    badx0.write_text(
        badkey.read_text().replace(", 'colour': 'red'", "").replace("[1.0, 0.0]", "[1.0]")
    )
    with pytest.raises(ScenarioError, match="badx0.py: x0: expected length 2"):
        load_python_scenario(badx0)
    good = tmp_path / "good.py"
    good.write_text(badx0.read_text().replace("[1.0]", "[1.0, 0.0]"))
    sc = load_python_scenario(good)
    # a linear problem from a Python file gets the QP controller
    assert sc.solver == "daqp" and isinstance(sc.controller(), ConstraintHorizonMPC)
    assert sc.simulate().status == "ok"
    assert "good.py" in sc.source


@pytest.fixture
def py_dispatch(monkeypatch):
    """The dispatch on '.py' that ``scenario.load_scenario`` is to get (until it is wired in)."""
    import chmpc.scenarios.loader as scen

    real = scen.load_scenario

    def load(spec):
        if str(spec).endswith(".py"):
            return load_python_scenario(spec)
        return real(spec)

    monkeypatch.setattr(scen, "load_scenario", load)


@pytest.mark.parametrize(
    ("body", "code"), [("import sys\nsys.exit(0)\n", "0"), ("raise SystemExit('bye')\n", "'bye'")]
)
def test_a_python_scenario_that_exits_is_an_error(tmp_path, capsys, body, code):
    from chmpc.cli import main

    p = tmp_path / "exits.py"
    p.write_text(body)
    rc = main(["simulate", str(p)])
    out, err = capsys.readouterr()
    assert rc == 2  # it exited 0 silently
    assert f"note: running the Python code of {p}" in out  # said before its code ran
    assert (
        err.strip()
        == f"chmpc: error: scenario: importing {p} called sys.exit({code}); a scenario file must define scenario() and not exit"
    )


def test_cli_simulate_and_analyze_a_python_scenario(py_dispatch, capsys):
    from chmpc.cli import main

    path = str(EXAMPLES / "unicycle.py")
    rc = main(["simulate", path, "-N", "10", "-M", "3", "--json", "-"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    doc = json.loads(out)
    assert doc["scenario"] == "unicycle" and doc["status"] == "ok"
    assert doc["solver"] == "ipopt" and doc["min_barrier"] >= -1e-6
    assert doc["barrier_names"] == ["obstacle1", "obstacle2"]
    rc = main(["analyze", path, "-N", "6", "-M", "2", "--samples", "trajectory"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert "beta =" in out and "alpha =" in out
    # the NLP path's certificates assume that IPOPT's local optima are global: marked so
    obstacles = str(EXAMPLES / "double_integrator_obstacles.py")
    rc = main(["analyze", obstacles])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert "certified*" in out and "* NLP path" in out and "IPOPT found are global" in out
    # there IPOPT's V_N^full(x0) is a local optimum above J: no bracket (it printed "holds yes")
    bracket = next(ln for ln in out.splitlines() if "bracket on the infinite-horizon" in ln)
    assert "not claimed" in bracket and "IPOPT found a local optimum" in bracket
    rc = main(["simulate", str(EXAMPLES / "missing.py")])
    _, err = capsys.readouterr()
    assert rc == 2 and "file not found" in err


def test_examples_run_as_scripts(tmp_path, monkeypatch):
    sys.path.insert(0, str(EXAMPLES))
    try:
        import double_integrator_obstacles as dio
    finally:
        sys.path.remove(str(EXAMPLES))
    sc = dio.scenario()
    res = [sc.simulate(8, M, max_steps=15) for M in (1, 3)]
    p = dio.figure(res, ["M=1", "M=3"], dio.OBSTACLES, tmp_path / "fig.png", "test")
    assert p.is_file() and p.stat().st_size > 10_000
