"""The receding-horizon closed loop: agreement with an independent loop, safety on the paper
scenario, recovery from outside the safe set, infeasibility policies, JSON output."""

from __future__ import annotations

import dataclasses
import functools
import json

import numpy as np
import pytest
from helpers import (
    RefMPC,
    paper_barriers,
    paper_speed,
    random_constrained_problem,
    reference_closed_loop,
    rel_err,
)

import chmpc
from chmpc import ConstraintHorizonMPC, SolveStatus, simulate
from chmpc.errors import InfeasibleError

DT = 0.2
# the paper's double integrator written out by hand (exact ZOH, dt = 0.2)
A_PAPER = np.array(
    [[1, 0, DT, 0], [0, 1, 0, DT], [0, 0, 1, 0], [0, 0, 0, 1]],
    dtype=float,
)
B_PAPER = np.array([[DT**2 / 2, 0], [0, DT**2 / 2], [DT, 0], [0, DT]])
Q_PAPER, R_PAPER = np.eye(4), 10.0 * np.eye(2)
BAD_X0 = np.array([-0.8, 0.6, -3.0, -3.0])  # |vx|+|vy| <= 2 unreachable in one step


# ---------------------------------------------------------------------------------------------
# 2. closed loop against an independent CVXPY receding-horizon loop
# ---------------------------------------------------------------------------------------------


@functools.cache
def _feasible_cases(count=6):
    out, seed = [], 0
    while len(out) < count:
        problem, x0 = random_constrained_problem(seed)
        ref = RefMPC.from_problem(problem)
        if ref.solve(x0).ok:
            out.append((seed, problem, x0, ref))
        seed += 1
    return tuple(out)


@pytest.mark.parametrize("index", range(6))
def test_closed_loop_matches_reference_loop(index):
    seed, problem, x0, ref = _feasible_cases()[index]
    s, cost = problem.system, problem.cost
    res = simulate(
        ConstraintHorizonMPC.from_problem(problem), x0, max_steps=40, tol=1e-8, on_infeasible="stop"
    )
    X, U, J, status = reference_closed_loop(ref, s.A, s.B, cost.Q, cost.R, x0, 40, 1e-8)
    assert res.status == status
    assert res.T == len(U)
    np.testing.assert_allclose(res.states, X, atol=1e-6)
    np.testing.assert_allclose(res.inputs, U, atol=1e-5)
    assert rel_err(res.J, J) <= 1e-6
    # the result is internally consistent with its own trajectory
    assert rel_err(res.J, float(np.sum(res.stage_costs))) <= 1e-12
    for k in range(res.T):
        np.testing.assert_allclose(
            res.states[k + 1], s.A @ res.states[k] + s.B @ res.inputs[k], atol=1e-12
        )
    if res.status == "infeasible":
        assert res.failure["step"] == res.T
        np.testing.assert_array_equal(res.failure["state"], res.states[-1])


def test_reference_closed_loops_are_not_vacuous():
    """Some closed loop has a CBF condition that is tight at some step (an active CBF)."""
    tight = 0
    for _, problem, x0, _ in _feasible_cases():
        res = simulate(
            ConstraintHorizonMPC.from_problem(problem),
            x0,
            max_steps=40,
            tol=1e-8,
            on_infeasible="stop",
        )
        h = res.barrier_values
        gam = np.array([b.gamma for b in problem.constraints.barriers])
        slack = h[1:] - (1 - gam) * h[:-1]
        assert (slack >= -1e-7).all()  # the first CBF condition holds along the loop
        tight += int((np.abs(slack) <= 1e-7).any())
    assert tight >= 2


