"""Soundness of every certificate chmpc reports, and what each one says it checked.

Ground truths:

* the conclusion of each certificate, recomputed from the closed loop: ``alpha J <= V_N(x0)``
  and the relaxed dynamic-programming inequality ``V_N(x(k)) - V_N(x(k+1)) >= alpha l(x(k), u(k))``
  at every step, with ``V_N(x(T))`` solved anew;
* ``V_N^full(x0) <= V_{4N}^full(x0)`` (monotone in the horizon) and ``<= J``;
* the ratios near the origin against the same ratios at a scaled-up state (both are
  homogeneous of degree 0 where no constraint is active), solved by the QP;
* closed loops on which the previous certificate (alpha with the problem's M) was unsound.

The property test's families: one constraint horizon, per-group horizons, no state constraints,
and the MPC features under which every certificate is claimed (terminal weight, terminal set,
state set-point, outputs with output weights and an output box; ``chmpc.certificates.scope``).
It runs ``CHMPC_SOUNDNESS_EXAMPLES`` seeded random problems per family (default
60; ten times that before a release: ``CHMPC_SOUNDNESS_EXAMPLES=600 python -m pytest -q
tests/test_certificates.py``).
"""

from __future__ import annotations

import json
import math
import os
import warnings

import cvxpy as cp
import numpy as np
import pytest
from helpers import (
    CBF_FORM_FEATURES,
    CERTIFICATE_FEATURES,
    random_certificate_case,
    trajectory_counterexample,
    with_cbf_form,
    with_certificate_feature,
)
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
from chmpc.certificates import admissible_horizons, analyze, fully_constrained
from chmpc.certificates.per_inequality import VALUE_RTOL
from chmpc.certificates.value_functions import ValueFunctionEvaluator
from chmpc.errors import ConfigurationError
from chmpc.scenarios.loader import load_scenario

EXAMPLES = int(os.environ.get("CHMPC_SOUNDNESS_EXAMPLES", "60"))
SOUND = settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None)
SLACK = 1e-9


def _loop(seed, group_horizons=False, state_groups=True, feature=None):
    if group_horizons == "mixed":
        group_horizons = seed % 2 == 1
    prob, x0 = random_certificate_case(seed, group_horizons, state_groups)
    if feature in CBF_FORM_FEATURES:
        prob = with_cbf_form(prob, x0, seed, feature)
    elif feature is not None:
        prob = with_certificate_feature(prob, x0, seed, feature)
    ctrl = ConstraintHorizonMPC.from_problem(prob)
    if not ctrl.solve(x0).ok:
        return None
    res = simulate(ctrl, x0, max_steps=300, on_infeasible="stop")
    return (prob, ctrl, res) if res.T else None


def _VN_final(ctrl, res):
    kw = {"u_prev": res.inputs[res.T - 1]} if ctrl.problem.has_rates and res.T else {}
    sol = ValueFunctionEvaluator(ctrl).tail(ctrl.N).solve(res.states[res.T], **kw)
    return sol.value if sol.ok else math.inf


def _check_relaxed_dp(res, alpha, VT):
    """``V_N(x(k)) - V_N(x(k+1)) >= alpha l(x(k), u(k))`` at every step (brute force)."""
    V = np.append(res.values, VT)
    slack = SLACK * (1.0 + np.abs(V[:-1]))
    assert np.isfinite(V).all()
    assert (V[:-1] - V[1:] >= alpha * res.stage_costs - slack).all()
    assert alpha * res.J <= res.open_loop_value + SLACK * (1.0 + res.open_loop_value)


