"""Input rates (issue 11, section 2): the penalty on du and the rate box, u(-1) as controller state.

* values and closed loops against ``helpers.RefMPCX`` (CVXPY + Clarabel) to 1e-6, on the
  condensed (DAQP, qpmad) and sparse (OSQP) QPs;
* against do-mpc's ``rterm`` on the same problem (closed loop within 1e-6 relative);
* ``u(-1)``: the first step uses ``u_prev`` (default the target input), every solve
  remembers its input, ``reset()`` restores it; a semidefinite ``R`` with a definite rate
  weight; bad input.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from helpers import RefMPCX, random_system, ref_closed_loop_x, rel_err

import chmpc
from chmpc.certificates import analyze
from chmpc.errors import ConfigurationError
from chmpc.model import (
    Constraints,
    InputBox,
    InputRateBox,
    MPCProblem,
    OutputModel,
    QuadraticCost,
    Reference,
    StatePolytope,
)

DI = chmpc.double_integrator(1, 0.2)


def _case(seed):
    rng = np.random.default_rng(200 + seed)
    sysm = random_system(200 + seed, n=3, m=2, rho=0.95)
    Q = np.diag(rng.uniform(0.2, 1.0, 3))
    R = np.diag(rng.uniform(0.0, 0.2, 2))
    S = np.diag(rng.uniform(0.3, 2.0, 2))
    H = rng.normal(size=(2, 3))
    return sysm, Q, R, S, H


@pytest.mark.parametrize("solver", ["daqp", "qpmad", "osqp", "piqp"])
def test_rate_weight_and_box_closed_loop_match_cvxpy(solver):
    sysm, Q, R, S, H = _case(0)
    x0, up0 = np.array([1.0, -1.0, 0.5]), np.array([0.2, -0.1])
    h = np.abs(H @ x0) + 0.4
    box, rates = ([-1.5, -1.5], [1.5, 1.5]), ([-0.3, -np.inf], [0.25, 0.4])
    cons = Constraints(
        inputs=InputBox(*box),
        input_rates=InputRateBox(*rates),
        state_polytopes=(StatePolytope(H, h, name="p"),),
    )
    mpc = chmpc.ConstraintHorizonMPC(
        sysm, QuadraticCost(Q, R, Rdu=S), cons, N=7, M=3, solver=solver, u_prev=up0
    )
    res = chmpc.simulate(mpc, x0, max_steps=40, tol=1e-10)
    ref = RefMPCX(sysm.A, sysm.B, Q, R, 7, Rdu=S, box=box, rate_box=rates, polys=[(H, h, 3, None)])
    X, U, J, status = ref_closed_loop_x(ref, x0, up0, lambda k: None, 40, 1e-10)
    tol = 1e-6 if solver != "osqp" else 2e-5
    assert res.status == status and res.T == len(U)
    assert rel_err(res.J, J) < tol
    np.testing.assert_allclose(res.inputs, U, atol=10 * tol)
    # the rate box held at every applied step, the first one against u_prev
    du = np.diff(np.vstack([up0, res.inputs]), axis=0)
    assert (du[:, 0] >= -0.3 - 1e-7).all() and (du[:, 0] <= 0.25 + 1e-7).all()
    # one solve at an explicit u(-1), against the reference
    sol, r = mpc.solve(x0, u_prev=[0.5, 0.5]), ref.solve(x0, [0.5, 0.5])
    assert rel_err(sol.value, r.value) < tol
    np.testing.assert_allclose(sol.inputs, r.inputs, atol=10 * tol)


def test_u_prev_memory_and_reset():
    cost = QuadraticCost([1.0, 0.1], [0.01], Rdu=[1.0])
    mpc = chmpc.ConstraintHorizonMPC(DI, cost, N=8, u_prev=[0.4])
    np.testing.assert_array_equal(mpc.u_prev0, [0.4])
    s1 = mpc.solve([1.0, 0.0])  # u(-1) = 0.4
    np.testing.assert_array_equal(mpc.u_prev, s1.u)
    s2 = mpc.solve([0.9, 0.1])  # u(-1) = s1.u
    explicit = chmpc.ConstraintHorizonMPC(DI, cost, N=8).solve([0.9, 0.1], u_prev=s1.u)
    assert rel_err(s2.value, explicit.value) < 1e-9
    mpc.reset()
    np.testing.assert_array_equal(mpc.u_prev, [0.4])
    assert rel_err(mpc.solve([1.0, 0.0]).value, s1.value) < 1e-12
    # u(-1) matters: another value, another plan
    assert abs(mpc.solve([1.0, 0.0], u_prev=[-0.4]).value - s1.value) > 1e-3
    # a closed loop starts from u_prev0 whatever the memory is, on both loop paths
    mpc.solve([5.0, 5.0])
    lean = chmpc.simulate(mpc, [1.0, 0.0], 30)
    generic = chmpc.simulate(mpc.with_solver("osqp"), [1.0, 0.0], 30)
    np.testing.assert_allclose(lean.inputs, generic.inputs, atol=1e-5)
    np.testing.assert_allclose(lean.inputs[0], s1.u, atol=1e-9)
    # the loop's stage cost has the rate term, with u(-1) = u_prev0 at step 0
    l0 = 1.0 + 0.01 * s1.u[0] ** 2 + (s1.u[0] - 0.4) ** 2
    assert lean.stage_costs[0] == pytest.approx(l0, rel=1e-9)


def test_default_u_prev_is_the_target_input():
    """u(-1) on the first step: the set-point's steady-state input (a gravity offset here)."""
    A, B = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [0.1]])
    # x+ = A x + B u + [0; -0.1]: written as a second input held at 1 would be a disturbance;
    # here a plain system whose target p = 1 needs the input 0 -> default u_prev = 0, and
    # with a target input of its own, that input:
    sysm = chmpc.LinearSystem(A, B)
    cost = QuadraticCost([1.0, 1.0], [0.1], Rdu=[1.0])
    mpc = chmpc.ConstraintHorizonMPC(sysm, cost, N=5, reference=Reference([1.0, 0.0]))
    np.testing.assert_allclose(mpc.u_prev0, mpc.problem.target.u_s)
    leaky = chmpc.LinearSystem([[0.9, 0.0], [0.0, 0.9]], [[0.1], [0.0]])
    ctrl = chmpc.ConstraintHorizonMPC(
        leaky,
        QuadraticCost([1.0, 1.0], [0.1], Rdu=[1.0]),
        N=5,
        outputs=OutputModel([[1.0, 0.0]]),
        reference=Reference([2.0]),
    )
    np.testing.assert_allclose(ctrl.u_prev0, [2.0], atol=1e-9)  # 0.9 * 2 + 0.1 * 2 = 2


