"""The solution check's set-up: ``z_free = -H^{-1} Fp theta`` by Cholesky (issue 22, item 2).

Ground truth: NumPy's least squares (what the check used before) and the residual
``H X - B``; a singular or ill-conditioned Hessian keeps the least-squares solution itself.
"""

from __future__ import annotations

import numpy as np
from helpers import random_constrained_problem
from hypothesis import given, settings
from hypothesis import strategies as st

from chmpc.linear.check import CondensedCheck, _solve_hessian
from chmpc.linear.condensed import CondensedQP


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(1, 30), k=st.integers(1, 6), seed=st.integers(0, 2**31), shift=st.floats(1e-3, 10)
)
def test_a_definite_hessian_is_solved(n, k, seed, shift):
    rng = np.random.default_rng(seed)
    L = rng.normal(size=(n, n))
    H = L @ L.T + shift * np.eye(n)
    B = rng.normal(size=(n, k))
    X = _solve_hessian(H, B)
    ref = np.linalg.lstsq(H, B, rcond=None)[0]
    cond = np.linalg.cond(H)
    assert np.abs(X - ref).max() <= 1e-12 * cond * max(1.0, np.abs(ref).max())
    assert np.abs(H @ X - B).max() <= 1e-12 * cond * max(1.0, np.abs(B).max())


def test_singular_and_ill_conditioned_hessians_keep_least_squares():
    rng = np.random.default_rng(0)
    B = rng.normal(size=(3, 2))
    for H in (np.diag([2.0, 1.0, 0.0]), np.diag([1.0, 1.0, 1e-13]), np.diag([1.0, -1.0, 1.0])):
        assert np.array_equal(_solve_hessian(H, B), np.linalg.lstsq(H, B, rcond=None)[0])
    assert _solve_hessian(np.zeros((0, 0)), np.zeros((0, 2))).shape == (0, 2)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 200))
def test_the_check_of_a_problem_gets_the_minimiser_without_constraints(seed):
    qp = CondensedQP(random_constrained_problem(seed)[0])
    chk = CondensedCheck(qp)
    ref = -np.linalg.lstsq(qp.H, qp.Fp, rcond=None)[0]
    assert np.abs(chk._Zfree - ref).max() <= 1e-9 * max(1.0, np.abs(ref).max())
