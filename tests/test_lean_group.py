"""The proof set's passes as one group (:mod:`chmpc.linear.lean_group`): the numbers of each
kernel's own lean batch, bit for bit, its codes where a check fails, and the certificates of
the pass-by-pass path."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import random_constrained_problem

import chmpc.certificates.proof_set as proof_set
from chmpc import ConstraintHorizonMPC, simulate
from chmpc.certificates.analysis import analyze
from chmpc.certificates.value_functions import ValueFunctionEvaluator
from chmpc.linear.lean_group import LeanGroup
from chmpc.linear.row_buffers import MAX_ROWS
from chmpc.scenarios.loader import load_scenario


def _tails(prob, options=None):
    """Fresh tail controllers ``N - 1 .. 1`` of ``prob`` (DAQP), and their kernels."""
    ctrl = ConstraintHorizonMPC.from_problem(prob, "daqp", options)
    tails = [ctrl.tail_controller(n) for n in range(prob.N - 1, 0, -1)]
    return tails, [t._kernel for t in tails]


def _states(x0, J: int, K: int, seed: int, spread: float = 2.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return x0 * rng.uniform(0.1, spread, size=(J, K, 1)) + 0.1 * rng.normal(size=(J, K, x0.size))


def _rows(X: np.ndarray) -> np.ndarray:
    P = np.empty((*X.shape[:2], 1 + X.shape[2]))
    P[..., 0], P[..., 1:] = 1.0, X
    return P


def _each(kernels, X, P):
    """Each kernel's own lean batch (``yx_out``): codes, fvals (J, K) and ``Y x`` (J, K, n)."""
    J, K, n = X.shape
    fv, YX, codes = np.empty((J, K)), np.empty((J, K, n)), []
    with np.errstate(invalid="ignore"):
        for j, kern in enumerate(kernels):
            c, fv[j], _, _, _ = kern.lean_many(X[j], P=P[j], quiet=False, yx_out=YX[j])
            codes.append(c)
    return codes, fv, YX


def _grouped(kernels, X, P):
    J, K, n = X.shape
    fv, YX = np.empty((J, K)), np.empty((J, K, n))
    group = LeanGroup.of(kernels)
    assert group is not None
    with np.errstate(invalid="ignore"):
        codes = group.run(P, X, YX, fv)
    return codes, fv, YX


def _same_codes(a, b) -> None:
    for x, y in zip(a, b, strict=True):
        if x is None or y is None:
            assert x is None and y is None
        else:
            assert x.tolist() == y.tolist()


@pytest.mark.parametrize("seed", range(8))
def test_group_gives_each_kernels_lean_batch_bit_for_bit(seed):
    """From the same cold starts, the group's objective values, ``Y x`` and codes are those of
    each tail's own ``lean_many``, bit for bit (NaN where a solve failed)."""
    prob, x0 = random_constrained_problem(seed)
    if prob.N < 3:
        prob, x0 = random_constrained_problem(seed + 100)
    J = prob.N - 1
    K = 1 + seed * 7 % MAX_ROWS
    X = _states(x0, J, K, seed, spread=4.0)  # far starts too: some infeasible, some failed
    P = _rows(X)
    ref = _each(_tails(prob)[1], X, P)
    got = _grouped(_tails(prob)[1], X, P)
    _same_codes(got[0], ref[0])
    np.testing.assert_array_equal(got[1], ref[1])
    np.testing.assert_array_equal(got[2], ref[2])


@pytest.mark.parametrize("seed", range(4))
def test_group_reports_the_batches_codes_where_a_check_fails(seed):
    """With DAQP's tolerance loosened (``primal_tol = 1e3``) solutions violate the constraints:
    the group's fast test fails, and each batch gets the codes of its own check (4: a
    violation), its values NaN there."""
    prob, x0 = random_constrained_problem(seed)
    J, K = prob.N - 1, 9
    X = _states(x0, J, K, seed)
    P = _rows(X)
    loose = {"primal_tol": 1e3}
    ref = _each(_tails(prob, loose)[1], X, P)
    got = _grouped(_tails(prob, loose)[1], X, P)
    _same_codes(got[0], ref[0])
    np.testing.assert_array_equal(got[1], ref[1])
    assert any(c is not None and (c == 4).any() for c in ref[0])


def test_group_marks_a_nan_solution_as_a_numerical_error(paper_scenario):
    """A solution with a NaN (the solver's loop altered to return one) gets code 3 and a NaN
    value, as in the batch alone; the batch's other rows keep theirs."""
    prob = paper_scenario.problem
    J, K = 4, 5
    X = _states(np.asarray(paper_scenario.x0, float), J, K, 0, spread=1.0)
    P = _rows(X)

    def poisoned(kernels):
        run = kernels[2]._run_rows

        def loop(*a, **k):
            codes, fv, Z, it, tm = run(*a, **k)
            Z[1, 0] = np.nan
            return codes, fv, Z, it, tm

        kernels[2]._run_rows = loop
        return kernels[:J]

    ref = _each(poisoned(_tails(prob)[1]), X, P)
    got = _grouped(poisoned(_tails(prob)[1]), X, P)
    assert ref[0][2] is not None and ref[0][2].tolist()[1] == 3
    _same_codes(got[0], ref[0])
    np.testing.assert_array_equal(got[1], ref[1])
    assert np.isnan(got[1][2, 1]) and np.isfinite(np.delete(got[1][2], 1)).all()