def _check_per_inequality(res, cert, VT):
    """The per-inequality form: its conclusion, per step where it has per-step constants."""
    sharp = cert.per_inequality
    assert sharp.is_certificate
    if not sharp.applies:
        assert sharp.bound is None
        return
    if cert.alpha is not None and cert.beta is not None:  # never below the paper's but for
        # the margin for the values' accuracy (VALUE_RTOL (1 + b_N) <= VALUE_RTOL (1 + beta))
        margin = VALUE_RTOL * (1.0 + max(cert.beta, 0.0)) + 1e-9 * (1.0 + abs(cert.alpha))
        assert sharp.alpha >= cert.alpha - margin
    _check_relaxed_dp(res, sharp.alpha, VT)
    assert sharp.alpha_J_le_VN is True
    if sharp.form == "per step":  # each step's own alpha_k: V_N(x(k)) - V_N(x(k+1)) >= alpha_k l
        V = np.append(res.values, VT)
        slack = SLACK * (1.0 + np.abs(V[:-1]))
        assert (V[:-1] - V[1:] >= sharp.step_alpha * res.stage_costs - slack).all()
        assert sharp.alpha == pytest.approx(sharp.step_alpha.min(), abs=0)


FAMILIES = {
    "one horizon": dict(group_horizons=False, state_groups=True),
    "per-group horizons": dict(group_horizons=True, state_groups=True),
    "no state constraints": dict(group_horizons=False, state_groups=False),
    # the issue-11 features for which chmpc.certificates.scope claims every certificate
    **{f: dict(group_horizons="mixed", feature=f) for f in CERTIFICATE_FEATURES},
    # the CBF forms of issue 23 (the bracket is refused for the relaxed one)
    **{f: dict(group_horizons="mixed", feature=f) for f in CBF_FORM_FEATURES},
}


@pytest.mark.parametrize("family", sorted(FAMILIES))
@SOUND
@given(seed=st.integers(0, 10**6))
def test_every_certificate_that_applies_holds(family, seed):
    case = _loop(seed, **FAMILIES[family])
    if case is None:
        return
    prob, ctrl, res = case
    VT = _VN_final(ctrl, res)
    cert = analyze(ctrl, res)  # proof set, a posteriori, bracket
    pred = analyze(ctrl, res, samples="predicted", a_posteriori=False, bracket=False)
    for c in (cert, pred):
        assert c.is_certificate
        if c.theorem_applies:
            assert c.M_eff in admissible_horizons(prob).values
            _check_relaxed_dp(res, c.alpha, VT)
            assert c.alpha_J_le_VN is True
        # the proof set is a subset of the predicted states' conditions: never a worse alpha
        # (up to solver accuracy: the two take the same entry from different solves, e.g.
        # 0.99781119 against 0.99781120 on a set-point loop, seed 16734)
    if cert.alpha is not None and pred.alpha is not None and not (cert.uncovered or pred.uncovered):
        assert cert.alpha >= pred.alpha - 1e-6 * (1.0 + abs(pred.alpha))
    _check_per_inequality(res, cert, VT)
    _check_per_inequality(res, pred, VT)
    post = cert.a_posteriori
    if post.applies:
        _check_relaxed_dp(res, post.alpha, VT)
    brk = cert.bracket
    if family == "relaxed CBF":  # V_inf counts the omega penalty, J does not
        assert not brk.applies and "relaxed CBF" in brk.reason
    assert brk.applies <= (res.status == "ok")  # a truncated J bounds nothing about J_inf
    if brk.applies:
        assert brk.V_full <= res.J * (1 + 1e-9) + res.T * res.tol
        ratio = res.J / brk.V_full  # shown as 1 where the truncated tail puts it below 1
        assert brk.ratio == pytest.approx(max(ratio, 1.0), rel=1e-12) and brk.ratio >= 1.0
        assert (brk.clipped is not None) == (ratio < 1.0)
        assert ratio >= 1.0 - 1e-8  # only round-off and the tail of J put it below 1


@pytest.mark.parametrize("seed", [82, 86])
def test_no_bracket_for_a_loop_with_shifted_steps(seed):
    """A shifted step is not computed at its state: the loop can beat V_N^full (J < V_N^full).

    Found by the audit (N = 5, M = 1: J = 4.90 against V_N^full = 5.32, printed as a
    certified 0.95); here seeds of the random family under ``on_infeasible="shifted"``.
    """
    prob, x0 = random_certificate_case(seed, False, True)
    ctrl = ConstraintHorizonMPC.from_problem(prob)
    res = simulate(ctrl, x0, max_steps=300, on_infeasible="shifted")
    assert res.status == "ok" and res.shifted.any()
    brk = analyze(ctrl, res).bracket
    assert brk.V_full is not None and res.J < brk.V_full  # the old "certificate" was false
    assert not brk.applies and "shifted input" in brk.reason


