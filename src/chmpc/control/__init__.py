"""The contract between controllers and what uses them (closed loops, certificates, studies).

:class:`SolveStatus` and :class:`Solution` (one solve), :class:`Controller` (what a closed
loop needs) and :class:`MPCControllerBase` (what the linear and nonlinear MPC share).
"""

from chmpc.control.controller import MPCControllerBase
from chmpc.control.protocol import Controller
from chmpc.control.solution import Solution
from chmpc.control.status import SolveStatus

__all__ = ["Controller", "MPCControllerBase", "Solution", "SolveStatus"]
