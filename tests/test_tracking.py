"""Reference tracking (issue 11, section 1) against an independent CVXPY + Clarabel formulation.

* the steady state of a set-point: the least-norm solution of ``[A - I, B; C, D] z = [0; r]``
  (CVXPY), errors naming ``reference.target`` when it is unreachable or violates a
  constraint, the nearest admissible one with ``on_unreachable="nearest"``;
* values and closed loops of set-points and trajectories against ``helpers.RefMPCX`` to 1e-6;
* the tracking error the result reports; the controller's clock; set-points changed at run
  time; certificates about the target (a property test: a claimed bound holds).
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import (
    RefMPCX,
    random_system,
    ref_closed_loop_x,
    ref_steady_state,
    rel_err,
)

import chmpc
from chmpc.certificates import analyze
from chmpc.errors import ConfigurationError
from chmpc.model import (
    AffineCBF,
    Constraints,
    InputBox,
    MPCProblem,
    OutputModel,
    QuadraticCost,
    Reference,
    ReferenceTrajectory,
    StatePolytope,
)

DI = chmpc.double_integrator(1, 0.2)  # state [p, v], input a
POS = OutputModel([[1.0, 0.0]], names=("p",), units=("m",))


def _targets(A, B, C, D, rows):
    """Least-norm steady states of each reference row (CVXPY), as (count, n + m)."""
    return np.array([ref_steady_state(A, B, C, D, r) for r in np.atleast_2d(rows)])


# ---------------------------------------------------------------------------------------------
# steady states
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(4))
def test_output_set_point_steady_state_is_the_least_norm_one(seed):
    rng = np.random.default_rng(seed)
    sysm = random_system(seed, n=3, m=2)
    C = rng.normal(size=(1, 3))
    D = rng.normal(size=(1, 2)) * (seed % 2)
    r = rng.normal(size=1)
    prob = MPCProblem(
        sysm,
        QuadraticCost(np.eye(3), np.eye(2)),
        N=5,
        outputs=OutputModel(C, D),
        reference=Reference(r),
    )
    ref = ref_steady_state(sysm.A, sysm.B, C, D, r)
    t = prob.target
    np.testing.assert_allclose(np.concatenate([t.x_s, t.u_s]), ref, atol=1e-7)
    assert t.exact and t.offset < 1e-9
    np.testing.assert_allclose(sysm.A @ t.x_s + sysm.B @ t.u_s, t.x_s, atol=1e-12)


def test_state_set_point_needs_an_equilibrium():
    cost = QuadraticCost([1.0, 1.0], [1.0])
    ok = MPCProblem(DI, cost, N=4, reference=Reference([0.7, 0.0]))  # at rest: an equilibrium
    np.testing.assert_allclose(ok.target.x_s, [0.7, 0.0], atol=1e-12)
    with pytest.raises(ConfigurationError, match=r"^reference\.target: no steady state reaches"):
        MPCProblem(DI, cost, N=4, reference=Reference([0.7, 0.3]))  # moving: never steady
    near = MPCProblem(DI, cost, N=4, reference=Reference([0.7, 0.3], on_unreachable="nearest"))
    np.testing.assert_allclose(near.target.x_s, [0.7, 0.0], atol=1e-8)
    assert not near.target.exact and "nearest" in near.target.note


def test_constraint_violating_target_is_an_error_or_the_nearest_admissible():
    cons = Constraints(
        inputs=InputBox([-1.0], [1.0]),
        state_polytopes=(StatePolytope([[1.0, 0.0]], [0.4], name="wall"),),
    )
    cost = QuadraticCost([0.0, 0.1], [0.1], Qy=[1.0])
    with pytest.raises(ConfigurationError, match=r"^reference\.target: .* violates 'wall'"):
        MPCProblem(DI, cost, cons, N=5, outputs=POS, reference=Reference([0.9]))
    prob = MPCProblem(
        DI, cost, cons, N=5, outputs=POS, reference=Reference([0.9], on_unreachable="nearest")
    )
    np.testing.assert_allclose(prob.target.y_s, [0.4], atol=1e-8)
    assert prob.target.offset == pytest.approx(0.5, abs=1e-8)
    # a group that is never enforced (horizon 0) does not restrict the target
    free = Constraints(state_polytopes=(StatePolytope([[1.0, 0.0]], [0.4], horizon=0),))
    assert MPCProblem(DI, cost, free, N=5, outputs=POS, reference=Reference([0.9])).target.exact
    # and a barrier's safe set does: h(x_s) >= 0
    bar = Constraints(barriers=(AffineCBF([-1.0, 0.0], 0.5, 0.5, name="h"),))
    with pytest.raises(ConfigurationError, match="violates 'h'"):
        MPCProblem(DI, cost, bar, N=5, outputs=POS, reference=Reference([0.9]))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(reference=Reference([1.0, 2.0])), r"^reference\.target: has length 2, the output"),
        (dict(reference=Reference([1.0], kind="state")), r"^reference\.target: has length 1, the"),
        (dict(reference="r"), r"^reference: expected Reference"),
        (dict(reference=ReferenceTrajectory(np.ones((5, 2)))), r"^reference\.trajectory: has"),
    ],
)
def test_bad_references_name_the_key(kwargs, match):
    with pytest.raises(ConfigurationError, match=match):
        MPCProblem(DI, QuadraticCost([1, 1], [1]), N=4, outputs=POS, **kwargs)


def test_bad_reference_values():
    with pytest.raises(ConfigurationError, match=r"^reference\.target: contains NaN"):
        Reference([np.nan])
    with pytest.raises(ConfigurationError, match=r"^reference\.on_unreachable: expected"):
        Reference([1.0], on_unreachable="ignore")
    with pytest.raises(ConfigurationError, match=r"^reference\.kind: expected 'output'"):
        Reference([1.0], kind="input")
    with pytest.raises(ConfigurationError, match=r"^reference\.trajectory\[2\]: contains NaN"):
        ReferenceTrajectory([[0.0], [1.0], [np.inf]])
    with pytest.raises(ConfigurationError, match=r"^reference\(3\): has length 2"):
        ReferenceTrajectory(lambda k: [0.0] if k < 3 else [0.0, 1.0]).stack(0, 5)
    with pytest.raises(ConfigurationError, match=r"output reference needs an output model"):
        MPCProblem(DI, QuadraticCost([1, 1], [1]), N=4, reference=Reference([1.0], kind="output"))


# ---------------------------------------------------------------------------------------------
# values and closed loops against CVXPY
# ---------------------------------------------------------------------------------------------


def _case(seed):
    """A random 3-state, 2-input system with outputs, an input box and a state polytope."""
    rng = np.random.default_rng(100 + seed)
    sysm = random_system(100 + seed, n=3, m=2, rho=0.9)
    C = rng.normal(size=(2, 3))
    Q, R, Qy = np.diag(rng.uniform(0.1, 1, 3)), np.diag(rng.uniform(0.1, 1, 2)), [3.0, 2.0]
    box = ([-2.0, -2.0], [2.0, 2.0])
    H = rng.normal(size=(2, 3))
    return sysm, C, Q, R, Qy, box, H


@pytest.mark.parametrize("solver", ["daqp", "qpmad", "osqp", "piqp"])
def test_set_point_closed_loop_matches_cvxpy(solver):
    sysm, C, Q, R, Qy, box, H = _case(0)
    r = np.array([0.3, -0.2])
    ref_t = ref_steady_state(sysm.A, sysm.B, C, np.zeros((2, 2)), r)
    x0 = np.array([1.0, -0.5, 0.8])
    h = np.abs(H @ x0) + 0.3
    h = np.maximum(h, H @ ref_t[:3] + 0.1)
    cons = Constraints(
        inputs=chmpc.InputBox(*box), state_polytopes=(StatePolytope(H, h, name="p"),)
    )
    cost = QuadraticCost(Q, R, Qy=Qy)
    mpc = chmpc.ConstraintHorizonMPC(
        sysm, cost, cons, N=8, M=3, outputs=OutputModel(C), reference=Reference(r), solver=solver
    )
    res = chmpc.simulate(mpc, x0, max_steps=40, tol=1e-10)
    ref = RefMPCX(sysm.A, sysm.B, Q, R, 8, C=C, Qy=np.diag(Qy), box=box, polys=[(H, h, 3, None)])
    T = np.tile(ref_t, (9, 1))
    X, U, J, status = ref_closed_loop_x(ref, x0, np.zeros(2), lambda k: T, 40, 1e-10)
    tol = 1e-6 if solver != "osqp" else 1e-5
    assert res.T == len(U) and res.status == status
    assert rel_err(res.J, J) < tol
    np.testing.assert_allclose(res.inputs, U, atol=tol * 10)
    v = ref.solve(x0, None, T)
    assert rel_err(res.open_loop_value, v.value) < tol
    # the reported tracking error is y(k) - r at the applied steps, and it vanishes
    np.testing.assert_allclose(res.tracking_error, res.states[:-1] @ C.T - r, atol=1e-12)
    assert res.tracking_error_final < 1e-3 and res.tracking_error_rms > 0
    np.testing.assert_allclose(res.outputs, res.states[:-1] @ C.T, atol=1e-12)


def test_trajectory_closed_loop_matches_cvxpy_and_the_clock():
    """A previewed trajectory: the lean loop, the generic loop and CVXPY agree (1e-6)."""
    sysm, C, Q, R, Qy, box, _ = _case(1)
    rows = np.stack([0.4 * np.sin(0.3 * np.arange(30)), 0.2 * np.cos(0.2 * np.arange(30))], 1)
    traj = ReferenceTrajectory(rows)
    cost = QuadraticCost(Q, R, Qy=Qy)
    cons = Constraints(inputs=chmpc.InputBox(*box))
    mk = lambda s: chmpc.ConstraintHorizonMPC(  # noqa: E731
        sysm, cost, cons, N=6, outputs=OutputModel(C), reference=traj, solver=s
    )
    x0 = np.array([0.5, 0.0, -0.3])
    lean = chmpc.simulate(mk("daqp"), x0, max_steps=35)
    generic = chmpc.simulate(mk("osqp"), x0, max_steps=35)
    D0 = np.zeros((2, 2))
    targets = _targets(sysm.A, sysm.B, C, D0, rows)  # the least-squares steady state per row
    at = lambda k: targets[np.minimum(np.arange(k, k + 7), 29)]  # noqa: E731  (last row held)
    ref = RefMPCX(sysm.A, sysm.B, Q, R, 6, C=C, Qy=np.diag(Qy), box=box)
    X, U, J, _ = ref_closed_loop_x(ref, x0, np.zeros(2), at, 35, 1e-300)
    assert lean.T == generic.T == 35
    assert rel_err(lean.J, J) < 1e-6 and rel_err(generic.J, J) < 1e-5
    np.testing.assert_allclose(lean.inputs, U, atol=1e-6)
    np.testing.assert_allclose(lean.reference, rows[np.minimum(np.arange(35), 29)])
    # one-state solves follow the controller's clock (one step per solve; reset() -> 0)
    mpc = mk("daqp")
    v = [mpc.solve(X[k]).value for k in range(3)]
    assert mpc.clock == 3
    for k in range(3):
        assert rel_err(v[k], ref.solve(X[k], None, at(k)).value) < 1e-6
    mpc.reset()
    assert mpc.clock == 0 and rel_err(mpc.solve(X[0]).value, v[0]) < 1e-12
    assert rel_err(mpc.solve(X[2], k=2).value, v[2]) < 1e-9  # the step given explicitly


def test_callable_trajectory_equals_the_array():
    rows = np.linspace([0.0], [1.0], 12)
    cost = QuadraticCost([0.1, 0.1], [0.1], Qy=[5.0])
    a = chmpc.ConstraintHorizonMPC(DI, cost, N=5, outputs=POS, reference=ReferenceTrajectory(rows))
    f = chmpc.ConstraintHorizonMPC(
        DI, cost, N=5, outputs=POS, reference=ReferenceTrajectory(lambda k: rows[min(k, 11)])
    )
    ra, rf = chmpc.simulate(a, [0.0, 0.0], 300), chmpc.simulate(f, [0.0, 0.0], 300)
    np.testing.assert_array_equal(ra.inputs, rf.inputs)
    assert ra.status == "ok"  # after the last row the reference holds, and the loop settles


def test_set_point_changes_without_rebuilding():
    cost = QuadraticCost([0.0, 0.1], [0.1], Qy=[10.0])
    mpc = chmpc.ConstraintHorizonMPC(DI, cost, N=10, outputs=POS, reference=Reference([0.5]))
    qp = mpc.qp
    mpc.set_reference(Reference([-0.25]))
    assert mpc.qp is qp
    res = chmpc.simulate(mpc, [0.0, 0.0], 200, tol=1e-12)
    assert res.status == "ok" and abs(res.states[-1, 0] + 0.25) < 1e-5
    fresh = chmpc.ConstraintHorizonMPC(DI, cost, N=10, outputs=POS, reference=Reference([-0.25]))
    np.testing.assert_allclose(chmpc.simulate(fresh, [0.0, 0.0], 200, tol=1e-12).J, res.J)
    with pytest.raises(ConfigurationError, match="^reference: set_reference"):
        chmpc.ConstraintHorizonMPC(DI, cost, N=10, outputs=POS).set_reference(Reference([0.1]))


def test_unreachable_target_in_results():
    """The nearest target: the loop settles there, and the result tells the offset."""
    cons = Constraints(state_polytopes=(StatePolytope([[1.0, 0.0]], [0.4], name="wall"),))
    cost = QuadraticCost([0.0, 0.1], [0.1], Qy=[1.0])
    mpc = chmpc.ConstraintHorizonMPC(
        DI, cost, cons, N=10, outputs=POS, reference=Reference([0.9], on_unreachable="nearest")
    )
    res = chmpc.simulate(mpc, [0.0, 0.0], 300, tol=1e-12)
    assert res.status == "ok"
    assert res.tracking_error_final == pytest.approx(0.5, abs=1e-4)
    doc = res.to_dict()
    assert doc["steady_state"]["exact"] is False and "nearest" in doc["steady_state"]["note"]
    assert doc["tracking_error_final"] == pytest.approx(0.5, abs=1e-4)


# ---------------------------------------------------------------------------------------------
# certificates about a set-point
# ---------------------------------------------------------------------------------------------


def _set_point_loop(seed):
    """A random set-point problem and its closed loop (``None`` when there is none)."""
    rng = np.random.default_rng(seed)
    sysm = random_system(seed, n=2, m=1, rho=float(rng.uniform(0.7, 1.1)))
    C = rng.normal(size=(1, 2))
    prob_kw = dict(outputs=OutputModel(C), reference=Reference(rng.normal(size=1)))
    cost = QuadraticCost(np.eye(2) * 0.1, [0.1], Qy=[float(rng.uniform(0.5, 5))])
    N, M = 6, int(rng.integers(1, 6))
    try:
        base = MPCProblem(sysm, cost, N=N, **prob_kw)
    except ConfigurationError:  # no steady state reaches it (C in the kernel of the map)
        return None
    t = base.target
    H = rng.normal(size=(2, 2))
    x0 = t.x_s + rng.normal(size=2)
    h = np.maximum(H @ x0, H @ t.x_s) + rng.uniform(0.05, 0.5, size=2)
    box = InputBox([t.u_s[0] - 1.5], [t.u_s[0] + 1.5])
    cons = Constraints(inputs=box, state_polytopes=(StatePolytope(H, h, name="p"),))
    mpc = chmpc.ConstraintHorizonMPC(sysm, cost, cons, N=N, M=M, **prob_kw)
    res = chmpc.simulate(mpc, x0, 300, on_infeasible="stop")
    return None if res.T == 0 else (mpc, res, t)


def _claims_hold(mpc, res) -> tuple[bool, bool, bool]:
    """Every certificate ``analyze`` claims holds for the loop; which ones were claimed."""
    cert = analyze(mpc, res)
    V0, J = res.open_loop_value, res.J
    if cert.theorem_applies:
        assert cert.alpha * J <= V0 * (1 + 1e-7) + 1e-9
    if cert.a_posteriori.applies:
        assert cert.a_posteriori.alpha * J <= V0 * (1 + 1e-7) + 1e-9
    if cert.bracket.applies:
        assert cert.bracket.V_full <= J * (1 + 1e-7) + 1e-9
    return cert.theorem_applies, cert.a_posteriori.applies, cert.bracket.applies


def test_set_point_certificates_hold_when_claimed():
    """In deviation coordinates the theory applies: every claimed bound holds for the loop,
    and over 30 random problems Theorem 1 is claimed for a good share of them."""
    claimed = np.zeros(3, dtype=int)
    for seed in range(30):
        case = _set_point_loop(seed)
        if case is None:
            continue
        mpc, res, t = case
        claimed += _claims_hold(mpc, res)
        # the stage cost the certificates use is about the target: zero there
        assert mpc.problem.stage_cost.stage(t.x_s, t.u_s) == pytest.approx(0.0, abs=1e-20)
    assert claimed[0] >= 10 and claimed[1] >= 15 and claimed[2] >= 15, claimed
