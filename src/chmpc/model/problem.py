"""The partially constrained MPC problem (paper, eq. 2) and its tail problems (eqs. 4-5).

An :class:`MPCProblem` fixes the system, cost, constraints, prediction horizon ``N`` and
constraint horizon ``M``, and resolves the horizon of every state group.  Its
:meth:`~MPCProblem.tail` gives the ``n``-step problem whose value is ``V_n`` in the
conventions note: input constraints at all ``n`` steps, and each state group on its first
``max(0, n - (N - M_g))`` successor states.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from chmpc._validation import as_int
from chmpc.errors import ConfigurationError
from chmpc.model.constraints import Constraints
from chmpc.model.cost import QuadraticCost
from chmpc.model.systems import LinearSystem

__all__ = ["MPCProblem", "ProblemBase", "resolve_horizons", "shift_horizons"]


def resolve_horizons(N, M, groups) -> tuple[int, int, tuple[int, ...]]:
    """Validate ``N >= 1`` and ``0 <= M <= N`` and resolve each state group's horizon.

    A group without its own ``horizon`` takes ``M``; every horizon must lie in ``0 .. N``.
    ``M = None`` means ``M = N``.  Returns ``(N, M, horizons)``.
    """
    N = as_int("N", N, 1)
    M = N if M is None else as_int("M", M)
    if not 0 <= M <= N:
        raise ConfigurationError(
            f"M: the constraint horizon must satisfy 0 <= M <= N = {N}, got {M}"
        )
    horizons = []
    for g in groups:
        h = M if g.horizon is None else g.horizon
        if not 0 <= h <= N:
            raise ConfigurationError(
                f"{g.name}.horizon: must satisfy 0 <= horizon <= N = {N}, got {h}"
            )
        horizons.append(h)
    return N, M, tuple(horizons)


def shift_horizons(constraints, horizons, shift: int):
    """The constraints of a tail problem ``shift`` steps shorter (conventions note).

    Each state group with resolved horizon ``M_g`` (``horizons``, in the order of
    ``constraints.state_groups``) keeps ``max(0, M_g - shift)`` constrained successor states.
    Works for every constraint container with the fields ``inputs``, ``input_polytopes``,
    ``state_polytopes`` and ``barriers`` (linear and nonlinear).
    """
    c = constraints
    k = len(c.state_polytopes)
    new_h = [max(0, h - shift) for h in horizons]
    polys = tuple(replace(g, horizon=h) for g, h in zip(c.state_polytopes, new_h[:k], strict=True))
    bars = tuple(replace(g, horizon=h) for g, h in zip(c.barriers, new_h[k:], strict=True))
    return type(c)(c.inputs, c.input_polytopes, polys, bars)


class ProblemBase:
    """What every constraint-horizon problem shares (linear and nonlinear).

    Needs the fields ``system``, ``cost``, ``constraints``, ``N``, ``M`` and the resolved
    group ``horizons``, and a constructor ``(system, cost, constraints, N, M)``.
    """

    @property
    def n_x(self) -> int:
        """State dimension."""
        return self.system.n_x

    @property
    def n_u(self) -> int:
        """Input dimension."""
        return self.system.n_u

    @property
    def N_tilde(self) -> int:
        """The paper's ``Ñ = N - M``: the number of unconstrained final steps."""
        return self.N - self.M

    def with_horizons(self, N: int | None = None, M: int | None = None) -> ProblemBase:
        """Return the same problem with another ``N`` and/or ``M`` (group horizons kept)."""
        N = self.N if N is None else N
        M = (self.M if N == self.N else min(self.M, N)) if M is None else M
        return type(self)(self.system, self.cost, self.constraints, N, M)

    def tail(self, n: int) -> ProblemBase:
        """Return the ``n``-step problem that defines ``V_n`` (conventions note).

        Parameters
        ----------
        n : int
            Number of steps, ``1 <= n <= N``.

        Returns
        -------
        same type as this problem
            Horizon ``n``; each state group with horizon ``M_g`` applies on its first
            ``max(0, n - (N - M_g))`` successor states.  ``tail(N)`` is this problem.
        """
        n = as_int("n", n, 1)
        if n > self.N:
            raise ConfigurationError(f"n: a tail problem needs 1 <= n <= N = {self.N}, got {n}")
        if n == self.N:
            return self
        shift = self.N - n
        cons = shift_horizons(self.constraints, self.horizons, shift)
        return type(self)(self.system, self.cost, cons, n, max(0, self.M - shift))


@dataclass(frozen=True, eq=False)
class MPCProblem(ProblemBase):
    """A constraint-horizon MPC problem.

    Parameters
    ----------
    system : LinearSystem
    cost : QuadraticCost
    constraints : Constraints, optional
    N : int
        Prediction horizon (>= 1).
    M : int, optional
        Constraint horizon, ``0 <= M <= N`` (the paper's ``N - Ñ``); defaults to ``N``.

    Attributes
    ----------
    horizons : tuple of int
        The resolved constraint horizon of each state group, in the order of
        :attr:`Constraints.state_groups` (polytopes first, then barriers).
    """

    system: LinearSystem
    cost: QuadraticCost
    constraints: Constraints = field(default_factory=Constraints)
    N: int = 10
    M: int | None = None
    horizons: tuple[int, ...] = field(init=False)

    def __post_init__(self) -> None:
        if not isinstance(self.system, LinearSystem):
            raise ConfigurationError(
                f"system: expected LinearSystem, got {type(self.system).__name__}"
            )
        if not isinstance(self.cost, QuadraticCost):
            raise ConfigurationError(
                f"cost: expected QuadraticCost, got {type(self.cost).__name__}"
            )
        constraints = Constraints() if self.constraints is None else self.constraints
        if not isinstance(constraints, Constraints):
            raise ConfigurationError(
                f"constraints: expected Constraints, got {type(constraints).__name__}"
            )
        n_x, n_u = self.system.n_x, self.system.n_u
        if self.cost.n_x != n_x:
            raise ConfigurationError(
                f"Q: is {self.cost.n_x}x{self.cost.n_x}, the system has {n_x} states"
            )
        if self.cost.n_u != n_u:
            raise ConfigurationError(
                f"R: is {self.cost.n_u}x{self.cost.n_u}, the system has {n_u} inputs"
            )
        constraints.check_dimensions(n_x, n_u)
        N, M, horizons = resolve_horizons(self.N, self.M, constraints.state_groups)
        object.__setattr__(self, "constraints", constraints)
        object.__setattr__(self, "N", N)
        object.__setattr__(self, "M", M)
        object.__setattr__(self, "horizons", tuple(horizons))
