"""Outcome of one solve, shared by every controller and solver backend."""

from __future__ import annotations

import enum

__all__ = ["SolveStatus"]


class SolveStatus(enum.StrEnum):
    """Outcome of one QP solve."""

    OPTIMAL = "optimal"
    INFEASIBLE = "infeasible"
    MAX_ITER = "max_iter"
    NUMERICAL_ERROR = "numerical_error"

    def __str__(self) -> str:
        return self.value
