"""qpmad (Goldfarb-Idnani) on the condensed QP, reusing the Hessian's factor.

Optional dependency ``pyqpmad`` (``pip install 'chmpc[qpmad]'``).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_triangular

from chmpc.control.status import SolveStatus
from chmpc.errors import ConfigurationError
from chmpc.linear.backends.base import BackendResult, _CondensedBackend, _integer, _real

__all__ = ["QPMADBackend"]


class QPMADBackend(_CondensedBackend):
    """qpmad on the condensed QP, reusing the inverted Cholesky factor of the Hessian."""

    name = "qpmad"
    option_specs = {"tolerance": _real(0.0, strict=True), "max_iter": _integer(-1)}  # -1: none
    defaults = {"tolerance": 1e-12, "max_iter": -1}

    def __init__(self, problem, options=None, qp=None):
        super().__init__(problem, options, qp)
        try:
            import pyqpmad
        except ImportError:  # pragma: no cover - depends on the environment
            raise ConfigurationError(
                "solver 'qpmad': the package pyqpmad is not installed (pip install 'chmpc[qpmad]')"
            ) from None
        self._q = pyqpmad
        qp = self.qp
        self._solver = pyqpmad.Solver()
        self._params = pyqpmad.SolverParameters()
        self._params.tolerance = float(self.options["tolerance"])
        self._params.max_iter = int(self.options["max_iter"])
        # Factor the Hessian once.  qpmad's HESSIAN_INVERTED_CHOLESKY_FACTOR is the upper
        # triangular L^{-T} of H = L L' (qpmad itself returns that factor only from solves that
        # activate a constraint, so chmpc computes it).
        L = np.linalg.cholesky(qp.H)
        inv_lt = solve_triangular(L, np.eye(qp.n_var), lower=True).T
        self._H = np.asfortranarray(np.triu(inv_lt))
        self._params.hessian_type = pyqpmad.HessianType.HESSIAN_INVERTED_CHOLESKY_FACTOR
        self._x = np.zeros(qp.n_var)
        r = qp.n_rows
        self._r = r
        self._G = np.asfortranarray(qp.G) if r else None
        self._Alb = np.full(r, -np.inf) if r else None
        self._lb = None if qp.lb is None else np.ascontiguousarray(qp.lb)
        self._ub = None if qp.ub is None else np.ascontiguousarray(qp.ub)
        # One buffer [h; Aub] = K x0 + c with K = [F; E], c = [0; w].
        self._K = np.vstack([qp.F, qp.E])
        self._c = np.concatenate([np.zeros(qp.n_var), qp.w])
        self._buf = self._c.copy()
        self._nv = qp.n_var
        self._h_view = self._buf[: qp.n_var]
        self._aub_view = self._buf[qp.n_var :] if r else None

    def solve(self, x0):
        """Solve at the measured state ``x0`` (warm-started); see :meth:`Backend.solve`."""
        q, buf, nv = self._q, self._buf, self._nv
        np.dot(self._K, x0, out=buf)
        np.add(buf, self._c, out=buf)
        h, Aub = self._h_view, self._aub_view
        try:
            ret = self._solver.solve(
                self._x, self._H, h, self._lb, self._ub, self._G, self._Alb, Aub, self._params
            )
        except RuntimeError as exc:
            msg = str(exc)
            status = (
                SolveStatus.INFEASIBLE
                if "nfeasib" in msg or "nconsistent" in msg
                else SolveStatus.NUMERICAL_ERROR
            )
            self._x = np.zeros(nv)
            return BackendResult(status, None, 0, f"qpmad: {msg}")
        it = self._solver.get_num_iterations()
        if ret == q.ReturnStatus.OK:
            return BackendResult(SolveStatus.OPTIMAL, self._x.copy(), it, "qpmad OK")
        status = (
            SolveStatus.MAX_ITER
            if ret == q.ReturnStatus.MAXIMAL_NUMBER_OF_ITERATIONS
            else SolveStatus.NUMERICAL_ERROR
        )
        return BackendResult(status, None, it, f"qpmad {ret}")
