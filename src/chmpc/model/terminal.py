"""Terminal ingredients: the terminal weight ``P = "dare"`` and a terminal polytope on ``x(N)``.

* ``QuadraticCost(P="dare")`` is resolved when the problem is built: ``P`` is the stabilising
  solution of the discrete algebraic Riccati equation of the problem's stage cost (the
  unconstrained infinite-horizon LQR cost-to-go, :func:`dare_weight`);
* :class:`TerminalPolytope` ``H x(N) <= h`` acts on the last predicted state only, in every
  tail problem (it is neither an input-type constraint nor a group with a constraint horizon).

How each changes the hypotheses of Theorem 1 is in ``docs/theory.md``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from chmpc.errors import ConfigurationError
from chmpc.model._polytope import HalfSpaces

__all__ = ["TerminalPolytope", "dare_weight"]


@dataclass(frozen=True, eq=False)
class TerminalPolytope(HalfSpaces):
    """A terminal set ``H x(N) <= h`` on the last predicted state (absolute coordinates).

    Parameters
    ----------
    H : array_like, shape (q, n)
    h : array_like, shape (q,)
    name : str
        Label used in messages and results.
    """

    H: np.ndarray
    h: np.ndarray
    name: str = "terminal"

    def __post_init__(self) -> None:
        self._check()

    @property
    def n_x(self) -> int:
        """State dimension."""
        return self.H.shape[1]


def dare_weight(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, S=None) -> np.ndarray:
    """The unconstrained LQR cost-to-go ``P`` of ``sum x'Qx + 2 x'S u + u'Ru`` (no factor 1/2).

    ``P`` solves ``P = Q + A'PA - (A'PB + S)(R + B'PB)^{-1}(B'PA + S')``
    (``scipy.linalg.solve_discrete_are``); ``x'Px`` is the optimal infinite-horizon cost from
    ``x`` without constraints.

    Raises
    ------
    ConfigurationError
        Naming ``P`` when the equation has no stabilising solution (``(A, B)`` not stabilisable,
        or ``R`` singular, or an unobservable mode on the unit circle).
    """
    n, m = B.shape
    S = np.zeros((n, m)) if S is None else S
    try:
        if np.linalg.eigvalsh(0.5 * (R + R.T)).min() <= 1e-12 * max(1.0, float(np.abs(R).max())):
            raise np.linalg.LinAlgError("R is singular")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            P = sla.solve_discrete_are(A, B, Q, R, s=S)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ConfigurationError(
            f"P: 'dare' has no stabilising solution for this system and stage cost ({exc}); the"
            " DARE needs (A, B) stabilisable, the input weight R + D'QyD positive definite and no"
            " unobservable mode of (A, Q) on the unit circle; give P as a matrix instead"
        ) from None
    if not np.isfinite(P).all():
        raise ConfigurationError("P: 'dare' gave a non-finite solution; give P as a matrix")
    P = 0.5 * (P + P.T)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A + S.T)
    if np.abs(np.linalg.eigvals(A - B @ K)).max() >= 1.0:
        raise ConfigurationError(
            "P: 'dare' has no stabilising solution (the LQR gain does not stabilise (A, B));"
            " give P as a matrix instead"
        )
    return P
