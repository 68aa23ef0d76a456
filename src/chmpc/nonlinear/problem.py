"""The constraint-horizon NMPC problem and its tail problems (the nonlinear :class:`~chmpc.model.problem.MPCProblem`)."""

from __future__ import annotations

from dataclasses import dataclass, field

from chmpc.errors import ConfigurationError
from chmpc.model.cost import QuadraticCost
from chmpc.model.problem import MPCProblem, ProblemBase, resolve_horizons
from chmpc.model.systems import LinearSystem
from chmpc.nonlinear.constraints import NonlinearConstraints
from chmpc.nonlinear.cost import NonlinearCost
from chmpc.nonlinear.system import NonlinearSystem

__all__ = ["NonlinearProblem"]


@dataclass(frozen=True, eq=False)
class NonlinearProblem(ProblemBase):
    """A constraint-horizon NMPC problem (the nonlinear :class:`~chmpc.model.problem.MPCProblem`).

    Parameters
    ----------
    system : NonlinearSystem or LinearSystem
        A ``LinearSystem`` is wrapped by :meth:`NonlinearSystem.linear`.
    cost : QuadraticCost or NonlinearCost
    constraints : NonlinearConstraints or Constraints, optional
        Core ``Constraints`` are taken over group by group.
    N : int
        Prediction horizon (>= 1).
    M : int, optional
        Constraint horizon, ``0 <= M <= N``; defaults to ``N``.

    Attributes
    ----------
    horizons : tuple of int
        The resolved constraint horizon of each state group (polytopes first, then barriers).
    """

    system: NonlinearSystem
    cost: QuadraticCost | NonlinearCost
    constraints: NonlinearConstraints = field(default_factory=NonlinearConstraints)
    N: int = 10
    M: int | None = None
    horizons: tuple[int, ...] = field(init=False)

    def __post_init__(self) -> None:
        system = self.system
        if isinstance(system, LinearSystem):
            system = NonlinearSystem.linear(system)
        if not isinstance(system, NonlinearSystem):
            raise ConfigurationError(
                f"system: expected NonlinearSystem or LinearSystem, got {type(system).__name__}"
            )
        if not isinstance(self.cost, (QuadraticCost, NonlinearCost)):
            raise ConfigurationError(
                f"cost: expected QuadraticCost or NonlinearCost, got {type(self.cost).__name__}"
            )
        constraints = NonlinearConstraints.from_constraints(self.constraints)
        n_x, n_u = system.n_x, system.n_u
        cname = ("Q", "R") if isinstance(self.cost, QuadraticCost) else ("stage", "stage")
        if self.cost.n_x != n_x:
            raise ConfigurationError(
                f"{cname[0]}: the cost takes {self.cost.n_x} states, the system has {n_x}"
            )
        if self.cost.n_u != n_u:
            raise ConfigurationError(
                f"{cname[1]}: the cost takes {self.cost.n_u} inputs, the system has {n_u}"
            )
        constraints.check_dimensions(n_x, n_u)
        N, M, horizons = resolve_horizons(self.N, self.M, constraints.state_groups)
        object.__setattr__(self, "system", system)
        object.__setattr__(self, "constraints", constraints)
        object.__setattr__(self, "N", N)
        object.__setattr__(self, "M", M)
        object.__setattr__(self, "horizons", tuple(horizons))

    @classmethod
    def from_linear(cls, problem: MPCProblem) -> NonlinearProblem:
        """The same problem as a core :class:`~chmpc.model.problem.MPCProblem` (for cross-checks)."""
        if not isinstance(problem, MPCProblem):
            raise ConfigurationError(f"problem: expected MPCProblem, got {type(problem).__name__}")
        return cls(
            NonlinearSystem.linear(problem.system),
            problem.cost,
            NonlinearConstraints.from_constraints(problem.constraints),
            problem.N,
            problem.M,
        )
