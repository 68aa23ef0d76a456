"""The sparse (states kept) QP of a linear constraint-horizon MPC, built once.

``z = [U; x(1); ..; x(N); s]`` (``s``: the slacks of soft groups, none by default) with the
dynamics as equality rows and bounds ``l0 + Lx q <= A z <= u0 + Ux q``, where
``q = [x0; u(-1)]`` (``x0`` alone without input rates); the linear term is ``q(theta)``
(zero without a reference, rates or soft groups).  For long horizons and independent
cross-checks.  The matrices are assembled from index arrays, so memory and time grow
linearly with ``N``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from chmpc._validation import no_overflow
from chmpc.errors import ConfigurationError
from chmpc.linear.condensed import soft_blocks, theta_layout
from chmpc.model.cbf_forms import RelaxedCBF, cbf_condition
from chmpc.model.problem import MPCProblem

__all__ = ["SparseQP", "sparse_bytes"]


def sparse_bytes(n_x: int, n_u: int, N: int, n_rows_per_step: int = 0) -> int:
    """Estimated memory of the sparse QP with OSQP, in bytes (before building it).

    The constraint matrix, its bounds and OSQP's factorised KKT system are banded with a
    band of about ``n + m`` plus the constraint rows of a step; a generous constant covers
    the solver's work vectors.
    """
    band = n_x + n_u + n_rows_per_step
    return 8 * 24 * N * band * (band + n_x + 2)


def _tiled(block: np.ndarray, count: int, row0: int, row_step: int, col0: int, col_step: int):
    """COO entries of ``count`` copies of the dense ``block`` (zeros skipped).

    Copy ``k`` has its top-left corner at ``(row0 + k row_step, col0 + k col_step)``.
    """
    r, c = np.nonzero(block)
    k = np.arange(count)[:, None]
    rows = (row0 + k * row_step + r[None, :]).ravel()
    cols = (col0 + k * col_step + c[None, :]).ravel()
    vals = np.broadcast_to(block[r, c], (count, r.size)).ravel()
    return rows, cols, vals


class _Rows:
    """The constraint rows of the sparse QP, built group by group.

    COO entries of ``A``, the constant bounds and, per row that depends on the parameters
    ``q = [x0, u(-1)]``, the coefficient of ``q`` in its lower (``lo_x``) and upper (``hi_x``)
    bound.  ``r0`` is the next row.
    """

    def __init__(self, n_q: int):
        self.n_q = n_q
        self.rows: list = []
        self.cols: list = []
        self.vals: list = []
        self.lo: list = []
        self.hi: list = []
        self.lo_x: dict[int, np.ndarray] = {}
        self.hi_x: dict[int, np.ndarray] = {}
        self.r0 = 0

    def put(self, entries) -> None:
        """Add COO entries ``(rows, cols, vals)``."""
        self.rows.append(entries[0])
        self.cols.append(entries[1])
        self.vals.append(entries[2])

    def bounds(self, lo: np.ndarray, hi: np.ndarray) -> None:
        """The bounds of the next ``len(lo)`` rows (``r0`` moves past them)."""
        self.lo.append(lo)
        self.hi.append(hi)
        self.r0 += len(lo)

    def coef(self, values: np.ndarray, at: int = 0) -> np.ndarray:
        """A coefficient row of ``q`` with ``values`` from position ``at``."""
        c = np.zeros(self.n_q)
        c[at : at + len(values)] = values
        return c

    def matrices(self, n_var: int):
        """``A`` (CSC), the constant bounds and the bounds' maps from ``q``."""
        r0 = self.r0
        A = sp.csc_matrix(
            (np.concatenate(self.vals), (np.concatenate(self.rows), np.concatenate(self.cols))),
            shape=(r0, n_var),
        )
        Lx, Ux = np.zeros((r0, self.n_q)), np.zeros((r0, self.n_q))
        for r, c in self.lo_x.items():
            Lx[r] = c
        for r, c in self.hi_x.items():
            Ux[r] = c
        return A, np.concatenate(self.lo), np.concatenate(self.hi), Lx, Ux


