"""Tests of ``chmpc.certificates`` (paper, Section III) and of the paper reproduction.

Ground truths used here:

* exact identities of the value functions (V_0 = 0, monotonicity in n, the Bellman recursion,
  V_N = the controller's value, V_n input-constrained only for n <= N - M) on seeded random
  systems with an input box, a state polytope and affine CBFs that are often active;
* the closed forms of Theorem 1 (alpha, beta*(M), the strict stability horizon floor(r) + 1)
  against root finding with scipy / 50-digit decimals and against the paper's reference values;
* Theorem 1's conclusion ``alpha J <= V_N(x(0))`` on random closed loops;
* an independent CVXPY + Clarabel computation of the whole beta matrix, written from
  ``shared/notes/conventions.md``;
* the two built-in paper scenarios and ``chmpc.reports.reproduce`` (files, content, determinism).
"""

from __future__ import annotations

import csv
import decimal
import functools
import json
import math

import cvxpy as cp
import numpy as np
import pytest
from helpers import lq_riccati as _riccati
from helpers import random_certificate_case as random_case
from helpers import trajectory_counterexample
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

import chmpc
from chmpc import (
    AffineCBF,
    ConstraintHorizonMPC,
    Constraints,
    InputBox,
    LinearSystem,
    MPCProblem,
    QuadraticCost,
    SolveStatus,
    StatePolytope,
    simulate,
)
from chmpc.certificates.analysis import analyze, analyze_states
from chmpc.certificates.beta import DENOMINATOR_TOL
from chmpc.certificates.theorem1 import (
    alpha_from_beta,
    beta_threshold,
    stability_constraint_horizon,
)
from chmpc.certificates.value_functions import ValueFunctionEvaluator, value_functions
from chmpc.errors import ConfigurationError
from chmpc.scenarios.loader import load_scenario

HYP = settings(max_examples=30, deadline=None, derandomize=True, database=None)


@pytest.fixture(scope="module")
def paper_scenario():
    """The built-in scenario `paper` (defined here so that this file needs no conftest)."""
    return load_scenario("paper")


# ---------------------------------------------------------------------------------------------
# helpers of this file (independent of chmpc except for building the objects under test)
# ---------------------------------------------------------------------------------------------


def _stage(Q, R, x, u):
    return float(x @ Q @ x + u @ R @ u)


def _alpha_ref(beta, M):
    """Theorem 1 in 50-digit decimal arithmetic (no overflow, no cancellation)."""
    with decimal.localcontext(decimal.Context(prec=50)):
        b = decimal.Decimal(beta)
        log_ratio = (M + 1) * b.ln() - (M - 1) * (b + 1).ln()
        return float(1 - log_ratio.exp())


def _r_ref(beta):
    """r = (log(b+1) + log b) / (log(b+1) - log b) in 50-digit decimal arithmetic."""
    with decimal.localcontext(decimal.Context(prec=50)):
        b = decimal.Decimal(beta)
        return float(((b + 1).ln() + b.ln()) / ((b + 1).ln() - b.ln()))


@functools.cache
def feasible_cases(count, group_horizons=False):
    """The first ``count`` random cases whose MPC problem is feasible at x0."""
    out, seed = [], 0
    while len(out) < count:
        prob, x0 = random_case(seed, group_horizons)
        ctrl = ConstraintHorizonMPC.from_problem(prob)
        if ctrl.solve(x0).ok:
            out.append((seed, prob, x0))
        seed += 1
        assert seed < 50 * count, "too few feasible random cases"
    return tuple(out)


@functools.cache
def converged_loops(count):
    """The first ``count`` random cases whose closed loop converges, with their certificate."""
    out, seed = [], 0
    while len(out) < count:
        prob, x0 = random_case(seed)
        ctrl = ConstraintHorizonMPC.from_problem(prob)
        res = simulate(ctrl, x0, max_steps=300, on_infeasible="stop")
        if res.status == "ok":
            out.append((seed, ctrl, x0, res, analyze(ctrl, res)))
        seed += 1
        assert seed < 50 * count, "too few converging random cases"
    return tuple(out)


def _input_only(prob):
    """The same problem without any state group acting (M = 0 for every group)."""
    c = prob.constraints
    return MPCProblem(prob.system, prob.cost, Constraints(c.inputs), prob.N, 0)


# ---------------------------------------------------------------------------------------------
# 1. exact identities of the value functions
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("group_horizons", [False, True], ids=["common-M", "per-group"])
def test_value_function_identities_on_random_systems(group_horizons):
    cases = feasible_cases(20, group_horizons)
    state_active = box_active = 0
    for i, (seed, prob, x0) in enumerate(cases):
        ctrl = ConstraintHorizonMPC.from_problem(prob)
        N = prob.N
        Q, R = prob.cost.Q, prob.cost.R
        vf = value_functions(ctrl if i % 2 else prob, x0)
        assert vf.ns == tuple(range(N + 1))
        assert vf.ok, (seed, vf.status)
        # V_0 = 0 without a solve
        assert vf.V[0] == 0.0 and vf.mu[0] is None and vf.stage[0] == 0.0
        np.testing.assert_array_equal(vf.as_array(), [vf.V[n] for n in range(N + 1)])
        for n in range(1, N + 1):
            # V_n non-decreasing in n
            assert vf.V[n] >= vf.V[n - 1] - 1e-9 * abs(vf.V[n]), (seed, n)
            # stage is l(x, mu_n(x)), and mu_n respects the input box
            u = vf.mu[n]
            assert vf.stage[n] == pytest.approx(_stage(Q, R, x0, u), rel=1e-12, abs=1e-15)
            ub = prob.constraints.inputs.upper
            assert np.all(np.abs(u) <= ub + 1e-9)
            # Bellman: V_n(x) = l(x, mu_n(x)) + V_{n-1}(f(x, mu_n(x)))
            x1 = prob.system.A @ x0 + prob.system.B @ u
            tail = value_functions(prob, x1, ns=[n - 1])
            assert tail.ok, (seed, n)
            rhs = _stage(Q, R, x0, u) + tail.V[n - 1]
            assert abs(vf.V[n] - rhs) <= 1e-8 * max(abs(vf.V[n]), 1e-12), (seed, n, vf.V[n], rhs)
        # V_N is the controller's value, mu_N its first input
        sol = ctrl.solve(x0)
        assert vf.V[N] == pytest.approx(sol.value, rel=1e-10)
        np.testing.assert_allclose(vf.mu[N], sol.u, rtol=1e-7, atol=1e-9)
        # V_n is only input-constrained while no state group acts yet: n <= N - max(M_g)
        free = value_functions(_input_only(prob), x0)
        n_free = N - max(prob.horizons)
        for n in range(1, N + 1):
            if n <= n_free:
                assert vf.V[n] == pytest.approx(free.V[n], rel=1e-9), (seed, n)
            else:
                assert vf.V[n] >= free.V[n] * (1 - 1e-9)
        if vf.V[N] > free.V[N] * (1 + 1e-6):
            state_active += 1
        if free.V[N] > _riccati(prob.system.A, prob.system.B, Q, R, N, x0)[0] * (1 + 1e-6):
            box_active += 1
    # the identities were exercised with active state/CBF constraints and active input bounds
    assert state_active >= 5, state_active
    assert box_active >= 5, box_active