# ---------------------------------------------------------------------------------------------
# 4. safety on the paper scenario
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("M", [1, 3, 5])
@pytest.mark.parametrize("N", [6, 13, 20])
def test_paper_closed_loop_is_safe(paper_scenario, N, M):
    res = paper_scenario.simulate(N, M, max_steps=300)
    assert res.status in ("ok", "max_steps")
    assert res.N == N and res.M == M
    X, U = res.states, res.inputs
    assert X.shape == (res.T + 1, 4) and U.shape == (res.T, 2)
    np.testing.assert_allclose(X[0], [-0.8, 0.6, -0.45, 0.65])
    # dynamics of the paper's double integrator (written here independently)
    np.testing.assert_allclose(X[1:], X[:-1] @ A_PAPER.T + U @ B_PAPER.T, atol=1e-12)
    # safety, from the paper's formulas
    h = paper_barriers(X)
    assert h.min() >= -1e-7
    assert paper_speed(X).max() <= 2 + 1e-7
    assert np.abs(U).max() <= 2 + 1e-7
    # the first CBF condition at every step
    assert (h[1:] >= 0.2 * h[:-1] - 1e-7).all()
    # reported numbers agree with the trajectory
    np.testing.assert_allclose(res.barrier_values, h, atol=1e-12)
    assert res.min_barrier == pytest.approx(h.min(), abs=1e-12)
    stage = np.einsum("ki,ij,kj->k", X[:-1], Q_PAPER, X[:-1]) + np.einsum(
        "ki,ij,kj->k", U, R_PAPER, U
    )
    np.testing.assert_allclose(res.stage_costs, stage, rtol=1e-12, atol=1e-15)
    assert rel_err(res.J, stage.sum()) <= 1e-12
    if res.status == "ok":
        assert res.converged and stage[-1] <= res.tol and (stage[:-1] > res.tol).all()
    else:
        assert res.T == 300 and not res.converged


def test_paper_constraint_horizon_matters(paper_scenario):
    """The scenario file promises: N = 20, J(M=1) about 18% above J(M=3)."""
    j1 = paper_scenario.simulate(20, 1, max_steps=300).J
    j3 = paper_scenario.simulate(20, 3, max_steps=300).J
    assert 1.1 < j1 / j3 < 1.3


# ---------------------------------------------------------------------------------------------
# 5 (last part). starting outside the safe set is allowed and recovers
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("N", "M"), [(20, 5), (13, 3)])
def test_start_outside_safe_set_recovers(paper_scenario, N, M):
    x0 = np.array([-0.8, 0.2, 0.3, 1.0])
    h0 = paper_barriers(x0)[0]
    assert h0[0] < 0 < h0[1]  # outside the safe set of h1
    res = paper_scenario.simulate(N, M, x0=x0, max_steps=300)
    assert res.status == "ok" and res.T > 1
    assert res.min_barrier < 0
    assert res.barrier_values[0, 0] == pytest.approx(h0[0])
    h = paper_barriers(res.states)
    k = np.arange(res.T + 1)[:, None]
    gamma = 0.8
    # h(x(k+1)) >= (1 - gamma) h(x(k)), hence h(x(k)) >= (1 - gamma)^k h(x(0))
    assert (h[1:] >= (1 - gamma) * h[:-1] - 1e-7).all()
    assert (h >= (1 - gamma) ** k * h0 - 1e-7).all()
    # and the state does recover: safe from some step on, and at the end
    first_safe = int(np.argmax((h >= -1e-9).all(axis=1)))
    assert 0 < first_safe < 5
    assert (h[first_safe:] >= -1e-7).all()


# ---------------------------------------------------------------------------------------------
# 6. infeasibility policies
# ---------------------------------------------------------------------------------------------


def test_policy_raise_at_step_zero(paper_scenario):
    mpc = paper_scenario.controller(N=10, M=3)
    with pytest.raises(InfeasibleError, match=r"step 0") as info:
        simulate(mpc, BAD_X0, on_infeasible="raise")
    err = info.value
    assert err.step == 0
    np.testing.assert_array_equal(err.state, BAD_X0)
    assert err.status == "infeasible"
    assert "-3" in str(err) and "0.6" in str(err)  # the state is in the message
    # raise is the default
    with pytest.raises(InfeasibleError):
        simulate(mpc, BAD_X0)


@pytest.mark.parametrize("policy", ["stop", "shifted"])
def test_policy_stop_or_shifted_at_step_zero(paper_scenario, policy):
    """At step 0 there is no earlier plan: both policies stop as infeasible."""
    res = simulate(paper_scenario.controller(N=10, M=3), BAD_X0, on_infeasible=policy)
    assert res.status == "infeasible"
    assert res.T == 0 and not res.converged
    assert res.failure["step"] == 0
    assert res.failure["status"] == SolveStatus.INFEASIBLE
    np.testing.assert_array_equal(res.failure["state"], BAD_X0)
    assert res.inputs.shape == (0, 2) and not np.isnan(res.inputs).any()
    assert res.states.shape == (1, 4)
    assert res.J == 0.0 and res.open_loop_value is None
    assert res.shifted.shape == (0,)