def _hessian(problem: MPCProblem, nu: int, nx: int, blocks) -> sp.csc_matrix:
    """``P`` of ``1/2 z'Pz``: the stage and terminal weights, slacks, cross and rate terms."""
    sysm, cost, N = problem.system, problem.cost, problem.N
    n, m = sysm.n_x, sysm.n_u
    ns = sum(b.size for b in blocks)
    Qe, Re, Ne = problem.weights
    P_term = np.zeros((n, n)) if cost.P is None else cost.P
    blocks_P = [sp.kron(sp.identity(N), sp.csr_matrix(Re))]
    if N > 1:
        blocks_P.append(sp.kron(sp.identity(N - 1), sp.csr_matrix(Qe)))
    blocks_P.append(sp.csr_matrix(P_term))
    if ns:
        blocks_P.append(sp.diags(np.concatenate([np.full(b.size, b.l2) for b in blocks])))
    P = 2.0 * sp.block_diag(blocks_P, format="csc")
    extra = []
    if np.any(Ne) and N > 1:  # 2 x(i)'Ne u(i), i = 1 .. N-1 (x(0) is a parameter)
        r, c, v = _tiled(2.0 * Ne, N - 1, nu, n, m, m)  # rows x(i), columns u(i)
        extra.append(sp.csc_matrix((v, (r, c)), shape=P.shape))
        extra.append(sp.csc_matrix((v, (c, r)), shape=P.shape))
    if cost.Rdu is not None:
        S = cost.Rdu
        d = np.full(N, 4.0)
        d[-1] = 2.0
        extra.append(sp.kron(sp.diags(d), sp.csr_matrix(S)))
        if N > 1:
            off = sp.kron(sp.diags(np.ones(N - 1), -1), sp.csr_matrix(-2.0 * S))
            extra += [off, off.T]
        extra = [
            e if e.shape == P.shape else sp.block_diag([e, sp.csc_matrix((nx + ns, nx + ns))])
            for e in extra
        ]
    for e in extra:
        P = P + e
    P = P.tocsc()
    P.eliminate_zeros()
    return P


def _dynamics_and_input_rows(rb: _Rows, problem: MPCProblem) -> None:
    """The dynamics (``x(0) = x0`` moved to the bounds), the input box, polytopes and rates."""
    A, B, N = problem.system.A, problem.system.B, problem.N
    n, m = problem.system.n_x, problem.system.n_u
    nu, nx = N * m, N * n
    cons = problem.constraints
    # dynamics: x(i+1) - A x(i) - B u(i) = 0
    rb.put(_tiled(np.eye(n), N, 0, n, nu, n))
    rb.put(_tiled(-B, N, 0, n, 0, m))
    if N > 1:
        rb.put(_tiled(-A, N - 1, n, n, nu, n))
    for a in range(n):
        rb.lo_x[a] = rb.hi_x[a] = rb.coef(A[a])
    rb.bounds(np.zeros(nx), np.zeros(nx))
    if cons.inputs is not None:
        rb.put(_tiled(np.eye(m), N, rb.r0, m, 0, m))
        rb.bounds(
            np.tile(cons.inputs.lower, N).astype(float),
            np.tile(cons.inputs.upper, N).astype(float),
        )
    for poly in cons.input_polytopes:
        p = poly.G.shape[0]
        rb.put(_tiled(poly.G, N, rb.r0, p, 0, m))
        rb.bounds(np.full(N * p, -np.inf), np.tile(poly.g, N).astype(float))
    if cons.input_rates is not None:  # lower <= u(i) - u(i-1) <= upper, u(-1) in q
        r0 = rb.r0
        rb.put(_tiled(np.eye(m), N, r0, m, 0, m))
        if N > 1:
            rb.put(_tiled(-np.eye(m), N - 1, r0 + m, m, 0, m))
        for j in range(m):
            rb.lo_x[r0 + j] = rb.hi_x[r0 + j] = rb.coef(np.ones(1), n + j)
        rb.bounds(
            np.tile(cons.input_rates.lower, N).astype(float),
            np.tile(cons.input_rates.upper, N).astype(float),
        )