def test_value_functions_subset_and_argument_errors():
    seed, prob, x0 = feasible_cases(20)[0]
    vf = value_functions(prob, x0, ns=[prob.N, 0, 1])
    assert vf.ns == (prob.N, 0, 1)
    assert set(vf.V) == {0, 1, prob.N}
    full = value_functions(prob, x0)
    for n in vf.ns:
        assert vf.V[n] == pytest.approx(full.V[n], rel=1e-12)
    with pytest.raises(ConfigurationError, match="ns"):
        value_functions(prob, x0, ns=[prob.N + 1])
    with pytest.raises(ConfigurationError, match="ns"):
        value_functions(prob, x0, ns=[-1])
    with pytest.raises(ConfigurationError):
        value_functions(prob, np.zeros(prob.n_x + 1))
    with pytest.raises(ConfigurationError, match="problem"):
        ValueFunctionEvaluator("not a problem")


def test_value_functions_infeasible_state_follow_the_convention(paper_scenario):
    """Beyond the velocity set no constrained V_n exists, the input-only ones (n <= N-M) do."""
    prob = paper_scenario.make_problem(6, 2)
    x = np.array([-0.8, 0.6, -3.0, -3.0])  # |vx| + |vy| = 6; one step changes it by <= 0.8
    vf = value_functions(prob, x)
    assert not vf.ok
    for n in range(1, 5):
        assert vf.status[n] is SolveStatus.OPTIMAL and np.isfinite(vf.V[n]), n
    for n in (5, 6):
        assert vf.status[n] is not SolveStatus.OPTIMAL
        assert math.isnan(vf.V[n]) and vf.mu[n] is None and math.isnan(vf.stage[n])


def test_bellman_at_n1_with_terminal_weight():
    seed, prob, x0 = feasible_cases(20)[0]
    P = np.eye(prob.n_x) * 3.0
    cost = QuadraticCost(prob.cost.Q, prob.cost.R, P)
    prob = MPCProblem(prob.system, cost, prob.constraints, prob.N, prob.M)
    vf = value_functions(prob, x0)
    u = vf.mu[1]
    x1 = prob.system.A @ x0 + prob.system.B @ u
    V0_at_x1 = value_functions(prob, x1, ns=[0]).V[0]
    assert vf.V[1] == pytest.approx(_stage(prob.cost.Q, prob.cost.R, x0, u) + V0_at_x1, rel=1e-9)


# ---------------------------------------------------------------------------------------------
# 2. alpha, beta*(M) and the stability constraint horizon
# ---------------------------------------------------------------------------------------------

REFERENCE_THRESHOLDS = {
    1: 1.0,
    2: 1.3247,
    3: 1.6180,
    4: 1.8906,
    5: 2.1479,
    8: 2.8580,
    10: 3.2955,
    15: 4.3093,
    19: 5.0635,
}


@pytest.mark.parametrize("M", range(1, 21))
def test_alpha_vanishes_at_the_threshold(M):
    b = beta_threshold(M)
    assert abs(alpha_from_beta(b, M)) <= 1e-9
    # the root of (b+1)^(M-1) = b^(M+1), found independently
    ref = brentq(lambda t: (M - 1) * math.log1p(t) - (M + 1) * math.log(t), 0.5, 50.0, xtol=1e-15)
    assert b == pytest.approx(ref, rel=1e-12)


@pytest.mark.parametrize(("M", "value"), sorted(REFERENCE_THRESHOLDS.items()))
def test_threshold_reference_values(M, value):
    assert beta_threshold(M) == pytest.approx(value, abs=1e-4)


def test_threshold_closed_forms_and_monotonicity():
    assert beta_threshold(1) == pytest.approx(1.0, abs=1e-12)
    assert beta_threshold(3) == pytest.approx((1 + math.sqrt(5)) / 2, abs=1e-12)  # golden ratio
    plastic = 1.324717957244746025960908854  # real root of b^3 = b + 1
    assert beta_threshold(2) == pytest.approx(plastic, abs=1e-12)
    th = [beta_threshold(M) for M in range(1, 40)]
    assert all(a < b for a, b in zip(th, th[1:], strict=False))


@HYP
@given(beta=st.floats(1e-6, 30.0), M=st.integers(1, 30))
def test_alpha_positive_iff_beta_below_threshold(beta, M):
    th = beta_threshold(M)
    assume(abs(beta - th) > 1e-9 * th)
    a = alpha_from_beta(beta, M)
    assert (a > 0) == (beta < th)
    assert a == pytest.approx(_alpha_ref(beta, M), rel=1e-9, abs=1e-9)


@HYP
@given(beta=st.floats(1e-6, 1e3))
def test_stability_constraint_horizon_is_strict_floor_plus_one(beta):
    h, r = stability_constraint_horizon(beta)
    assert r == pytest.approx(_r_ref(beta), rel=1e-9, abs=1e-12)
    assert h == max(1, math.floor(r) + 1)
    assert alpha_from_beta(beta, h) > 0
    if math.floor(r) >= 1:
        assert alpha_from_beta(beta, h - 1) <= 0
    # alpha > 0 iff M > r, checked on a few M around r
    for M in range(max(1, h - 3), h + 4):
        assert (alpha_from_beta(beta, M) > 0) == (M > r)


