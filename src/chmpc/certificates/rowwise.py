"""Exact reductions along the rows of tall, narrow arrays (many states of a few coordinates).

NumPy reduces ``A.max(axis=1)`` of an array ``(K, n)`` with one inner loop per row, which costs
about 50 ns a row when ``n`` is a few states: more than the whole pass for the few hundred rows
of a certificate.  Reducing the transposed copy along its first axis runs ``n - 1`` elementwise
passes over ``K`` entries instead.  Only reductions whose result does not depend on the order of
the operations are formed so (maximum, logical or); sums are not (their round-off would).
"""

from __future__ import annotations

import numpy as np

__all__ = ["row_abs_max", "row_any"]


def row_abs_max(A: np.ndarray) -> np.ndarray:
    """``np.abs(A).max(axis=1)`` of a 2-D array with at least one column, the same numbers.

    NaN where a row has a NaN, as ``max`` gives it.
    """
    return np.ascontiguousarray(np.abs(A).T).max(axis=0)


def row_any(A: np.ndarray) -> np.ndarray:
    """``A.any(axis=1)`` of a 2-D array (``False`` for rows of no column)."""
    return np.ascontiguousarray(A.T).any(axis=0)
