"""chmpc: Model Predictive Control with a constraint horizon.

Implements "Constraint Horizon in Model Predictive Control" (Do Nascimento, Wang,
Papachristodoulou, Margellos, 2025): an MPC with prediction horizon ``N`` whose state and CBF
constraints act only on the first ``M = N - Ñ`` predicted steps, with the paper's
suboptimality certificate.  Index conventions: see ``docs/theory.md``.

The package is grouped into wings (see the README's "Development" section): ``model``,
``control``, ``linear``, ``nonlinear``, ``simulation``, ``certificates``, ``baselines``,
``scenarios``, ``studies``, ``reports`` and ``cli``.
"""

from chmpc._version import __version__
from chmpc.control.solution import Solution
from chmpc.control.status import SolveStatus
from chmpc.errors import ChmpcError, ConfigurationError, InfeasibleError, ScenarioError
from chmpc.linear.backends.registry import SOLVERS
from chmpc.linear.controller import ConstraintHorizonMPC
from chmpc.model.cbf_forms import HigherOrderCBF, RelaxedCBF
from chmpc.model.constraints import AffineCBF, Constraints, InputBox, InputPolytope, StatePolytope
from chmpc.model.cost import QuadraticCost
from chmpc.model.disturbance import GaussianNoise, NoiseFunction, NoiseSequence, UniformNoise
from chmpc.model.outputs import OutputModel, OutputPolytope
from chmpc.model.problem import MPCProblem
from chmpc.model.rates import InputRateBox
from chmpc.model.reference import Reference, ReferenceTrajectory
from chmpc.model.soft import Soft
from chmpc.model.systems import LinearSystem, double_integrator
from chmpc.model.terminal import TerminalPolytope
from chmpc.simulation.batch import ClosedLoopBatch, simulate_many
from chmpc.simulation.closed_loop import InfeasiblePolicy, simulate
from chmpc.simulation.result import ClosedLoopResult

__all__ = [
    "AffineCBF",
    "ChmpcError",
    "ClosedLoopBatch",
    "ClosedLoopResult",
    "ConfigurationError",
    "ConstraintHorizonMPC",
    "Constraints",
    "GaussianNoise",
    "HigherOrderCBF",
    "InfeasibleError",
    "InfeasiblePolicy",
    "InputBox",
    "InputPolytope",
    "InputRateBox",
    "LinearSystem",
    "MPCProblem",
    "OutputModel",
    "OutputPolytope",
    "NoiseFunction",
    "NoiseSequence",
    "QuadraticCost",
    "Reference",
    "ReferenceTrajectory",
    "RelaxedCBF",
    "SOLVERS",
    "ScenarioError",
    "Soft",
    "Solution",
    "SolveStatus",
    "StatePolytope",
    "TerminalPolytope",
    "UniformNoise",
    "double_integrator",
    "simulate",
    "simulate_many",
    "__version__",
]