def test_stability_horizon_integer_r_beta_one():
    """beta = 1 gives r = 1 exactly; alpha(1, 1) = 0, so the paper's ceiling (1) is wrong."""
    h, r = stability_constraint_horizon(1.0)
    assert r == 1.0
    assert math.ceil(r) == 1 and alpha_from_beta(1.0, 1) == 0.0
    assert h == 2 and alpha_from_beta(1.0, 2) == pytest.approx(0.5)


def _beta_with_integer_r(k):
    def r(b):
        return (math.log(b + 1) + math.log(b)) / (math.log(b + 1) - math.log(b))

    return brentq(lambda b: r(b) - k, 0.9 if k == 1 else 1.01, 100.0, xtol=1e-15, rtol=1e-15)


def test_integer_r_alpha_is_zero_at_M_equal_r():
    """At r = k exactly, alpha(beta, k) is 0 (up to rounding), not > 0: ceil(r) is not enough."""
    for k in range(1, 21):
        b = _beta_with_integer_r(k)
        assert _r_ref(b) == pytest.approx(k, abs=1e-12)
        assert abs(alpha_from_beta(b, k)) <= 1e-12, k
        assert alpha_from_beta(b, k + 1) > 0.1, k
        assert b == pytest.approx(beta_threshold(k), rel=1e-12)


def test_integer_r_returns_k_plus_one():
    bad = []
    for k in range(1, 21):
        b = _beta_with_integer_r(k)
        h, _ = stability_constraint_horizon(b)
        if h != k + 1 or not alpha_from_beta(b, h) > 0:
            bad.append((k, h, alpha_from_beta(b, h)))
    assert not bad


def test_stability_horizon_large_beta():
    for e in (4, 6, 8, 10, 12, 14, 15, 17):
        beta = 10.0**e
        h, r = stability_constraint_horizon(beta)
        assert r == pytest.approx(_r_ref(beta), rel=1e-9), beta
        assert h == math.floor(r) + 1


@pytest.mark.parametrize("beta", [0.5, 1.0, 2.0, 3.3, 5.0])
def test_alpha_increases_to_one_in_M(beta):
    alphas = [alpha_from_beta(beta, M) for M in range(1, 400)]
    for a, b in zip(alphas, alphas[1:], strict=False):
        assert b >= a
        if 1.0 - b > 1e-14:
            assert b > a
    assert alphas[-1] == pytest.approx(1.0, abs=1e-12)
    # once positive, it stays positive
    first = next(i for i, a in enumerate(alphas) if a > 0)
    assert all(a > 0 for a in alphas[first:])


def test_alpha_special_values_and_errors():
    for b in (0.0, -0.0, -1e-12, -3.0):
        for M in (1, 2, 7):
            assert alpha_from_beta(b, M) == 1.0
    assert alpha_from_beta(0.3, 1) == pytest.approx(1 - 0.3**2, rel=1e-14)
    # computed in logarithms: no overflow for large M or beta
    assert alpha_from_beta(50.0, 1000) == pytest.approx(_alpha_ref(50.0, 1000), rel=1e-10)
    assert alpha_from_beta(1e300, 3) == -math.inf
    assert stability_constraint_horizon(0.0) == (1, -math.inf)
    assert stability_constraint_horizon(-1.0)[0] == 1
    with pytest.raises(ConfigurationError, match="M"):
        alpha_from_beta(1.0, 0)
    with pytest.raises(ConfigurationError, match="beta"):
        alpha_from_beta(float("nan"), 3)
    with pytest.raises(ConfigurationError, match="M"):
        beta_threshold(0)


# ---------------------------------------------------------------------------------------------
# 3. Theorem 1 on random closed loops
# ---------------------------------------------------------------------------------------------


def test_theorem1_bound_on_random_closed_loops():
    loops = converged_loops(30)
    certified = 0
    for seed, ctrl, x0, res, cert in loops:
        N, M = ctrl.N, ctrl.M
        Q, R = ctrl.cost.Q, ctrl.cost.R
        assert (cert.N, cert.M, cert.samples) == (N, M, "proof")
        # one horizon for every group: the admissible M' are 1 .. min(M, N-1)
        assert cert.admissible.values == tuple(range(1, min(M, N - 1) + 1))
        assert cert.N_tilde == N - cert.M_eff
        assert cert.beta_matrix.shape == (cert.M_eff + 1, res.T)
        # J and V_N(x0) are the closed loop's, recomputed from scratch
        J = sum(_stage(Q, R, res.states[k], res.inputs[k]) for k in range(res.T))
        assert cert.J == pytest.approx(J, rel=1e-12)
        assert cert.V_N0 == pytest.approx(ctrl.solve(x0).value, rel=1e-10)
        if cert.beta is not None:
            assert cert.alpha == alpha_from_beta(cert.beta, cert.M_eff)
        # the reported M' is the admissible one with the largest alpha
        usable = [c for c in cert.candidates if not (c["uncovered"] or c["failed"])]
        if usable and cert.alpha is not None:
            assert cert.alpha == max(c["alpha"] for c in usable)
        expect = (
            N >= 2
            and M >= 1
            and cert.beta is not None
            and cert.alpha > 0
            and cert.hypotheses["values computed"]
            and cert.uncovered == 0
        )
        assert cert.theorem_applies == expect
        if cert.theorem_applies:
            certified += 1
            slack = 1e-9 * (1.0 + abs(cert.V_N0))
            assert cert.alpha * cert.J <= cert.V_N0 + slack, seed
            assert cert.alpha_J_le_VN is True
            assert cert.bound == pytest.approx(cert.V_N0 / cert.alpha, rel=1e-12)
            assert cert.J <= cert.bound * (1 + 1e-9)
            assert cert.bound_reason == ""
        else:
            assert cert.bound is None and cert.alpha_J_le_VN is None
            assert cert.bound_reason
    # the property was exercised, and not only vacuously
    assert certified >= 5, certified
    assert certified < len(loops)


