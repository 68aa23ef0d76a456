"""Disturbances, measurement noise and plant-model mismatch (issue 11, section 4).

Ground truths: the true-state recursion ``x(k+1) = f_plant(x(k), u(k)) + w(k)`` recomputed
from the recorded realisation; an independent receding-horizon loop with the CVXPY + Clarabel
MPC of ``helpers.RefMPC`` solved at the measured states; the sample moments of many draws
against the stated mean and covariance; barrier values written down from the paper
(``helpers.paper_barriers``); the nominal loop of ``simulate`` (the loop with a zero
disturbance must be it, to rounding); a disturbed loop passed off as nominal, whose false
bound the certificates must not claim.  Scenario files, the CLI and sweeps:
``test_disturbance_files.py``.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from helpers import PAPER_X0, RefMPC, paper_barriers, rel_err
from hypothesis import given, settings
from hypothesis import strategies as st

import chmpc
from chmpc import (
    AffineCBF,
    ConstraintHorizonMPC,
    Constraints,
    InputBox,
    LinearSystem,
    QuadraticCost,
    simulate,
)
from chmpc.certificates import a_posteriori_bound, analyze, optimality_bracket
from chmpc.certificates.value_functions import ValueFunctionEvaluator
from chmpc.errors import ConfigurationError, InfeasibleError
from chmpc.model.disturbance import (
    GaussianNoise,
    NoiseFunction,
    NoiseSequence,
    UniformNoise,
    as_noise,
)
from chmpc.scenarios.loader import load_scenario
from chmpc.simulation.uncertain import loop_generators

HYP = settings(max_examples=25, deadline=None, derandomize=True, database=None)
VEL = GaussianNoise(std=[0.0, 0.0, 0.05, 0.05])


@pytest.fixture(scope="module")
def paper():
    return load_scenario("paper")


def _ctrl(sc, N=8, M=3, solver=None):
    return sc.controller(N, M, solver)


def _plant(sc, scale=1.15):
    """The paper's double integrator whose input is ``scale`` times stronger than modelled."""
    return LinearSystem(sc.system.A, sc.system.B * scale, dt=sc.system.dt)


# ---------------------------------------------------------------------------------------------
# the noise models
# ---------------------------------------------------------------------------------------------


def test_gaussian_moments_match_the_covariance():
    L = np.array([[0.3, 0.0, 0.0], [0.1, 0.2, 0.0], [-0.2, 0.05, 0.1]])
    cov, mean = L @ L.T, np.array([0.5, -1.0, 0.0])
    W = GaussianNoise(cov=cov, mean=mean).realize(np.random.default_rng(0), 40000, "w")
    assert W.shape == (40000, 3)
    se = np.sqrt(np.diag(cov) / 40000)
    assert np.all(np.abs(W.mean(axis=0) - mean) < 5 * se)
    assert np.allclose(np.cov(W.T), cov, atol=0.02 * np.abs(cov).max())


def test_gaussian_diagonal_std_and_singular_covariance():
    W = GaussianNoise(std=[0.0, 2.0]).realize(np.random.default_rng(1), 20000, "w")
    assert np.all(W[:, 0] == 0.0)
    assert abs(W[:, 1].std() - 2.0) < 0.05
    # a semidefinite, non-diagonal covariance: w = (z, z) with z ~ N(0, 1)
    W = GaussianNoise(cov=[[1.0, 1.0], [1.0, 1.0]]).realize(np.random.default_rng(2), 5000, "w")
    assert np.allclose(W[:, 0], W[:, 1], atol=1e-9)
    assert abs(W[:, 0].var() - 1.0) < 0.08


def test_uniform_stays_in_its_box_and_fills_it():
    lo, hi = np.array([-1.0, 0.0, 2.0]), np.array([1.0, 0.5, 2.0])
    W = UniformNoise(lo, hi).realize(np.random.default_rng(3), 20000, "w")
    assert np.all(W >= lo) and np.all(W <= hi)
    assert np.allclose(W.min(axis=0), lo, atol=1e-3) and np.allclose(W.max(axis=0), hi, atol=1e-3)
    assert np.allclose(W.mean(axis=0), (lo + hi) / 2, atol=0.02)
    sym = UniformNoise(bound=[0.5, 0.0])
    assert np.array_equal(sym.lower, [-0.5, 0.0]) and np.array_equal(sym.upper, [0.5, 0.0])


