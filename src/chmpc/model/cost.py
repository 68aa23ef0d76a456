"""Stage and terminal cost ``l(x, u) = x'Qx + u'Ru`` (paper, eq. 2a), and its extensions.

:class:`QuadraticCost` is what a user states: ``Q``, ``R``, an optional terminal weight ``P``
(a matrix, or ``"dare"``), output weights ``Qy`` and a rate weight ``Rdu``.
:class:`StageCost` is the cost a problem actually minimises at each stage, in deviation from
its target ``(x_s, u_s)`` and with the output weights folded in
(``MPCProblem.stage_cost``); the certificates evaluate ``l`` with it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from chmpc._validation import as_float_array, check_psd, weight_matrix
from chmpc.errors import ConfigurationError

__all__ = ["QuadraticCost", "StageCost"]


def _size(arr: np.ndarray) -> int:
    return arr.shape[0] if arr.ndim >= 1 else 1


class _Dims:
    """``n_x`` and ``n_u`` of a cost with the weights ``Q`` and ``R``."""

    @property
    def n_x(self) -> int:
        """State dimension."""
        return self.Q.shape[0]

    @property
    def n_u(self) -> int:
        """Input dimension."""
        return self.R.shape[0]


@dataclass(frozen=True, eq=False)
class QuadraticCost(_Dims):
    """Quadratic stage cost ``x'Qx + u'Ru`` with optional terminal, output and rate weights.

    Parameters
    ----------
    Q : array_like, shape (n, n) or (n,)
        State weight, symmetric positive semidefinite (a vector is a diagonal).
    R : array_like, shape (m, m) or (m,)
        Input weight, symmetric positive definite (a vector is a diagonal).  With output
        weights or a rate weight it may be positive semidefinite, if the QP's Hessian is
        positive definite (checked when the controller is built).
    P : array_like or "dare", optional
        Terminal weight on ``x(N)``, symmetric positive semidefinite, or ``"dare"``: the
        unconstrained LQR cost-to-go of the stage cost (:func:`chmpc.model.terminal.dare_weight`),
        computed when the problem is built.  The paper uses none, which is the default.
    Qy : array_like, shape (p, p) or (p,), optional
        Output weight on ``y(i) = C x(i) + D u(i)``, ``i = 0 .. N-1`` (needs an output model).
    Rdu : array_like, shape (m, m) or (m,), optional
        Rate weight on ``du(i) = u(i) - u(i-1)``, ``i = 0 .. N-1`` (``u(-1)`` is the previously
        applied input).

    Attributes
    ----------
    terminal_rule : str or None
        ``"dare"`` when ``P`` was asked for as ``"dare"`` (``P`` is then ``None`` until a problem
        resolves it).

    Notes
    -----
    There is no factor 1/2: ``l(x, u) = x'Qx + u'Ru`` exactly, and every value function,
    closed-loop cost and bound in chmpc is reported on that scale.
    """

    Q: np.ndarray
    R: np.ndarray
    P: np.ndarray | str | None = None
    Qy: np.ndarray | None = None
    Rdu: np.ndarray | None = None
    terminal_rule: str | None = field(default=None)

    def __post_init__(self) -> None:
        Q = as_float_array("Q", self.Q)
        R = as_float_array("R", self.R)
        nq, nr = _size(Q), _size(R)
        for key, n in (("Q", nq), ("R", nr)):
            if n < 1:
                raise ConfigurationError(f"{key}: the weight is empty")
        Q = check_psd("Q", weight_matrix("Q", Q, nq), definite=False)
        Qy = Rdu = None
        if self.Qy is not None:
            qy = as_float_array("Qy", self.Qy)
            if _size(qy) < 1:
                raise ConfigurationError("Qy: the weight is empty")
            Qy = check_psd("Qy", weight_matrix("Qy", qy, _size(qy)), definite=False)
        if self.Rdu is not None:
            Rdu = check_psd("Rdu", weight_matrix("Rdu", self.Rdu, nr), definite=False)
        # with output or rate weights the Hessian can be definite with a semidefinite R
        R = check_psd("R", weight_matrix("R", R, nr), definite=Qy is None and Rdu is None)
        P, rule = self.P, self.terminal_rule
        if isinstance(P, str):
            if P != "dare":
                raise ConfigurationError(f"P: expected a matrix or 'dare', got {P!r}")
            P, rule = None, "dare"
        elif P is not None:
            P = check_psd("P", weight_matrix("P", P, Q.shape[0]), definite=False)
        if rule not in (None, "dare"):
            raise ConfigurationError(f"terminal_rule: expected None or 'dare', got {rule!r}")
        for arr in (Q, R, P, Qy, Rdu):
            if arr is not None:
                arr.setflags(write=False)
        object.__setattr__(self, "Q", Q)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "P", P)
        object.__setattr__(self, "Qy", Qy)
        object.__setattr__(self, "Rdu", Rdu)
        object.__setattr__(self, "terminal_rule", rule)

    @property
    def unresolved(self) -> bool:
        """Whether ``P = "dare"`` still waits for a problem to compute it."""
        return self.terminal_rule == "dare" and self.P is None

    def _resolved(self) -> None:
        if self.unresolved:
            raise ConfigurationError(
                "P: 'dare' is computed when the problem is built (MPCProblem, or a controller);"
                " this cost has no terminal weight yet"
            )

    def stage(self, x: np.ndarray, u: np.ndarray) -> float:
        """Return ``x'Qx + u'Ru`` (the output and rate weights need a problem: ``StageCost``)."""
        return float(x @ self.Q @ x + u @ self.R @ u)

    def stage_many(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Return ``x_k'Qx_k + u_k'Ru_k`` for the rows of ``X`` (T, n) and ``U`` (T, m)."""
        return np.einsum("ki,ij,kj->k", X, self.Q, X) + np.einsum("ki,ij,kj->k", U, self.R, U)

    def terminal(self, x: np.ndarray) -> float:
        """Return the terminal cost ``x'Px`` (zero without a terminal weight)."""
        self._resolved()
        return 0.0 if self.P is None else float(x @ self.P @ x)

    @property
    def has_extensions(self) -> bool:
        """Whether output or rate weights are given (the stage cost is then ``StageCost``'s)."""
        return self.Qy is not None or self.Rdu is not None

    def without_terminal(self) -> QuadraticCost:
        """The same cost without a terminal weight (``P = None``, no ``"dare"``)."""
        return QuadraticCost(self.Q, self.R, None, self.Qy, self.Rdu)


