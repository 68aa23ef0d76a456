"""The check of every solution against the problem's constraints (whatever the solver options).

A solver may report an optimum that violates the constraints (DAQP with ``primal_tol = 1e3``,
OSQP with ``eps_abs = eps_rel = 1``).  chmpc therefore checks each solution on the
formulation the backend solved, at a fixed tolerance, and reports a violation as
:attr:`~chmpc.control.status.SolveStatus.CONSTRAINT_VIOLATION`:

* a general row ``a'z <= b + c'x`` passes when
  ``(a'z - b - c'x) / s <= CHECK_TOL * max(1, |x|_inf, |z|_inf)`` with
  ``s = max(1, |a|_inf, |c|_inf, |b|)`` (with input rates ``x`` here is ``[x; u(-1)]``) (in floating point a residual is only small relative
  to the magnitudes it is formed from; at states and inputs of order one the factor is 1);
* a bound ``lo <= z_j <= hi`` of the input box passes when it holds to
  ``CHECK_TOL * max(1, |bound|) + ROUNDOFF * eps * |z_free|_inf``, where
  ``z_free = -H^{-1} Fp theta`` is the minimiser without constraints: the solver forms the
  solution from numbers of that size, so its round-off is a few ``eps * |z_free|`` (measured:
  up to 2.5 for qpmad and 47 for DAQP on diverging loops; ``ROUNDOFF = 1000``).  At states of
  order one the second term is about ``1e-13`` and the bound's tolerance is unchanged; at a
  state of ``5e9`` it is what keeps round-off from being reported as a violation;
* a NaN anywhere fails (reported as a numerical error).

The dense backends check ``G z <= Ep theta`` (``G U <= w + E x0`` without rates and reference)
and the bounds of the condensed QP (the input box, and ``s >= 0`` for slacks) with one
product and two reductions (on the lean path that product is shared with the step's other
work, see :mod:`chmpc.linear.kernel`); a batch of solutions (:meth:`CondensedCheck.codes_from`)
with one product over all of them (its part in the parameters formed with the batch's data),
whole-array reductions, and the exact one-row check only where the fast test fails.  OSQP
checks every row of the sparse QP, dynamics included.
"""

from __future__ import annotations

import contextlib

import numpy as np
import scipy.linalg as sla
from scipy.linalg import lapack

from chmpc.linear.condensed import CondensedQP
from chmpc.linear.sparse import SparseQP

__all__ = ["CHECK_TOL", "ROUNDOFF", "CondensedCheck", "SparseCheck"]

#: Relative tolerance of the solution check (see the module docstring and docs/solvers.md).
CHECK_TOL = 1e-6

#: Round-off allowance of the input-box check, in units of ``eps * |z_free|_inf``.
ROUNDOFF = 1000.0
_EPS = float(np.finfo(float).eps)
_NO_CONTEXT = contextlib.nullcontext()


def _row_scale(*blocks: np.ndarray) -> np.ndarray:
    """``max(1, largest finite |entry| of each row over the blocks)``."""
    rows = blocks[0].shape[0]
    s = np.ones(rows)
    for b in blocks:
        b = np.abs(np.asarray(b, dtype=float).reshape(rows, -1)) if rows else np.zeros((0, 1))
        b = np.where(np.isfinite(b), b, 0.0)
        if b.size:
            s = np.maximum(s, b.max(axis=1))
    return s


#: :func:`_solve_hessian` uses the Cholesky factor where LAPACK's estimate of ``1 / cond(H)``
#: is at least this; a Hessian closer to singular goes to least squares.
_RCOND_MIN = 1e-10