@HYP
@given(
    n=st.integers(1, 4),
    seed=st.integers(0, 2**32),
    count=st.integers(1, 40),
    data=st.data(),
)
def test_realisations_are_seeded_and_have_the_prefix_property(n, seed, count, data):
    raw = np.array(
        data.draw(st.lists(st.floats(-1, 1), min_size=n * n, max_size=n * n)), dtype=float
    ).reshape(n, n)
    models = [
        GaussianNoise(cov=raw @ raw.T),
        GaussianNoise(std=np.abs(raw[0])),
        UniformNoise(bound=np.abs(raw[:, 0])),
    ]
    for model in models:
        a = model.realize(np.random.default_rng(seed), count + 5, "w")
        b = model.realize(np.random.default_rng(seed), count, "w")
        assert a.shape == (count + 5, n) and np.isfinite(a).all()
        assert np.array_equal(a[:count], b)


@pytest.mark.parametrize(
    ("build", "key"),
    [
        (lambda: GaussianNoise(std=[0.1, -0.1]), "std"),
        (lambda: GaussianNoise(cov=[0.1, -0.2]), "cov"),
        (lambda: GaussianNoise(cov=[[1.0, 2.0], [2.0, 1.0]]), "cov"),  # indefinite
        (lambda: GaussianNoise(cov=[[1.0, 0.5], [0.0, 1.0]]), "cov"),  # not symmetric
        (lambda: GaussianNoise(cov=[[1.0, np.nan], [np.nan, 1.0]]), "cov"),
        (lambda: GaussianNoise(std=[np.nan]), "std"),
        (lambda: GaussianNoise(cov=0.1), "cov"),
        (lambda: GaussianNoise(cov=[1.0], std=[1.0]), "cov"),
        (lambda: GaussianNoise(), "cov"),
        (lambda: GaussianNoise(std=[1.0, 1.0], mean=[0.0]), "mean"),
        (lambda: UniformNoise([0.0, 1.0], [1.0, 0.5]), "upper"),
        (lambda: UniformNoise([0.0], None), "upper"),
        (lambda: UniformNoise(bound=[-1.0]), "bound"),
        (lambda: UniformNoise([0.0], [np.inf]), "upper"),
        (lambda: NoiseSequence([[0.0, np.nan]]), "values"),
        (lambda: NoiseSequence([0.0, 1.0]), "values"),
        (lambda: NoiseFunction(3), "fn"),
    ],
)
def test_bad_noise_models_name_the_argument(build, key):
    with pytest.raises(ConfigurationError, match=rf"^{key}: "):
        build()


def test_as_noise_checks_the_dimension_and_the_type():
    assert isinstance(as_noise(np.zeros((5, 2)), 2, "disturbance"), NoiseSequence)
    assert isinstance(as_noise(lambda k, x, u, rng: x, 2, "disturbance"), NoiseFunction)
    with pytest.raises(ConfigurationError, match="^disturbance: has dimension 3, the system has 2"):
        as_noise(GaussianNoise(std=[1, 1, 1]), 2, "disturbance")
    with pytest.raises(ConfigurationError, match="^measurement_noise: has dimension 1"):
        as_noise(np.zeros((5, 1)), 2, "measurement_noise")
    with pytest.raises(ConfigurationError, match="^disturbance: expected a noise model"):
        as_noise("gaussian", 2, "disturbance")


# ---------------------------------------------------------------------------------------------
# the closed loop
# ---------------------------------------------------------------------------------------------


