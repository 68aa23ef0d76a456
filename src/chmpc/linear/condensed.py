"""The condensed (state-eliminated) QP of a linear constraint-horizon MPC, built once.

Decision variable ``U = [u(0); ..; u(N-1)]``, ``min 0.5 U'HU + (F x0)'U`` subject to
``lb <= U <= ub`` and ``G U <= w + E x0``; the true cost is ``0.5 U'HU + (F x0)'U + x0'Y x0``.
Dense: for active-set solvers.  Everything that does not depend on ``x0`` is precomputed, so
that a solve forms one matrix-vector product.

The Hessian is built by the backward recursion of the cost-to-go weights
(``S_{N-1} = P``, ``S_j = Q + A'S_{j+1}A``, then ``H_jk = 2 B'S_j A^{j-k} B`` for ``j >= k``),
in ``O(N^2 m^2 n)`` operations and without the ``(N+1)n``-square block-diagonal weight, so
that long horizons cost what their Hessian costs.  The prediction matrices ``Phi`` and
``Gamma`` are built only when something asks for them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chmpc.errors import ConfigurationError
from chmpc.model.problem import MPCProblem

__all__ = ["prediction_matrices", "CondensedQP", "condensed_bytes"]

# predict() uses the stored prediction matrices up to this many entries, a recursion beyond
_PREDICTION_MATRIX_ENTRIES = 4_000_000


def prediction_matrices(A: np.ndarray, B: np.ndarray, N: int) -> tuple[np.ndarray, np.ndarray]:
    """Return ``Phi`` ((N+1)n x n) and ``Gamma`` ((N+1)n x Nm) with ``X = Phi x0 + Gamma U``.

    ``X`` stacks ``x(0) .. x(N)``; block row ``i`` of ``Gamma`` is
    ``[A^{i-1} B, .., A B, B, 0, .., 0]``.
    """
    n, m = B.shape
    Phi = np.zeros(((N + 1) * n, n))
    Gamma = np.zeros(((N + 1) * n, N * m))
    Phi[:n] = np.eye(n)
    for i in range(1, N + 1):
        Phi[i * n : (i + 1) * n] = A @ Phi[(i - 1) * n : i * n]
        Gamma[i * n : (i + 1) * n, : (i - 1) * m] = A @ Gamma[(i - 1) * n : i * n, : (i - 1) * m]
        Gamma[i * n : (i + 1) * n, (i - 1) * m : i * m] = B
    return Phi, Gamma


def condensed_bytes(n_x: int, n_u: int, N: int, n_rows: int = 0) -> int:
    """Estimated memory of a condensed QP with a dense backend, in bytes (before building it).

    Three dense ``Nm x Nm`` matrices (the Hessian, the solver's copy and its factor) and three
    copies of the general rows (chmpc's, the solver's and the solution check), plus the
    ``O(N n^2)`` recursion data.  Used to refuse a horizon that cannot fit and to choose the
    sparse formulation for long horizons (``chmpc.linear.sizes``).
    """
    nv = N * n_u
    return 8 * (3 * nv * nv + 3 * n_rows * (nv + n_x + 1) + 4 * N * n_x * (n_x + n_u))


@dataclass(frozen=True, eq=False)
class _Rows:
    """General inequality rows ``G U <= w + E x0`` plus a label per row."""

    G: np.ndarray
    w: np.ndarray
    E: np.ndarray
    labels: tuple[tuple[str, int], ...]


class CondensedQP:
    """The condensed (state-eliminated) QP of an :class:`~chmpc.model.problem.MPCProblem`.

    Parameters
    ----------
    problem : MPCProblem

    Attributes
    ----------
    H : ndarray (Nm, Nm)
        Hessian, ``2 (Gamma' Qbar Gamma + Rbar)``; positive definite because ``R`` is.
    F : ndarray (Nm, n)
        Linear term ``f = F x0``.
    Y : ndarray (n, n)
        Constant term ``x0' Y x0`` of the cost.
    lb, ub : ndarray (Nm,) or None
        Simple bounds on ``U`` from the input box (``None`` without one).
    G, w, E : ndarrays
        General rows ``G U <= w + E x0`` (input polytopes, state polytopes, CBF conditions).
    row_labels : tuple of (str, int)
        For each general row, the group name and the predicted step it constrains.
    Phi, Gamma : ndarray
        The prediction matrices (:func:`prediction_matrices`), built on first access.

    Raises
    ------
    ConfigurationError
        When the prediction over ``N`` steps overflows (``A`` with large entries or
        eigenvalues): the message names ``A`` and ``N``.
    """

    def __init__(self, problem: MPCProblem):
        self.problem = problem
        sysm, cost, cons = problem.system, problem.cost, problem.constraints
        A, B, N = sysm.A, sysm.B, problem.N
        n, m = sysm.n_x, sysm.n_u
        self.n_var = nv = N * m
        self._Phi_Gamma: tuple[np.ndarray, np.ndarray] | None = None
        with np.errstate(over="ignore", invalid="ignore"):
            # A^k B (k = 0 .. N-1), stacked as [A^{N-1}B, .., AB, B]: block row j of the Hessian
            # and row i of Gamma are slices of it.
            AkB = np.empty((N, n, m))
            Apow = np.empty((N + 1, n, n))
            AkB[0], Apow[0] = B, np.eye(n)
            for k in range(1, N):
                AkB[k] = A @ AkB[k - 1]
            for k in range(1, N + 1):
                Apow[k] = A @ Apow[k - 1]
            rev = np.ascontiguousarray(AkB[::-1].transpose(1, 0, 2).reshape(n, nv))
            # cost-to-go weights S_j = sum_{i > j} (A^{i-1-j})' Q_i A^{i-1-j}
            Qn = np.zeros((n, n)) if cost.P is None else cost.P
            S = np.empty((N, n, n))
            S[N - 1] = Qn
            for j in range(N - 2, -1, -1):
                S[j] = cost.Q + A.T @ S[j + 1] @ A
            BtS = np.einsum("im,jin->jmn", B, S)  # B' S_j
            H = np.empty((nv, nv))
            R2 = 2.0 * cost.R
            for j in range(N):
                r0, r1 = j * m, (j + 1) * m
                row = 2.0 * (BtS[j] @ rev[:, (N - 1 - j) * m :])  # blocks (j, 0 .. j)
                H[r0:r1, :r0] = row[:, :r0]
                H[:r0, r0:r1] = row[:, :r0].T  # mirrored: H is exactly symmetric
                D = row[:, r0:]
                H[r0:r1, r0:r1] = 0.5 * (D + D.T) + R2
            F = 2.0 * np.einsum("jmn,jnk->jmk", BtS, Apow[1:]).reshape(nv, n)
            Y = cost.Q + (A.T @ S[0] @ A if N >= 1 else 0.0)
            Y = 0.5 * (Y + Y.T)
            self._AkB, self._Apow, self._rev = AkB, Apow, rev
            rows = self._general_rows(problem)
        for name, arr in (("H", H), ("F", F), ("Y", Y), ("G", rows.G), ("E", rows.E)):
            if not np.isfinite(arr).all():
                raise ConfigurationError(
                    f"A: the prediction over N = {N} steps overflows (the condensed QP's {name} "
                    "has non-finite entries: A has too large entries or eigenvalues for this "
                    "horizon); rescale the model or shorten N"
                )
        self.H, self.F, self.Y = H, F, Y
        if cons.inputs is not None:
            self.lb = np.tile(cons.inputs.lower, N)
            self.ub = np.tile(cons.inputs.upper, N)
        else:
            self.lb = self.ub = None
        self.G, self.w, self.E, self.row_labels = rows.G, rows.w, rows.E, rows.labels

    def _gamma_rows(self, C: np.ndarray, i: int, CR: np.ndarray) -> np.ndarray:
        """``C @ Gamma_i`` (``x(i)``'s block row of ``Gamma``) from ``CR = C @ [A^{N-1}B .. B]``."""
        out = np.zeros((C.shape[0], self.n_var))
        if i:
            m = self.problem.n_u
            out[:, : i * m] = CR[:, (self.problem.N - i) * m :]
        return out

    def _general_rows(self, problem: MPCProblem) -> _Rows:
        cons, N = problem.constraints, problem.N
        n, m = problem.n_x, problem.n_u
        nv = N * m
        Apow, rev = self._Apow, self._rev
        G_parts, w_parts, E_parts, labels = [], [], [], []
        for poly in cons.input_polytopes:
            p = poly.G.shape[0]
            Gp = np.zeros((N * p, nv))
            for i in range(N):
                Gp[i * p : (i + 1) * p, i * m : (i + 1) * m] = poly.G
            G_parts.append(Gp)
            w_parts.append(np.tile(poly.g, N))
            E_parts.append(np.zeros((N * p, n)))
            labels += [(poly.name, i) for i in range(N) for _ in range(p)]
        n_poly = len(cons.state_polytopes)
        for poly, hor in zip(cons.state_polytopes, problem.horizons[:n_poly], strict=True):
            HR = poly.H @ rev
            for i in range(1, hor + 1):  # H x(i) <= h
                G_parts.append(self._gamma_rows(poly.H, i, HR))
                w_parts.append(poly.h)
                E_parts.append(-poly.H @ Apow[i])
                labels += [(poly.name, i)] * poly.H.shape[0]
        for bar, hor in zip(cons.barriers, problem.horizons[n_poly:], strict=True):
            keep = 1.0 - bar.gamma
            c = bar.c[None, :]
            cR = c @ rev
            cA = np.einsum("j,ijk->ik", bar.c, Apow[: hor + 1])  # c A^i, i = 0 .. hor
            Gb = np.empty((hor, nv))
            for i in range(hor):
                # -(c x(i+1)) + (1 - gamma) c x(i) <= gamma d
                Gb[i] = -self._gamma_rows(c, i + 1, cR)[0] + keep * self._gamma_rows(c, i, cR)[0]
            G_parts.append(Gb)
            w_parts.append(np.full(hor, bar.gamma * bar.d))
            E_parts.append(cA[1 : hor + 1] - keep * cA[:hor])
            labels += [(bar.name, i) for i in range(hor)]
        if G_parts:
            G, w, E = np.vstack(G_parts), np.concatenate(w_parts), np.vstack(E_parts)
        else:
            G, w, E = np.zeros((0, nv)), np.zeros(0), np.zeros((0, n))
        return _Rows(G, w, E, tuple(labels))

    @property
    def n_rows(self) -> int:
        """Number of general inequality rows."""
        return self.G.shape[0]

    def _prediction(self) -> tuple[np.ndarray, np.ndarray]:
        if self._Phi_Gamma is None:
            sysm = self.problem.system
            self._Phi_Gamma = prediction_matrices(sysm.A, sysm.B, self.problem.N)
        return self._Phi_Gamma

    @property
    def Phi(self) -> np.ndarray:
        """``Phi`` of :func:`prediction_matrices` (built on first access)."""
        return self._prediction()[0]

    @property
    def Gamma(self) -> np.ndarray:
        """``Gamma`` of :func:`prediction_matrices` (built on first access)."""
        return self._prediction()[1]

    def value(self, x0: np.ndarray, U: np.ndarray) -> float:
        """Return the true cost of input sequence ``U`` (flat) from ``x0``, constant included."""
        return float(0.5 * U @ self.H @ U + (self.F @ x0) @ U + x0 @ self.Y @ x0)

    def predict(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Return the predicted states ``x(0) .. x(N)`` as an (N+1, n) array."""
        N, n = self.problem.N, self.problem.n_x
        if (N + 1) * n * self.n_var <= _PREDICTION_MATRIX_ENTRIES:
            Phi, Gamma = self._prediction()
            return (Phi @ x0 + Gamma @ U).reshape(N + 1, n)
        A, B = self.problem.system.A, self.problem.system.B
        X = np.empty((N + 1, n))
        X[0] = x0
        Um = U.reshape(N, self.problem.n_u)
        for i in range(N):
            X[i + 1] = A @ X[i] + B @ Um[i]
        return X

    def predict_many(self, X0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """:meth:`predict` for the rows of ``X0`` (K, n) and ``U`` (K, Nm): a (K, N+1, n) array."""
        N, n, m = self.problem.N, self.problem.n_x, self.problem.n_u
        K = X0.shape[0]
        if (N + 1) * n * self.n_var <= _PREDICTION_MATRIX_ENTRIES:
            Phi, Gamma = self._prediction()
            return (X0 @ Phi.T + U @ Gamma.T).reshape(K, N + 1, n)
        A, B = self.problem.system.A, self.problem.system.B
        out = np.empty((K, N + 1, n))
        out[:, 0] = X0
        Um = U.reshape(K, N, m)
        for i in range(N):
            out[:, i + 1] = out[:, i] @ A.T + Um[:, i] @ B.T
        return out

    def max_violation(self, x0: np.ndarray, U: np.ndarray) -> float:
        """Largest violation of any constraint by ``U`` at ``x0`` (<= 0 means feasible)."""
        viol = [-np.inf]
        if self.n_rows:
            viol.append(float((self.G @ U - self.w - self.E @ x0).max()))
        if self.lb is not None:
            viol.append(float((self.lb - U).max()))
            viol.append(float((U - self.ub).max()))
        return max(viol)
