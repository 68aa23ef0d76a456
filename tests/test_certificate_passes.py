"""The fused passes of the certificates (issue 22, item 2) against their one-by-one forms.

Ground truths: the per-horizon feasibility test of the unconstrained optimum
(``UnconstrainedTails.feasible_many``), the per-entry ratio (``RatioEvaluator.ratio``), the
per-candidate alphas (``per_step_alpha``, ``per_row_alpha``) and ``np.argmax`` over a
candidate's matrix.  Every fused pass must give the same decisions and the same numbers.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import random_constrained_problem
from hypothesis import given, settings
from hypothesis import strategies as st

from chmpc.certificates.beta import HOW, RatioEvaluator
from chmpc.certificates.candidates import Candidate, _proof_stats, _row_stats, _stats_of
from chmpc.certificates.kept import set_tail_cache, tail_cache_info
from chmpc.certificates.near_origin import UnconstrainedTails
from chmpc.certificates.per_inequality import (
    _row_alpha_of,
    per_row_alpha,
    per_step_alpha,
    proof_step_alpha_matrix,
    proof_step_alphas,
)
from chmpc.certificates.proof_set import _stage_costs
from chmpc.certificates.rowwise import COLUMN_FORM_ROWS, quad_forms, row_abs_max, row_any
from chmpc.certificates.value_functions import (
    ValueFunctionEvaluator,
    kept_controllers,
    stage_cost_of,
)
from chmpc.linear.controller import ConstraintHorizonMPC
from chmpc.scenarios.loader import load_scenario


def _evaluator(case):
    if case == "paper-certificate":
        ctrl = load_scenario(case).controller(12, 6, "daqp")
    else:
        prob, _ = random_constrained_problem(int(case))
        ctrl = ConstraintHorizonMPC.from_problem(prob, "daqp")
    return ValueFunctionEvaluator(ctrl)


def _states(rng, n, K):
    """Rows at scales from 1e-9 to 10 (near the origin, where the shortcut decides, and far)."""
    X = rng.normal(size=(K, n))
    X /= np.linalg.norm(X, axis=1, keepdims=True)
    return X * 10.0 ** rng.uniform(-9, 1, size=(K, 1))


@pytest.mark.parametrize("case", ["paper-certificate", "3", "11", "27"])
def test_feasible_where_is_feasible_many_per_horizon(case):
    ev = _evaluator(case)
    tails = RatioEvaluator(ev, 1e-10).tails
    rng = np.random.default_rng(7)
    N = ev.problem.N
    X = _states(rng, ev.problem.n_x, 400)
    ns = rng.integers(0, N + 1, size=400)
    got = tails.feasible_where(ev.tail, ns, X)
    want = np.ones(400, dtype=bool)
    for n in range(1, N + 1):
        sel = ns == n
        if sel.any():
            want[sel] = tails.feasible_many(ev.tail(n), X[sel])
    np.testing.assert_array_equal(got, want)
    # both answers occur, and the shortcut decided some rows (|x| small) by itself
    assert got.any() and not got.all()
    consts = {n: tails._sure_constant(ev.tail(n)) for n in range(1, N + 1)}
    sure = [np.abs(x).max() * consts[n] <= 0.5 for x, n in zip(X, ns, strict=True) if n]
    assert 0 < sum(sure) < len(sure)
    # the shortcut alone, row by row, and handed back to feasible_where: the same decisions
    got_sure = tails.sure_where(ev.tail, ns, X)
    want_sure = [n == 0 or np.abs(x).max() * consts[n] <= 0.5 for x, n in zip(X, ns, strict=True)]
    np.testing.assert_array_equal(got_sure, want_sure)
    np.testing.assert_array_equal(tails.feasible_where(ev.tail, ns, X, got_sure), want)
    # rows of two passes decided in one call: each row as in its own pass
    both = tails.sure_where(ev.tail, np.concatenate([ns, ns[::-1]]), np.vstack([X, X[::-1]]))
    np.testing.assert_array_equal(both, np.concatenate([got_sure, got_sure[::-1]]))


def test_sure_constants_follow_the_tail_controllers():
    """Kept constants are per tail controller: another controller's tails get their own."""
    sc = load_scenario("paper-certificate")
    ev_a = ValueFunctionEvaluator(sc.controller(12, 6, "daqp"))
    ev_b = ValueFunctionEvaluator(sc.controller(12, 3, "daqp"))  # other groups per tail
    prob = ev_a.problem
    rng = np.random.default_rng(11)
    X = _states(rng, prob.n_x, 300)
    ns = rng.integers(0, prob.N + 1, size=300)
    shared = UnconstrainedTails(prob, stage_cost_of(prob))
    got_a = shared.sure_where(ev_a.tail, ns, X)
    got_b = shared.sure_where(ev_b.tail, ns, X)
    fresh_b = UnconstrainedTails(prob, stage_cost_of(prob)).sure_where(ev_b.tail, ns, X)
    np.testing.assert_array_equal(got_b, fresh_b)
    np.testing.assert_array_equal(shared.sure_where(ev_a.tail, ns, X), got_a)
    consts_a = [shared._sure_constant(ev_a.tail(n)) for n in range(1, prob.N + 1)]
    consts_b = [shared._sure_constant(ev_b.tail(n)) for n in range(1, prob.N + 1)]
    assert consts_a != consts_b  # so the test can tell the two apart


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), K=st.integers(0, 40), n=st.integers(1, 9))
def test_row_reductions_are_numpys(seed, K, n):
    rng = np.random.default_rng(seed)
    A = rng.choice([-np.inf, -2.0, -0.0, 0.0, 1e-300, 3.0, np.inf, np.nan], size=(K, n))
    A *= rng.uniform(0.5, 1.5, size=(K, n))
    got, want = row_abs_max(A), np.abs(A).max(axis=1)
    assert got.shape == want.shape
    np.testing.assert_array_equal(got, want)  # NaN where NaN, and the signs of zeros
    assert (np.signbit(got) == np.signbit(want)).all()
    np.testing.assert_array_equal(row_any(A), A.any(axis=1))
    np.testing.assert_array_equal(row_any(A > 0), (A > 0).any(axis=1))


