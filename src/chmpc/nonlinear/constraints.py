"""The constraint groups of a nonlinear problem: inputs, state polytopes, affine and nonlinear CBFs."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from chmpc.errors import ConfigurationError
from chmpc.model.constraints import (
    AffineCBF,
    Constraints,
    InputBox,
    InputPolytope,
    StatePolytope,
    check_unique_names,
)
from chmpc.model.outputs import OutputPolytope
from chmpc.model.rates import InputRateBox
from chmpc.model.terminal import TerminalPolytope
from chmpc.nonlinear.barriers import Barrier, NonlinearCBF

__all__ = ["NonlinearConstraints"]


@dataclass(frozen=True, eq=False)
class NonlinearConstraints:
    """The constraints of a nonlinear MPC problem, grouped so that each group has its own horizon.

    Parameters
    ----------
    inputs : InputBox, optional
        Input bounds at every step (variable bounds of the NLP).
    input_polytopes : sequence of InputPolytope
        ``G u <= g`` at every step.
    state_polytopes : sequence of StatePolytope
        ``H x <= h`` on ``x(1) .. x(M_g)``.
    barriers : sequence of AffineCBF or NonlinearCBF
        CBF conditions on the constraint horizon, in this order (results name them).
    output_polytopes : sequence of OutputPolytope
        ``H y <= h`` on ``y(1) .. y(M_g)`` (needs an output model).
    terminal_polytopes : sequence of TerminalPolytope
        ``H x(N) <= h`` on the last predicted state.
    input_rates : InputRateBox, optional
        Bounds on ``u(i) - u(i-1)`` at every step.
    """

    inputs: InputBox | None = None
    input_polytopes: tuple[InputPolytope, ...] = field(default_factory=tuple)
    state_polytopes: tuple[StatePolytope, ...] = field(default_factory=tuple)
    barriers: tuple[Barrier, ...] = field(default_factory=tuple)
    output_polytopes: tuple[OutputPolytope, ...] = field(default_factory=tuple)
    terminal_polytopes: tuple[TerminalPolytope, ...] = field(default_factory=tuple)
    input_rates: InputRateBox | None = None

    def __post_init__(self) -> None:
        for attr, kinds in (
            ("input_polytopes", (InputPolytope,)),
            ("state_polytopes", (StatePolytope,)),
            ("barriers", (AffineCBF, NonlinearCBF)),
            ("output_polytopes", (OutputPolytope,)),
            ("terminal_polytopes", (TerminalPolytope,)),
        ):
            groups = tuple(getattr(self, attr))
            for g in groups:
                if not isinstance(g, kinds):
                    want = " or ".join(k.__name__ for k in kinds)
                    raise ConfigurationError(f"{attr}: expected {want}, got {type(g).__name__}")
            object.__setattr__(self, attr, groups)
        if self.inputs is not None and not isinstance(self.inputs, InputBox):
            raise ConfigurationError(f"inputs: expected InputBox, got {type(self.inputs).__name__}")
        if self.input_rates is not None and not isinstance(self.input_rates, InputRateBox):
            raise ConfigurationError(
                f"input_rates: expected InputRateBox, got {type(self.input_rates).__name__}"
            )
        names = [b.name for b in self.barriers]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ConfigurationError(f"barriers: duplicate name {dup[0]!r}")
        check_unique_names(self)

    @classmethod
    def from_constraints(cls, constraints: Constraints | None) -> NonlinearConstraints:
        """The same groups as a core :class:`~chmpc.model.constraints.Constraints`."""
        if constraints is None:
            return cls()
        if isinstance(constraints, NonlinearConstraints):
            return constraints
        if not isinstance(constraints, Constraints):
            raise ConfigurationError(
                f"constraints: expected Constraints or NonlinearConstraints, got {type(constraints).__name__}"
            )
        c = constraints
        return cls(
            c.inputs,
            c.input_polytopes,
            c.state_polytopes,
            c.barriers,
            c.output_polytopes,
            c.terminal_polytopes,
            c.input_rates,
        )

    @property
    def state_groups(self) -> tuple:
        """State polytopes, barriers, output polytopes: the groups a constraint horizon applies to."""
        return self.state_polytopes + self.barriers + self.output_polytopes

    split = Constraints.split
    soft_groups = Constraints.soft_groups

    def check_dimensions(self, n_x: int, n_u: int, n_y: int | None = None) -> None:
        """Raise :class:`ConfigurationError` if any group does not fit an (n_x, n_u) system."""
        Constraints(
            self.inputs,
            self.input_polytopes,
            self.state_polytopes,
            (),
            self.output_polytopes,
            self.terminal_polytopes,
            self.input_rates,
        ).check_dimensions(n_x, n_u, n_y)
        for b in self.barriers:
            if b.n_x != n_x:
                what = "c: has length" if isinstance(b, AffineCBF) else "h: takes a state of size"
                raise ConfigurationError(f"{b.name}.{what} {b.n_x}, the system has {n_x} states")

    def barrier_values(self, X) -> np.ndarray:
        """Values of every barrier at the rows of ``X``: an array of shape (T, n_barriers)."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if not self.barriers:
            return np.zeros((X.shape[0], 0))
        cols = [np.asarray(b.value(X), dtype=float).reshape(X.shape[0]) for b in self.barriers]
        return np.stack(cols, axis=1)

    def state_violation(self, X) -> np.ndarray:
        """Largest state-polytope violation at each row of ``X`` (<= 0 means inside all)."""
        X = np.atleast_2d(X)
        if not self.state_polytopes:
            return np.full(X.shape[0], -np.inf)
        return np.max([s.violation(X) for s in self.state_polytopes], axis=0)