_counterexample = trajectory_counterexample


def test_trajectory_certificate_is_sound():
    ctrl, res = _counterexample()
    cert = analyze(ctrl, res)
    assert res.status == "ok"
    assert not cert.theorem_applies or cert.alpha_J_le_VN


def test_counterexample_fails_assumption_1_at_the_predicted_states():
    """Why the counterexample is no contradiction of Theorem 1: Assumption 1 fails off the loop."""
    ctrl, res = _counterexample()
    T, M = res.T, ctrl.M
    # beta over the closed-loop states only (as the paper does) gives a large alpha ...
    traj = analyze_states(ctrl, res.states[:T])
    alpha = alpha_from_beta(traj.beta, M)
    assert alpha > 0.9
    assert alpha * res.J > 2 * res.open_loop_value
    # ... and the certificate reports the violated inequality honestly when it claims to apply
    cert = analyze(ctrl, res)
    assert cert.alpha_J_le_VN is (False if cert.theorem_applies else None)
    # the relaxed dynamic-programming inequality V(x) - V(x+) >= alpha l(x, u) fails at k = 0
    V = res.values
    assert V[0] - V[1] < alpha * res.stage_costs[0]
    # beta over the closed-loop states plus the states predicted by the (N-1)-step problem from
    # every x(k+1) (where the proof applies its induction) leaves no alpha > 0
    tail = ValueFunctionEvaluator(ctrl).tail(ctrl.N - 1)
    pred = [tail.solve(res.states[k]).states[:M] for k in range(1, T + 1)]
    wide = analyze_states(ctrl, np.vstack([res.states[:T], *pred]))
    assert wide.beta > traj.beta
    assert wide.alpha <= 0


# ---------------------------------------------------------------------------------------------
# 4. the beta matrix against an independent CVXPY + Clarabel computation
# ---------------------------------------------------------------------------------------------


class _CvxTail:
    """The n-step problem of the conventions note in CVXPY: states as variables.

    Input box at every step; the state polytope on x(1) .. x(k); the CBF condition
    h(x(i+1)) >= (1 - gamma) h(x(i)) for i = 0 .. k-1, with k = max(0, n - (N - M)).
    """

    def __init__(self, A, B, Q, R, n, k, ub, poly, cbf):
        nx, nu = B.shape
        self.x0 = cp.Parameter(nx)
        X, U = cp.Variable((n + 1, nx)), cp.Variable((n, nu))
        cons = [X[0] == self.x0]
        cons += [X[i + 1] == A @ X[i] + B @ U[i] for i in range(n)]
        cons += [U <= ub, U >= -ub]
        H, h = poly
        cons += [H @ X[i] <= h for i in range(1, k + 1)]
        c, d, gamma = cbf
        cons += [c @ X[i + 1] + d >= (1 - gamma) * (c @ X[i] + d) for i in range(k)]
        obj = sum(cp.quad_form(X[i], Q) + cp.quad_form(U[i], R) for i in range(n))
        self.prob, self.U, self.Q, self.R = cp.Problem(cp.Minimize(obj), cons), U, Q, R

    def __call__(self, x):
        self.x0.value = x
        self.prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
        assert self.prob.status == cp.OPTIMAL
        u0 = np.asarray(self.U.value[0])
        return float(self.prob.value), _stage(self.Q, self.R, x, u0)


BRUTE_CASES = {
    # 1-D double integrator, velocity >= -0.3 as a CBF: active; alpha < 0
    "double-integrator": dict(
        A=None, dt=0.3, Q=np.diag([1.0, 0.2]), R=np.array([[0.1]]), N=5, M=2, d=0.3, gamma=0.5
    ),
    # a stable 2-state system with the same constraints: active, and alpha > 0
    "stable-2state": dict(
        A=np.array([[0.8, 0.4], [0.0, 0.3]]),
        dt=None,
        Q=np.diag([1.0, 0.1]),
        R=np.array([[0.05]]),
        N=5,
        M=3,
        d=0.3,
        gamma=0.6,
    ),
}