@pytest.mark.parametrize("case", ["paper-certificate", "5"])
def test_ratio_codes_is_ratio_entry_by_entry(case):
    ev = _evaluator(case)
    rng = np.random.default_rng(3)
    N, n = ev.problem.N, ev.problem.n_x
    K = 300
    X = _states(rng, n, K)
    X[:5] = 0.0  # the target: trivial
    is_7a = rng.random(K) < 0.5
    ns = np.where(is_7a, rng.integers(0, N, size=K), rng.integers(1, N + 1, size=K))
    den = 10.0 ** rng.uniform(-14, 1, size=K)
    num = den * rng.uniform(0.5, 3.0, size=K)
    num[7], den[8] = np.inf, np.nan  # failed solves
    ratios = RatioEvaluator(ev, 1e-6)
    vals, codes = ratios.ratio_codes(is_7a, ns, X, num, den)
    seen = set()
    for i in range(K):
        kind = "7a" if is_7a[i] else "7b"
        v, how = ratios.ratio(kind, int(ns[i]), X[i], float(num[i]), float(den[i]))
        assert HOW[codes[i]] == how, i
        seen.add(how)
        if math.isnan(v):
            assert math.isnan(vals[i])
        else:  # the closed form's quadratic forms differ from the one-state form in round-off
            assert vals[i] == pytest.approx(v, rel=1e-12, abs=1e-14), i
    assert {"solver", "closed form", "trivial", "failed"} <= seen
    # one by one (the table sample sets): ratio() itself, to the bit
    exact, exact_codes = ratios.ratio_codes(is_7a, ns, X, num, den, one_by_one=True)
    for i in range(K):
        v, how = ratios.ratio("7a" if is_7a[i] else "7b", int(ns[i]), X[i], num[i], den[i])
        assert HOW[exact_codes[i]] == how and (
            exact[i] == v or (math.isnan(v) and math.isnan(exact[i]))
        )


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), T=st.integers(1, 12), M_max=st.integers(1, 7))
def test_proof_step_alphas_are_per_step_alpha(seed, T, M_max):
    rng = np.random.default_rng(seed)

    def entries(shape):
        a = rng.choice([-0.5, 0.0, 0.3, 2.0, 50.0], size=shape) * rng.uniform(0.5, 1.5, size=shape)
        a[rng.random(shape) < 0.1] = np.nan
        a[rng.random(shape) < 0.05] = np.inf
        return a

    loop, p7b, p7a = entries(T), entries((T, M_max - 1)), entries((T, M_max))
    Ms = tuple(range(1, M_max + 1))
    got = proof_step_alphas(loop, p7b, p7a, Ms)
    minima = proof_step_alpha_matrix(loop, p7b, p7a, Ms).min(axis=1)
    for Mp, g, low in zip(Ms, got, minima, strict=True):
        m = np.vstack([loop[None], p7b[:, : Mp - 1].T, p7a[:, Mp - 1][None]])
        steps = per_step_alpha(m)
        np.testing.assert_array_equal(g, steps)
        # the row minimum is the per-step form's alpha: NaN where a step is NaN
        want = math.nan if np.isnan(steps).any() else float(steps.min())
        assert low == want or (math.isnan(low) and math.isnan(want))
    # admissible horizons with gaps (the gathered columns) give the same rows
    some = Ms[::2]
    np.testing.assert_array_equal(
        proof_step_alpha_matrix(loop, p7b, p7a, some), np.array(got)[[m - 1 for m in some]]
    )


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), rows=st.integers(2, 8), S=st.integers(1, 6))
def test_row_statistics_are_the_matrix_forms(seed, rows, S):
    """Shared row statistics give np.argmax's entry (ties: the first) and per_row_alpha."""
    rng = np.random.default_rng(seed)
    m = rng.choice([-0.2, 0.0, 0.5, 1.0, 3.0, np.inf], size=(rows, S))
    m[rng.random((rows, S)) < 0.2] = np.nan
    how = rng.integers(0, len(HOW), size=(rows, S)).astype(np.int8)
    stats = _row_stats(m, how)
    a = Candidate(rows - 1, m, how, (), lambda r, c: {}, stats=_stats_of(stats))
    b = Candidate(rows - 1, m, how, (), lambda r, c: {})
    assert (a.beta, a.argmax, a.alpha, a.uncovered, a.failed) == (
        b.beta, b.argmax, b.alpha, b.uncovered, b.failed,
    )  # fmt: skip
    want = per_row_alpha(m)
    got = _row_alpha_of([s[2] for s in stats])
    assert got == want or (math.isnan(got) and math.isnan(want))


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), M_max=st.integers(1, 8), T=st.integers(1, 6))
def test_proof_stats_are_the_stats_of_each_candidate(seed, M_max, T):
    """The running pass of proof_candidates gives _stats_of of each M' rows (ties included)."""
    rng = np.random.default_rng(seed)
    m = rng.choice([-0.2, 0.0, 0.5, 1.0, 3.0, np.inf], size=(2 * M_max, T))
    m[rng.random(m.shape) < 0.25] = np.nan
    how = rng.integers(0, len(HOW), size=m.shape).astype(np.int8)
    stats = _row_stats(m, how)
    Ms = tuple(sorted(rng.choice(np.arange(1, M_max + 1), size=rng.integers(1, M_max + 1),
                                 replace=False).tolist()))  # fmt: skip
    got = _proof_stats(stats[:M_max], stats[M_max:], Ms)
    for Mp, g in zip(Ms, got, strict=True):
        rows = stats[:Mp] + [stats[M_max + Mp - 1]]
        assert g == _stats_of(rows)
        mat = np.vstack([m[:Mp], m[M_max + Mp - 1][None]])
        whole = Candidate(Mp, mat, np.vstack([how[:Mp], how[M_max + Mp - 1][None]]), (),
                          lambda r, c: {})  # fmt: skip
        assert (whole.uncovered, whole.failed, whole.argmax) == g


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 5), m=st.integers(1, 4), many=st.booleans())
def test_quad_forms_are_einsums(seed, n, m, many):
    """Both forms of quad_forms (per row and term by term) give np.einsum's numbers."""
    rng = np.random.default_rng(seed)
    K = COLUMN_FORM_ROWS * n * m + int(rng.integers(0, 50)) if many else int(rng.integers(0, 40))
    A = rng.normal(size=(K, n)) * 10.0 ** rng.uniform(-9, 9, size=(K, 1))
    A[rng.random(A.shape) < 0.1] = rng.choice([0.0, -0.0])
    B = rng.normal(size=(K, m)) * 10.0 ** rng.uniform(-3, 3, size=(K, 1))
    if n == m and rng.random() < 0.5:
        B = A  # a form of one array (x'Qx), transposed once
    W = rng.normal(size=(n, m))
    W[rng.random(W.shape) < 0.4] = 0.0  # the zero weights the column form leaves out
    if K and rng.random() < 0.2:  # a non-finite entry: einsum's NaN of inf * 0 stays
        A[rng.integers(0, K), 0] = rng.choice([np.inf, np.nan])
    got, want = quad_forms(A, W, B), np.einsum("ki,ij,kj->k", A, W, B)
    np.testing.assert_array_equal(got, want)
    assert (np.signbit(got) == np.signbit(want)).all()


