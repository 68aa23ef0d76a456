"""Exact reductions along the rows of tall, narrow arrays (many states of a few coordinates).

NumPy reduces ``A.max(axis=1)`` of an array ``(K, n)`` with one inner loop per row, whose set-up
costs far more than the arithmetic when ``n`` is a few states.  Reducing the transposed copy
along its first axis runs ``n - 1`` elementwise passes over ``K`` entries instead (timings:
``bench/README.md``, issue 22, item 2).  Only reductions whose result does not depend on the order of
the operations are formed so (maximum, logical or); the quadratic forms of :func:`quad_forms`
add their terms in the order ``np.einsum`` adds them.
"""

from __future__ import annotations

import numpy as np

__all__ = ["COLUMN_FORM_ROWS", "quad_forms", "row_abs_max", "row_any"]


def row_abs_max(A: np.ndarray) -> np.ndarray:
    """``np.abs(A).max(axis=1)`` of a 2-D array with at least one column, the same numbers.

    NaN where a row has a NaN, as ``max`` gives it.
    """
    return np.ascontiguousarray(np.abs(A).T).max(axis=0)


def row_any(A: np.ndarray) -> np.ndarray:
    """``A.any(axis=1)`` of a 2-D array (``False`` for rows of no column)."""
    return np.ascontiguousarray(A.T).any(axis=0)


#: :func:`quad_forms` forms the sum term by term (3 elementwise passes a term) when the rows are
#: at least this many times the terms; below, ``np.einsum``'s per-row loop is the cheaper one.
COLUMN_FORM_ROWS = 64


def quad_forms(A: np.ndarray, W: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``np.einsum("ki,ij,kj->k", A, W, B)``: ``a_k' W b_k`` for the rows of ``A`` and ``B``.

    With many rows and few nonzero weights the sum is formed as ``np.einsum`` forms it (the
    terms ``(a_i W_ij) b_j`` added to 0 in the order ``i``, then ``j``), one term at a time
    over all rows, and without the terms of a zero weight: for finite ``A`` and ``B`` those
    are zeros, and adding a zero to the sum leaves it as it is (in round-to-nearest the sum,
    started at +0, is never -0).  The same numbers: ``tests/test_certificate_passes.py``
    holds both forms against ``np.einsum`` to the bit.
    """
    K, same = A.shape[0], B is A
    rows, cols = np.nonzero(W)
    if K < COLUMN_FORM_ROWS * max(rows.size, 1) or not (
        np.isfinite(A).all() and (same or np.isfinite(B).all())
    ):
        return np.einsum("ki,ij,kj->k", A, W, B)
    AT = np.ascontiguousarray(A.T)
    BT = AT if same else np.ascontiguousarray(B.T)
    out, term = np.zeros(K), np.empty(K)
    for i, j in zip(rows.tolist(), cols.tolist(), strict=True):
        np.multiply(AT[i], W[i, j], out=term)
        term *= BT[j]
        out += term
    return out
