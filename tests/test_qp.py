"""The condensed and the sparse QP describe the same problem (and the conventions note)."""

from __future__ import annotations

import daqp
import numpy as np
import osqp
import pytest
from helpers import RefMPC, random_constrained_problem, random_cost, random_system, rel_err

from chmpc import AffineCBF, Constraints, InputBox, MPCProblem, StatePolytope
from chmpc.linear.condensed import CondensedQP, prediction_matrices
from chmpc.linear.sparse import SparseQP


def _feasible_problems():
    out, seed = [], 0
    while len(out) < 6:
        problem, x0 = random_constrained_problem(seed)
        if RefMPC.from_problem(problem).solve(x0).ok:
            out.append(pytest.param(problem, x0, id=f"seed{seed}"))
        seed += 1
    return out


FEASIBLE = _feasible_problems()


def _paper_like(paper_problem, N=6, M=3):
    return paper_problem.with_horizons(N, M)


def _solve_condensed_daqp(qp: CondensedQP, x0):
    """Solve the condensed QP with daqp directly (not through chmpc's backend)."""
    nb = 0 if qp.lb is None else qp.n_var
    bu = np.concatenate(([] if qp.ub is None else [np.minimum(qp.ub, 1e30)]) + [qp.w + qp.E @ x0])
    bl = np.concatenate(
        ([] if qp.lb is None else [np.maximum(qp.lb, -1e30)]) + [np.full(qp.n_rows, -1e30)]
    )
    assert nb + qp.n_rows == len(bu)
    x, _, flag, _ = daqp.solve(
        np.ascontiguousarray(qp.H),
        np.ascontiguousarray(qp.F @ x0),
        np.ascontiguousarray(qp.G),
        bu,
        bl,
        np.zeros(len(bu), dtype=np.int32),
    )
    assert flag == 1
    return np.asarray(x)


def _solve_sparse_osqp(qp: SparseQP, x0):
    lo, hi = qp.bounds(x0)
    prob = osqp.OSQP()
    prob.setup(
        qp.P,
        qp.q,
        qp.A,
        lo,
        hi,
        verbose=False,
        eps_abs=1e-10,
        eps_rel=1e-10,
        polishing=True,
        max_iter=200000,
        polish_refine_iter=20,
    )
    res = prob.solve()
    assert res.info.status == "solved", res.info.status
    return res.x


@pytest.mark.parametrize(("problem", "x0"), FEASIBLE)
def test_condensed_and_sparse_have_the_same_optimum(problem, x0):
    cq, sq = CondensedQP(problem), SparseQP(problem)
    U = _solve_condensed_daqp(cq, x0)
    z = _solve_sparse_osqp(sq, x0)
    v_condensed = cq.value(x0, U)
    v_sparse = 0.5 * z @ (sq.P @ z) + x0 @ problem.cost.Q @ x0
    assert rel_err(v_condensed, v_sparse) <= 1e-6
    np.testing.assert_allclose(sq.inputs_of(z), U, atol=1e-5)
    # both agree with the independent CVXPY formulation too
    ref = RefMPC.from_problem(problem).solve(x0)
    assert rel_err(v_condensed, ref.value) <= 1e-6
    # the states in z are the condensed prediction
    N, n = problem.N, problem.n_x
    np.testing.assert_allclose(z[N * problem.n_u :].reshape(N, n), cq.predict(x0, U)[1:], atol=1e-5)