@pytest.mark.parametrize("scenario", ["paper", "paper-certificate", "tracking", "paper-terminal"])
def test_prediction_stage_costs_are_the_costs(scenario):
    """The proof set's stage costs along predictions are the cost's stage_many, to the bit."""
    prob = load_scenario(scenario).controller(20, 5, "daqp").problem
    cost = stage_cost_of(prob)
    rng = np.random.default_rng(5)
    n, m = cost.Q.shape[0], cost.R.shape[0]
    for K in (3, 40, 400):
        Z = rng.normal(size=(K, 19, n)) * 10.0 ** rng.uniform(-8, 1, size=(K, 1, 1))
        W, Wp = rng.normal(size=(K, 19, m)), rng.normal(size=(K, 19, m))
        flat = [Z.reshape(-1, n), W.reshape(-1, m)]
        rates = getattr(cost, "S", None) is not None
        if rates:
            flat.append(Wp.reshape(-1, m))
        want = cost.stage_many(*flat).reshape(K, 19)
        got = _stage_costs(cost, Z, W, Wp if rates else None)
        np.testing.assert_array_equal(got, want)
        assert (np.signbit(got) == np.signbit(want)).all()


@pytest.mark.parametrize("name,N,M", [("paper-certificate", 12, 6), ("tracking", 10, 4)])
def test_kept_controller_analyses_other_loops_as_a_fresh_one(name, N, M):
    """What is kept per controller (tails, constants, horizons, scope) follows each loop."""
    from chmpc.certificates.analysis import analyze
    from chmpc.simulation.closed_loop import simulate

    sc = load_scenario(name)
    kept = sc.controller(N, M, "daqp")
    x0 = np.asarray(sc.x0, dtype=float)
    loops = [simulate(kept, x, sc.max_steps, sc.tol) for x in (x0, 0.5 * x0, x0)]
    got = [analyze(kept, loop).to_dict() for loop in loops]
    assert kept_controllers(kept)["certificate scope"] is not None
    was = tail_cache_info().enabled
    set_tail_cache(False)  # fresh controllers that share nothing with the kept one
    try:
        fresh = [analyze(sc.controller(N, M, "daqp"), loop).to_dict() for loop in loops[:2]]
    finally:
        set_tail_cache(was)
    assert got[0] == fresh[0] and got[1] == fresh[1] and got[2] == got[0]
    assert got[0] != got[1]  # two loops the test can tell apart