def test_semidefinite_R_needs_a_definite_rate_weight():
    mpc = chmpc.ConstraintHorizonMPC(DI, QuadraticCost([1.0, 1.0], [0.0], Rdu=[0.5]), N=6)
    assert mpc.solve([1.0, 0.0]).ok
    assert np.linalg.eigvalsh(mpc.qp.H).min() > 0
    with pytest.raises(ConfigurationError, match=r"^R: must be positive definite"):
        QuadraticCost([1.0, 1.0], [0.0])  # no rate weight: R alone must be definite
    with pytest.raises(ConfigurationError, match=r"^R: is only positive semidefinite"):
        MPCProblem(DI, QuadraticCost([1.0, 1.0], [0.0], Rdu=[0.0]), N=4)
    with pytest.raises(ConfigurationError, match=r"^Rdu: must be positive semidefinite"):
        QuadraticCost([1.0, 1.0], [1.0], Rdu=[-1.0])
    with pytest.raises(ConfigurationError, match=r"^Rdu: expected length 1"):
        QuadraticCost([1.0, 1.0], [1.0], Rdu=[1.0, 1.0])


def test_bad_rate_input():
    with pytest.raises(ConfigurationError, match=r"^input_rates\.lower: entry 0 is 0.1 > 0"):
        InputRateBox([0.1], [1.0])
    with pytest.raises(ConfigurationError, match=r"^input_rates\.upper: expected length 1"):
        InputRateBox([-1.0], [1.0, 1.0])
    with pytest.raises(ConfigurationError, match=r"^input_rates: bounds have length 2"):
        MPCProblem(
            DI, QuadraticCost([1, 1], [1]), Constraints(input_rates=InputRateBox([-1, -1], [1, 1]))
        )
    mpc = chmpc.ConstraintHorizonMPC(DI, QuadraticCost([1, 1], [1], Rdu=[1]), N=4)
    with pytest.raises(ConfigurationError, match=r"^u_prev: expected length 1"):
        mpc.solve([0.0, 0.0], u_prev=[1.0, 2.0])
    with pytest.raises(ConfigurationError, match=r"^u_prev: contains NaN"):
        chmpc.ConstraintHorizonMPC(DI, QuadraticCost([1, 1], [1], Rdu=[1]), N=4, u_prev=[np.nan])