def test_a_seed_reproduces_the_loop_and_a_fresh_seed_is_recorded(paper):
    kw = dict(disturbance=VEL, measurement_noise=UniformNoise(bound=[0.01] * 4))
    a = simulate(_ctrl(paper), PAPER_X0, 60, seed=5, **kw)
    b = simulate(_ctrl(paper), PAPER_X0, 60, seed=5, **kw)
    c = simulate(_ctrl(paper), PAPER_X0, 60, seed=6, **kw)
    for f in ("states", "inputs", "measured_states", "disturbances", "measurement_noise"):
        assert np.array_equal(getattr(a, f), getattr(b, f))
    assert not np.array_equal(a.disturbances, c.disturbances)
    assert a.seed == 5 and a.uncertainty["seed"] == 5 and not a.is_nominal
    # the realisations are the generators' draws of the seed (two independent streams)
    gw, gv = loop_generators(5)
    assert np.array_equal(a.disturbances, VEL.realize(gw, 60, "w")[: a.T])
    # no seed: a fresh one, recorded, reproduces the loop
    d = simulate(_ctrl(paper), PAPER_X0, 40, disturbance=VEL)
    assert isinstance(d.seed, int) and d.seed >= 0
    e = simulate(_ctrl(paper), PAPER_X0, 40, disturbance=VEL, seed=d.seed)
    assert np.array_equal(d.states, e.states)
    # adding measurement noise leaves a seed's disturbance realisation as it is
    f = simulate(_ctrl(paper), PAPER_X0, 60, seed=5, disturbance=VEL)
    assert np.array_equal(f.disturbances[: min(f.T, a.T)], a.disturbances[: min(f.T, a.T)])


@pytest.mark.parametrize("solver", ["daqp", "qpmad", "osqp"])
def test_true_states_follow_the_plant_and_the_recorded_realisation(paper, solver):
    plant = _plant(paper)
    res = simulate(_ctrl(paper, solver=solver), PAPER_X0, 50, plant=plant, disturbance=VEL, seed=1)
    X, U, W = res.states, res.inputs, res.disturbances
    assert X.shape == (res.T + 1, 4) and W.shape == (res.T, 4) and res.T > 10
    assert np.allclose(X[1:], X[:-1] @ plant.A.T + U @ plant.B.T + W, rtol=0, atol=1e-13)
    Q, R = paper.problem.cost.Q, paper.problem.cost.R
    stage = np.einsum("ki,ij,kj->k", X[:-1], Q, X[:-1]) + np.einsum("ki,ij,kj->k", U, R, U)
    assert np.allclose(res.stage_costs, stage, rtol=1e-12) and rel_err(res.J, stage.sum()) < 1e-12
    assert res.measured_states is None and res.measurement_noise is None
    assert res.uncertainty["plant"] == repr(plant)
    assert np.allclose(res.barrier_values, paper_barriers(X), atol=1e-12)


def test_the_loop_equals_an_independent_cvxpy_loop(paper):
    """Plant mismatch, disturbance and measurement noise against CVXPY + Clarabel."""
    ctrl = _ctrl(paper, 8, 3)
    plant = _plant(paper, 1.1)
    noise = GaussianNoise(std=[0.01, 0.01, 0.0, 0.0])
    res = simulate(
        ctrl, PAPER_X0, 25, plant=plant, disturbance=VEL, measurement_noise=noise, seed=2
    )
    assert res.T == 25
    ref = RefMPC.from_problem(ctrl.problem)
    Q, R = ctrl.problem.cost.Q, ctrl.problem.cost.R
    x, J = PAPER_X0.copy(), 0.0
    for k in range(res.T):
        y = x + res.measurement_noise[k]
        assert np.allclose(y, res.measured_states[k], rtol=0, atol=1e-6)
        sol = ref.solve(y)
        assert sol.ok
        u = sol.inputs[0]
        assert np.allclose(u, res.inputs[k], rtol=1e-6, atol=1e-6)
        J += float(x @ Q @ x + u @ R @ u)
        x = plant.A @ x + plant.B @ u + res.disturbances[k]
        assert np.allclose(x, res.states[k + 1], rtol=1e-6, atol=1e-6)
    assert rel_err(res.J, J) < 1e-6
    assert res.values[0] == pytest.approx(ref.solve(res.measured_states[0]).value, rel=1e-6)