def test_no_bracket_for_a_loop_that_violates_an_enforced_group():
    from dataclasses import replace

    from chmpc.certificates.bracket import _unenforced_reason

    sc = load_scenario("paper")
    res = sc.simulate(6, 3)
    assert _unenforced_reason(sc.problem.with_horizons(6, 3), res) is None
    X = res.states.copy()
    X[3, :2] = [-0.5, -0.5]  # h1 = (5/9)(-0.5) - 0.5 + 0.5/9 < 0: the CBF condition fails
    why = _unenforced_reason(sc.problem.with_horizons(6, 3), replace(res, states=X))
    assert why is not None and "violates the enforced group 'h1'" in why


def test_the_property_test_is_not_vacuous():
    """Each family has loops where Theorem 1 applies and loops where it does not."""
    for family, kw in FAMILIES.items():
        applies = []
        for seed in range(200):
            case = _loop(seed, **kw)
            if case is not None:
                applies.append(analyze(case[1], case[2], bracket=False).theorem_applies)
        assert sum(applies) >= 5 and not all(applies), family


# ---------------------------------------------------------------------------------------------
# per-group constraint horizons
# ---------------------------------------------------------------------------------------------

# seeds of random_certificate_case(seed, group_horizons=True) where alpha with the problem's M
# gave a "bound" below J (found by a seeded search over 3000 seeds; 12 such loops)
UNSOUND_BEFORE = (1393, 1740, 2173, 2237, 2570, 2771, 2782)


@pytest.mark.parametrize("seed", UNSOUND_BEFORE)
def test_per_group_horizons_certificate_is_sound(seed):
    prob, ctrl, res = _loop(seed, group_horizons=True)
    active = [h for h in prob.horizons if h >= 1]
    cert = analyze(ctrl, res)
    # the theorem is applied with M' <= the shortest active group horizon, not with M
    assert cert.admissible.M_max == min(prob.N - 1, min(active))
    assert cert.M_eff <= min(active) < prob.M or cert.M_eff <= prob.N - 1
    assert "per-group horizons" in cert.admissible.reason or min(active) >= prob.M
    if cert.theorem_applies:
        _check_relaxed_dp(res, cert.alpha, _VN_final(ctrl, res))
        assert cert.bound >= res.J


def test_admissible_horizons():
    sc = load_scenario("paper")
    cases = {(20, 5): 5, (20, 20): 19, (20, 0): 0, (1, 1): 0, (2, 2): 1}
    for (N, M), M_max in cases.items():
        adm = admissible_horizons(sc.problem.with_horizons(N, M))
        assert adm.M_max == M_max, (N, M)
        assert adm.applicable == (M_max >= 1)
    # a group with its own, shorter horizon bounds M'
    c = sc.problem.constraints
    h1 = c.barriers[0]
    from dataclasses import replace

    cons = Constraints(c.inputs, (), c.state_polytopes, (replace(h1, horizon=2), c.barriers[1]))
    prob = chmpc.MPCProblem(sc.problem.system, sc.problem.cost, cons, 20, 8)
    adm = admissible_horizons(prob)
    assert adm.M_max == 2 and "'h1' has horizon 2" in adm.reason
    # a group switched off (horizon 0) does not bound it
    cons = Constraints(c.inputs, (), c.state_polytopes, (replace(h1, horizon=0), c.barriers[1]))
    assert (
        admissible_horizons(chmpc.MPCProblem(sc.problem.system, sc.problem.cost, cons, 20, 8)).M_max
        == 8
    )


def test_M_eff_option():
    sc = load_scenario("paper-certificate")
    ctrl, res = sc.controller(20, 10), sc.simulate(20, 10)
    best = analyze(ctrl, res)
    c5 = analyze(ctrl, res, M_eff=5)
    assert c5.M_eff == 5 and c5.N_tilde == 15 and c5.alpha <= best.alpha
    assert {c["M"] for c in best.candidates} == set(range(1, 11))
    with pytest.raises(ConfigurationError, match="M_eff: 11 is not an admissible"):
        analyze(ctrl, res, M_eff=11)