@pytest.mark.parametrize("seed", range(6))
def test_value_predict_and_rows_agree_for_arbitrary_inputs(seed):
    """For any U (optimal or not) both QPs give the same cost and the same constraint rows."""
    problem, x0 = random_constrained_problem(seed)
    # a group horizon different from M, and a terminal weight, to cover those paths
    c = problem.constraints
    polys = tuple(StatePolytope(p.H, p.h, horizon=problem.N) for p in c.state_polytopes)
    cost = random_cost(seed, problem.n_x, problem.n_u, terminal=True)
    problem = MPCProblem(
        problem.system, cost, Constraints(c.inputs, (), polys, c.barriers), problem.N, problem.M
    )
    cq, sq = CondensedQP(problem), SparseQP(problem)
    sysm = problem.system
    rng = np.random.default_rng(seed)
    N, n, m = problem.N, problem.n_x, problem.n_u
    for _ in range(5):
        U = rng.normal(size=N * m)
        # predict == stepping the system
        X = [x0]
        for i in range(N):
            X.append(sysm.step(X[-1], U[i * m : (i + 1) * m]))
        X = np.array(X)
        np.testing.assert_allclose(cq.predict(x0, U), X, atol=1e-10)
        # value == direct sum of stage costs + terminal cost
        Us = U.reshape(N, m)
        direct = sum(cost.stage(X[i], Us[i]) for i in range(N)) + cost.terminal(X[N])
        assert rel_err(cq.value(x0, U), direct) <= 1e-10
        z = np.concatenate([U, X[1:].ravel()])
        assert rel_err(0.5 * z @ (sq.P @ z) + x0 @ cost.Q @ x0, direct) <= 1e-10
        # sparse rows: the dynamics rows hold exactly, the others have the condensed violation
        lo, hi = sq.bounds(x0)
        Az = sq.A @ z
        eq = lo == hi
        assert eq.sum() == N * n
        np.testing.assert_allclose(Az[eq], lo[eq], atol=1e-10)
        viol_sparse = max(np.max(lo[~eq] - Az[~eq]), np.max(Az[~eq] - hi[~eq]))
        assert viol_sparse == pytest.approx(cq.max_violation(x0, U), abs=1e-10)
        # and the condensed violation is the one of the conventions note, computed by hand
        tol_rows = [np.max(np.abs(Us) - c.inputs.upper)]
        for p in polys:
            tol_rows.append(np.max(X[1 : N + 1] @ p.H.T - p.h))
        for b in c.barriers:
            h = X @ b.c + b.d
            tol_rows.append(np.max((1 - b.gamma) * h[: problem.M] - h[1 : problem.M + 1]))
        # the CBF rows are scaled the same way (no normalisation), so maxima coincide
        assert cq.max_violation(x0, U) == pytest.approx(max(tol_rows), abs=1e-10)


def test_row_labels_follow_the_conventions(paper_problem):
    prob = _paper_like(paper_problem, N=6, M=3)
    qp = CondensedQP(prob)
    labels = qp.row_labels
    assert len(labels) == qp.n_rows == 3 * 4 + 3 + 3
    assert [i for name, i in labels if name == "velocity"] == [1] * 4 + [2] * 4 + [3] * 4
    assert [i for name, i in labels if name == "h1"] == [0, 1, 2]
    assert [i for name, i in labels if name == "h2"] == [0, 1, 2]
    np.testing.assert_allclose(qp.H, qp.H.T)
    assert np.linalg.eigvalsh(qp.H).min() > 0
    np.testing.assert_array_equal(qp.lb, -2 * np.ones(12))
    np.testing.assert_array_equal(qp.ub, 2 * np.ones(12))


def test_prediction_matrices_closed_form():
    sysm = random_system(3, n=3, m=2)
    A, B = sysm.A, sysm.B
    Phi, Gamma = prediction_matrices(A, B, 4)
    for i in range(5):
        np.testing.assert_allclose(Phi[3 * i : 3 * i + 3], np.linalg.matrix_power(A, i), atol=1e-12)
        for j in range(4):
            blk = Gamma[3 * i : 3 * i + 3, 2 * j : 2 * j + 2]
            want = np.linalg.matrix_power(A, i - 1 - j) @ B if j < i else np.zeros((3, 2))
            np.testing.assert_allclose(blk, want, atol=1e-12)


def test_no_constraint_rows_with_M_zero():
    sysm = random_system(1, n=2, m=1)
    cons = Constraints(
        inputs=InputBox([-1.0], [1.0]),
        state_polytopes=(StatePolytope(np.eye(2), [1.0, 1.0]),),
        barriers=(AffineCBF([1.0, 0.0], 1.0, 0.5),),
    )
    prob = MPCProblem(sysm, random_cost(1, 2, 1), cons, 5, 0)
    qp = CondensedQP(prob)
    assert qp.n_rows == 0 and qp.G.shape == (0, 5)
    sq = SparseQP(prob)
    assert sq.A.shape == (5 * 2 + 5, 5 + 10)  # dynamics rows + input box rows only