@dataclass(frozen=True, eq=False)
class StageCost(_Dims):
    """The stage cost a linear problem minimises, in deviation from its target.

    ``l(x, u) = e'Q e + 2 e'N w + w'R w (+ du'S du)`` with ``e = x - x_s``, ``w = u - u_s`` and
    ``du = u - u_prev``; terminal cost ``(x - x_s)'P(x - x_s)``.  Output weights are folded in
    (``Q + C'QyC``, ``R + D'QyD``, ``N = C'QyD``).  Without a target ``x_s = 0``, ``u_s = 0``;
    without outputs and rates this is exactly :class:`QuadraticCost`'s ``x'Qx + u'Ru``.

    Attributes
    ----------
    Q, R, N : ndarray
    S : ndarray or None
        Rate weight (``None`` without one).
    P : ndarray or None
    x_s, u_s : ndarray
    """

    Q: np.ndarray
    R: np.ndarray
    N: np.ndarray
    S: np.ndarray | None
    P: np.ndarray | None
    x_s: np.ndarray
    u_s: np.ndarray

    @property
    def W(self) -> np.ndarray:
        """``[[Q, N], [N', R]]``: the stage weight of ``[x - x_s; u - u_s]``."""
        return np.block([[self.Q, self.N], [self.N.T, self.R]])

    def stage(self, x: np.ndarray, u: np.ndarray, u_prev: np.ndarray | None = None) -> float:
        """``l(x, u)`` (with the rate term when there is a rate weight: pass ``u_prev``)."""
        e, w = np.asarray(x, float) - self.x_s, np.asarray(u, float) - self.u_s
        out = float(e @ self.Q @ e + 2.0 * e @ self.N @ w + w @ self.R @ w)
        if self.S is not None:
            if u_prev is None:
                raise ConfigurationError("u_prev: the stage cost has a rate weight, pass u_prev")
            du = np.asarray(u, float) - np.asarray(u_prev, float)
            out += float(du @ self.S @ du)
        return out

    def stage_many(self, X: np.ndarray, U: np.ndarray, U_prev: np.ndarray | None = None):
        """``l(x_k, u_k)`` for the rows of ``X`` and ``U`` (and ``U_prev`` with a rate weight)."""
        E, Wd = np.atleast_2d(X) - self.x_s, np.atleast_2d(U) - self.u_s
        out = (
            np.einsum("ki,ij,kj->k", E, self.Q, E)
            + 2.0 * np.einsum("ki,ij,kj->k", E, self.N, Wd)
            + np.einsum("ki,ij,kj->k", Wd, self.R, Wd)
        )
        if self.S is not None:
            if U_prev is None:
                raise ConfigurationError("U_prev: the stage cost has a rate weight, pass U_prev")
            dU = np.atleast_2d(U) - np.atleast_2d(U_prev)
            out = out + np.einsum("ki,ij,kj->k", dU, self.S, dU)
        return out

    def terminal(self, x: np.ndarray) -> float:
        """``(x - x_s)'P(x - x_s)`` (zero without a terminal weight)."""
        if self.P is None:
            return 0.0
        e = np.asarray(x, float) - self.x_s
        return float(e @ self.P @ e)