# ---------------------------------------------------------------------------------------------
# the proof's sample set
# ---------------------------------------------------------------------------------------------


def test_proof_set_entries_against_direct_evaluation():
    """Every entry of the proof set, recomputed with separate value-function solves."""
    sc = load_scenario("paper")
    N, M = 13, 3
    ctrl, res = sc.controller(N, M), sc.simulate(N, M)
    cert = analyze(ctrl, res, M_eff=M)
    ev = ValueFunctionEvaluator(sc.controller(N, M))
    cost = ctrl.cost
    assert cert.row_labels == (
        f"7b n={N} at x(k)",
        "7b n=12 at z_0",
        "7b n=11 at z_1",
        "7a Ñ'=10 at z_2",
    )
    for k in range(0, res.T, 17):
        x, y = res.states[k], res.states[k + 1]
        l0 = cost.stage(x, res.inputs[k])
        vx = ev.evaluate(x, [N])
        assert cert.beta_matrix[0, k] == pytest.approx(vx.V[N] / l0 - 1, rel=1e-7)
        z = y
        for j in range(M - 1):  # 7b with n = N-1-j along the (N-1)-step prediction
            n = N - 1 - j
            vz = ev.evaluate(z, [n])
            if vz.stage[n] > cert.denominator_tol:
                assert cert.beta_matrix[1 + j, k] == pytest.approx(
                    vz.V[n] / vz.stage[n] - 1, rel=1e-6
                )
            z = ctrl.system.step(z, vz.mu[n])
        Nt = N - M
        vz = ev.evaluate(z, [Nt, Nt + 1])
        if vz.V[Nt] > cert.denominator_tol:
            assert cert.beta_matrix[M, k] == pytest.approx(vz.V[Nt + 1] / vz.V[Nt] - 1, rel=1e-6)


def test_proof_set_gain_and_cost_on_the_paper_scenarios():
    """The proof set is never worse than the predicted states and costs far fewer solves."""
    for name, N, M in (("paper", 13, 3), ("paper-certificate", 20, 10)):
        sc = load_scenario(name)
        ctrl, res = sc.controller(N, M), sc.simulate(N, M)
        proof = analyze(ctrl, res, a_posteriori=False, bracket=False)
        pred = analyze(ctrl, res, samples="predicted", a_posteriori=False, bracket=False)
        assert proof.beta <= pred.beta + 1e-12
        assert proof.alpha >= pred.alpha - 1e-12
        assert proof.solves * 3 < pred.solves  # about M' against M'^2 solves a step
    # on paper N = 13, M = 3 the proof set lowers beta (8.727 -> 8.713)
    sc = load_scenario("paper")
    res = sc.simulate(13, 3)
    proof = analyze(sc.controller(13, 3), res, a_posteriori=False, bracket=False)
    pred = analyze(
        sc.controller(13, 3), res, samples="predicted", a_posteriori=False, bracket=False
    )
    assert proof.beta < pred.beta - 1e-3


def test_counterexample_of_the_trajectory_estimate():
    """The trajectory-only estimate claims alpha > 0 where alpha J > V_N(x0); the proof set does not."""
    ctrl, res = trajectory_counterexample()
    est = analyze(ctrl, res, samples="trajectory", M_eff=2)
    assert not est.is_certificate
    assert est.alpha > 0.9 and est.alpha * res.J > 2 * res.open_loop_value
    for samples in ("proof", "predicted"):
        c = analyze(ctrl, res, samples=samples)
        assert not c.theorem_applies or c.alpha * res.J <= res.open_loop_value
    # the a-posteriori alpha is honest about it too
    post = analyze(ctrl, res).a_posteriori
    assert not post.applies or post.alpha * res.J <= res.open_loop_value * (1 + 1e-9)
    # and the table says that the estimate failed on this loop (it printed "holds: yes")
    from chmpc.certificates.summary import certificate_table

    row = next(
        line
        for line in certificate_table(est).splitlines()
        if line.lstrip().startswith("Theorem 1, the paper's one beta")
    )
    assert "estimate, fails" in row and "alpha J > V_N(x0)" in row and "certified" not in row