def _solve_hessian(H: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``H^{-1} B`` for the condensed Hessian (symmetric): by Cholesky, else least squares.

    ``H`` is positive definite whenever the input weight is: its Cholesky solve costs a fifth
    of the SVD-based least squares at ``N m = 40``.  A Hessian that is singular (slacks with
    only an l1 price) or ill-conditioned (estimated ``cond(H) > 1e10``) keeps the minimum-norm
    least-squares solution.
    """
    if H.shape[0]:
        try:
            factor = sla.cho_factor(H, lower=True, check_finite=False)
        except np.linalg.LinAlgError:
            factor = None
        if factor is not None:
            anorm = float(np.abs(H).sum(axis=0).max())
            rcond, info = lapack.dpocon(factor[0], anorm, uplo="L")
            if info == 0 and rcond >= _RCOND_MIN:
                return sla.cho_solve(factor, B, check_finite=False)
    return np.linalg.lstsq(H, B, rcond=None)[0]


class CondensedCheck:
    """The check of a condensed-QP solution ``z`` at the parameters ``q`` (see the module docstring).

    ``q = theta[1:] = [x0; u_prev; rho]`` (``x0`` alone without rates and reference).

    Attributes
    ----------
    C : ndarray (r, n_theta + nv)
        Scaled residuals of the general rows: ``C @ [1; q; z] = (G z - Ep theta) / s``.
    uniform : bool
        Whether the input box has one lower and one upper bound for all entries of ``U``; then
        ``hi`` and ``lo`` are floats (the thresholds of the largest and smallest entry), else
        arrays of per-entry thresholds (``inf`` / ``-inf`` where unbounded).  Without an input
        box ``hi = inf`` and ``lo = -inf``.
    """

    def __init__(self, qp: CondensedQP):
        s = _row_scale(qp.G, qp.Ep)
        self.C = np.hstack([-qp.Ep, qp.G]) / s[:, None]
        self._nq = qp.layout.n_x + qp.layout.n_up  # the entries of q in the magnitude
        self._nv = qp.n_var
        self._cache: dict[int, tuple] = {}  # _parts by the width of q
        self._F: np.ndarray | None = None
        self.has_box = qp.lb is not None
        if qp.lb is None:
            self.uniform, self.hi, self.lo = True, np.inf, -np.inf
            return
        self._ub, self._lb = qp.ub, qp.lb
        # z_free = Zfree @ theta, the minimiser without constraints (for the round-off allowance)
        self._Zfree = -_solve_hessian(qp.H, qp.Fp)
        self._s_ub = np.where(np.isfinite(qp.ub), np.maximum(1.0, np.abs(qp.ub)), 1.0)
        self._s_lb = np.where(np.isfinite(qp.lb), np.maximum(1.0, np.abs(qp.lb)), 1.0)
        hi, lo = qp.ub + CHECK_TOL * self._s_ub, qp.lb - CHECK_TOL * self._s_lb
        self.uniform = bool((hi == hi[0]).all() and (lo == lo[0]).all())
        self.hi, self.lo = (float(hi[0]), float(lo[0])) if self.uniform else (hi, lo)

    @property
    def F(self) -> np.ndarray:
        """The fast test's rows over ``[1; q; z]``: with the box's thresholds, what passes at once.

        The general rows with ``CHECK_TOL`` taken from their constant, and two guards,
        ``+-sum(z) - inf``: ``-inf`` at a finite ``z`` and NaN or ``+inf`` where any entry is
        NaN or infinite (a product may skip the zero coefficients a NaN meets elsewhere).  A
        solution passes at once where ``F @ [1; q; z] <= 0`` and its entries are within
        :attr:`hi` and :attr:`lo` (:meth:`codes_from`).
        """
        if self._F is None:
            nt = self.C.shape[1] - self._nv
            gen = self.C.copy()
            gen[:, 0] -= CHECK_TOL
            rows = [gen]
            if self._nv:
                G = np.zeros((2, nt + self._nv))
                G[:, 0] = -np.inf
                G[0, nt:], G[1, nt:] = 1.0, -1.0
                rows.append(G)
            self._F = np.vstack(rows)
        return self._F

    def violation(self, x0: np.ndarray, U: np.ndarray) -> float:
        """The largest scaled residual (``<= CHECK_TOL`` passes; NaN when ``U`` has a NaN).

        ``x0``: the parameters ``q = theta[1:]``; ``U``: the solution ``z``.
        """
        if not np.isfinite(U).all():
            return float("nan")
        out = [0.0]
        if self.C.shape[0]:
            q = np.abs(x0[: self._nq])
            mag = max(1.0, float(q.max(initial=0.0)), float(np.abs(U).max(initial=0.0)))
            out.append(float((self.C @ np.concatenate([[1.0], x0, U])).max()) / mag)
        if self.has_box:
            a = self.box_allowance(x0)
            with np.errstate(invalid="ignore"):  # inf - inf where a side is unbounded
                up = np.where(np.isfinite(self._ub), (U - self._ub - a) / self._s_ub, -np.inf)
                dn = np.where(np.isfinite(self._lb), (self._lb - U - a) / self._s_lb, -np.inf)
            out += [float(up.max()), float(dn.max())]
        return max(out)

    def box_allowance(self, x0: np.ndarray) -> float:
        """The round-off allowance of the box at ``q = x0``: ``ROUNDOFF * eps * |z_free|_inf``."""
        if not self.has_box:
            return 0.0
        z_free = self._Zfree[:, 0] + self._Zfree[:, 1:] @ x0
        return ROUNDOFF * _EPS * float(np.abs(z_free).max(initial=0.0))

    def passes(self, x0: np.ndarray, U: np.ndarray) -> bool:
        """Whether ``U`` passes the check at ``x0``."""
        return bool(self.violation(x0, U) <= CHECK_TOL)

    def codes(self, X: np.ndarray, Z: np.ndarray) -> np.ndarray:
        """Check many solutions at once: rows ``Z[k]`` at parameters ``X[k]`` (``q`` of each).

        Returns the status codes per row: 0 passes, 3 a NaN or inf (numerical error), 4 a
        violation.
        """
        Fz, Fq, f0 = self._parts(X.shape[1])
        Rq = X @ Fq
        Rq += f0
        out = self.codes_from(Rq, X, Z)
        return np.zeros(Z.shape[0], dtype=np.int8) if out is None else out

    def codes_from(
        self, Rq: np.ndarray, X: np.ndarray, Z: np.ndarray, quiet: bool = True
    ) -> np.ndarray | None:
        """:meth:`codes` with the fast test's part in ``q`` given: ``Rq[k] = F @ [1; X[k]; 0]``.

        A caller that forms ``Rq`` with other products of the parameters (the kernel's batch)
        saves a product.  A row passes at once where ``F @ [1; q; z] <= 0`` (:attr:`F`: its
        general rows within ``CHECK_TOL``) and its entries are within the box's thresholds
        (the magnitude-relative tolerance and the box's round-off allowance only widen both),
        decided first for all rows at once by whole-array reductions; any other row, NaN or
        inf included, gets the exact :meth:`violation` (NaN or inf: 3; beyond: 4).  ``None``
        where every row passes.
        ``quiet=False``: the caller has silenced NumPy's invalid-value warnings (an infinite
        entry makes ``inf - inf``) for a pass of many batches.
        """
        Fz = self._parts(X.shape[1])[0]
        if not Fz.shape[1] or not Z.shape[0]:  # no decision variable and no row, or no row
            return None
        with np.errstate(invalid="ignore") if quiet else _NO_CONTEXT:
            R = Z @ Fz
            R += Rq
            if R.max() <= 0.0 and self._box_holds(Z):  # every row passes (NaN fails)
                return None
            ok = R.max(axis=1) <= 0.0
            if self.has_box:
                if self.uniform:
                    ok &= (Z.max(axis=1) <= self.hi) & (Z.min(axis=1) >= self.lo)
                else:
                    ok &= ((Z <= self.hi) & (Z >= self.lo)).all(axis=1)
            bad = np.flatnonzero(~ok).tolist()
        codes = np.zeros(Z.shape[0], dtype=np.int8)
        for k in bad:
            if not np.isfinite(Z[k]).all():
                codes[k] = 3
            elif not self.violation(X[k], Z[k]) <= CHECK_TOL:
                codes[k] = 4
        return codes if codes.any() else None

    def _box_holds(self, Z: np.ndarray) -> bool:
        """Whether every entry of ``Z`` is within the box's thresholds (NaN: not)."""
        if not self.has_box:
            return True
        if self.uniform:
            return bool(Z.max() <= self.hi and Z.min() >= self.lo)
        return bool((Z <= self.hi).all() and (Z >= self.lo).all())

    def _parts(self, n: int):
        """:attr:`F`'s blocks over ``z`` and ``q`` (transposed, contiguous) and its constant column."""
        parts = self._cache.get(n)
        if parts is None:
            F = self.F
            parts = (
                np.ascontiguousarray(F[:, 1 + n :].T),
                np.ascontiguousarray(F[:, 1 : 1 + n].T),
                F[:, 0].copy(),
            )
            self._cache[n] = parts
        return parts


class SparseCheck:
    """The check of a sparse-QP solution ``z`` at ``x0``: every row, both sides where bounded.

    Every row (the input box included) is scaled as a general row, relative to
    ``max(1, |x0|_inf, |z|_inf)``; ``z`` holds the predicted states too.
    """

    def __init__(self, qp: SparseQP):
        self.qp = qp
        A = qp.A.tocsr()
        absA = abs(A)
        s = np.maximum(1.0, absA.max(axis=1).toarray().ravel()) if A.shape[0] else np.ones(0)
        s = np.maximum(s, _row_scale(qp.Lx, qp.Ux, qp.l0[:, None], qp.u0[:, None]))
        self._A, self._inv_s = A, 1.0 / s

    def violation(self, x0: np.ndarray, z: np.ndarray) -> float:
        """The largest scaled residual (``<= CHECK_TOL`` passes; NaN when ``z`` has a NaN).

        ``x0``: ``q = [x0; u(-1)]`` with input rates, else the state.
        """
        if not np.isfinite(z).all():
            return float("nan")
        n = self.qp.problem.n_x
        lo, hi = self.qp.bounds(x0[:n], x0[n:] if x0.shape[0] > n else None)
        Az = self._A @ z
        with np.errstate(invalid="ignore"):
            up = np.where(np.isfinite(hi), (Az - hi) * self._inv_s, -np.inf)
            dn = np.where(np.isfinite(lo), (lo - Az) * self._inv_s, -np.inf)
        mag = max(1.0, float(np.abs(x0).max(initial=0.0)), float(np.abs(z).max(initial=0.0)))
        return float(max(0.0, up.max(initial=-np.inf), dn.max(initial=-np.inf))) / mag
