"""A general CasADi stage (and terminal) cost; :class:`~chmpc.model.cost.QuadraticCost` works unchanged."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from chmpc._validation import as_int
from chmpc.model.cost import QuadraticCost
from chmpc.nonlinear._casadi import _as_function, _casadi, _in_sizes

__all__ = ["NonlinearCost"]


@dataclass(frozen=True, eq=False)
class NonlinearCost:
    """A general stage cost ``l(x, u)`` with an optional terminal cost ``l_f(x(N))``.

    Parameters
    ----------
    stage_function : casadi.Function or callable
        ``(x, u) -> scalar``; a callable is written with CasADi operations and needs ``n_x``
        and ``n_u``.  The theory assumes ``l >= 0`` with ``l(0, 0) = 0``.
    terminal_function : casadi.Function or callable, optional
        ``x -> scalar`` on ``x(N)``; none by default, as in the paper.
    n_x, n_u : int, optional
        Dimensions (read off a ``casadi.Function``).
    """

    stage_function: Any
    terminal_function: Any = None
    n_x: int | None = None
    n_u: int | None = None

    def __post_init__(self) -> None:
        n_x = None if self.n_x is None else as_int("n_x", self.n_x, 1)
        n_u = None if self.n_u is None else as_int("n_u", self.n_u, 1)
        fn = _as_function("stage", self.stage_function, [n_x, n_u], 1, in_names=("x", "u"))
        n_x, n_u = _in_sizes(fn)
        term = None
        if self.terminal_function is not None:
            term = _as_function("terminal", self.terminal_function, [n_x], 1, in_names=("x",))
        object.__setattr__(self, "stage_function", fn)
        object.__setattr__(self, "terminal_function", term)
        object.__setattr__(self, "n_x", n_x)
        object.__setattr__(self, "n_u", n_u)

    def stage(self, x, u) -> float:
        """Return ``l(x, u)``."""
        return float(self.stage_function(x, u))

    def terminal(self, x) -> float:
        """Return the terminal cost (zero without one)."""
        return 0.0 if self.terminal_function is None else float(self.terminal_function(x))


def _stage_expression(cost, x, u):
    """Symbolic stage cost of a QuadraticCost or NonlinearCost."""
    ca = _casadi()
    if isinstance(cost, QuadraticCost):
        return ca.dot(x, ca.mtimes(ca.DM(cost.Q), x)) + ca.dot(u, ca.mtimes(ca.DM(cost.R), u))
    return cost.stage_function(x, u)


def _terminal_expression(cost, x):
    """Symbolic terminal cost, or None without one."""
    ca = _casadi()
    if isinstance(cost, QuadraticCost):
        return None if cost.P is None else ca.dot(x, ca.mtimes(ca.DM(cost.P), x))
    return None if cost.terminal_function is None else cost.terminal_function(x)


def _stage_function(problem, u_prev, target):
    """``(x, u, u_prev) -> l``: about the set-point's target, with output and rate weights.

    Without those the plain ``x'Qx + u'Ru`` (or a NonlinearCost's own function);
    ``u_prev`` and ``target`` are the NLP's parameter symbols (``None`` where there are none).
    """
    cost = problem.cost
    plain = target is None and getattr(cost, "Qy", None) is None
    plain = plain and getattr(cost, "Rdu", None) is None
    if not isinstance(cost, QuadraticCost) or plain:
        return lambda x, u, up: _stage_expression(cost, x, u)
    ca = _casadi()
    Qe, Re, Ne = (ca.DM(a) for a in problem.weights)
    S = None if cost.Rdu is None else ca.DM(cost.Rdu)
    n = problem.n_x
    cross = bool(np.any(problem.weights[2]))

    def stage(x, u, up):
        e = x if target is None else x - target[:n]
        w = u if target is None else u - target[n:]
        out = ca.dot(e, ca.mtimes(Qe, e)) + ca.dot(w, ca.mtimes(Re, w))
        if cross:
            out = out + 2 * ca.dot(e, ca.mtimes(Ne, w))
        if S is not None:
            du = u - up
            out = out + ca.dot(du, ca.mtimes(S, du))
        return out

    return stage


def _terminal_function(problem, target):
    """``x -> l_f(x(N))`` (or ``None``): ``(x - x_s)'P(x - x_s)`` about the target."""
    cost = problem.cost
    if not isinstance(cost, QuadraticCost) or target is None:
        return lambda x: _terminal_expression(cost, x)
    if cost.P is None:
        return lambda x: None
    ca = _casadi()
    P = ca.DM(cost.P)
    n = problem.n_x
    return lambda x: ca.dot(x - target[:n], ca.mtimes(P, x - target[:n]))
