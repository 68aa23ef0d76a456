"""The receding-horizon closed loop, shared by the QP and the NLP paths."""

from chmpc.simulation.closed_loop import DEFAULT_TOL, InfeasiblePolicy, simulate
from chmpc.simulation.result import ClosedLoopResult

__all__ = ["ClosedLoopResult", "DEFAULT_TOL", "InfeasiblePolicy", "simulate"]
