"""The receding-horizon closed loop, shared by the QP and the NLP paths.

The nominal loop and, with a plant, disturbances or measurement noise, the loop of
:mod:`chmpc.simulation.uncertain`.
"""

from chmpc.simulation.batch import ClosedLoopBatch, simulate_many
from chmpc.simulation.closed_loop import DEFAULT_TOL, InfeasiblePolicy, simulate
from chmpc.simulation.result import SAFETY_TOL, ClosedLoopResult

__all__ = [
    "ClosedLoopBatch",
    "ClosedLoopResult",
    "DEFAULT_TOL",
    "InfeasiblePolicy",
    "SAFETY_TOL",
    "simulate",
    "simulate_many",
]
