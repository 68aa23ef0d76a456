"""The issue-11 features on the NLP path (CasADi + IPOPT).

* on a linear model the NMPC with set-points, outputs, input rates, soft groups, output and
  terminal polytopes and ``P = "dare"`` equals the QP controller (which ``test_tracking`` and
  friends check against CVXPY): values and closed loops to 1e-6 relative;
* a nonlinear model's set-point: IPOPT's steady state ``f(x_s, u_s) = x_s`` (closed form here),
  unreachable targets, and the loop settling on it;
* what the NLP path does not take: reference trajectories, set-points with a NonlinearCost.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import rel_err

pytest.importorskip("casadi")
import casadi as ca  # noqa: E402

import chmpc  # noqa: E402
from chmpc.errors import ConfigurationError  # noqa: E402
from chmpc.model import (  # noqa: E402
    AffineCBF,
    Constraints,
    InputBox,
    InputRateBox,
    OutputModel,
    OutputPolytope,
    QuadraticCost,
    Reference,
    ReferenceTrajectory,
    Soft,
    StatePolytope,
    TerminalPolytope,
)
from chmpc.nonlinear import NonlinearCost, NonlinearMPC, NonlinearSystem  # noqa: E402

DI = chmpc.double_integrator(1, 0.2)
TIGHT = {"tol": 1e-10, "acceptable_constr_viol_tol": 1e-9}


def _features(soft: bool):
    out = OutputModel([[1.0, 0.0]], names=("p",))
    cost = QuadraticCost([0.1, 0.1], [0.05], P="dare", Qy=[10.0], Rdu=[0.5])
    cons = Constraints(
        inputs=InputBox([-1.0], [1.0]),
        input_rates=InputRateBox([-0.4], [0.4]),
        state_polytopes=(
            StatePolytope(
                [[0.0, 1.0], [0.0, -1.0]],
                [0.6, 0.6],
                name="v",
                soft=Soft(l1=30.0, l2=1.0) if soft else None,
            ),
        ),  # fmt: skip
        barriers=(AffineCBF([-1.0, 0.0], 1.2, 0.5, name="wall"),),
        output_polytopes=(OutputPolytope([[-1.0]], [0.8], name="floor", horizon=3),),
        terminal_polytopes=(TerminalPolytope(np.vstack([np.eye(2), -np.eye(2)]), [2.0] * 4),),
    )
    return out, cost, cons


@pytest.mark.parametrize("soft", [False, True])
def test_nmpc_equals_the_qp_controller_with_every_feature(soft):
    out, cost, cons = _features(soft)
    kw = dict(N=10, M=4, outputs=out, reference=Reference([0.7]), u_prev=[0.1])
    qp = chmpc.ConstraintHorizonMPC(DI, cost, cons, **kw)
    nl = NonlinearMPC(DI, cost, cons, solver_options=TIGHT, **kw)
    np.testing.assert_allclose(nl.problem.cost.P, qp.problem.cost.P, rtol=1e-9)
    np.testing.assert_allclose(nl.problem.target.x_s, qp.problem.target.x_s, atol=1e-12)
    x0 = np.array([-0.5, 0.5])
    a, b = qp.solve(x0), nl.solve(x0)
    assert a.ok and b.ok
    assert rel_err(b.value, a.value) < 1e-6
    np.testing.assert_allclose(b.inputs, a.inputs, atol=1e-6)
    if soft:
        np.testing.assert_allclose(b.info["slack"]["v"], a.info["slack"]["v"], atol=1e-6)
    ra = chmpc.simulate(qp, x0, 80)
    rb = chmpc.simulate(nl, x0, 80)
    assert ra.T == rb.T
    assert rel_err(rb.J, ra.J) < 1e-6
    np.testing.assert_allclose(rb.inputs, ra.inputs, atol=1e-5)
    np.testing.assert_allclose(rb.tracking_error, ra.tracking_error, atol=1e-5)
    if soft:
        assert set(rb.soft) == {"v"}


def test_nonlinear_set_point_steady_state_by_ipopt():
    """x+ = x + dt (sin x + u): the steady state of x = r is u_s = -sin r."""
    dt = 0.1
    sysm = NonlinearSystem(lambda x, u: x + dt * (ca.sin(x) + u), n_x=1, n_u=1)
    cost = QuadraticCost([1.0], [0.1])
    mpc = NonlinearMPC(sysm, cost, Constraints(inputs=InputBox([-2], [2])), N=10,
                       reference=Reference([0.8], kind="state"))  # fmt: skip
    t = mpc.problem.target
    assert t.exact
    np.testing.assert_allclose(t.x_s, [0.8], atol=1e-8)
    np.testing.assert_allclose(t.u_s, [-np.sin(0.8)], atol=1e-8)
    res = chmpc.simulate(mpc, [0.0], 200)
    assert res.status == "ok" and abs(res.states[-1, 0] - 0.8) < 1e-4
    assert abs(res.inputs[-1, 0] + np.sin(0.8)) < 1e-3
    # a state the inputs cannot hold: |sin(r)| > 2 is impossible, here the box bites
    box = Constraints(inputs=InputBox([-0.5], [0.5]))
    with pytest.raises(ConfigurationError, match=r"^reference\.target: .* violates 'inputs"):
        NonlinearMPC(sysm, cost, box, N=5, reference=Reference([1.2], kind="state"))
    near = NonlinearMPC(
        sysm, cost, box, N=5, reference=Reference([1.2], kind="state", on_unreachable="nearest")
    )
    assert near.problem.target.u_s[0] == pytest.approx(-0.5, abs=1e-6)
    np.testing.assert_allclose(near.problem.target.x_s, [np.arcsin(0.5)], atol=1e-6)


def test_what_the_nlp_path_does_not_take():
    with pytest.raises(ConfigurationError, match=r"^reference: a reference trajectory is for"):
        NonlinearMPC(DI, QuadraticCost([1, 1], [1]), N=4,
                     reference=ReferenceTrajectory([[0.0, 0.0], [1.0, 0.0]]))  # fmt: skip
    nc = NonlinearCost(lambda x, u: ca.sumsqr(x) + ca.sumsqr(u), n_x=2, n_u=1)
    with pytest.raises(ConfigurationError, match=r"^reference: a set-point needs a QuadraticCost"):
        NonlinearMPC(DI, nc, N=4, reference=Reference([0.0, 0.0]))


def test_nmpc_u_prev_memory():
    cost = QuadraticCost([1.0, 0.1], [0.01], Rdu=[1.0])
    nl = NonlinearMPC(DI, cost, N=6, u_prev=[0.3], solver_options=TIGHT)
    s1 = nl.solve([1.0, 0.0])
    np.testing.assert_allclose(nl.u_prev, s1.u)
    qp = chmpc.ConstraintHorizonMPC(DI, cost, N=6)
    assert rel_err(s1.value, qp.solve([1.0, 0.0], u_prev=[0.3]).value) < 1e-7
    nl.reset()
    np.testing.assert_array_equal(nl.u_prev, [0.3])


def test_soft_nonlinear_cbf():
    """A soft ring h = 1 - p^2: too fast to stay inside, the NMPC uses slack and says so."""
    from chmpc.nonlinear import NonlinearCBF, NonlinearConstraints

    x = ca.SX.sym("x", 2)
    ring = NonlinearCBF(1.0 - x[0] ** 2, 0.5, x=x, name="ring", soft=Soft(l1=5.0))
    cons = NonlinearConstraints(inputs=InputBox([-1], [1]), barriers=(ring,))
    mpc = NonlinearMPC(DI, QuadraticCost([1, 0.1], [0.1]), cons, N=8, M=3)
    fast = mpc.solve([0.9, 1.5])
    assert fast.ok and fast.info["max_slack"] > 0.1 and fast.info["slack"]["ring"].shape == (3, 1)
    hard = NonlinearMPC(
        DI,
        QuadraticCost([1, 0.1], [0.1]),
        NonlinearConstraints(
            inputs=InputBox([-1], [1]), barriers=(NonlinearCBF(1.0 - x[0] ** 2, 0.5, x=x),)
        ),
        N=8,
        M=3,
    )
    assert not hard.solve([0.9, 1.5]).ok
    slow = mpc.solve([0.0, 0.2])
    assert slow.ok and slow.info["max_slack"] < 1e-7  # inside and slow: the hard solution
    res = chmpc.simulate(mpc, [0.9, 1.5], 60)
    assert res.soft["ring"]["max_violation"] > 0
    with pytest.raises(ConfigurationError, match=r"^ring\.soft: a soft group needs"):
        NonlinearCBF(1.0 - x[0] ** 2, 0.5, x=x, name="ring", soft={"l1": 0.0})
