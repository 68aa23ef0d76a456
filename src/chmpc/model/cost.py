"""Stage and terminal cost ``l(x, u) = x'Qx + u'Ru`` (paper, eq. 2a)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chmpc._validation import as_float_array, check_psd, weight_matrix
from chmpc.errors import ConfigurationError

__all__ = ["QuadraticCost"]


@dataclass(frozen=True, eq=False)
class QuadraticCost:
    """Quadratic stage cost ``x'Qx + u'Ru`` with an optional terminal weight ``x'Px``.

    Parameters
    ----------
    Q : array_like, shape (n, n) or (n,)
        State weight, symmetric positive semidefinite (a vector is a diagonal).
    R : array_like, shape (m, m) or (m,)
        Input weight, symmetric positive definite (a vector is a diagonal).
    P : array_like, optional
        Terminal weight on ``x(N)``, symmetric positive semidefinite.  The paper uses
        none, which is the default.

    Notes
    -----
    There is no factor 1/2: ``l(x, u) = x'Qx + u'Ru`` exactly, and every value function,
    closed-loop cost and bound in chmpc is reported on that scale.
    """

    Q: np.ndarray
    R: np.ndarray
    P: np.ndarray | None = None

    def __post_init__(self) -> None:
        Q = as_float_array("Q", self.Q)
        R = as_float_array("R", self.R)
        nq = Q.shape[0] if Q.ndim >= 1 else 1
        nr = R.shape[0] if R.ndim >= 1 else 1
        for key, n in (("Q", nq), ("R", nr)):
            if n < 1:
                raise ConfigurationError(f"{key}: the weight is empty")
        Q = check_psd("Q", weight_matrix("Q", Q, nq), definite=False)
        R = check_psd("R", weight_matrix("R", R, nr), definite=True)
        P = None
        if self.P is not None:
            P = check_psd("P", weight_matrix("P", self.P, Q.shape[0]), definite=False)
        for arr in (Q, R, P):
            if arr is not None:
                arr.setflags(write=False)
        object.__setattr__(self, "Q", Q)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "P", P)

    @property
    def n_x(self) -> int:
        """State dimension."""
        return self.Q.shape[0]

    @property
    def n_u(self) -> int:
        """Input dimension."""
        return self.R.shape[0]

    def stage(self, x: np.ndarray, u: np.ndarray) -> float:
        """Return ``l(x, u) = x'Qx + u'Ru``."""
        return float(x @ self.Q @ x + u @ self.R @ u)

    def stage_many(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Return ``l(x_k, u_k)`` for the rows of ``X`` (T, n) and ``U`` (T, m)."""
        return np.einsum("ki,ij,kj->k", X, self.Q, X) + np.einsum("ki,ij,kj->k", U, self.R, U)

    def terminal(self, x: np.ndarray) -> float:
        """Return the terminal cost ``x'Px`` (zero without a terminal weight)."""
        return 0.0 if self.P is None else float(x @ self.P @ x)
