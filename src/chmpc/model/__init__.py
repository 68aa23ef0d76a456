"""What a user states: systems, costs, constraint groups and barriers, the problem.

* :mod:`~chmpc.model.systems` -- :class:`LinearSystem` (exact ZOH, python-control import);
* :mod:`~chmpc.model.cost` -- :class:`QuadraticCost` (with output and rate weights, ``P =
  "dare"``) and :class:`StageCost` (what a problem minimises);
* :mod:`~chmpc.model.constraints` -- input sets (all N steps), state polytopes and affine CBFs
  (on the constraint horizon, each group with its own optional horizon);
* :mod:`~chmpc.model.cbf_forms` -- the relaxed decay rate and higher-order DCBFs;
* :mod:`~chmpc.model.outputs` -- :class:`OutputModel` ``y = C x + D u`` and output polytopes;
* :mod:`~chmpc.model.reference` -- set-points and reference trajectories, steady states;
* :mod:`~chmpc.model.rates` -- the input-rate box;
* :mod:`~chmpc.model.soft` -- soft groups (:class:`Soft`);
* :mod:`~chmpc.model.terminal` -- terminal polytopes and the DARE terminal weight;
* :mod:`~chmpc.model.problem` -- :class:`MPCProblem` (paper eq. 2) and its tail problems;
* :mod:`~chmpc.model.disturbance` -- additive noise models (process disturbances, measurement
  noise) for closed loops that are not nominal.

This wing imports nothing of chmpc but :mod:`chmpc.errors` and the validation helpers.
"""

from chmpc.model.cbf_forms import HigherOrderCBF, RelaxedCBF
from chmpc.model.constraints import AffineCBF, Constraints, InputBox, InputPolytope, StatePolytope
from chmpc.model.cost import QuadraticCost, StageCost
from chmpc.model.disturbance import (
    AdditiveNoise,
    GaussianNoise,
    NoiseFunction,
    NoiseSequence,
    UniformNoise,
)
from chmpc.model.outputs import OutputModel, OutputPolytope
from chmpc.model.problem import MPCProblem, ProblemBase, resolve_horizons, shift_horizons
from chmpc.model.rates import InputRateBox
from chmpc.model.reference import Reference, ReferenceTrajectory, SteadyState
from chmpc.model.soft import Soft
from chmpc.model.systems import LinearSystem, double_integrator
from chmpc.model.terminal import TerminalPolytope, dare_weight

__all__ = [
    "AdditiveNoise",
    "AffineCBF",
    "Constraints",
    "GaussianNoise",
    "HigherOrderCBF",
    "InputBox",
    "InputPolytope",
    "InputRateBox",
    "LinearSystem",
    "MPCProblem",
    "OutputModel",
    "OutputPolytope",
    "NoiseFunction",
    "NoiseSequence",
    "ProblemBase",
    "QuadraticCost",
    "Reference",
    "ReferenceTrajectory",
    "RelaxedCBF",
    "Soft",
    "StageCost",
    "StatePolytope",
    "SteadyState",
    "TerminalPolytope",
    "dare_weight",
    "UniformNoise",
    "double_integrator",
    "resolve_horizons",
    "shift_horizons",
]
