"""Full-horizon MPC-CBF, MPC with distance constraints (MPC-DC), and constraints with another gamma."""

from __future__ import annotations

from dataclasses import replace

from chmpc.linear.controller import ConstraintHorizonMPC
from chmpc.model.constraints import Constraints, StatePolytope
from chmpc.model.cost import QuadraticCost
from chmpc.model.systems import LinearSystem

__all__ = ["full_horizon_mpc_cbf", "DistanceConstraintMPC", "with_gamma"]


def full_horizon_mpc_cbf(
    system: LinearSystem,
    cost: QuadraticCost,
    constraints: Constraints,
    N: int,
    solver: str = "daqp",
) -> ConstraintHorizonMPC:
    """MPC-CBF with constraints on the whole prediction horizon (M = N), as in Zeng et al. 2021."""
    return ConstraintHorizonMPC(system, cost, constraints, N=N, M=N, solver=solver)


def _distance_constraints(constraints: Constraints) -> Constraints:
    """Replace each CBF ``c.x + d`` by the state polytope ``-c.x <= d`` (same horizon)."""
    polys = tuple(
        StatePolytope(-b.c[None, :], [b.d], horizon=b.horizon, name=f"{b.name}>=0")
        for b in constraints.barriers
    )
    return replace(constraints, state_polytopes=constraints.state_polytopes + polys, barriers=())


class DistanceConstraintMPC(ConstraintHorizonMPC):
    """MPC-DC: distance constraints ``h(x(i)) >= 0`` on ``x(1) .. x(M)`` instead of CBF conditions.

    Each CBF of ``constraints`` becomes the state polytope ``-c.x <= d`` with the same horizon,
    so ``h`` must hold on the predicted states themselves.  The barrier values of closed loops
    are still reported for the original CBFs.

    Parameters
    ----------
    system, cost, constraints, N, M, solver, solver_options
        As for :class:`~chmpc.linear.controller.ConstraintHorizonMPC`.
    """

    def __init__(
        self,
        system: LinearSystem,
        cost: QuadraticCost,
        constraints: Constraints | None = None,
        N: int = 10,
        M: int | None = None,
        solver: str = "daqp",
        solver_options: dict | None = None,
    ):
        cons = constraints if constraints is not None else Constraints()
        super().__init__(
            system,
            cost,
            _distance_constraints(cons),
            N=N,
            M=M,
            solver=solver,
            solver_options=solver_options,
        )
        self.original_constraints = cons

    @property
    def constraints(self) -> Constraints:
        """The original constraints (with the CBFs), for barrier reporting."""
        return self.original_constraints

    @property
    def name(self) -> str:
        """Short label."""
        return f"MPC-DC N={self.N} M={self.M}"


def with_gamma(constraints: Constraints, gamma: float) -> Constraints:
    """Return ``constraints`` with every CBF's ``gamma`` replaced."""
    bars = tuple(replace(b, gamma=gamma) for b in constraints.barriers)
    return replace(constraints, barriers=bars)
