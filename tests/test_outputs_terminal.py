"""Outputs (issue 11, section 5) and terminal ingredients (section 6).

* output weights and output polytopes (``y(1) .. y(M_g)``, ``y = C x + D u``) against
  ``helpers.RefMPCX`` (CVXPY + Clarabel) to 1e-6, names in results and figures;
* ``P = "dare"``: scipy's DARE, and the theory invariant ``V_N(x) = x'Px`` of the
  unconstrained problem for every ``N``; a terminal polytope on ``x(N)`` against CVXPY;
* what the certificates claim with each (and that a claimed bound holds).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
from helpers import RefMPCX, random_constrained_problem, random_system, ref_closed_loop_x, rel_err

import chmpc
from chmpc.certificates import analyze
from chmpc.certificates.bracket import fully_constrained
from chmpc.errors import ConfigurationError
from chmpc.model import (
    Constraints,
    InputBox,
    MPCProblem,
    OutputModel,
    OutputPolytope,
    QuadraticCost,
    TerminalPolytope,
)

DI = chmpc.double_integrator(1, 0.2)


# ---------------------------------------------------------------------------------------------
# outputs
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("feedthrough", [False, True])
@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_output_weights_and_polytopes_match_cvxpy(feedthrough, solver):
    rng = np.random.default_rng(7 + feedthrough)
    sysm = random_system(7, n=3, m=2, rho=0.95)
    C = rng.normal(size=(2, 3))
    D = rng.normal(size=(2, 2)) * 0.3 if feedthrough else None
    out = OutputModel(C, D, names=("ya", "yb"))
    x0 = np.array([1.0, 0.5, -0.5])
    y0 = C @ x0
    Hy = np.array([[1.0, 0.0], [0.0, -1.0]])
    hy = np.abs(Hy @ y0) * 0.6 + 0.1  # active: the outputs must move in
    cons = Constraints(
        inputs=InputBox([-2, -2], [2, 2]),
        output_polytopes=(OutputPolytope(Hy, hy, horizon=3, name="ybox"),),
    )
    cost = QuadraticCost(np.eye(3) * 0.2, np.eye(2) * 0.1, Qy=[2.0, 1.0])
    mpc = chmpc.ConstraintHorizonMPC(sysm, cost, cons, N=7, M=4, outputs=out, solver=solver)
    ref = RefMPCX.from_problem(mpc.problem)
    tol = 1e-6 if solver != "osqp" else 2e-5
    sol, r = mpc.solve(x0), ref.solve(x0)
    assert sol.ok and r.ok
    assert rel_err(sol.value, r.value) < tol
    np.testing.assert_allclose(sol.inputs, r.inputs, atol=10 * tol)
    res = chmpc.simulate(mpc, x0, max_steps=30, tol=1e-9)
    X, U, J, status = ref_closed_loop_x(ref, x0, np.zeros(2), lambda k: None, 30, 1e-9)
    assert res.status == status and rel_err(res.J, J) < tol
    np.testing.assert_allclose(res.inputs, U, atol=10 * tol)
    # outputs at the applied steps, with the feedthrough
    Dm = np.zeros((2, 2)) if D is None else D
    np.testing.assert_allclose(res.outputs, res.states[:-1] @ C.T + res.inputs @ Dm.T)
    assert res.output_names == ("ya", "yb")


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_output_polytope_on_every_step_with_two_inputs(solver):
    """Without feedthrough an output group may act on y(1) .. y(N) (it once broke for m >= 2)."""
    sysm = random_system(7, n=3, m=2, rho=0.95)
    C = np.random.default_rng(8).normal(size=(2, 3))
    x0 = np.array([1.0, 0.5, -0.5])
    Hy = np.array([[1.0, 0.0], [0.0, -1.0]])
    hy = np.abs(Hy @ (C @ x0)) * 0.6 + 0.1
    N = 6
    cons = Constraints(
        inputs=InputBox([-2, -2], [2, 2]),
        output_polytopes=(OutputPolytope(Hy, hy, horizon=N, name="ybox"),),
    )
    cost = QuadraticCost(np.eye(3) * 0.2, np.eye(2) * 0.1, Qy=[2.0, 1.0])
    mpc = chmpc.ConstraintHorizonMPC(
        sysm, cost, cons, N=N, M=3, outputs=OutputModel(C), solver=solver
    )
    ref = RefMPCX.from_problem(mpc.problem)
    tol = 1e-6 if solver != "osqp" else 2e-5
    sol, r = mpc.solve(x0), ref.solve(x0)
    assert sol.ok and r.ok and rel_err(sol.value, r.value) < tol
    res = chmpc.simulate(mpc, x0, max_steps=40, tol=1e-9)
    full = fully_constrained(mpc.problem)  # every group on all N steps: the same horizon here
    assert full.constraints.output_polytopes[0].horizon == N
    cert = analyze(mpc, res)
    assert cert.bracket.applies and cert.bracket.V_full <= res.J * (1 + 1e-9)


def test_feedthrough_output_polytope_needs_an_input():
    out = OutputModel([[1.0, 0.0]], [[0.5]])
    cons = Constraints(output_polytopes=(OutputPolytope([[1.0]], [1.0], name="y"),))
    with pytest.raises(ConfigurationError, match=r"^y\.horizon: with a feedthrough D != 0"):
        MPCProblem(DI, QuadraticCost([1, 1], [1]), cons, N=5, outputs=out)  # M = N
    MPCProblem(DI, QuadraticCost([1, 1], [1]), cons, N=5, M=4, outputs=out)  # y(1) .. y(4)


@pytest.mark.parametrize(
    "build, match",
    [
        (lambda: OutputModel([[1.0, 0.0, 0.0]]), r"^outputs\.C: has 3 columns, the system has 2"),
        (lambda: OutputModel([[1.0, 0.0]], [[1.0, 1.0]]), r"^outputs\.D: has 2 columns"),
        (lambda: OutputModel([[1.0, 0.0]], names=("a", "b")), r"^outputs\.names: expected 1"),
        (lambda: OutputModel([[1.0, np.nan]]), r"^outputs\.C: contains NaN"),
    ],
)
def test_bad_output_models_name_the_key(build, match):
    with pytest.raises(ConfigurationError, match=match):
        MPCProblem(DI, QuadraticCost([1, 1], [1]), N=3, outputs=build())


def test_output_weight_and_polytope_need_outputs():
    with pytest.raises(ConfigurationError, match=r"^Qy: an output weight needs an output model"):
        MPCProblem(DI, QuadraticCost([1, 1], [1], Qy=[1.0]), N=3)
    with pytest.raises(ConfigurationError, match=r"^Qy: is 2x2, the output model has 1"):
        MPCProblem(DI, QuadraticCost([1, 1], [1], Qy=[1, 1]), N=3, outputs=OutputModel([[1, 0]]))
    with pytest.raises(ConfigurationError, match=r"^Qy: must be positive semidefinite"):
        QuadraticCost([1, 1], [1], Qy=[-1.0])
    cons = Constraints(output_polytopes=(OutputPolytope([[1.0]], [1.0], name="y"),))
    with pytest.raises(ConfigurationError, match=r"^y: an output polytope needs an output model"):
        MPCProblem(DI, QuadraticCost([1, 1], [1]), cons, N=3)
    cons2 = Constraints(output_polytopes=(OutputPolytope([[1.0, 1.0]], [1.0], name="y"),))
    with pytest.raises(ConfigurationError, match=r"^y\.H: has 2 columns, the output model has 1"):
        MPCProblem(DI, QuadraticCost([1, 1], [1]), cons2, N=3, outputs=OutputModel([[1, 0]]))


def test_names_in_results_and_figures(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from chmpc.reports.figures import plot_closed_loop

    sysm = chmpc.LinearSystem(DI.A, DI.B, dt=0.2, state_names=("pos", "vel"), input_names=("acc",))
    out = OutputModel([[1.0, 0.0]], names=("height",), units=("m",))
    mpc = chmpc.ConstraintHorizonMPC(
        sysm, QuadraticCost([0.1, 0.1], [0.1], Qy=[1.0]), N=6, outputs=out
    )
    res = chmpc.simulate(mpc, [1.0, 0.0], 100)
    assert res.state_names == ("pos", "vel") and res.input_names == ("acc",)
    doc = res.to_dict()
    assert doc["state_names"] == ["pos", "vel"] and doc["output_names"] == ["height"]
    fig = plot_closed_loop(res)
    labels = [
        t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().get_texts()
    ]
    assert "height" in labels and "pos" in labels and "acc" in labels
    with pytest.raises(ConfigurationError, match=r"^state_names: expected 2 non-empty strings"):
        chmpc.LinearSystem(DI.A, DI.B, state_names=("p",))


def test_certificates_with_outputs():
    """D = 0: an output polytope is a state polytope (claimed, and holds); D != 0: not claimed."""
    cost = QuadraticCost([0.5, 0.1], [0.1], Qy=[2.0])
    cons = Constraints(
        inputs=InputBox([-1], [1]),
        output_polytopes=(OutputPolytope([[1.0]], [1.05], name="y"),),
    )
    plain = chmpc.ConstraintHorizonMPC(DI, cost, cons, N=10, M=4, outputs=OutputModel([[1, 0]]))
    res = chmpc.simulate(plain, [1.0, 0.3], 300)
    cert = analyze(plain, res)
    assert cert.a_posteriori.applies and cert.bracket.applies
    if cert.theorem_applies:
        assert cert.alpha * res.J <= res.open_loop_value * (1 + 1e-9)
    ft = chmpc.ConstraintHorizonMPC(
        DI, cost, cons, N=10, M=4, outputs=OutputModel([[1.0, 0.0]], [[0.1]])
    )
    res2 = chmpc.simulate(ft, [1.0, 0.3], 300)
    cert2 = analyze(ft, res2)
    assert not cert2.theorem_applies and "feedthrough" in cert2.bound_reason
    assert not cert2.bracket.applies and "feedthrough" in cert2.bracket.reason
    assert cert2.a_posteriori.applies
    assert cert2.a_posteriori.alpha * res2.J <= res2.open_loop_value * (1 + 1e-9)


# ---------------------------------------------------------------------------------------------
# terminal ingredients
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(3))
def test_dare_terminal_weight_is_the_lqr_cost_to_go(seed):
    sysm = random_system(300 + seed, n=3, m=2)
    rng = np.random.default_rng(seed)
    L = rng.normal(size=(3, 3))
    Q, R = L @ L.T + 0.1 * np.eye(3), np.diag(rng.uniform(0.2, 2, 2))
    prob = MPCProblem(sysm, QuadraticCost(Q, R, P="dare"), N=4)
    P = sla.solve_discrete_are(sysm.A, sysm.B, Q, R)
    np.testing.assert_allclose(prob.cost.P, P, rtol=1e-9, atol=1e-10)
    assert prob.cost.terminal_rule == "dare"
    # invariant: without constraints V_N(x) = x'Px for every N, and mu_N is the LQR gain
    x = rng.normal(size=3)
    K = np.linalg.solve(R + sysm.B.T @ P @ sysm.B, sysm.B.T @ P @ sysm.A)
    for N in (1, 3, 9):
        mpc = chmpc.ConstraintHorizonMPC(sysm, QuadraticCost(Q, R, P="dare"), N=N)
        sol = mpc.solve(x)
        assert rel_err(sol.value, float(x @ P @ x)) < 1e-9
        np.testing.assert_allclose(sol.u, -K @ x, rtol=1e-8, atol=1e-10)


def test_dare_with_output_weights_has_the_cross_term():
    out = OutputModel([[1.0, 0.5]], [[0.3]])
    cost = QuadraticCost([0.1, 0.1], [0.1], P="dare", Qy=[4.0])
    mpc = chmpc.ConstraintHorizonMPC(DI, cost, N=5, outputs=out)
    Qe = np.diag([0.1, 0.1]) + 4.0 * out.C.T @ out.C
    Re = np.array([[0.1 + 4.0 * 0.09]])
    Se = 4.0 * out.C.T @ out.D
    P = sla.solve_discrete_are(DI.A, DI.B, Qe, Re, s=Se)
    np.testing.assert_allclose(mpc.problem.cost.P, P, rtol=1e-9)
    x = np.array([0.7, -0.2])
    assert rel_err(mpc.solve(x).value, float(x @ P @ x)) < 1e-9


def test_dare_without_a_stabilising_solution_names_P():
    sysm = chmpc.LinearSystem([[1.2, 0.0], [0.0, 0.5]], [[0.0], [1.0]])  # mode 1.2 unreachable
    with pytest.raises(ConfigurationError, match=r"^P: 'dare' has no stabilising solution"):
        MPCProblem(sysm, QuadraticCost([1, 1], [1], P="dare"), N=4)
    with pytest.raises(ConfigurationError, match=r"^P: expected a matrix or 'dare'"):
        QuadraticCost([1, 1], [1], P="lqr")
    with pytest.raises(ConfigurationError, match=r"^P: 'dare' is computed when the problem"):
        QuadraticCost([1, 1], [1], P="dare").terminal(np.zeros(2))


@pytest.mark.parametrize("solver", ["daqp", "qpmad", "osqp"])
def test_terminal_polytope_matches_cvxpy(solver):
    term = TerminalPolytope(np.vstack([np.eye(2), -np.eye(2)]), [0.05, 0.05, 0.05, 0.05])
    cons = Constraints(inputs=InputBox([-1.0], [1.0]), terminal_polytopes=(term,))
    cost = QuadraticCost([1.0, 0.1], [1.0], P=np.eye(2))
    mpc = chmpc.ConstraintHorizonMPC(DI, cost, cons, N=12, M=0, solver=solver)
    x0 = np.array([1.0, 0.0])
    sol = mpc.solve(x0)
    ref = RefMPCX.from_problem(mpc.problem)
    r = ref.solve(x0)
    tol = 1e-6 if solver != "osqp" else 2e-5
    assert sol.ok and rel_err(sol.value, r.value) < tol
    assert np.abs(sol.states[-1]).max() <= 0.05 + 1e-7  # x(N) in the set
    free = chmpc.ConstraintHorizonMPC(DI, cost, Constraints(inputs=InputBox([-1], [1])), N=12)
    assert np.abs(free.solve(x0).states[-1]).max() > 0.05  # ... which it binds
    res = chmpc.simulate(mpc, x0, 60)
    X, U, J, _ = ref_closed_loop_x(ref, x0, np.zeros(1), lambda k: None, 60, 1e-9)
    assert rel_err(res.J, J) < tol
    # too far for N steps: infeasible
    assert not chmpc.ConstraintHorizonMPC(DI, cost, cons, N=3).solve([5.0, 0.0]).ok


def test_terminal_polytope_stays_in_tails_and_leaves_the_bracket():
    term = TerminalPolytope([[1.0, 0.0]], [0.1], name="Xf")
    prob = MPCProblem(DI, QuadraticCost([1, 1], [1], P="dare"), Constraints(terminal_polytopes=(
        term,)), N=6, M=2)  # fmt: skip
    assert prob.tail(2).constraints.terminal_polytopes == (term,)
    full = fully_constrained(prob)
    assert full.constraints.terminal_polytopes == () and full.cost.P is None
    assert full.cost.terminal_rule is None
    with pytest.raises(ConfigurationError, match=r"^Xf\.H: has 1 columns, the system has 2"):
        MPCProblem(DI, QuadraticCost([1, 1], [1]), Constraints(terminal_polytopes=(
            TerminalPolytope([[1.0]], [1.0], name="Xf"),)), N=3)  # fmt: skip


def test_terminal_ingredients_keep_claimed_bounds_true():
    """Theorem 1 with V_0 = x'Px and a terminal set: a claimed bound holds for the loop (over
    random problems, with and without P = "dare"), and it is claimed for some of them."""
    from test_tracking import _claims_hold

    claimed = np.zeros(3, dtype=int)
    for seed in range(24):
        prob, x0 = random_constrained_problem(seed)
        cost = prob.cost
        if seed % 2:
            cost = QuadraticCost(cost.Q, cost.R, P="dare")
        n = prob.n_x
        term = TerminalPolytope(np.vstack([np.eye(n), -np.eye(n)]), np.full(2 * n, 0.5))
        cons = Constraints(
            prob.constraints.inputs,
            (),
            prob.constraints.state_polytopes,
            prob.constraints.barriers,
            terminal_polytopes=(term,),
        )
        try:
            mpc = chmpc.ConstraintHorizonMPC(prob.system, cost, cons, N=prob.N, M=prob.M)
        except ConfigurationError:  # no stabilising DARE solution for this draw
            continue
        res = chmpc.simulate(mpc, x0, 300, on_infeasible="stop")
        if res.T:
            claimed += _claims_hold(mpc, res)
    assert claimed[0] >= 3 and claimed[1] >= 6 and claimed[2] >= 6, claimed