def test_measurement_noise_only_changes_what_the_controller_sees(paper):
    ctrl = _ctrl(paper)
    bias = np.tile([0.02, -0.01, 0.0, 0.0], (61, 1))
    res = simulate(ctrl, PAPER_X0, 60, measurement_noise=bias)
    X, U, Y = res.states, res.inputs, res.measured_states
    A, B = paper.system.A, paper.system.B
    assert np.allclose(X[1:], X[:-1] @ A.T + U @ B.T, rtol=0, atol=1e-14)  # the model moves x
    assert np.allclose(Y, X + bias[: res.T + 1], rtol=0, atol=1e-14)
    assert res.disturbances is None
    # the inputs are the controller's at the measured states (replayed on a fresh controller)
    fresh = _ctrl(paper)
    U_replay = np.array([fresh.solve(y).u for y in Y[: res.T]])
    assert np.allclose(U, U_replay, rtol=0, atol=1e-9)
    # the cost is paid on the true state, and V_N is the controller's value at y(k)
    Q, R = paper.problem.cost.Q, paper.problem.cost.R
    assert res.stage_costs[3] == pytest.approx(X[3] @ Q @ X[3] + U[3] @ R @ U[3], rel=1e-12)
    assert res.values[3] == pytest.approx(fresh.solve(Y[3]).value, rel=1e-9)


def test_safety_is_measured_on_the_true_states():
    """A measurement bias makes the controller keep y safe while the true x is not."""
    sys1 = LinearSystem([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]], dt=0.1)
    wall = AffineCBF([-1.0, 0.0], -0.5, 0.5, name="wall")  # h = -0.5 - p >= 0: the origin is out
    cons = Constraints(inputs=InputBox([-2.0], [2.0]), barriers=[wall])
    ctrl = ConstraintHorizonMPC(sys1, QuadraticCost([1.0, 0.1], [0.01]), cons, N=15, M=5)
    noise = np.tile([-0.3, 0.0], (101, 1))  # y = x - 0.3: the wall looks farther than it is
    res = simulate(ctrl, [-1.0, 0.0], 100, measurement_noise=noise)
    h_true = -0.5 - res.states[:, 0]
    h_seen = -0.5 - res.measured_states[:, 0]
    assert np.allclose(res.barrier_values[:, 0], h_true, atol=1e-12)
    assert h_seen.min() >= -1e-7  # what the controller saw stayed safe ...
    assert res.min_barrier == pytest.approx(h_true.min()) and res.min_barrier < -0.1  # ... x not
    assert not res.safe and res.to_dict()["safe"] is False
    nominal = simulate(ctrl, [-1.0, 0.0], 100)
    assert nominal.safe and nominal.min_barrier >= -1e-9 and nominal.min_barrier < 1e-3


def test_a_zero_disturbance_gives_the_nominal_loop(paper):
    """The loop on the controller's ``move`` path is the lean nominal loop, to rounding."""
    for solver in ("daqp", "qpmad", "osqp"):
        nom = simulate(_ctrl(paper, 20, 5, solver), PAPER_X0, 300)
        zero = simulate(_ctrl(paper, 20, 5, solver), PAPER_X0, 300, disturbance=np.zeros((300, 4)))
        assert (zero.status, zero.T) == (nom.status, nom.T) and not zero.is_nominal
        assert np.allclose(zero.states, nom.states, rtol=1e-9, atol=1e-12)
        assert rel_err(zero.J, nom.J) < 1e-9
        assert np.allclose(zero.values, nom.values, rtol=1e-9)
        assert zero.seed is None  # a given sequence draws nothing


def test_the_model_given_as_plant_is_the_nominal_loop(paper):
    ctrl = _ctrl(paper)
    nom = simulate(ctrl, PAPER_X0, 200)
    for plant in (ctrl.system, LinearSystem(ctrl.system.A.copy(), ctrl.system.B.copy())):
        res = simulate(_ctrl(paper), PAPER_X0, 200, plant=plant)
        assert res.is_nominal and np.array_equal(res.states, nom.states) and res.J == nom.J


def test_a_callable_plant_and_callable_noise(paper):
    A, B = paper.system.A, paper.system.B

    def drag(x, u):
        xn = A @ x + B @ u
        xn[2:] -= 0.05 * x[2:] * np.abs(x[2:])
        return xn

    def gust(k, x, u, rng):
        return np.array([0.0, 0.0, 0.02 * np.sin(k), rng.normal(0.0, 0.01)])

    res = simulate(_ctrl(paper), PAPER_X0, 40, plant=drag, disturbance=gust, seed=3)
    X, U, W = res.states, res.inputs, res.disturbances
    for k in range(res.T):
        assert np.allclose(X[k + 1], drag(X[k], U[k]) + W[k], rtol=0, atol=1e-14)
        assert W[k, 2] == pytest.approx(0.02 * np.sin(k))
    assert res.uncertainty["plant"] == "callable drag"
    assert res.uncertainty["disturbance"] == {"kind": "function", "name": "gust"}
    again = simulate(_ctrl(paper), PAPER_X0, 40, plant=drag, disturbance=gust, seed=3)
    assert np.array_equal(again.disturbances, W)


