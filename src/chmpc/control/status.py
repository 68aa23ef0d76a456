"""Outcome of one solve, shared by every controller and solver backend."""

from __future__ import annotations

import enum

__all__ = ["SolveStatus", "STATUS_OF_CODE"]


class SolveStatus(enum.StrEnum):
    """Outcome of one QP solve.

    ``CONSTRAINT_VIOLATION``: the solver reported an optimum, but the solution violates a
    constraint of the problem by more than the documented tolerance (``docs/solvers.md``;
    e.g. after solver options that loosen its tolerances).  Closed loops treat it as a
    failed solve.
    """

    OPTIMAL = "optimal"
    INFEASIBLE = "infeasible"
    MAX_ITER = "max_iter"
    NUMERICAL_ERROR = "numerical_error"
    CONSTRAINT_VIOLATION = "constraint_violation"

    def __str__(self) -> str:
        return self.value


#: The statuses by the small integer codes of the lean solve path (0 is optimal).
STATUS_OF_CODE: tuple[SolveStatus, ...] = (
    SolveStatus.OPTIMAL,
    SolveStatus.INFEASIBLE,
    SolveStatus.MAX_ITER,
    SolveStatus.NUMERICAL_ERROR,
    SolveStatus.CONSTRAINT_VIOLATION,
)