class ForcedFailures:
    """Wraps a controller; its solve reports INFEASIBLE (no inputs) at the given call indices."""

    def __init__(self, mpc, fail_at):
        self.mpc, self.fail_at = mpc, set(fail_at)
        self.system, self.cost, self.constraints = mpc.system, mpc.cost, mpc.constraints
        self.name, self.solver, self.N, self.M = "forced", "daqp", mpc.N, mpc.M
        self.calls, self.plans = 0, {}

    def solve(self, x):
        k = self.calls
        self.calls += 1
        sol = self.mpc.solve(x)
        assert sol.ok
        if k in self.fail_at:
            return dataclasses.replace(
                sol,
                status=SolveStatus.INFEASIBLE,
                u=None,
                inputs=None,
                states=None,
                value=None,
                raw_status="forced",
            )
        self.plans[k] = sol.inputs.copy()
        return sol


def test_policy_shifted_uses_next_planned_input(paper_scenario):
    mpc = paper_scenario.controller(N=20, M=5)
    ctrl = ForcedFailures(mpc, fail_at={3, 4})
    res = simulate(ctrl, paper_scenario.x0, max_steps=300, on_infeasible="shifted")
    assert res.status == "ok"
    plan = ctrl.plans[2]
    np.testing.assert_array_equal(res.inputs[3], plan[1])
    np.testing.assert_array_equal(res.inputs[4], plan[2])
    expected = np.zeros(res.T, dtype=bool)
    expected[[3, 4]] = True
    np.testing.assert_array_equal(res.shifted, expected)
    assert res.statuses[3] == SolveStatus.INFEASIBLE and res.statuses[5] == SolveStatus.OPTIMAL
    assert np.isnan(res.values[[3, 4]]).all() and np.isfinite(np.delete(res.values, [3, 4])).all()
    # the shifted inputs were applied to the system
    for k in (3, 4):
        np.testing.assert_allclose(
            res.states[k + 1], A_PAPER @ res.states[k] + B_PAPER @ res.inputs[k], atol=1e-12
        )
    # after the failures the loop solves again, from the state reached with the shifted inputs
    np.testing.assert_allclose(res.inputs[5], ctrl.plans[5][0])
    assert res.to_dict()["shifted_steps"] == 2


def test_policy_shifted_stops_when_plan_is_used_up(paper_scenario):
    N = 5
    mpc = paper_scenario.controller(N=N, M=3)
    ctrl = ForcedFailures(mpc, fail_at=range(3, 1000))
    res = simulate(ctrl, paper_scenario.x0, max_steps=300, on_infeasible="shifted")
    plan = ctrl.plans[2]
    # steps 3 .. 3+N-2 use plan[1] .. plan[N-1]; then the plan is used up
    assert res.status == "infeasible"
    assert res.T == 3 + N - 1
    assert res.failure["step"] == res.T
    np.testing.assert_array_equal(res.failure["state"], res.states[-1])
    np.testing.assert_array_equal(res.inputs[3:], plan[1:])
    np.testing.assert_array_equal(res.shifted, [False] * 3 + [True] * (N - 1))
    # and the predicted states of that plan were followed exactly
    X = [res.states[2]]
    for u in plan:
        X.append(A_PAPER @ X[-1] + B_PAPER @ u)
    np.testing.assert_allclose(res.states[2:], np.array(X), atol=1e-12)


def test_policy_stop_keeps_data_so_far(paper_scenario):
    ctrl = ForcedFailures(paper_scenario.controller(N=10, M=3), fail_at={4})
    res = simulate(ctrl, paper_scenario.x0, on_infeasible="stop")
    assert res.status == "infeasible" and res.T == 4
    assert res.failure["step"] == 4
    assert res.shifted.tolist() == [False] * 4
    assert np.isfinite(res.inputs).all() and np.isfinite(res.values).all()
    assert rel_err(res.J, res.stage_costs.sum()) <= 1e-12


def test_policy_raise_in_the_middle(paper_scenario):
    ctrl = ForcedFailures(paper_scenario.controller(N=10, M=3), fail_at={4})
    ref = simulate(paper_scenario.controller(N=10, M=3), paper_scenario.x0, max_steps=5)
    with pytest.raises(InfeasibleError) as info:
        simulate(ctrl, paper_scenario.x0, on_infeasible="raise")
    assert info.value.step == 4
    np.testing.assert_allclose(info.value.state, ref.states[4])
    assert "step 4" in str(info.value)


