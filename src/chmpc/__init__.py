"""chmpc: Model Predictive Control with a constraint horizon.

Implements "Constraint Horizon in Model Predictive Control" (Do Nascimento, Wang,
Papachristodoulou, Margellos, 2025): an MPC with prediction horizon ``N`` whose state and CBF
constraints act only on the first ``M = N - Ñ`` predicted steps, with the paper's
suboptimality certificate.  Index conventions: see ``docs/theory.md``.
"""

from .closed_loop import ClosedLoopResult, InfeasiblePolicy, simulate
from .constraints import AffineCBF, Constraints, InputBox, InputPolytope, StatePolytope
from .controller import ConstraintHorizonMPC, Solution
from .cost import QuadraticCost
from .errors import ChmpcError, ConfigurationError, InfeasibleError, ScenarioError
from .problem import MPCProblem
from .solvers import SOLVERS, SolveStatus
from .systems import LinearSystem, double_integrator

__version__ = "0.1.0"

__all__ = [
    "AffineCBF",
    "ChmpcError",
    "ClosedLoopResult",
    "ConfigurationError",
    "ConstraintHorizonMPC",
    "Constraints",
    "InfeasibleError",
    "InfeasiblePolicy",
    "InputBox",
    "InputPolytope",
    "LinearSystem",
    "MPCProblem",
    "QuadraticCost",
    "SOLVERS",
    "ScenarioError",
    "Solution",
    "SolveStatus",
    "StatePolytope",
    "double_integrator",
    "simulate",
    "__version__",
]
