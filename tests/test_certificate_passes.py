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
from chmpc.certificates.candidates import Candidate, _row_stats, _stats_of
from chmpc.certificates.per_inequality import (
    _row_alpha_of,
    per_row_alpha,
    per_step_alpha,
    proof_step_alphas,
)
from chmpc.certificates.value_functions import ValueFunctionEvaluator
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
    for Mp, g in zip(Ms, got, strict=True):
        m = np.vstack([loop[None], p7b[:, : Mp - 1].T, p7a[:, Mp - 1][None]])
        np.testing.assert_array_equal(g, per_step_alpha(m))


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
