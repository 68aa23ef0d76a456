"""Tests of the CBF forms of issue 23 (``chmpc.model.cbf_forms``, ``docs/cbf_forms.md``).

Ground truths, computed here without chmpc code except for reading matrices off the objects:

* a relaxed-decay MPC written from its definition in CVXPY and solved by Clarabel: the lifted
  ``s_i = omega_i (1 - gamma) h(x(i))`` with ``h(x(i+1)) >= s_i >= 0`` and the penalty
  ``p (s_i - (1 - gamma) h(x(i)))^2``, against the condensed QP (DAQP) and the NLP (IPOPT);
* the literal penalty ``p (omega - 1)^2`` at ``i = 0`` (``M = 1``, where ``h(x(0))`` is a
  number and the problem is convex) in CVXPY, against the NLP;
* a higher-order MPC written from the cascade: ``psi_1(x) = h(A x) - (1 - gamma_1) h(x)`` (the
  successor of ``x`` under any input, since ``c B = 0``) and
  ``psi_1(x(i+1)) >= (1 - gamma_2) psi_1(x(i))``, in CVXPY, against the QP;
* safety invariants (Hypothesis): ``h >= 0`` along every closed loop and prediction from a
  safe start, for both forms.

The soundness family (a claimed certificate is never exceeded by the closed loop) is in
``tests/test_certificates.py`` (families "relaxed CBF" and "higher-order CBF").
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import cvxpy as cp
import numpy as np
import pytest
from helpers import CLARABEL_OPTS, random_certificate_case, with_cbf_form
from hypothesis import given, settings
from hypothesis import strategies as st

from chmpc import (
    AffineCBF,
    ConfigurationError,
    ConstraintHorizonMPC,
    Constraints,
    HigherOrderCBF,
    InputBox,
    LinearSystem,
    MPCProblem,
    QuadraticCost,
    RelaxedCBF,
    simulate,
)
from chmpc.certificates.scope import certificate_scope

ROOT = Path(__file__).resolve().parents[1]

PROPS = settings(max_examples=15, deadline=None, derandomize=True, database=None)
DT = 0.1
# a double integrator: exact ZOH (c B != 0 for a position barrier) and forward Euler (c B = 0)
A_DI = np.array([[1.0, DT], [0.0, 1.0]])
B_ZOH = np.array([[0.5 * DT**2], [DT]])
B_EULER = np.array([[0.0], [DT]])
COST = QuadraticCost(np.diag([1.0, 0.1]), np.array([[0.1]]))
BOX = InputBox([-2.0], [2.0])


def _problem(B, bar, N, M):
    return MPCProblem(LinearSystem(A_DI, B), COST, Constraints(inputs=BOX, barriers=(bar,)), N, M)


def _ref_mpc(prob, x0, rows):
    """CVXPY + Clarabel MPC of ``prob`` (input box, cost) with the barrier rows ``rows(X, U)``.

    ``rows`` returns ``(constraints, extra cost)``.  Returns ``(status, value, u(0))``.
    """
    A, B = prob.system.A, prob.system.B
    Q, R, N = prob.cost.Q, prob.cost.R, prob.N
    box = prob.constraints.inputs
    X = cp.Variable((N + 1, A.shape[0]))
    U = cp.Variable((N, B.shape[1]))
    cons = [X[0] == x0, U >= box.lower[None, :], U <= box.upper[None, :]]
    cons += [X[i + 1] == A @ X[i] + B @ U[i] for i in range(N)]
    obj = sum(cp.quad_form(X[i], Q) + cp.quad_form(U[i], R) for i in range(N))
    extra_cons, extra_cost = rows(X, U)
    pr = cp.Problem(cp.Minimize(obj + extra_cost), cons + extra_cons)
    pr.solve(solver=cp.CLARABEL, **CLARABEL_OPTS)
    if pr.status != cp.OPTIMAL:
        return pr.status, None, None
    return pr.status, float(pr.value), np.asarray(U.value[0])


def _relaxed_rows(bar, M):
    """The relaxed condition with the lifted variable and the scaled penalty, from the docs."""
    c, d, keep, p = bar.c, bar.d, 1.0 - bar.gamma, bar.penalty

    def rows(X, U):
        if M == 0:
            return [], 0.0
        S = cp.Variable(M)
        cons = [S >= 0] + [c @ X[i + 1] + d >= S[i] for i in range(M)]
        cost = sum(p * cp.square(S[i] - keep * (c @ X[i] + d)) for i in range(M))
        return cons, cost

    return rows


def _relaxed_case(seed):
    """A random problem of the certificate family with its barriers relaxed, and its start."""
    prob, x0 = random_certificate_case(seed, group_horizons=False, state_groups=True)
    bars = [b for b in prob.constraints.barriers]
    prob = with_cbf_form(prob, x0, seed, "relaxed CBF")
    return prob, x0, bars


# ---------------------------------------------------------------------------------------------
# relaxed decay rate
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [1, 5, 12, 33])
def test_relaxed_qp_equals_the_cvxpy_reference(seed):
    prob, x0, _ = _relaxed_case(seed)
    cons = prob.constraints
    (bar, *more) = cons.barriers
    M = prob.horizons[len(cons.state_polytopes)]
    prob = MPCProblem(prob.system, prob.cost, Constraints(cons.inputs, barriers=(bar,)), prob.N, M)
    sol = ConstraintHorizonMPC.from_problem(prob, solver="daqp").solve(x0)
    status, value, u0 = _ref_mpc(prob, x0, _relaxed_rows(bar, M))
    assert sol.ok == (status == cp.OPTIMAL)
    if sol.ok:
        assert sol.value == pytest.approx(value, rel=1e-6, abs=1e-8)
        np.testing.assert_allclose(sol.u, u0, atol=1e-5)


def _wall(cls=AffineCBF, **kw):
    """``h = 0.5 - p``: a wall ahead of a double integrator moving towards it at speed 2."""
    return cls(np.array([-1.0, 0.0]), 0.5, 0.1, name="wall", **kw)


X_FAST = np.array([-1.0, 2.0])


def test_relaxed_is_feasible_where_the_plain_dcbf_is_not():
    """At gamma = 0.1 the plain DCBF asks h to fall by 10 % a step at most: braking from speed
    2 with |a| <= 2 cannot; the relaxed form only asks h(x(i+1)) >= 0 and prices the rest."""
    for M in (1, 2, 4):
        plain = ConstraintHorizonMPC.from_problem(_problem(B_ZOH, _wall(), 8, M))
        relaxed = ConstraintHorizonMPC.from_problem(
            _problem(B_ZOH, _wall(RelaxedCBF, penalty=3.0), 8, M)
        )
        assert plain.solve(X_FAST).status.value == "infeasible"
        sol = relaxed.solve(X_FAST)
        assert sol.ok
        omega = sol.info["omega"]["wall"]
        assert omega.shape == (M,) and (omega >= -1e-9).all() and omega[0] < 0.99
    loop = simulate(relaxed, X_FAST, max_steps=150, on_infeasible="stop")
    assert loop.T > 0 and loop.status in ("ok", "max_steps")
    h = 0.5 - loop.states[: loop.T + 1, 0]
    assert h.min() >= -1e-7  # safety: h(x(0)) >= 0 keeps h >= 0


@PROPS
@given(seed=st.integers(0, 10**6))
def test_relaxed_keeps_every_predicted_and_closed_loop_state_safe(seed):
    """``h(x(0)) >= 0`` gives ``h >= 0`` at every constrained predicted state and along the loop."""
    prob, x0, _ = _relaxed_case(seed)
    ctrl = ConstraintHorizonMPC.from_problem(prob)
    sol = ctrl.solve(x0)
    if not sol.ok:
        return
    _, bh, _ = prob.constraints.split(prob.horizons)
    X = sol.states
    for b, hor in zip(prob.constraints.barriers, bh, strict=True):
        assert b.value(X[: hor + 1]).min() >= -1e-7
        om = sol.info["omega"].get(b.name, np.zeros(0))
        h = b.value(X[: hor + 1])
        # the literal condition with the reported omega: h(x(i+1)) >= omega (1 - gamma) h(x(i))
        ok = np.isfinite(om)
        lhs, rhs = h[1:][ok], (om * (1.0 - b.gamma) * h[:-1])[ok]
        assert (om[ok] >= -1e-7).all() and (lhs >= rhs - 1e-6 * (1 + abs(rhs))).all()
    loop = simulate(ctrl, x0, max_steps=60, on_infeasible="stop")
    H = prob.constraints.barrier_values(loop.states[: loop.T + 1])
    assert H.min(initial=0.0) >= -1e-7


def test_relaxed_forms_the_qp_cannot_carry_are_refused():
    for kw in (dict(omega="barrier"), dict(penalty_form="omega")):
        with pytest.raises(ConfigurationError, match="bilinear.*NonlinearMPC"):
            ConstraintHorizonMPC.from_problem(_problem(B_ZOH, _wall(RelaxedCBF, **kw), 6, 2))
    with pytest.raises(ConfigurationError, match="condensed QP only"):
        ConstraintHorizonMPC.from_problem(_problem(B_ZOH, _wall(RelaxedCBF), 6, 2), solver="osqp")
    with pytest.raises(ConfigurationError, match="already relaxed"):
        _wall(RelaxedCBF, soft={"l1": 1.0})
    with pytest.raises(ConfigurationError, match="gamma < 1"):
        RelaxedCBF(np.ones(2), 1.0, 1.0)
    with pytest.raises(ConfigurationError, match="penalty: must be > 0"):
        _wall(RelaxedCBF, penalty=0.0)


def test_scope_of_the_relaxed_forms():
    scope = certificate_scope(_problem(B_ZOH, _wall(RelaxedCBF), 6, 2))
    assert not scope.theorem1 and not scope.a_posteriori
    assert "V_inf counts the decay-rate penalty" in scope.bracket
    scope = certificate_scope(_problem(B_ZOH, _wall(RelaxedCBF, penalty_form="omega"), 6, 2))
    assert not scope.theorem1 and not scope.a_posteriori and scope.bracket
    scope = certificate_scope(_problem(B_ZOH, _wall(RelaxedCBF, omega="barrier"), 6, 2))
    assert scope.theorem1 and not scope.a_posteriori and scope.bracket
    assert "no input of one step" in scope.theorem1
    assert not certificate_scope(
        _problem(B_EULER, _wall(HigherOrderCBF, gammas=(0.3, 0.3)), 6, 2)
    ).any_refused


# ---------------------------------------------------------------------------------------------
# the NLP path (CasADi + IPOPT)
# ---------------------------------------------------------------------------------------------


def _nlp(prob):
    pytest.importorskip("casadi")
    from chmpc.nonlinear import NonlinearMPC

    return NonlinearMPC.from_problem(prob)


def test_nlp_scaled_form_equals_the_qp_and_the_reference():
    bar = _wall(RelaxedCBF, penalty=3.0)
    prob = _problem(B_ZOH, bar, 8, 4)
    qp = ConstraintHorizonMPC.from_problem(prob).solve(X_FAST)
    nl = _nlp(prob).solve(X_FAST)
    _, value, u0 = _ref_mpc(prob, X_FAST, _relaxed_rows(bar, 4))
    assert qp.value == pytest.approx(value, rel=1e-6)
    assert nl.value == pytest.approx(value, rel=1e-6)
    np.testing.assert_allclose(nl.u[0], u0, atol=1e-4)
    np.testing.assert_allclose(nl.info["omega"]["wall"], qp.info["omega"]["wall"], atol=1e-4)


@pytest.mark.parametrize("omega", ["step", "barrier"])
def test_nlp_literal_penalty_at_the_first_step_equals_the_reference(omega):
    """With M = 1 the literal form is convex: ``h(x(1)) >= omega (1-gamma) h(x(0))``, a number."""
    bar = _wall(RelaxedCBF, penalty=2.0, omega=omega, penalty_form="omega")
    prob = _problem(B_ZOH, bar, 6, 1)
    h0 = float(bar.value(X_FAST))

    def rows(X, U):
        w = cp.Variable()
        cons = [w >= 0, bar.c @ X[1] + bar.d >= w * (1.0 - bar.gamma) * h0]
        return cons, bar.penalty * cp.square(w - 1.0)

    _, value, u0 = _ref_mpc(prob, X_FAST, rows)
    sol = _nlp(prob).solve(X_FAST)
    assert sol.ok and sol.value == pytest.approx(value, rel=1e-6)
    np.testing.assert_allclose(sol.u[0], u0, atol=1e-4)


def test_nlp_omega_per_barrier_is_one_variable_and_keeps_safety():
    bar = _wall(RelaxedCBF, penalty=2.0, omega="barrier", penalty_form="omega")
    ctrl = _nlp(_problem(B_ZOH, bar, 8, 4))
    sol = ctrl.solve(X_FAST)
    assert sol.ok
    (om,) = sol.info["omega"]["wall"]
    h = bar.value(sol.states[:5])
    assert om >= -1e-8 and (h[1:] >= om * 0.9 * h[:-1] - 1e-6).all() and h.min() >= -1e-6


def test_nlp_literal_penalty_certificates_hold_along_the_loop():
    """omega per step with p (omega - 1)^2 (the NLP path): Theorem 1 (one bound per inequality)
    and the a-posteriori bound are claimed; their conclusions hold along the loop."""
    from chmpc.certificates import analyze

    dt = 0.2
    A = np.array([[1.0, dt], [0.0, 1.0]])
    system = LinearSystem(A, np.array([[0.5 * dt**2], [dt]]))
    bar = RelaxedCBF([1.0, 0.0], 0.3, 0.1, name="wall", penalty=2.0, penalty_form="omega")
    cons = Constraints(inputs=BOX, barriers=[bar])
    ctrl = _nlp(MPCProblem(system, COST, cons, 5, 3))
    x0 = np.array([0.5, -1.0])
    assert ctrl.solve(x0).info["omega"]["wall"].max() < 0.9  # the relaxation is used
    loop = simulate(ctrl, x0, max_steps=100, tol=1e-6, on_infeasible="stop")
    assert loop.status == "ok" and loop.min_barrier >= -1e-7
    cert = analyze(ctrl, loop, bracket=False)
    sharp, post = cert.per_inequality, cert.a_posteriori
    assert sharp.applies and post.applies
    for alpha in (sharp.alpha, post.alpha):
        assert alpha > 0 and alpha * loop.J <= loop.open_loop_value * (1 + 1e-9)
    V = loop.values  # V_N(x(k)), k = 0 .. T-1: the decrease the a-posteriori alpha claims
    slack = 1e-9 * (1 + np.abs(V[:-1]))
    assert (V[:-1] - V[1:] >= post.alpha * loop.stage_costs[:-1] - slack).all()


def test_nlp_refuses_the_higher_order_cbf():
    pytest.importorskip("casadi")
    with pytest.raises(ConfigurationError, match="QP path"):
        _nlp(_problem(B_EULER, _wall(HigherOrderCBF, gammas=(0.3, 0.3)), 6, 2))


# ---------------------------------------------------------------------------------------------
# higher-order DCBF
# ---------------------------------------------------------------------------------------------


def _hocbf_rows(bar, A, M):
    """``psi_1(x(i+1)) >= (1 - gamma_2) psi_1(x(i))`` with ``psi_1(x) = h(A x) - (1-g1) h(x)``."""
    g1, g2 = bar.gammas
    c, d = bar.c, bar.d

    def psi1(x):
        return (c @ (A @ x) + d) - (1.0 - g1) * (c @ x + d)

    def rows(X, U):
        return [psi1(X[i + 1]) >= (1.0 - g2) * psi1(X[i]) for i in range(M)], 0.0

    return rows


# seeds with a relative-degree-2 barrier: active at the optimum (4, 10, 15), inactive (1),
# and infeasible (3)
@pytest.mark.parametrize("seed", [1, 3, 4, 10, 15])
def test_higher_order_qp_equals_the_cvxpy_reference(seed):
    prob, x0 = random_certificate_case(seed, group_horizons=False, state_groups=True)
    prob = with_cbf_form(prob, x0, seed, "higher-order CBF")
    bar = prob.constraints.barriers[0]
    cons = Constraints(prob.constraints.inputs, barriers=(bar,))
    prob = MPCProblem(prob.system, prob.cost, cons, prob.N, prob.M)
    sol = ConstraintHorizonMPC.from_problem(prob).solve(x0)
    status, value, u0 = _ref_mpc(prob, x0, _hocbf_rows(bar, prob.system.A, prob.M))
    assert sol.ok == (status == cp.OPTIMAL)
    if sol.ok:
        assert sol.value == pytest.approx(value, rel=1e-6, abs=1e-8)
        np.testing.assert_allclose(sol.u, u0, atol=1e-5)


X_TOWARD = np.array([-1.5, 1.0])  # moving at speed 1 towards h = -0.3 - p (p <= -0.3)


def _beyond(cls=AffineCBF, **kw):
    """``h = -0.3 - p``: the wall lies between the start and the target (the origin)."""
    kw = {"gamma": 0.2, **kw} if cls is AffineCBF else kw
    return cls(np.array([-1.0, 0.0]), -0.3, name="wall", **kw)


def test_plain_dcbf_cannot_enforce_a_relative_degree_two_barrier():
    """With c B = 0 the plain condition at step 0 has no input in it: at M = 1 nothing the
    controller chooses is constrained, and the loop runs into a state where the condition
    fails whatever the input (infeasible); the cascade brakes in time and keeps h >= 0."""
    plain = ConstraintHorizonMPC.from_problem(_problem(B_EULER, _beyond(), 10, 1))
    assert plain.solve(X_TOWARD).ok
    loop = simulate(plain, X_TOWARD, max_steps=60, on_infeasible="stop")
    assert loop.status == "infeasible" and loop.T >= 1
    hocbf = _beyond(HigherOrderCBF, gammas=(0.2, 0.2))
    assert hocbf.admissible(A_DI, B_EULER, X_TOWARD)
    ctrl = ConstraintHorizonMPC.from_problem(_problem(B_EULER, hocbf, 10, 1))
    loop = simulate(ctrl, X_TOWARD, max_steps=60, on_infeasible="stop")
    assert loop.T == 60 and loop.status == "max_steps"
    psi = hocbf.psi_values(A_DI, B_EULER, loop.states[: loop.T + 1])
    assert psi.min() >= -1e-7  # h and psi_1 stay >= 0
    assert -0.3 - loop.states[-1, 0] == pytest.approx(0.0, abs=1e-2)  # it waits at the wall


@PROPS
@given(seed=st.integers(0, 10**6))
def test_higher_order_keeps_h_and_psi_nonnegative(seed):
    prob, x0 = random_certificate_case(seed, group_horizons=True, state_groups=True)
    prob = with_cbf_form(prob, x0, seed, "higher-order CBF")
    A, B = prob.system.A, prob.system.B
    _, bh, _ = prob.constraints.split(prob.horizons)
    if not any(h >= 1 for h in bh):
        return
    ctrl = ConstraintHorizonMPC.from_problem(prob)
    if not ctrl.solve(x0).ok:
        return
    loop = simulate(ctrl, x0, max_steps=60, on_infeasible="stop")
    for b, hor in zip(prob.constraints.barriers, bh, strict=True):
        if hor >= 1:
            psi = b.psi_values(A, B, loop.states[: loop.T + 1])
            assert psi.min() >= -1e-7 * (1 + np.abs(loop.states).max())


def test_higher_order_needs_its_relative_degree():
    with pytest.raises(ConfigurationError, match="relative degree is 1 < r = 2"):
        _problem(B_ZOH, _wall(HigherOrderCBF, gammas=(0.3, 0.3)), 6, 2)
    with pytest.raises(ConfigurationError, match="r >= 2 decay rates"):
        _wall(HigherOrderCBF, gammas=(0.3,))
    with pytest.raises(ConfigurationError, match="gamma_2 must satisfy"):
        _wall(HigherOrderCBF, gammas=(0.3, 1.5))
    bar = _wall(HigherOrderCBF, gammas=(0.2, 0.5))
    (c0, d0), (c1, d1) = bar.cascade(A_DI, B_EULER)
    x = np.array([0.3, -0.7])
    h = lambda z: c0 @ z + d0  # noqa: E731
    assert c1 @ x + d1 == pytest.approx(h(A_DI @ x) - 0.8 * h(x))


# ---------------------------------------------------------------------------------------------
# the example and the statements of docs/cbf_forms.md
# ---------------------------------------------------------------------------------------------


def _example():
    spec = importlib.util.spec_from_file_location(
        "cbf_forms_example", ROOT / "examples" / "cbf_forms.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_example_does_what_its_docstring_says():
    ex = _example()
    table = ex.relaxed_table()
    assert sorted(table) == [3, 4, 5, 6, 7, 8]
    for plain, relaxed in table.values():
        assert plain.status == "infeasible" and plain.T == 0  # at x(0), for every N
        assert relaxed.status in ("ok", "max_steps") and relaxed.min_barrier >= -1e-9
    assert [table[N][1].status for N in (5, 6, 7, 8)] == ["ok"] * 4
    plain, high, bar = ex.relative_degree_two()
    assert plain.status == "infeasible" and plain.T == 5  # "infeasible after five steps"
    assert high.status == "max_steps" and high.T == 60
    assert bar.psi_values(ex.A, ex.B_EULER, high.states).min() >= -1e-9


def test_relaxing_does_not_give_recursive_feasibility():
    """docs/cbf_forms.md: from x0 = [-1, 1], penalty 10, N = M = 2 the plain loop runs 300
    steps, the relaxed one is infeasible at step 15."""
    x0 = np.array([-1.0, 1.0])
    plain = simulate(
        ConstraintHorizonMPC.from_problem(_problem(B_ZOH, _wall(), 2, 2)),
        x0,
        300,
        on_infeasible="stop",
    )
    relaxed = simulate(
        ConstraintHorizonMPC.from_problem(_problem(B_ZOH, _wall(RelaxedCBF, penalty=10.0), 2, 2)),
        x0,
        300,
        on_infeasible="stop",
    )
    assert plain.status == "max_steps" and plain.T == 300
    assert relaxed.status == "infeasible" and relaxed.T == 15
    assert relaxed.min_barrier >= -1e-9  # infeasible, never unsafe


# ---------------------------------------------------------------------------------------------
# scenario files and sweeps
# ---------------------------------------------------------------------------------------------

SCENARIO = """
version = 2
name = "cbf-forms"
[system]
A = [[1.0, 0.1], [0.0, 1.0]]
B = [[0.0], [0.1]]
[cost]
Q = [[1.0, 0.0], [0.0, 0.1]]
R = [[0.1]]
[inputs]
lower = [-2.0]
upper = [2.0]
[[barriers]]
name = "floor"
form = "higher_order"
c = [-1.0, 0.0]
d = -0.3
gammas = [0.2, 0.2]
[[barriers]]
name = "ceiling"
form = "relaxed"
c = [1.0, 0.0]
d = 3.0
gamma = 0.5
penalty = 5.0
horizon = 2
[horizon]
N = 10
M = 1
[simulation]
x0 = [-1.5, 1.0]
max_steps = 40
"""

SWEEP = """
version = 1
name = "cbf-forms"
[scenario]
file = "cbf_forms.toml"
[grid]
N = [6, 10]
M = [1]
gamma = [0.2, 1.0]
[compute]
certificate = true
"""


def test_scenario_file_and_sweep_with_the_forms(tmp_path):
    from chmpc.baselines.mpc_variants import with_gamma
    from chmpc.certificates import analyze
    from chmpc.scenarios.loader import load_scenario
    from chmpc.studies.run import run_sweep
    from chmpc.studies.spec import load_sweep_spec

    (tmp_path / "cbf_forms.toml").write_text(SCENARIO)
    sc = load_scenario(str(tmp_path / "cbf_forms.toml"))
    floor, ceiling = sc.problem.constraints.barriers
    assert isinstance(floor, HigherOrderCBF) and floor.gammas == (0.2, 0.2)
    assert (
        isinstance(ceiling, RelaxedCBF) and ceiling.penalty == 5.0 and sc.problem.horizons == (1, 2)
    )
    (tmp_path / "sweep.toml").write_text(SWEEP)
    rep = run_sweep(
        load_sweep_spec(tmp_path / "sweep.toml"),
        tmp_path / "s.db",
        workers=1,
        progress=False,
        keep_results=True,
    )
    assert rep.points_computed == 4
    for r in rep.results:  # each point equals a fresh controller of the scenario at (N, M, gamma)
        cons = with_gamma(sc.problem.constraints, r.gamma)
        bars = cons.barriers
        assert bars[0].gammas == (r.gamma, r.gamma)
        assert isinstance(bars[1], RelaxedCBF) == (r.gamma < 1.0)
        prob = MPCProblem(sc.problem.system, sc.problem.cost, cons, r.N, r.M)
        ctrl = ConstraintHorizonMPC.from_problem(prob)
        cl = simulate(ctrl, np.array(r.x0), sc.max_steps, sc.tol, "stop")
        assert (r.status, r.T, r.J, r.min_barrier) == (cl.status, cl.T, cl.J, cl.min_barrier)
        assert r.cert_theorem_applies == analyze(ctrl, cl).theorem_applies


@pytest.mark.parametrize(
    "change, message",
    [
        ('form = "relaxed"', "barriers[0].gammas: only for form = 'higher_order'"),
        ('form = "stacked"', "barriers[0].form: expected one of dcbf, relaxed, higher_order"),
        ("B = [[0.005], [0.1]]", "barriers[0].floor: psi_0 depends on the input"),
    ],
)
def test_scenario_errors_name_the_key(tmp_path, change, message):
    from chmpc.errors import ScenarioError
    from chmpc.scenarios.loader import load_scenario

    key = change.split(" =")[0]
    text = SCENARIO.replace('form = "higher_order"', change) if key == "form" else SCENARIO
    if key == "B":
        text = text.replace("B = [[0.0], [0.1]]", change)
    (tmp_path / "s.toml").write_text(text)
    with pytest.raises(ScenarioError, match=message.replace("[", r"\[").replace("]", r"\]")):
        load_scenario(str(tmp_path / "s.toml"))


def test_comparison_with_the_forms(tmp_path, capsys):
    from helpers import run_cli

    from chmpc.baselines.compare import compare, comparison_size
    from chmpc.scenarios.loader import load_scenario

    text = SCENARIO.replace('form = "higher_order"', "gamma = 0.2").replace(
        "gammas = [0.2, 0.2]\n", ""
    )
    text = text.replace('form = "relaxed"\n', "").replace("penalty = 5.0\n", "")
    path = tmp_path / "plain.toml"
    path.write_text(text)
    sc = load_scenario(str(path))
    assert all(type(b) is AffineCBF for b in sc.problem.constraints.barriers)
    cmp = compare(sc, Ms=[1, 2], forms=("relaxed", "higher_order"), penalty=5.0)
    assert len(cmp.rows) == comparison_size(10, [1, 2], forms=("relaxed", "higher_order"))
    rows = {r["name"]: r for r in cmp.rows}
    for M in (1, 2):  # each form's row is the loop of a controller built here with that form
        for label, bars in (
            (
                "relaxed",
                [
                    RelaxedCBF(b.c, b.d, b.gamma, b.horizon, b.name, penalty=5.0)
                    for b in sc.problem.constraints.barriers
                ],
            ),
            (
                "higher-order",
                [
                    HigherOrderCBF(
                        b.c, b.d, horizon=b.horizon, name=b.name, gammas=(b.gamma, b.gamma)
                    )
                    for b in sc.problem.constraints.barriers
                ],
            ),
        ):
            cons = Constraints(sc.problem.constraints.inputs, barriers=bars)
            ctrl = ConstraintHorizonMPC.from_problem(
                MPCProblem(sc.problem.system, sc.problem.cost, cons, 10, M)
            )
            cl = simulate(ctrl, sc.x0, sc.max_steps, sc.tol, "stop")
            row = rows[f"MPC-CBF {label} N=10 M={M}"]
            assert (row["status"], row["steps"]) == (cl.status, cl.T)
            assert row["closed_loop_cost"] == cl.J and row["min_barrier"] == cl.min_barrier
    assert rows["MPC-CBF N=10 M=1"]["status"] == "infeasible"  # the plain form at relative degree 2
    assert rows["MPC-CBF higher-order N=10 M=1"]["safe"]
    rc, out, err = run_cli(
        capsys, "compare", path, "-M", "1", "--cbf-form", "higher_order", "--steps", "20"
    )
    assert rc == 0 and "MPC-CBF higher-order N=10 M=1" in out + err


def test_the_forms_get_panels_of_their_own():
    from chmpc.reports.figures import trajectory_panels

    x0 = np.array([-1.0, 1.0])
    names = ["MPC-CBF N=4 M=2", "MPC-CBF relaxed N=4 M=2", "MPC-CBF higher-order N=4 M=2"]
    bars = [_wall(), _wall(RelaxedCBF), _beyond(HigherOrderCBF, gammas=(0.2, 0.2))]
    systems = [B_ZOH, B_ZOH, B_EULER]
    loops = [
        simulate(
            ConstraintHorizonMPC.from_problem(_problem(B, b, 4, 2)), x0, 5, on_infeasible="stop"
        )
        for B, b in zip(systems, bars, strict=True)
    ]
    fams = [p["family"] for p in trajectory_panels(names, loops)]
    assert fams == ["MPC-CBF relaxed", "MPC-CBF higher-order", "MPC-CBF"]


def test_safe_set_samples_keep_every_level_of_the_cascade():
    from chmpc.studies.sampling import SafeSet

    bar = _beyond(HigherOrderCBF, gammas=(0.2, 0.2))
    cons = Constraints(inputs=BOX, barriers=[bar])
    box = dict(lower=[-3.0, -3.0], upper=[3.0, 3.0])
    X = SafeSet(cons, 2, system=LinearSystem(A_DI, B_EULER), **box).sample(200, seed=4)
    psi = bar.psi_values(A_DI, B_EULER, X)
    assert psi.min() >= -1e-9
    Xh = SafeSet(cons, 2, **box).sample(200, seed=4)  # h >= 0 only: some starts have psi_1 < 0
    assert bar.value(Xh).min() >= -1e-9 and bar.psi_values(A_DI, B_EULER, Xh)[:, 1].min() < 0