def _state_rows(rb: _Rows, problem: MPCProblem, soft_col: dict) -> None:
    """The state polytopes, the CBF conditions and the output polytopes up to their horizons."""
    A, B, N = problem.system.A, problem.system.B, problem.N
    n, m = problem.system.n_x, problem.system.n_u
    nu = N * m
    cons = problem.constraints

    def slack(group, first_row: int, count: int, sign: float) -> None:
        b = soft_col.get(group.name) if getattr(group, "soft", None) is not None else None
        if b is not None and count:
            rb.put(
                (
                    np.arange(first_row, first_row + count),
                    np.arange(b.start, b.start + count),
                    np.full(count, sign),
                )
            )

    ph, bh, oh = cons.split(problem.horizons)
    for poly, hor in zip(cons.state_polytopes, ph, strict=True):
        p = poly.H.shape[0]
        if hor:
            rb.put(_tiled(poly.H, hor, rb.r0, p, nu, n))
        slack(poly, rb.r0, hor * p, -1.0)
        rb.bounds(np.full(hor * p, -np.inf), np.tile(poly.h, hor).astype(float))
    for bar, hor in zip(cons.barriers, bh, strict=True):
        if isinstance(bar, RelaxedCBF) and hor:
            raise ConfigurationError(
                f"{bar.name}: a relaxed CBF's lifted omegas are built by the condensed QP"
                " only; choose a condensed solver (solver='daqp' or 'qpmad')"
            )
        cv, dv, gamma = cbf_condition(bar, A, B)  # psi_{r-1} of a higher-order CBF
        keep = 1.0 - gamma
        r0 = rb.r0
        # c x(i+1) - (1 - gamma) c x(i) >= -gamma d, i = 0 .. hor-1 (x(0) = x0 in the bound)
        if hor:
            rb.put(_tiled(cv[None, :], hor, r0, 1, nu, n))
        if hor > 1:
            rb.put(_tiled(-keep * cv[None, :], hor - 1, r0 + 1, 1, nu, n))
        if hor:
            rb.lo_x[r0] = rb.coef(keep * cv)
        slack(bar, r0, hor, 1.0)
        rb.bounds(np.full(hor, -gamma * dv), np.full(hor, np.inf))
    if cons.output_polytopes:
        C, D = problem.outputs.C, problem.outputs.D_matrix(m)
    for poly, hor in zip(cons.output_polytopes, oh, strict=True):
        p = poly.H.shape[0]
        if hor:  # H (C x(i) + D u(i)) <= h, i = 1 .. hor (hor <= N - 1 when D != 0)
            rb.put(_tiled(poly.H @ C, hor, rb.r0, p, nu, n))
            if np.any(D):
                rb.put(_tiled(poly.H @ D, hor, rb.r0, p, m, m))
        slack(poly, rb.r0, hor * p, -1.0)
        rb.bounds(np.full(hor * p, -np.inf), np.tile(poly.h, hor).astype(float))