def test_a_nonlinear_plant_and_the_nonlinear_controller(paper):
    pytest.importorskip("casadi")
    from chmpc.nonlinear import NonlinearMPC, NonlinearSystem

    def fc(x, u):  # the double integrator with quadratic drag
        import casadi as ca

        return ca.vertcat(x[2], x[3], u[0] - 0.3 * x[2] * ca.fabs(x[2]), u[1] - 0.3 * x[3])

    plant = NonlinearSystem.from_continuous(fc, 0.2, n_x=4, n_u=2, substeps=2)
    res = simulate(_ctrl(paper), PAPER_X0, 30, plant=plant, disturbance=VEL, seed=4)
    for k in range(res.T):
        assert np.allclose(
            res.states[k + 1],
            plant.step(res.states[k], res.inputs[k]) + res.disturbances[k],
            atol=1e-12,
        )
    assert "NonlinearSystem" in res.uncertainty["plant"]

    # the NLP path: NonlinearMPC on the linear model, the nonlinear plant, noise
    nl = NonlinearMPC.from_problem(_nonlinear_problem(paper, 6, 2))
    noise = UniformNoise(bound=[0.005, 0.005, 0.0, 0.0])
    a = simulate(nl, PAPER_X0, 15, plant=plant, disturbance=VEL, measurement_noise=noise, seed=7)
    assert a.T == 15 and not a.is_nominal
    for k in range(a.T):
        assert np.allclose(
            a.states[k + 1], plant.step(a.states[k], a.inputs[k]) + a.disturbances[k], atol=1e-12
        )
    assert np.allclose(a.measured_states, a.states + a.measurement_noise, atol=1e-14)
    nl.reset()
    b = simulate(nl, PAPER_X0, 15, plant=plant, disturbance=VEL, measurement_noise=noise, seed=7)
    assert np.allclose(a.states, b.states, atol=1e-9)
    cert = analyze(nl, a)
    assert not cert.theorem_applies and "not the nominal" in cert.bound_reason


def _nonlinear_problem(sc, N, M):
    from chmpc.nonlinear import NonlinearProblem, NonlinearSystem

    return NonlinearProblem(
        NonlinearSystem.linear(sc.system), sc.problem.cost, sc.problem.constraints, N, M
    )


