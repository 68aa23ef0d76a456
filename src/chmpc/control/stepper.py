"""What a receding-horizon loop needs of a controller, step by step (the lean closed loop).

:func:`chmpc.simulation.simulate` runs one loop for every controller; what happens inside a
step is the controller's business.  A controller that can do better than "build a
:class:`~chmpc.control.solution.Solution` per step" provides ``closed_loop_stepper()``,
returning a :class:`Stepper`; every other controller is driven through its ``solve`` by the
generic stepper of :mod:`chmpc.simulation.steppers`.

A stepper's :meth:`Stepper.start` returns :class:`LoopSteps`: plain callables (closures over
preallocated buffers, so that a step costs no attribute look-ups) which the loop calls in this
order at step ``k``::

    code = solve(k)            # solve at x(k); 0: an input is ready, else a failure code
    shift(k)                   # only after a failure with on_infeasible="shifted"
    l_k = advance(k)           # apply the input: record x(k), u(k), move to x(k+1)

and, once the loop has ended after ``T`` applied steps, ``finish(T)`` returns the
:class:`StepRecords`.  A loop whose plant is not the controller's model, or whose state is
measured with noise (:mod:`chmpc.simulation.uncertain`), calls instead of ``advance``::

    u = applied()              # the input of step k (after solve or shift), a view
    move(k, y, l_k)            # record step k, then solve next at the measured state y

so that the controller side always holds the input that was applied.  Codes: ``0`` .. ``4``
index :data:`~chmpc.control.status.STATUS_OF_CODE` (0 optimal, 4 constraint violation), and
:data:`DIVERGED` means that ``x(k)`` lies beyond the loop's divergence bound
(:func:`divergence_bound`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np

from chmpc.control.status import SolveStatus
from chmpc.model.systems import MAX_STATE_MAGNITUDE

__all__ = [
    "DIVERGED",
    "DIVERGENCE_FACTOR",
    "LoopSteps",
    "StepRecords",
    "Stepper",
    "divergence_bound",
]

#: Failure code of ``solve(k)``: the state ``x(k)`` is beyond the divergence bound.
DIVERGED = 5

#: A closed loop stops as ``"diverged"`` at the first state with
#: ``|x(k)|_inf > min(DIVERGENCE_FACTOR * max(1, |x(0)|_inf), MAX_STATE_MAGNITUDE)`` (or a
#: non-finite entry).
DIVERGENCE_FACTOR = 1e10


def divergence_bound(x0: np.ndarray) -> float:
    """The divergence bound of a closed loop started at ``x0`` (see :data:`DIVERGENCE_FACTOR`)."""
    scale = max(1.0, float(np.abs(x0).max())) if x0.size else 1.0  # (the method: no wrapper)
    return min(DIVERGENCE_FACTOR * scale, MAX_STATE_MAGNITUDE)


class StepRecords(NamedTuple):
    """What a stepper recorded over the ``T`` applied steps of one closed loop.

    ``states`` has ``T + 1`` rows (the last one is the state after the last step, or the state
    at which the loop stopped); ``values`` is NaN on steps that applied a shifted input, and
    may be a function that computes that array (called when someone reads the values);
    ``value0`` is ``V_N(x(0))`` when the first solve succeeded (else None); ``slacks`` are the
    slacks of the soft groups of each step's solution (T, n_slack), NaN rows on shifted steps
    (``None`` without soft groups).
    """

    states: np.ndarray
    inputs: np.ndarray
    stage_costs: np.ndarray
    values: np.ndarray | Callable[[], np.ndarray] | Any
    solve_times: np.ndarray
    iterations: np.ndarray
    statuses: tuple[SolveStatus, ...]
    step_info: tuple[dict, ...]
    value0: float | None = None
    slacks: np.ndarray | None = None


class LoopSteps(NamedTuple):
    """The callables of one closed loop (see the module docstring for the calling order).

    Attributes
    ----------
    solve : callable(k) -> int
        Solve at the current state ``x(k)``; ``0`` when an input is ready, else a code.
    shift : callable(k) -> bool
        Take the input of step ``k`` from the last successful plan (its next entry);
        ``False`` when there is no plan or it is used up.
    advance : callable(k) -> float
        Apply the input of step ``k``: record ``x(k)`` and ``u(k)``, move to ``x(k+1)``;
        return the stage cost ``l(x(k), u(k))``.
    state : callable() -> ndarray
        A copy of the current state.
    finish : callable(T) -> StepRecords
        The records of the ``T`` applied steps.
    applied : callable() -> ndarray, optional
        The input of the current step (ready after ``solve`` returned 0 or ``shift`` True).
    move : callable(k, y, l_k), optional
        Instead of ``advance``: record step ``k`` (the state it was solved at, its input and
        the stage cost ``l_k`` that the loop computed on the true state) and make ``y`` (the
        next measured state) the state of the next solve.  A stepper without ``applied`` and
        ``move`` runs nominal loops only (the loop then uses the generic stepper).
    """

    solve: Callable[[int], int]
    shift: Callable[[int], bool]
    advance: Callable[[int], float]
    state: Callable[[], np.ndarray]
    finish: Callable[[int], StepRecords]
    applied: Callable[[], np.ndarray] | None = None
    move: Callable[[int, np.ndarray, float], None] | None = None


@runtime_checkable
class Stepper(Protocol):
    """A controller's lean closed loop (returned by ``controller.closed_loop_stepper()``)."""

    def start(self, x0: np.ndarray, capacity: int, keep_plan: bool) -> LoopSteps:
        """Start a loop at ``x0`` with room for ``capacity`` steps.

        ``keep_plan``: keep the last successful input sequence for :attr:`LoopSteps.shift`.
        """
