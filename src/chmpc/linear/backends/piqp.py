"""PIQP (proximal interior point) on the sparse QP: the long-horizon solver.

Measured on the ``paper`` scenario with M = 5 (``python bench/bench_long_solvers.py``): an
interior-point method needs 9-11 iterations at every horizon, each a sparse LDL' of the banded
KKT system, so a solve grows linearly with ``N``; OSQP's ADMM needed thousands of iterations
(1.7 s at N = 1000, against 0.02 s for PIQP).  See docs/solvers.md for the table.
"""

from __future__ import annotations

import numpy as np

from chmpc.control.status import SolveStatus
from chmpc.linear.backends.base import Backend, BackendResult, _flag, _integer, _real
from chmpc.linear.check import CHECK_TOL, SparseCheck
from chmpc.linear.sparse import SparseQP

__all__ = ["PIQPBackend"]


class PIQPBackend(Backend):
    """PIQP on the sparse QP: the dynamics as equality rows, the other rows two-sided.

    Defaults are PIQP's own (``eps_abs = 1e-8``, ``eps_rel = 1e-9``).  An interior-point
    method has no warm start from a working set: every solve starts from PIQP's own initial
    point, so :meth:`reset` has nothing to forget and results do not depend on the order of
    the solves.  Every solution PIQP reports as solved is checked on all rows of the sparse
    QP at chmpc's tolerance (:mod:`chmpc.linear.check`), as for OSQP.
    """

    name = "piqp"
    option_specs = {
        "eps_abs": _real(0.0, strict=True),
        "eps_rel": _real(0.0),
        "max_iter": _integer(1),
        "check_duality_gap": _flag,
        "eps_duality_gap_abs": _real(0.0),
        "eps_duality_gap_rel": _real(0.0),
    }
    defaults: dict = {}

    def __init__(self, problem, options=None, qp: SparseQP | None = None):
        super().__init__(problem, options)
        import piqp

        self._piqp = piqp
        self.qp = qp if qp is not None and qp.problem is problem else SparseQP(problem)
        qp = self.qp
        self.check = SparseCheck(qp)
        A = qp.A.tocsr()
        self._eq = eq = (qp.l0 == qp.u0) & (qp.Lx == qp.Ux).all(axis=1)
        self._q = qp.q
        lo, hi = qp.bounds(np.zeros(problem.n_x), np.zeros(problem.n_u))
        self._solver = s = piqp.SparseSolver()
        s.settings.verbose = False
        for key, value in self.options.items():
            setattr(s.settings, key, value)
        s.setup(
            qp.P.tocsc(), qp.q, A[eq].tocsc(), lo[eq], A[~eq].tocsc(), lo[~eq], hi[~eq]
        )  # fmt: skip
        self._status_of = {
            piqp.PIQP_SOLVED: SolveStatus.OPTIMAL,
            piqp.PIQP_PRIMAL_INFEASIBLE: SolveStatus.INFEASIBLE,
            piqp.PIQP_MAX_ITER_REACHED: SolveStatus.MAX_ITER,
        }

    def solve(self, x0, theta=None):
        """Solve at the measured state ``x0``; see :meth:`Backend.solve`.

        ``theta``: the whole parameter vector with input rates or a reference (else ``None``).
        """
        qp, eq, s = self.qp, self._eq, self._solver
        up = None if theta is None or not qp.layout.n_up else theta[qp.layout.up]
        lo, hi = qp.bounds(x0, up)
        if qp.Qp is None:
            s.update(b=lo[eq], h_l=lo[~eq], h_u=hi[~eq])
        else:
            self._q = qp.linear(x0, theta)
            s.update(c=self._q, b=lo[eq], h_l=lo[~eq], h_u=hi[~eq])
        flag = s.solve()
        res = s.result
        iterations, text = int(res.info.iter), f"piqp {flag.name}"
        status = self._status_of.get(flag, SolveStatus.NUMERICAL_ERROR)
        z = np.array(res.x, dtype=float)
        if status is SolveStatus.OPTIMAL and not np.isfinite(z).all():
            status = SolveStatus.NUMERICAL_ERROR
        if status is not SolveStatus.OPTIMAL:
            return BackendResult(status, None, iterations, text)
        viol = self.check.violation(x0 if up is None else np.concatenate([x0, up]), z)
        if not viol <= CHECK_TOL:
            text += f" (solution check: scaled violation {viol:.3g} > {CHECK_TOL:g})"
            return BackendResult(SolveStatus.CONSTRAINT_VIOLATION, None, iterations, text)
        U = np.array(qp.inputs_of(z), dtype=float)
        return BackendResult(SolveStatus.OPTIMAL, U, iterations, text, z=z)

    def reset(self) -> None:
        """Nothing to forget: every PIQP solve starts from its own initial point."""
