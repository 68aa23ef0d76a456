"""OSQP on the sparse QP, at tight tolerance, polished and warm-started.

For long horizons and cross-checks; see :class:`OSQPBackend` for the retry after
``max_iter``.
"""

from __future__ import annotations

import math

import numpy as np

from chmpc.control.status import SolveStatus
from chmpc.linear.backends.base import Backend, BackendResult, _finite, _flag, _integer, _real
from chmpc.linear.check import CHECK_TOL, SparseCheck
from chmpc.linear.sparse import SparseQP

__all__ = ["OSQPBackend"]


class OSQPBackend(Backend):
    """OSQP on the sparse QP, at tight tolerance, polished and warm-started.

    Defaults: ``eps_abs = eps_rel = 1e-7``, ``polishing = True``, ``polish_refine_iter = 10``,
    ``max_iter = 100000``; every other setting is OSQP's own.

    ADMM converges only linearly, and slowly on some well-posed problems of the paper
    scenario (CBF rows with large multipliers; OSQP's adaptive rho then stays a factor 4 off
    its own estimate, inside its 5x update tolerance).  So when a solve stops at
    ``max_iter`` or with an inaccurate status, the backend retries once: it continues from
    the last iterate with rho set to OSQP's estimate (cold when that iterate is not finite),
    with the same settings otherwise.  The retry's solution is accepted only if it verifies
    on the unscaled sparse QP (primal residual, dual residual and duality gap within
    ``eps_abs + eps_rel * scale``, multipliers of the right sign); else the status of the
    retry is reported.  ``iterations`` counts both attempts and ``raw_status`` says that a
    retry was made.  :meth:`reset` restores the initial rho and a cold start.

    Every solution that OSQP (or the retry) reports as solved is then checked on all rows of
    the sparse QP at chmpc's tolerance (:mod:`chmpc.linear.check`); one that fails is
    reported as ``constraint_violation``, whatever the options (``eps_abs = eps_rel = 1``
    returns "solved" with violations of order 1).
    """

    name = "osqp"
    option_specs = {
        "eps_abs": _real(0.0),
        "eps_rel": _real(0.0),
        "eps_prim_inf": _real(0.0),
        "eps_dual_inf": _real(0.0),
        "max_iter": _integer(1),
        "polishing": _flag,
        "polish_refine_iter": _integer(0),
        "rho": _real(0.0, strict=True),
        "sigma": _real(0.0, strict=True),
        "alpha": _real(0.0, 2.0, strict=True),
        "adaptive_rho": _integer(0, 3, bools=True),  # 0/False: off, 1/True: OSQP's default
        "scaling": _integer(0),
        "time_limit": _real(0.0, strict=True),
        "check_termination": _integer(0),
    }
    defaults = {
        "eps_abs": 1e-7,
        "eps_rel": 1e-7,
        "polishing": True,
        "max_iter": 100000,
        "polish_refine_iter": 10,
    }

    def __init__(self, problem, options=None, qp: SparseQP | None = None):
        super().__init__(problem, options)
        import osqp

        self._osqp = osqp
        self.qp = qp if qp is not None and qp.problem is problem else SparseQP(problem)
        qp = self.qp
        self.check = SparseCheck(qp)
        lo, hi = qp.bounds(np.zeros(problem.n_x), np.zeros(problem.n_u))
        self._q = qp.q
        self._prob = osqp.OSQP()
        self._prob.setup(qp.P, qp.q, qp.A, lo, hi, verbose=False, **self.options)
        self._rho0 = float(self._prob.settings.rho)
        S = osqp.SolverStatus
        self._retry_on = frozenset(
            {
                S.OSQP_MAX_ITER_REACHED,
                S.OSQP_SOLVED_INACCURATE,
                S.OSQP_PRIMAL_INFEASIBLE_INACCURATE,
                S.OSQP_DUAL_INFEASIBLE_INACCURATE,
            }
        )

    def solve(self, x0, theta=None):
        """Solve at the measured state ``x0`` (warm-started); see :meth:`Backend.solve`.

        ``theta``: the whole parameter vector with input rates or a reference (else ``None``).
        """
        qp = self.qp
        up = None if theta is None or not qp.layout.n_up else theta[qp.layout.up]
        lo, hi = qp.bounds(x0, up)
        if qp.Qp is None:
            self._prob.update(l=lo, u=hi)
        else:
            self._q = qp.linear(x0, theta)
            self._prob.update(q=self._q, l=lo, u=hi)
        res = self._prob.solve()
        if res.info.status_val in self._retry_on:
            out = self._retry(res, lo, hi)
        else:
            status, U = self._status(res)
            out = BackendResult(status, U, int(res.info.iter), self._text(res))
        if out.status is not SolveStatus.OPTIMAL:
            self.reset()  # no warm start from a failed solve
            return out
        z = np.array(res.x if out.z is None else out.z, dtype=float)
        viol = self.check.violation(x0 if up is None else np.concatenate([x0, up]), z)
        if not viol <= CHECK_TOL:
            status = (
                SolveStatus.NUMERICAL_ERROR if viol != viol else SolveStatus.CONSTRAINT_VIOLATION
            )
            text = f"{out.raw_status} (solution check: scaled violation {viol:.3g} > {CHECK_TOL:g})"
            self.reset()
            return BackendResult(status, None, out.iterations, text)
        return out._replace(z=z)

    def _status(self, res) -> tuple[SolveStatus, np.ndarray | None]:
        """OSQP's status as a :class:`SolveStatus`, and the inputs when it is optimal."""
        sv = res.info.status_val
        S = self._osqp.SolverStatus
        if sv == S.OSQP_SOLVED:
            if res.x is not None and np.isfinite(res.x).all():
                return SolveStatus.OPTIMAL, np.array(self.qp.inputs_of(res.x), dtype=float)
            return SolveStatus.NUMERICAL_ERROR, None
        if sv in (S.OSQP_PRIMAL_INFEASIBLE, S.OSQP_PRIMAL_INFEASIBLE_INACCURATE):
            return SolveStatus.INFEASIBLE, None
        if sv == S.OSQP_MAX_ITER_REACHED:
            return SolveStatus.MAX_ITER, None
        return SolveStatus.NUMERICAL_ERROR, None

    def _retry(self, res, lo: np.ndarray, hi: np.ndarray) -> BackendResult:
        """Second attempt after ``res`` stopped early (see the class docstring)."""
        first, iterations = res.info.status, int(res.info.iter)
        rho = float(res.info.rho_estimate)
        if math.isfinite(rho) and rho > 0:  # OSQP clips it to [1e-6, 1e6]
            self._prob.update_settings(rho=rho)
        if not (_finite(res.x) and _finite(res.y)):
            self._prob.warm_start(x=np.zeros(self.qp.n_var), y=np.zeros(self.qp.A.shape[0]))
        res = self._prob.solve()
        iterations += int(res.info.iter)
        text = f"{self._text(res)} (retried after {first})"
        if _finite(res.x) and _finite(res.y) and self._verifies(res.x, res.y, lo, hi):
            z = np.array(res.x, dtype=float)
            U = np.array(self.qp.inputs_of(z), dtype=float)
            return BackendResult(SolveStatus.OPTIMAL, U, iterations, text + ", verified", z=z)
        status, _ = self._status(res)
        if status is SolveStatus.OPTIMAL:  # OSQP says solved, but the check fails
            status, text = SolveStatus.NUMERICAL_ERROR, text + ", not verified"
        return BackendResult(status, None, iterations, text)

    def _verifies(self, z: np.ndarray, y: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
        """Whether ``(z, y)`` solves the sparse QP to ``eps_abs + eps_rel * scale``.

        Primal residual (bounds of ``A z``), dual residual ``P z + q + A'y`` and duality gap,
        on the unscaled problem.  A multiplier whose sign asks for an infinite bound is
        dropped, so that it shows in the dual residual instead of making the gap infinite.
        """
        qp = self.qp
        eps_abs, eps_rel = float(self.options["eps_abs"]), float(self.options["eps_rel"])
        Az = qp.A @ z
        prim = max(0.0, float(np.max(lo - Az)), float(np.max(Az - hi)))
        if prim > eps_abs + eps_rel * float(np.abs(Az).max(initial=0.0)):
            return False
        y = np.where(((y > 0) & np.isinf(hi)) | ((y < 0) & np.isinf(lo)), 0.0, y)
        Pz, Aty, q = qp.P @ z, qp.A.T @ y, self._q
        dual = float(np.abs(Pz + q + Aty).max(initial=0.0))
        scale = max(float(np.abs(v).max(initial=0.0)) for v in (Pz, Aty, q))
        if dual > eps_abs + eps_rel * scale:
            return False
        up, dn = y > 0, y < 0
        support = float(hi[up] @ y[up] + lo[dn] @ y[dn])
        quad, lin = float(z @ Pz), float(q @ z)
        gap = quad + lin + support  # primal objective minus dual objective
        return abs(gap) <= eps_abs + eps_rel * max(abs(quad), abs(lin), abs(support))

    def _text(self, res) -> str:
        """``raw_status``: OSQP's status and whether the solution is polished."""
        # OSQP polishes only a solved problem; after another status status_polish is stale
        polish = "not polished"
        if res.info.status_val == self._osqp.SolverStatus.OSQP_SOLVED:
            polish = {1: "polished", 0: "not polished", -1: "polish failed"}.get(
                int(getattr(res.info, "status_polish", 0)), "polish unknown"
            )
        return f"osqp {res.info.status}, {polish}"

    def reset(self) -> None:
        """Cold start: the next solve starts from zero with the initial rho."""
        self._prob.update_settings(rho=self._rho0)
        self._prob.warm_start(x=np.zeros(self.qp.n_var), y=np.zeros(self.qp.A.shape[0]))