# ---------------------------------------------------------------------------------------------
# near the origin
# ---------------------------------------------------------------------------------------------


def test_closed_form_near_the_origin_matches_the_scaled_state():
    """A ratio near 0 (closed form) equals the QP's ratio at the same direction, scaled up."""
    sc = load_scenario("paper-certificate")
    N, M = 20, 10
    ctrl, res = sc.controller(N, M), sc.simulate(N, M)
    cert = analyze(ctrl, res, samples="trajectory", M_eff=M)
    cf = [e for e in cert.excluded if e["how"] == "closed form"]
    assert cf and cert.uncovered == 0
    ev = ValueFunctionEvaluator(sc.controller(N, M))
    Nt = N - M
    for e in cf[:: max(1, len(cf) // 12)]:
        x = res.states[e["sample"]]
        xs = x / np.linalg.norm(x) * 0.05  # small enough that nothing is active, large enough
        r = e["row"]
        if r == 0:
            v = ev.evaluate(xs, [Nt, Nt + 1])
            ref = v.V[Nt + 1] / v.V[Nt] - 1
        else:
            n = Nt + r
            v = ev.evaluate(xs, [n])
            ref = v.V[n] / v.stage[n] - 1
        assert cert.beta_matrix[r, e["sample"]] == pytest.approx(ref, rel=1e-6)


def test_uncovered_entries_void_the_certificate():
    """A CBF through the origin that binds at every scale: no closed form, so not claimed."""
    sysm = LinearSystem([[1.0]], [[1.0]])
    cons = Constraints(InputBox([-5.0], [5.0]), (), (), (AffineCBF([1.0], 0.0, 0.1),))
    ctrl = ConstraintHorizonMPC(sysm, QuadraticCost([1.0], [0.1]), cons, N=6, M=3)
    res = simulate(ctrl, [1.0], max_steps=2000, tol=1e-20)
    assert res.status == "ok"
    cert = analyze(ctrl, res)
    assert cert.uncovered > 0
    assert not cert.theorem_applies and "could not be checked" in cert.bound_reason
    assert cert.hypotheses["every needed entry checked"] is False
    # with a tolerance of zero every entry comes from the solver, and then it is decided
    exact = analyze(ctrl, res, denominator_tol=0.0)
    assert exact.uncovered == 0
    if exact.theorem_applies:
        _check_relaxed_dp(res, exact.alpha, _VN_final(ctrl, res))


# ---------------------------------------------------------------------------------------------
# a posteriori and the bracket
# ---------------------------------------------------------------------------------------------


def test_a_posteriori_on_paper_is_a_bound_where_theorem_1_gives_none():
    sc = load_scenario("paper")
    ctrl, res = sc.controller(13, 3), sc.simulate(13, 3)
    cert = analyze(ctrl, res)
    assert not cert.theorem_applies and cert.alpha < -50
    post = cert.a_posteriori
    assert post.applies and 0.2 < post.alpha < 0.3
    V = np.append(res.values, _VN_final(ctrl, res))
    ratios = (V[:-1] - V[1:]) / res.stage_costs
    assert post.alpha == pytest.approx(ratios.min(), rel=1e-12)
    assert post.argmin == int(np.argmin(ratios))
    assert post.bound == pytest.approx(res.open_loop_value / post.alpha, rel=1e-12)
    assert res.J <= post.bound


def test_a_posteriori_refuses_a_failed_loop():
    sc = load_scenario("paper")
    ctrl = sc.controller(6, 1)
    res = simulate(ctrl, [0.0, -0.5 / 9, 0.0, -2.0], on_infeasible="stop")
    cert = analyze(ctrl, res)
    assert res.T == 0 and cert.a_posteriori is None and not cert.theorem_applies
    json.dumps(cert.to_dict(), allow_nan=False)


def _cvx_full_value(prob, x0, N):
    """V_N^full(x0) written from the definition: every group on all N steps, no terminal weight."""
    A, B, Q, R = prob.system.A, prob.system.B, prob.cost.Q, prob.cost.R
    X, U = cp.Variable((N + 1, A.shape[0])), cp.Variable((N, B.shape[1]))
    c = prob.constraints
    cons = [X[0] == x0] + [X[i + 1] == A @ X[i] + B @ U[i] for i in range(N)]
    cons += [U <= c.inputs.upper, U >= c.inputs.lower]
    for p in c.state_polytopes:
        cons += [p.H @ X[i] <= p.h for i in range(1, N + 1)]
    for b in c.barriers:
        cons += [b.c @ X[i + 1] + b.d >= (1 - b.gamma) * (b.c @ X[i] + b.d) for i in range(N)]
    obj = sum(cp.quad_form(X[i], Q) + cp.quad_form(U[i], R) for i in range(N))
    pr = cp.Problem(cp.Minimize(obj), cons)
    with warnings.catch_warnings():  # cvxpy: 'expressions that don't support CPP backend'
        warnings.simplefilter("ignore", UserWarning)
        pr.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    return pr.value


def test_bracket_against_cvxpy_and_a_longer_horizon():
    sc = load_scenario("paper")
    for N, M in ((6, 1), (13, 3)):
        ctrl, res = sc.controller(N, M), sc.simulate(N, M)
        brk = analyze(ctrl, res).bracket
        assert brk.applies and brk.groups == ("velocity", "h1", "h2")
        assert brk.V_full == pytest.approx(_cvx_full_value(sc.problem, sc.x0, N), rel=1e-6)
        # V_n^full is non-decreasing in n, so a longer horizon gives a value at least as large
        longer = fully_constrained(sc.problem.with_horizons(4 * N, 4 * N))
        V4 = ConstraintHorizonMPC.from_problem(longer).solve(sc.x0).value
        assert brk.V_full <= V4 * (1 + 1e-9) <= res.J * (1 + 1e-9)
        assert brk.ratio == pytest.approx(res.J / brk.V_full, rel=1e-12) and brk.ratio >= 1


def test_no_bracket_for_a_loop_that_did_not_converge():
    """A truncated J says nothing about J_inf: the diverging loop of a property-test seed
    (J = 4.2e10 after 300 steps) once got a 'certified' ratio of 1.8e12, and a loop cut by
    its step limit gets none either."""
    sc = load_scenario("paper")
    ctrl = sc.controller(13, 3)
    cut = simulate(ctrl, sc.x0, max_steps=10)
    assert cut.status == "max_steps"
    brk = analyze(ctrl, cut).bracket
    assert not brk.applies and "did not converge within its step limit" in brk.reason
    assert brk.ratio == pytest.approx(cut.J / brk.V_full, rel=1e-12)  # shown, not claimed
    prob, ctrl, res = _loop(562900, group_horizons="mixed", feature="set-point")
    assert res.status == "max_steps" and res.J > 1e9
    assert not analyze(ctrl, res).bracket.applies


def test_fully_constrained_drops_the_terminal_weight_and_off_groups():
    sc = load_scenario("paper")
    prob = sc.problem.with_horizons(6, 2)
    prob = chmpc.MPCProblem(
        prob.system, QuadraticCost(prob.cost.Q, prob.cost.R, P=np.eye(4)), prob.constraints, 6, 2
    )
    full = fully_constrained(prob)
    assert full.cost.P is None and full.M == 6 and full.horizons == (6, 6, 6)
    off = chmpc.MPCProblem(prob.system, prob.cost, prob.constraints, 6, 0)
    assert fully_constrained(off).constraints.state_groups == ()


# ---------------------------------------------------------------------------------------------
# sets: an estimate, and none where a sample is infeasible
# ---------------------------------------------------------------------------------------------


def test_the_paper_set_is_not_control_invariant():
    """At x = [0, -0.5/9, 0, -2] (in the set: h1 = 0, h2 > 0, |vx| + |vy| = 2) every problem
    with M >= 1 is infeasible: no input stops the fall through h1 = 0 in one step."""
    x = np.array([0.0, -0.5 / 9.0, 0.0, -2.0])
    for name in ("paper", "paper-certificate"):
        sc = load_scenario(name)
        c = sc.problem.constraints
        assert (c.barrier_values(x) >= -1e-15).all() and c.state_violation(x)[0] <= 0
        for N, M in ((6, 1), (20, 5), (20, 20)):
            assert not sc.controller(N, M).solve(x).ok


def test_set_estimate_with_infeasible_samples_gives_none():
    from chmpc.studies import certify_set

    cert = certify_set("paper-certificate", N=8, M=3, K=40, seed=1, workers=1, progress=False)
    assert cert.estimate and cert.feasible_count < cert.K
    assert not cert.theorem_applies and "infeasible" in cert.bound_reason
    assert np.isnan(cert.bounds).all() and cert.x0_bound is None
    d = cert.to_dict()
    assert d["infeasible_samples"] == cert.K - cert.feasible_count
    assert "estimate" in d["kind"] and "ESTIMATE" in cert.format()


def test_set_estimate_says_nothing_about_a_start_outside_the_set():
    from chmpc.studies import certify_set

    cert = certify_set(
        "paper-certificate",
        N=20,
        M=5,
        K=12,
        seed=0,
        coords=["px", "py"],
        lower=[0.0, 0.0],
        upper=[0.3, 0.3],
        workers=1,
        progress=False,
    )
    assert cert.theorem_applies and cert.M_eff == 5
    assert cert.x0_in_set is False and cert.x0_bound is None
    assert "NOT in the sampled set" in cert.format()


@pytest.mark.parametrize(
    "bad",
    [
        {"margin": math.nan},
        {"default_bound": 0.0},
        {"default_bound": -1.0},
        {"default_bound": math.inf},
    ],
)
def test_set_estimate_rejects_bad_numbers(bad):
    from chmpc.studies import certify_set

    with pytest.raises(ConfigurationError, match="margin|default_bound"):
        certify_set("paper-certificate", N=8, M=3, K=4, workers=1, progress=False, **bad)


# ---------------------------------------------------------------------------------------------
# sweeps carry every certificate
# ---------------------------------------------------------------------------------------------


def test_sweep_columns_equal_analyze():
    from chmpc.studies import ComputeOptions, SweepSpec, run_sweep

    sc = load_scenario("paper")
    spec = SweepSpec.build(
        "paper", N=[13], M=[3], x0s=[sc.x0], compute=ComputeOptions(certificate=True)
    )
    rep = run_sweep(spec, None, workers=1, progress=False, keep_results=True)
    (r,) = rep.results
    cert = analyze(sc.controller(13, 3), sc.simulate(13, 3, on_infeasible="stop"))
    assert r.cert_samples == "proof" and r.cert_M_eff == cert.M_eff == 3
    assert r.cert_alpha == pytest.approx(cert.alpha, rel=1e-12)
    assert r.cert_uncovered == 0
    assert r.post_alpha == pytest.approx(cert.a_posteriori.alpha, rel=1e-12)
    assert r.post_bound == pytest.approx(cert.a_posteriori.bound, rel=1e-12)
    assert r.full_V == pytest.approx(cert.bracket.V_full, rel=1e-12)
    assert r.full_ratio == pytest.approx(cert.bracket.ratio, rel=1e-12)
    # a loop cut by its step limit: the bracket is not a bound, so the column stays empty
    cut = SweepSpec.build(
        "paper",
        N=[13],
        M=[3],
        x0s=[sc.x0],
        compute=ComputeOptions(certificate=True, max_steps=10),
    )
    (r,) = run_sweep(cut, None, workers=1, progress=False, keep_results=True).results
    assert r.status == "max_steps" and r.full_V is not None and r.full_ratio is None


def test_analyze_refuses_a_loop_of_another_problem():
    """Same N and M, other weights: the certificate would mix two problems' values."""
    own, other = load_scenario("paper-certificate"), load_scenario("paper")
    ctrl = own.controller(20, 10)
    with pytest.raises(
        ConfigurationError, match=r"^closed_loop: its V_N\(x\(0\)\) = 100\.02.*58\.21"
    ):
        analyze(ctrl, other.simulate(20, 10))
    loop = own.simulate(20, 10)
    assert analyze(ctrl, loop).alpha == pytest.approx(0.8594334, rel=1e-6)
    # another solver for the same problem is the same problem
    assert analyze(own.controller(20, 10, "osqp"), loop).alpha == pytest.approx(0.8594334, rel=1e-6)