# ---------------------------------------------------------------------------------------------
# 9. JSON
# ---------------------------------------------------------------------------------------------


def _roundtrip(res):
    d = json.loads(json.dumps(res.to_dict(), allow_nan=False))
    assert d["steps"] == res.T
    assert d["status"] == res.status
    assert len(d["states"]) == res.T + 1 and len(d["inputs"]) == res.T
    assert d["closed_loop_cost"] == pytest.approx(res.J)
    return d


def test_to_dict_normal_run_is_json(paper_scenario):
    res = paper_scenario.simulate(13, 3, max_steps=300)
    d = _roundtrip(res)
    assert d["status"] == "ok" and d["failure"] is None
    assert d["open_loop_value"] == pytest.approx(res.values[0])
    assert d["barrier_names"] == ["h1", "h2"]
    assert d["min_barrier"] == pytest.approx(res.min_barrier)


def test_to_dict_infeasible_stop_run_is_json(paper_scenario):
    res = simulate(paper_scenario.controller(N=10, M=3), BAD_X0, on_infeasible="stop")
    d = _roundtrip(res)
    assert d["status"] == "infeasible"
    assert d["failure"] == {"step": 0, "state": BAD_X0.tolist(), "status": "infeasible"}
    assert d["open_loop_value"] is None and d["inputs"] == []
    assert d["solve_time_median_s"] is None


def test_to_dict_shifted_run_is_json(paper_scenario):
    ctrl = ForcedFailures(paper_scenario.controller(N=5, M=3), fail_at=range(3, 1000))
    res = simulate(ctrl, paper_scenario.x0, on_infeasible="shifted")
    assert np.isnan(res.values).any()
    d = _roundtrip(res)
    assert d["shifted_steps"] == 4 and d["failure"]["step"] == 7


def test_to_dict_without_barriers_is_json():
    sysm = chmpc.double_integrator(1, 0.2)
    mpc = ConstraintHorizonMPC(
        sysm,
        chmpc.QuadraticCost([1.0, 1.0], [1.0]),
        chmpc.Constraints(chmpc.InputBox([-1.0], [1.0])),
        N=5,
    )
    d = _roundtrip(simulate(mpc, [1.0, 0.0]))
    assert (
        d["min_barrier"] is None and d["max_state_violation"] is None and d["barrier_names"] == []
    )


# Regression (fixed in ece09a2): from a start where no constraint is active the qpmad closed
# loop of the paper scenario went astray (J about 2e4 instead of 1.66).
def test_qpmad_closed_loop_from_an_unconstrained_start(paper_scenario):
    x0 = [0.3, 0.1, 0.0, 0.0]
    ref = paper_scenario.simulate(10, 3, solver="daqp", x0=x0, max_steps=400)
    assert ref.status == "ok"
    res = paper_scenario.simulate(10, 3, solver="qpmad", x0=x0, max_steps=400, on_infeasible="stop")
    assert res.status == "ok"
    assert rel_err(res.J, ref.J) <= 1e-9


def test_start_at_the_origin_converges_at_once(paper_scenario):
    """l(x(0), u(0)) = 0 <= tol: one step, J = 0, converged."""
    res = paper_scenario.simulate(13, 3, x0=np.zeros(4), max_steps=50)
    assert res.status == "ok" and res.converged
    assert res.T == 1 and res.J == 0.0
    np.testing.assert_allclose(res.states, np.zeros((2, 4)), atol=1e-12)


def test_convergence_tolerance_is_on_the_stage_cost(paper_scenario):
    res = paper_scenario.simulate(20, 5, max_steps=300)
    for tol in (1e-3, 1e-6):
        r = simulate(paper_scenario.controller(20, 5), paper_scenario.x0, max_steps=300, tol=tol)
        # stops at the first step whose stage cost is <= tol, with the same trajectory so far
        k = int(np.argmax(res.stage_costs <= tol))
        assert r.status == "ok" and r.T == k + 1 and r.tol == tol
        np.testing.assert_allclose(r.stage_costs, res.stage_costs[: k + 1], rtol=1e-9, atol=1e-15)