def test_infeasible_rate_box_reported():
    """From u(-1) = 2 a rate of 0.1 per step cannot stop the cart before the wall."""
    cons = Constraints(
        input_rates=InputRateBox([-0.1], [0.1]),
        state_polytopes=(StatePolytope([[0.0, 1.0]], [0.5], name="speed"),),
    )
    mpc = chmpc.ConstraintHorizonMPC(DI, QuadraticCost([1, 1], [1]), cons, N=5, u_prev=[2.0])
    sol = mpc.solve([0.0, 0.45])
    assert sol.status is chmpc.SolveStatus.INFEASIBLE and sol.u is None


def test_certificates_with_input_rates():
    """Theorem 1 on (x, u(-1)) along the proof set; a posteriori and bracket; all hold.

    Over states alone, and with the predicted or trajectory samples, Theorem 1 is not
    evaluated (the value functions depend on u(-1)).
    """
    from chmpc.certificates import analyze_states
    from chmpc.certificates.scope import RATES_NEED_THE_PROOF_SET

    cost = QuadraticCost([1.0, 0.1], [0.01], Rdu=[1.0])
    cons = Constraints(inputs=InputBox([-1], [1]), input_rates=InputRateBox([-0.4], [0.4]))
    mpc = chmpc.ConstraintHorizonMPC(DI, cost, cons, N=10, M=4, u_prev=[0.3])
    res = chmpc.simulate(mpc, [1.0, 0.5], 200, tol=1e-6)  # stops before 0/0 near the target
    cert = analyze(mpc, res)
    tail = mpc.tail_controller(mpc.N)
    vT = tail.solve(res.states[-1], u_prev=res.inputs[-1]).value
    V = np.append(res.values, vT)
    # beta is about 10 here: the paper's form gives no bound, one bound per inequality does
    assert not cert.theorem_applies and "for every admissible M'" in cert.bound_reason
    assert cert.per_inequality.applies and cert.per_inequality.alpha > 0.3
    for alpha in (cert.per_inequality.alpha,):  # the relaxed DP inequality holds
        assert (V[:-1] - V[1:] >= alpha * res.stage_costs - 1e-9 * (1 + V[:-1])).all()
        assert alpha * res.J <= res.open_loop_value * (1 + 1e-9)
    # row 0 is (7b, n = N) at (x(k), u(k-1)): V_N / l - 1 with the rate term in l
    np.testing.assert_allclose(cert.beta_matrix[0], res.values / res.stage_costs - 1, rtol=1e-9)
    up = np.vstack([[0.3], res.inputs[:-1]])
    l0 = [mpc.stage_cost(x, u, u_prev=p) for x, u, p in zip(res.states, res.inputs, up, strict=False)]
    np.testing.assert_allclose(res.stage_costs, l0, rtol=1e-12)
    for samples in ("predicted", "trajectory"):
        other = analyze(mpc, res, samples=samples, a_posteriori=False, bracket=False)
        assert not other.theorem_applies and other.bound_reason.endswith(RATES_NEED_THE_PROOF_SET)
    over = analyze_states(mpc, res.states[:3])
    assert not over.theorem_applies and RATES_NEED_THE_PROOF_SET in over.bound_reason
    post, brk = cert.a_posteriori, cert.bracket
    assert post.applies and post.alpha * res.J <= res.open_loop_value * (1 + 1e-9)
    # V_N(x(T)) at u(-1) = u(T-1): the bound's decrease telescopes exactly
    dec = np.append(res.values, vT)
    np.testing.assert_allclose(post.decrease, (dec[:-1] - dec[1:]) / res.stage_costs, rtol=1e-9)
    assert brk.applies and brk.V_full <= res.J * (1 + 1e-9)


