"""What a user states: systems, costs, constraint groups and barriers, the problem.

* :mod:`~chmpc.model.systems` -- :class:`LinearSystem` (exact ZOH, python-control import);
* :mod:`~chmpc.model.cost` -- :class:`QuadraticCost`;
* :mod:`~chmpc.model.constraints` -- input sets (all N steps), state polytopes and affine CBFs
  (on the constraint horizon, each group with its own optional horizon);
* :mod:`~chmpc.model.problem` -- :class:`MPCProblem` (paper eq. 2) and its tail problems;
* :mod:`~chmpc.model.disturbance` -- additive noise models (process disturbances, measurement
  noise) for closed loops that are not nominal.

This wing imports nothing of chmpc but :mod:`chmpc.errors` and the validation helpers.
"""

from chmpc.model.constraints import AffineCBF, Constraints, InputBox, InputPolytope, StatePolytope
from chmpc.model.cost import QuadraticCost
from chmpc.model.disturbance import (
    AdditiveNoise,
    GaussianNoise,
    NoiseFunction,
    NoiseSequence,
    UniformNoise,
)
from chmpc.model.problem import MPCProblem, ProblemBase, resolve_horizons, shift_horizons
from chmpc.model.systems import LinearSystem, double_integrator

__all__ = [
    "AdditiveNoise",
    "AffineCBF",
    "Constraints",
    "GaussianNoise",
    "InputBox",
    "InputPolytope",
    "LinearSystem",
    "MPCProblem",
    "NoiseFunction",
    "NoiseSequence",
    "ProblemBase",
    "QuadraticCost",
    "StatePolytope",
    "UniformNoise",
    "double_integrator",
    "resolve_horizons",
    "shift_horizons",
]