def test_divergence_and_failures_are_judged_on_the_true_state():
    sys1 = LinearSystem([[1.0]], [[1.0]])
    ctrl = ConstraintHorizonMPC(
        sys1, QuadraticCost([1.0], [1.0]), Constraints(inputs=InputBox([-0.1], [0.1])), N=3
    )
    res = simulate(ctrl, [1.0], 500, plant=LinearSystem([[3.0]], [[1.0]]))
    assert res.status == "diverged" and res.failure["status"] == "diverged"
    assert abs(res.failure["state"][0]) > 1e10 and res.failure["state"][0] == res.states[-1, 0]
    # an infeasible solve at the measured state: "raise" names both states, "stop" keeps them
    wall = AffineCBF([-1.0], 0.5, 0.5, name="wall")
    tight = ConstraintHorizonMPC(
        sys1,
        QuadraticCost([1.0], [1.0]),
        Constraints(inputs=InputBox([-0.01], [0.01]), barriers=[wall]),
        N=3,
        M=1,
    )
    push = np.tile([0.2], (31, 1))  # the true state drifts beyond what the input can hold
    with pytest.raises(InfeasibleError, match=r"at state x = .* \(measured state y = ") as exc:
        simulate(tight, [0.1], 30, disturbance=push[:30], measurement_noise=np.zeros((31, 1)))
    assert exc.value.step >= 1
    res = simulate(
        tight,
        [0.1],
        30,
        disturbance=push[:30],
        measurement_noise=np.zeros((31, 1)),
        on_infeasible="stop",
    )
    assert res.status == "infeasible" and "measured_state" in res.failure
    assert res.states.shape == (res.T + 1, 1) and res.measured_states.shape == (res.T + 1, 1)
    assert res.disturbances.shape == (res.T, 1) and res.measurement_noise.shape == (res.T + 1, 1)
    shifted = simulate(tight, [0.1], 30, disturbance=push[:30], on_infeasible="shifted")
    assert shifted.shifted.any()
    assert np.allclose(
        shifted.states[1:], shifted.states[:-1] + shifted.inputs + shifted.disturbances, atol=1e-14
    )


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"disturbance": GaussianNoise(std=[0.1, 0.1])}, "^disturbance: has dimension 2"),
        ({"disturbance": np.zeros((60, 3))}, "^disturbance: has dimension 3"),
        ({"disturbance": np.zeros((10, 4))}, "^disturbance: the sequence has 10 rows"),
        ({"measurement_noise": np.zeros((60, 4))}, "^measurement_noise: the sequence has 60 rows"),
        ({"measurement_noise": UniformNoise(bound=[0.1])}, "^measurement_noise: has dimension 1"),
        ({"plant": LinearSystem(np.eye(3), np.ones((3, 2)))}, "^plant: has 3 states and 2 inputs"),
        ({"plant": LinearSystem(np.eye(4), np.ones((4, 1)))}, "^plant: has 4 states and 1 inputs"),
        ({"plant": 3.0}, "^plant: expected a LinearSystem"),
        ({"plant": lambda x, u: x[:2]}, "^plant: returned an array of shape"),
        (
            {"disturbance": lambda k, x, u, rng: [0.0, np.nan, 0.0, 0.0]},
            "^disturbance: returned NaN",
        ),
        ({"disturbance": VEL, "seed": -1}, "^seed: must be >= 0"),
        ({"disturbance": VEL, "seed": 1.5}, "^seed: expected an integer"),
        ({"disturbance": VEL, "seed": True}, "^seed: expected an integer"),
        ({"seed": "x"}, "^seed: expected an integer"),
    ],
)
def test_bad_uncertainty_arguments_name_the_argument(paper, kwargs, match):
    ctrl = _ctrl(paper)
    with pytest.raises(ConfigurationError, match=match):
        simulate(ctrl, PAPER_X0, 60, **kwargs)
    # nothing is lost: the controller still runs its loops as before
    assert simulate(ctrl, PAPER_X0, 200).J == simulate(_ctrl(paper), PAPER_X0, 200).J


def test_the_result_dict_tells_what_the_loop_ran_with(paper):
    res = simulate(
        _ctrl(paper), PAPER_X0, 20, disturbance=VEL, measurement_noise=np.zeros((21, 4)), seed=9
    )
    d = json.loads(json.dumps(res.to_dict(), allow_nan=False))
    assert d["nominal"] is False and d["seed"] == 9
    assert d["uncertainty"]["disturbance"]["kind"] == "gaussian"
    assert d["uncertainty"]["measurement_noise"] == {"kind": "sequence", "rows": 21}
    assert np.array_equal(d["disturbances"], res.disturbances)
    assert len(d["measured_states"]) == len(d["states"]) == res.T + 1
    nom = simulate(_ctrl(paper), PAPER_X0, 200).to_dict()
    assert nom["nominal"] is True and nom["safe"] is True and "disturbances" not in nom


# ---------------------------------------------------------------------------------------------
# certificates
# ---------------------------------------------------------------------------------------------


def test_certificates_refuse_a_loop_that_is_not_nominal():
    """Pretending that a disturbed loop is nominal gives a false bound; analyze refuses it."""
    sc = load_scenario("paper-certificate")
    ctrl = sc.controller(20, 10)
    res = simulate(ctrl, sc.x0, 150, disturbance=GaussianNoise(std=[0, 0, 0.1, 0.1]), seed=0)
    pretend = analyze(ctrl, dataclasses.replace(res, uncertainty=None), a_posteriori=False)
    assert pretend.theorem_applies and res.J > pretend.bound  # an unsound claim ...
    for samples in ("proof", "predicted", "trajectory"):
        cert = analyze(ctrl, res, samples=samples)  # ... that analyze does not make
        assert not cert.theorem_applies and cert.alpha is None and cert.bound is None
        assert cert.hypotheses["nominal closed loop"] is False and cert.solves == 0
        assert cert.bound_reason.startswith("not the nominal closed loop (disturbance gaussian)")
        assert not cert.a_posteriori.applies and cert.a_posteriori.bound is None
        assert not cert.bracket.applies and cert.bracket.ratio is None
        assert cert.to_dict()["theorem_applies"] is False
    ev = ValueFunctionEvaluator(ctrl)
    assert "not the nominal" in a_posteriori_bound(res, 0.0).reason
    assert "not the nominal" in optimality_bracket(ev, res).reason
    for kw in ({"plant": _plant(sc)}, {"measurement_noise": np.zeros((151, 4))}):
        cert = analyze(ctrl, simulate(ctrl, sc.x0, 150, **kw))
        assert not cert.theorem_applies and "not the nominal" in cert.bound_reason
    nominal = analyze(ctrl, simulate(ctrl, sc.x0, 1000))
    assert nominal.theorem_applies and nominal.alpha == pytest.approx(0.8594, abs=1e-3)