def test_rates_against_do_mpc_rterm():
    """do-mpc's rterm (IPOPT) on the same problem: the closed loops agree to 1e-6 relative."""
    do_mpc = pytest.importorskip("do_mpc", reason="do-mpc (the bench extra) is not installed")
    ca = pytest.importorskip("casadi")
    A, B = DI.A, DI.B
    Q, R, S, N = np.diag([1.0, 0.1]), np.array([[0.01]]), np.array([[0.5]]), 10
    x0, up0, T = np.array([1.0, 0.0]), np.array([0.3]), 40
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = do_mpc.model.Model("discrete")
        x = model.set_variable("_x", "x", (2, 1))
        u = model.set_variable("_u", "u", (1, 1))
        model.set_rhs("x", ca.DM(A) @ x + ca.DM(B) @ u)
        model.setup()
        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = N
        mpc.settings.t_step = 0.2
        mpc.settings.store_full_solution = False
        mpc.settings.nlpsol_opts = {
            "ipopt.print_level": 0,
            "print_time": 0,
            "ipopt.tol": 1e-12,
            "ipopt.sb": "yes",
        }
        lterm = ca.mtimes([x.T, ca.DM(Q), x]) + ca.mtimes([u.T, ca.DM(R), u])
        mpc.set_objective(lterm=lterm, mterm=ca.DM(0))
        mpc.set_rterm(u=float(S[0, 0]))
        mpc.bounds["lower", "_u", "u"] = -1.0
        mpc.bounds["upper", "_u", "u"] = 1.0
        mpc.setup()
        mpc.x0, mpc.u0 = x0.reshape(-1, 1), up0.reshape(-1, 1)
        mpc.set_initial_guess()
        xk, U = x0.copy(), []
        for _ in range(T):
            uk = np.array(mpc.make_step(xk.reshape(-1, 1))).reshape(-1)
            U.append(uk)
            xk = A @ xk + B @ uk
    U = np.array(U)
    ctrl = chmpc.ConstraintHorizonMPC(
        DI, QuadraticCost(Q, R, Rdu=S), Constraints(inputs=InputBox([-1], [1])), N=N, u_prev=up0
    )
    res = chmpc.simulate(ctrl, x0, max_steps=T, tol=1e-300)
    assert res.T == T
    assert np.abs(res.inputs - U).max() <= 1e-6 * np.abs(U).max()
    X = [x0]
    for uk in U:
        X.append(A @ X[-1] + B @ uk)
    dU = np.diff(np.vstack([up0, U]), axis=0)
    J = sum(X[k] @ Q @ X[k] + U[k] @ R @ U[k] + dU[k] @ S @ dU[k] for k in range(T))
    assert rel_err(res.J, J) < 1e-6


# ---------------------------------------------------------------------------------------------
# one u(-1) per state in a batch (issue 22, item 2: the proof set of a loop with input rates)
# ---------------------------------------------------------------------------------------------


def test_batch_with_one_u_prev_per_state_is_state_by_state():
    """``solve_many`` / ``plan_many`` with rows of ``u(-1)``: the numbers of ``solve`` one by one."""
    from chmpc.scenarios.loader import load_scenario

    sc = load_scenario("tracking")
    res = chmpc.simulate(sc.controller(20, 5, "daqp"), sc.x0, sc.max_steps, sc.tol)
    X, U = res.states[1 : res.T + 1], res.inputs[: res.T]
    one, many = sc.controller(20, 5, "daqp"), sc.controller(20, 5, "daqp")
    sols = [one.solve(x, u_prev=u) for x, u in zip(X, U, strict=True)]
    assert all(s.ok for s in sols) and len({tuple(u) for u in U}) > 10
    batch = many.solve_many(X, u_prev=U)
    assert batch.status == tuple(s.status for s in sols)
    np.testing.assert_array_equal(batch.value, [s.value for s in sols])
    np.testing.assert_array_equal(batch.u, [s.u for s in sols])
    # the same u(-1) for every state is another problem: the rows matter
    same = sc.controller(20, 5, "daqp").solve_many(X, u_prev=U[0])
    assert not np.allclose(same.value, batch.value, rtol=1e-6)
    fresh = sc.controller(20, 5, "daqp")
    plans = fresh.plan_many(X, u_prev=U)
    ref = sc.controller(20, 5, "daqp")
    sols = [ref.solve(x, u_prev=u) for x, u in zip(X, U, strict=True)]
    np.testing.assert_array_equal(plans.value, [s.value for s in sols])
    np.testing.assert_array_equal(plans.inputs, [s.inputs for s in sols])
    np.testing.assert_array_equal(plans.states, [s.states for s in sols])
    with pytest.raises(ConfigurationError, match="u_prev"):
        fresh.solve_many(X, u_prev=U[:-1])
    with pytest.raises(ConfigurationError, match="u_prev"):
        fresh.plan_many(X, u_prev=U[0])
