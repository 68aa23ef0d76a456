"""Soft constraints (issue 11, section 3): slacks per row and step, L1 and/or L2 penalties.

* the exact-penalty property: with ``l1`` above the largest multiplier of the group's rows in
  the hard problem (CVXPY's duals) the soft problem returns the hard solution, with zero
  slacks; below it, where the constraint is active, it does not;
* values and closed loops against ``helpers.RefMPCX`` (CVXPY + Clarabel) to 1e-6, when the
  hard problem is infeasible too;
* results report the slack of each step and the largest realised violation; certificates
  are not claimed; bad weights are errors naming the key.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from helpers import RefMPCX, random_constrained_problem, ref_closed_loop_x, rel_err
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import chmpc
from chmpc.certificates import analyze
from chmpc.errors import ConfigurationError
from chmpc.model import (
    AffineCBF,
    Constraints,
    InputBox,
    MPCProblem,
    OutputModel,
    OutputPolytope,
    QuadraticCost,
    Soft,
    StatePolytope,
)
from chmpc.model.soft import SOFT_L2_MIN

DI = chmpc.double_integrator(1, 0.2)


def _soften(problem: MPCProblem, weights: dict) -> MPCProblem:
    """The problem with the named groups soft (``weights``: name -> Soft)."""
    c = problem.constraints
    polys = tuple(replace(g, soft=weights.get(g.name)) for g in c.state_polytopes)
    bars = tuple(replace(g, soft=weights.get(g.name)) for g in c.barriers)
    return replace(problem, constraints=replace(c, state_polytopes=polys, barriers=bars))


def _multipliers(prob: MPCProblem, hard) -> dict[str, float]:
    """The largest multiplier of each state group's rows in the hard problem (CVXPY's duals)."""
    c = prob.constraints
    kinds = [("poly", j) for j in range(len(c.state_polytopes))]
    kinds += [("cbf", j) for j in range(len(c.barriers))]
    out = {}
    for g, k in zip(c.state_groups, kinds, strict=True):
        d = hard.duals.get(k)
        out[g.name] = float(d.max()) if d is not None and d.size else 0.0
    return out


def _active_case(seed):
    """A random problem and a state at which some state group is active (or None)."""
    prob, x0 = random_constrained_problem(seed)
    ref = RefMPCX.from_problem(prob, soft={})
    sol = ref.solve(x0)
    if not sol.ok:
        return None
    duals = {k: v for k, v in sol.duals.items() if v.size}
    if not duals or max(float(v.max()) for v in duals.values()) < 1e-3:
        return None
    return prob, x0, ref, sol


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 5_000), factor=st.floats(1.05, 20.0))
def test_exact_penalty_returns_the_hard_solution(seed, factor):
    case = _active_case(seed)
    if case is None:
        return
    prob, x0, _, hard = case
    lam = _multipliers(prob, hard)
    # every group soft, each with an L1 weight above its threshold (and some L2)
    weights = {n: Soft(l1=factor * v + 1e-3, l2=0.5) for n, v in lam.items()}
    soft = chmpc.ConstraintHorizonMPC.from_problem(_soften(prob, weights))
    s = soft.solve(x0)
    assert s.ok
    np.testing.assert_allclose(s.inputs, hard.inputs, atol=1e-6 * max(1, np.abs(hard.inputs).max()))
    assert s.info["max_slack"] <= 1e-7
    hard_mpc = chmpc.ConstraintHorizonMPC.from_problem(prob)
    assert rel_err(s.value, hard_mpc.solve(x0).value) < 1e-7


def test_penalty_below_the_threshold_is_not_exact():
    """Below the largest multiplier the soft problem leaves the hard solution (where active)."""
    found = 0
    for seed in range(60):
        case = _active_case(seed)
        if case is None:
            continue
        prob, x0, _, hard = case
        lam = _multipliers(prob, hard)
        top = max(lam, key=lam.get)
        s = chmpc.ConstraintHorizonMPC.from_problem(
            _soften(prob, {top: Soft(l1=0.5 * lam[top])})
        ).solve(x0)
        assert s.ok and s.info["max_slack"] > 1e-6
        assert s.value < chmpc.ConstraintHorizonMPC.from_problem(prob).solve(x0).value - 1e-9
        found += 1
        if found == 4:
            break
    assert found == 4


@pytest.mark.parametrize("solver", ["daqp", "qpmad", "osqp", "piqp"])
def test_soft_closed_loop_matches_cvxpy_through_an_infeasible_start(solver):
    """The hard problem is infeasible at x0 (too fast for the wall); the soft one matches CVXPY."""
    cons = Constraints(
        inputs=InputBox([-1.0], [1.0]),
        state_polytopes=(StatePolytope([[1.0, 0.0]], [1.0], name="wall", soft=Soft(10.0, 2.0)),),
        barriers=(AffineCBF([0.0, -1.0], 1.5, 0.5, name="speed", soft=Soft(l1=5.0)),),
    )
    cost = QuadraticCost([1.0, 0.1], [0.1])
    x0 = np.array([0.8, 1.4])
    hard = chmpc.ConstraintHorizonMPC(DI, cost, replace(cons, state_polytopes=(
        StatePolytope([[1.0, 0.0]], [1.0], name="wall"),)), N=8, M=3)  # fmt: skip
    assert not hard.solve(x0).ok
    mpc = chmpc.ConstraintHorizonMPC(DI, cost, cons, N=8, M=3, solver=solver)
    res = chmpc.simulate(mpc, x0, max_steps=60)
    ref = RefMPCX.from_problem(mpc.problem)
    X, U, J, status = ref_closed_loop_x(ref, x0, np.zeros(1), lambda k: None, 60, 1e-9)
    tol = 1e-6 if solver != "osqp" else 1e-5
    assert res.status == status == "ok" and res.T == len(U)
    assert rel_err(res.J, J) < tol
    np.testing.assert_allclose(res.inputs, U, atol=10 * tol)
    v = ref.solve(x0)
    assert rel_err(res.open_loop_value, v.value) < tol
    # what the result reports: the slack of each step, and the violation the loop realised
    wall = res.soft["wall"]
    # (the reference has one slack variable per step: the wall's first three, M = 3)
    assert wall["slack"][0] == pytest.approx(np.max(np.concatenate(v.slacks[:3])), abs=10 * tol)
    assert wall["max_violation"] == pytest.approx(float((res.states[1:, 0] - 1.0).max()))
    assert wall["max_violation"] > 0  # the wall was crossed: that is what soft allows
    doc = res.to_dict()["soft"]["wall"]
    assert doc["max_slack"] == pytest.approx(float(np.nanmax(wall["slack"])))
    sol = mpc.solve(x0)
    assert sol.info["slack"]["wall"].shape == (3, 1)
    assert sol.info["slack"]["speed"].shape == (3, 1)


def test_pure_l1_has_the_documented_floor_and_l2_only_is_not_exact():
    cons = Constraints(state_polytopes=(StatePolytope([[1.0, 0.0]], [0.5], name="p", soft=None),))
    cost = QuadraticCost([1.0, 0.1], [0.1])
    x0 = np.array([0.45, 0.8])
    base = MPCProblem(DI, cost, cons, N=6)
    for soft in (Soft(l1=3.0), Soft(l2=4.0)):
        prob = _soften(base, {"p": soft})
        mpc = chmpc.ConstraintHorizonMPC.from_problem(prob)
        assert mpc.qp.soft_blocks[0].l2 == max(soft.l2, SOFT_L2_MIN)
        ref = RefMPCX.from_problem(prob)  # writes the floor itself (helpers.SOFT_L2_FLOOR)
        r, s = ref.solve(x0), mpc.solve(x0)
        assert rel_err(s.value, r.value) < 1e-6
        np.testing.assert_allclose(s.inputs, r.inputs, atol=1e-6)


def test_soft_output_polytope_matches_cvxpy():
    out = OutputModel([[1.0, 0.5]])
    cons = Constraints(
        output_polytopes=(OutputPolytope([[1.0]], [0.6], name="y", soft=Soft(2.0, 1.0)),)
    )
    prob = MPCProblem(DI, QuadraticCost([1.0, 0.1], [0.1]), cons, N=6, outputs=out)
    mpc = chmpc.ConstraintHorizonMPC.from_problem(prob)
    r, s = RefMPCX.from_problem(prob).solve([0.9, 0.5]), mpc.solve([0.9, 0.5])
    assert rel_err(s.value, r.value) < 1e-6 and s.info["max_slack"] > 0


def test_certificates_are_not_claimed_with_soft_groups():
    cons = Constraints(
        inputs=InputBox([-1.0], [1.0]),
        state_polytopes=(StatePolytope([[0.0, 1.0]], [1.0], name="v", soft=Soft(l1=100.0)),),
    )
    mpc = chmpc.ConstraintHorizonMPC(DI, QuadraticCost([1, 0.1], [0.1]), cons, N=10, M=3)
    res = chmpc.simulate(mpc, [1.0, 0.0], 200)
    cert = analyze(mpc, res)
    assert not cert.theorem_applies and cert.bound is None and cert.alpha is None
    assert "soft" in cert.bound_reason and "'v'" in cert.bound_reason
    assert "hard constraints only" in cert.bound_reason
    assert not cert.a_posteriori.applies and "hard constraints only" in cert.a_posteriori.reason
    assert not cert.bracket.applies and "hard constraints only" in cert.bracket.reason
    doc = cert.to_dict()
    assert doc["bound"] is None and doc["a_posteriori"]["applies"] is False


@pytest.mark.parametrize(
    "soft, match",
    [
        (Soft.__new__(Soft), r"^v\.soft: a soft group needs a positive weight"),
        ({"l1": 0.0, "l2": 0.0}, r"^v\.soft: a soft group needs a positive weight"),
        ({"l1": -1.0}, r"^v\.soft\.l1: must be >= 0, got -1.0"),
        ({"l2": float("nan")}, r"^v\.soft\.l2: must be finite"),
        ({"l3": 1.0}, r"^v\.soft\.l3: unknown key"),
        ("yes", r"^v\.soft: expected Soft"),
    ],
)
def test_bad_soft_weights_name_the_key(soft, match):
    if isinstance(soft, Soft):
        object.__setattr__(soft, "l1", 0.0)
        object.__setattr__(soft, "l2", 0.0)
    with pytest.raises(ConfigurationError, match=match):
        StatePolytope([[1.0, 0.0]], [1.0], name="v", soft=soft)


def test_two_soft_groups_need_two_names():
    g = StatePolytope([[1.0, 0.0]], [1.0], name="v", soft=Soft(l1=1.0))
    with pytest.raises(ConfigurationError, match=r"^v: two soft groups have this name"):
        Constraints(state_polytopes=(g, g))
