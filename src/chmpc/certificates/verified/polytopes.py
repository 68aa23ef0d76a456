"""Small operations on H-polytopes ``{x : A x <= b}`` shared by the verified wing."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linprog

__all__ = ["chebyshev_center", "unique_points"]


def chebyshev_center(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float] | None:
    """The centre and radius of the largest ball in ``{A x <= b}`` (one linear program, HiGHS).

    Returns ``None`` when the program has no optimum (an empty or unbounded polytope).
    """
    d = A.shape[1]
    norms = np.linalg.norm(A, axis=1)
    res = linprog(
        np.r_[np.zeros(d), -1.0],
        A_ub=np.hstack([A, norms[:, None]]),
        b_ub=b,
        bounds=[(None, None)] * d + [(0, None)],
        method="highs",
    )
    if res.status != 0:
        return None
    return res.x[:d], float(res.x[-1])


def unique_points(V: np.ndarray, rtol: float = 1e-12) -> np.ndarray:
    """The rows of ``V`` with repeats merged.

    Qhull repeats a vertex where more than ``d`` facets meet; two rows are one where they
    differ by at most ``rtol (1 + max |V|)``.
    """
    span = 1.0 + float(np.abs(V).max(initial=0.0))
    keep: list[np.ndarray] = []
    for v in V:
        if not any(np.abs(v - w).max() <= rtol * span for w in keep):
            keep.append(v)
    return np.array(keep)