@pytest.mark.parametrize("name", sorted(BRUTE_CASES))
def test_beta_matrix_brute_force(name):
    cfg = BRUTE_CASES[name]
    if cfg["A"] is None:
        sysm = chmpc.double_integrator(1, dt=cfg["dt"])
        x0 = np.array([1.2, 0.0])
    else:
        sysm = LinearSystem(cfg["A"], [[0.2], [1.0]])
        x0 = np.array([2.0, 0.0])
    A, B, Q, R, N, M = sysm.A, sysm.B, cfg["Q"], cfg["R"], cfg["N"], cfg["M"]
    ub = np.array([1.0])
    poly = (np.array([[0.0, 1.0], [0.0, -1.0]]), np.array([1.0, 1.0]))  # |v| <= 1
    cbf = (np.array([0.0, 1.0]), cfg["d"], cfg["gamma"])  # h = v + d
    cons = Constraints(InputBox(-ub, ub), (), (StatePolytope(*poly),), (AffineCBF(*cbf),))
    ctrl = ConstraintHorizonMPC(sysm, QuadraticCost(Q, R), cons, N, M)
    res = simulate(ctrl, x0, max_steps=200)
    assert res.status == "ok"
    # the constraints matter: the loop without state groups is much cheaper
    free = simulate(
        ConstraintHorizonMPC(sysm, QuadraticCost(Q, R), Constraints(cons.inputs), N, 0), x0
    )
    assert res.J > 1.2 * free.J

    tol_rel = 1e-4  # large, so that a few entries are excluded
    cert = analyze(ctrl, res, denominator_tol=tol_rel, samples="trajectory", M_eff=M)
    tol_abs = tol_rel * res.open_loop_value
    assert cert.denominator_tol == pytest.approx(tol_abs, rel=1e-12)
    assert cert.M_eff == M and not cert.is_certificate

    Nt = N - M
    tails = {n: _CvxTail(A, B, Q, R, n, max(0, n - Nt), ub, poly, cbf) for n in range(Nt, N + 1)}
    ref = np.full((M + 1, res.T), np.nan)
    den = np.full((M + 1, res.T), np.nan)
    for k in range(res.T):
        x = res.states[k]
        V, L = {}, {}
        for n, tail in tails.items():
            V[n], L[n] = tail(x)
        ref[0, k], den[0, k] = V[Nt + 1] / V[Nt] - 1, V[Nt]
        for r in range(1, M + 1):
            ref[r, k], den[r, k] = V[Nt + r] / L[Nt + r] - 1, L[Nt + r]

    # the entries not taken from the solver are exactly those below the tolerance
    assert not np.any(np.abs(np.log(den / tol_abs)) < 0.01), "ambiguous denominators"
    tiny = den < tol_abs
    assert tiny.any() and not tiny.all()
    how = np.full(tiny.shape, "solver", dtype=object)
    for e in cert.excluded:
        how[e["row"], e["sample"]] = e["how"]
    np.testing.assert_array_equal(how != "solver", tiny)
    assert len(cert.excluded) == int(tiny.sum())
    assert cert.excluded_samples == int(tiny.any(axis=0).sum())
    assert all(e["how"] in ("closed form", "uncovered", "trivial") for e in cert.excluded)
    # near the origin no constraint is active: every such entry is evaluated in closed form
    assert (how[tiny] == "closed form").all() and cert.uncovered == 0
    # entry by entry: from the solver, and in closed form (exact where nothing is active)
    ok = ~tiny
    np.testing.assert_allclose(cert.beta_matrix[ok], ref[ok], rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(cert.beta_matrix[tiny], ref[tiny], rtol=1e-4, atol=1e-7)

    # beta, its position, the row maxima, alpha, r, the horizon and the bound
    beta = float(np.max(ref))
    assert cert.beta == pytest.approx(beta, rel=1e-5)
    assert cert.beta == np.nanmax(cert.beta_matrix)
    assert cert.beta_matrix[cert.beta_argmax] == cert.beta
    for r in range(M + 1):
        assert cert.beta_rows_max[r] == pytest.approx(np.max(ref[r]), rel=1e-5)
    assert cert.alpha == pytest.approx(_alpha_ref(beta, M), rel=1e-4, abs=1e-6)
    h, r = stability_constraint_horizon(cert.beta)
    assert (cert.stability_constraint_horizon, cert.r) == (h, r)

    # with the predicted states: the same trajectory part, and the predicted part entry by
    # entry against the same brute force, at states checked through the Bellman chain
    full = analyze(ctrl, res, denominator_tol=tol_rel, samples="predicted", M_eff=M)
    assert full.is_certificate
    np.testing.assert_allclose(full.beta_matrix, cert.beta_matrix, rtol=1e-12)
    Z = full.predicted_states
    assert Z.shape == (1 + res.T * (M - 1), sysm.n_x)
    ev = ValueFunctionEvaluator(ctrl)
    for k in range(res.T):
        z = res.states[k + 1]
        for j in range(1, M):
            mu = ev.evaluate(z, [N - j]).mu[N - j]
            z = sysm.A @ z + sysm.B @ mu
            np.testing.assert_allclose(Z[1 + k * (M - 1) + j - 1], z, rtol=1e-6, atol=1e-8)
    refp = np.full((M + 1, Z.shape[0]), np.nan)
    for k, x in enumerate(Z):
        V, L = {}, {}
        for n, tail in tails.items():
            V[n], L[n] = tail(x)
        if V[Nt] >= tol_abs:
            refp[0, k] = V[Nt + 1] / V[Nt] - 1
        for r in range(1, M + 1):
            if L[Nt + r] >= tol_abs:
                refp[r, k] = V[Nt + r] / L[Nt + r] - 1
    okp = np.isfinite(full.predicted_beta_matrix) & np.isfinite(refp)
    assert okp.sum() > 0.5 * np.isfinite(refp).sum()
    np.testing.assert_allclose(full.predicted_beta_matrix[okp], refp[okp], rtol=1e-5, atol=1e-9)
    both = np.hstack([full.beta_matrix, full.predicted_beta_matrix])
    assert full.beta == np.nanmax(both)
    assert full.beta >= max(beta, float(np.nanmax(refp))) * (1 - 1e-5)
    assert cert.r == pytest.approx(_r_ref(beta), rel=1e-5)
    if name == "stable-2state":
        assert cert.alpha > 0 and cert.theorem_applies
        assert cert.bound == pytest.approx(res.open_loop_value / cert.alpha, rel=1e-12)
        assert res.J <= cert.bound
    else:
        assert cert.alpha <= 0 and not cert.theorem_applies
        assert cert.bound is None and "alpha" in cert.bound_reason
    assert cert.row_labels[0] == f"7a: V_{Nt + 1}/V_{Nt} - 1"
    assert len(cert.row_labels) == M + 1

    # analyze_states over the same states reproduces the matrix (V_N is largest at x(0))
    assert int(np.argmax(res.values)) == 0
    cs = analyze_states(ctrl, res.states[: res.T], denominator_tol=tol_rel)
    assert cs.denominator_tol == pytest.approx(cert.denominator_tol, rel=1e-9)
    assert cs.M_eff == M and cs.samples == "states" and not cs.is_certificate
    np.testing.assert_allclose(cs.beta_matrix, cert.beta_matrix, rtol=1e-9, atol=1e-12)
    assert cs.beta == pytest.approx(cert.beta, rel=1e-9)
    assert cs.J is None and cs.V_N0 is None and cs.bound is None and cs.alpha_J_le_VN is None
    d = cert.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["beta_matrix"][0] == [None if not np.isfinite(v) else v for v in cert.beta_matrix[0]]


# ---------------------------------------------------------------------------------------------
# 5. edge cases
# ---------------------------------------------------------------------------------------------


def _paper_like(N, M):
    sc = load_scenario("paper-certificate")
    ctrl = sc.controller(N, M)
    return ctrl, simulate(ctrl, sc.x0, max_steps=200)


def test_M_equal_N_is_certified_with_N_tilde_at_least_one():
    """M = N: Theorem 1 holds with any Ñ' >= 1 (the Grüne-Rantzer setting at Ñ' = 1)."""
    ctrl, res = _paper_like(20, 20)
    cert = analyze(ctrl, res)
    assert cert.admissible.values == tuple(range(1, 20))
    assert "M = N is certified" in cert.admissible.reason
    assert cert.theorem_applies and 1 <= cert.N_tilde <= 19
    assert cert.alpha == max(c["alpha"] for c in cert.candidates)
    assert cert.alpha * res.J <= res.open_loop_value * (1 + 1e-9)
    # the same loop as M = 19 (the constraints are never active in paper-certificate), and the
    # same certificate: Ñ' = 1 is admissible for both
    c19 = analyze(*_paper_like(20, 19))
    assert c19.alpha == pytest.approx(cert.alpha, rel=1e-9)
    # a short horizon: M = N = 6 with Ñ' >= 1
    ctrl, res = _paper_like(6, 6)
    cert = analyze(ctrl, res)
    assert cert.admissible.values == (1, 2, 3, 4, 5)
    assert cert.M_eff in cert.admissible.values and cert.N_tilde == 6 - cert.M_eff
    k = 0
    VN, l0 = res.values[k], ctrl.cost.stage(res.states[k], res.inputs[k])
    assert cert.beta_matrix[0, k] == pytest.approx(VN / l0 - 1, rel=1e-9)  # 7b, n = N at x(0)


def test_M_zero_and_N_one():
    ctrl, res = _paper_like(6, 0)
    cert = analyze(ctrl, res)
    assert not cert.theorem_applies and cert.beta is None and cert.alpha is None
    assert cert.M_eff is None and cert.admissible.values == ()
    assert cert.bound is None and "M = 0" in cert.bound_reason
    json.dumps(cert.to_dict(), allow_nan=False)
    # the a-posteriori estimate needs no assumption and is still given
    assert cert.a_posteriori is not None and cert.a_posteriori.alpha is not None
    # N = 1, M = 1: Theorem 1 needs N >= 2
    ctrl, res = _paper_like(1, 1)
    cert = analyze(ctrl, res)
    assert not cert.theorem_applies and cert.hypotheses["N >= 2"] is False
    assert "N >= 2" in cert.bound_reason
    # N = 1, M = 0
    ctrl, res = _paper_like(1, 0)
    cert = analyze(ctrl, res)
    assert not cert.theorem_applies and cert.bound is None


def test_analyze_rejects_a_foreign_closed_loop():
    sc = load_scenario("paper-certificate")
    res = sc.simulate(6, 2, max_steps=50)
    for N, M in ((5, 2), (6, 3)):
        with pytest.raises(ConfigurationError, match="closed_loop"):
            analyze(sc.controller(N, M), res)
    with pytest.raises(ConfigurationError, match="controller"):
        analyze(sc.problem, res)
    with pytest.raises(ConfigurationError, match="closed_loop"):
        analyze(sc.controller(6, 2), "not a result")
    with pytest.raises(ConfigurationError, match="states"):
        analyze_states(sc.controller(6, 2), np.zeros((3, 5)))
    with pytest.raises(ConfigurationError, match="states"):
        analyze_states(sc.controller(6, 2), np.full((2, 4), np.nan))


def test_analyze_states_over_several_loops():
    """A beta over the union of two loops' states is at least each loop's beta."""
    sc = load_scenario("paper-certificate")
    ctrl = sc.controller(8, 4)
    starts = [sc.x0, np.array([0.5, -0.2, 0.3, -0.3])]
    loops = [simulate(ctrl, x, max_steps=200) for x in starts]
    certs = [analyze(ctrl, r) for r in loops]
    union = analyze_states(ctrl, np.vstack([r.states[: r.T] for r in loops]))
    assert union.J is None and union.bound is None
    if union.theorem_applies:
        assert "states only" in union.bound_reason
    for c in certs:
        assert union.beta >= c.beta * (1 - 1e-9)
    assert union.beta == pytest.approx(max(c.beta for c in certs), rel=1e-9)
    # the default exclusion tolerance is relative to the largest V_N over the states
    VN = max(r.values.max() for r in loops)
    assert union.denominator_tol == pytest.approx(DENOMINATOR_TOL * VN, rel=1e-9)


# ---------------------------------------------------------------------------------------------
# 6. the paper scenarios
# ---------------------------------------------------------------------------------------------


def _certificate_at(M, N=20):
    sc = load_scenario("paper-certificate")
    ctrl = sc.controller(N, M)
    res = sc.simulate(N, M)
    assert res.status == "ok"
    return analyze(ctrl, res)


def test_paper_certificate_alpha_positive_at_M8():
    cert = _certificate_at(8)
    assert cert.alpha > 0 and cert.theorem_applies and cert.alpha_J_le_VN
    assert cert.J <= cert.bound


def test_paper_certificate_alpha_turns_positive_at_M5():
    """What the scenario file states: beta = 2.13 at every M, so alpha > 0 exactly from M = 5."""
    assert _certificate_at(4).alpha <= 0
    c5 = _certificate_at(5)
    assert c5.alpha > 0 and c5.theorem_applies and c5.alpha_J_le_VN
    assert c5.stability_constraint_horizon == 5


def test_paper_certificate_alpha_sign_matches_the_stability_horizon():
    certs = {M: _certificate_at(M) for M in range(1, 20)}
    for M, c in certs.items():
        assert (c.alpha > 0) == (M >= c.stability_constraint_horizon), M
        assert (c.alpha > 0) == (c.beta < beta_threshold(M)), M
    # the bound improves in M up to M = 18 (at M = 19 a predicted state raises beta from 2.13
    # to 2.30, which the reproduction report shows) and tends to J
    bounds = [certs[M].bound for M in range(8, 19)]
    assert all(b2 <= b1 for b1, b2 in zip(bounds, bounds[1:], strict=False))
    assert certs[19].bound / certs[19].J < 1.01


def test_paper_myopia_of_a_one_step_constraint_horizon(paper_scenario):
    j1 = paper_scenario.simulate(20, 1)
    j3 = paper_scenario.simulate(20, 3)
    assert j1.status == j3.status == "ok"
    assert j1.min_barrier >= -1e-9 and j3.min_barrier >= -1e-9
    assert j1.J > 1.10 * j3.J


# ---------------------------------------------------------------------------------------------
# 7. chmpc.reports.reproduce
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    from chmpc.reports.reproduce import reproduce

    a, b = tmp_path_factory.mktemp("rep_a"), tmp_path_factory.mktemp("rep_b")
    return reproduce(a, quick=True, progress=False), reproduce(b, quick=True, progress=False)


def _paper_part_names():
    """The files of Table 1, Fig. 2 and Fig. 3 for the three parameter sets."""
    names = set()
    for key in ("paper", "paper-certificate", "paper-terminal"):
        names |= {f"table1_{key}.csv", f"table1_{key}.json"}
        for fig in ("fig2", "fig3"):
            names |= {f"{fig}_{key}.{ext}" for ext in ("png", "svg", "csv", "json")}
    return names


def test_reproduce_writes_every_listed_file(reproduced):
    res, _ = reproduced
    names = {p.name for p in res.files}
    assert _paper_part_names() | {"timings.json", "report.md"} <= names
    assert len(res.files) == len(names)  # nothing listed twice
    assert {p.name for p in res.out.iterdir()} == names  # nothing written that is not listed
    for p in res.files:
        assert p.parent == res.out and p.is_file() and p.stat().st_size > 0, p
        data = p.read_bytes()
        if p.suffix == ".png":
            assert data.startswith(b"\x89PNG\r\n\x1a\n")
        elif p.suffix == ".svg":
            assert b"<svg" in data[:2000]
        elif p.suffix == ".json":
            json.loads(data)
        elif p.suffix == ".csv":
            rows = list(csv.reader(data.decode().splitlines()))
            assert len(rows) >= 2
    timings = json.loads((res.out / "timings.json").read_text())
    assert set(timings["parts_s"]) == set(res.timings)
    assert set(timings["comparison_solve_times"]) == {r["name"] for r in res.comparison.rows}


def test_reproduce_numbers_are_the_library_numbers(reproduced, paper_scenario):
    res, _ = reproduced
    t1 = json.loads((res.out / "table1_paper.json").read_text())
    rows = {(r["N"], r["M"]): r for r in t1["rows"]}
    assert rows[6, 9]["status"] == "N.A." and rows[6, 9]["J"] is None
    direct = paper_scenario.simulate(20, 3)
    assert rows[20, 3]["J"] == pytest.approx(direct.J, rel=1e-12)
    with (res.out / "table1_paper.csv").open() as fh:
        table = list(csv.reader(fh))
    assert table[0] == ["N"] + [f"M={m}" for m in t1["M"]]
    row20 = next(r for r in table if r[0] == "20")
    assert float(row20[1 + t1["M"].index(3)]) == pytest.approx(direct.J, rel=1e-12)
    f2 = json.loads((res.out / "fig2_paper-certificate.json").read_text())
    by_m = {r["M"]: r for r in f2["rows"]}
    cert = _certificate_at(8)
    assert by_m[8]["alpha"] == pytest.approx(cert.alpha, rel=1e-12)
    assert by_m[8]["bound"] == pytest.approx(cert.bound, rel=1e-12)
    assert by_m[8]["beta_threshold"] == pytest.approx(beta_threshold(8), rel=1e-12)


def test_reproduce_report(reproduced):
    res, _ = reproduced
    text = (res.out / "report.md").read_text()
    assert "`paper`" in text and "`paper-certificate`" in text
    assert any(
        line.startswith("#") and "Where the results differ" in line for line in text.splitlines()
    )
    for name in ("table1_paper.csv", "fig2_paper-certificate.png", "fig3_paper.png"):
        assert name in text
    # every claim that fails or was not checked is listed under "Where the results differ"
    tail = text.split("Where the results differ", 1)[1]
    for key, checks in res.checks.items():
        for c in checks:
            if c["verdict"] != "holds":
                assert c["claim"] in tail, (key, c["claim"])
        n = {v: sum(c["verdict"] == v for c in checks) for v in ("holds", "fails", "not checked")}
        summary = f"{n['holds']} hold, {n['fails']} fail, {n['not checked']} not checked"
        assert summary in text, (key, summary)


def test_reproduce_a_vacuous_claim_is_not_checked(reproduced):
    """With `paper`, alpha <= 0 for every M: Theorem 1 claims nothing there."""
    res, _ = reproduced
    assert all(r["alpha"] <= 0 for r in res.fig2["paper"]["rows"])
    by = {c["claim"]: c for c in res.checks["paper"]}
    theorem = by["Theorem 1 holds numerically: alpha J <= V_N(x0) whenever alpha > 0"]
    assert theorem["verdict"] == "not checked" and theorem["holds"] is None
    for claim in (
        "the bound improves monotonically in M (M = 8 .. 19)",
        "the bound is reasonably tight (within 10% of J at the largest M)",
    ):
        assert by[claim]["verdict"] == "not checked", claim


def test_reproduce_progress_counts_every_closed_loop(reproduced):
    """The bar's total is every closed loop of every part, comparison and gamma sweep included."""
    res, _ = reproduced
    p = res.progress
    n_table = sum(len(t["rows"]) for t in res.table1.values())
    n_fig = sum(len(f["rows"]) for f in res.fig2.values()) + sum(
        len(f["runs"]) for f in res.fig3.values()
    )
    n_cmp = len(res.comparison.rows) + 2 * len(res.comparison.gamma_sweep["gamma"])
    n_sens = sum(len(s["rows"]) * (1 + len(s["dts"])) for s in res.sensitivity.values())
    assert res.sensitivity and n_sens  # the fitted set's table runs loops too
    assert p["closed_loops"] == p["closed_loops_planned"] == n_table + n_fig + n_cmp + n_sens
    assert p["work"] == p["work_planned"]


def test_reproduce_paper_terminal(reproduced):
    """The issue's numbers: J(M=1) and J(M>=3) of `paper-terminal` for N = 6, 13, 20."""
    res, _ = reproduced
    J = {(r["N"], r["M"]): r["J"] for r in res.table1["paper-terminal"]["rows"]}
    for N, j1, j3 in ((6, 141.5, 128.0), (13, 141.0, 127.5), (20, 140.9, 127.3)):
        assert round(J[N, 1], 1) == j1 and all(
            round(J[N, m], 1) == j3 for m in (3, 5, 7, 9) if m < N
        ), N
    by = {c["claim"]: c["verdict"] for c in res.checks["paper-terminal"]}
    assert by["M = 1 is 10-13% costlier than M >= 3"] == "holds"
    assert by["J is almost flat in N for M >= 3 (spread below 5%)"] == "holds"
    text = (res.out / "report.md").read_text()
    section = text.split("## Parameter set `paper-terminal`", 1)[1].split("\n## ", 1)[0]
    assert "terminal weight P" in section
    assert (
        "uses no terminal cost" in section and "hypothesis about the paper's experiments" in section
    )


def test_reproduce_says_why_the_unconstrained_column_costs_more(reproduced):
    res, _ = reproduced
    J = {(r["N"], r["M"]): r for r in res.table1["paper"]["rows"]}
    assert J[6, 0]["J"] > max(J[6, m]["J"] for m in (1, 3, 5))
    assert J[6, 0]["max_abs_input"] < 2.0  # the inputs do not saturate
    text = (res.out / "report.md").read_text()
    section = text.split("## Parameter set `paper`", 1)[1].split("\n## ", 1)[0]
    assert f"At N = 6 the unconstrained loop costs more (J = {J[6, 0]['J']:.4f})" in section
    assert "not input saturation" in section
    other = text.split("## Parameter set `paper-certificate`", 1)[1].split("\n## ", 1)[0]
    assert "the unconstrained loop costs more" not in other  # equal columns there


def test_reproduce_gamma_table_says_why_a_cell_is_empty(reproduced):
    res, _ = reproduced
    text = (res.out / "report.md").read_text()
    gamma = text.split("Gamma sweep", 1)[1]
    assert "| 0.5 | infeasible at step 0 | – | – |" in gamma
    assert "A cell is" in gamma and "infeasible at step k" in gamma


def test_reproduction_page_quotes_a_full_run(reproduced):
    """docs/reproduction.md's numbers are those of a full run (rewrite: bench/reproduction_doc.py).

    Table 1 is whole in the quick run; Fig. 2 is computed here on the full grid.
    """
    from pathlib import Path

    from chmpc.reports.doc_numbers import BEGIN, END, reproduction_numbers
    from chmpc.reports.reproduce import PAPER_SCENARIOS, _fig2, grid

    res, _ = reproduced
    g = grid(False)
    quoted_sets = ("paper", "paper-certificate", "paper-terminal")  # the sets the page quotes
    assert set(quoted_sets) <= set(PAPER_SCENARIOS)
    fig2 = {k: _fig2(load_scenario(k), g, lambda: None) for k in quoted_sets}
    page = (Path(__file__).resolve().parent.parent / "docs" / "reproduction.md").read_text()
    quoted = BEGIN + page.split(BEGIN, 1)[1].split(END, 1)[0] + END
    assert quoted == reproduction_numbers(res.table1, fig2), (
        "docs/reproduction.md is stale: run `chmpc reproduce --out results` and"
        " `python bench/reproduction_doc.py results`"
    )


def test_reproduce_paper_parts_are_deterministic(reproduced):
    """Tables, figure data and figures (PNG and SVG) are byte-identical on a second run."""
    a, b = reproduced
    names = sorted(_paper_part_names())
    differ = [n for n in names if (a.out / n).read_bytes() != (b.out / n).read_bytes()]
    assert not differ, differ


def test_reproduce_is_deterministic(reproduced):
    a, b = reproduced
    names = sorted({p.name for p in a.files} - {"timings.json"})
    differ = [n for n in names if (a.out / n).read_bytes() != (b.out / n).read_bytes()]
    assert not differ, differ


def test_reproduce_labels_the_fitted_set_and_shows_its_fragility(reproduced):
    """paper-fit: a fit, its literal reading, its terminal weight, and infeasible at dt = 0.1."""
    res, _ = reproduced
    sens = res.sensitivity["paper-fit"]
    by = {(r["N"], r["M_paper"]): r for r in sens["rows"]}
    assert sens["dts"][-1] == 0.1
    for N in (6, 13, 20):
        assert by[N, 1]["dt2"]["status"] == "infeasible"  # the round dt: N - Ñ = 1 infeasible
        for k in (0, 1):  # dt +- 0.0005 moves J by about 0.5 % (N - Ñ = 3) to 1.7 % (N - Ñ = 1)
            assert 0.001 < abs(by[N, 3][f"dt{k}"]["change"]) < 0.01
            assert 0.005 < abs(by[N, 1][f"dt{k}"]["change"]) < 0.02
    text = (res.out / "report.md").read_text()
    section = text.split("## Parameter set `paper-fit`", 1)[1].split("\n## ", 1)[0]
    for needle in ("A fit, not the paper's setting", "literally", "FITTED", "**Fragile**"):
        assert needle in section, needle
    t1 = {(r["N"], r["M"]): r for r in res.table1["paper-fit"]["rows"]}
    assert t1[13, 1]["M_chmpc"] == 2 and t1[13, 0]["M_chmpc"] == 0


def test_results_print_in_one_short_line():
    """``print(loop)`` showed 9.5k characters and ``print(cert)`` 22k (issue 20, item 1)."""
    sc = load_scenario("paper-certificate")
    ctrl = sc.controller(20, 10)
    loop = sc.simulate(20, 10, controller=ctrl)
    cert = analyze(ctrl, loop)
    text = {repr(loop), repr(cert), repr(cert.per_inequality), repr(cert.a_posteriori)}
    assert all(len(t) < 200 and "\n" not in t for t in text)
    assert repr(loop).startswith("ClosedLoopResult(status='ok', T=33, J=58.2141, N=20, M=10")
    assert f"alpha={cert.alpha:.6g}" in repr(cert) and "per_inequality_alpha=0.99999" in repr(cert)