@pytest.mark.parametrize("feature", ["rates", "set-point", "rates and set-point", "trajectory"])
def test_a_zero_disturbance_reproduces_the_nominal_loop_with_mpc_features(feature):
    """The loop with uncertainty pays the controller's own stage cost (target, rate term, r(k))."""
    from chmpc import Reference, ReferenceTrajectory

    sysm = chmpc.double_integrator(1, dt=0.2)
    rates = "rates" in feature
    cost = chmpc.QuadraticCost([1.0, 0.1], [0.1], Rdu=[1.0] if rates else None)
    kw = {}
    if "set-point" in feature:
        kw["reference"] = Reference(target=[0.5, 0.0])
    if feature == "trajectory":
        kw["reference"] = ReferenceTrajectory(np.linspace(0, 1, 60)[:, None] * [[1.0, 0.0]])
    cons = chmpc.Constraints(chmpc.InputBox([-1.0], [1.0]))
    ctrl = chmpc.ConstraintHorizonMPC(sysm, cost, cons, N=10, M=3, **kw)
    x0 = np.array([1.0, 0.0])
    nominal = chmpc.simulate(ctrl, x0, max_steps=60)
    for extra in (
        {"disturbance": chmpc.GaussianNoise(std=[0.0, 0.0])},
        {"measurement_noise": chmpc.GaussianNoise(std=[0.0, 0.0])},
        {"plant": chmpc.LinearSystem(sysm.A * (1 + 1e-15), sysm.B)},
    ):
        ctrl.reset()
        res = chmpc.simulate(ctrl, x0, max_steps=60, seed=3, **extra)
        assert res.T == nominal.T and not res.is_nominal
        np.testing.assert_allclose(res.states, nominal.states, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(res.stage_costs, nominal.stage_costs, rtol=1e-10, atol=1e-14)
        assert res.J == pytest.approx(nominal.J, rel=1e-12)


@pytest.mark.parametrize("with_scenario", [True, False])
def test_closed_loop_figure_draws_measured_states_beside_true_ones(paper_scenario, with_scenario):
    """The data behind the figure: true states as the path, the measured ones as dots."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from chmpc.reports.figures import plot_closed_loop

    res = chmpc.simulate(
        paper_scenario.controller(13, 3),
        paper_scenario.x0,
        30,
        measurement_noise=VEL,
        seed=4,
    )
    assert res.measured_states is not None
    fig = plot_closed_loop(res, paper_scenario if with_scenario else None)
    ax = fig.axes[0]
    dots = [
        ln for ln in ax.get_lines() if ln.get_linestyle() == "None" and "measured" in ln.get_label()
    ]
    if with_scenario:  # the plane: one set of dots (px, py)
        (ln,) = dots
        np.testing.assert_array_equal(ln.get_xdata(), res.measured_states[: res.T + 1, 0])
        np.testing.assert_array_equal(ln.get_ydata(), res.measured_states[: res.T + 1, 1])
    else:  # one set per state, over time
        assert len(dots) == res.states.shape[1]
        np.testing.assert_array_equal(dots[2].get_ydata(), res.measured_states[: res.T + 1, 2])
    assert "measured" in ax.get_title()
    plt.close(fig)
    plain = plot_closed_loop(
        chmpc.simulate(paper_scenario.controller(13, 3), paper_scenario.x0, 30)
    )
    assert not [ln for ln in plain.axes[0].get_lines() if "measured" in ln.get_label()]
    plt.close(plain)
