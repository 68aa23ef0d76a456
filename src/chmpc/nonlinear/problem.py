"""The constraint-horizon NMPC problem and its tail problems (the nonlinear :class:`~chmpc.model.problem.MPCProblem`)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property

from chmpc.errors import ConfigurationError
from chmpc.model.cost import QuadraticCost
from chmpc.model.outputs import OutputModel
from chmpc.model.problem import (
    MPCProblem,
    ProblemBase,
    check_dare_input_weight,
    check_feedthrough_horizons,
    check_input_weight,
    check_outputs,
    check_reference,
    check_target,
    effective_weights,
    resolve_horizons,
    stage_cost_about,
)
from chmpc.model.reference import Reference, ReferenceTrajectory, SteadyState
from chmpc.model.systems import LinearSystem
from chmpc.model.terminal import dare_weight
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
    outputs : OutputModel, optional
        ``y = C x + D u`` (a linear output map), as for the QP path.
    reference : Reference, optional
        A set-point (needs a :class:`~chmpc.model.cost.QuadraticCost`); its steady state
        ``f(x_s, u_s) = x_s`` is computed by IPOPT (:mod:`chmpc.nonlinear.steady_state`).
        Reference trajectories are for the QP path (their targets come from the linear
        steady-state map).
    target : SteadyState, optional
        The set-point's steady state (computed when not given; tail problems inherit it).

    Attributes
    ----------
    horizons : tuple of int
        The resolved constraint horizon of each state group (state polytopes, barriers,
        output polytopes).
    """

    system: NonlinearSystem
    cost: QuadraticCost | NonlinearCost
    constraints: NonlinearConstraints = field(default_factory=NonlinearConstraints)
    N: int = 10
    M: int | None = None
    outputs: OutputModel | None = None
    reference: Reference | None = None
    target: SteadyState | None = None
    horizons: tuple[int, ...] = field(init=False)

    _RESOLVED = ("target",)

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
        outputs = check_outputs(self.outputs, self.cost, n_x, n_u)
        constraints.check_dimensions(n_x, n_u, None if outputs is None else outputs.n_y)
        N, M, horizons = resolve_horizons(self.N, self.M, constraints.state_groups)
        check_feedthrough_horizons(constraints, horizons, outputs, N)
        check_input_weight(self.cost, outputs, n_u)
        object.__setattr__(self, "system", system)
        object.__setattr__(self, "constraints", constraints)
        object.__setattr__(self, "N", N)
        object.__setattr__(self, "M", M)
        object.__setattr__(self, "horizons", tuple(horizons))
        object.__setattr__(self, "outputs", outputs)
        if isinstance(self.reference, ReferenceTrajectory):
            raise ConfigurationError(
                "reference: a reference trajectory is for the QP path (its targets come from the"
                " linear steady-state map); NonlinearMPC tracks set-points (Reference)"
            )
        object.__setattr__(self, "reference", check_reference(self.reference, outputs, n_x))
        if self.reference is not None:
            if not isinstance(self.cost, QuadraticCost):
                raise ConfigurationError(
                    "reference: a set-point needs a QuadraticCost (the target enters as x - x_s,"
                    " u - u_s); with a NonlinearCost write the target into l(x, u)"
                )
            if self.target is None:
                from chmpc.nonlinear.steady_state import nonlinear_steady_state

                target = nonlinear_steady_state(self, self.reference, self.reference_kind)
            else:
                target = check_target(self.target, system)
            object.__setattr__(self, "target", target)
        elif self.target is not None:
            raise ConfigurationError("target: a steady state needs a set-point reference")
        cost = self.cost
        if isinstance(cost, QuadraticCost) and cost.unresolved:
            Qe, Re, Ne = self.weights
            check_dare_input_weight(cost, Re)
            t = self.target
            lin = system.linearize(
                None if t is None else t.x_s, None if t is None else t.u_s
            )  # the linearisation at the target (the origin without one)
            P = dare_weight(lin.A, lin.B, Qe, Re, Ne)
            P.setflags(write=False)
            object.__setattr__(self, "cost", replace(cost, P=P, terminal_rule="dare"))

    @cached_property
    def weights(self):
        """``(Q + C'QyC, R + D'QyD, C'QyD)`` of a QuadraticCost (output weight folded in)."""
        if not isinstance(self.cost, QuadraticCost):
            raise ConfigurationError("cost: a NonlinearCost has no quadratic weights")
        return effective_weights(self.cost, self.outputs, self.n_u)

    @property
    def time_varying(self) -> bool:
        """``False``: the NLP path tracks set-points only."""
        return False

    @property
    def has_rates(self) -> bool:
        """Whether ``u(-1)`` enters the problem (a rate weight or an input-rate box)."""
        rdu = getattr(self.cost, "Rdu", None)
        return rdu is not None or self.constraints.input_rates is not None

    @property
    def stage_cost(self):
        """The stage cost minimised (about the set-point's target); a NonlinearCost as it is."""
        if not isinstance(self.cost, QuadraticCost):
            return self.cost
        return stage_cost_about(self)

    @classmethod
    def from_linear(cls, problem: MPCProblem) -> NonlinearProblem:
        """The same problem as a core :class:`~chmpc.model.problem.MPCProblem` (for cross-checks)."""
        if not isinstance(problem, MPCProblem):
            raise ConfigurationError(f"problem: expected MPCProblem, got {type(problem).__name__}")
        if problem.time_varying:
            raise ConfigurationError(
                "reference: a reference trajectory is for the QP path; NonlinearMPC tracks"
                " set-points (Reference)"
            )
        return cls(
            NonlinearSystem.linear(problem.system),
            problem.cost,
            NonlinearConstraints.from_constraints(problem.constraints),
            problem.N,
            problem.M,
            outputs=problem.outputs,
            reference=problem.reference,
            target=problem.target,
        )
