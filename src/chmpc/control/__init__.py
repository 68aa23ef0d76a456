"""The contract between controllers and what uses them (closed loops, certificates, studies).

:class:`SolveStatus` and :class:`Solution` (one solve; :class:`SolveBatch` many),
:class:`Controller` (what a closed loop needs), :class:`Stepper` (a controller's lean closed
loop) and :class:`MPCControllerBase` (what the linear and nonlinear MPC share).
"""

from chmpc.control.controller import MPCControllerBase
from chmpc.control.protocol import Controller
from chmpc.control.solution import Solution, SolveBatch
from chmpc.control.status import SolveStatus
from chmpc.control.stepper import LoopSteps, Stepper, StepRecords

__all__ = [
    "Controller",
    "LoopSteps",
    "MPCControllerBase",
    "Solution",
    "SolveBatch",
    "SolveStatus",
    "StepRecords",
    "Stepper",
]
