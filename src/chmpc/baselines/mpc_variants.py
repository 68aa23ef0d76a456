"""Full-horizon MPC-CBF, MPC-DC, constraints with another gamma, and the CBF forms of issue 23."""

from __future__ import annotations

from dataclasses import replace

from chmpc.errors import ConfigurationError
from chmpc.linear.controller import ConstraintHorizonMPC
from chmpc.model.cbf_forms import HigherOrderCBF, RelaxedCBF
from chmpc.model.constraints import AffineCBF, Constraints, StatePolytope
from chmpc.model.cost import QuadraticCost
from chmpc.model.systems import LinearSystem

__all__ = [
    "CBF_FORMS",
    "full_horizon_mpc_cbf",
    "DistanceConstraintMPC",
    "with_cbf_form",
    "with_gamma",
]

#: The forms :func:`with_cbf_form` puts plain affine CBFs in (``docs/cbf_forms.md``).
CBF_FORMS = ("relaxed", "higher_order")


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


def _rated(b: AffineCBF, gamma: float) -> AffineCBF:
    if isinstance(b, HigherOrderCBF):  # every level of the cascade
        return replace(b, gammas=(gamma,) * b.order)
    if isinstance(b, RelaxedCBF) and gamma >= 1.0:  # h(x(i+1)) >= 0: nothing left to relax
        return AffineCBF(b.c, b.d, 1.0, horizon=b.horizon, name=b.name)
    return replace(b, gamma=gamma)


def with_gamma(constraints: Constraints, gamma: float) -> Constraints:
    """Return ``constraints`` with every CBF's ``gamma`` replaced.

    A higher-order CBF gets ``gamma`` at every level; a relaxed CBF at ``gamma = 1`` becomes
    the plain condition ``h(x(i+1)) >= 0`` (its omega would multiply zero).
    """
    bars = tuple(_rated(b, gamma) for b in constraints.barriers)
    return replace(constraints, barriers=bars)


def with_cbf_form(constraints: Constraints, form: str, penalty: float = 1.0) -> Constraints:
    """Every plain :class:`AffineCBF` of ``constraints`` in another form (same horizon, name).

    ``"relaxed"``: a :class:`RelaxedCBF` with ``penalty`` (barriers with ``gamma = 1`` stay as
    they are); ``"higher_order"``: a :class:`HigherOrderCBF` of order 2 with
    ``gammas = (gamma, gamma)`` (the problem refuses it where ``c B != 0``).  Soft barriers and
    barriers already in a form stay as they are.
    """
    if form not in CBF_FORMS:
        raise ConfigurationError(f"form: expected 'relaxed' or 'higher_order', got {form!r}")
    out = []
    for b in constraints.barriers:
        if type(b) is not AffineCBF or b.soft is not None:
            out.append(b)
        elif form == "relaxed":
            out.append(
                b
                if b.gamma >= 1.0
                else RelaxedCBF(b.c, b.d, b.gamma, b.horizon, b.name, penalty=penalty)
            )
        else:
            out.append(
                HigherOrderCBF(b.c, b.d, horizon=b.horizon, name=b.name, gammas=(b.gamma,) * 2)
            )
    return replace(constraints, barriers=tuple(out))
