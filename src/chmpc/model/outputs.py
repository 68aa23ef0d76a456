"""Outputs ``y = C x + D u`` and output polytopes (a state/output group with its own horizon).

Index convention (``docs/outputs.md``): the predicted output at step ``i`` is
``y(i) = C x(i) + D u(i)``, defined for ``i = 0 .. N-1`` (there is no input at step ``N``).

* output weights (``QuadraticCost.Qy``) penalise ``y(i)`` at the stages ``i = 0 .. N-1``;
* an output polytope ``H y <= h`` holds on ``y(1) .. y(M_g)``, the outputs of the successor
  states ``x(1) .. x(M_g)`` (like a state polytope).  With a feedthrough ``D != 0`` the
  output ``y(i)`` also involves the planned input ``u(i)``, so ``M_g <= N - 1`` is required,
  and the output the closed loop applies at time ``k``, ``y(0|k)``, is *not* constrained.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chmpc._validation import as_matrix
from chmpc.errors import ConfigurationError
from chmpc.model._polytope import HalfSpaces, frozen
from chmpc.model.soft import Soft

__all__ = ["OutputModel", "OutputPolytope"]


def _name_tuple(value: Any, size: int, key: str) -> tuple[str, ...]:
    if value is None or value == ():
        return ()
    names = tuple(value)
    if len(names) != size or not all(isinstance(v, str) and v.strip() for v in names):
        raise ConfigurationError(f"{key}: expected {size} non-empty strings, got {value!r}")
    return names


@dataclass(frozen=True, eq=False)
class OutputModel:
    """The outputs ``y = C x + D u`` of a system.

    Parameters
    ----------
    C : array_like, shape (p, n)
    D : array_like, shape (p, m), optional
        Feedthrough; ``None`` means ``D = 0`` (the size ``m`` is taken from the system).
    names : sequence of str, optional
        Output names for results and figures (default ``y1 .. yp``).
    units : sequence of str, optional
        Units for axis labels.
    """

    C: np.ndarray
    D: np.ndarray | None = None
    names: tuple[str, ...] = ()
    units: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        C = as_matrix("outputs.C", self.C)
        if C.shape[0] < 1:
            raise ConfigurationError("outputs.C: the output model needs at least one output")
        D = None
        if self.D is not None:
            D = frozen(as_matrix("outputs.D", self.D, (C.shape[0], None)))
        object.__setattr__(self, "C", frozen(C))
        object.__setattr__(self, "D", D)
        names = _name_tuple(self.names, C.shape[0], "outputs.names")
        object.__setattr__(self, "names", names or tuple(f"y{i + 1}" for i in range(C.shape[0])))
        object.__setattr__(self, "units", _name_tuple(self.units, C.shape[0], "outputs.units"))

    @property
    def n_y(self) -> int:
        """Number of outputs ``p``."""
        return self.C.shape[0]

    def check_dimensions(self, n_x: int, n_u: int) -> None:
        """Raise :class:`ConfigurationError` if ``C``, ``D`` do not fit an (n_x, n_u) system."""
        if self.C.shape[1] != n_x:
            raise ConfigurationError(
                f"outputs.C: has {self.C.shape[1]} columns, the system has {n_x} states"
            )
        if self.D is not None and self.D.shape[1] != n_u:
            raise ConfigurationError(
                f"outputs.D: has {self.D.shape[1]} columns, the system has {n_u} inputs"
            )

    def D_matrix(self, n_u: int) -> np.ndarray:
        """``D`` as a (p, n_u) array (zeros without a feedthrough)."""
        return np.zeros((self.n_y, n_u)) if self.D is None else self.D

    @property
    def has_feedthrough(self) -> bool:
        """Whether ``D`` has a nonzero entry."""
        return self.D is not None and bool(np.any(self.D))

    def output(self, x, u=None) -> np.ndarray:
        """``C x + D u`` (``u`` may be omitted when there is no feedthrough)."""
        y = self.C @ np.asarray(x, dtype=float)
        if self.has_feedthrough:
            if u is None:
                raise ConfigurationError("u: the output model has a feedthrough D, pass u")
            y = y + self.D @ np.asarray(u, dtype=float)
        return y

    def outputs(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """``y(k) = C x(k) + D u(k)`` for the rows of ``X`` (T, n) and ``U`` (T, m)."""
        Y = np.atleast_2d(X) @ self.C.T
        if self.has_feedthrough:
            Y = Y + np.atleast_2d(U) @ self.D.T
        return Y


@dataclass(frozen=True, eq=False)
class OutputPolytope(HalfSpaces):
    """An output set ``H y <= h`` on the outputs ``y(1) .. y(horizon)`` of the successor states.

    Parameters
    ----------
    H : array_like, shape (q, p)
    h : array_like, shape (q,)
    horizon : int, optional
        This group's own constraint horizon; ``None`` uses the problem's ``M``.
    name : str
        Label used in messages and results.
    soft : Soft or dict, optional
        Make the group soft (one slack per row and step, see :mod:`chmpc.model.soft`).
    """

    H: np.ndarray
    h: np.ndarray
    horizon: int | None = None
    name: str = "output_polytope"
    soft: Soft | None = field(default=None)

    def __post_init__(self) -> None:
        self._check()

    @property
    def n_y(self) -> int:
        """Output dimension."""
        return self.H.shape[1]
