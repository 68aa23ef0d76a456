"""Nonlinear discrete-time control barrier functions ``h(x)`` given in CasADi."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chmpc._validation import as_int, as_scalar, as_vector
from chmpc.errors import ConfigurationError
from chmpc.model.cbf_forms import HigherOrderCBF, RelaxedCBF
from chmpc.model.constraints import AffineCBF
from chmpc.model.soft import Soft, as_soft
from chmpc.nonlinear._casadi import _as_function, _casadi, _in_sizes

__all__ = ["NonlinearCBF", "Barrier"]


@dataclass(frozen=True, eq=False)
class NonlinearCBF:
    """A discrete-time control barrier function ``h(x)`` given in CasADi.

    The safe set is ``{x : h(x) >= 0}``; on the constraint horizon the MPC imposes
    ``h(x(i+1)) >= (1 - gamma) h(x(i))`` for ``i = 0 .. horizon-1`` (as for
    :class:`~chmpc.model.constraints.AffineCBF`).

    Parameters
    ----------
    h : casadi.Function, CasADi expression or callable
        A ``casadi.Function`` of ``x`` with a scalar output; an expression in the symbol ``x``
        (pass ``x=``); or a callable ``h(x)`` written with CasADi operations (pass ``n_x``).
    gamma : float
        Decay rate, ``0 < gamma <= 1`` (``gamma = 1`` is the distance constraint ``h >= 0``).
    horizon : int, optional
        This barrier's own constraint horizon; ``None`` uses the problem's ``M``.
    name : str
        Label used in messages and results.
    x : casadi.SX or casadi.MX, optional
        The state symbol of an expression ``h``.
    n_x : int, optional
        State dimension, for a callable ``h``.

    Examples
    --------
    >>> import casadi as ca
    >>> from chmpc.nonlinear import NonlinearCBF
    >>> x = ca.SX.sym("x", 4)
    >>> obstacle = NonlinearCBF((x[0] - 1) ** 2 + x[1] ** 2 - 0.25, 0.5, x=x, name="obs")
    >>> round(obstacle.value([1.0, 0.0, 0.0, 0.0]), 6)
    -0.25
    """

    h: Any
    gamma: float
    horizon: int | None = None
    name: str = "h"
    x: Any = field(default=None, repr=False)
    n_x: int | None = None
    depends_on: tuple[int, ...] = field(init=False, default=())
    soft: Soft | None = None

    def __post_init__(self) -> None:
        ca = _casadi()
        n_x = None if self.n_x is None else as_int(f"{self.name}.n_x", self.n_x, 1)
        fn = _as_function(f"{self.name}.h", self.h, [n_x], 1, in_names=("x",), symbols=(self.x,))
        (n_x,) = _in_sizes(fn)
        gamma = as_scalar(f"{self.name}.gamma", self.gamma)
        if not 0.0 < gamma <= 1.0:
            raise ConfigurationError(f"{self.name}.gamma: must satisfy 0 < gamma <= 1, got {gamma}")
        if self.horizon is not None:
            object.__setattr__(self, "horizon", as_int(f"{self.name}.horizon", self.horizon, 0))
        xs = ca.SX.sym("x", n_x) if fn.is_a("SXFunction") else ca.MX.sym("x", n_x)
        cols = ca.jacobian(fn(xs), xs).sparsity().get_col()
        object.__setattr__(self, "h", fn)
        object.__setattr__(self, "x", None)
        object.__setattr__(self, "n_x", n_x)
        object.__setattr__(self, "gamma", gamma)
        object.__setattr__(self, "soft", as_soft(self.soft, f"{self.name}.soft"))
        object.__setattr__(self, "depends_on", tuple(sorted(set(int(c) for c in cols))))

    @classmethod
    def circle(
        cls,
        center,
        radius: float,
        gamma: float,
        *,
        n_x: int,
        indices: tuple[int, int] = (0, 1),
        horizon: int | None = None,
        name: str = "obstacle",
    ) -> NonlinearCBF:
        """A circular obstacle ``h(x) = (x_i - c_1)^2 + (x_j - c_2)^2 - r^2``.

        Parameters
        ----------
        center : array_like (2,)
            Centre in the coordinates ``indices``.
        radius : float
            Radius (> 0).
        gamma : float
            Decay rate, ``0 < gamma <= 1``.
        n_x : int
            State dimension.
        indices : (int, int)
            Which state coordinates are the plane (default the first two).
        horizon : int, optional
        name : str

        Returns
        -------
        NonlinearCBF
        """
        ca = _casadi()
        c = as_vector(f"{name}.center", center, 2)
        r = as_scalar(f"{name}.radius", radius)
        if r <= 0:
            raise ConfigurationError(f"{name}.radius: must be positive, got {r}")
        n_x = as_int("n_x", n_x, 1)
        i, j = (as_int(f"{name}.indices", k, 0) for k in indices)
        if max(i, j) >= n_x or i == j:
            raise ConfigurationError(
                f"{name}.indices: need two different coordinates below n_x = {n_x}, got {indices}"
            )
        x = ca.SX.sym("x", n_x)
        expr = (x[i] - c[0]) ** 2 + (x[j] - c[1]) ** 2 - r**2
        return cls(expr, gamma, horizon=horizon, name=name, x=x)

    def expression(self, x):
        """``h`` applied to a CasADi symbol or expression ``x``."""
        return self.h(x)

    def value(self, X) -> np.ndarray | float:
        """Evaluate ``h`` at a state (float) or at the rows of a (T, n) array."""
        X = np.asarray(X, dtype=float)
        if X.ndim == 1:
            return float(self.h(X))
        if X.shape[0] == 0:
            return np.zeros(0)
        return np.asarray(self.h(X.T), dtype=float).reshape(X.shape[0])


Barrier = AffineCBF | NonlinearCBF


def _barrier_expression(b: Barrier, x):
    ca = _casadi()
    if isinstance(b, AffineCBF):
        return ca.dot(ca.DM(b.c), x) + b.d
    return b.h(x)


def check_nlp_barriers(bars) -> None:
    """Raise :class:`ConfigurationError` for a barrier form the NLP path does not build.

    A :class:`~chmpc.model.cbf_forms.HigherOrderCBF` needs ``psi_j`` affine in the state,
    which the QP path checks on ``(A, B)``; for a nonlinear ``f`` that does not hold in general.
    """
    for b in bars:
        if isinstance(b, HigherOrderCBF):
            raise ConfigurationError(
                f"{b.name}: a higher-order CBF is built on the QP path (ConstraintHorizonMPC),"
                " where psi_j is affine in the state; NonlinearMPC does not build its cascade"
            )


def _omega_penalty(bar: RelaxedCBF, omega, h_i, step: int):
    """The cost of a relaxed CBF's decay-rate variable at one step (``docs/cbf_forms.md``).

    ``"scaled"``: ``p ((1 - gamma) h(x(i)))^2 (omega - 1)^2`` at every step; ``"omega"``:
    ``p (omega - 1)^2`` per variable (once for ``omega="barrier"``).
    """
    if bar.penalty_form == "scaled":
        return bar.penalty * ((1.0 - bar.gamma) * h_i) ** 2 * (omega - 1.0) ** 2
    if bar.omega == "barrier" and step > 0:
        return 0.0
    return bar.penalty * (omega - 1.0) ** 2