class SparseQP:
    """The sparse (states kept) QP of an :class:`~chmpc.model.problem.MPCProblem`.

    Decision variable ``z = [u(0); ..; u(N-1); x(1); ..; x(N); s]``; cost
    ``0.5 z'Pz + q(theta)'z + c(theta)``; constraints ``l0 + Lx q <= A z <= u0 + Ux q``
    (equality rows have ``l = u``), with ``q = [x0; u(-1)]``.

    Attributes
    ----------
    P : scipy.sparse.csc_matrix
    A : scipy.sparse.csc_matrix
    l0, u0 : ndarray
    Lx, Ux : ndarray
        Dense (rows, n_q) maps from ``q`` to the bounds (mostly zero).
    q : ndarray
        The linear term without a reference or rates (the slacks' L1 weights, else zero).
    Qp : scipy.sparse.csr_matrix or None
        ``q(theta) = Qp @ theta`` (``None`` when the linear term is the constant ``q``).
    layout : ThetaLayout
    soft_blocks : tuple of SoftBlock
    """

    @no_overflow("problem")
    def __init__(self, problem: MPCProblem):
        self.problem = problem
        sysm = problem.system
        n, m, N = sysm.n_x, sysm.n_u, problem.N
        nu, nx = N * m, N * n
        self.n_inputs = nu
        self.layout = lay = theta_layout(problem)
        self.soft_blocks = blocks = soft_blocks(problem, nu + nx)
        ns = sum(b.size for b in blocks)
        self.n_var = nu + nx + ns
        self.P = _hessian(problem, nu, nx, blocks)
        rb = _Rows(n + lay.n_up)
        _dynamics_and_input_rows(rb, problem)
        _state_rows(rb, problem, {b.name: b for b in blocks})
        for term in problem.constraints.terminal_polytopes:  # H x(N) <= h
            q = term.H.shape[0]
            rb.put(_tiled(term.H, 1, rb.r0, q, nu + (N - 1) * n, n))
            rb.bounds(np.full(q, -np.inf), term.h.astype(float))
        if ns:  # s >= 0
            rb.put(_tiled(np.eye(ns), 1, rb.r0, ns, nu + nx, ns))
            rb.bounds(np.zeros(ns), np.full(ns, np.inf))
        self.A, self.l0, self.u0, self.Lx, self.Ux = rb.matrices(self.n_var)
        self.q = np.zeros(self.n_var)
        col = nu + nx
        for b in blocks:
            self.q[col : col + b.size] = b.l1
            col += b.size
        # the linear term depends on theta with rates, a reference or a cross weight C'QyD
        self.Qp = None if lay.plain and not np.any(problem.weights[2]) else self._linear_map()

    def _linear_map(self):
        """``q(theta) = Qp @ theta`` (sparse): targets, ``x0`` cross term and ``u(-1)``."""
        prob, lay = self.problem, self.layout
        N, n, m = prob.N, prob.n_x, prob.n_u
        nu = N * m
        Qe, Re, Ne = prob.weights
        P = prob.cost.P
        nt = lay.size
        Q = sp.lil_matrix((self.n_var, nt))
        Q[:, 0] = self.q[:, None]
        Q[:m, lay.x] = 2.0 * Ne.T  # 2 x0'Ne u(0)
        if prob.cost.Rdu is not None:
            Q[:m, lay.up] = -2.0 * prob.cost.Rdu
        if lay.n_rho:
            Mq = -2.0 * np.hstack([Qe, Ne])
            Mu = -2.0 * np.hstack([Ne.T, Re])
            MN = -2.0 * np.hstack([np.zeros((n, n)) if P is None else P, np.zeros((n, m))])
            for i in range(N + 1):
                T = self._target_cols(i)  # (n + m) x nt selection of t_i from theta
                if i < N:
                    Q[i * m : (i + 1) * m, :] += sp.csr_matrix(Mu @ T)
                if 1 <= i < N:
                    Q[nu + (i - 1) * n : nu + i * n, :] += sp.csr_matrix(Mq @ T)
                if i == N:
                    Q[nu + (N - 1) * n : nu + N * n, :] += sp.csr_matrix(MN @ T)
        return Q.tocsr()

    def _target_cols(self, i: int) -> np.ndarray:
        """``t_i = T @ theta``: the target pair of stage ``i`` as a map from theta."""
        prob, lay = self.problem, self.layout
        t = prob.n_x + prob.n_u
        T = np.zeros((t, lay.size))
        r0 = lay.rho.start
        if lay.rho_blocks == 1:
            T[:, r0 : r0 + t] = np.eye(t)
        else:
            p = lay.block
            T[:, r0 + i * p : r0 + (i + 1) * p] = prob.target_map
        return T

    def bounds(self, x0: np.ndarray, u_prev: np.ndarray | None = None):
        """Return the constraint bounds ``(l, u)`` at ``x0`` (and ``u(-1)`` with input rates)."""
        q = x0 if not self.layout.n_up else np.concatenate([x0, u_prev])
        return self.l0 + self.Lx @ q, self.u0 + self.Ux @ q

    def linear(self, x0: np.ndarray, theta: np.ndarray | None = None) -> np.ndarray:
        """The linear term at ``theta`` (default ``[1; x0]``; the constant ``q`` when it is one)."""
        if self.Qp is None:
            return self.q
        if theta is None:
            theta = np.concatenate([[1.0], x0])
        return self.Qp @ theta

    def theta(self, x0: np.ndarray, u_prev: np.ndarray | None = None, rho=None) -> np.ndarray:
        """``theta = [1; x0; u_prev; rho]`` (see :class:`~chmpc.linear.condensed.ThetaLayout`)."""
        return self.layout.theta(x0, u_prev, rho)

    def slacks(self, z: np.ndarray) -> dict[str, np.ndarray]:
        """The slacks of each soft group in ``z``: name -> (steps, rows) array."""
        return {b.name: b.of(z) for b in self.soft_blocks}

    def inputs_of(self, z: np.ndarray) -> np.ndarray:
        """Return the flat input sequence ``U`` contained in ``z``."""
        return z[: self.problem.N * self.problem.n_u]

    def states_of(self, x0: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Return the predicted states ``x(0) .. x(N)`` contained in ``z`` (an (N+1, n) array)."""
        N, n = self.problem.N, self.problem.n_x
        nu = N * self.problem.n_u
        X = np.empty((N + 1, n))
        X[0] = x0
        X[1:] = z[nu : nu + N * n].reshape(N, n)
        return X

    def value(self, x0: np.ndarray, z: np.ndarray, theta: np.ndarray | None = None) -> float:
        """Return the true cost of ``z`` from ``x0`` (``theta``: with rates or a reference)."""
        base = float(0.5 * z @ (self.P @ z) + self.linear(x0, theta) @ z)
        prob = self.problem
        if theta is None or self.layout.plain:
            return base + float(x0 @ prob.weights[0] @ x0)
        lay = self.layout
        Qe, Re, Ne = prob.weights
        n = prob.n_x
        W = np.block([[Qe, Ne], [Ne.T, Re]])
        const = 0.0
        for i in range(prob.N + 1):
            t = self._target_cols(i) @ theta if lay.n_rho else np.zeros(n + prob.n_u)
            if i == 0:
                e = np.concatenate([x0, np.zeros(prob.n_u)]) - t
                const += float(e @ W @ e)
            elif i < prob.N:
                const += float(t @ W @ t)
            elif prob.cost.P is not None:
                const += float(t[:n] @ prob.cost.P @ t[:n])
        if prob.cost.Rdu is not None:
            up = theta[lay.up]
            const += float(up @ prob.cost.Rdu @ up)
        return base + const
