"""Input sets, state sets and discrete-time control barrier functions (paper, eqs. 2d-2e, Sec. IV).

Index convention (``shared/notes/conventions.md``): with constraint horizon ``M``,

* input constraints hold at every step ``i = 0 .. N-1`` (input boxes and polytopes, and the
  input-rate box of :mod:`chmpc.model.rates`);
* a state polytope ``H x <= h`` holds on the successor states ``x(1) .. x(M)``;
* an affine CBF ``h(x) = c.x + d`` imposes ``h(x(i+1)) >= (1 - gamma) h(x(i))`` for
  ``i = 0 .. M-1`` (so it also couples to the measured state ``x(0)``);
* an output polytope (:mod:`chmpc.model.outputs`) holds on ``y(1) .. y(M)``;
* a terminal polytope (:mod:`chmpc.model.terminal`) holds on ``x(N)`` only.

Each state group (state polytope, barrier or output polytope) may carry its own ``horizon``;
``None`` means "the problem's constraint horizon M".  This allows several constraint horizons
in one problem.  Each may be soft (:mod:`chmpc.model.soft`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from chmpc._validation import as_int, as_matrix, as_name, as_scalar, as_vector
from chmpc.errors import ConfigurationError
from chmpc.model._polytope import HalfSpaces
from chmpc.model.outputs import OutputPolytope
from chmpc.model.rates import InputRateBox
from chmpc.model.soft import Soft, as_soft
from chmpc.model.terminal import TerminalPolytope

__all__ = [
    "InputBox",
    "InputPolytope",
    "StatePolytope",
    "AffineCBF",
    "Constraints",
    "check_unique_names",
]


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class InputBox:
    """Elementwise input bounds ``lower <= u <= upper`` at every predicted step.

    Parameters
    ----------
    lower, upper : array_like, shape (m,)
        Bounds; ``-inf`` / ``inf`` entries leave a component unbounded.
    """

    lower: np.ndarray
    upper: np.ndarray

    def __post_init__(self) -> None:
        lo = as_vector("inputs.lower", self.lower, allow_inf=True)
        if lo.size == 0:
            raise ConfigurationError("inputs.lower: is empty (a box needs one bound per input)")
        hi = as_vector("inputs.upper", self.upper, len(lo), allow_inf=True)
        if (lo > hi).any():
            i = int(np.argmax(lo > hi))
            raise ConfigurationError(f"inputs: lower[{i}] = {lo[i]} exceeds upper[{i}] = {hi[i]}")
        object.__setattr__(self, "lower", _frozen(lo))
        object.__setattr__(self, "upper", _frozen(hi))

    @property
    def n_u(self) -> int:
        """Input dimension."""
        return self.lower.shape[0]


@dataclass(frozen=True, eq=False)
class InputPolytope:
    """A polytopic input set ``G u <= g`` at every predicted step."""

    G: np.ndarray
    g: np.ndarray
    name: str = "input_polytope"

    def __post_init__(self) -> None:
        G = as_matrix(f"{self.name}.G", self.G)
        g = as_vector(f"{self.name}.g", self.g, G.shape[0])
        object.__setattr__(self, "G", _frozen(G))
        object.__setattr__(self, "g", _frozen(g))


@dataclass(frozen=True, eq=False)
class StatePolytope(HalfSpaces):
    """A state set ``H x <= h`` imposed on ``x(1) .. x(horizon)``.

    Parameters
    ----------
    H : array_like, shape (p, n)
    h : array_like, shape (p,)
    horizon : int, optional
        This group's own constraint horizon; ``None`` uses the problem's ``M``.
    name : str
        Label used in messages and results.
    soft : Soft or dict, optional
        Make the group soft: one slack per row and step (see :mod:`chmpc.model.soft`).
    """

    H: np.ndarray
    h: np.ndarray
    horizon: int | None = None
    name: str = "state_polytope"
    soft: Soft | None = None

    def __post_init__(self) -> None:
        self._check()

    @property
    def n_x(self) -> int:
        """State dimension."""
        return self.H.shape[1]


@dataclass(frozen=True, eq=False)
class AffineCBF:
    """An affine discrete-time control barrier function ``h(x) = c.x + d``.

    The safe set is ``{x : h(x) >= 0}``; on the constraint horizon the MPC imposes
    ``h(x(i+1)) >= (1 - gamma) h(x(i))`` for ``i = 0 .. horizon-1``.

    Parameters
    ----------
    c : array_like, shape (n,)
    d : float
    gamma : float
        Decay rate, ``0 < gamma <= 1`` (``gamma = 1`` is the distance constraint ``h >= 0``).
    horizon : int, optional
        This barrier's own constraint horizon; ``None`` uses the problem's ``M``.
    name : str
        Label used in messages and results (e.g. ``"h1"``).
    soft : Soft or dict, optional
        Make the condition soft: one slack per step (see :mod:`chmpc.model.soft`).
    """

    c: np.ndarray
    d: float
    gamma: float
    horizon: int | None = None
    name: str = "h"
    soft: Soft | None = None

    def __post_init__(self) -> None:
        as_name("AffineCBF.name", self.name)
        c = as_vector(f"{self.name}.c", self.c)
        d = as_scalar(f"{self.name}.d", self.d)
        gamma = as_scalar(f"{self.name}.gamma", self.gamma)
        if not 0.0 < gamma <= 1.0:
            raise ConfigurationError(f"{self.name}.gamma: must satisfy 0 < gamma <= 1, got {gamma}")
        object.__setattr__(self, "c", _frozen(c))
        object.__setattr__(self, "d", d)
        object.__setattr__(self, "gamma", gamma)
        if self.horizon is not None:
            object.__setattr__(self, "horizon", as_int(f"{self.name}.horizon", self.horizon, 0))
        object.__setattr__(self, "soft", as_soft(self.soft, f"{self.name}.soft"))

    @property
    def n_x(self) -> int:
        """State dimension."""
        return self.c.shape[0]

    def value(self, X: np.ndarray) -> np.ndarray | float:
        """Evaluate ``h`` at a state (float) or at the rows of a (T, n) array."""
        X = np.asarray(X, dtype=float)
        out = X @ self.c + self.d
        return float(out) if X.ndim == 1 else out


@dataclass(frozen=True, eq=False)
class Constraints:
    """All constraints of an MPC problem, grouped so that each group can have its own horizon.

    Parameters
    ----------
    inputs : InputBox, optional
        Input bounds at every step.
    input_polytopes : sequence of InputPolytope
        Further polytopic input sets at every step.
    state_polytopes : sequence of StatePolytope
        State sets on the constraint horizon.
    barriers : sequence of AffineCBF
        Discrete-time CBF conditions on the constraint horizon.
    output_polytopes : sequence of OutputPolytope
        Output sets on the constraint horizon (``y(1) .. y(M_g)``; needs an output model).
    terminal_polytopes : sequence of TerminalPolytope
        Sets on the last predicted state ``x(N)``.
    input_rates : InputRateBox, optional
        Bounds on ``u(i) - u(i-1)`` at every step (``u(-1)``: the previously applied input).
    """

    inputs: InputBox | None = None
    input_polytopes: tuple[InputPolytope, ...] = field(default_factory=tuple)
    state_polytopes: tuple[StatePolytope, ...] = field(default_factory=tuple)
    barriers: tuple[AffineCBF, ...] = field(default_factory=tuple)
    output_polytopes: tuple[OutputPolytope, ...] = field(default_factory=tuple)
    terminal_polytopes: tuple[TerminalPolytope, ...] = field(default_factory=tuple)
    input_rates: InputRateBox | None = None

    def __post_init__(self) -> None:
        for attr, kind in (
            ("input_polytopes", InputPolytope),
            ("state_polytopes", StatePolytope),
            ("barriers", AffineCBF),
            ("output_polytopes", OutputPolytope),
            ("terminal_polytopes", TerminalPolytope),
        ):
            value = getattr(self, attr)
            if isinstance(value, kind):
                raise ConfigurationError(
                    f"{attr}: expected a sequence of {kind.__name__}, got one {kind.__name__}"
                    " (put it in a list)"
                )
            try:
                groups = tuple(value)
            except TypeError:
                raise ConfigurationError(
                    f"{attr}: expected a sequence of {kind.__name__}, got {type(value).__name__}"
                ) from None
            for g in groups:
                if not isinstance(g, kind):
                    raise ConfigurationError(
                        f"{attr}: expected {kind.__name__}, got {type(g).__name__}"
                    )
            object.__setattr__(self, attr, groups)
        if self.inputs is not None and not isinstance(self.inputs, InputBox):
            raise ConfigurationError(f"inputs: expected InputBox, got {type(self.inputs).__name__}")
        if self.input_rates is not None and not isinstance(self.input_rates, InputRateBox):
            raise ConfigurationError(
                f"input_rates: expected InputRateBox, got {type(self.input_rates).__name__}"
            )
        _number_default_names(self)
        check_unique_names(self)

    @property
    def state_groups(self) -> tuple:
        """The groups that a constraint horizon applies to: state polytopes, barriers, outputs.

        The resolved ``horizons`` of a problem follow this order.
        """
        return self.state_polytopes + self.barriers + self.output_polytopes

    def split(self, horizons) -> tuple[tuple, tuple, tuple]:
        """``horizons`` (in the order of :attr:`state_groups`) split into polytopes, barriers, outputs."""
        k, b = len(self.state_polytopes), len(self.barriers)
        h = tuple(horizons)
        return h[:k], h[k : k + b], h[k + b :]

    @property
    def soft_groups(self) -> tuple:
        """The state groups that are soft, in the order of :attr:`state_groups`."""
        return tuple(g for g in self.state_groups if getattr(g, "soft", None) is not None)

    def check_dimensions(self, n_x: int, n_u: int, n_y: int | None = None) -> None:
        """Raise :class:`ConfigurationError` if any group does not fit an (n_x, n_u) system.

        ``n_y``: the number of outputs (``None``: no output model, so no output polytope).
        """
        if self.inputs is not None and self.inputs.n_u != n_u:
            raise ConfigurationError(
                f"inputs: bounds have length {self.inputs.n_u}, the system has {n_u} inputs"
            )
        if self.input_rates is not None and self.input_rates.n_u != n_u:
            raise ConfigurationError(
                f"input_rates: bounds have length {self.input_rates.n_u}, the system has"
                f" {n_u} inputs"
            )
        for p in self.input_polytopes:
            if p.G.shape[1] != n_u:
                raise ConfigurationError(
                    f"{p.name}.G: has {p.G.shape[1]} columns, the system has {n_u} inputs"
                )
        for s in self.state_polytopes + self.terminal_polytopes:
            if s.n_x != n_x:
                raise ConfigurationError(
                    f"{s.name}.H: has {s.n_x} columns, the system has {n_x} states"
                )
        for b in self.barriers:
            if b.n_x != n_x:
                raise ConfigurationError(
                    f"{b.name}.c: has length {b.n_x}, the system has {n_x} states"
                )
        for o in self.output_polytopes:
            if n_y is None:
                raise ConfigurationError(
                    f"{o.name}: an output polytope needs an output model (outputs=OutputModel(C, D))"
                )
            if o.n_y != n_y:
                raise ConfigurationError(
                    f"{o.name}.H: has {o.n_y} columns, the output model has {n_y} outputs"
                )

    def barrier_values(self, X: np.ndarray) -> np.ndarray:
        """Values of every barrier at the rows of ``X``: an array of shape (T, n_barriers)."""
        X = np.atleast_2d(X)
        if not self.barriers:
            return np.zeros((X.shape[0], 0))
        C = np.stack([b.c for b in self.barriers], axis=1)
        d = np.array([b.d for b in self.barriers])
        return X @ C + d

    def state_violation(self, X: np.ndarray) -> np.ndarray:
        """Largest state-polytope violation at each row of ``X`` (<= 0 means inside all)."""
        X = np.atleast_2d(X)
        if not self.state_polytopes:
            return np.full(X.shape[0], -np.inf)
        return np.max([s.violation(X) for s in self.state_polytopes], axis=0)


def _number_default_names(constraints) -> None:
    """Number the groups of one kind that all kept their default name (``h``, ``h`` -> ``h1``, ``h2``)."""
    from dataclasses import fields, replace

    for attr in ("state_polytopes", "barriers", "output_polytopes", "terminal_polytopes"):
        groups = getattr(constraints, attr)
        if len(groups) < 2:
            continue
        default = next(f.default for f in fields(type(groups[0])) if f.name == "name")
        if sum(g.name == default for g in groups) < 2:
            continue
        k, out = 0, []
        for g in groups:
            if g.name == default:
                k += 1
                g = replace(g, name=f"{default}{k}")
            out.append(g)
        object.__setattr__(constraints, attr, tuple(out))


def check_unique_names(constraints) -> None:
    """Raise :class:`ConfigurationError` if two groups share a name (results key them by name).

    The state groups (state and output polytopes, barriers) and the terminal polytopes are
    reported by name (barrier values, CSV columns, slacks, violations), so their names are
    distinct; groups left with the default name of their kind are numbered where there are
    several (``h``, ``h`` become ``h1``, ``h2``) by the caller.
    """
    groups = tuple(constraints.state_groups) + tuple(getattr(constraints, "terminal_polytopes", ()))
    names = [g.name for g in groups]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        soft = [g for g in groups if g.name == dup[0] and getattr(g, "soft", None) is not None]
        what = "two soft groups have" if len(soft) > 1 else "two constraint groups have"
        raise ConfigurationError(
            f"{dup[0]}: {what} this name; results report every group by its name"
        )