def test_group_is_refused_where_a_kernel_has_no_lean_batch(paper_scenario):
    prob = paper_scenario.problem
    _, kernels = _tails(prob)
    assert LeanGroup.of([]) is None
    assert LeanGroup.of([*kernels[:2], None]) is None
    osqp = ConstraintHorizonMPC.from_problem(prob, "osqp")
    assert LeanGroup.of([kernels[0], osqp._kernel]) is None
    with pytest.raises(ValueError, match="one batch per kernel"):
        g = LeanGroup.of(kernels[:2])
        X = np.zeros((2, MAX_ROWS + 1, prob.n_x))
        g.run(_rows(X), X, np.empty_like(X), np.empty((2, MAX_ROWS + 1)))


def test_certificates_equal_the_pass_by_pass_path(monkeypatch):
    """``analyze`` with the grouped passes gives the certificate of the pass-by-pass path, bit
    for bit, for a kept controller, a fresh one, and one whose kept tails another live
    evaluator holds (it builds its own tails and a group of its own)."""
    sc = load_scenario("paper-certificate")
    ctrl = sc.controller(20, 10, "daqp")
    cl = simulate(ctrl, sc.x0, sc.max_steps, sc.tol)
    grouped = [analyze(ctrl, cl), analyze(ctrl, cl)]
    holder = ValueFunctionEvaluator(ctrl)
    for n in range(1, sc.problem.N + 1):
        holder.tail(n)  # held: the next analysis cannot take the kept tails
    grouped.append(analyze(ctrl, cl))
    del holder
    monkeypatch.setattr(proof_set, "_lean_group", lambda *a: None)
    plain = analyze(sc.controller(20, 10, "daqp"), cl)
    assert plain.beta_matrix.shape[0] > 2  # several passes of (7a)
    for cert in grouped:
        assert cert.alpha == plain.alpha and cert.beta == plain.beta
        np.testing.assert_array_equal(cert.beta_matrix, plain.beta_matrix)
        assert cert.per_inequality.alpha == plain.per_inequality.alpha
        assert cert.a_posteriori.alpha == plain.a_posteriori.alpha
        assert cert.solves == plain.solves


def test_group_is_refused_where_padding_would_cost_more_than_it_saves():
    """paper-certificate's nine passes at (20, 10) are one group; its nineteen at (40, 20)
    (tails of 39 down to 21 steps, each with its own constraint rows) are checked batch by
    batch: the padded product would cost more than the calls it saves."""
    sc = load_scenario("paper-certificate")
    for (N, M), grouped in [((20, 10), True), ((40, 20), False)]:
        ctrl = sc.controller(N, M, "daqp")
        kernels = [ctrl.tail_controller(N - Mp + 1)._kernel for Mp in range(2, M + 1)]
        assert (LeanGroup.of(kernels) is not None) is grouped


@pytest.mark.parametrize("seed", range(6))
def test_value_tables_equal_each_tails_solve_many(seed, monkeypatch):
    """``evaluate`` and ``evaluate_many`` over several tails run them as one group: the values,
    first inputs, stage costs and statuses of each tail's own ``solve_many``, bit for bit
    (failed solves included: far states)."""
    prob, x0 = random_constrained_problem(seed)
    rng = np.random.default_rng(seed)
    X = x0 * rng.uniform(0.1, 5.0, size=(7, 1))
    ns = tuple(range(prob.N + 1))

    def tables():
        ev = ValueFunctionEvaluator(ConstraintHorizonMPC.from_problem(prob, "daqp"))
        return ev.evaluate_many(X, ns), [ev.evaluate(x, ns) for x in X[:3]]

    grouped = tables()
    with monkeypatch.context() as mp:
        mp.setattr(ValueFunctionEvaluator, "lean_group", lambda *a: None)
        plain = tables()
    a, b = grouped[0], plain[0]
    for f in ("V", "mu", "stage"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert a.status == b.status and a.solves == b.solves
    for va, vb in zip(grouped[1], plain[1], strict=True):
        assert va.status == vb.status
        for n in ns:
            np.testing.assert_array_equal([va.V[n], va.stage[n]], [vb.V[n], vb.stage[n]])
            np.testing.assert_array_equal(
                np.asarray(va.mu[n], dtype=float), np.asarray(vb.mu[n], dtype=float)
            )