def test_prediction_stage_costs_with_every_term():
    """A stage cost with a cross weight, a rate weight and a target: stage_many's numbers."""
    from chmpc.model.cost import StageCost

    rng = np.random.default_rng(9)
    n, m, K = 3, 2, 300
    Q, R = np.diag(rng.uniform(0.5, 2.0, n)), np.eye(m) + 0.1
    cost = StageCost(Q, R, rng.normal(size=(n, m)) * 0.1, np.diag([2.0, 0.5]), None,
                     rng.normal(size=n), rng.normal(size=m))  # fmt: skip
    Z, W, Wp = rng.normal(size=(K, 4, n)), rng.normal(size=(K, 4, m)), rng.normal(size=(K, 4, m))
    want = cost.stage_many(Z.reshape(-1, n), W.reshape(-1, m), Wp.reshape(-1, m)).reshape(K, 4)
    np.testing.assert_array_equal(_stage_costs(cost, Z, W, Wp), want)


@pytest.mark.parametrize("kind", ["rates", "no closed form"])
def test_ratio_codes_without_closed_forms_is_ratio_entry_by_entry(kind):
    """With input rates (augmented) or no closed form: the entries ratio() gives, to the bit."""
    if kind == "rates":
        ev = ValueFunctionEvaluator(load_scenario("tracking").controller(10, 4, "daqp"))
    else:
        ev = _evaluator("paper-certificate")
    ratios = RatioEvaluator(ev, 1e-6)
    if kind == "no closed form":
        ratios.tails = None  # what a nonlinear or non-condensed controller has
    assert ratios.augmented == (kind == "rates")
    rng = np.random.default_rng(4)
    K, N = 200, ev.problem.N
    X = _states(rng, ev.problem.n_x, K)
    X[:6] = 0.0
    is_7a = rng.random(K) < 0.5
    ns = rng.integers(1, N, size=K)
    den = 10.0 ** rng.uniform(-14, 1, size=K)
    num = den * rng.uniform(0.5, 3.0, size=K)
    num[9] = np.inf
    vals, codes = ratios.ratio_codes(is_7a, ns, X, num, den)
    seen = set()
    for i in range(K):
        v, how = ratios.ratio("7a" if is_7a[i] else "7b", int(ns[i]), X[i], num[i], den[i])
        assert HOW[codes[i]] == how, i
        assert vals[i] == v or (math.isnan(v) and math.isnan(vals[i])), i
        seen.add(how)
    want = {"solver", "uncovered", "failed"} | ({"trivial"} if kind != "rates" else set())
    assert seen == want


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), K=st.integers(1, 30))
def test_directions_are_the_normalised_states(seed, K):
    """The closed form's directions: E / np.linalg.norm(E, axis=1), to the bit."""
    rng = np.random.default_rng(seed)
    tails = RatioEvaluator(_evaluator("paper-certificate"), 1e-10).tails
    X = rng.normal(size=(K, tails.Q.shape[0])) * 10.0 ** rng.uniform(-12, 3, size=(K, 1))
    E = X - tails.x_s
    np.testing.assert_array_equal(
        tails._directions(X), E / np.linalg.norm(E, axis=1, keepdims=True)
    )
