"""The result of one MPC solve at a measured state (:class:`Solution`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from chmpc.control.status import SolveStatus

__all__ = ["PlanBatch", "Solution", "SolveBatch"]


@dataclass(frozen=True)
class Solution:
    """Result of one MPC solve at a measured state.

    Attributes
    ----------
    status : SolveStatus
        ``OPTIMAL`` or why not.  When it is not optimal, ``u``, ``inputs``, ``states`` and
        ``value`` are ``None``: there is never a NaN or empty input to apply by mistake.
    u : ndarray (m,) or None
        First input ``mu_N(x) = u*(0)``.
    inputs : ndarray (N, m) or None
        Optimal input sequence ``u*(0) .. u*(N-1)``.
    states : ndarray (N+1, n) or None
        Predicted states ``x(0) .. x(N)``.
    value : float or None
        ``V_N(x)``: the true optimal cost, constant term included.
    iterations : int
        Solver iterations.
    solve_time : float
        Wall time of the solve in seconds (right-hand-side update, solve, reading the result).
    solver : str
        Backend name.
    raw_status : str
        The backend's own status text.
    info : dict
        Controller-specific extras (e.g. the slack of a relaxed CLF-CBF QP).
    """

    status: SolveStatus
    u: np.ndarray | None
    inputs: np.ndarray | None
    states: np.ndarray | None
    value: float | None
    iterations: int
    solve_time: float
    solver: str
    raw_status: str
    info: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """Whether the solve was optimal."""
        return self.status is SolveStatus.OPTIMAL


class SolveBatch(NamedTuple):
    """The results of one controller at many states (``solve_many``), in the states' order.

    Attributes
    ----------
    status : tuple of SolveStatus, length K
    value : ndarray (K,)
        ``V_N`` at each state, NaN where the solve was not optimal.
    u : ndarray (K, m)
        The first input at each state, NaN rows where the solve was not optimal.
    iterations : ndarray of int (K,)
    solve_time : ndarray (K,)
        Wall time of each solver call in seconds (NaN where ``solve_many(..., timed=False)``
        left the clocks out).
    """

    status: tuple[SolveStatus, ...]
    value: np.ndarray
    u: np.ndarray
    iterations: np.ndarray
    solve_time: np.ndarray


class PlanBatch(NamedTuple):
    """The optimal plans of one controller at many states (``plan_many``), in the states' order.

    Attributes
    ----------
    status : tuple of SolveStatus, length K
    value : ndarray (K,)
        ``V_N`` at each state, NaN where the solve was not optimal.
    inputs : ndarray (K, N, m)
        The optimal input sequences (NaN where not optimal).
    states : ndarray (K, N+1, n)
        The predicted states ``x(0) .. x(N)`` (NaN where not optimal).
    """

    status: tuple[SolveStatus, ...]
    value: np.ndarray
    inputs: np.ndarray
    states: np.ndarray
